//! `report/index.html`: the page a person opens to look at a run (`cairn_plot::report` draws it; this
//! module reads the folder). It works on any folder Cairn writes, from what is on disk, so that every
//! stage, `cairn report` and a later session see the same page:
//! - a workspace: the models in `sparse/N`, the dense cloud and meshes in `dense/0`, `report/*.json` of the
//!   stages, `database.db` (the match matrix) and the photos in `images/`;
//! - a radiance-field run (`nerf train --out`): `progress.csv`, `val/`, `orbit*.gif`.
//!
//! The 3-D viewer gets the first model's cameras and sparse cloud, the dense cloud and the meshes, sampled
//! down to [`ReportOptions::max_points`] and [`ReportOptions::max_mesh_faces`] (the full files are linked);
//! the photos become thumbnails inside the page, so that it stays whole when it is sent on.

use std::collections::{BTreeMap, HashMap};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use cairn_core::{Camera, Point3DId};
use cairn_io::colmap::{read_binary, read_text};
use cairn_io::ply::{read_mesh_ply, read_ply};
use cairn_plot::report::svg::{self, Bar, Line, fmt_num};
use cairn_plot::report::{
    CloudLayer, MeshLayer, Page, Viewer, ViewerCamera, data_url, escape, table, url_path,
};
use cairn_scene::Reconstruction;
use image::RgbImage;
use nalgebra::Vector3;
use rayon::prelude::*;
use serde::Serialize;
use serde_json::Value;
use tracing::warn;

use crate::{Database, PipelineError};

/// What goes into the page.
#[derive(Clone, Debug)]
pub struct ReportOptions {
    /// Points the viewer draws over all clouds; larger clouds are sampled evenly (their files are linked).
    /// Default 1,000,000.
    pub max_points: usize,
    /// Triangles per mesh in the viewer; larger meshes are simplified by vertex clustering. Default 200,000.
    pub max_mesh_faces: usize,
    /// Photos embedded as thumbnails (the rest are linked from `images/`). Default 300.
    pub max_thumbnails: usize,
    /// A thumbnail's longer side, pixels. Default 480.
    pub thumbnail_px: u32,
    /// Observations drawn over a camera's photo. Default 4,000.
    pub max_observations_per_image: usize,
}

impl Default for ReportOptions {
    fn default() -> Self {
        Self {
            max_points: 1_000_000,
            max_mesh_faces: 200_000,
            max_thumbnails: 300,
            thumbnail_px: 480,
            max_observations_per_image: 4_000,
        }
    }
}

/// What [`write_report`] wrote.
#[derive(Clone, Debug, Serialize)]
pub struct ReportSummary {
    pub path: PathBuf,
    pub bytes: u64,
    /// Points and cameras in the viewer (0 when the page has no viewer).
    pub points: usize,
    pub cameras: usize,
    pub sections: Vec<String>,
    pub seconds: f64,
}

