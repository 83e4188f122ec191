//! `cairn dense`: multi-view stereo on a workspace that `reconstruct` wrote (`cairn_pipeline::dense`).

use std::path::{Path, PathBuf};

use anyhow::Result;
use cairn_mvs::FusionMethod;
use cairn_pipeline::{DenseOptions, Workspace, dense};
use clap::{Args, ValueEnum};

use crate::progress::Bars;

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Fusion {
    Neighbors,
    Colmap,
}

/// The options `dense` and `reconstruct --dense` share.
#[derive(Args, Clone, Debug)]
pub struct DenseFlags {
    /// Undistorted images and depth maps are shrunk so that their larger side is at most this, in pixels
    /// (0: full size).
    #[arg(long, default_value_t = 1600)]
    pub dense_max_image_size: usize,
    /// Source images per reference image.
    #[arg(long, default_value_t = 8)]
    pub max_source_images: usize,
    /// A fused point needs this many images that agree.
    #[arg(long, default_value_t = 3)]
    pub min_num_views: usize,
    /// How pixels become points: `neighbors` (each reference pixel with the agreeing pixel of each source
    /// image: a dense cloud) or `colmap` (COLMAP's stereo_fusion: a walk through the overlapping images,
    /// the median of all agreeing pixels: fewer points).
    #[arg(long, value_enum, default_value_t = Fusion::Neighbors)]
    pub fusion: Fusion,
    /// Leave out the colour-mapped depth and normal PNGs in `report/`.
    #[arg(long)]
    pub no_figures: bool,
}

impl DenseFlags {
    pub fn options(&self, threads: Option<usize>, seed: u64) -> DenseOptions {
        let mut options = DenseOptions {
            max_image_size: self.dense_max_image_size,
            figures: !self.no_figures,
            threads,
            seed,
            ..DenseOptions::default()
        };
        options.views.max_source_images = self.max_source_images;
        options.fusion.min_num_views = self.min_num_views;
        options.fusion.method = match self.fusion {
            Fusion::Neighbors => FusionMethod::Neighbors,
            Fusion::Colmap => FusionMethod::Traversal,
        };
        options
    }
}

#[derive(Args)]
pub struct DenseArgs {
    /// The workspace `reconstruct` wrote; the dense model goes to its `dense/K`, figures to `report/`.
    #[arg(long)]
    pub workspace: PathBuf,
    /// The photos (default: the workspace's `images` link to the folder `reconstruct` read).
    #[arg(long)]
    pub images: Option<PathBuf>,
    /// Which sparse model, `sparse/K`.
    #[arg(long, default_value_t = 0)]
    pub model: usize,
    #[command(flatten)]
    pub flags: DenseFlags,
    /// Worker threads (default: all cores). The result does not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Seed of PatchMatch's random hypotheses.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

pub fn run(args: DenseArgs, quiet: bool) -> Result<()> {
    let workspace = Workspace::open(&args.workspace)?;
    let images = args.images.clone().unwrap_or_else(|| workspace.images());
    let options = DenseOptions {
        model: args.model,
        ..args.flags.options(args.threads, args.seed)
    };
    run_dense(&images, &workspace, &options, quiet)?;
    crate::report::print_path(workspace.root());
    Ok(())
}

/// Runs the dense stage and prints its report (also for `reconstruct --dense`).
pub fn run_dense(
    images: &Path,
    workspace: &Workspace,
    options: &DenseOptions,
    quiet: bool,
) -> Result<()> {
    let out = dense(images, workspace, options, &Bars::new(quiet))?;
    print!("{}", out.report);
    println!(
        "dense cloud: {}",
        workspace.dense(options.model).join("fused.ply").display()
    );
    Ok(())
}
