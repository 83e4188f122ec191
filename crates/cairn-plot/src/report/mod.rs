//! The HTML report: one page that opens anywhere, offline (no network, no CDN), with a 3-D viewer of our own
//! ([`Viewer`]: clouds, meshes and camera frusta packed into one binary blob inlined as base64), and
//! sections of tables and SVG charts ([`svg`]). Figures that already exist as files beside the page
//! (`report/*.png`) are linked by relative paths, so the page stays small; everything the viewer needs
//! is inside the file.

pub mod svg;

use std::fmt::Write as _;
use std::path::Path;

use serde::Serialize;

use crate::IoError;
use cairn_io::write_atomic;

const VIEWER_JS: &str = include_str!("viewer.js");
const VIEWER_CSS: &str = include_str!("viewer.css");
const PAGE_CSS: &str = include_str!("page.css");

/// A report page: a title, a row of headline figures, the 3-D viewer and sections, in that order.
#[derive(Default)]
pub struct Page {
    title: String,
    subtitle: String,
    cards: Vec<(String, String)>,
    viewer: Option<Viewer>,
    sections: Vec<Section>,
}

struct Section {
    id: String,
    heading: String,
    html: String,
}

impl Page {
    pub fn new(title: impl Into<String>, subtitle: impl Into<String>) -> Self {
        Self {
            title: title.into(),
            subtitle: subtitle.into(),
            ..Self::default()
        }
    }

    pub fn set_subtitle(&mut self, subtitle: impl Into<String>) {
        self.subtitle = subtitle.into();
    }

    /// A headline figure ("Registered images", "47 of 47").
    pub fn card(&mut self, label: impl Into<String>, value: impl Into<String>) {
        self.cards.push((label.into(), value.into()));
    }

    pub fn set_viewer(&mut self, viewer: Viewer) {
        self.viewer = Some(viewer);
    }

    pub fn viewer(&self) -> Option<&Viewer> {
        self.viewer.as_ref()
    }

    /// A section; `html` is trusted markup (build it with [`escape`] for any text from files).
    pub fn section(&mut self, heading: impl Into<String>, html: impl Into<String>) {
        let heading = heading.into();
        let id = heading
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() {
                    c.to_ascii_lowercase()
                } else {
                    '-'
                }
            })
            .collect();
        self.sections.push(Section {
            id,
            heading,
            html: html.into(),
        });
    }

    /// The headings of the sections, in order.
    pub fn headings(&self) -> Vec<String> {
        self.sections.iter().map(|s| s.heading.clone()).collect()
    }

    /// The whole page.
    pub fn render(&self) -> String {
        let mut h = String::with_capacity(
            4096 + self
                .viewer
                .as_ref()
                .map_or(0, |v| v.blob.len() * 4 / 3 + 4096),
        );
        let _ = write!(
            h,
            "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n\
             <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n\
             <meta name=\"generator\" content=\"Cairn {}\">\n<title>{}</title>\n<style>{PAGE_CSS}</style>\n",
            env!("CARGO_PKG_VERSION"),
            escape(&self.title)
        );
        if self.viewer.is_some() {
            let _ = writeln!(h, "<style>{VIEWER_CSS}</style>");
        }
        h.push_str("</head>\n<body>\n<header>\n");
        let _ = writeln!(
            h,
            "<h1>{}</h1>\n<p class=\"subtitle\">{}</p>",
            escape(&self.title),
            escape(&self.subtitle)
        );
        if !self.sections.is_empty() {
            h.push_str("<nav>");
            if self.viewer.is_some() {
                h.push_str("<a href=\"#view\">3-D view</a>");
            }
            for s in &self.sections {
                let _ = write!(h, "<a href=\"#{}\">{}</a>", s.id, escape(&s.heading));
            }
            h.push_str("</nav>\n");
        }
        h.push_str("</header>\n<main>\n");
        if !self.cards.is_empty() {
            h.push_str("<div class=\"cards\">");
            for (label, value) in &self.cards {
                let _ = write!(
                    h,
                    "<div class=\"card\"><div class=\"value\">{}</div><div class=\"label\">{}</div></div>",
                    escape(value),
                    escape(label)
                );
            }
            h.push_str("</div>\n");
        }
        if let Some(v) = &self.viewer {
            h.push_str(
                "<section id=\"view\">\n<h2>3-D view</h2>\n<div id=\"cairn-viewer\"></div>\n",
            );
            // `</` cannot occur in the JSON (serde_json leaves `/` alone, so escape it) nor in base64.
            let meta = serde_json::to_string(&v.meta)
                .unwrap_or_else(|_| "{}".into())
                .replace("</", "<\\/");
            let _ = writeln!(
                h,
                "<script id=\"cairn-data\" type=\"application/json\">{meta}</script>"
            );
            h.push_str("<script id=\"cairn-bin\" type=\"text/plain\">");
            base64_into(&v.blob, &mut h);
            h.push_str("</script>\n</section>\n");
        }
        for s in &self.sections {
            let _ = writeln!(
                h,
                "<section id=\"{}\">\n<h2>{}</h2>\n{}\n</section>",
                s.id,
                escape(&s.heading),
                s.html
            );
        }
        h.push_str("</main>\n<footer>Written by Cairn. This page needs no network.</footer>\n");
        if self.viewer.is_some() {
            let _ = writeln!(h, "<script>{VIEWER_JS}</script>");
        }
        h.push_str("</body>\n</html>\n");
        h
    }

    /// Writes the page to `path` through a temporary file renamed into place, creating the folder.
    pub fn write(&self, path: &Path) -> Result<u64, IoError> {
        let html = self.render();
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(|e| IoError::Io {
                path: dir.to_path_buf(),
                source: e,
            })?;
        }
        write_atomic(path, |w| {
            use std::io::Write;
            w.write_all(html.as_bytes()).map_err(|e| IoError::Io {
                path: path.to_path_buf(),
                source: e,
            })
        })?;
        Ok(html.len() as u64)
    }
}