/// Writes `root/report/index.html` for the folder `root` (a workspace or a radiance-field run).
pub fn write_report(root: &Path, options: &ReportOptions) -> Result<ReportSummary, PipelineError> {
    let start = std::time::Instant::now();
    if !root.is_dir() {
        return Err(PipelineError::Io {
            path: root.to_path_buf(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such folder"),
        });
    }
    let report_dir = root.join("report");
    // A page is written only into a folder Cairn made (not, say, a folder of photos given by mistake).
    if !["sparse", "dense", "report", "progress.csv", "nerf"]
        .iter()
        .any(|p| root.join(p).exists())
    {
        return Err(PipelineError::Io {
            path: root.to_path_buf(),
            source: std::io::Error::new(
                std::io::ErrorKind::NotFound,
                "not a folder Cairn wrote (no sparse/, dense/, report/ or progress.csv in it)",
            ),
        });
    }
    let name = root
        .canonicalize()
        .ok()
        .and_then(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
        .unwrap_or_else(|| root.display().to_string());
    let mut page = Page::new(format!("Cairn · {name}"), root.display().to_string());
    let mut shown: Vec<PathBuf> = Vec::new();

    let summary = read_json(&report_dir.join("summary.json"));
    let models = model_dirs(root);
    let model = match models.first() {
        Some(dir) => Some(read_model(dir)?),
        None => None,
    };
    let mut kinds = Vec::new();
    if let Some(rec) = &model {
        kinds.push(format!(
            "{} of {} images registered, {} points",
            rec.num_reg_images(),
            summary_num_images(summary.as_ref()).unwrap_or(rec.num_images()),
            fmt_num(rec.num_points3d() as f64)
        ));
    }
    let errors = model.as_ref().map(observation_errors);
    if let Some(rec) = &model {
        cards(&mut page, rec, summary.as_ref(), errors.as_ref());
    }

    // The 3-D view.
    let dense_dir = root.join("dense").join("0");
    let mut viewer = None;
    if let Some(rec) = &model {
        let v = build_viewer(root, rec, &dense_dir, errors.as_ref(), options, &mut kinds);
        viewer = Some(v);
    }
    if let Some(v) = viewer {
        page.set_viewer(v);
    }

    if let Some(s) = &summary {
        run_section(&mut page, s);
    }
    if let Some(rec) = &model {
        images_section(&mut page, rec, summary.as_ref(), errors.as_ref());
        matches_section(&mut page, root, rec, summary.as_ref());
        model_section(&mut page, rec, errors.as_ref(), &models);
    }
    dense_section(&mut page, &report_dir, &mut shown);
    surfaces_section(&mut page, &report_dir, &mut shown);
    let nerf_dir = if root.join("progress.csv").is_file() {
        Some(root.to_path_buf())
    } else if root.join("nerf").join("progress.csv").is_file() {
        Some(root.join("nerf"))
    } else {
        None
    };
    if let Some(dir) = &nerf_dir {
        kinds.push("radiance field".into());
        nerf_section(&mut page, root, dir, &mut shown);
    }
    figures_section(&mut page, &report_dir, &shown);

    if kinds.is_empty() {
        kinds.push("nothing reconstructed yet".into());
    }
    page.set_subtitle(format!("{} · {}", root.display(), kinds.join(" · ")));
    let path = report_dir.join("index.html");
    let bytes = page.write(&path)?;
    Ok(ReportSummary {
        path,
        bytes,
        points: page.viewer().map_or(0, Viewer::num_points),
        cameras: page.viewer().map_or(0, Viewer::num_cameras),
        sections: page.headings(),
        seconds: start.elapsed().as_secs_f64(),
    })
}

/// [`write_report`] with the defaults, for the end of a stage: a report that cannot be written is a
/// warning, not a failed stage (the stage's own outputs are already in place).
pub fn refresh_report(root: &Path) -> Option<ReportSummary> {
    match write_report(root, &ReportOptions::default()) {
        Ok(s) => Some(s),
        Err(e) => {
            warn!(error = %e, "could not write the HTML report");
            None
        }
    }
}

fn read_json(path: &Path) -> Option<Value> {
    let text = std::fs::read_to_string(path).ok()?;
    match serde_json::from_str(&text) {
        Ok(v) => Some(v),
        Err(e) => {
            warn!(path = %path.display(), error = %e, "skipping an unreadable report file");
            None
        }
    }
}

fn model_dirs(root: &Path) -> Vec<PathBuf> {
    (0..)
        .map(|k| root.join("sparse").join(k.to_string()))
        .take_while(|p| p.is_dir())
        .filter(|p| p.join("images.bin").is_file() || p.join("images.txt").is_file())
        .collect()
}

fn read_model(dir: &Path) -> Result<Reconstruction, PipelineError> {
    if dir.join("images.bin").is_file() {
        Ok(read_binary(dir)?)
    } else {
        Ok(read_text(dir)?)
    }
}

/// The mapper's summary inside `summary.json`: the file itself on the course route, `mapper[0]` after
/// `reconstruct`.
fn mapper_summary(summary: &Value) -> Option<&Value> {
    if summary.get("registered_images").is_some() {
        Some(summary)
    } else {
        summary.get("mapper")?.get(0)
    }
}

fn summary_num_images(summary: Option<&Value>) -> Option<usize> {
    let s = summary?;
    s.get("num_images")
        .or_else(|| mapper_summary(s)?.get("num_images"))?
        .as_u64()
        .map(|n| n as usize)
}

fn strings(v: Option<&Value>) -> Vec<String> {
    v.and_then(Value::as_array)
        .map(|a| {
            a.iter()
                .filter_map(|x| x.as_str().map(str::to_string))
                .collect()
        })
        .unwrap_or_default()
}

fn num(v: &Value, key: &str) -> Option<f64> {
    v.get(key)?.as_f64()
}

fn text(v: &Value, key: &str) -> String {
    match v.get(key) {
        Some(Value::String(s)) => s.clone(),
        Some(Value::Null) | None => String::new(),
        Some(other) => other.to_string(),
    }
}

/// Every observation's reprojection error, per image (in keypoint order), in pixels.
struct ObservationErrors {
    per_image: HashMap<u32, Vec<(u32, Point3DId, f64)>>,
    all: Vec<f64>,
}

fn observation_errors(rec: &Reconstruction) -> ObservationErrors {
    let mut per_image = HashMap::new();
    let mut all = Vec::with_capacity(rec.num_observations());
    for image in rec.registered_images() {
        let Some(camera) = rec.camera(image.camera_id()) else {
            continue;
        };
        let mut obs = Vec::new();
        for (k, p2) in image.points2d().iter().enumerate() {
            let Some(pid) = p2.point3d_id else { continue };
            let Some(p3) = rec.point3d(pid) else { continue };
            let in_cam = image.cam_from_world.apply(&p3.xyz);
            let err = camera
                .img_from_cam(&in_cam)
                .map_or(f64::NAN, |px| (px - p2.xy).norm());
            all.push(err);
            obs.push((k as u32, pid, err));
        }
        per_image.insert(image.id().0, obs);
    }
    ObservationErrors { per_image, all }
}

fn mean(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (s, n) = values
        .filter(|v| v.is_finite())
        .fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    (n > 0).then(|| s / n as f64)
}

fn cards(
    page: &mut Page,
    rec: &Reconstruction,
    summary: Option<&Value>,
    errors: Option<&ObservationErrors>,
) {
    let total = summary_num_images(summary).unwrap_or(rec.num_images());
    page.card(
        "registered images",
        format!("{} of {total}", rec.num_reg_images()),
    );
    page.card("3-D points", fmt_num(rec.num_points3d() as f64));
    page.card("observations", fmt_num(rec.num_observations() as f64));
    if rec.num_points3d() > 0 {
        page.card(
            "mean track length",
            format!(
                "{:.2}",
                rec.num_observations() as f64 / rec.num_points3d() as f64
            ),
        );
    }
    if let Some(e) = errors.and_then(|e| mean(e.all.iter().copied())) {
        page.card("mean reprojection error", format!("{e:.3} px"));
    }
    if let Some(t) = summary.and_then(|s| num(s, "total_seconds")) {
        page.card("time", format!("{t:.1} s"));
    }
}

/// A camera's pinhole approximation: focal lengths and principal point in pixels.
fn pinhole(camera: &Camera) -> (f64, f64, f64, f64) {
    let model = camera.model;
    let f = model.focal_idxs();
    let (fx, fy) = match f {
        [i] => (camera.params[*i], camera.params[*i]),
        [i, j, ..] => (camera.params[*i], camera.params[*j]),
        [] => (camera.mean_focal_px(), camera.mean_focal_px()),
    };
    let c = camera.principal_point();
    (fx, fy, c.x, c.y)
}

/// A deterministic shuffle (a fixed-seed SplitMix64 Fisher–Yates), so that every prefix of the drawn
/// order is an even sample of the cloud and the same folder gives the same page.
fn shuffled(n: usize) -> Vec<u32> {
    let mut order: Vec<u32> = (0..n as u32).collect();
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    for i in (1..n).rev() {
        state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^= z >> 31;
        let j = (z % (i as u64 + 1)) as usize;
        order.swap(i, j);
    }
    order
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let mid = v.len() / 2;
    v.select_nth_unstable_by(mid, f64::total_cmp);
    v[mid]
}

fn build_viewer(
    root: &Path,
    rec: &Reconstruction,
    dense_dir: &Path,
    errors: Option<&ObservationErrors>,
    options: &ReportOptions,
    kinds: &mut Vec<String>,
) -> Viewer {
    let dense = {
        let path = dense_dir.join("fused.ply");
        if path.is_file() {
            match read_ply(&path) {
                Ok(c) => Some(c),
                Err(e) => {
                    warn!(error = %e, "leaving the dense cloud out of the report");
                    None
                }
            }
        } else {
            None
        }
    };
    // The centre and size from the densest cloud there is (medians and a percentile: a few far points
    // must not shrink the scene to a dot).
    let sparse: Vec<([f64; 3], [u8; 3], Point3DId)> = rec
        .points3d()
        .map(|(id, p)| ([p.xyz.x, p.xyz.y, p.xyz.z], p.color, id))
        .collect();
    let basis: Vec<[f64; 3]> = match &dense {
        Some(d) if !d.positions.is_empty() => d
            .positions
            .iter()
            .step_by(d.positions.len().div_ceil(200_000))
            .copied()
            .collect(),
        _ => sparse.iter().map(|p| p.0).collect(),
    };
    let centers: Vec<Vector3<f64>> = rec
        .registered_images()
        .map(|im| im.cam_from_world.center())
        .collect();
    let center = if basis.is_empty() {
        let c = centers.iter().fold(Vector3::zeros(), |a, c| a + c) / centers.len().max(1) as f64;
        [c.x, c.y, c.z]
    } else {
        [0, 1, 2].map(|k| median(basis.iter().map(|p| p[k]).collect()))
    };
    let cv = Vector3::from(center);
    let mut dists: Vec<f64> = basis
        .iter()
        .map(|p| (Vector3::from(*p) - cv).norm())
        .collect();
    dists.sort_by(f64::total_cmp);
    let mut radius = dists
        .get((dists.len() as f64 * 0.9) as usize)
        .copied()
        .unwrap_or(0.0);
    // The first view takes in the cameras too (they ring the scene, or stand back from a facade).
    let mut camera_dists: Vec<f64> = centers.iter().map(|c| (c - cv).norm()).collect();
    camera_dists.sort_by(f64::total_cmp);
    if let Some(&d) = camera_dists.get((camera_dists.len() as f64 * 0.9) as usize) {
        radius = radius.max(d);
    }
    if radius <= 0.0 {
        radius = 1.0;
    }
    // Up: against the mean of the cameras' image-y axes (y points down in the image).
    let down = rec
        .registered_images()
        .map(|im| im.cam_from_world.rotation.inverse() * Vector3::y())
        .fold(Vector3::zeros(), |a, d| a + d);
    let up = if down.norm() > 1e-9 {
        let u = -down.normalize();
        [u.x, u.y, u.z]
    } else {
        [0.0, -1.0, 0.0]
    };
    let mut viewer = Viewer::new(center, center, radius, up);

    // Budgets: the sparse cloud first (cameras point into it), the dense cloud gets the rest.
    let sparse_keep = sparse.len().min(options.max_points);
    let order = shuffled(sparse.len());
    let kept: Vec<usize> = order[..sparse_keep].iter().map(|&i| i as usize).collect();
    let mut index_of: HashMap<Point3DId, u32> = HashMap::with_capacity(sparse_keep);
    let mut positions = Vec::with_capacity(sparse_keep);
    let mut colors = Vec::with_capacity(sparse_keep);
    for (k, &i) in kept.iter().enumerate() {
        index_of.insert(sparse[i].2, k as u32);
        positions.push(viewer.local(sparse[i].0));
        colors.push(sparse[i].1);
    }
    let sparse_ply = root.join("sparse").join("0").join("points.ply");
    viewer.add_cloud(CloudLayer {
        name: "sparse",
        label: format!("Sparse cloud ({} points)", fmt_num(sparse.len() as f64)),
        positions: &positions,
        colors: &colors,
        total: sparse.len(),
        full: sparse_ply
            .is_file()
            .then(|| "../sparse/0/points.ply".into()),
        visible: dense.is_none(),
    });
    if let Some(d) = &dense {
        let budget = options.max_points.saturating_sub(sparse_keep).max(1);
        let order = shuffled(d.positions.len());
        let keep = &order[..d.positions.len().min(budget)];
        let positions: Vec<[f32; 3]> = keep
            .iter()
            .map(|&i| viewer.local(d.positions[i as usize]))
            .collect();
        let colors: Vec<[u8; 3]> = match &d.colors {
            Some(c) => keep.iter().map(|&i| c[i as usize]).collect(),
            None => vec![[200, 200, 200]; keep.len()],
        };
        viewer.add_cloud(CloudLayer {
            name: "dense",
            label: format!("Dense cloud ({} points)", fmt_num(d.positions.len() as f64)),
            positions: &positions,
            colors: &colors,
            total: d.positions.len(),
            full: Some("../dense/0/fused.ply".into()),
            visible: true,
        });
        kinds.push(format!(
            "dense cloud of {} points",
            fmt_num(d.positions.len() as f64)
        ));
    }
    for method in ["delaunay", "poisson"] {
        let path = dense_dir.join(format!("meshed-{method}.ply"));
        if !path.is_file() {
            continue;
        }
        let mesh = match read_mesh_ply(&path) {
            Ok(m) => m,
            Err(e) => {
                warn!(error = %e, "leaving a mesh out of the report");
                continue;
            }
        };
        let total_faces = mesh.faces.len();
        let (positions, colors, faces) = simplify(
            &mesh.positions,
            mesh.colors.as_deref(),
            &mesh.faces,
            options.max_mesh_faces,
        );
        let positions: Vec<[f32; 3]> = positions.iter().map(|p| viewer.local(*p)).collect();
        let label = if faces.len() < total_faces {
            format!(
                "{} mesh ({} of {} triangles)",
                capitalise(method),
                fmt_num(faces.len() as f64),
                fmt_num(total_faces as f64)
            )
        } else {
            format!(
                "{} mesh ({} triangles)",
                capitalise(method),
                fmt_num(total_faces as f64)
            )
        };
        viewer.add_mesh(MeshLayer {
            name: method,
            label,
            positions: &positions,
            colors: colors.as_deref(),
            faces: &faces,
            visible: false,
        });
        kinds.push(format!("{method} mesh"));
    }

    // Cameras, with their photos and observations.
    let images: Vec<_> = rec.registered_images().collect();
    let thumbs: Vec<Option<String>> = images
        .par_iter()
        .enumerate()
        .map(|(k, im)| {
            let path = root.join("images").join(&im.name);
            if k < options.max_thumbnails {
                thumbnail(&path, options.thumbnail_px).or_else(|| {
                    path.is_file()
                        .then(|| url_path(&format!("../images/{}", im.name)))
                })
            } else {
                path.is_file()
                    .then(|| url_path(&format!("../images/{}", im.name)))
            }
        })
        .collect();
    for (im, thumb) in images.iter().zip(thumbs) {
        let Some(camera) = rec.camera(im.camera_id()) else {
            continue;
        };
        let (fx, fy, cx, cy) = pinhole(camera);
        let r = &im.cam_from_world.rotation;
        // x_cam = R (x_local + origin) + t.
        let t = im.cam_from_world.translation + r * Vector3::from(viewer.origin());
        let obs_all = errors
            .and_then(|e| e.per_image.get(&im.id().0))
            .map(Vec::as_slice)
            .unwrap_or(&[]);
        let stride = obs_all
            .len()
            .div_ceil(options.max_observations_per_image.max(1))
            .max(1);
        let mut obs = Vec::new();
        let mut points = Vec::new();
        for &(k, pid, err) in obs_all.iter().step_by(stride) {
            let Some(p2) = im.point2d(k) else { continue };
            obs.push([p2.xy.x as f32, p2.xy.y as f32, err as f32]);
            if let Some(&i) = index_of.get(&pid) {
                points.push(i);
            }
        }
        let q = r.quaternion();
        viewer.add_camera(
            ViewerCamera {
                name: im.name.clone(),
                id: im.id().0,
                width: camera.width,
                height: camera.height,
                fx,
                fy,
                cx,
                cy,
                q: [q.w, q.i, q.j, q.k],
                t: [t.x, t.y, t.z],
                observations: obs_all.len(),
                mean_error_px: mean(obs_all.iter().map(|o| o.2)),
                thumb,
            },
            &obs,
            &points,
        );
    }
    viewer
}

fn capitalise(s: &str) -> String {
    let mut c = s.chars();
    c.next()
        .map(|f| f.to_uppercase().collect::<String>() + c.as_str())
        .unwrap_or_default()
}

/// A photo as a JPEG `data:` URL whose longer side is `px`.
fn thumbnail(path: &Path, px: u32) -> Option<String> {
    let img = image::open(path).ok()?.to_rgb8();
    let (w, h) = img.dimensions();
    let s = (px as f64 / w.max(h) as f64).min(1.0);
    let (tw, th) = (
        ((w as f64 * s).round() as u32).max(1),
        ((h as f64 * s).round() as u32).max(1),
    );
    let small: RgbImage = image::imageops::thumbnail(&img, tw, th);
    let mut bytes = Vec::new();
    let encoder = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, 80);
    small.write_with_encoder(encoder).ok()?;
    Some(data_url("image/jpeg", &bytes))
}

/// A mesh of at most about `max_faces` triangles by vertex clustering on a grid (vertices in one cell
/// merge into their mean; triangles that collapse go): coarse, but fast and enough for looking.
#[allow(clippy::type_complexity)]
fn simplify(
    positions: &[[f64; 3]],
    colors: Option<&[[u8; 3]]>,
    faces: &[[u32; 3]],
    max_faces: usize,
) -> (Vec<[f64; 3]>, Option<Vec<[u8; 3]>>, Vec<[u32; 3]>) {
    if faces.len() <= max_faces || positions.is_empty() {
        return (
            positions.to_vec(),
            colors.map(<[_]>::to_vec),
            faces.to_vec(),
        );
    }
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for p in positions {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    // A surface of F triangles has about F/2 vertices; cells scale with the area, so the side with the
    // square root of the ratio, tightened until the count fits.
    let diag = ((hi[0] - lo[0]).powi(2) + (hi[1] - lo[1]).powi(2) + (hi[2] - lo[2]).powi(2)).sqrt();
    let mean_edge = diag / (positions.len() as f64).sqrt().max(1.0);
    let mut cell = mean_edge * (faces.len() as f64 / max_faces as f64).sqrt();
    loop {
        let mut cell_of: HashMap<[i64; 3], u32> = HashMap::new();
        let mut sums: Vec<([f64; 3], [u32; 3], u32)> = Vec::new();
        let mut remap = Vec::with_capacity(positions.len());
        for (i, p) in positions.iter().enumerate() {
            let key = [0, 1, 2].map(|k| ((p[k] - lo[k]) / cell).floor() as i64);
            let next = sums.len() as u32;
            let c = *cell_of.entry(key).or_insert(next);
            if c == next {
                sums.push(([0.0; 3], [0; 3], 0));
            }
            let s = &mut sums[c as usize];
            for k in 0..3 {
                s.0[k] += p[k];
                if let Some(col) = colors {
                    s.1[k] += u32::from(col[i][k]);
                }
            }
            s.2 += 1;
            remap.push(c);
        }
        let mut seen = std::collections::HashSet::new();
        let mut out_faces = Vec::new();
        for f in faces {
            let g = f.map(|v| remap[v as usize]);
            if g[0] == g[1] || g[1] == g[2] || g[0] == g[2] {
                continue;
            }
            let mut key = g;
            key.sort_unstable();
            if seen.insert(key) {
                out_faces.push(g);
            }
        }
        if out_faces.len() <= max_faces {
            let out_pos = sums
                .iter()
                .map(|s| s.0.map(|v| v / f64::from(s.2)))
                .collect();
            let out_col =
                colors.map(|_| sums.iter().map(|s| s.1.map(|v| (v / s.2) as u8)).collect());
            return (out_pos, out_col, out_faces);
        }
        cell *= 1.25;
    }
}

/// One bar per stage of a report's `stages` array (named by `name_key`), noting the re-used ones.
fn stage_bars(stages: &[Value], name_key: &str) -> Vec<Bar> {
    stages
        .iter()
        .map(|s| Bar {
            label: text(s, name_key),
            value: num(s, "seconds").unwrap_or(0.0),
            note: if s.get("reused").and_then(Value::as_bool) == Some(true) {
                "re-used".into()
            } else {
                String::new()
            },
        })
        .collect()
}

fn run_section(page: &mut Page, summary: &Value) {
    let mut html = String::new();
    if let Some(stages) = summary.get("stages").and_then(Value::as_array) {
        let bars = stage_bars(stages, "name");
        let total = num(summary, "total_seconds").unwrap_or(0.0);
        html += &svg::caption(
            svg::bar_chart("Time per stage", &bars, "s"),
            &format!("{total:.1} s in all; re-used stages were done by an earlier run."),
        );
        let rows: Vec<Vec<String>> = stages
            .iter()
            .map(|s| {
                vec![
                    escape(&text(s, "name")),
                    format!("{:.2}", num(s, "seconds").unwrap_or(0.0)),
                    escape(&text(s, "detail")),
                ]
            })
            .collect();
        html += &table(&["stage", "seconds", "what it did"], &rows);
    }
    if let Some(m) = mapper_summary(summary) {
        if let Some(sec) = m.get("seconds").and_then(Value::as_object) {
            let bars: Vec<Bar> = sec
                .iter()
                .map(|(k, v)| Bar {
                    label: k.replace('_', " "),
                    value: v.as_f64().unwrap_or(0.0),
                    note: String::new(),
                })
                .collect();
            html += &svg::caption(
                svg::bar_chart("Mapper phases", &bars, "s"),
                "Where the incremental mapper spent its time.",
            );
        }
        let mut facts = Vec::new();
        if let Some(pair) = m.get("initial_pair").and_then(Value::as_array) {
            let names: Vec<String> = pair.iter().filter_map(|v| v.as_str().map(escape)).collect();
            facts.push(vec!["initial pair".into(), names.join(" – ")]);
        }
        let order = strings(m.get("registered_images"));
        if !order.is_empty() {
            let shown: Vec<String> = order.iter().take(200).map(|n| escape(n)).collect();
            let more = if order.len() > 200 {
                format!(" … and {} more", order.len() - 200)
            } else {
                String::new()
            };
            facts.push(vec![
                "registration order".into(),
                format!("<span class=\"order\">{}{more}</span>", shown.join(" → ")),
            ]);
        }
        for (key, label) in [
            (
                "mean_reprojection_error_before_final_ba_px",
                "reprojection error before the final BA",
            ),
            (
                "mean_reprojection_error_after_final_ba_px",
                "reprojection error after the final BA",
            ),
        ] {
            if let Some(v) = num(m, key) {
                facts.push(vec![label.into(), format!("{v:.4} px")]);
            }
        }
        if let Some(ba) = m.get("final_ba").filter(|v| v.is_object()) {
            facts.push(vec![
                "final bundle adjustment".into(),
                format!(
                    "cost {} → {} in {} iterations ({}){}",
                    fmt_num(num(ba, "initial_cost").unwrap_or(f64::NAN)),
                    fmt_num(num(ba, "final_cost").unwrap_or(f64::NAN)),
                    text(ba, "num_iterations"),
                    escape(&text(ba, "termination")),
                    if ba.get("usable").and_then(Value::as_bool) == Some(false) {
                        ", not usable"
                    } else {
                        ""
                    }
                ),
            ]);
        }
        for (key, label) in [
            ("num_local_ba", "local bundle adjustments"),
            ("num_global_ba", "global bundle adjustments"),
        ] {
            if let Some(v) = num(m, key) {
                facts.push(vec![label.into(), fmt_num(v)]);
            }
        }
        if !facts.is_empty() {
            html += &table(&["", ""], &facts);
        }
        if let Some(attempts) = m.get("initial_pair_attempts").and_then(Value::as_array)
            && !attempts.is_empty()
        {
            let rows: Vec<Vec<String>> = attempts
                .iter()
                .map(|a| {
                    vec![
                        format!(
                            "{} – {}",
                            escape(&text(a, "image_a")),
                            escape(&text(a, "image_b"))
                        ),
                        text(a, "num_inliers"),
                        num(a, "median_tri_angle_deg").map_or("–".into(), |v| format!("{v:.1}°")),
                        if a.get("accepted").and_then(Value::as_bool) == Some(true) {
                            "accepted".into()
                        } else {
                            escape(&text(a, "reason"))
                        },
                    ]
                })
                .collect();
            html += "<h3>Initial pair candidates</h3>";
            html += &table(
                &["pair", "inliers", "median triangulation angle", "outcome"],
                &rows,
            );
        }
    }
    if !html.is_empty() {
        page.section("Run", html);
    }
}

fn images_section(
    page: &mut Page,
    rec: &Reconstruction,
    summary: Option<&Value>,
    errors: Option<&ObservationErrors>,
) {
    let mut rows = Vec::new();
    let order: HashMap<String, usize> = summary
        .and_then(mapper_summary)
        .map(|m| strings(m.get("registered_images")))
        .unwrap_or_default()
        .into_iter()
        .enumerate()
        .map(|(k, n)| (n, k + 1))
        .collect();
    for im in rec.registered_images() {
        let obs = errors.and_then(|e| e.per_image.get(&im.id().0));
        rows.push((
            im.name.clone(),
            vec![
                escape(&im.name),
                format!(
                    "<span class=\"ok\">registered</span>{}",
                    order
                        .get(&im.name)
                        .map(|k| format!(" (#{k})"))
                        .unwrap_or_default()
                ),
                obs.map_or(0, Vec::len).to_string(),
                obs.and_then(|o| mean(o.iter().map(|x| x.2)))
                    .map_or("–".into(), |e| format!("{e:.3}")),
            ],
        ));
    }
    let mut failed = 0;
    if let Some(s) = summary {
        let mut push_failure = |image: String, reason: String| {
            failed += 1;
            rows.push((
                image.clone(),
                vec![
                    escape(&image),
                    format!(
                        "<span class=\"bad\">not registered</span>: {}",
                        escape(&reason)
                    ),
                    "–".into(),
                    "–".into(),
                ],
            ));
        };
        if let Some(list) = s
            .get("unregistered_images")
            .and_then(Value::as_array)
            .or_else(|| mapper_summary(s)?.get("unregistered_images")?.as_array())
        {
            for f in list {
                match f {
                    Value::String(name) => push_failure(name.clone(), "in no model".into()),
                    v => push_failure(text(v, "image"), text(v, "reason")),
                }
            }
        }
        for name in strings(s.get("failed_images")) {
            push_failure(name, "could not be read".into());
        }
    }
    rows.sort_by(|a, b| a.0.cmp(&b.0));
    rows.dedup_by(|a, b| a.0 == b.0);
    let n = rows.len();
    let shown: Vec<Vec<String>> = rows.into_iter().take(5000).map(|r| r.1).collect();
    let mut html = format!(
        "<p>{} registered, {failed} not. Click a camera in the 3-D view to see its photo and observations.</p>",
        rec.num_reg_images()
    );
    html += &table(
        &[
            "image",
            "status",
            "observations",
            "mean reprojection error (px)",
        ],
        &shown,
    );
    if n > 5000 {
        let _ = write!(html, "<p>… and {} more images.</p>", n - 5000);
    }
    page.section("Images", html);
}

fn matches_section(page: &mut Page, root: &Path, rec: &Reconstruction, summary: Option<&Value>) {
    // Verified inliers per pair: from the database when there is one (all images), else from the mapper's
    // pair reports (the course route).
    let mut names: Vec<String> = Vec::new();
    let mut pairs: Vec<(String, String, f64, f64)> = Vec::new();
    let db_path = root.join("database.db");
    if db_path.is_file() {
        match read_db_pairs(&db_path) {
            Ok((n, p)) => {
                names = n;
                pairs = p;
            }
            Err(e) => warn!(error = %e, "leaving the match matrix out of the report"),
        }
    }
    if pairs.is_empty()
        && let Some(list) = summary
            .and_then(mapper_summary)
            .and_then(|m| m.get("pairs"))
            .and_then(Value::as_array)
    {
        for p in list {
            pairs.push((
                text(p, "image_a"),
                text(p, "image_b"),
                num(p, "num_matches").unwrap_or(0.0),
                num(p, "num_inliers").unwrap_or(0.0),
            ));
        }
        let mut set: Vec<String> = rec.images().map(|im| im.name.clone()).collect();
        set.sort();
        names = set;
    }
    if pairs.is_empty() || names.len() < 2 {
        return;
    }
    let n = names.len();
    let index: HashMap<&str, usize> = names
        .iter()
        .enumerate()
        .map(|(k, s)| (s.as_str(), k))
        .collect();
    let mut inliers = vec![0.0; n * n];
    let mut raw = vec![0.0; n * n];
    for (a, b, m, v) in &pairs {
        let (Some(&i), Some(&j)) = (index.get(a.as_str()), index.get(b.as_str())) else {
            continue;
        };
        inliers[i * n + j] = *v;
        inliers[j * n + i] = *v;
        raw[i * n + j] = *m;
        raw[j * n + i] = *m;
    }
    let verified = pairs.iter().filter(|p| p.3 > 0.0).count();
    let mut html = format!(
        "<p>{} pairs matched, {verified} verified with inliers. Point at a cell for the pair and its count.</p><div class=\"row\">",
        pairs.len()
    );
    html += &svg::caption(
        svg::heat_map("Verified inliers per pair", &names, &inliers, "inliers"),
        "Images in name order; a cell's colour is the pair's number of inlier matches.",
    );
    html += &svg::caption(
        svg::heat_map(
            "Matches per pair (before verification)",
            &names,
            &raw,
            "matches",
        ),
        "The ratio-tested descriptor matches that went into geometric verification.",
    );
    html += "</div>";
    page.section("Matches", html);
}

#[allow(clippy::type_complexity)]
fn read_db_pairs(
    path: &Path,
) -> Result<(Vec<String>, Vec<(String, String, f64, f64)>), PipelineError> {
    let db = Database::open(path)?;
    let images = db.images()?;
    let by_id: BTreeMap<u32, String> = images.iter().map(|im| (im.id.0, im.name.clone())).collect();
    let mut names: Vec<String> = by_id.values().cloned().collect();
    names.sort();
    let raw: HashMap<(u32, u32), usize> = db
        .match_pairs()?
        .into_iter()
        .map(|p| ((p.image_a.0, p.image_b.0), p.num_matches))
        .collect();
    let mut pairs = Vec::new();
    let mut seen = std::collections::HashSet::new();
    for p in db.two_view_geometry_pairs()? {
        let key = (p.image_a.0, p.image_b.0);
        seen.insert(key);
        let (Some(a), Some(b)) = (by_id.get(&key.0), by_id.get(&key.1)) else {
            continue;
        };
        pairs.push((
            a.clone(),
            b.clone(),
            raw.get(&key).copied().unwrap_or(0) as f64,
            p.num_matches as f64,
        ));
    }
    for (key, m) in raw {
        if seen.contains(&key) {
            continue;
        }
        if let (Some(a), Some(b)) = (by_id.get(&key.0), by_id.get(&key.1)) {
            pairs.push((a.clone(), b.clone(), m as f64, 0.0));
        }
    }
    Ok((names, pairs))
}

fn model_section(
    page: &mut Page,
    rec: &Reconstruction,
    errors: Option<&ObservationErrors>,
    models: &[PathBuf],
) {
    let mut html = String::from("<div class=\"row\">");
    let lengths: Vec<f64> = rec
        .points3d()
        .map(|(_, p)| p.track().len() as f64)
        .collect();
    let max_len = lengths.iter().copied().fold(2.0f64, f64::max).min(30.0);
    html += &svg::caption(
        svg::histogram(
            "Track length",
            "images observing a point",
            &lengths,
            (max_len as usize).saturating_sub(1).max(1),
            Some(max_len),
        ),
        "How many images see each 3-D point.",
    );
    if let Some(e) = errors {
        html += &svg::caption(
            svg::histogram("Reprojection error", "pixels", &e.all, 40, Some(4.0)),
            "Every observation's distance from its point's projection, after bundle adjustment.",
        );
    }
    html += "</div>";
    if models.len() > 1 {
        let rows: Vec<Vec<String>> = models
            .iter()
            .enumerate()
            .map(|(k, dir)| {
                let (imgs, pts) = read_model(dir)
                    .map(|m| (m.num_reg_images(), m.num_points3d()))
                    .unwrap_or((0, 0));
                vec![format!("sparse/{k}"), imgs.to_string(), fmt_num(pts as f64)]
            })
            .collect();
        html += "<p>This workspace holds several models (groups of images that share no matches); the 3-D view shows the first.</p>";
        html += &table(&["model", "images", "points"], &rows);
    }
    page.section("Model", html);
}

/// `<img>`s of the PNG files under `dir` whose names start with `prefix`, at most `max`.
fn gallery(report_dir: &Path, sub: &str, max: usize, shown: &mut Vec<PathBuf>) -> String {
    let dir = report_dir.join(sub);
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return String::new();
    };
    let mut files: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "png"))
        .collect();
    files.sort();
    let mut html = String::from("<div class=\"gallery\">");
    for f in files.iter().take(max) {
        let name = f
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let _ = write!(
            html,
            "<figure><img loading=\"lazy\" src=\"{}\" alt=\"{n}\"><figcaption>{n}</figcaption></figure>",
            url_path(&format!("{sub}/{name}")),
            n = escape(&name)
        );
    }
    html.push_str("</div>");
    if files.len() > max {
        let _ = write!(
            html,
            "<p>{} more in <code>report/{sub}/</code>.</p>",
            files.len() - max
        );
    }
    shown.push(dir);
    html
}

