//! `cairn evaluate`: a model against ground-truth cameras (`cairn_pipeline::evaluate`).

use std::path::PathBuf;

use anyhow::Result;
use cairn_io::ground_truth::GroundTruthFormat;
use cairn_pipeline::{Align, evaluate_model};
use clap::{Args, ValueEnum};

#[derive(Args)]
pub struct EvaluateArgs {
    /// The model to evaluate (a COLMAP folder, text or binary).
    #[arg(long)]
    pub model: PathBuf,
    /// The ground truth: a Middlebury `*_par.txt`, a folder of Strecha `.camera` files, or a COLMAP model.
    #[arg(long)]
    pub ground_truth: PathBuf,
    /// middlebury, strecha or colmap.
    #[arg(long)]
    pub format: GroundTruthFormat,
    /// How the model is aligned to the ground truth before the rotation and centre errors: `centers`
    /// (Umeyama on the camera centres, as the COLMAP and GLOMAP benchmarks do) or `poses` (centres and
    /// orientations: well posed even when the centres lie near a line).
    #[arg(long, value_enum, default_value_t = AlignArg::Centers)]
    pub align: AlignArg,
    /// Print the report as JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum AlignArg {
    Centers,
    Poses,
}

pub fn run(args: EvaluateArgs) -> Result<()> {
    let align = match args.align {
        AlignArg::Centers => Align::Centers,
        AlignArg::Poses => Align::Poses,
    };
    let e = evaluate_model(&args.model, &args.ground_truth, args.format, align)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&e)?);
    } else {
        print!("{e}");
    }
    Ok(())
}
