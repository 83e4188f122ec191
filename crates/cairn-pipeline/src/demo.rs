//! The demo (feature `demo`): the real pipeline on photos whose cameras are known. A seeded, textured
//! synthetic scene is rendered to photos ([`cairn_testkit::RenderScene`]: boxes and spheres on a ground
//! plane, Lambertian shading with shadows, the camera model's lens distortion), [`reconstruct`] runs on
//! them as on a user's photos (SIFT, matching, verification, mapping), and the model is compared with the
//! true cameras after a Sim(3) alignment. The keypoint-level demo ([`keypoint_demo`]) skips the photos:
//! the mapper alone on a synthetic scene's noisy correspondences.

use std::collections::HashMap;
use std::time::Instant;

use cairn_core::{CameraModel, ImageId, Progress, Stage};
use cairn_io::colmap::{ModelFormat, read_model, write_model};
use cairn_scene::{ModelStats, Reconstruction};
use cairn_sfm::{InputImage, Mapper, MapperOptions, MatchGraph, PairInput};
use cairn_testkit::{
    Comparison, RenderOptions, RenderScene, SceneConfig, SyntheticScene, compare, demo_views,
    views_reconstruction,
};
use serde::Serialize;

use crate::dense::{DenseReport, DenseWorkspace, MapKind};
use crate::mesh::{
    MeshMethod, MeshOptions, TextureStageOptions, TextureStageReport, mesh, texture,
};
use crate::{
    CameraOptions, PipelineError, ReconstructOptions, ReconstructReport, Workspace, reconstruct,
    write_json, write_sparse_model,
};
use crate::{
    ChamferDistance, CloudScore, DenseOptions, chamfer_distance, dense, sample_mesh, score_cloud,
};
use cairn_mesh::topology::Topology;

/// Mild, realistic distortion for each model, every extra parameter non-zero, so that the demo (and the
/// pycolmap check that projects its points) exercises all of them.
pub fn demo_distortion(model: CameraModel) -> Vec<f64> {
    let d: &[f64] = match model {
        CameraModel::SimplePinhole | CameraModel::Pinhole => &[],
        CameraModel::SimpleRadial => &[-0.02],
        CameraModel::Radial => &[-0.02, 0.004],
        CameraModel::OpenCv => &[-0.02, 0.004, 0.0008, -0.0005],
        CameraModel::OpenCvFisheye => &[0.01, -0.003, 0.0008, -0.0001],
        CameraModel::FullOpenCv => &[-0.02, 0.004, 0.0008, -0.0005, 0.0003, 0.01, -0.002, 0.0004],
    };
    d.to_vec()
}

/// Options of [`photo_demo`].
#[derive(Clone, Debug)]
pub struct PhotoDemoOptions {
    /// Photos on a ring around the scene (30° apart for 12). Default 12.
    pub num_images: usize,
    pub width: u64,
    pub height: u64,
    pub focal_px: f64,
    /// The lens, rendered with [`demo_distortion`] and given to `reconstruct` as known. Default
    /// SIMPLE_RADIAL.
    pub camera_model: CameraModel,
    /// Gaussian noise of the photos, in 8-bit grey levels. Default 1.
    pub noise_std_8bit: f32,
    /// Seed of the scene, the cameras, the render and the reconstruction.
    pub seed: u64,
    pub threads: Option<usize>,
    /// Go on to multi-view stereo with these options and score the dense cloud against the rendered
    /// surface; `None` stops at the sparse model. Default: [`PhotoDemoOptions::DENSE_MAX_IMAGE_SIZE`].
    pub dense: Option<DenseOptions>,
    /// After the dense stage, mesh the cloud (Poisson and Delaunay), texture the mesh, and score both
    /// against the rendered surface and held-out photos. Default true.
    pub surfaces: bool,
}

impl PhotoDemoOptions {
    /// The demo's depth maps are at most this wide: 640 × 480 keeps the dense stage to about half a
    /// minute on two cores.
    pub const DENSE_MAX_IMAGE_SIZE: usize = 640;
}