fn dense_section(page: &mut Page, report_dir: &Path, shown: &mut Vec<PathBuf>) {
    let Some(d) = read_json(&report_dir.join("dense.json")) else {
        return;
    };
    let mut html = String::new();
    if let Some(stages) = d.get("stages").and_then(Value::as_array) {
        let bars = stage_bars(stages, "stage");
        html += &svg::caption(
            svg::bar_chart("Dense stages", &bars, "s"),
            &format!("{:.1} s in all.", num(&d, "total_seconds").unwrap_or(0.0)),
        );
    }
    html += &facts_table(&d);
    html += "<h3>Depth maps</h3>";
    html += &gallery(report_dir, "depth", 8, shown);
    html += "<h3>Normal maps</h3>";
    html += &gallery(report_dir, "normal", 8, shown);
    page.section("Dense", html);
}

/// A stage report's top-level numbers and strings as a two-column table (none: nothing).
fn facts_table(report: &Value) -> String {
    let facts: Vec<Vec<String>> = report
        .as_object()
        .map(|o| {
            o.iter()
                .filter(|(_, v)| v.is_number() || v.is_string())
                .map(|(k, v)| vec![escape(&k.replace('_', " ")), escape(&scalar(v))])
                .collect()
        })
        .unwrap_or_default();
    if facts.is_empty() {
        String::new()
    } else {
        table(&["", ""], &facts)
    }
}

