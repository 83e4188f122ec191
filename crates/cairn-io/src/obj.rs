//! Wavefront OBJ with an MTL library and PNG pages, the textured-mesh format MeshLab, Blender and
//! OpenMVS read.
//!
//! [`write_obj`] writes `NAME.obj`, `NAME.mtl` and `NAME_page0.png`, `NAME_page1.png`, … beside it, each
//! atomically. The OBJ holds `mtllib NAME.mtl`, the positions (`v`, full `f64` precision), the texture
//! coordinates (`vt`, OBJ's `v` = 0 at the page's bottom, as in [`TexturedMesh`]) and the faces
//! (`f v/vt v/vt v/vt`, 1-based) in their order, with a `usemtl pageN` wherever the page changes; OBJ
//! indexes positions and texture coordinates separately, so nothing is duplicated.
//!
//! [`read_obj`] reads such files back (and those of other tools: polygons are fanned into triangles,
//! negative indices count from the end, normals and groups are ignored), validating every number and
//! index and naming the file and line. Every face needs texture coordinates and a material with a
//! `map_Kd` image; pages are numbered in the MTL's order of materials with an image.

use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use image::ImageEncoder;

use crate::mesh::{TexturePage, TexturedMesh};
use crate::{IoError, write_atomic};

/// The file names of a textured OBJ written at `path`: the MTL and each page's PNG (beside `path`).
pub fn obj_companion_paths(path: &Path, num_pages: usize) -> (PathBuf, Vec<PathBuf>) {
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "mesh".into());
    let dir = path.parent().unwrap_or(Path::new(""));
    let mtl = dir.join(format!("{stem}.mtl"));
    let pages = (0..num_pages)
        .map(|i| dir.join(format!("{stem}_page{i}.png")))
        .collect();
    (mtl, pages)
}

/// Encodes an RGB page as PNG bytes.
pub(crate) fn encode_png(page: &TexturePage, path: &Path) -> Result<Vec<u8>, IoError> {
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(
            &page.rgb,
            page.width,
            page.height,
            image::ExtendedColorType::Rgb8,
        )
        .map_err(|e| IoError::Invalid {
            path: path.to_path_buf(),
            message: format!("cannot encode the page as PNG: {e}"),
        })?;
    Ok(out)
}

/// Writes `mesh` as `path` (OBJ) with its MTL and PNG pages beside it, each file atomically.
pub fn write_obj(path: &Path, mesh: &TexturedMesh) -> Result<(), IoError> {
    mesh.check().map_err(|message| IoError::Invalid {
        path: path.to_path_buf(),
        message,
    })?;
    if let Some(i) = mesh
        .uvs
        .iter()
        .position(|t| !t.iter().all(|v| v.is_finite()))
    {
        return Err(IoError::Invalid {
            path: path.to_path_buf(),
            message: format!("texture coordinate {i} is not finite"),
        });
    }
    let (mtl_path, page_paths) = obj_companion_paths(path, mesh.pages.len());
    let file_name = |p: &Path| {
        p.file_name()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default()
    };
    for (page, page_path) in mesh.pages.iter().zip(&page_paths) {
        let png = encode_png(page, page_path)?;
        write_atomic(page_path, |w| {
            w.write_all(&png).map_err(|e| IoError::io(page_path, e))
        })?;
    }
    write_atomic(&mtl_path, |w| {
        let io = |e| IoError::io(&mtl_path, e);
        writeln!(w, "# written by Cairn").map_err(io)?;
        for (i, page_path) in page_paths.iter().enumerate() {
            write!(
                w,
                "\nnewmtl page{i}\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nd 1\nillum 1\nmap_Kd {}\n",
                file_name(page_path)
            )
            .map_err(io)?;
        }
        Ok(())
    })?;
    write_atomic(path, |w| {
        let io = |e| IoError::io(path, e);
        writeln!(w, "# written by Cairn").map_err(io)?;
        writeln!(w, "mtllib {}", file_name(&mtl_path)).map_err(io)?;
        // `{}` on floats prints the shortest text that reads back to the same value.
        for p in &mesh.positions {
            writeln!(w, "v {} {} {}", p[0], p[1], p[2]).map_err(io)?;
        }
        for t in &mesh.uvs {
            writeln!(w, "vt {} {}", t[0], t[1]).map_err(io)?;
        }
        let mut page = u32::MAX;
        for ((f, t), &p) in mesh.faces.iter().zip(&mesh.face_uvs).zip(&mesh.face_pages) {
            if p != page {
                writeln!(w, "usemtl page{p}").map_err(io)?;
                page = p;
            }
            writeln!(
                w,
                "f {}/{} {}/{} {}/{}",
                f[0] + 1,
                t[0] + 1,
                f[1] + 1,
                t[1] + 1,
                f[2] + 1,
                t[2] + 1
            )
            .map_err(io)?;
        }
        Ok(())
    })
}

