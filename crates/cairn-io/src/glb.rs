//! Binary glTF 2.0 (`.glb`) for textured meshes: one file with the geometry and the pages embedded as
//! PNG, which Blender, three.js and most viewers open.
//!
//! Layout written by [`write_glb`]: the 12-byte header (`glTF`, version 2, total length), a JSON chunk
//! (padded with spaces to 4 bytes) and a BIN chunk (padded with zeros). One mesh with one triangle
//! primitive per page; each primitive's material has the page as `baseColorTexture` (an image in a buffer
//! view with `mimeType` `image/png`). glTF needs one index per (position, texture coordinate) pair, so
//! vertices are split where a position has several coordinates; `POSITION` is `f32` VEC3 with `min`/`max`,
//! `TEXCOORD_0` `f32` VEC2 with glTF's `v` (`1 −` OBJ's `v`), indices `u32`. Positions are written in the
//! mesh's own frame (no axis change) and faces are grouped by page (in their order within a page).
//!
//! [`read_glb`] checks the header, chunk types and lengths, every accessor's type and bounds and every
//! index, and returns a [`TexturedMesh`] with one texture coordinate per vertex.

use std::collections::HashMap;
use std::io::Write;
use std::path::Path;

use serde_json::{Value, json};

use crate::mesh::{TexturePage, TexturedMesh};
use crate::obj::{decode_page, encode_png};
use crate::{IoError, write_atomic};

const MAGIC: u32 = 0x4654_6C67; // "glTF"
const CHUNK_JSON: u32 = 0x4E4F_534A; // "JSON"
const CHUNK_BIN: u32 = 0x004E_4942; // "BIN\0"
const FLOAT: u64 = 5126;
const UNSIGNED_INT: u64 = 5125;
const UNSIGNED_SHORT: u64 = 5123;
const UNSIGNED_BYTE: u64 = 5121;

fn pad4(n: usize) -> usize {
    n.div_ceil(4) * 4
}

