//! `cairn sfm`: the course route (`cairn_pipeline::course`). Calibrated images with precomputed matches to
//! cameras, a sparse cloud and bundle adjustment, with the report's figures.

use std::path::PathBuf;

use anyhow::Result;
use cairn_pipeline::Workspace;
use cairn_pipeline::course::{CourseOptions, run_course};
use cairn_sfm::{MapperKind, MapperOptions};
use clap::Args;

use crate::progress::Bars;

#[derive(Args)]
pub struct SfmArgs {
    /// The folder with `matching1.txt` … `matching{N-1}.txt` (and, by default, the images `1.png` …).
    #[arg(long)]
    pub matches_dir: PathBuf,
    /// `calibration.txt`: the 3×3 K.
    #[arg(long)]
    pub calibration: PathBuf,
    /// The output folder: `sparse/0` (COLMAP bin + text, points.ply) and `report/`.
    #[arg(long)]
    pub out: PathBuf,
    /// Where the photos are (for colours of the figures); default: the matches folder.
    #[arg(long)]
    pub images_dir: Option<PathBuf>,
    /// Number of images; default: one more than the number of match files.
    #[arg(long)]
    pub num_images: Option<usize>,
    /// Seed of every random choice.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// `incremental` (one image after another) or `global` (every rotation, then every position at once).
    #[arg(long, default_value_t = MapperKind::Incremental)]
    pub mapper: MapperKind,
    /// Skip the figures.
    #[arg(long)]
    pub no_figures: bool,
}

pub fn run(args: SfmArgs, quiet: bool) -> Result<()> {
    let workspace = Workspace::at(&args.out);
    let options = CourseOptions {
        images_dir: args.images_dir.clone(),
        num_images: args.num_images,
        mapper: MapperOptions {
            seed: args.seed,
            kind: args.mapper,
            ..MapperOptions::default()
        },
        figures: !args.no_figures,
    };
    let out = run_course(
        &args.matches_dir,
        &args.calibration,
        &workspace,
        &options,
        &Bars::new(quiet),
    )?;
    print!("{}", out.summary);
    println!("model in {}", workspace.sparse(0).display());
    crate::report::print_path(workspace.root());
    Ok(())
}