fn scalar(v: &Value) -> String {
    match v {
        Value::Number(n) => n.as_f64().map_or(n.to_string(), fmt_num),
        Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

fn surfaces_section(page: &mut Page, report_dir: &Path, shown: &mut Vec<PathBuf>) {
    let mut html = String::new();
    for kind in ["delaunay", "poisson", "textured"] {
        let json = if kind == "textured" {
            "texture.json".to_string()
        } else {
            format!("mesh-{kind}.json")
        };
        let Some(r) = read_json(&report_dir.join(&json)) else {
            continue;
        };
        let _ = write!(
            html,
            "<h3>{}</h3>",
            if kind == "textured" {
                "Textured mesh".into()
            } else {
                format!("{} mesh", capitalise(kind))
            }
        );
        html += &facts_table(&r);
        html += "<div class=\"gallery\">";
        for side in ["front", "back"] {
            let file = format!("mesh-{kind}-{side}.png");
            let p = report_dir.join(&file);
            if p.is_file() {
                let _ = write!(
                    html,
                    "<figure><img loading=\"lazy\" src=\"{file}\" alt=\"{file}\"><figcaption>{side}</figcaption></figure>"
                );
                shown.push(p);
            }
        }
        html += "</div>";
    }
    if report_dir.join("texture-held-out").is_dir() {
        html += "<h3>Held-out photos: the photo, the textured mesh, the vertex colours</h3>";
        html += &gallery(report_dir, "texture-held-out", 6, shown);
    }
    if !html.is_empty() {
        page.section("Surfaces", html);
    }
}

/// `(step, seconds, batch PSNR, validation PSNR)` rows of a radiance-field run's `progress.csv`.
fn read_progress(path: &Path) -> Vec<(f64, f64, f64, Option<f64>)> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Vec::new();
    };
    text.lines()
        .skip(1)
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            if f.len() != 5 {
                return None;
            }
            Some((
                f[0].parse().ok()?,
                f[1].parse().ok()?,
                f[3].parse().ok()?,
                f[4].parse().ok(),
            ))
        })
        .collect()
}

