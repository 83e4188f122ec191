//! PLY: round trips in both encodings, files from other tools, and bad input.

use cairn_io::IoError;
use cairn_io::ply::{PlyEncoding, PlyOptions, PointCloud, read_ply, write_ply};

fn cloud(normals: bool, colors: bool) -> PointCloud {
    let n = 50;
    PointCloud {
        positions: (0..n)
            .map(|i| [i as f64 * 0.25, -(i as f64) * 1.5, 1e3 + i as f64 / 8.0])
            .collect(),
        normals: normals.then(|| {
            (0..n)
                .map(|i| [0.0, (i as f32).cos(), (i as f32).sin()])
                .collect()
        }),
        colors: colors.then(|| (0..n).map(|i| [i as u8, 255 - i as u8, 7]).collect()),
    }
}

#[test]
fn round_trips_in_both_encodings() {
    let tmp = tempfile::tempdir().unwrap();
    for encoding in [PlyEncoding::Ascii, PlyEncoding::BinaryLittleEndian] {
        for double_positions in [false, true] {
            for (normals, colors) in [(false, false), (true, false), (false, true), (true, true)] {
                let c = cloud(normals, colors);
                let path = tmp.path().join("c.ply");
                write_ply(
                    &path,
                    &c,
                    PlyOptions {
                        encoding,
                        double_positions,
                    },
                )
                .unwrap();
                // The values are exact in f32, so both position types give them back.
                assert_eq!(
                    read_ply(&path).unwrap(),
                    c,
                    "{encoding:?} {double_positions} {normals} {colors}"
                );
            }
        }
    }
}

#[test]
fn reads_other_tools_files() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("o.ply");
    // ASCII with CRLF, float colours in [0, 1], an extra property, and a face element after the vertices.
    let text = "ply\r\nformat ascii 1.0\r\ncomment made by hand\r\nelement vertex 2\r\nproperty double x\r\nproperty double y\r\n\
property double z\r\nproperty float intensity\r\nproperty float r\r\nproperty float g\r\nproperty float b\r\n\
element face 1\r\nproperty list uchar int vertex_indices\r\nend_header\r\n1 2 3 0.5 1 0 0.5\r\n-1 -2 -3 0.1 0 1 0\r\n3 0 1 1\r\n";
    std::fs::write(&path, text).unwrap();
    let c = read_ply(&path).unwrap();
    assert_eq!(c.positions, vec![[1.0, 2.0, 3.0], [-1.0, -2.0, -3.0]]);
    assert_eq!(c.colors, Some(vec![[255, 0, 128], [0, 255, 0]]));
    assert!(c.normals.is_none());

    // Big-endian binary with a face element before the vertices.
    let mut b = b"ply\nformat binary_big_endian 1.0\nelement face 1\nproperty list uchar int vertex_indices\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n".to_vec();
    b.push(2);
    b.extend(5i32.to_be_bytes());
    b.extend(6i32.to_be_bytes());
    for v in [1.5f32, -2.0, 8.0] {
        b.extend(v.to_be_bytes());
    }
    b.extend([1, 2, 3]);
    std::fs::write(&path, &b).unwrap();
    let c = read_ply(&path).unwrap();
    assert_eq!(c.positions, vec![[1.5, -2.0, 8.0]]);
    assert_eq!(c.colors, Some(vec![[1, 2, 3]]));
}

fn read_err(bytes: &[u8]) -> IoError {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("bad.ply");
    std::fs::write(&path, bytes).unwrap();
    read_ply(&path).unwrap_err()
}

#[test]
fn bad_headers_name_the_line() {
    let cases: [(&[u8], usize, &str); 5] = [
        (b"plx\nformat ascii 1.0\nend_header\n", 1, "magic"),
        (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n", 5, "end_header"),
        (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty half x\nend_header\n", 4, "unknown property type"),
        (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n", 6, "lacks one of x, y, z"),
        (b"ply\nformat ascii 2.0x\nelement vertex one\nend_header\n", 3, "expected a count"),
    ];
    for (bytes, want_line, want) in cases {
        match read_err(bytes) {
            IoError::Text { line, message, .. } => {
                assert_eq!(line, want_line, "{message}");
                assert!(message.contains(want), "{message}");
            }
            other => panic!("{other:?}"),
        }
    }
}

#[test]
fn bad_bodies_name_the_line_or_byte() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("c.ply");
    write_ply(&path, &cloud(true, true), PlyOptions::default()).unwrap();
    let good = std::fs::read(&path).unwrap();
    match read_err(&good[..good.len() - 2]) {
        IoError::Binary {
            offset, message, ..
        } => {
            assert!(
                offset > 0 && (message.contains("the file ends") || message.contains("cannot fit")),
                "{message}"
            )
        }
        other => panic!("{other:?}"),
    }
    let ascii = b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n4 five 6\n";
    match read_err(ascii) {
        IoError::Text { line, message, .. } => {
            assert_eq!(line, 9);
            assert!(
                message.contains("vertex 1") && message.contains("five"),
                "{message}"
            );
        }
        other => panic!("{other:?}"),
    }
    let nan = b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 nan 3\n";
    assert!(read_err(nan).to_string().contains("not finite"));
    let short = b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n";
    assert!(read_err(short).to_string().contains("ends before vertex 1"));
}

#[test]
fn refuses_to_write_bad_clouds() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("c.ply");
    let mut c = cloud(false, true);
    c.positions[3][1] = f64::INFINITY;
    assert!(write_ply(&path, &c, PlyOptions::default()).is_err());
    let mut c = cloud(false, true);
    c.colors.as_mut().unwrap().pop();
    assert!(write_ply(&path, &c, PlyOptions::default()).is_err());
    assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 0);
}