impl Default for PhotoDemoOptions {
    fn default() -> Self {
        Self {
            num_images: 12,
            width: 1024,
            height: 768,
            focal_px: 920.0,
            camera_model: CameraModel::SimpleRadial,
            noise_std_8bit: 1.0,
            seed: 1,
            threads: None,
            dense: Some(DenseOptions {
                max_image_size: Self::DENSE_MAX_IMAGE_SIZE,
                ..DenseOptions::default()
            }),
            surfaces: true,
        }
    }
}

/// The demo's dense cloud against the rendered surface.
#[derive(Clone, Debug, Serialize)]
pub struct DemoDenseReport {
    pub report: DenseReport,
    /// The scored region's extent (the diagonal of the true surface's bounding box there), scene units.
    pub extent: f64,
    /// At 0.2 % and 1 % of the extent.
    pub scores: Vec<CloudScore>,
    /// The geometric depth maps against the rendered depth where both have a value: the median relative
    /// error and the share within 1 %.
    pub median_depth_error: f64,
    pub depth_within_1pct: f64,
    /// Share of the true pixels (in the scored region) with a depth.
    pub depth_completeness: f64,
    /// The meshes and the texture, when asked for.
    pub surfaces: Option<DemoSurfacesReport>,
}

/// One mesh of the demo against the rendered surface (both in the truth's frame, in the scored region).
#[derive(Clone, Debug, Serialize)]
pub struct DemoMeshScore {
    pub method: MeshMethod,
    pub vertices: usize,
    pub faces: usize,
    pub seconds: f64,
    pub topology: Topology,
    /// Capped at 5 % of the extent.
    pub chamfer: ChamferDistance,
    /// At 0.2 % and 1 % of the extent.
    pub scores: Vec<CloudScore>,
}

/// The demo's surfaces: `report/demo.json`'s `dense.surfaces`.
#[derive(Clone, Debug, Serialize)]
pub struct DemoSurfacesReport {
    pub meshes: Vec<DemoMeshScore>,
    /// The Delaunay mesh textured from three photos in four, scored in the fourth.
    pub texture: TextureStageReport,
    /// `truth_from_estimate` as a row-major 4 × 4 matrix (`s·R | t`): how `bench/mesh` maps meshes of the
    /// workspace onto `truth/surface.ply` (the true surface's samples in the scored region).
    pub truth_from_estimate_4x4: [[f64; 4]; 4],
}

/// The demo's promise: every photo registered, every rotation within this of the truth.
pub const DEMO_MAX_ROTATION_ERROR_DEG: f64 = 0.1;

/// What [`photo_demo`] did: `report/demo.json`.
#[derive(Clone, Debug, Serialize)]
pub struct PhotoDemoReport {
    pub num_images: usize,
    pub camera_model: &'static str,
    pub render_seconds: f64,
    pub reconstruct: ReconstructReport,
    /// The largest model against the true cameras; `None` when fewer than two images were registered.
    pub comparison: Option<Comparison>,
    /// The dense stage, when asked for and a model was built.
    pub dense: Option<DemoDenseReport>,
    pub seconds: f64,
}