fn nerf_section(page: &mut Page, root: &Path, dir: &Path, shown: &mut Vec<PathBuf>) {
    let rows = read_progress(&dir.join("progress.csv"));
    let mut html = String::new();
    if let Some(last) = rows.last() {
        let best_val = rows.iter().filter_map(|r| r.3).fold(f64::NAN, f64::max);
        page.card("training steps", fmt_num(last.0));
        page.card("training time", format!("{:.1} min", last.1 / 60.0));
        if best_val.is_finite() {
            page.card("held-out PSNR", format!("{best_val:.2} dB"));
        }
        let batch: Vec<(f64, f64)> = rows.iter().map(|r| (r.1, r.2)).collect();
        let val: Vec<(f64, f64)> = rows.iter().filter_map(|r| Some((r.1, r.3?))).collect();
        html += &svg::caption(
            svg::line_chart(
                "PSNR against training time",
                "seconds",
                "PSNR (dB)",
                &[
                    Line {
                        name: "training batches".into(),
                        points: batch,
                    },
                    Line {
                        name: "held-out view".into(),
                        points: val,
                    },
                ],
            ),
            "Batch PSNR is measured on the rays trained on; the held-out view was not trained on.",
        );
    }
    // The held-out photo, the last render of it and their difference.
    let rel = |p: &Path| -> String {
        p.strip_prefix(root).map_or_else(
            |_| p.display().to_string(),
            |r| format!("../{}", r.display()),
        )
    };
    let val_dir = dir.join("val");
    let last_render = std::fs::read_dir(&val_dir).ok().and_then(|entries| {
        entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.file_name()
                    .is_some_and(|n| n.to_string_lossy().starts_with("step_"))
            })
            .max()
    });
    if let Some(render) = last_render {
        let truth = val_dir.join("held_out.png");
        html += "<h3>Held-out view</h3><div class=\"gallery triplet\">";
        if truth.is_file() {
            let _ = write!(
                html,
                "<figure><img src=\"{}\" alt=\"photo\"><figcaption>photo (not trained on)</figcaption></figure>",
                url_path(&rel(&truth))
            );
        }
        let _ = write!(
            html,
            "<figure><img src=\"{}\" alt=\"render\"><figcaption>render, {}</figcaption></figure>",
            url_path(&rel(&render)),
            escape(
                &render
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default()
            )
        );
        if truth.is_file()
            && let Some(err) = error_image(&truth, &render)
        {
            let _ = write!(
                html,
                "<figure><img src=\"{err}\" alt=\"error\"><figcaption>|photo − render|, ×4</figcaption></figure>"
            );
        }
        html += "</div>";
    }
    let gifs: Vec<PathBuf> = [dir.to_path_buf(), root.join("report")]
        .iter()
        .filter_map(|d| std::fs::read_dir(d).ok())
        .flatten()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "gif"))
        .collect();
    for g in gifs {
        let _ = write!(
            html,
            "<h3>Orbit</h3><img src=\"{}\" alt=\"orbit\">",
            url_path(&rel(&g))
        );
        shown.push(g);
    }
    if !html.is_empty() {
        page.section("Radiance field", html);
    }
}

