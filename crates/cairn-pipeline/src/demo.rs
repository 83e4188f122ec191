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

use crate::{
    CameraOptions, PipelineError, ReconstructOptions, ReconstructReport, Workspace, reconstruct,
    write_json, write_sparse_model,
};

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
        }
    }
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
    let report = PhotoDemoReport {
        num_images: views.len(),
        camera_model: options.camera_model.name(),
        render_seconds,
        reconstruct: out.report,
        comparison,
        seconds: start.elapsed().as_secs_f64(),
    };
    write_json(&workspace.report().join("demo.json"), &report)?;
    Ok(report)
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
        }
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
