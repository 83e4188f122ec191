/* Cairn report: 3-D viewer of clouds, meshes and cameras.
 *
 * Plain WebGL 1 and ES2020, no dependencies, works from file://. The page provides
 *   <div id="cairn-viewer">, <script id="cairn-data"> (JSON meta) and <script id="cairn-bin"> (base64 blob);
 * everything else (canvas, control bar, camera panel) is built here inside #cairn-viewer.
 * Frames are drawn on demand only; while the user moves the view only a prefix of each cloud is drawn
 * (the points are stored shuffled, so a prefix is a uniform subsample).
 */
(function () {
  'use strict';

  // Test hooks; the browser check relies on these names.
  const hooks = window.cairnViewer = {
    ready: false,
    firstFrameMs: null,
    selected: null,
    cameraScreenPositions: () => [],
    selectCamera: () => {},
    measureFrameTime: () => NaN,
  };

  // Points drawn over all clouds while the view moves: sized after each full frame from its measured cost, so
  // that a moving frame takes about MOVING_FRAME_MS (software GL draws ~1 µs a point, a GPU far less).
  const MOVING_FRAME_MS = 35;
  const MIN_INTERACTIVE = 30000, MAX_INTERACTIVE = 2000000;
  let interactiveBudget = 200000;
  const SETTLE_MS = 180;             // motion counts as stopped after this long without input
  const PICK_RADIUS_PX = 12;
  const DEFAULT_FOV = 50 * Math.PI / 180;
  const BG = [0x1b / 255, 0x1d / 255, 0x21 / 255];
  const FRUSTUM_COLOR = [0xe6 / 255, 0x9f / 255, 0x00 / 255];
  const SELECTED_COLOR = [0x56 / 255, 0xb4 / 255, 0xe9 / 255];
  const HIGHLIGHT_COLOR = [1.0, 0.25, 0.9];
  const FRUSTUM_VERTS = 20;          // 10 line segments per camera (see frustumVertices)

  // ---------- small vector / matrix helpers (column-major 4x4, as GL expects) ----------
  const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
  const add = (a, b) => [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
  const scale = (a, s) => [a[0] * s, a[1] * s, a[2] * s];
  const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
  const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
  const norm = (a) => { const l = Math.hypot(a[0], a[1], a[2]) || 1; return [a[0] / l, a[1] / l, a[2] / l]; };
  const clamp = (x, lo, hi) => Math.min(hi, Math.max(lo, x));
  const fmt = (n) => Number(n).toLocaleString('en-US');

  function perspective(fovy, aspect, near, far) {
    const f = 1 / Math.tan(fovy / 2), nf = 1 / (near - far);
    return new Float32Array([f / aspect, 0, 0, 0, 0, f, 0, 0, 0, 0, (far + near) * nf, -1, 0, 0, 2 * far * near * nf, 0]);
  }
  function lookAt(eye, target, up) {
    const z = norm(sub(eye, target)), x = norm(cross(up, z)), y = cross(z, x);
    return new Float32Array([x[0], y[0], z[0], 0, x[1], y[1], z[1], 0, x[2], y[2], z[2], 0,
      -dot(x, eye), -dot(y, eye), -dot(z, eye), 1]);
  }
  function mul(a, b) {
    const o = new Float32Array(16);
    for (let c = 0; c < 4; c++) {
      for (let r = 0; r < 4; r++) {
        let s = 0;
        for (let k = 0; k < 4; k++) s += a[k * 4 + r] * b[c * 4 + k];
        o[c * 4 + r] = s;
      }
    }
    return o;
  }
  // Rotation about the view axis, applied after lookAt: lets "view from camera" keep the photo's roll.
  function rollZ(t) {
    const c = Math.cos(t), s = Math.sin(t);
    return new Float32Array([c, s, 0, 0, -s, c, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]);
  }
  // Row-major 3x3 rotation of a unit quaternion [w, x, y, z] (COLMAP cam_from_world).
  function quatToR(q) {
    const n = Math.hypot(q[0], q[1], q[2], q[3]) || 1;
    const w = q[0] / n, x = q[1] / n, y = q[2] / n, z = q[3] / n;
    return [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
      2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
      2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)];
  }
  const rowOf = (R, i) => [R[3 * i], R[3 * i + 1], R[3 * i + 2]];
  // R^T v: camera axes to world axes.
  const rtMul = (R, v) => [R[0] * v[0] + R[3] * v[1] + R[6] * v[2], R[1] * v[0] + R[4] * v[1] + R[7] * v[2],
    R[2] * v[0] + R[5] * v[1] + R[8] * v[2]];

  // Error colour of an observation: green at <= 1 px, through yellow, to red at >= 4 px.
  const errorColor = (e) => `hsl(${Math.round(120 * (1 - clamp((e - 1) / 3, 0, 1)))},90%,50%)`;

  function el(tag, attrs, ...children) {
    const e = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs || {})) {
      if (k === 'class') e.className = v;
      else if (k === 'text') e.textContent = v;
      else if (k.startsWith('on')) e.addEventListener(k.slice(2), v);
      else e.setAttribute(k, v);
    }
    for (const c of children) if (c != null) e.append(c);
    return e;
  }

  // ---------- data ----------
  function decodeBlob(text) {
    if (typeof Uint8Array.fromBase64 === 'function') return Uint8Array.fromBase64(text.trim()).buffer;
    const bin = atob(text.trim()); // atob ignores ASCII whitespace too
    const out = new Uint8Array(bin.length);
    for (let i = 0; i < bin.length; i++) out[i] = bin.charCodeAt(i);
    return out.buffer;
  }
  function makeViews(blob) {
    // Offsets are promised 4-byte aligned; copy instead of throwing if one ever is not.
    const typed = (T, b) => {
      if (!b || !b.length) return null;
      if (b.offset % T.BYTES_PER_ELEMENT) return new T(blob.slice(b.offset, b.offset + b.length));
      return new T(blob, b.offset, Math.floor(b.length / T.BYTES_PER_ELEMENT));
    };
    return { f32: (b) => typed(Float32Array, b), u8: (b) => typed(Uint8Array, b), u32: (b) => typed(Uint32Array, b) };
  }

  function init() {
    const root = document.getElementById('cairn-viewer');
    const dataEl = document.getElementById('cairn-data');
    const binEl = document.getElementById('cairn-bin');
    if (!root || !dataEl || !binEl) return;
    root.textContent = '';
    let meta, views;
    try {
      meta = JSON.parse(dataEl.textContent);
      views = makeViews(decodeBlob(binEl.textContent));
    } catch (e) {
      root.append(el('div', { class: 'cv-fail', text: 'The 3-D view could not read its data: ' + e.message }));
      return;
    }
    build(root, meta, views);
  }

  function build(root, meta, views) {
    const up = norm(meta.up || [0, 0, 1]);
    const radius = meta.radius > 0 ? meta.radius : 1;
    const center = meta.center || [0, 0, 0];
    // Horizontal basis (e1, e2) perpendicular to "up", for the orbit's yaw angle.
    const helper = Math.abs(up[0]) < 0.9 ? [1, 0, 0] : [0, 1, 0];
    const e1 = norm(cross(helper, up)), e2 = cross(up, e1);

    // ---------- DOM ----------
    const canvas = el('canvas', { class: 'cv-canvas' });
    const status = el('div', { class: 'cv-status' });
    const hint = el('div', { class: 'cv-hint', text: 'drag: orbit · right/shift-drag: pan · wheel: zoom · click a camera' });
    const stage = el('div', { class: 'cv-stage' }, canvas, status, hint);
    const bar = el('div', { class: 'cv-bar' });
    const notes = el('div', { class: 'cv-notes' });
    const panel = el('div', { class: 'cv-panel' });
    root.append(el('div', { class: 'cv-root' }, el('div', { class: 'cv-main' }, bar, stage, notes), panel));
    const note = (text) => notes.append(el('div', { class: 'cv-note', text }));

    const gl = canvas.getContext('webgl', { antialias: false, preserveDrawingBuffer: true });
    if (!gl) {
      stage.textContent = '';
      stage.append(el('div', { class: 'cv-fail', text: 'WebGL is not available in this browser, so the 3-D view is disabled.' }));
      return;
    }
    const uintExt = gl.getExtension('OES_element_index_uint');
    canvas.addEventListener('webglcontextlost', (e) => { e.preventDefault(); note('The WebGL context was lost; reload the page.'); });

    // ---------- shaders ----------
    // Attribute locations are fixed (0 position, 1 colour, 2 normal) so buffers bind the same way for every program.
    function program(vs, fs) {
      const p = gl.createProgram();
      for (const [type, src] of [[gl.VERTEX_SHADER, vs], [gl.FRAGMENT_SHADER, fs]]) {
        const s = gl.createShader(type);
        gl.shaderSource(s, src);
        gl.compileShader(s);
        gl.attachShader(p, s);
      }
      gl.bindAttribLocation(p, 0, 'aPos');
      gl.bindAttribLocation(p, 1, 'aColor');
      gl.bindAttribLocation(p, 2, 'aNormal');
      gl.linkProgram(p);
      const u = { program: p };
      const n = gl.getProgramParameter(p, gl.ACTIVE_UNIFORMS) || 0;
      for (let i = 0; i < n; i++) { const a = gl.getActiveUniform(p, i); u[a.name] = gl.getUniformLocation(p, a.name); }
      return u;
    }
    // Points, frustum lines and highlighted points share one program; a constant colour comes from a disabled attribute.
    // uPull moves a point along its ray toward the eye (same pixel, nearer depth), so that the highlighted points
    // are not hidden by the dense cloud's points on the same surface.
    const pointProg = program(`
      attribute vec3 aPos; attribute vec3 aColor; uniform mat4 uMVP; uniform float uSize; uniform vec3 uEye;
      uniform float uPull; varying vec3 vColor;
      void main() {
        gl_Position = uMVP * vec4(mix(aPos, uEye, uPull), 1.0); gl_PointSize = uSize; vColor = aColor;
      }`, `
      precision mediump float; varying vec3 vColor;
      void main() { gl_FragColor = vec4(vColor, 1.0); }`);
    // Meshes: headlight Lambert with the light at the eye; abs() because reconstructed faces are not consistently oriented.
    const meshProg = program(`
      attribute vec3 aPos; attribute vec3 aColor; attribute vec3 aNormal; uniform mat4 uMVP; uniform mat4 uView;
      varying vec3 vColor; varying vec3 vN;
      void main() { gl_Position = uMVP * vec4(aPos, 1.0); vN = (uView * vec4(aNormal, 0.0)).xyz; vColor = aColor; }`, `
      precision mediump float; varying vec3 vColor; varying vec3 vN;
      void main() { float l = 0.25 + 0.75 * abs(normalize(vN).z); gl_FragColor = vec4(vColor * l, 1.0); }`);
    if (!gl.getProgramParameter(pointProg.program, gl.LINK_STATUS) || !gl.getProgramParameter(meshProg.program, gl.LINK_STATUS)) {
      note('The 3-D view could not compile its shaders.');
      return;
    }

    const enabled = [false, false, false];
    function attribs(...on) { // enable exactly the listed attribute arrays
      for (let i = 0; i < 3; i++) {
        const want = on.includes(i);
        if (want !== enabled[i]) { want ? gl.enableVertexAttribArray(i) : gl.disableVertexAttribArray(i); enabled[i] = want; }
      }
    }
    function buffer(data, target = gl.ARRAY_BUFFER, usage = gl.STATIC_DRAW) {
      const b = gl.createBuffer();
      gl.bindBuffer(target, b);
      gl.bufferData(target, data, usage);
      return b;
    }

    // ---------- scene: clouds ----------
    const clouds = (meta.clouds || []).map((c) => {
      const pos = views.f32(c.positions), col = views.u8(c.colors);
      const count = Math.min(c.count || 0, pos ? Math.floor(pos.length / 3) : 0, col ? Math.floor(col.length / 3) : Infinity);
      return {
        meta: c, count, pos, visible: c.visible !== false,
        posBuf: count ? buffer(pos.subarray(0, 3 * count)) : null,
        colBuf: count && col ? buffer(col.subarray(0, 3 * count)) : null,
      };
    });

    // ---------- scene: meshes ----------
    const meshes = [];
    for (const m of meta.meshes || []) {
      const pos = views.f32(m.positions), col = views.u8(m.colors), idx = views.u32(m.indices);
      const nv = pos ? Math.floor(pos.length / 3) : 0;
      const label = m.label || m.name;
      if (!nv || !idx || idx.length < 3) continue;
      if (nv > 65535 && !uintExt) {
        note(`${label}: not shown, ${fmt(nv)} vertices need the WebGL extension OES_element_index_uint, which this browser lacks.`);
        continue;
      }
      const nIdx = idx.length - (idx.length % 3);
      let bad = false;
      for (let i = 0; i < nIdx; i++) if (idx[i] >= nv) { bad = true; break; }
      if (bad) { note(`${label}: not shown, a face index is out of range.`); continue; }
      // Area-weighted vertex normals: sum of the (unnormalised) face normals around each vertex.
      const nrm = new Float32Array(3 * nv);
      for (let f = 0; f < nIdx; f += 3) {
        const a = 3 * idx[f], b = 3 * idx[f + 1], c = 3 * idx[f + 2];
        const ux = pos[b] - pos[a], uy = pos[b + 1] - pos[a + 1], uz = pos[b + 2] - pos[a + 2];
        const vx = pos[c] - pos[a], vy = pos[c + 1] - pos[a + 1], vz = pos[c + 2] - pos[a + 2];
        const nx = uy * vz - uz * vy, ny = uz * vx - ux * vz, nz = ux * vy - uy * vx;
        for (const k of [a, b, c]) { nrm[k] += nx; nrm[k + 1] += ny; nrm[k + 2] += nz; }
      }
      for (let k = 0; k < nrm.length; k += 3) {
        const l = Math.hypot(nrm[k], nrm[k + 1], nrm[k + 2]);
        if (l > 0) { nrm[k] /= l; nrm[k + 1] /= l; nrm[k + 2] /= l; } else nrm[k + 2] = 1;
      }
      const indices = uintExt ? idx.subarray(0, nIdx) : Uint16Array.from(idx.subarray(0, nIdx));
      meshes.push({
        meta: m, label, faces: nIdx / 3, visible: m.visible === true,
        posBuf: buffer(pos.subarray(0, 3 * nv)), nrmBuf: buffer(nrm),
        colBuf: col && col.length >= 3 * nv ? buffer(col.subarray(0, 3 * nv)) : null,
        idxBuf: buffer(indices, gl.ELEMENT_ARRAY_BUFFER), idxType: uintExt ? gl.UNSIGNED_INT : gl.UNSIGNED_SHORT, nIdx,
      });
    }

    // ---------- scene: cameras ----------
    const cameras = (meta.cameras || []).map((c, index) => {
      const R = quatToR(c.q), t = c.t;
      const centre = scale(rtMul(R, t), -1);
      const toWorld = (p) => add(rtMul(R, p), centre);
      // Frustum in camera coordinates (OpenCV: x right, y down, z forward), image corners at depth d.
      const d = 0.06 * radius;
      const px = (u, v) => toWorld([(u - c.cx) / c.fx * d, (v - c.cy) / c.fy * d, d]);
      const corners = [px(0, 0), px(c.width, 0), px(c.width, c.height), px(0, c.height)];
      // The "up" mark: a triangle standing on the top image edge (v = 0), pointing away from the image.
      const tri = [px(0.25 * c.width, 0), px(0.5 * c.width, -0.3 * c.height), px(0.75 * c.width, 0)];
      return { meta: c, index, R, centre, corners, tri, pickPoints: [centre, ...corners, tri[1]] };
    });
    function frustumVertices() {
      const out = new Float32Array(cameras.length * FRUSTUM_VERTS * 3);
      let k = 0;
      const seg = (a, b) => { out.set(a, k); out.set(b, k + 3); k += 6; };
      for (const cam of cameras) {
        const [c0, c1, c2, c3] = cam.corners;
        for (const c of cam.corners) seg(cam.centre, c);
        seg(c0, c1); seg(c1, c2); seg(c2, c3); seg(c3, c0);
        seg(cam.tri[0], cam.tri[1]); seg(cam.tri[1], cam.tri[2]);
      }
      return out;
    }
    const frustumBuf = cameras.length ? buffer(frustumVertices()) : null;
    let showCameras = cameras.length > 0;
    const highlight = { buf: gl.createBuffer(), count: 0 };

    // ---------- orbit camera ----------
    const view = {};
    function resetView() {
      // Start on the side the photos were taken from, looking the way they look, a little from above.
      let dir = [0, 0, 0];
      for (const cam of cameras) dir = sub(dir, rowOf(cam.R, 2));
      const h = sub(dir, scale(up, dot(dir, up)));
      const yaw = cameras.length && Math.hypot(...h) > 0.3 * cameras.length ? Math.atan2(dot(h, e2), dot(h, e1)) : 0.7;
      Object.assign(view, { target: center.slice(), yaw, pitch: 0.45, roll: 0, fov: DEFAULT_FOV,
        distance: 1.05 * radius / Math.sin(DEFAULT_FOV / 2) });
    }
    resetView();
    const eyeDir = () => add(scale(add(scale(e1, Math.cos(view.yaw)), scale(e2, Math.sin(view.yaw))), Math.cos(view.pitch)),
      scale(up, Math.sin(view.pitch)));
    let cssW = 1, cssH = 1, dpr = 1;
    function matrices() {
      const eye = add(view.target, scale(eyeDir(), view.distance));
      const v = mul(rollZ(view.roll), lookAt(eye, view.target, up));
      const near = Math.max(view.distance * 0.01, radius * 1e-4), far = view.distance + 10 * radius;
      const p = perspective(view.fov, cssW / cssH, near, far);
      return { view: v, mvp: mul(p, v), eye };
    }
    function viewFromCamera(i) {
      const cam = cameras[i], R = cam.R, c = cam.meta;
      const fwd = rowOf(R, 2);
      // Orbit target in front of the camera: median depth of its observed points, else the scene centre's depth.
      let depth = dot(sub(center, cam.centre), fwd);
      const sparse = clouds[0], ids = views.u32(c.points);
      if (sparse && sparse.pos && ids && ids.length) {
        const ds = [];
        for (let k = 0; k < ids.length; k += Math.max(1, Math.floor(ids.length / 2000))) {
          const j = ids[k];
          if (j < sparse.count) ds.push(dot(sub([sparse.pos[3 * j], sparse.pos[3 * j + 1], sparse.pos[3 * j + 2]], cam.centre), fwd));
        }
        ds.sort((a, b) => a - b);
        if (ds.length && ds[ds.length >> 1] > 0) depth = ds[ds.length >> 1];
      }
      if (!(depth > 0.05 * radius)) depth = radius;
      const back = scale(fwd, -1), lim = 89.5 * Math.PI / 180;
      view.target = add(cam.centre, scale(fwd, depth));
      view.distance = depth;
      view.pitch = clamp(Math.asin(clamp(dot(back, up), -1, 1)), -lim, lim);
      view.yaw = Math.atan2(dot(back, e2), dot(back, e1));
      view.roll = 0;
      view.fov = 2 * Math.atan(c.height / (2 * c.fy));
      // Roll so that the view's up axis is the photo's up (-y of the camera).
      const m = lookAt(add(view.target, scale(eyeDir(), view.distance)), view.target, up);
      const r0 = [m[0], m[4], m[8]], u0 = [m[1], m[5], m[9]], camUp = scale(rowOf(R, 1), -1);
      view.roll = Math.atan2(dot(camUp, r0), dot(camUp, u0));
      requestDraw();
    }

    // ---------- drawing ----------
    let pointSize = 2, interacting = false, pending = false, settleTimer = 0, lastMs = 0;
    const onePixel = new Uint8Array(4);
    function resize() {
      const r = canvas.getBoundingClientRect();
      cssW = Math.max(1, r.width); cssH = Math.max(1, r.height);
      dpr = Math.min(window.devicePixelRatio || 1, 2);
      const w = Math.round(cssW * dpr), h = Math.round(cssH * dpr);
      if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
    }
    function drawFrame(full) {
      const t0 = performance.now();
      resize();
      const { view: v, mvp, eye } = matrices();
      gl.viewport(0, 0, canvas.width, canvas.height);
      gl.clearColor(BG[0], BG[1], BG[2], 1);
      gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
      gl.enable(gl.DEPTH_TEST);
      gl.depthFunc(gl.LEQUAL);

      gl.useProgram(meshProg.program);
      gl.uniformMatrix4fv(meshProg.uMVP, false, mvp);
      gl.uniformMatrix4fv(meshProg.uView, false, v);
      let tris = 0;
      for (const m of meshes) {
        if (!m.visible) continue;
        gl.bindBuffer(gl.ARRAY_BUFFER, m.posBuf); gl.vertexAttribPointer(0, 3, gl.FLOAT, false, 0, 0);
        gl.bindBuffer(gl.ARRAY_BUFFER, m.nrmBuf); gl.vertexAttribPointer(2, 3, gl.FLOAT, false, 0, 0);
        if (m.colBuf) {
          gl.bindBuffer(gl.ARRAY_BUFFER, m.colBuf); gl.vertexAttribPointer(1, 3, gl.UNSIGNED_BYTE, true, 0, 0);
          attribs(0, 1, 2);
        } else { attribs(0, 2); gl.vertexAttrib3f(1, 0.72, 0.72, 0.72); }
        gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, m.idxBuf);
        gl.drawElements(gl.TRIANGLES, m.nIdx, m.idxType, 0);
        tris += m.faces;
      }

      gl.useProgram(pointProg.program);
      gl.uniformMatrix4fv(pointProg.uMVP, false, mvp);
      gl.uniform1f(pointProg.uSize, pointSize * dpr);
      gl.uniform3fv(pointProg.uEye, eye);
      gl.uniform1f(pointProg.uPull, 0);
      const shown = clouds.filter((c) => c.visible && c.count);
      const total = shown.reduce((s, c) => s + c.count, 0);
      const frac = full ? 1 : Math.min(1, interactiveBudget / Math.max(1, total));
      let drawn = 0;
      for (const c of shown) {
        const n = frac >= 1 ? c.count : Math.floor(c.count * frac);
        gl.bindBuffer(gl.ARRAY_BUFFER, c.posBuf); gl.vertexAttribPointer(0, 3, gl.FLOAT, false, 0, 0);
        if (c.colBuf) {
          gl.bindBuffer(gl.ARRAY_BUFFER, c.colBuf); gl.vertexAttribPointer(1, 3, gl.UNSIGNED_BYTE, true, 0, 0);
          attribs(0, 1);
        } else { attribs(0); gl.vertexAttrib3f(1, 0.8, 0.8, 0.8); }
        gl.drawArrays(gl.POINTS, 0, n);
        drawn += n;
      }
      attribs(0);
      if (highlight.count) {
        gl.uniform1f(pointProg.uSize, Math.max(2 * pointSize, 5) * dpr);
        gl.vertexAttrib3f(1, ...HIGHLIGHT_COLOR);
        gl.uniform1f(pointProg.uPull, 0.02);
        gl.bindBuffer(gl.ARRAY_BUFFER, highlight.buf); gl.vertexAttribPointer(0, 3, gl.FLOAT, false, 0, 0);
        gl.drawArrays(gl.POINTS, 0, highlight.count);
      }
      gl.uniform1f(pointProg.uPull, 0);
      if (showCameras && frustumBuf) {
        gl.bindBuffer(gl.ARRAY_BUFFER, frustumBuf); gl.vertexAttribPointer(0, 3, gl.FLOAT, false, 0, 0);
        const sel = hooks.selected;
        const lines = (from, n, color) => { if (n > 0) { gl.vertexAttrib3f(1, ...color); gl.drawArrays(gl.LINES, from * FRUSTUM_VERTS, n * FRUSTUM_VERTS); } };
        if (sel == null) lines(0, cameras.length, FRUSTUM_COLOR);
        else {
          lines(0, sel, FRUSTUM_COLOR);
          lines(sel + 1, cameras.length - sel - 1, FRUSTUM_COLOR);
          lines(sel, 1, SELECTED_COLOR);
        }
      }
      // Finish, then read one pixel: finish alone returns at once in Chromium, the read waits until the frame is
      // really drawn, so the frame time is real. Frames are drawn on demand, so the lost pipelining costs little.
      gl.finish();
      gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, onePixel);
      lastMs = performance.now() - t0;
      if (full && drawn > 50000) {
        const msPerPoint = lastMs / drawn;
        interactiveBudget = Math.round(Math.min(MAX_INTERACTIVE, Math.max(MIN_INTERACTIVE, MOVING_FRAME_MS / msPerPoint)));
      }
      const parts = [full || frac >= 1 ? `${fmt(drawn)} points` : `${fmt(drawn)} of ${fmt(total)} points (moving)`];
      if (tris) parts.push(`${fmt(tris)} triangles`);
      if (showCameras && cameras.length) parts.push(`${fmt(cameras.length)} cameras`);
      status.textContent = `${parts.join(' · ')} · frame ${lastMs.toFixed(1)} ms`;
      if (full && !hooks.ready) { hooks.firstFrameMs = performance.now(); hooks.ready = true; }
    }
    function requestDraw() {
      if (pending) return;
      pending = true;
      requestAnimationFrame(() => { pending = false; if (canvas.clientWidth > 0) drawFrame(!interacting); });
    }
    // Any view change draws the cheap prefix; once input pauses for SETTLE_MS the full frame follows.
    function moved() {
      interacting = true;
      clearTimeout(settleTimer);
      settleTimer = setTimeout(() => { interacting = false; requestDraw(); }, SETTLE_MS);
      requestDraw();
    }

    // ---------- picking and selection ----------
    function projector() {
      const { mvp: m } = matrices(), r = canvas.getBoundingClientRect();
      return (p) => {
        const w = m[3] * p[0] + m[7] * p[1] + m[11] * p[2] + m[15];
        if (!(w > 1e-9)) return null;
        const x = (m[0] * p[0] + m[4] * p[1] + m[8] * p[2] + m[12]) / w;
        const y = (m[1] * p[0] + m[5] * p[1] + m[9] * p[2] + m[13]) / w;
        return { x: r.left + (x + 1) / 2 * r.width, y: r.top + (1 - y) / 2 * r.height };
      };
    }
    function pick(x, y) {
      if (!showCameras) return;
      const proj = projector();
      let best = -1, bestD = PICK_RADIUS_PX;
      for (const cam of cameras) {
        for (const p of cam.pickPoints) {
          const s = proj(p);
          if (!s) continue;
          const d = Math.hypot(s.x - x, s.y - y);
          if (d < bestD) { bestD = d; best = cam.index; }
        }
      }
      if (best >= 0) select(best); // empty space keeps the current selection
    }
    function select(i) {
      hooks.selected = Number.isInteger(i) && i >= 0 && i < cameras.length ? i : null;
      highlight.count = 0;
      const cam = hooks.selected == null ? null : cameras[hooks.selected];
      const ids = cam && views.u32(cam.meta.points), sparse = clouds[0];
      if (ids && sparse && sparse.pos) {
        const out = new Float32Array(3 * ids.length);
        let n = 0;
        for (const j of ids) if (j < sparse.count) { out.set(sparse.pos.subarray(3 * j, 3 * j + 3), 3 * n); n++; }
        gl.bindBuffer(gl.ARRAY_BUFFER, highlight.buf);
        gl.bufferData(gl.ARRAY_BUFFER, out.subarray(0, 3 * n), gl.DYNAMIC_DRAW);
        highlight.count = n;
      }
      renderPanel();
      requestDraw();
    }

    // ---------- side panel ----------
    const camSelect = el('select', { class: 'cv-select', 'aria-label': 'Select a camera' },
      el('option', { value: '', text: cameras.length ? `— select one of ${fmt(cameras.length)} cameras —` : '— no cameras —' }));
    cameras.forEach((c) => camSelect.append(el('option', { value: String(c.index), text: c.meta.name })));
    camSelect.addEventListener('change', () => { if (camSelect.value !== '') select(Number(camSelect.value)); });
    const details = el('div', { class: 'cv-details' });
    panel.append(el('div', { class: 'cv-panel-title', text: 'Cameras' }), camSelect, details);
    function renderPanel() {
      details.textContent = '';
      const cam = hooks.selected == null ? null : cameras[hooks.selected];
      camSelect.value = cam ? String(cam.index) : '';
      if (!cam) {
        details.append(el('p', { class: 'cv-muted', text: cameras.length ? 'Click a camera frustum (orange) in the view to see its photo and observations.' : 'This view has no cameras.' }));
        return;
      }
      const c = cam.meta, obs = views.f32(c.obs);
      const nObs = obs ? Math.floor(obs.length / 3) : 0;
      const box = el('div', { class: 'cv-photo' });
      box.style.aspectRatio = `${c.width} / ${c.height}`;
      const dots = el('canvas', { class: 'cv-photo-dots' });
      const drawDots = () => {
        const w = Math.round(box.clientWidth * dpr), h = Math.round(box.clientHeight * dpr);
        if (!w || !h) return;
        dots.width = w; dots.height = h;
        const g = dots.getContext('2d');
        const order = Array.from({ length: nObs }, (_, k) => k).sort((a, b) => obs[3 * a + 2] - obs[3 * b + 2]);
        const rad = Math.max(1.2, 1.6 * dpr);
        for (const k of order) { // worst errors last, so they stay visible on top
          g.fillStyle = errorColor(obs[3 * k + 2]);
          g.beginPath();
          g.arc(obs[3 * k] / c.width * w, obs[3 * k + 1] / c.height * h, rad, 0, 2 * Math.PI);
          g.fill();
        }
      };
      if (c.thumb) {
        const img = el('img', { class: 'cv-photo-img', alt: c.name });
        img.addEventListener('load', drawDots);
        img.addEventListener('error', () => { box.append(el('div', { class: 'cv-photo-missing', text: 'photo not found' })); drawDots(); });
        img.src = c.thumb;
        box.append(img);
      } else {
        box.append(el('div', { class: 'cv-photo-missing', text: 'no photo in the report' }));
        requestAnimationFrame(drawDots);
      }
      box.append(dots);
      const err = c.mean_error_px == null ? '—' : `${Number(c.mean_error_px).toFixed(3)} px`;
      const row = (k, v) => [el('dt', { text: k }), el('dd', { text: v })];
      details.append(
        el('div', { class: 'cv-cam-name', text: c.name }),
        box,
        el('div', { class: 'cv-legend' }, el('span', { text: '≤ 1 px' }), el('i', { class: 'cv-grad' }), el('span', { text: '≥ 4 px' }),
          el('span', { class: 'cv-muted', text: ` reprojection error${nObs ? `, ${fmt(nObs)} shown` : ''}` })),
        el('dl', { class: 'cv-facts' }, ...row('Image', `${c.width} × ${c.height} px`), ...row('Camera id', String(c.id)),
          ...row('Focal', `${Number(c.fx).toFixed(1)}, ${Number(c.fy).toFixed(1)} px`),
          ...row('Observations', fmt(c.observations ?? 0)), ...row('Mean error', err),
          ...(highlight.count ? row('Highlighted', `${fmt(highlight.count)} points`) : [])),
        el('button', { type: 'button', class: 'cv-btn', text: 'View from this camera', onclick: () => viewFromCamera(cam.index) }));
    }
    renderPanel();

    // ---------- control bar ----------
    const check = (label, on, change) => el('label', { class: 'cv-check' },
      el('input', { type: 'checkbox', ...(on ? { checked: '' } : {}), onchange: (e) => { change(e.target.checked); requestDraw(); } }), label);
    for (const c of clouds) {
      const m = c.meta;
      const item = el('span', { class: 'cv-item' }, check(m.label || m.name, c.visible, (v) => { c.visible = v; }));
      if (m.total > c.count) {
        item.append(m.full
          ? el('a', { class: 'cv-link', href: m.full, text: `full cloud (${fmt(m.total)} points)` })
          : el('span', { class: 'cv-muted', text: `${fmt(c.count)} of ${fmt(m.total)} points shown` }));
      }
      bar.append(item);
    }
    for (const m of meshes) bar.append(el('span', { class: 'cv-item' }, check(m.label, m.visible, (v) => { m.visible = v; })));
    if (cameras.length) bar.append(el('span', { class: 'cv-item' }, check(`Cameras (${fmt(cameras.length)})`, true, (v) => { showCameras = v; })));
    const sizeOut = el('output', { text: String(pointSize) });
    bar.append(el('label', { class: 'cv-item cv-size' }, 'Point size ',
      el('input', { type: 'range', min: '1', max: '8', step: '1', value: String(pointSize),
        oninput: (e) => { pointSize = Number(e.target.value); sizeOut.textContent = e.target.value; requestDraw(); } }), sizeOut),
    el('button', { type: 'button', class: 'cv-btn', text: 'Reset view', onclick: () => { resetView(); requestDraw(); } }));

    // ---------- mouse ----------
    let drag = null;
    canvas.addEventListener('contextmenu', (e) => e.preventDefault());
    canvas.addEventListener('pointerdown', (e) => {
      drag = { x: e.clientX, y: e.clientY, x0: e.clientX, y0: e.clientY, pan: e.button === 2 || e.shiftKey, moved: false, id: e.pointerId };
      canvas.setPointerCapture(e.pointerId);
    });
    canvas.addEventListener('pointermove', (e) => {
      if (!drag || e.pointerId !== drag.id) return;
      const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
      drag.x = e.clientX; drag.y = e.clientY;
      if (!drag.moved && Math.hypot(e.clientX - drag.x0, e.clientY - drag.y0) < 4) return;
      drag.moved = true;
      if (drag.pan) {
        // Move the target in the view plane so the scene follows the pointer at the target's depth.
        const m = matrices().view, k = 2 * view.distance * Math.tan(view.fov / 2) / cssH;
        view.target = add(view.target, add(scale([m[0], m[4], m[8]], -dx * k), scale([m[1], m[5], m[9]], dy * k)));
      } else {
        view.yaw -= dx * 0.008;
        view.pitch = clamp(view.pitch + dy * 0.008, -1.55, 1.55);
      }
      moved();
    });
    const endDrag = (e) => {
      if (!drag || e.pointerId !== drag.id) return;
      const click = !drag.moved && e.type === 'pointerup' && e.button === 0;
      drag = null;
      if (click) pick(e.clientX, e.clientY);
      clearTimeout(settleTimer);
      interacting = false;
      requestDraw();
    };
    canvas.addEventListener('pointerup', endDrag);
    canvas.addEventListener('pointercancel', endDrag);
    canvas.addEventListener('wheel', (e) => {
      e.preventDefault();
      const dy = e.deltaY * (e.deltaMode === 1 ? 16 : e.deltaMode === 2 ? 400 : 1);
      view.distance = clamp(view.distance * Math.exp(dy * 0.0012), radius * 1e-3, radius * 200);
      moved();
    }, { passive: false });
    new ResizeObserver(() => requestDraw()).observe(canvas);

    // ---------- test hooks ----------
    hooks.selectCamera = (i) => select(i);
    hooks.cameraScreenPositions = () => {
      const proj = projector(), out = [];
      for (const cam of cameras) {
        const s = proj(cam.centre);
        if (s) out.push({ index: cam.index, name: cam.meta.name, x: s.x, y: s.y });
      }
      return out;
    };
    hooks.measureFrameTime = (n, full = true) => {
      const yaw = view.yaw;
      n = Math.max(1, n | 0);
      const t0 = performance.now();
      for (let i = 0; i < n; i++) { // drawFrame itself finishes and reads a pixel back
        view.yaw = yaw + 0.01 * (i + 1);
        drawFrame(full);
      }
      const ms = (performance.now() - t0) / n;
      view.yaw = yaw;
      requestDraw();
      return ms;
    };
    requestDraw();
  }

  if (document.getElementById('cairn-bin')) init();
  else document.addEventListener('DOMContentLoaded', init);
})();
