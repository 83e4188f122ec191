//! Texturing a known cube with a procedural pattern, photographed by the crate's own rasteriser from eight
//! cameras with different exposure gains.

use cairn_core::camera::{Camera, CameraModel};
use cairn_core::ids::CameraId;
use cairn_core::rigid::Rigid3;
use nalgebra::{UnitQuaternion, Vector3};

use super::*;
use crate::render::{NO_FACE, rasterize, render_textured, render_vertex_colors, sample_page_uv};

const SIZE: u32 = 192;

/// The cube `[-1, 1]³`, each side an `n × n` grid of quads split in two, counter-clockwise from outside.
fn cube_mesh(n: usize) -> TriangleMesh {
    let mut positions = Vec::new();
    let mut faces = Vec::new();
    // For each side: its normal axis and sign, and two tangent axes with (t1 × t2) along the normal.
    let sides = [
        (0, 1.0, 1, 2),
        (0, -1.0, 2, 1),
        (1, 1.0, 2, 0),
        (1, -1.0, 0, 2),
        (2, 1.0, 0, 1),
        (2, -1.0, 1, 0),
    ];
    for (axis, sign, t1, t2) in sides {
        let base = positions.len() as u32;
        for i in 0..=n {
            for j in 0..=n {
                let mut p = [0.0; 3];
                p[axis] = sign;
                p[t1] = -1.0 + 2.0 * i as f64 / n as f64;
                p[t2] = -1.0 + 2.0 * j as f64 / n as f64;
                positions.push(p);
            }
        }
        let at = |i: usize, j: usize| base + (i * (n + 1) + j) as u32;
        for i in 0..n {
            for j in 0..n {
                faces.push([at(i, j), at(i + 1, j), at(i + 1, j + 1)]);
                faces.push([at(i, j), at(i + 1, j + 1), at(i, j + 1)]);
            }
        }
    }
    // Sides share their edge vertices only by position: merge duplicates so the cube is one surface.
    let mut unique: Vec<[f64; 3]> = Vec::new();
    let mut remap = vec![0u32; positions.len()];
    for (i, p) in positions.iter().enumerate() {
        let found = unique
            .iter()
            .position(|q| (0..3).all(|k| (p[k] - q[k]).abs() < 1e-9));
        remap[i] = match found {
            Some(k) => k as u32,
            None => {
                unique.push(*p);
                (unique.len() - 1) as u32
            }
        };
    }
    let faces = faces
        .iter()
        .map(|f| {
            [
                remap[f[0] as usize],
                remap[f[1] as usize],
                remap[f[2] as usize],
            ]
        })
        .collect();
    let colors = Some(unique.iter().map(|p| pattern(p).map(|c| c as u8)).collect());
    TriangleMesh {
        positions: unique,
        normals: None,
        colors,
        faces,
    }
}

/// The surface colour at a point: smooth waves finer than the mesh's grid (vertex colours cannot hold them).
fn pattern(p: &[f64; 3]) -> [f64; 3] {
    [
        128.0 + 70.0 * (5.0 * p[0] + 2.0 * p[1] - p[2]).sin(),
        128.0 + 70.0 * (4.0 * p[1] - 3.0 * p[2] + 1.0).sin(),
        128.0
            + 70.0
                * (13.0 * p[0] + 1.0).sin()
                * (13.0 * p[1] + 2.0).sin()
                * (13.0 * p[2] + 3.0).sin(),
    ]
}

fn camera() -> Camera {
    let f = SIZE as f64 * 1.1;
    let c = SIZE as f64 / 2.0;
    Camera::new(
        CameraId(1),
        CameraModel::Pinhole,
        SIZE as u64,
        SIZE as u64,
        vec![f, f, c, c],
    )
    .unwrap()
}