/// Where an array lies in the viewer's blob, in bytes.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct Buf {
    pub offset: usize,
    pub length: usize,
}

#[derive(Serialize)]
struct ViewerMeta {
    up: [f64; 3],
    center: [f64; 3],
    origin: [f64; 3],
    radius: f64,
    clouds: Vec<CloudMeta>,
    meshes: Vec<MeshMeta>,
    cameras: Vec<CameraMeta>,
    camera_axes: &'static str,
}

#[derive(Serialize)]
struct CloudMeta {
    name: String,
    label: String,
    count: usize,
    total: usize,
    full: Option<String>,
    positions: Buf,
    colors: Buf,
    visible: bool,
}

#[derive(Serialize)]
struct MeshMeta {
    name: String,
    label: String,
    vertices: usize,
    faces: usize,
    positions: Buf,
    colors: Option<Buf>,
    indices: Buf,
    visible: bool,
}

/// A camera as the viewer draws it: a pinhole frustum at its pose, its photo and observations.
#[derive(Clone, Debug, Serialize)]
pub struct ViewerCamera {
    pub name: String,
    pub id: u32,
    pub width: u64,
    pub height: u64,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// `cam_from_world` rotation (w, x, y, z), and translation for points relative to the viewer's origin.
    pub q: [f64; 4],
    pub t: [f64; 3],
    pub observations: usize,
    pub mean_error_px: Option<f64>,
    /// A `data:` URL or a path relative to the page.
    pub thumb: Option<String>,
}

#[derive(Serialize)]
struct CameraMeta {
    #[serde(flatten)]
    camera: ViewerCamera,
    obs: Option<Buf>,
    points: Option<Buf>,
}

/// A cloud for [`Viewer::add_cloud`].
pub struct CloudLayer<'a> {
    pub name: &'a str,
    pub label: String,
    /// Relative to the viewer's origin, in an order whose every prefix is a fair sample (shuffled).
    pub positions: &'a [[f32; 3]],
    pub colors: &'a [[u8; 3]],
    /// Points in the full cloud (more than drawn when decimated).
    pub total: usize,
    /// The full cloud, relative to the page.
    pub full: Option<String>,
    pub visible: bool,
}

/// A triangle mesh for [`Viewer::add_mesh`].
pub struct MeshLayer<'a> {
    pub name: &'a str,
    pub label: String,
    pub positions: &'a [[f32; 3]],
    pub colors: Option<&'a [[u8; 3]]>,
    pub faces: &'a [[u32; 3]],
    pub visible: bool,
}