#[test]
fn writes_colmaps_fused_ply_layout() {
    // COLMAP's fused.ply: x y z (float), nx ny nz (float), red green blue (uchar), in this order.
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("fused.ply");
    let c = cloud(true, true);
    write_ply(&path, &c, PlyOptions::default()).unwrap();
    assert_eq!(read_ply(&path).unwrap(), c);
    let bytes = std::fs::read(&path).unwrap();
    let end = b"end_header\n";
    let body = bytes.windows(end.len()).position(|w| w == end).unwrap() + end.len();
    let header = std::str::from_utf8(&bytes[..body]).unwrap();
    let properties: Vec<&str> = header
        .lines()
        .filter_map(|l| l.strip_prefix("property "))
        .collect();
    assert_eq!(
        properties,
        [
            "float x",
            "float y",
            "float z",
            "float nx",
            "float ny",
            "float nz",
            "uchar red",
            "uchar green",
            "uchar blue"
        ]
    );
    // 27 bytes per vertex; the first one's fields in that order.
    assert_eq!(bytes.len() - body, 27 * c.len());
    let f =
        |k: usize| f32::from_le_bytes(bytes[body + 4 * k..body + 4 * k + 4].try_into().unwrap());
    let p = c.positions[0].map(|v| v as f32);
    assert_eq!([f(0), f(1), f(2)], p);
    assert_eq!([f(3), f(4), f(5)], c.normals.as_ref().unwrap()[0]);
    assert_eq!(bytes[body + 24..body + 27], c.colors.as_ref().unwrap()[0]);
}

fn mesh() -> cairn_io::mesh::TriangleMesh {
    let c = cloud(true, true);
    let n = c.len() as u32;
    cairn_io::mesh::TriangleMesh {
        positions: c.positions,
        normals: c.normals,
        colors: c.colors,
        faces: (0..n - 2).map(|i| [i, i + 1, (i + 2) % n]).collect(),
    }
}

#[test]
fn meshes_round_trip_in_both_encodings() {
    use cairn_io::ply::{read_mesh_ply, write_mesh_ply};
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("m.ply");
    for encoding in [PlyEncoding::Ascii, PlyEncoding::BinaryLittleEndian] {
        let m = mesh();
        write_mesh_ply(
            &path,
            &m,
            PlyOptions {
                encoding,
                double_positions: false,
            },
        )
        .unwrap();
        assert_eq!(read_mesh_ply(&path).unwrap(), m, "{encoding:?}");
        // A mesh file is still a cloud to the cloud reader.
        assert_eq!(read_ply(&path).unwrap().len(), m.positions.len());
    }
}

#[test]
fn reads_polygons_and_colmaps_mesh_layout() {
    use cairn_io::ply::read_mesh_ply;
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("q.ply");
    // COLMAP's meshers name the list `vertex_index`; a quad becomes two triangles; the face element may
    // carry other properties.
    let text = "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n\
element face 1\nproperty uchar flags\nproperty list uchar int vertex_index\nend_header\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n7 4 0 1 2 3\n";
    std::fs::write(&path, text).unwrap();
    let m = read_mesh_ply(&path).unwrap();
    assert_eq!(m.faces, vec![[0, 1, 2], [0, 2, 3]]);
    assert_eq!(m.positions.len(), 4);
}

#[test]
fn bad_meshes_are_named() {
    use cairn_io::ply::{read_mesh_ply, write_mesh_ply};
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("b.ply");
    let head = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n";
    let cases = [
        (
            format!("{head}end_header\n0 0 0\n1 0 0\n0 1 0\n"),
            "no face element",
        ),
        (
            format!(
                "{head}element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 3\n"
            ),
            "refers to vertex",
        ),
        (
            format!(
                "{head}element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n2 0 1\n"
            ),
            ":13: face 0 has 2 vertices",
        ),
        (
            format!(
                "{head}element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 -2\n"
            ),
            "-2 is not a vertex index",
        ),
    ];
    for (text, expected) in cases {
        std::fs::write(&path, &text).unwrap();
        let message = read_mesh_ply(&path).unwrap_err().to_string();
        assert!(message.contains(expected), "{message:?} lacks {expected:?}");
    }
    // A binary file that claims more faces than its bytes hold is refused before allocating.
    let mut bytes = b"ply\nformat binary_little_endian 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\nelement face 4000000000\nproperty list uchar int vertex_indices\nend_header\n".to_vec();
    bytes.extend_from_slice(&[3, 0, 0, 0, 0]);
    std::fs::write(&path, &bytes).unwrap();
    let message = read_mesh_ply(&path).unwrap_err().to_string();
    assert!(message.contains("cannot fit"), "{message}");
    // Writing a mesh whose faces point past its vertices is refused, and nothing is left behind.
    let mut m = mesh();
    m.faces.push([0, 1, 999]);
    let out = tmp.path().join("w.ply");
    assert!(write_mesh_ply(&out, &m, PlyOptions::default()).is_err());
    assert!(!out.exists());
}
