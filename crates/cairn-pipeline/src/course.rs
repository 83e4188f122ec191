//! The course route: calibrated images with precomputed matches (the course's `matchingI.txt` files and
//! `calibration.txt`) to cameras, a sparse cloud and bundle adjustment, with the report's figures.

use std::path::{Path, PathBuf};

use cairn_core::{Camera, CameraId, CameraModel, ImageId, Progress, Rigid3};
use cairn_io::course::{match_file, read_calibration, read_course_matches};
use cairn_plot::{Chart, PALETTE, Segment, draw_matches, hstack, save_png};
use cairn_sfm::{InputImage, Mapper, MapperOptions, MapperOutput, MatchGraph, PairInput};
use image::RgbImage;
use nalgebra::{Vector2, Vector3};
use tracing::{info, warn};

use crate::{PipelineError, Workspace, write_json, write_sparse_model};

/// Options of [`run_course`].
#[derive(Clone, Debug, Default)]
pub struct CourseOptions {
    /// Where the photos `1.png`, `2.png`, … are (colours of the figures); `None`: the matches folder.
    pub images_dir: Option<PathBuf>,
    /// Number of images; `None`: one more than the number of match files.
    pub num_images: Option<usize>,
    pub mapper: MapperOptions,
    /// Draw the report's figures.
    pub figures: bool,
}

/// The course data as the mapper's input, with the photos (`None` where unreadable).
pub struct CourseInput {
    pub graph: MatchGraph,
    pub photos: Vec<Option<RgbImage>>,
}

/// Reads the course's matches in `matches_dir` and the K of `calibration` into one PINHOLE camera (the
/// image size from the photos; without them, twice the principal point) and putative pairs.
pub fn read_course(
    matches_dir: &Path,
    calibration: &Path,
    images_dir: Option<&Path>,
    num_images: Option<usize>,
) -> Result<CourseInput, PipelineError> {
    let num_images = match num_images {
        Some(n) => n,
        None => {
            let files = (1..)
                .take_while(|&i| match_file(matches_dir, i).is_file())
                .count();
            if files == 0 {
                return Err(PipelineError::Io {
                    path: match_file(matches_dir, 1),
                    source: std::io::Error::new(std::io::ErrorKind::NotFound, "no match files"),
                });
            }
            files + 1
        }
    };
    info!(num_images, dir = %matches_dir.display(), "reading the matches");
    let course = read_course_matches(matches_dir, num_images)?;
    let [fx, fy, cx, cy] = read_calibration(calibration)?;
    let images_dir = images_dir.unwrap_or(matches_dir);
    let photos: Vec<Option<RgbImage>> = (1..=num_images)
        .map(|i| {
            let path = images_dir.join(format!("{i}.png"));
            match image::open(&path) {
                Ok(img) => Some(img.to_rgb8()),
                Err(e) => {
                    warn!(path = %path.display(), error = %e, "image not readable; figures without it");
                    None
                }
            }
        })
        .collect();
    let (width, height) = photos
        .iter()
        .flatten()
        .next()
        .map(|p| (p.width() as u64, p.height() as u64))
        .unwrap_or(((2.0 * cx).round() as u64, (2.0 * cy).round() as u64));
    let camera = Camera::new(
        CameraId(1),
        CameraModel::Pinhole,
        width,
        height,
        vec![fx, fy, cx, cy],
    )?;
    let graph = MatchGraph {
        cameras: vec![camera],
        images: course
            .keypoints
            .iter()
            .map(|(id, kps)| InputImage {
                id: *id,
                name: format!("{}.png", id.0),
                camera_id: CameraId(1),
                keypoints: kps.xy.clone(),
                colors: kps.colors.clone(),
            })
            .collect(),
        pairs: course
            .pairs
            .iter()
            .map(|p| PairInput {
                image_a: p.image_a,
                image_b: p.image_b,
                matches: p.matches.clone(),
                geometry: None,
            })
            .collect(),
    };
    Ok(CourseInput { graph, photos })
}

/// The course route into `workspace`: `sparse/0` (COLMAP binary and text, `points.ply`),
/// `report/summary.json` (the mapper's summary) and, with `options.figures`, the report's figures.
pub fn run_course(
    matches_dir: &Path,
    calibration: &Path,
    workspace: &Workspace,
    options: &CourseOptions,
    progress: &dyn Progress,
) -> Result<MapperOutput, PipelineError> {
    let input = read_course(
        matches_dir,
        calibration,
        options.images_dir.as_deref(),
        options.num_images,
    )?;
    let out =
        Mapper::new(options.mapper.clone())?.run_models_reporting(&input.graph, 1, progress)?;
    let Some(out) = out.into_iter().next() else {
        return Err(PipelineError::NoImages {
            path: matches_dir.to_path_buf(),
            details: String::new(),
        });
    };
    write_sparse_model(&out.reconstruction, &workspace.sparse(0))?;
    write_json(&workspace.report().join("summary.json"), &out.summary)?;
    if options.figures {
        figures(&out, &input.photos, &workspace.report())?;
    }
    // The report's camera panel shows the photos from `images/`.
    workspace.link_images(options.images_dir.as_deref().unwrap_or(matches_dir));
    crate::refresh_report(workspace.root());
    Ok(out)
}