/// The absolute difference of two same-sized images, ×4, as a PNG `data:` URL.
fn error_image(a: &Path, b: &Path) -> Option<String> {
    let a = image::open(a).ok()?.to_rgb8();
    let b = image::open(b).ok()?.to_rgb8();
    if a.dimensions() != b.dimensions() {
        return None;
    }
    let mut out = RgbImage::new(a.width(), a.height());
    for ((pa, pb), po) in a.pixels().zip(b.pixels()).zip(out.pixels_mut()) {
        for k in 0..3 {
            po[k] = (i16::from(pa[k]) - i16::from(pb[k]))
                .unsigned_abs()
                .saturating_mul(4)
                .min(255) as u8;
        }
    }
    let mut bytes = Vec::new();
    out.write_to(
        &mut std::io::Cursor::new(&mut bytes),
        image::ImageFormat::Png,
    )
    .ok()?;
    Some(data_url("image/png", &bytes))
}

/// The figures in `report/` that no section showed (the course route's, the stages' PNGs).
fn figures_section(page: &mut Page, report_dir: &Path, shown: &[PathBuf]) {
    let Ok(entries) = std::fs::read_dir(report_dir) else {
        return;
    };
    let mut files: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "png" || x == "gif"))
        .filter(|p| !shown.contains(p))
        .collect();
    if files.is_empty() {
        return;
    }
    files.sort();
    let mut html = String::from("<div class=\"gallery wide\">");
    for f in files.iter().take(60) {
        let name = f
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let _ = write!(
            html,
            "<figure><img loading=\"lazy\" src=\"{}\" alt=\"{n}\"><figcaption>{n}</figcaption></figure>",
            url_path(&name),
            n = escape(&name)
        );
    }
    html.push_str("</div>");
    page.section("Figures", html);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A `n × n` grid of squares in the plane z = 0, two triangles each.
    fn grid(n: u32) -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
        let positions = (0..=n)
            .flat_map(|y| (0..=n).map(move |x| [f64::from(x), f64::from(y), 0.0]))
            .collect();
        let at = |x: u32, y: u32| y * (n + 1) + x;
        let faces = (0..n)
            .flat_map(|y| {
                (0..n).flat_map(move |x| {
                    [
                        [at(x, y), at(x + 1, y), at(x + 1, y + 1)],
                        [at(x, y), at(x + 1, y + 1), at(x, y + 1)],
                    ]
                })
            })
            .collect();
        (positions, faces)
    }

    #[test]
    fn simplified_meshes_fit_the_budget_and_keep_the_surface() {
        let (p, f) = grid(200);
        let colors = vec![[100u8, 150, 200]; p.len()];
        let (sp, sc, sf) = simplify(&p, Some(&colors), &f, 5_000);
        assert!(sf.len() <= 5_000 && sf.len() > 1_000, "{} faces", sf.len());
        assert!(sf.iter().flatten().all(|&v| (v as usize) < sp.len()));
        // Still the square: every vertex inside it, in the plane, and its corners reached.
        assert!(
            sp.iter()
                .all(|v| v[2] == 0.0 && (0.0..=200.0).contains(&v[0]))
        );
        let span = sp.iter().map(|v| v[0]).fold(0.0f64, f64::max)
            - sp.iter().map(|v| v[0]).fold(f64::INFINITY, f64::min);
        assert!(span > 190.0, "{span}");
        assert!(sc.unwrap().iter().all(|c| *c == [100, 150, 200]));
        // A mesh within the budget is left as it is.
        let (_, _, same) = simplify(&p, None, &f, f.len());
        assert_eq!(same, f);
    }

    #[test]
    fn the_shuffle_is_a_fixed_permutation() {
        let a = shuffled(1000);
        assert_eq!(a, shuffled(1000));
        let mut sorted = a.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, (0..1000).collect::<Vec<u32>>());
        assert_ne!(a[..10], sorted[..10]);
    }
}