/// Renders the demo scene's photos into `workspace`'s `images/` and its true cameras into `truth/`
/// (COLMAP binary), then reconstructs the photos into the workspace with the true intrinsics given and
/// compares the model with the truth. Reports [`Stage::Rendering`] (one unit per photo) and
/// [`reconstruct`]'s stages.
pub fn photo_demo(
    workspace: &Workspace,
    options: &PhotoDemoOptions,
    progress: &dyn Progress,
) -> Result<PhotoDemoReport, PipelineError> {
    let start = Instant::now();
    let scene = RenderScene::demo(options.seed)?;
    let lens = (options.camera_model, demo_distortion(options.camera_model));
    let views = demo_views(
        options.num_images,
        options.width,
        options.height,
        options.focal_px,
        options.seed,
        Some(lens),
    )?;
    let truth = views_reconstruction(&views)?;
    write_model(&truth, &workspace.root().join("truth"), ModelFormat::Binary)?;
    let images = workspace.images();
    std::fs::create_dir_all(&images).map_err(|source| PipelineError::Io {
        path: images.clone(),
        source,
    })?;
    let render = RenderOptions {
        noise_std_8bit: options.noise_std_8bit,
        seed: options.seed,
        ..RenderOptions::default()
    };
    progress.begin(Stage::Rendering, views.len() as u64);
    for (i, view) in views.iter().enumerate() {
        let photo = scene.render_view(view, i, &render)?;
        let path = images.join(&view.name);
        let img = image::RgbImage::from_raw(photo.width as u32, photo.height as u32, photo.rgb)
            .ok_or_else(|| PipelineError::InvalidOption {
                name: "demo",
                reason: format!(
                    "{}: the render's buffer is not {}x{} RGB",
                    path.display(),
                    photo.width,
                    photo.height
                ),
            })?;
        cairn_plot::save_png(&img, &path)?;
        progress.advance_to(i as u64 + 1);
    }
    progress.end();
    let render_seconds = start.elapsed().as_secs_f64();

    let camera = &views[0].camera;
    let reconstruct_options = ReconstructOptions {
        cameras: CameraOptions {
            model: camera.model,
            params: Some(camera.params.clone()),
            single_camera: true,
        },
        seed: options.seed,
        threads: options.threads,
        ..ReconstructOptions::default()
    };
    let out = reconstruct(&images, workspace, &reconstruct_options, progress)?;
    let comparison = out.models.first().and_then(|m| compare(m, &truth));
    let dense_report = match (&options.dense, &comparison) {
        (Some(dense_options), Some(c)) => {
            let dense_options = DenseOptions {
                threads: options.threads,
                seed: options.seed,
                ..dense_options.clone()
            };
            Some(score_dense(
                &scene,
                &views,
                &images,
                workspace,
                &dense_options,
                options.surfaces,
                c,
                progress,
            )?)
        }
        _ => None,
    };
    let report = PhotoDemoReport {
        num_images: views.len(),
        camera_model: options.camera_model.name(),
        render_seconds,
        reconstruct: out.report,
        comparison,
        dense: dense_report,
        seconds: start.elapsed().as_secs_f64(),
    };
    write_json(&workspace.report().join("demo.json"), &report)?;
    crate::refresh_report(workspace.root());
    Ok(report)
}

/// The scored region: the ground inside this radius of the scene's centre and what stands on it (the
/// ring of cameras looks at it from all sides; farther ground is seen by few photos and at grazing angles).
const SCORED_RADIUS: f64 = 5.0;

fn in_scored_region(p: &nalgebra::Vector3<f64>) -> bool {
    p.x * p.x + p.y * p.y <= SCORED_RADIUS * SCORED_RADIUS
}