/// A camera at `azimuth_deg`, `elevation_deg` (z up), `distance` from the origin, looking at it.
fn look_at_origin(azimuth_deg: f64, elevation_deg: f64, distance: f64) -> Rigid3 {
    let (a, e) = (azimuth_deg.to_radians(), elevation_deg.to_radians());
    let centre = Vector3::new(a.cos() * e.cos(), a.sin() * e.cos(), e.sin()) * distance;
    let forward = -centre.normalize();
    // Camera y (down) is world −z projected off the viewing direction, so images are upright.
    let down = (Vector3::new(0.0, 0.0, -1.0) - forward * (-forward.z)).normalize();
    let right = down.cross(&forward);
    let r =
        nalgebra::Matrix3::from_rows(&[right.transpose(), down.transpose(), forward.transpose()]);
    let rot = UnitQuaternion::from_matrix(&r);
    Rigid3::from_center(rot, &centre)
}

/// The true photo: the pattern at each pixel's surface point, times `gain`; and which pixels show the cube.
fn photo(mesh: &TriangleMesh, pose: &Rigid3, gain: f64) -> (Vec<u8>, Vec<bool>) {
    let fb = rasterize(&mesh.positions, &mesh.faces, &camera(), pose, SIZE, SIZE).unwrap();
    let mut rgb = vec![0u8; fb.face.len() * 3];
    let mut fg = vec![false; fb.face.len()];
    for (i, &f) in fb.face.iter().enumerate() {
        if f == NO_FACE {
            continue;
        }
        fg[i] = true;
        let face = mesh.faces[f as usize];
        let b = fb.barycentric[i];
        let w = [1.0 - b[0] as f64 - b[1] as f64, b[0] as f64, b[1] as f64];
        let mut p = [0.0; 3];
        for k in 0..3 {
            for (axis, pa) in p.iter_mut().enumerate() {
                *pa += w[k] * mesh.positions[face[k] as usize][axis];
            }
        }
        let c = pattern(&p);
        for ch in 0..3 {
            rgb[i * 3 + ch] = (c[ch] * gain).round().clamp(0.0, 255.0) as u8;
        }
    }
    (rgb, fg)
}

fn psnr(a: &[u8], b: &[u8], mask: &[bool]) -> f64 {
    let mut se = 0.0;
    let mut n = 0usize;
    for (i, &m) in mask.iter().enumerate() {
        if !m {
            continue;
        }
        for ch in 0..3 {
            let d = a[i * 3 + ch] as f64 - b[i * 3 + ch] as f64;
            se += d * d;
        }
        n += 3;
    }
    10.0 * (255.0 * 255.0 / (se / n as f64)).log10()
}

struct Scene {
    mesh: TriangleMesh,
    camera: Camera,
    poses: Vec<Rigid3>,
    photos: Vec<Vec<u8>>,
}

fn scene() -> Scene {
    let mesh = cube_mesh(8);
    let gains = [1.0, 0.9, 1.1, 0.94, 1.06, 0.92, 1.08, 0.97];
    let poses: Vec<Rigid3> = (0..8)
        .map(|i| {
            look_at_origin(
                22.5 + 45.0 * i as f64,
                if i % 2 == 0 { 20.0 } else { 45.0 },
                5.0,
            )
        })
        .collect();
    let photos = poses
        .iter()
        .zip(gains)
        .map(|(p, g)| photo(&mesh, p, g).0)
        .collect();
    Scene {
        mesh,
        camera: camera(),
        poses,
        photos,
    }
}

fn views(s: &Scene) -> Vec<TextureView<'_>> {
    s.poses
        .iter()
        .zip(&s.photos)
        .map(|(p, rgb)| TextureView {
            camera: &s.camera,
            cam_from_world: *p,
            rgb,
        })
        .collect()
}

fn options() -> TextureOptions {
    TextureOptions {
        page_size_px: 1024,
        ..TextureOptions::default()
    }
}