/// Writes `mesh` as a binary glTF file, atomically.
pub fn write_glb(path: &Path, mesh: &TexturedMesh) -> Result<(), IoError> {
    let invalid = |message: String| IoError::Invalid {
        path: path.to_path_buf(),
        message,
    };
    mesh.check().map_err(invalid)?;
    if let Some(i) = mesh
        .uvs
        .iter()
        .position(|t| !t.iter().all(|v| v.is_finite()))
    {
        return Err(invalid(format!("texture coordinate {i} is not finite")));
    }

    // One glTF vertex per distinct (position, texture coordinate) pair, in order of first use.
    let mut vertex_of: HashMap<(u32, u32), u32> = HashMap::new();
    let mut pairs: Vec<(u32, u32)> = Vec::new();
    let mut page_indices: Vec<Vec<u32>> = vec![Vec::new(); mesh.pages.len()];
    for ((f, t), &p) in mesh.faces.iter().zip(&mesh.face_uvs).zip(&mesh.face_pages) {
        for k in 0..3 {
            let key = (f[k], t[k]);
            let idx = *vertex_of.entry(key).or_insert_with(|| {
                pairs.push(key);
                (pairs.len() - 1) as u32
            });
            page_indices[p as usize].push(idx);
        }
    }
    let n = pairs.len();
    let mut bin: Vec<u8> = Vec::new();
    let mut views: Vec<Value> = Vec::new();
    let mut push_view = |bin: &mut Vec<u8>, bytes: &[u8], target: Option<u32>| -> usize {
        let offset = bin.len();
        bin.extend_from_slice(bytes);
        bin.resize(pad4(bin.len()), 0);
        let mut v = json!({"buffer": 0, "byteOffset": offset, "byteLength": bytes.len()});
        if let Some(t) = target {
            v["target"] = json!(t);
        }
        views.push(v);
        views.len() - 1
    };
    let (mut lo, mut hi) = ([f32::MAX; 3], [f32::MIN; 3]);
    let mut pos_bytes = Vec::with_capacity(n * 12);
    let mut uv_bytes = Vec::with_capacity(n * 8);
    for &(v, t) in &pairs {
        let p = mesh.positions[v as usize];
        for k in 0..3 {
            let x = p[k] as f32;
            lo[k] = lo[k].min(x);
            hi[k] = hi[k].max(x);
            pos_bytes.extend_from_slice(&x.to_le_bytes());
        }
        let uv = mesh.uvs[t as usize];
        uv_bytes.extend_from_slice(&uv[0].to_le_bytes());
        uv_bytes.extend_from_slice(&(1.0 - uv[1]).to_le_bytes());
    }
    if n == 0 {
        lo = [0.0; 3];
        hi = [0.0; 3];
    }
    let pos_view = push_view(&mut bin, &pos_bytes, Some(34962));
    let uv_view = push_view(&mut bin, &uv_bytes, Some(34962));
    let mut accessors = vec![
        json!({"bufferView": pos_view, "componentType": FLOAT, "count": n, "type": "VEC3",
               "min": lo, "max": hi}),
        json!({"bufferView": uv_view, "componentType": FLOAT, "count": n, "type": "VEC2"}),
    ];
    let mut primitives = Vec::new();
    let mut materials = Vec::new();
    let mut textures = Vec::new();
    let mut images = Vec::new();
    for (p, (page, indices)) in mesh.pages.iter().zip(&page_indices).enumerate() {
        let png = encode_png(page, path)?;
        let image_view = push_view(&mut bin, &png, None);
        images.push(
            json!({"bufferView": image_view, "mimeType": "image/png", "name": format!("page{p}")}),
        );
        textures.push(json!({"source": p, "sampler": 0}));
        materials.push(json!({
            "name": format!("page{p}"),
            "pbrMetallicRoughness": {"baseColorTexture": {"index": p}, "metallicFactor": 0.0, "roughnessFactor": 1.0}
        }));
        if indices.is_empty() {
            continue;
        }
        let bytes: Vec<u8> = indices.iter().flat_map(|i| i.to_le_bytes()).collect();
        let view = push_view(&mut bin, &bytes, Some(34963));
        accessors.push(json!({"bufferView": view, "componentType": UNSIGNED_INT,
                              "count": indices.len(), "type": "SCALAR"}));
        primitives.push(json!({
            "attributes": {"POSITION": 0, "TEXCOORD_0": 1},
            "indices": accessors.len() - 1,
            "material": p,
            "mode": 4
        }));
    }
    let mut doc = json!({
        "asset": {"version": "2.0", "generator": "Cairn"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": primitives}],
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": bin.len()}],
    });
    if !materials.is_empty() {
        doc["materials"] = json!(materials);
        doc["textures"] = json!(textures);
        doc["images"] = json!(images);
        // Linear filtering with mipmaps; clamped, since charts never wrap.
        doc["samplers"] =
            json!([{"magFilter": 9729, "minFilter": 9987, "wrapS": 33071, "wrapT": 33071}]);
    }
    let mut json_bytes = serde_json::to_vec(&doc).map_err(|e| invalid(e.to_string()))?;
    json_bytes.resize(pad4(json_bytes.len()), b' ');
    let total = 12 + 8 + json_bytes.len() + 8 + bin.len();
    if total > u32::MAX as usize {
        return Err(invalid(format!("{total} bytes: too large for a GLB file")));
    }
    write_atomic(path, |w| {
        let io = |e| IoError::io(path, e);
        let mut header = Vec::with_capacity(20);
        for v in [MAGIC, 2, total as u32, json_bytes.len() as u32, CHUNK_JSON] {
            header.extend_from_slice(&v.to_le_bytes());
        }
        w.write_all(&header).map_err(io)?;
        w.write_all(&json_bytes).map_err(io)?;
        w.write_all(&(bin.len() as u32).to_le_bytes()).map_err(io)?;
        w.write_all(&CHUNK_BIN.to_le_bytes()).map_err(io)?;
        w.write_all(&bin).map_err(io)
    })
}

/// Reads a binary glTF file written by [`write_glb`] or another tool (triangle primitives with
/// `POSITION`, `TEXCOORD_0` and a base colour texture).
pub fn read_glb(path: &Path) -> Result<TexturedMesh, IoError> {
    let data = std::fs::read(path).map_err(|e| IoError::io(path, e))?;
    let bad = |offset: usize, message: String| IoError::Binary {
        path: path.to_path_buf(),
        offset: offset as u64,
        message,
    };
    let u32_at = |o: usize| -> Result<u32, IoError> {
        data.get(o..o + 4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .ok_or_else(|| bad(o, "the file ends early".into()))
    };
    if u32_at(0)? != MAGIC {
        return Err(bad(0, "not a binary glTF file (no glTF magic)".into()));
    }
    let version = u32_at(4)?;
    if version != 2 {
        return Err(bad(4, format!("glTF version {version}, expected 2")));
    }
    let total = u32_at(8)? as usize;
    if total != data.len() {
        return Err(bad(
            8,
            format!("the header says {total} bytes, the file has {}", data.len()),
        ));
    }
    let json_len = u32_at(12)? as usize;
    if u32_at(16)? != CHUNK_JSON {
        return Err(bad(16, "the first chunk is not JSON".into()));
    }
    if !json_len.is_multiple_of(4) || 20 + json_len > data.len() {
        return Err(bad(12, format!("bad JSON chunk length {json_len}")));
    }
    let doc: Value = serde_json::from_slice(&data[20..20 + json_len])
        .map_err(|e| bad(20, format!("bad JSON: {e}")))?;
    let bin_header = 20 + json_len;
    let bin: &[u8] = if bin_header < data.len() {
        let bin_len = u32_at(bin_header)? as usize;
        if u32_at(bin_header + 4)? != CHUNK_BIN {
            return Err(bad(bin_header + 4, "the second chunk is not BIN".into()));
        }
        if !bin_len.is_multiple_of(4) || bin_header + 8 + bin_len > data.len() {
            return Err(bad(bin_header, format!("bad BIN chunk length {bin_len}")));
        }
        &data[bin_header + 8..bin_header + 8 + bin_len]
    } else {
        &[]
    };
    let json_err = |message: String| bad(20, message);
    let get = |v: &Value, key: &str| -> Result<Value, IoError> {
        v.get(key)
            .cloned()
            .ok_or_else(|| json_err(format!("missing \"{key}\"")))
    };
    let index = |v: &Value, key: &str| -> Result<usize, IoError> {
        get(v, key)?
            .as_u64()
            .map(|i| i as usize)
            .ok_or_else(|| json_err(format!("\"{key}\" is not an index")))
    };
    let array = |key: &str| -> Vec<Value> {
        doc.get(key)
            .and_then(|v| v.as_array())
            .cloned()
            .unwrap_or_default()
    };
    let (views, accessors) = (array("bufferViews"), array("accessors"));
    let (materials, textures, images) = (array("materials"), array("textures"), array("images"));
    // The bytes of a buffer view (buffer 0, the BIN chunk, only).
    let view_bytes = |i: usize| -> Result<(&[u8], usize), IoError> {
        let v = views
            .get(i)
            .ok_or_else(|| json_err(format!("buffer view {i} does not exist")))?;
        if v.get("buffer").and_then(|b| b.as_u64()).unwrap_or(0) != 0 {
            return Err(json_err(format!(
                "buffer view {i}: only buffer 0 (BIN) is read"
            )));
        }
        let off = v.get("byteOffset").and_then(|b| b.as_u64()).unwrap_or(0) as usize;
        let len = index(v, "byteLength")?;
        let stride = v.get("byteStride").and_then(|b| b.as_u64()).unwrap_or(0) as usize;
        if off + len > bin.len() {
            return Err(json_err(format!(
                "buffer view {i} ({off} + {len} bytes) overruns the {}-byte BIN chunk",
                bin.len()
            )));
        }
        Ok((&bin[off..off + len], stride))
    };
    // An accessor's values as f64 rows of `width` components.
    let read_accessor = |i: usize, want: &str| -> Result<Vec<f64>, IoError> {
        let a = accessors
            .get(i)
            .ok_or_else(|| json_err(format!("accessor {i} does not exist")))?;
        let ty = get(a, "type")?;
        let width = match ty.as_str() {
            Some("SCALAR") => 1,
            Some("VEC2") => 2,
            Some("VEC3") => 3,
            _ => return Err(json_err(format!("accessor {i}: unsupported type {ty}"))),
        };
        if ty.as_str() != Some(want) {
            return Err(json_err(format!("accessor {i} is {ty}, expected {want}")));
        }
        let ct = get(a, "componentType")?.as_u64().unwrap_or(0);
        let size = match ct {
            FLOAT | UNSIGNED_INT => 4,
            UNSIGNED_SHORT => 2,
            UNSIGNED_BYTE => 1,
            _ => return Err(json_err(format!("accessor {i}: component type {ct}"))),
        };
        let count = index(a, "count")?;
        let (bytes, stride) = view_bytes(index(a, "bufferView")?)?;
        let off = a.get("byteOffset").and_then(|b| b.as_u64()).unwrap_or(0) as usize;
        let elem = width * size;
        let stride = if stride == 0 { elem } else { stride };
        if count > 0 && off + (count - 1) * stride + elem > bytes.len() {
            return Err(json_err(format!(
                "accessor {i}: {count} elements overrun their buffer view"
            )));
        }
        let mut out = Vec::with_capacity(count * width);
        for e in 0..count {
            for c in 0..width {
                let o = off + e * stride + c * size;
                let b = &bytes[o..o + size];
                out.push(match ct {
                    FLOAT => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
                    UNSIGNED_INT => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
                    UNSIGNED_SHORT => u16::from_le_bytes([b[0], b[1]]) as f64,
                    _ => b[0] as f64,
                });
            }
        }
        Ok(out)
    };

    let mut mesh = TexturedMesh::default();
    let mut page_of_image: HashMap<usize, u32> = HashMap::new();
    let mut base_of: HashMap<(usize, usize), u32> = HashMap::new();
    let meshes = array("meshes");
    for (mi, m) in meshes.iter().enumerate() {
        let prims = m
            .get("primitives")
            .and_then(|p| p.as_array())
            .cloned()
            .unwrap_or_default();
        for (pi, prim) in prims.iter().enumerate() {
            let what = format!("mesh {mi} primitive {pi}");
            if prim.get("mode").and_then(|v| v.as_u64()).unwrap_or(4) != 4 {
                return Err(json_err(format!("{what}: only triangles are read")));
            }
            let attrs = get(prim, "attributes")?;
            let pa = index(&attrs, "POSITION")?;
            let ta = index(&attrs, "TEXCOORD_0")?;
            let base = match base_of.get(&(pa, ta)) {
                Some(&b) => b,
                None => {
                    let pos = read_accessor(pa, "VEC3")?;
                    let uv = read_accessor(ta, "VEC2")?;
                    if pos.len() / 3 != uv.len() / 2 {
                        return Err(json_err(format!(
                            "{what}: {} positions but {} texture coordinates",
                            pos.len() / 3,
                            uv.len() / 2
                        )));
                    }
                    let b = mesh.positions.len() as u32;
                    mesh.positions
                        .extend(pos.chunks(3).map(|p| [p[0], p[1], p[2]]));
                    mesh.uvs
                        .extend(uv.chunks(2).map(|t| [t[0] as f32, (1.0 - t[1]) as f32]));
                    base_of.insert((pa, ta), b);
                    b
                }
            };
            let count = mesh.positions.len() as u32 - base;
            let indices = read_accessor(index(prim, "indices")?, "SCALAR")?;
            if indices.len() % 3 != 0 {
                return Err(json_err(format!(
                    "{what}: {} indices, not triangles",
                    indices.len()
                )));
            }
            // Material → texture → image → page.
            let mat = index(prim, "material")?;
            let tex = materials
                .get(mat)
                .and_then(|m| m.pointer("/pbrMetallicRoughness/baseColorTexture/index"))
                .and_then(|v| v.as_u64())
                .ok_or_else(|| {
                    json_err(format!("{what}: material {mat} has no base colour texture"))
                })? as usize;
            let img = textures
                .get(tex)
                .and_then(|t| t.get("source"))
                .and_then(|v| v.as_u64())
                .ok_or_else(|| json_err(format!("texture {tex} has no source image")))?
                as usize;
            let page = match page_of_image.get(&img) {
                Some(&p) => p,
                None => {
                    let im = images
                        .get(img)
                        .ok_or_else(|| json_err(format!("image {img} does not exist")))?;
                    let (bytes, _) = view_bytes(index(im, "bufferView")?)?;
                    let decoded: TexturePage = decode_page(bytes, path)?;
                    mesh.pages.push(decoded);
                    let p = (mesh.pages.len() - 1) as u32;
                    page_of_image.insert(img, p);
                    p
                }
            };
            for tri in indices.chunks(3) {
                let mut f = [0u32; 3];
                for k in 0..3 {
                    let i = tri[k] as u32;
                    if i >= count {
                        return Err(json_err(format!(
                            "{what}: index {i} out of {count} vertices"
                        )));
                    }
                    f[k] = base + i;
                }
                mesh.faces.push(f);
                mesh.face_uvs.push(f);
                mesh.face_pages.push(page);
            }
        }
    }
    mesh.check().map_err(|message| IoError::Invalid {
        path: path.to_path_buf(),
        message,
    })?;
    Ok(mesh)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::obj::tests::sample_mesh;

    #[test]
    fn glb_round_trip_keeps_corners_and_pages() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.glb");
        let mesh = sample_mesh();
        write_glb(&path, &mesh).unwrap();
        let back = read_glb(&path).unwrap();
        assert_eq!(back.pages, mesh.pages);
        assert_eq!(back.faces.len(), mesh.faces.len());
        // Faces come back grouped by page, in order within a page.
        let mut order: Vec<usize> = (0..mesh.faces.len()).collect();
        order.sort_by_key(|&f| mesh.face_pages[f]);
        for (g, &f) in order.iter().enumerate() {
            assert_eq!(back.face_pages[g], mesh.face_pages[f]);
            for k in 0..3 {
                let p = mesh.positions[mesh.faces[f][k] as usize];
                let q = back.positions[back.faces[g][k] as usize];
                for a in 0..3 {
                    assert_eq!(q[a], p[a] as f32 as f64);
                }
                let t = mesh.uvs[mesh.face_uvs[f][k] as usize];
                let u = back.uvs[back.face_uvs[g][k] as usize];
                assert!((t[0] - u[0]).abs() < 1e-6 && (t[1] - u[1]).abs() < 1e-6);
            }
        }
        // A vertex with two texture coordinates is split, the others are shared.
        let pairs: std::collections::HashSet<(u32, u32)> = mesh
            .faces
            .iter()
            .zip(&mesh.face_uvs)
            .flat_map(|(f, t)| (0..3).map(move |k| (f[k], t[k])))
            .collect();
        assert_eq!(back.positions.len(), pairs.len());
    }

    #[test]
    fn glb_header_and_chunks_are_aligned() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.glb");
        write_glb(&path, &sample_mesh()).unwrap();
        let d = std::fs::read(&path).unwrap();
        let u = |o: usize| u32::from_le_bytes([d[o], d[o + 1], d[o + 2], d[o + 3]]) as usize;
        assert_eq!(&d[0..4], b"glTF");
        assert_eq!(u(4), 2);
        assert_eq!(u(8), d.len());
        assert_eq!(d.len() % 4, 0);
        let json_len = u(12);
        assert_eq!(json_len % 4, 0);
        assert_eq!(&d[16..20], b"JSON");
        let bin_at = 20 + json_len;
        assert_eq!(&d[bin_at + 4..bin_at + 8], b"BIN\0");
        assert_eq!(u(bin_at) % 4, 0);
        assert_eq!(bin_at + 8 + u(bin_at), d.len());
        let doc: Value = serde_json::from_slice(&d[20..20 + json_len]).unwrap();
        assert_eq!(doc["asset"]["version"], "2.0");
        assert_eq!(doc["meshes"][0]["primitives"].as_array().unwrap().len(), 2);
        assert_eq!(doc["images"][0]["mimeType"], "image/png");
        for v in doc["bufferViews"].as_array().unwrap() {
            assert_eq!(v["byteOffset"].as_u64().unwrap() % 4, 0);
        }
        let pos = &doc["accessors"][0];
        assert_eq!(pos["max"][2].as_f64().unwrap(), 1e10f32 as f64);
        assert_eq!(pos["min"][0].as_f64().unwrap(), -2.5e-7f32 as f64);
    }

    #[test]
    fn corrupt_glb_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.glb");
        write_glb(&path, &sample_mesh()).unwrap();
        let good = std::fs::read(&path).unwrap();
        let mut truncated = good.clone();
        truncated.truncate(good.len() - 8);
        std::fs::write(&path, &truncated).unwrap();
        assert!(read_glb(&path).unwrap_err().to_string().contains("byte 8"));
        let mut magic = good.clone();
        magic[0] = b'x';
        std::fs::write(&path, &magic).unwrap();
        assert!(read_glb(&path).unwrap_err().to_string().contains("magic"));
        // An index past the vertices: rewrite the last index of the last primitive.
        let json_len = u32::from_le_bytes([good[12], good[13], good[14], good[15]]) as usize;
        let doc: Value = serde_json::from_slice(&good[20..20 + json_len]).unwrap();
        let acc = doc["meshes"][0]["primitives"][1]["indices"]
            .as_u64()
            .unwrap() as usize;
        let view = doc["accessors"][acc]["bufferView"].as_u64().unwrap() as usize;
        let off = doc["bufferViews"][view]["byteOffset"].as_u64().unwrap() as usize;
        let at = 20 + json_len + 8 + off;
        let mut bad_index = good.clone();
        bad_index[at..at + 4].copy_from_slice(&1000u32.to_le_bytes());
        std::fs::write(&path, &bad_index).unwrap();
        assert!(
            read_glb(&path)
                .unwrap_err()
                .to_string()
                .contains("index 1000")
        );
    }
}