fn photo(photos: &[Option<RgbImage>], id: ImageId, camera_size: (u32, u32)) -> RgbImage {
    photos
        .get((id.0 as usize).wrapping_sub(1))
        .and_then(|p| p.clone())
        .unwrap_or_else(|| {
            RgbImage::from_pixel(camera_size.0, camera_size.1, image::Rgb([90, 90, 90]))
        })
}

/// The report's figures into `dir`: matches before and after RANSAC, the first triangulated pair, the cloud
/// with its cameras from the top and the side, and the reprojection errors before and after bundle
/// adjustment. `photos[k]` is image `k + 1`'s photo, when readable.
pub fn figures(
    out: &MapperOutput,
    photos: &[Option<RgbImage>],
    dir: &Path,
) -> Result<(), PipelineError> {
    let rec = &out.reconstruction;
    let size = rec
        .cameras()
        .next()
        .map_or((800, 600), |c| (c.width as u32, c.height as u32));
    // 1. Matches of every pair, before and after RANSAC.
    for vp in &out.verified_pairs {
        let (Some(ka), Some(kb)) = (rec.image(vp.image_a), rec.image(vp.image_b)) else {
            continue;
        };
        let (a, b) = (
            photo(photos, vp.image_a, size),
            photo(photos, vp.image_b, size),
        );
        let seg = |m: &(u32, u32)| -> Option<Segment> {
            let pa = ka.point2d(m.0)?.xy;
            let pb = kb.point2d(m.1)?.xy;
            Some(((pa.x, pa.y), (pb.x, pb.y)))
        };
        let all: Vec<Segment> = vp.matches.iter().filter_map(seg).collect();
        let inliers: Vec<Segment> = vp
            .matches
            .iter()
            .zip(&vp.inlier_mask)
            .filter(|(_, ok)| **ok)
            .filter_map(|(m, _)| seg(m))
            .collect();
        let tag = format!("{}-{}", vp.image_a, vp.image_b);
        let before = draw_matches(
            &a,
            &b,
            &all,
            &vec![PALETTE[5]; all.len()],
            &format!("images {tag}: {} matches before RANSAC", all.len()),
        );
        let after = draw_matches(
            &a,
            &b,
            &inliers,
            &vec![PALETTE[2]; inliers.len()],
            &format!(
                "images {tag}: {} inliers after RANSAC ({})",
                inliers.len(),
                vp.geometry
                    .as_ref()
                    .map_or("not verified".into(), |g| format!("{:?}", g.configuration))
            ),
        );
        save_png(
            &before,
            &dir.join(format!("matches_{}_{}_before.png", vp.image_a, vp.image_b)),
        )?;
        save_png(
            &after,
            &dir.join(format!("matches_{}_{}_after.png", vp.image_a, vp.image_b)),
        )?;
    }

    // 2. The first pair: linear and non-linear triangulation from above (x right, z forward).
    if let Some(init) = &out.initial_pair {
        let cams = [init.cam_from_world_a, init.cam_from_world_b];
        let chart = |title: &str, pts: &[Vector3<f64>], color| {
            let xz: Vec<(f64, f64)> = central(pts).iter().map(|p| (p.x, p.z)).collect();
            let (centres, arrows) = camera_marks(&cams, extent(&xz) * 0.08, |p| (p.x, p.z));
            Chart::new(640, 560)
                .title(title)
                .x_label("x (first camera, unit baseline)")
                .y_label("z (depth)")
                .equal_aspect()
                .scatter("points", xz, color)
                .segments("viewing directions", arrows, PALETTE[7])
                .scatter("cameras", centres, PALETTE[5])
                .render()
        };
        let lin = chart(
            &format!("Linear triangulation ({} pts)", init.points_linear.len()),
            &init.points_linear,
            PALETTE[0],
        );
        let non = chart(
            &format!(
                "Non-linear triangulation ({} pts)",
                init.points_nonlinear.len()
            ),
            &init.points_nonlinear,
            PALETTE[2],
        );
        save_png(
            &hstack(&[&lin, &non]),
            &dir.join("initial_pair_triangulation.png"),
        )?;
    }

    // 3. The final model from above and from the side, with camera frusta.
    let points: Vec<Vector3<f64>> = rec.points3d().map(|(_, p)| p.xyz).collect();
    let poses: Vec<Rigid3> = rec.registered_images().map(|i| i.cam_from_world).collect();
    if !points.is_empty() && !poses.is_empty() {
        let camera = rec.cameras().next().cloned();
        let view = |title: &str, xl: &str, yl: &str, f: &dyn Fn(&Vector3<f64>) -> (f64, f64)| {
            let pts: Vec<(f64, f64)> = central(&points).iter().map(f).collect();
            let scale = extent(&pts) * 0.06;
            let frusta = camera
                .as_ref()
                .map(|c| frustum_segments(&poses, c, scale, f))
                .unwrap_or_default();
            let centres: Vec<(f64, f64)> = poses.iter().map(|p| f(&p.center())).collect();
            Chart::new(720, 560)
                .title(title)
                .x_label(xl)
                .y_label(yl)
                .equal_aspect()
                .scatter("points", pts, PALETTE[0])
                .segments("camera frusta", frusta, PALETTE[5])
                .scatter("camera centres", centres, PALETTE[7])
                .render()
        };
        let top = view(
            &format!(
                "From above: {} points, {} cameras",
                points.len(),
                poses.len()
            ),
            "x",
            "z",
            &|p| (p.x, p.z),
        );
        // Image y points down: plot -y so that up is up.
        let side = view("From the side", "z", "-y (up)", &|p| (p.z, -p.y));
        save_png(&hstack(&[&top, &side]), &dir.join("model_top_side.png"))?;
    }

    // 4. Reprojection errors before and after the final bundle adjustment.
    if !out.errors_before_final_ba_px.is_empty() {
        let hi = 4.0;
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
        let img = Chart::new(720, 480)
            .title("Reprojection error, final bundle adjustment")
            .x_label("reprojection error (px)")
            .y_label("observations")
            .x_range(0.0, hi)
            .bins(40)
            .histogram(
                format!(
                    "before BA (mean {:.3} px)",
                    mean(&out.errors_before_final_ba_px)
                ),
                out.errors_before_final_ba_px.clone(),
                PALETTE[1],
            )
            .histogram(
                format!(
                    "after BA (mean {:.3} px)",
                    mean(&out.errors_after_final_ba_px)
                ),
                out.errors_after_final_ba_px.clone(),
                PALETTE[0],
            )
            .render();
        save_png(&img, &dir.join("reprojection_error_histogram.png"))?;
    }
    info!(dir = %dir.display(), "figures written");
    Ok(())
}