/// Mean absolute colour difference across edges where the texture changes patch: each side's texture is
/// sampled along the shared edge, a quarter pixel inside its own face.
fn texture_seam_jump(t: &TexturedMesh) -> f64 {
    use std::collections::HashMap;
    let mut edges: HashMap<(u32, u32), Vec<(usize, usize)>> = HashMap::new();
    for (f, face) in t.faces.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (face[k], face[(k + 1) % 3]);
            edges.entry((a.min(b), a.max(b))).or_default().push((f, k));
        }
    }
    let side = |f: usize, k: usize, s: f32| -> [f32; 3] {
        let uv = |c: usize| t.uvs[t.face_uvs[f][c] as usize];
        let (a, b, o) = (uv(k), uv((k + 1) % 3), uv((k + 2) % 3));
        let p = [a[0] + (b[0] - a[0]) * s, a[1] + (b[1] - a[1]) * s];
        // A little toward the opposite corner, so the sample lies inside this face.
        let q = [p[0] + (o[0] - p[0]) * 0.02, p[1] + (o[1] - p[1]) * 0.02];
        sample_page_uv(&t.pages[t.face_pages[f] as usize], q)
    };
    let mut sum = 0.0;
    let mut n = 0usize;
    for ((a, _), sides) in &edges {
        if sides.len() != 2 {
            continue;
        }
        let (f, k) = sides[0];
        let (g, m) = sides[1];
        let shared_uv = t.face_uvs[f][k] == t.face_uvs[g][(m + 1) % 3]
            && t.face_uvs[f][(k + 1) % 3] == t.face_uvs[g][m];
        // Faces that no view sees (a flat cell: three equal coordinates) have nothing to level.
        let flat = |f: usize| {
            let c = t.face_uvs[f];
            t.uvs[c[0] as usize] == t.uvs[c[1] as usize]
                && t.uvs[c[1] as usize] == t.uvs[c[2] as usize]
        };
        if shared_uv || flat(f) || flat(g) {
            continue;
        }
        // Orient g's parameter so both run from the same vertex.
        let same_dir = t.faces[f][k] == t.faces[g][m];
        for s in [0.2f32, 0.35, 0.5, 0.65, 0.8] {
            let cf = side(f, k, s);
            let cg = side(g, m, if same_dir { s } else { 1.0 - s });
            sum += (0..3).map(|ch| (cf[ch] - cg[ch]).abs() as f64).sum::<f64>() / 3.0;
            n += 1;
        }
        let _ = a;
    }
    if n == 0 { 0.0 } else { sum / n as f64 }
}

#[test]
fn textured_cube_beats_vertex_colours_from_a_held_out_view() {
    let s = scene();
    let v = views(&s);
    let (textured, report) = texture_mesh(&s.mesh, &v, &options()).unwrap();
    textured.check().unwrap();
    assert_eq!(
        report.faces_textured + report.faces_without_view,
        s.mesh.faces.len()
    );
    assert!(
        report.faces_without_view > 0,
        "the bottom is seen by no camera"
    );
    assert!(report.charts >= 5, "{report:?}");
    assert!(report.pages >= 1);

    let held_out = look_at_origin(70.0, 32.0, 4.5);
    let (truth, fg) = photo(&s.mesh, &held_out, 1.0);
    let tex = render_textured(&textured, &s.camera, &held_out, SIZE, SIZE, [0; 3]).unwrap();
    let vc = render_vertex_colors(&s.mesh, &s.camera, &held_out, SIZE, SIZE, [0; 3]).unwrap();
    let (p_tex, p_vc) = (psnr(&tex, &truth, &fg), psnr(&vc, &truth, &fg));
    assert!(p_tex > 25.0, "textured PSNR {p_tex:.2} dB");
    assert!(
        p_tex >= p_vc + 3.0,
        "textured {p_tex:.2} dB vs vertex colours {p_vc:.2} dB"
    );
}

#[test]
fn seam_levelling_lowers_the_colour_jump_across_seams() {
    let s = scene();
    let v = views(&s);
    let plain = TextureOptions {
        seam_leveling: false,
        local_blending: false,
        ..options()
    };
    let (raw, raw_report) = texture_mesh(&s.mesh, &v, &plain).unwrap();
    let (global, report) = texture_mesh(&s.mesh, &v, &options()).unwrap();
    let with = |seam_leveling, local_blending| TextureOptions {
        seam_leveling,
        local_blending,
        ..options()
    };
    let (local, _) = texture_mesh(&s.mesh, &v, &with(false, true)).unwrap();
    let (both, _) = texture_mesh(&s.mesh, &v, &with(true, true)).unwrap();
    let j: Vec<f64> = [&raw, &global, &local, &both]
        .iter()
        .map(|t| texture_seam_jump(t))
        .collect();
    eprintln!(
        "seam jump: raw {:.2}, global {:.2}, local {:.2}, both {:.2}; report {:.2} → {:.2} in {} CG iterations",
        j[0],
        j[1],
        j[2],
        j[3],
        report.seam_jump_before,
        report.seam_jump_after,
        report.leveling_iterations
    );
    assert_eq!(raw_report.seam_jump_before, raw_report.seam_jump_after);
    assert!(report.seam_jump_after < 0.5 * report.seam_jump_before);
    assert!(
        j[1] < 0.7 * j[0],
        "global levelling: {:.2} → {:.2}",
        j[0],
        j[1]
    );
    assert!(
        j[2] < 0.8 * j[0],
        "local blending: {:.2} → {:.2}",
        j[0],
        j[2]
    );
    assert!(j[3] < 0.7 * j[0], "both: {:.2} → {:.2}", j[0], j[3]);
}