/// The 3-D viewer's data: a JSON description and one little-endian blob that holds the arrays.
pub struct Viewer {
    meta: ViewerMeta,
    blob: Vec<u8>,
}

impl Viewer {
    /// A viewer whose arrays are relative to `origin` (f32 keeps millimetres at a kilometre from it),
    /// looking at `center` (world coordinates) with the scene's `radius`, `up` as the vertical.
    pub fn new(origin: [f64; 3], center: [f64; 3], radius: f64, up: [f64; 3]) -> Self {
        Self {
            meta: ViewerMeta {
                up,
                // Like every position in the page, relative to the origin.
                center: [0, 1, 2].map(|k| center[k] - origin[k]),
                origin,
                radius,
                clouds: Vec::new(),
                meshes: Vec::new(),
                cameras: Vec::new(),
                camera_axes: "opencv",
            },
            blob: Vec::new(),
        }
    }

    pub fn origin(&self) -> [f64; 3] {
        self.meta.origin
    }

    /// `p` relative to the origin, as the viewer stores it.
    pub fn local(&self, p: [f64; 3]) -> [f32; 3] {
        let o = self.meta.origin;
        [
            (p[0] - o[0]) as f32,
            (p[1] - o[1]) as f32,
            (p[2] - o[2]) as f32,
        ]
    }

    /// Bytes of the arrays (before base64).
    pub fn blob_len(&self) -> usize {
        self.blob.len()
    }

    /// Points drawn, over all clouds.
    pub fn num_points(&self) -> usize {
        self.meta.clouds.iter().map(|c| c.count).sum()
    }

    pub fn num_cameras(&self) -> usize {
        self.meta.cameras.len()
    }

    fn push(&mut self, bytes: impl Iterator<Item = u8>) -> Buf {
        let offset = self.blob.len();
        self.blob.extend(bytes);
        let length = self.blob.len() - offset;
        while !self.blob.len().is_multiple_of(4) {
            self.blob.push(0);
        }
        Buf { offset, length }
    }

    fn push_f32(&mut self, values: impl Iterator<Item = f32>) -> Buf {
        self.push(values.flat_map(f32::to_le_bytes))
    }

    fn push_u32(&mut self, values: impl Iterator<Item = u32>) -> Buf {
        self.push(values.flat_map(u32::to_le_bytes))
    }

    /// Adds a cloud; `colors` must be as long as `positions`.
    pub fn add_cloud(&mut self, cloud: CloudLayer) {
        debug_assert_eq!(cloud.positions.len(), cloud.colors.len());
        let positions = self.push_f32(cloud.positions.iter().flatten().copied());
        let colors = self.push(cloud.colors.iter().flatten().copied());
        self.meta.clouds.push(CloudMeta {
            name: cloud.name.to_string(),
            label: cloud.label,
            count: cloud.positions.len(),
            total: cloud.total,
            full: cloud.full,
            positions,
            colors,
            visible: cloud.visible,
        });
    }

    pub fn add_mesh(&mut self, mesh: MeshLayer) {
        let positions = self.push_f32(mesh.positions.iter().flatten().copied());
        let colors = mesh.colors.map(|c| self.push(c.iter().flatten().copied()));
        let indices = self.push_u32(mesh.faces.iter().flatten().copied());
        self.meta.meshes.push(MeshMeta {
            name: mesh.name.to_string(),
            label: mesh.label,
            vertices: mesh.positions.len(),
            faces: mesh.faces.len(),
            positions,
            colors,
            indices,
            visible: mesh.visible,
        });
    }

    /// Adds a camera with its observations (x px, y px, reprojection error px) and the indices of the points
    /// it observes in the first cloud.
    pub fn add_camera(&mut self, camera: ViewerCamera, obs: &[[f32; 3]], points: &[u32]) {
        let obs = (!obs.is_empty()).then(|| self.push_f32(obs.iter().flatten().copied()));
        let points = (!points.is_empty()).then(|| self.push_u32(points.iter().copied()));
        self.meta.cameras.push(CameraMeta {
            camera,
            obs,
            points,
        });
    }
}

/// `s` with `& < > " '` escaped for HTML text and attribute values.
pub fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// A relative link's path with the characters that URLs reserve percent-encoded (the file name of a
/// photo may hold spaces or `#`).
pub fn url_path(path: &str) -> String {
    let mut out = String::with_capacity(path.len());
    for b in path.bytes() {
        if b.is_ascii_alphanumeric() || b"/-_.~".contains(&b) {
            out.push(b as char);
        } else {
            let _ = write!(out, "%{b:02X}");
        }
    }
    out
}