/// Runs [`dense`] on the demo's workspace and scores it: the fused cloud (mapped onto the truth by the
/// cameras' Sim(3)) against the rendered surface, and each geometric depth map against the depth
/// rendered from the true pose with the dense model's PINHOLE camera.
#[allow(clippy::too_many_arguments)]
fn score_dense(
    scene: &RenderScene,
    views: &[cairn_testkit::View],
    images: &std::path::Path,
    workspace: &Workspace,
    options: &DenseOptions,
    surfaces: bool,
    comparison: &Comparison,
    progress: &dyn Progress,
) -> Result<DemoDenseReport, PipelineError> {
    let out = dense(images, workspace, options, progress)?;
    let dense_dir = DenseWorkspace {
        root: workspace.dense(options.model),
    };
    let sim = &comparison.truth_from_estimate;
    let render = RenderOptions {
        samples_per_axis: 1,
        ..RenderOptions::default()
    };
    let mut truth_points: Vec<[f64; 3]> = Vec::new();
    let mut errors: Vec<f64> = Vec::new();
    let (mut within, mut true_pixels) = (0usize, 0usize);
    for view in views {
        let Some(image) = out.model.images().find(|i| i.name == view.name) else {
            continue;
        };
        let camera = out
            .model
            .camera(image.camera_id())
            .expect("a model's images have cameras");
        let truth = scene.render(camera, &view.cam_from_world, &render)?;
        let world_from_cam = view.cam_from_world.inverse();
        let estimated = {
            let path = dense_dir.depth_map(&view.name, MapKind::Geometric);
            path.is_file()
                .then(|| cairn_io::colmap::read_dense_map(&path))
                .transpose()?
        };
        for row in 0..truth.height {
            for col in 0..truth.width {
                let t = truth.depth_at(col, row) as f64;
                if t <= 0.0 {
                    continue;
                }
                let pixel = nalgebra::Vector2::new(col as f64 + 0.5, row as f64 + 0.5);
                let Some(xy) = camera.cam_from_img(&pixel) else {
                    continue;
                };
                let point = world_from_cam.apply(&(nalgebra::Vector3::new(xy.x, xy.y, 1.0) * t));
                if !in_scored_region(&point) {
                    continue;
                }
                truth_points.push([point.x, point.y, point.z]);
                true_pixels += 1;
                if let Some(map) = &estimated {
                    let d = map.data[row * truth.width + col] as f64 * sim.scale;
                    if d > 0.0 {
                        let e = (d - t).abs() / t;
                        errors.push(e);
                        within += usize::from(e <= 0.01);
                    }
                }
            }
        }
    }
    let cloud: Vec<[f64; 3]> = out
        .cloud
        .positions
        .iter()
        .map(|p| sim.apply(&nalgebra::Vector3::new(p[0], p[1], p[2])))
        .filter(in_scored_region)
        .map(|p| [p.x, p.y, p.z])
        .collect();
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for p in &truth_points {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let extent = (0..3).map(|k| (hi[k] - lo[k]).powi(2)).sum::<f64>().sqrt();
    let scores = [0.002, 0.01]
        .iter()
        .map(|f| score_cloud(&cloud, &truth_points, f * extent))
        .collect();
    errors.sort_unstable_by(f64::total_cmp);
    let surfaces = if surfaces {
        Some(score_surfaces(
            workspace,
            options,
            sim,
            &truth_points,
            extent,
            progress,
        )?)
    } else {
        None
    };
    let report = DemoDenseReport {
        report: out.report,
        extent,
        scores,
        median_depth_error: errors.get(errors.len() / 2).copied().unwrap_or(f64::NAN),
        depth_within_1pct: within as f64 / true_pixels.max(1) as f64,
        depth_completeness: errors.len() as f64 / true_pixels.max(1) as f64,
        surfaces,
    };
    Ok(report)
}

/// Meshes the demo's dense cloud both ways and scores the meshes against the true surface; textures the
/// Delaunay mesh from three photos in four and scores it in the fourth against the vertex-coloured
/// Poisson mesh; writes `truth/surface.ply`.
fn score_surfaces(
    workspace: &Workspace,
    dense_options: &DenseOptions,
    sim: &cairn_core::Sim3,
    truth_points: &[[f64; 3]],
    extent: f64,
    progress: &dyn Progress,
) -> Result<DemoSurfacesReport, PipelineError> {
    cairn_io::ply::write_ply(
        &workspace.root().join("truth").join("surface.ply"),
        &cairn_io::ply::PointCloud {
            positions: truth_points.to_vec(),
            ..Default::default()
        },
        cairn_io::ply::PlyOptions::default(),
    )?;
    let mut meshes = Vec::new();
    for method in [MeshMethod::Poisson, MeshMethod::Delaunay] {
        let options = MeshOptions {
            model: dense_options.model,
            method,
            threads: dense_options.threads,
            ..MeshOptions::default()
        };
        let out = mesh(workspace, &options, progress)?;
        let in_truth: Vec<[f64; 3]> = out
            .mesh
            .positions
            .iter()
            .map(|p| {
                let q = sim.apply(&nalgebra::Vector3::from(*p));
                [q.x, q.y, q.z]
            })
            .collect();
        let samples: Vec<[f64; 3]> = sample_mesh(&in_truth, &out.mesh.faces, 1e-3 * extent)
            .into_iter()
            .filter(|p| in_scored_region(&nalgebra::Vector3::from(*p)))
            .collect();
        meshes.push(DemoMeshScore {
            method,
            vertices: out.report.vertices,
            faces: out.report.faces,
            seconds: out.report.seconds,
            topology: out.report.topology,
            chamfer: chamfer_distance(&samples, truth_points, 0.05 * extent),
            scores: [0.002, 0.01]
                .iter()
                .map(|f| score_cloud(&samples, truth_points, f * extent))
                .collect(),
        });
    }

    // Held-out texture quality: the Delaunay mesh (what `cairn texture` picks) against the vertex-coloured
    // Poisson mesh.
    let textured = texture(
        workspace,
        &TextureStageOptions {
            model: dense_options.model,
            mesh: Some(MeshMethod::Delaunay),
            hold_out_every: Some(4),
            threads: dense_options.threads,
            ..TextureStageOptions::default()
        },
        progress,
    )?;
    let m = sim.scale * sim.rotation.to_rotation_matrix().into_inner();
    let t = sim.translation;
    let row = |r: usize| [m[(r, 0)], m[(r, 1)], m[(r, 2)], t[r]];
    Ok(DemoSurfacesReport {
        meshes,
        texture: textured.report,
        truth_from_estimate_4x4: [row(0), row(1), row(2), [0.0, 0.0, 0.0, 1.0]],
    })
}

/// What [`keypoint_demo`] did: `report/summary.json`.
#[derive(Clone, Debug, Serialize)]
pub struct KeypointDemoReport {
    pub config: SceneConfig,
    /// The reconstructed model, as read back from `sparse/0`.
    pub stats: ModelStats,
    /// Mean reprojection error of the true model against the noisy keypoints, in pixels.
    pub truth_reprojection_error_px: f64,
    /// The truth read back from `truth/` against the truth in memory: what writing the files lost.
    pub read_back: Option<Comparison>,
    /// The reconstruction read back from `sparse/0` against the truth.
    pub reconstruction: Option<Comparison>,
    pub reconstruction_seconds: f64,
}

/// The mapper alone on a synthetic scene's noisy keypoint correspondences: the pairs of images at most
/// `overlap` apart in camera order (around the ring when `ring`), as a sequential matcher would pair
/// photos taken one after another. Writes `truth/`, `sparse/0` and `report/summary.json`.
pub fn keypoint_demo(
    workspace: &Workspace,
    config: &SceneConfig,
    overlap: usize,
    ring: bool,
) -> Result<KeypointDemoReport, PipelineError> {
    let scene = SyntheticScene::generate(config)?;
    let mut truth = scene.truth.clone();
    let truth_reprojection_error_px = truth.update_reprojection_errors();
    let truth_dir = workspace.root().join("truth");
    write_model(&truth, &truth_dir, ModelFormat::Binary)?;
    let read_back = compare(&read_model(&truth_dir)?, &scene.truth);

    let t = Instant::now();
    let mapper = Mapper::new(MapperOptions {
        seed: config.seed,
        ..MapperOptions::default()
    })?;
    let n = scene.images.len();
    let overlap = overlap.max(1);
    let near = |i: usize, j: usize| {
        let d = i.abs_diff(j);
        (if ring { d.min(n - d) } else { d }) <= overlap
    };
    let out = mapper.run(&keypoint_graph(&scene, near))?;
    let reconstruction_seconds = t.elapsed().as_secs_f64();
    let sparse = workspace.sparse(0);
    write_sparse_model(&out.reconstruction, &sparse)?;
    let rec: Reconstruction = read_model(&sparse)?;
    let report = KeypointDemoReport {
        config: config.clone(),
        stats: ModelStats::of(&rec),
        truth_reprojection_error_px,
        read_back,
        reconstruction: compare(&rec, &scene.truth),
        reconstruction_seconds,
    };
    write_json(&workspace.report().join("summary.json"), &report)?;
    crate::refresh_report(workspace.root());
    Ok(report)
}

/// The mapper's input from a synthetic scene: its cameras, noisy keypoints and the correspondences of the
/// pairs of images that `near(i, j)` keeps (`i`, `j`: positions in the scene's camera order), as a matcher
/// that found every true match would give them.
pub fn keypoint_graph(scene: &SyntheticScene, near: impl Fn(usize, usize) -> bool) -> MatchGraph {
    let order: HashMap<ImageId, usize> = scene
        .images
        .iter()
        .enumerate()
        .map(|(k, i)| (i.id, k))
        .collect();
    MatchGraph {
        cameras: scene.cameras.clone(),
        images: scene
            .images
            .iter()
            .map(|i| InputImage {
                id: i.id,
                name: i.name.clone(),
                camera_id: i.camera_id,
                keypoints: i.keypoints.iter().map(|k| k.xy).collect(),
                colors: Vec::new(),
            })
            .collect(),
        pairs: scene
            .correspondences_by_pair()
            .into_iter()
            .filter(|((a, b), _)| near(order[a], order[b]))
            .map(|((a, b), cs)| PairInput {
                image_a: a,
                image_b: b,
                matches: cs
                    .iter()
                    .map(|c| (c.point2d_idx_a, c.point2d_idx_b))
                    .collect(),
                geometry: None,
            })
            .collect(),
    }
}

impl PhotoDemoReport {
    /// Every photo registered, every rotation within [`DEMO_MAX_ROTATION_ERROR_DEG`] of the truth.
    pub fn kept_its_promise(&self) -> bool {
        self.comparison.as_ref().is_some_and(|c| {
            c.num_common == self.num_images
                && c.max_rotation_error_deg < DEMO_MAX_ROTATION_ERROR_DEG
        })
    }
}

impl std::fmt::Display for PhotoDemoReport {
    /// The reconstruction's report, then the model against the true cameras.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.reconstruct)?;
        match &self.comparison {
            Some(c) => writeln!(
                f,
                "Against the true cameras (after Sim(3) alignment): {}/{} photos registered, rotation error \
                 median {:.4}°, max {:.4}°, centre error median {:.2e}, max {:.2e} of the scene; rendering \
                 {:.1} s, all {:.1} s",
                c.num_common,
                self.num_images,
                c.median_rotation_error_deg,
                c.max_rotation_error_deg,
                c.median_relative_center_error,
                c.max_relative_center_error,
                self.render_seconds,
                self.seconds
            ),
            None => writeln!(f, "fewer than two photos registered: nothing to compare"),
        }?;
        if let Some(d) = &self.dense {
            write!(f, "{}", d.report)?;
            write!(f, "Dense cloud against the rendered surface:")?;
            for s in &d.scores {
                write!(
                    f,
                    " at {:.2} ({:.1} % of the extent) precision {:.1} %, recall {:.1} %, F1 {:.1} %;",
                    s.tolerance,
                    100.0 * s.tolerance / d.extent,
                    100.0 * s.precision,
                    100.0 * s.recall,
                    100.0 * s.f1
                )?;
            }
            writeln!(
                f,
                " depth maps: median relative error {:.3} %, {:.1} % of the true pixels within 1 %",
                100.0 * d.median_depth_error,
                100.0 * d.depth_within_1pct
            )?;
            if let Some(s) = &d.surfaces {
                for m in &s.meshes {
                    writeln!(
                        f,
                        "Mesh ({}): {} faces in {:.1} s, Chamfer {:.3} % of the extent, F1 at 1 % {:.1} % \
                         (precision {:.1} %, recall {:.1} %), {} boundary and {} non-manifold edges",
                        m.method.name(),
                        m.faces,
                        m.seconds,
                        100.0 * m.chamfer.chamfer / d.extent,
                        100.0 * m.scores[1].f1,
                        100.0 * m.scores[1].precision,
                        100.0 * m.scores[1].recall,
                        m.topology.boundary_edges,
                        m.topology.non_manifold_edges
                    )?;
                }
                writeln!(f, "{}", s.texture)?;
            }
        }
        Ok(())
    }
}

impl std::fmt::Display for KeypointDemoReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "{}", self.stats)?;
        let noise = self.config.noise_px;
        writeln!(
            f,
            "Reprojection error of the true model against the noisy keypoints: {:.3} px \
             (Gaussian noise σ = {noise} px gives σ·√(π/2) = {:.3} px)",
            self.truth_reprojection_error_px,
            noise * std::f64::consts::FRAC_PI_2.sqrt()
        )?;
        match &self.reconstruction {
            Some(c) => writeln!(
                f,
                "Reconstructed from the keypoints in {:.2} s: {}/{} images registered; after Sim(3) \
                 alignment rotation error median {:.3}°, max {:.3}°, centre error median {:.2e}, max \
                 {:.2e} of the scene",
                self.reconstruction_seconds,
                c.num_common,
                c.num_common + c.num_missing,
                c.median_rotation_error_deg,
                c.max_rotation_error_deg,
                c.median_relative_center_error,
                c.max_relative_center_error
            ),
            None => writeln!(f, "the mapper registered fewer than two images"),
        }
    }
}