/// The points within the 2nd-98th percentile box of every axis: a few far points (nearly parallel rays)
/// would otherwise squeeze the cloud into a corner of the plot.
fn central(points: &[Vector3<f64>]) -> Vec<Vector3<f64>> {
    if points.len() < 20 {
        return points.to_vec();
    }
    let mut bounds = [(0.0, 0.0); 3];
    for (axis, b) in bounds.iter_mut().enumerate() {
        let mut v: Vec<f64> = points.iter().map(|p| p[axis]).collect();
        v.sort_by(f64::total_cmp);
        let lo = v[v.len() * 2 / 100];
        let hi = v[(v.len() * 98 / 100).min(v.len() - 1)];
        *b = (lo, hi);
    }
    points
        .iter()
        .filter(|p| (0..3).all(|a| p[a] >= bounds[a].0 && p[a] <= bounds[a].1))
        .copied()
        .collect()
}

fn extent(pts: &[(f64, f64)]) -> f64 {
    let (mut lo, mut hi) = ((f64::MAX, f64::MAX), (f64::MIN, f64::MIN));
    for &(x, y) in pts {
        lo = (lo.0.min(x), lo.1.min(y));
        hi = (hi.0.max(x), hi.1.max(y));
    }
    let e = (hi.0 - lo.0).max(hi.1 - lo.1);
    if e.is_finite() && e > 0.0 { e } else { 1.0 }
}

/// Camera centres and a short viewing-direction segment each, projected by `f`.
fn camera_marks(
    poses: &[Rigid3],
    length: f64,
    f: impl Fn(&Vector3<f64>) -> (f64, f64),
) -> (Vec<(f64, f64)>, Vec<Segment>) {
    let centres = poses.iter().map(|p| f(&p.center())).collect();
    let arrows = poses
        .iter()
        .map(|p| {
            let c = p.center();
            (f(&c), f(&(c + p.viewing_direction() * length)))
        })
        .collect();
    (centres, arrows)
}

/// The edges of each camera's frustum (centre to the four image corners at depth `depth`, and the image
/// rectangle), projected by `f`.
fn frustum_segments(
    poses: &[Rigid3],
    camera: &Camera,
    depth: f64,
    f: &dyn Fn(&Vector3<f64>) -> (f64, f64),
) -> Vec<Segment> {
    let (w, h) = (camera.width as f64, camera.height as f64);
    let corners_px = [
        Vector2::new(0.0, 0.0),
        Vector2::new(w, 0.0),
        Vector2::new(w, h),
        Vector2::new(0.0, h),
    ];
    let mut out = Vec::new();
    for pose in poses {
        let world_from_cam = pose.inverse();
        let c = pose.center();
        let corners: Vec<Vector3<f64>> = corners_px
            .iter()
            .filter_map(|px| camera.cam_from_img(px))
            .map(|xn| world_from_cam.apply(&(Vector3::new(xn.x, xn.y, 1.0) * depth)))
            .collect();
        for (i, k) in corners.iter().enumerate() {
            out.push((f(&c), f(k)));
            out.push((f(k), f(&corners[(i + 1) % corners.len()])));
        }
    }
    out
}