/// Reads a textured OBJ, its MTL library and the page images it names.
pub fn read_obj(path: &Path) -> Result<TexturedMesh, IoError> {
    let text = std::fs::read_to_string(path).map_err(|e| IoError::io(path, e))?;
    let err = |line: usize, message: String| IoError::Text {
        path: path.to_path_buf(),
        line,
        message,
    };
    let dir = path.parent().unwrap_or(Path::new(""));
    let mut mesh = TexturedMesh::default();
    let mut materials: HashMap<String, u32> = HashMap::new();
    let mut current: Option<u32> = None;
    let mut current_name = String::new();

    for (i, raw) in text.lines().enumerate() {
        let line_no = i + 1;
        let line = raw.split('#').next().unwrap_or("").trim();
        let mut tok = line.split_whitespace();
        let Some(key) = tok.next() else { continue };
        match key {
            "v" => {
                let mut p = [0f64; 3];
                for (k, v) in p.iter_mut().enumerate() {
                    *v = parse_num(tok.next(), line_no, &err, k, "v")?;
                }
                if !p.iter().all(|v| v.is_finite()) {
                    return Err(err(line_no, format!("vertex {p:?} is not finite")));
                }
                mesh.positions.push(p);
            }
            "vt" => {
                let u = parse_num(tok.next(), line_no, &err, 0, "vt")?;
                let v = parse_num(tok.next(), line_no, &err, 1, "vt")?;
                if !(u.is_finite() && v.is_finite()) {
                    return Err(err(line_no, "texture coordinate is not finite".into()));
                }
                mesh.uvs.push([u as f32, v as f32]);
            }
            "f" => {
                let page = current.ok_or_else(|| {
                    if current_name.is_empty() {
                        err(line_no, "face before any usemtl".into())
                    } else {
                        err(
                            line_no,
                            format!("material {current_name:?} has no map_Kd image"),
                        )
                    }
                })?;
                let mut corners: Vec<(u32, u32)> = Vec::with_capacity(4);
                for c in tok {
                    let mut parts = c.split('/');
                    let v = resolve(parts.next(), mesh.positions.len(), line_no, &err, "vertex")?;
                    let t = match parts.next() {
                        Some(s) if !s.is_empty() => {
                            resolve(Some(s), mesh.uvs.len(), line_no, &err, "texture coordinate")?
                        }
                        _ => {
                            return Err(err(
                                line_no,
                                format!("corner {c:?} has no texture coordinate"),
                            ));
                        }
                    };
                    corners.push((v, t));
                }
                if corners.len() < 3 {
                    return Err(err(
                        line_no,
                        format!("a face needs 3 corners, found {}", corners.len()),
                    ));
                }
                for k in 1..corners.len() - 1 {
                    let (a, b, c) = (corners[0], corners[k], corners[k + 1]);
                    mesh.faces.push([a.0, b.0, c.0]);
                    mesh.face_uvs.push([a.1, b.1, c.1]);
                    mesh.face_pages.push(page);
                }
            }
            "usemtl" => {
                current_name = tok.collect::<Vec<_>>().join(" ");
                current = materials.get(&current_name).copied();
                if current.is_none() && !materials.is_empty() {
                    return Err(err(
                        line_no,
                        format!("material {current_name:?} is not in the library or has no image"),
                    ));
                }
            }
            "mtllib" => {
                let name = tok.collect::<Vec<_>>().join(" ");
                let mtl_path = dir.join(&name);
                read_mtl(&mtl_path, &mut materials, &mut mesh.pages)?;
            }
            _ => {} // vn, o, g, s, l, …: not needed for a textured surface
        }
    }
    mesh.check().map_err(|message| IoError::Invalid {
        path: path.to_path_buf(),
        message,
    })?;
    Ok(mesh)
}

fn parse_num(
    s: Option<&str>,
    line: usize,
    err: &impl Fn(usize, String) -> IoError,
    index: usize,
    what: &str,
) -> Result<f64, IoError> {
    let s = s.ok_or_else(|| err(line, format!("{what}: missing value {}", index + 1)))?;
    s.parse::<f64>()
        .map_err(|_| err(line, format!("{what}: {s:?} is not a number")))
}

/// A 1-based (or negative, from the end) OBJ index into `len` items, as a 0-based index.
fn resolve(
    s: Option<&str>,
    len: usize,
    line: usize,
    err: &impl Fn(usize, String) -> IoError,
    what: &str,
) -> Result<u32, IoError> {
    let s = s.unwrap_or("");
    let i: i64 = s
        .parse()
        .map_err(|_| err(line, format!("{what} index {s:?} is not an integer")))?;
    let idx = if i > 0 { i - 1 } else { len as i64 + i };
    if i == 0 || idx < 0 || idx >= len as i64 {
        return Err(err(
            line,
            format!("{what} index {i} is out of range (1..={len} defined so far)"),
        ));
    }
    Ok(idx as u32)
}