#[test]
fn small_pages_cut_charts_and_keep_the_quality() {
    let s = scene();
    let v = views(&s);
    let small = TextureOptions {
        page_size_px: 64,
        ..options()
    };
    let (textured, report) = texture_mesh(&s.mesh, &v, &small).unwrap();
    textured.check().unwrap();
    assert!(report.pages > 1, "{report:?}");
    assert!(
        report.patches > report.charts,
        "charts were cut: {report:?}"
    );
    for p in &textured.pages {
        assert!(p.width <= 64 && p.height <= 64);
    }
    let held_out = look_at_origin(70.0, 32.0, 4.5);
    let (truth, fg) = photo(&s.mesh, &held_out, 1.0);
    let tex = render_textured(&textured, &s.camera, &held_out, SIZE, SIZE, [0; 3]).unwrap();
    let p = psnr(&tex, &truth, &fg);
    assert!(p > 25.0, "PSNR {p:.2} dB with 64-pixel pages");
}

#[test]
fn textured_cube_survives_obj_and_glb() {
    let s = scene();
    let v = views(&s);
    let (textured, _) = texture_mesh(&s.mesh, &v, &options()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let obj = dir.path().join("cube.obj");
    cairn_io::obj::write_obj(&obj, &textured).unwrap();
    assert_eq!(cairn_io::obj::read_obj(&obj).unwrap(), textured);
    // GLB stores f32 positions and one index per (position, uv) pair: compare what a viewer shows.
    let glb = dir.path().join("cube.glb");
    cairn_io::glb::write_glb(&glb, &textured).unwrap();
    let back = cairn_io::glb::read_glb(&glb).unwrap();
    assert_eq!(back.pages, textured.pages);
    let held_out = look_at_origin(70.0, 32.0, 4.5);
    let a = render_textured(&textured, &s.camera, &held_out, SIZE, SIZE, [0; 3]).unwrap();
    let b = render_textured(&back, &s.camera, &held_out, SIZE, SIZE, [0; 3]).unwrap();
    let differing = a
        .iter()
        .zip(&b)
        .filter(|(x, y)| x.abs_diff(**y) > 1)
        .count();
    assert!(differing < a.len() / 1000, "{differing} bytes differ");
}

#[test]
fn photo_consistency_keeps_a_passer_by_off_the_texture() {
    let mut s = scene();
    // A pure red square (a colour the pattern never takes) in the middle of two photos, as a pedestrian
    // seen by those two views only (opposite cameras: no side of the cube is seen by both but the top).
    for v in [0, 4] {
        let photo = &mut s.photos[v];
        for r in 76..116 {
            for c in 76..116 {
                let i = (r * SIZE as usize + c) * 3;
                photo[i..i + 3].copy_from_slice(&[255, 0, 0]);
            }
        }
    }
    let red_pixels = |t: &TexturedMesh| -> usize {
        t.pages
            .iter()
            .map(|p| {
                p.rgb
                    .chunks(3)
                    .filter(|c| c[0] > 230 && c[1] < 40 && c[2] < 40)
                    .count()
            })
            .sum()
    };
    let v = views(&s);
    let unchecked = TextureOptions {
        photo_consistency: false,
        ..options()
    };
    let (plain, _) = texture_mesh(&s.mesh, &v, &unchecked).unwrap();
    let checked = TextureOptions {
        photo_consistency: true,
        ..options()
    };
    let (clean, report) = texture_mesh(&s.mesh, &v, &checked).unwrap();
    let (before, after) = (red_pixels(&plain), red_pixels(&clean));
    eprintln!("red texels: {before} without the check, {after} with it");
    assert!(
        before > 200,
        "the square should reach the texture without the check: {before}"
    );
    // Faces wholly under the square lose the two views; faces it only partly covers keep them (their mean
    // colour stays close enough), so some red remains along its border.
    assert!(after * 2 < before, "{before} → {after}");
    assert!(report.faces_without_view < s.mesh.faces.len() / 4);
}

#[test]
fn area_data_term_also_textures() {
    let s = scene();
    let v = views(&s);
    let o = TextureOptions {
        data_term: DataTerm::Area,
        ..options()
    };
    let (textured, _) = texture_mesh(&s.mesh, &v, &o).unwrap();
    let held_out = look_at_origin(70.0, 32.0, 4.5);
    let (truth, fg) = photo(&s.mesh, &held_out, 1.0);
    let tex = render_textured(&textured, &s.camera, &held_out, SIZE, SIZE, [0; 3]).unwrap();
    assert!(psnr(&tex, &truth, &fg) > 25.0);
}

#[test]
fn same_input_gives_the_same_texture() {
    let s = scene();
    let v = views(&s);
    let (a, _) = texture_mesh(&s.mesh, &v, &options()).unwrap();
    let (b, _) = texture_mesh(
        &s.mesh,
        &v,
        &TextureOptions {
            threads: 1,
            ..options()
        },
    )
    .unwrap();
    assert_eq!(a, b);
}

#[test]
fn bad_input_is_an_error() {
    let s = scene();
    let v = views(&s);
    let mut broken = s.mesh.clone();
    broken.faces.push([0, 1, broken.positions.len() as u32]);
    assert!(matches!(
        texture_mesh(&broken, &v, &options()),
        Err(MeshError::InvalidInput(_))
    ));
    let short = vec![0u8; 10];
    let mut bad_views = v.clone();
    bad_views[3].rgb = &short;
    let err = texture_mesh(&s.mesh, &bad_views, &options()).unwrap_err();
    assert!(err.to_string().contains("view 3"), "{err}");
    let radial = Camera::new(
        CameraId(2),
        CameraModel::SimpleRadial,
        SIZE as u64,
        SIZE as u64,
        vec![200.0, 96.0, 96.0, 0.1],
    )
    .unwrap();
    let mut radial_views = v.clone();
    radial_views[0].camera = &radial;
    assert!(texture_mesh(&s.mesh, &radial_views, &options()).is_err());
    for (o, field) in [
        (
            TextureOptions {
                page_size_px: 4,
                ..options()
            },
            "page_size_px",
        ),
        (
            TextureOptions {
                smoothness: f64::NAN,
                ..options()
            },
            "smoothness",
        ),
        (
            TextureOptions {
                min_view_cos: 1.5,
                ..options()
            },
            "min_view_cos",
        ),
    ] {
        match texture_mesh(&s.mesh, &v, &o) {
            Err(MeshError::InvalidOption { field: f, .. }) => assert_eq!(f, field),
            other => panic!("{field}: {:?}", other.map(|r| r.1)),
        }
    }
    // An empty mesh gives an empty texture.
    let (t, r) = texture_mesh(&TriangleMesh::default(), &v, &options()).unwrap();
    assert!(t.faces.is_empty() && t.pages.is_empty() && r.faces_textured == 0);
    // No views at all: every face gets a flat colour, not an error.
    let (t, r) = texture_mesh(&s.mesh, &[], &options()).unwrap();
    t.check().unwrap();
    assert_eq!(r.faces_without_view, s.mesh.faces.len());
}

/// A height field of `2 n²` faces over `[-1, 1]²` (a facade with relief), its faces toward −z.
fn relief_mesh(n: usize) -> TriangleMesh {
    let mut positions = Vec::with_capacity((n + 1) * (n + 1));
    for i in 0..=n {
        for j in 0..=n {
            let x = -1.0 + 2.0 * j as f64 / n as f64;
            let y = -1.0 + 2.0 * i as f64 / n as f64;
            positions.push([x, y, 0.05 * (8.0 * x).sin() * (6.0 * y).cos()]);
        }
    }
    let at = |i: usize, j: usize| (i * (n + 1) + j) as u32;
    let mut faces = Vec::with_capacity(2 * n * n);
    for i in 0..n {
        for j in 0..n {
            faces.push([at(i, j), at(i + 1, j), at(i + 1, j + 1)]);
            faces.push([at(i, j), at(i + 1, j + 1), at(i, j + 1)]);
        }
    }
    TriangleMesh {
        positions,
        normals: None,
        colors: None,
        faces,
    }
}

/// Timing on a mesh of about 1 M faces and ten 1416 × 1064 views (run with `--ignored --nocapture`).
#[test]
#[ignore]
fn timing_million_faces_ten_views() {
    let mesh = relief_mesh(708);
    let (w, h) = (1416u32, 1064u32);
    let cam = Camera::new(
        CameraId(1),
        CameraModel::Pinhole,
        w as u64,
        h as u64,
        vec![1200.0, 1200.0, w as f64 / 2.0, h as f64 / 2.0],
    )
    .unwrap();
    let poses: Vec<Rigid3> = (0..10)
        .map(|i| {
            let a = (i as f64 / 10.0) * std::f64::consts::TAU;
            let centre = Vector3::new(0.8 * a.cos(), 0.6 * a.sin(), -3.0);
            let forward = (-centre).normalize();
            let down = (Vector3::new(0.0, 1.0, 0.0) - forward * forward.y).normalize();
            let right = down.cross(&forward);
            let r = nalgebra::Matrix3::from_rows(&[
                right.transpose(),
                down.transpose(),
                forward.transpose(),
            ]);
            Rigid3::from_center(UnitQuaternion::from_matrix(&r), &centre)
        })
        .collect();
    let t = std::time::Instant::now();
    let photos: Vec<Vec<u8>> = poses
        .iter()
        .enumerate()
        .map(|(v, pose)| {
            let fb = rasterize(&mesh.positions, &mesh.faces, &cam, pose, w, h).unwrap();
            let gain = 1.0 + 0.05 * ((v as f64) * 1.7).sin();
            let mut rgb = vec![0u8; fb.face.len() * 3];
            for (i, &f) in fb.face.iter().enumerate() {
                if f == NO_FACE {
                    continue;
                }
                let face = mesh.faces[f as usize];
                let b = fb.barycentric[i];
                let wts = [1.0 - b[0] as f64 - b[1] as f64, b[0] as f64, b[1] as f64];
                let mut p = [0.0; 3];
                for k in 0..3 {
                    for (axis, pa) in p.iter_mut().enumerate() {
                        *pa += wts[k] * mesh.positions[face[k] as usize][axis];
                    }
                }
                let c = pattern(&[p[0] * 3.0, p[1] * 3.0, p[2] * 3.0]);
                for ch in 0..3 {
                    rgb[i * 3 + ch] = (c[ch] * gain).round().clamp(0.0, 255.0) as u8;
                }
            }
            rgb
        })
        .collect();
    eprintln!("rendered 10 photos in {:.2} s", t.elapsed().as_secs_f64());
    let t = std::time::Instant::now();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    pool.install(|| rasterize(&mesh.positions, &mesh.faces, &cam, &poses[0], w, h).unwrap());
    eprintln!(
        "one rasterisation on 2 threads: {:.3} s",
        t.elapsed().as_secs_f64()
    );
    let views: Vec<TextureView> = poses
        .iter()
        .zip(&photos)
        .map(|(p, rgb)| TextureView {
            camera: &cam,
            cam_from_world: *p,
            rgb,
        })
        .collect();
    let threads = std::env::var("CAIRN_THREADS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(2);
    let o = TextureOptions {
        threads,
        ..TextureOptions::default()
    };
    let t = std::time::Instant::now();
    let (textured, report) = texture_mesh(&mesh, &views, &o).unwrap();
    eprintln!(
        "{} faces, {} views of {w}×{h}, {threads} threads: textured in {:.2} s; {report:?}",
        mesh.faces.len(),
        views.len(),
        t.elapsed().as_secs_f64()
    );
    assert!(report.faces_textured > mesh.faces.len() * 9 / 10);
    textured.check().unwrap();
}
