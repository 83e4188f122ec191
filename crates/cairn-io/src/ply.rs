//! PLY point clouds and triangle meshes (Turk 1994): `ascii` and `binary_little_endian` written, those
//! and `binary_big_endian` read.
//!
//! The vertex element carries `x y z` (written as `float`, like COLMAP and most tools, or `double` when
//! asked), optional normals `nx ny nz` (`float`) and colours `red green blue` (`uchar`). Readers accept any
//! scalar type for these, ignore other properties and elements, and name the line (header, ASCII) or
//! byte (binary) of what is wrong. Meshes add a `face` element (a list of vertex indices per face;
//! polygons are read as triangle fans). Files open in MeshLab, CloudCompare, Blender and Open3D.

use std::io::Write;
use std::path::Path;

use cairn_scene::Reconstruction;

use crate::mesh::TriangleMesh;

use crate::{IoError, write_atomic};

/// Points with optional per-point normals and colours (each `None` or as long as `positions`).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PointCloud {
    pub positions: Vec<[f64; 3]>,
    pub normals: Option<Vec<[f32; 3]>>,
    pub colors: Option<Vec<[u8; 3]>>,
}

impl PointCloud {
    /// The 3-D points of a model with their colours.
    pub fn from_reconstruction(rec: &Reconstruction) -> Self {
        let (positions, colors) = rec
            .points3d()
            .map(|(_, p)| ([p.xyz.x, p.xyz.y, p.xyz.z], p.color))
            .unzip();
        Self {
            positions,
            normals: None,
            colors: Some(colors),
        }
    }

    pub fn len(&self) -> usize {
        self.positions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }
}

/// How the body is encoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PlyEncoding {
    Ascii,
    BinaryLittleEndian,
}

/// Writer options. The default: binary little-endian, `float` positions.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PlyOptions {
    pub encoding: PlyEncoding,
    /// Write positions as `double` (keeps full precision far from the origin, e.g. geo-referenced scenes).
    pub double_positions: bool,
}

impl Default for PlyOptions {
    fn default() -> Self {
        Self {
            encoding: PlyEncoding::BinaryLittleEndian,
            double_positions: false,
        }
    }
}

/// Writes `cloud` to `path` atomically.
pub fn write_ply(path: &Path, cloud: &PointCloud, options: PlyOptions) -> Result<(), IoError> {
    write_elements(
        path,
        Vertices {
            positions: &cloud.positions,
            normals: cloud.normals.as_deref(),
            colors: cloud.colors.as_deref(),
        },
        None,
        options,
    )
}

/// Writes `mesh` to `path` atomically: its vertices (with their normals and colours) and a `face` element
/// (`property list uchar int vertex_indices`), as MeshLab, Blender, Open3D and COLMAP's meshers read it.
pub fn write_mesh_ply(
    path: &Path,
    mesh: &TriangleMesh,
    options: PlyOptions,
) -> Result<(), IoError> {
    let invalid = |message: String| IoError::Invalid {
        path: path.to_path_buf(),
        message,
    };
    mesh.check().map_err(invalid)?;
    if mesh.positions.len() > i32::MAX as usize {
        return Err(invalid(format!(
            "{} vertices: more than a PLY int index holds",
            mesh.positions.len()
        )));
    }
    write_elements(
        path,
        Vertices {
            positions: &mesh.positions,
            normals: mesh.normals.as_deref(),
            colors: mesh.colors.as_deref(),
        },
        Some(&mesh.faces),
        options,
    )
}

/// The vertex element's columns.
#[derive(Clone, Copy)]
struct Vertices<'a> {
    positions: &'a [[f64; 3]],
    normals: Option<&'a [[f32; 3]]>,
    colors: Option<&'a [[u8; 3]]>,
}

