//! `cairn reconstruct`: a folder of photos to cameras and a sparse cloud (`cairn_pipeline::reconstruct`).

use std::path::PathBuf;

use anyhow::{Result, bail};
use cairn_core::CameraModel;
use cairn_features::pairs::PairSelection;
use cairn_pipeline::{CameraOptions, ReconstructOptions, Workspace, reconstruct};
use cairn_sfm::{MapperKind, MapperOptions};
use clap::{Args, ValueEnum};

use crate::progress::Bars;

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Matcher {
    /// Every pair of images.
    Exhaustive,
    /// Each image with the next `--overlap` images in name order (video, walks around an object).
    Sequential,
}

#[derive(Args)]
pub struct ReconstructArgs {
    /// The folder of photos (PNG, JPEG, PGM, PPM); other files are skipped.
    #[arg(long)]
    pub images: PathBuf,
    /// The output folder, a COLMAP workspace: `database.db`, `sparse/K` (COLMAP bin + text, `points.ply`),
    /// `images` (a link to the photos), `report/summary.json`.
    #[arg(long)]
    pub out: PathBuf,
    /// The camera model (COLMAP's names; default SIMPLE_RADIAL). Needed with --camera-params.
    #[arg(long)]
    pub camera_model: Option<CameraModel>,
    /// Known intrinsics in the model's parameter order (e.g. fx,fy,cx,cy for PINHOLE), held fixed. Without
    /// them, focal length and distortion start from a prior and are refined.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub camera_params: Option<Vec<f64>>,
    /// One camera for every image (all images the same size).
    #[arg(long)]
    pub single_camera: bool,
    #[arg(long, value_enum, default_value = "exhaustive")]
    pub matcher: Matcher,
    /// For `--matcher sequential`: how many following images each image is matched with.
    #[arg(long, default_value_t = 10)]
    pub overlap: usize,
    /// Images are shrunk so that their larger side is at most this, in pixels.
    #[arg(long, default_value_t = 3200)]
    pub max_image_size: usize,
    /// SIFT features kept per image.
    #[arg(long, default_value_t = 8192)]
    pub max_num_features: usize,
    /// SIFT edge threshold. COLMAP's 10 here, not `cairn features`' 16: more keypoints find more
    /// correct matches, but exhaustive matching costs grow with their square, and with 10 the models
    /// already beat COLMAP's (BENCHMARKS.md); 16 makes Herz-Jesu about 25 % slower for AUC@1 +0.1.
    #[arg(long, default_value_t = 10.0)]
    pub edge_threshold: f32,
    /// SIFT octaves (COLMAP's 4 here; `cairn features` takes as many as the image allows, up to 8).
    #[arg(long, default_value_t = 4)]
    pub num_octaves: usize,
    /// The most models built from images that fall apart in disconnected groups.
    #[arg(long, default_value_t = 10)]
    pub max_models: usize,
    /// `incremental`: one image after another from an initial pair (COLMAP's mapper); `global`: every
    /// rotation, then every position and point at once, then bundle adjustment (GLOMAP's).
    #[arg(long, default_value_t = MapperKind::Incremental)]
    pub mapper: MapperKind,
    /// Worker threads of every stage, bundle adjustment included (default: all cores). The result does
    /// not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Seed of every random choice (verification's and the mapper's RANSAC, PatchMatch's hypotheses).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Go on to multi-view stereo: depth and normal maps and a dense cloud in `dense/0` (as `cairn dense`).
    #[arg(long)]
    pub dense: bool,
    #[command(flatten)]
    pub dense_flags: crate::dense::DenseFlags,
    /// Then a surface from the dense cloud (as `cairn mesh`; implies --dense).
    #[arg(long)]
    pub mesh: bool,
    #[command(flatten)]
    pub mesh_flags: crate::mesh::MeshFlags,
    /// Then texture the mesh from the photos (as `cairn texture`; implies --dense --mesh).
    #[arg(long)]
    pub texture: bool,
}

impl ReconstructArgs {
    pub fn options(&self) -> Result<ReconstructOptions, cairn_pipeline::PipelineError> {
        let defaults = ReconstructOptions::default();
        Ok(ReconstructOptions {
            cameras: CameraOptions::given(
                self.camera_model,
                self.camera_params.clone(),
                self.single_camera,
            )?,
            sift: cairn_features::SiftOptions {
                max_image_size: self.max_image_size,
                max_num_features: self.max_num_features,
                edge_threshold: self.edge_threshold,
                num_octaves: self.num_octaves,
                ..defaults.sift
            },
            pairs: match self.matcher {
                Matcher::Exhaustive => PairSelection::Exhaustive,
                Matcher::Sequential => PairSelection::Sequential {
                    overlap: self.overlap,
                },
            },
            max_models: self.max_models,
            mapper: MapperOptions {
                kind: self.mapper,
                ..defaults.mapper.clone()
            },
            threads: self.threads,
            seed: self.seed,
            ..defaults
        })
    }
}

pub fn run(args: ReconstructArgs, quiet: bool) -> Result<()> {
    let workspace = Workspace::at(&args.out);
    let options = args.options()?;
    let out = reconstruct(&args.images, &workspace, &options, &Bars::new(quiet))?;
    print!("{}", out.report);
    if out.models.is_empty() {
        bail!(
            "nothing could be reconstructed from {} image(s): {} (see {})",
            out.report.num_images,
            out.report.no_model_reason.as_deref().unwrap_or("no model"),
            workspace.report().join("summary.json").display()
        );
    }
    if args.dense || args.mesh || args.texture {
        let options = args.dense_flags.options(args.threads, args.seed);
        crate::dense::run_dense(&args.images, &workspace, &options, quiet)?;
    }
    if args.mesh || args.texture {
        let options = args.mesh_flags.options(0, args.threads);
        crate::mesh::mesh_workspace(&workspace, &options, quiet)?;
    }
    if args.texture {
        let options = cairn_pipeline::mesh::TextureStageOptions {
            mesh: Some(args.mesh_flags.method),
            figures: !args.mesh_flags.no_mesh_figures,
            threads: args.threads,
            ..Default::default()
        };
        crate::mesh::texture_workspace(&workspace, &options, quiet)?;
    }
    crate::report::print_path(workspace.root());
    Ok(())
}