/// `bytes` as standard base64 (with padding), appended to `out`.
pub fn base64_into(bytes: &[u8], out: &mut String) {
    const ALPHABET: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    out.reserve(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let b = [
            chunk[0],
            chunk.get(1).copied().unwrap_or(0),
            chunk.get(2).copied().unwrap_or(0),
        ];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        out.push(ALPHABET[(n >> 18) as usize & 63] as char);
        out.push(ALPHABET[(n >> 12) as usize & 63] as char);
        out.push(if chunk.len() > 1 {
            ALPHABET[(n >> 6) as usize & 63] as char
        } else {
            '='
        });
        out.push(if chunk.len() > 2 {
            ALPHABET[n as usize & 63] as char
        } else {
            '='
        });
    }
}

/// A `data:` URL of `bytes` with their MIME type.
pub fn data_url(mime: &str, bytes: &[u8]) -> String {
    let mut s = format!("data:{mime};base64,");
    base64_into(bytes, &mut s);
    s
}

/// An HTML table: a header row and rows of cells (already escaped markup).
pub fn table(header: &[&str], rows: &[Vec<String>]) -> String {
    let mut h = String::from("<div class=\"table-wrap\"><table><thead><tr>");
    for c in header {
        let _ = write!(h, "<th>{}</th>", escape(c));
    }
    h.push_str("</tr></thead><tbody>");
    for row in rows {
        h.push_str("<tr>");
        for c in row {
            let _ = write!(h, "<td>{c}</td>");
        }
        h.push_str("</tr>");
    }
    h.push_str("</tbody></table></div>");
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_matches_the_rfc_vectors() {
        for (input, want) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            let mut s = String::new();
            base64_into(input.as_bytes(), &mut s);
            assert_eq!(s, want, "{input:?}");
        }
    }

    #[test]
    fn text_is_escaped_and_paths_encoded() {
        assert_eq!(
            escape("<a href=\"x\">&'"),
            "&lt;a href=&quot;x&quot;&gt;&amp;&#39;"
        );
        assert_eq!(url_path("../images/a b#1.jpg"), "../images/a%20b%231.jpg");
    }

    #[test]
    fn the_page_is_self_contained_and_the_blob_aligned() {
        let mut v = Viewer::new([10.0, 0.0, 0.0], [10.0, 0.0, 0.0], 1.0, [0.0, -1.0, 0.0]);
        let p = [v.local([10.5, 0.0, 0.0]), v.local([9.5, 0.0, 0.0])];
        assert_eq!(p[0], [0.5, 0.0, 0.0]);
        v.add_cloud(CloudLayer {
            name: "sparse",
            label: "</script> cloud".into(),
            positions: &p,
            colors: &[[255, 0, 0], [0, 255, 0]],
            total: 2,
            full: None,
            visible: true,
        });
        v.add_camera(
            ViewerCamera {
                name: "a.jpg".into(),
                id: 1,
                width: 4,
                height: 3,
                fx: 2.0,
                fy: 2.0,
                cx: 2.0,
                cy: 1.5,
                q: [1.0, 0.0, 0.0, 0.0],
                t: [0.0, 0.0, 2.0],
                observations: 1,
                mean_error_px: Some(0.5),
                thumb: None,
            },
            &[[1.0, 1.0, 0.5]],
            &[1],
        );
        // 24 bytes of positions, 6 of colours padded to 8, 12 of observations, 4 of indices.
        assert_eq!(v.blob_len(), 24 + 8 + 12 + 4);
        let mut page = Page::new("t <1>", "s");
        page.card("Points", "2");
        page.set_viewer(v);
        page.section("Run", table(&["a"], &[vec!["1".into()]]));
        let html = page.render();
        assert!(html.contains("<title>t &lt;1&gt;</title>"));
        // The label's `</script>` must not end the data's script element.
        assert!(!html.contains("</script> cloud"));
        assert!(html.contains("<section id=\"run\">"));
        for bad in ["http://", "https://", "<link", "src=\"//"] {
            assert!(!html.contains(bad), "the page refers to {bad}");
        }
    }
}