fn write_elements(
    path: &Path,
    vertices: Vertices,
    faces: Option<&[[u32; 3]]>,
    options: PlyOptions,
) -> Result<(), IoError> {
    let invalid = |message: String| IoError::Invalid {
        path: path.to_path_buf(),
        message,
    };
    let Vertices {
        positions,
        normals,
        colors,
    } = vertices;
    let n = positions.len();
    if normals.is_some_and(|v| v.len() != n) || colors.is_some_and(|v| v.len() != n) {
        return Err(invalid(format!(
            "{n} positions but a different number of normals or colours"
        )));
    }
    if let Some(i) = positions
        .iter()
        .position(|p| !p.iter().all(|v| v.is_finite()))
    {
        return Err(invalid(format!(
            "point {i} has a non-finite position {:?}",
            positions[i]
        )));
    }
    let pos_type = if options.double_positions {
        "double"
    } else {
        "float"
    };
    let mut header = String::from("ply\n");
    header.push_str(match options.encoding {
        PlyEncoding::Ascii => "format ascii 1.0\n",
        PlyEncoding::BinaryLittleEndian => "format binary_little_endian 1.0\n",
    });
    header.push_str("comment written by Cairn\n");
    header.push_str(&format!("element vertex {n}\n"));
    for axis in ["x", "y", "z"] {
        header.push_str(&format!("property {pos_type} {axis}\n"));
    }
    if normals.is_some() {
        for axis in ["nx", "ny", "nz"] {
            header.push_str(&format!("property float {axis}\n"));
        }
    }
    if colors.is_some() {
        for c in ["red", "green", "blue"] {
            header.push_str(&format!("property uchar {c}\n"));
        }
    }
    if let Some(faces) = faces {
        header.push_str(&format!("element face {}\n", faces.len()));
        header.push_str("property list uchar int vertex_indices\n");
    }
    header.push_str("end_header\n");

    write_atomic(path, |w| {
        let io = |e| IoError::io(path, e);
        w.write_all(header.as_bytes()).map_err(io)?;
        for i in 0..n {
            let p = positions[i];
            match options.encoding {
                PlyEncoding::Ascii => {
                    if options.double_positions {
                        write!(w, "{} {} {}", p[0], p[1], p[2]).map_err(io)?;
                    } else {
                        write!(w, "{} {} {}", p[0] as f32, p[1] as f32, p[2] as f32).map_err(io)?;
                    }
                    if let Some(nrm) = normals {
                        let q = nrm[i];
                        write!(w, " {} {} {}", q[0], q[1], q[2]).map_err(io)?;
                    }
                    if let Some(col) = colors {
                        let c = col[i];
                        write!(w, " {} {} {}", c[0], c[1], c[2]).map_err(io)?;
                    }
                    w.write_all(b"\n").map_err(io)?;
                }
                PlyEncoding::BinaryLittleEndian => {
                    for v in p {
                        if options.double_positions {
                            w.write_all(&v.to_le_bytes()).map_err(io)?;
                        } else {
                            w.write_all(&(v as f32).to_le_bytes()).map_err(io)?;
                        }
                    }
                    if let Some(nrm) = normals {
                        for v in nrm[i] {
                            w.write_all(&v.to_le_bytes()).map_err(io)?;
                        }
                    }
                    if let Some(col) = colors {
                        w.write_all(&col[i]).map_err(io)?;
                    }
                }
            }
        }
        for f in faces.unwrap_or(&[]) {
            match options.encoding {
                PlyEncoding::Ascii => writeln!(w, "3 {} {} {}", f[0], f[1], f[2]).map_err(io)?,
                PlyEncoding::BinaryLittleEndian => {
                    w.write_all(&[3u8]).map_err(io)?;
                    for v in f {
                        // `check` bounded the indices by the vertex count, which a PLY `int` holds.
                        w.write_all(&(*v as i32).to_le_bytes()).map_err(io)?;
                    }
                }
            }
        }
        Ok(())
    })
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Format {
    Ascii,
    Little,
    Big,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(s: &str) -> Option<Scalar> {
        Some(match s {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    fn decode(self, b: &[u8], big: bool) -> f64 {
        macro_rules! num {
            ($t:ty, $n:expr) => {{
                let mut a = [0u8; $n];
                a.copy_from_slice(&b[..$n]);
                (if big {
                    <$t>::from_be_bytes(a)
                } else {
                    <$t>::from_le_bytes(a)
                }) as f64
            }};
        }
        match self {
            Scalar::I8 => b[0] as i8 as f64,
            Scalar::U8 => b[0] as f64,
            Scalar::I16 => num!(i16, 2),
            Scalar::U16 => num!(u16, 2),
            Scalar::I32 => num!(i32, 4),
            Scalar::U32 => num!(u32, 4),
            Scalar::F32 => num!(f32, 4),
            Scalar::F64 => num!(f64, 8),
        }
    }

    fn is_float(self) -> bool {
        matches!(self, Scalar::F32 | Scalar::F64)
    }
}

#[derive(Clone, Debug)]
enum Property {
    Scalar {
        name: String,
        ty: Scalar,
    },
    List {
        name: String,
        count: Scalar,
        item: Scalar,
    },
}

#[derive(Clone, Debug)]
struct Element {
    name: String,
    count: usize,
    properties: Vec<Property>,
}

/// Where the vertex element's fields of interest are, by property index.
struct VertexLayout {
    xyz: [usize; 3],
    normal: Option<[usize; 3]>,
    color: Option<[usize; 3]>,
    color_is_float: bool,
}

/// Reads the vertex element of a PLY file.
pub fn read_ply(path: &Path) -> Result<PointCloud, IoError> {
    read_elements(path, false).map(|(cloud, _)| cloud)
}

/// Reads a PLY mesh: the vertex element and the `face` element (`vertex_indices` or `vertex_index`),
/// polygons split into fans of triangles. A file without faces is an error.
pub fn read_mesh_ply(path: &Path) -> Result<TriangleMesh, IoError> {
    let (cloud, faces) = read_elements(path, true)?;
    let faces = faces.ok_or_else(|| IoError::Text {
        path: path.to_path_buf(),
        line: 1,
        message: "the header declares no face element: this is a point cloud, not a mesh".into(),
    })?;
    Ok(TriangleMesh {
        positions: cloud.positions,
        normals: cloud.normals,
        colors: cloud.colors,
        faces,
    })
}

type Triangles = Vec<[u32; 3]>;

/// The vertex element and, when `want_faces`, the face element (checked against the vertex count).
fn read_elements(
    path: &Path,
    want_faces: bool,
) -> Result<(PointCloud, Option<Triangles>), IoError> {
    let data = std::fs::read(path).map_err(|e| IoError::io(path, e))?;
    let text_err = |line: usize, message: String| IoError::Text {
        path: path.to_path_buf(),
        line,
        message,
    };
    // Header: lines up to `end_header`.
    let mut pos = 0usize;
    let mut line_no = 0usize;
    let mut format = None;
    let mut elements: Vec<Element> = Vec::new();
    loop {
        let end = data[pos..]
            .iter()
            .position(|&b| b == b'\n')
            .ok_or_else(|| text_err(line_no + 1, "the header has no end_header line".into()))?;
        line_no += 1;
        let raw = &data[pos..pos + end];
        pos += end + 1;
        let line = std::str::from_utf8(raw)
            .map_err(|_| text_err(line_no, "the header is not text".into()))?
            .trim_end_matches('\r');
        let mut tok = line.split_whitespace();
        let first = tok.next().unwrap_or("");
        if line_no == 1 {
            if line != "ply" {
                return Err(text_err(
                    1,
                    format!("expected the magic line \"ply\", found {line:?}"),
                ));
            }
            continue;
        }
        match first {
            "format" => {
                let f = match tok.next() {
                    Some("ascii") => Format::Ascii,
                    Some("binary_little_endian") => Format::Little,
                    Some("binary_big_endian") => Format::Big,
                    other => return Err(text_err(line_no, format!("unknown format {other:?}"))),
                };
                format = Some(f);
            }
            "comment" | "obj_info" | "" => {}
            "element" => {
                let name = tok
                    .next()
                    .ok_or_else(|| text_err(line_no, "element without a name".into()))?;
                let count = tok
                    .next()
                    .and_then(|c| c.parse::<usize>().ok())
                    .ok_or_else(|| {
                        text_err(line_no, format!("element {name}: expected a count"))
                    })?;
                elements.push(Element {
                    name: name.into(),
                    count,
                    properties: Vec::new(),
                });
            }
            "property" => {
                let el = elements
                    .last_mut()
                    .ok_or_else(|| text_err(line_no, "property before any element".into()))?;
                let ty = tok.next().unwrap_or("");
                let prop = if ty == "list" {
                    let count = tok.next().and_then(Scalar::parse);
                    let item = tok.next().and_then(Scalar::parse);
                    match (count, item, tok.next()) {
                        (Some(count), Some(item), Some(name)) if !count.is_float() => {
                            Property::List {
                                name: name.into(),
                                count,
                                item,
                            }
                        }
                        _ => {
                            return Err(text_err(
                                line_no,
                                format!("malformed list property {line:?}"),
                            ));
                        }
                    }
                } else {
                    let ty = Scalar::parse(ty).ok_or_else(|| {
                        text_err(line_no, format!("unknown property type {ty:?}"))
                    })?;
                    let name = tok
                        .next()
                        .ok_or_else(|| text_err(line_no, "property without a name".into()))?;
                    Property::Scalar {
                        name: name.into(),
                        ty,
                    }
                };
                el.properties.push(prop);
            }
            "end_header" => break,
            other => {
                return Err(text_err(
                    line_no,
                    format!("unknown header keyword {other:?}"),
                ));
            }
        }
    }
    let format = format.ok_or_else(|| text_err(2, "the header has no format line".into()))?;
    let Some(vertex_idx) = elements.iter().position(|e| e.name == "vertex") else {
        return Err(text_err(
            line_no,
            "the header declares no vertex element".into(),
        ));
    };
    let layout = vertex_layout(&elements[vertex_idx]).map_err(|m| text_err(line_no, m))?;

    let mut body = Body {
        path,
        data: &data,
        pos,
        line: line_no,
        format,
    };
    if !want_faces {
        for el in &elements[..vertex_idx] {
            body.skip_element(el)?;
        }
        let cloud = body.read_vertices(&elements[vertex_idx], &layout)?;
        return Ok((cloud, None));
    }
    let mut cloud = None;
    let mut faces = None;
    for (k, el) in elements.iter().enumerate() {
        if k == vertex_idx {
            cloud = Some(body.read_vertices(el, &layout)?);
        } else if el.name == "face" && faces.is_none() {
            let list = face_list(el).map_err(|m| text_err(line_no, m))?;
            faces = Some(body.read_faces(el, list)?);
        } else {
            body.skip_element(el)?;
        }
    }
    let cloud = cloud.unwrap_or_default();
    if let Some(faces) = &faces {
        let n = cloud.len();
        if let Some((i, f)) = faces
            .iter()
            .enumerate()
            .find(|(_, f)| f.iter().any(|&v| v as usize >= n))
        {
            return Err(IoError::Invalid {
                path: path.to_path_buf(),
                message: format!("triangle {i} refers to vertex {f:?} of {n}"),
            });
        }
    }
    Ok((cloud, faces))
}

/// The index of the face element's vertex-index list.
fn face_list(el: &Element) -> Result<usize, String> {
    let lists: Vec<usize> = el
        .properties
        .iter()
        .enumerate()
        .filter(|(_, p)| matches!(p, Property::List { .. }))
        .map(|(k, _)| k)
        .collect();
    // Named `vertex_indices` (the PLY paper) or `vertex_index` (COLMAP, some scanners); a lone list is taken.
    el.properties
        .iter()
        .position(|p| {
            matches!(p, Property::List { name, .. } if name == "vertex_indices" || name == "vertex_index")
        })
        .or(match lists.as_slice() {
            [k] => Some(*k),
            _ => None,
        })
        .ok_or_else(|| "the face element has no vertex_indices list".into())
}

fn vertex_layout(el: &Element) -> Result<VertexLayout, String> {
    let find = |names: &[&str]| {
        el.properties.iter().position(
            |p| matches!(p, Property::Scalar { name, .. } if names.contains(&name.as_str())),
        )
    };
    let x = find(&["x"]);
    let y = find(&["y"]);
    let z = find(&["z"]);
    let (Some(x), Some(y), Some(z)) = (x, y, z) else {
        return Err("the vertex element lacks one of x, y, z".into());
    };
    let normal = match (find(&["nx"]), find(&["ny"]), find(&["nz"])) {
        (Some(a), Some(b), Some(c)) => Some([a, b, c]),
        _ => None,
    };
    let color = match (
        find(&["red", "r", "diffuse_red"]),
        find(&["green", "g", "diffuse_green"]),
        find(&["blue", "b", "diffuse_blue"]),
    ) {
        (Some(a), Some(b), Some(c)) => Some([a, b, c]),
        _ => None,
    };
    let color_is_float = color.is_some_and(
        |c| matches!(&el.properties[c[0]], Property::Scalar { ty, .. } if ty.is_float()),
    );
    Ok(VertexLayout {
        xyz: [x, y, z],
        normal,
        color,
        color_is_float,
    })
}

struct Body<'a> {
    path: &'a Path,
    data: &'a [u8],
    pos: usize,
    /// The last line read (ASCII bodies).
    line: usize,
    format: Format,
}

impl Body<'_> {
    fn byte_err(&self, offset: usize, message: String) -> IoError {
        IoError::Binary {
            path: self.path.to_path_buf(),
            offset: offset as u64,
            message,
        }
    }

    fn line_err(&self, message: String) -> IoError {
        IoError::Text {
            path: self.path.to_path_buf(),
            line: self.line,
            message,
        }
    }

    /// The next ASCII line of the body.
    fn next_line(&mut self, what: &str) -> Result<&str, IoError> {
        if self.pos >= self.data.len() {
            self.line += 1;
            return Err(self.line_err(format!("the file ends before {what}")));
        }
        let rest = &self.data[self.pos..];
        let end = rest.iter().position(|&b| b == b'\n').unwrap_or(rest.len());
        self.pos += (end + 1).min(rest.len());
        self.line += 1;
        std::str::from_utf8(&rest[..end])
            .map(|s| s.trim_end_matches('\r'))
            .map_err(|_| IoError::Text {
                path: self.path.to_path_buf(),
                line: self.line,
                message: "not text".into(),
            })
    }

    fn scalar(&mut self, ty: Scalar, what: &str) -> Result<f64, IoError> {
        let n = ty.size();
        let b = self.data.get(self.pos..self.pos + n).ok_or_else(|| {
            self.byte_err(
                self.pos,
                format!(
                    "the file ends ({} bytes) while reading {what}",
                    self.data.len()
                ),
            )
        })?;
        self.pos += n;
        Ok(ty.decode(b, self.format == Format::Big))
    }

    fn skip_element(&mut self, el: &Element) -> Result<(), IoError> {
        for i in 0..el.count {
            if self.format == Format::Ascii {
                self.next_line(&format!("{} {i}", el.name))?;
                continue;
            }
            for p in &el.properties {
                match p {
                    Property::Scalar { ty, .. } => {
                        self.scalar(*ty, &el.name)?;
                    }
                    Property::List { count, item, .. } => {
                        let n = self.scalar(*count, &el.name)?;
                        let bytes = n as usize * item.size();
                        if n < 0.0 || self.pos + bytes > self.data.len() {
                            return Err(self.byte_err(
                                self.pos,
                                format!("{} {i}: list of {n} items runs past the end", el.name),
                            ));
                        }
                        self.pos += bytes;
                    }
                }
            }
        }
        Ok(())
    }

    /// The face element's polygons (the list at property `list`) as triangle fans.
    fn read_faces(&mut self, el: &Element, list: usize) -> Result<Vec<[u32; 3]>, IoError> {
        let n = el.count;
        let remaining = self.data.len().saturating_sub(self.pos);
        if self.format != Format::Ascii {
            let record: usize = el
                .properties
                .iter()
                .map(|p| match p {
                    Property::Scalar { ty, .. } => ty.size(),
                    Property::List { count, .. } => count.size(),
                })
                .sum();
            if n.saturating_mul(record) > remaining {
                return Err(self.byte_err(
                    self.pos,
                    format!("{n} faces of at least {record} bytes cannot fit in the {remaining} bytes that follow"),
                ));
            }
        }
        let mut triangles = Vec::with_capacity(n.min(remaining));
        let mut polygon: Vec<f64> = Vec::new();
        for i in 0..n {
            polygon.clear();
            let start = self.pos;
            if self.format == Format::Ascii {
                let line = self.next_line(&format!("face {i}"))?.to_string();
                let mut tok = line.split_whitespace();
                for (k, p) in el.properties.iter().enumerate() {
                    let mut num = |what: &str| -> Result<f64, IoError> {
                        let t = tok.next().ok_or_else(|| {
                            self.line_err(format!("face {i}: the line ends before {what}"))
                        })?;
                        t.parse::<f64>().map_err(|_| {
                            self.line_err(format!(
                                "face {i}: {what}: expected a number, found {t:?}"
                            ))
                        })
                    };
                    match p {
                        Property::Scalar { name, .. } => {
                            num(name)?;
                        }
                        Property::List { .. } => {
                            let c = num("a list count")?;
                            for _ in 0..(c.max(0.0) as usize) {
                                let v = num("a vertex index")?;
                                if k == list {
                                    polygon.push(v);
                                }
                            }
                        }
                    }
                }
            } else {
                for (k, p) in el.properties.iter().enumerate() {
                    match p {
                        Property::Scalar { ty, name } => {
                            self.scalar(*ty, &format!("face {i} {name}"))?;
                        }
                        Property::List { count, item, .. } => {
                            let c = self.scalar(*count, &format!("face {i} list count"))?;
                            let bytes = c.max(0.0) as usize * item.size();
                            if self.pos + bytes > self.data.len() {
                                return Err(self.byte_err(
                                    self.pos,
                                    format!("face {i}: a list of {c} items runs past the end"),
                                ));
                            }
                            for _ in 0..c.max(0.0) as usize {
                                let v = self.scalar(*item, "a vertex index")?;
                                if k == list {
                                    polygon.push(v);
                                }
                            }
                        }
                    }
                }
            }
            let bad = |this: &Self, message: String| {
                if this.format == Format::Ascii {
                    this.line_err(message)
                } else {
                    this.byte_err(start, message)
                }
            };
            if polygon.len() < 3 {
                return Err(bad(
                    self,
                    format!("face {i} has {} vertices; a face needs 3", polygon.len()),
                ));
            }
            if let Some(v) = polygon
                .iter()
                .find(|v| !(v.fract() == 0.0 && **v >= 0.0 && **v < u32::MAX as f64))
            {
                return Err(bad(self, format!("face {i}: {v} is not a vertex index")));
            }
            for k in 1..polygon.len() - 1 {
                triangles.push([polygon[0] as u32, polygon[k] as u32, polygon[k + 1] as u32]);
            }
        }
        Ok(triangles)
    }

    fn read_vertices(
        &mut self,
        el: &Element,
        layout: &VertexLayout,
    ) -> Result<PointCloud, IoError> {
        let n = el.count;
        let remaining = self.data.len().saturating_sub(self.pos);
        if self.format != Format::Ascii {
            let record: usize = el
                .properties
                .iter()
                .map(|p| match p {
                    Property::Scalar { ty, .. } => ty.size(),
                    Property::List { count, .. } => count.size(),
                })
                .sum();
            if n.saturating_mul(record) > remaining {
                return Err(self.byte_err(
                    self.pos,
                    format!("{n} vertices of at least {record} bytes cannot fit in the {remaining} bytes that follow the header"),
                ));
            }
        }
        // An ASCII count is checked line by line; reserve no more than the bytes could hold.
        let n_reserve = n.min(remaining);
        let mut cloud = PointCloud {
            positions: Vec::with_capacity(n_reserve),
            normals: layout.normal.map(|_| Vec::with_capacity(n_reserve)),
            colors: layout.color.map(|_| Vec::with_capacity(n_reserve)),
        };
        let mut values = vec![0.0f64; el.properties.len()];
        for i in 0..n {
            let start = self.pos;
            if self.format == Format::Ascii {
                let line = self.next_line(&format!("vertex {i}"))?.to_string();
                let mut tok = line.split_whitespace();
                for (k, p) in el.properties.iter().enumerate() {
                    let mut num = |what: &str| -> Result<f64, IoError> {
                        let t = tok.next().ok_or_else(|| {
                            self.line_err(format!("vertex {i}: the line ends before {what}"))
                        })?;
                        t.parse::<f64>().map_err(|_| {
                            self.line_err(format!(
                                "vertex {i}: {what}: expected a number, found {t:?}"
                            ))
                        })
                    };
                    match p {
                        Property::Scalar { name, .. } => values[k] = num(name)?,
                        Property::List { .. } => {
                            let c = num("a list count")?;
                            for _ in 0..(c.max(0.0) as usize) {
                                num("a list item")?;
                            }
                        }
                    }
                }
                if let Some(t) = tok.next() {
                    return Err(self.line_err(format!(
                        "vertex {i}: unexpected {t:?} after the last property"
                    )));
                }
            } else {
                for (k, p) in el.properties.iter().enumerate() {
                    match p {
                        Property::Scalar { ty, name } => {
                            values[k] = self.scalar(*ty, &format!("vertex {i} {name}"))?
                        }
                        Property::List { count, item, .. } => {
                            let c = self.scalar(*count, &format!("vertex {i} list count"))?;
                            let bytes = c.max(0.0) as usize * item.size();
                            if self.pos + bytes > self.data.len() {
                                return Err(self.byte_err(
                                    self.pos,
                                    format!("vertex {i}: list runs past the end"),
                                ));
                            }
                            self.pos += bytes;
                        }
                    }
                }
            }
            let xyz = layout.xyz.map(|k| values[k]);
            if !xyz.iter().all(|v| v.is_finite()) {
                return Err(if self.format == Format::Ascii {
                    self.line_err(format!("vertex {i}: position {xyz:?} is not finite"))
                } else {
                    self.byte_err(start, format!("vertex {i}: position {xyz:?} is not finite"))
                });
            }
            cloud.positions.push(xyz);
            if let (Some(idx), Some(out)) = (layout.normal, cloud.normals.as_mut()) {
                out.push(idx.map(|k| values[k] as f32));
            }
            if let (Some(idx), Some(out)) = (layout.color, cloud.colors.as_mut()) {
                let scale = if layout.color_is_float { 255.0 } else { 1.0 };
                out.push(idx.map(|k| (values[k] * scale).round().clamp(0.0, 255.0) as u8));
            }
        }
        Ok(cloud)
    }
}
