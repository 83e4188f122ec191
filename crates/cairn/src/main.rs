//! `cairn`: the command line. One subcommand per stage of the pipeline.

mod ba;
mod demo;
mod dense;
mod evaluate;
mod features;
mod mesh;
mod model;
mod nerf;
mod progress;
mod reconstruct;
mod report;
mod sfm;

use anyhow::Result;
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "cairn",
    version,
    about = "Photos in, cameras and a 3-D model out."
)]
struct Cli {
    /// More log output (-v: debug, -vv: trace). RUST_LOG overrides it.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    verbose: u8,
    /// No progress bars and only warnings in the log.
    #[arg(short, long, global = true)]
    quiet: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Bundle adjustment of a BAL problem file.
    Ba(ba::BaArgs),
    /// Inspect and convert COLMAP models.
    Model {
        #[command(subcommand)]
        command: model::ModelCommand,
    },
    /// Radiance fields: train, render, orbit.
    Nerf {
        #[command(subcommand)]
        command: nerf::NerfCommand,
    },
    /// SIFT features of a folder of images into a COLMAP features database.
    Features(features::FeaturesArgs),
    /// Match a features database's images and verify the matches geometrically.
    Match(features::MatchArgs),
    /// Photos to cameras and a sparse cloud: features, matching, verification, mapping.
    Reconstruct(reconstruct::ReconstructArgs),
    /// Multi-view stereo on a reconstructed workspace: depth and normal maps, a fused dense cloud.
    Dense(dense::DenseArgs),
    /// A surface from the dense cloud: screened Poisson or Delaunay + graph cut, as a PLY mesh.
    Mesh(mesh::MeshArgs),
    /// Texture a mesh from the photos: OBJ + MTL + PNG pages and a binary glTF.
    Texture(mesh::TextureArgs),
    /// A model against ground-truth cameras: registered images, pose errors, relative-pose AUC.
    Evaluate(evaluate::EvaluateArgs),
    /// The course pipeline: calibrated images and precomputed matches to cameras and a sparse cloud.
    Sfm(sfm::SfmArgs),
    /// The HTML report of a workspace or a radiance-field run: a 3-D view of the cameras and clouds, the
    /// run's figures (`report/index.html`, one file that needs no network).
    Report(report::ReportArgs),
    /// The first thing to run: a seeded synthetic scene, written as a COLMAP model and a PLY cloud.
    Demo(demo::DemoArgs),
}

fn main() {
    let cli = Cli::parse();
    init_logging(cli.verbose, cli.quiet);
    progress::stop_on_ctrl_c();
    let quiet = cli.quiet;
    let result: Result<()> = match cli.command {
        Command::Ba(args) => ba::run(args, quiet),
        Command::Model { command } => model::run(command),
        Command::Demo(args) => demo::run(args, quiet),
        Command::Sfm(args) => sfm::run(args, quiet),
        Command::Features(args) => features::run_features(args, quiet),
        Command::Match(args) => features::run_match(args, quiet),
        Command::Reconstruct(args) => reconstruct::run(args, quiet),
        Command::Report(args) => report::run(args),
        Command::Dense(args) => dense::run(args, quiet),
        Command::Mesh(args) => mesh::run_mesh(args, quiet),
        Command::Texture(args) => mesh::run_texture(args, quiet),
        Command::Evaluate(args) => evaluate::run(args),
        Command::Nerf { command } => nerf::run(command, quiet),
    };
    if let Err(err) = result {
        eprintln!("error: {}", cairn_core::error_message(err.as_ref()));
        // 130: stopped by Ctrl-C (128 + SIGINT), as shells report it.
        std::process::exit(if progress::stop_was_requested() {
            130
        } else {
            1
        });
    }
}

fn init_logging(verbose: u8, quiet: bool) {
    let default = match verbose {
        _ if quiet => "warn",
        0 => "info",
        1 => "debug",
        _ => "trace",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(|| progress::LogWriter)
        // Colour codes only where a person reads them, not in logs captured to files.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_target(false)
        .without_time()
        .init();
}