/// Reads an MTL library: every material with a `map_Kd` becomes a page (its image loaded).
fn read_mtl(
    path: &Path,
    materials: &mut HashMap<String, u32>,
    pages: &mut Vec<TexturePage>,
) -> Result<(), IoError> {
    let text = std::fs::read_to_string(path).map_err(|e| IoError::io(path, e))?;
    let dir = path.parent().unwrap_or(Path::new(""));
    let mut name: Option<String> = None;
    for (i, raw) in text.lines().enumerate() {
        let line = raw.split('#').next().unwrap_or("").trim();
        let mut tok = line.split_whitespace();
        match tok.next() {
            Some("newmtl") => name = Some(tok.collect::<Vec<_>>().join(" ")),
            Some("map_Kd") => {
                let Some(mat) = name.clone() else {
                    return Err(IoError::Text {
                        path: path.to_path_buf(),
                        line: i + 1,
                        message: "map_Kd before any newmtl".into(),
                    });
                };
                // Options (`-s 1 1 1`, …) come first; the file name is the last token.
                let file = tok.next_back().ok_or_else(|| IoError::Text {
                    path: path.to_path_buf(),
                    line: i + 1,
                    message: "map_Kd without a file name".into(),
                })?;
                let page = read_png_page(&dir.join(file))?;
                materials.insert(mat, pages.len() as u32);
                pages.push(page);
            }
            _ => {}
        }
    }
    Ok(())
}

/// Reads an image file as an RGB page.
pub(crate) fn read_png_page(path: &Path) -> Result<TexturePage, IoError> {
    let bytes = std::fs::read(path).map_err(|e| IoError::io(path, e))?;
    decode_page(&bytes, path)
}

pub(crate) fn decode_page(bytes: &[u8], path: &Path) -> Result<TexturePage, IoError> {
    let img = image::ImageReader::new(std::io::Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| IoError::io(path, e))?
        .decode()
        .map_err(|e| IoError::Invalid {
            path: path.to_path_buf(),
            message: format!("cannot decode the image: {e}"),
        })?
        .to_rgb8();
    Ok(TexturePage {
        width: img.width(),
        height: img.height(),
        rgb: img.into_raw(),
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    pub(crate) fn sample_mesh() -> TexturedMesh {
        let page = |w: u32, h: u32, seed: u8| TexturePage {
            width: w,
            height: h,
            rgb: (0..w * h * 3)
                .map(|i| (i as u8).wrapping_mul(31).wrapping_add(seed))
                .collect(),
        };
        TexturedMesh {
            positions: vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [1.0, 1.0, 0.1234567890123],
                [-2.5e-7, 3.0, 1e10],
            ],
            faces: vec![[0, 1, 2], [1, 3, 2], [2, 3, 4]],
            uvs: vec![
                [0.0, 0.0],
                [1.0, 0.0],
                [0.0, 1.0],
                [0.3, 0.7],
                [0.123_456_7, 0.5],
            ],
            face_uvs: vec![[0, 1, 2], [1, 3, 2], [2, 3, 4]],
            face_pages: vec![0, 1, 0],
            pages: vec![page(8, 4, 1), page(3, 5, 7)],
        }
    }

    #[test]
    fn obj_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("model.obj");
        let mesh = sample_mesh();
        write_obj(&path, &mesh).unwrap();
        assert!(dir.path().join("model.mtl").exists());
        assert!(dir.path().join("model_page1.png").exists());
        let back = read_obj(&path).unwrap();
        assert_eq!(back, mesh);
        // Only the three files and the OBJ: no temporary files left behind.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 4);
    }

    #[test]
    fn obj_errors_name_the_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.obj");
        write_obj(&path, &sample_mesh()).unwrap();
        let good = std::fs::read_to_string(&path).unwrap();
        let cases = [
            ("f 1/1 2/2 9/3", "vertex index 9"),
            ("f 1/1 2/2 3/99", "texture coordinate index 99"),
            ("f 1 2 3", "no texture coordinate"),
            ("v 1 x 3", "not a number"),
            ("f 1/1 2/2", "3 corners"),
        ];
        for (bad, expected) in cases {
            let text = format!("{good}{bad}\n");
            std::fs::write(&path, &text).unwrap();
            let line = text.lines().count();
            let e = read_obj(&path).unwrap_err();
            let msg = e.to_string();
            assert!(msg.contains(expected), "{bad}: {msg}");
            assert!(msg.contains(&format!("m.obj:{line}:")), "{bad}: {msg}");
        }
        std::fs::write(&path, "v 0 0 0\nvt 0 0\nf 1/1 1/1 1/1\n").unwrap();
        assert!(read_obj(&path).unwrap_err().to_string().contains("usemtl"));
        // An inconsistent mesh is not written.
        let mut bad = sample_mesh();
        bad.face_pages[0] = 5;
        assert!(write_obj(&path, &bad).is_err());
    }
}
