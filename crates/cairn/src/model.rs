//! `cairn model`: statistics and format conversion of COLMAP models.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use cairn_io::colmap::{ModelFormat, read_model, write_model};
use cairn_io::ply::{PlyEncoding, PlyOptions, PointCloud, write_ply};
use cairn_scene::ModelStats;
use clap::{Subcommand, ValueEnum};

#[derive(Subcommand)]
pub enum ModelCommand {
    /// Print the statistics of a model (like COLMAP's model_analyzer).
    Stats {
        /// Folder with cameras, images and points3D (.bin or .txt).
        dir: PathBuf,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Convert a model to text, binary or a PLY point cloud.
    Convert {
        /// Folder with the model to read (.bin or .txt).
        input: PathBuf,
        /// Folder to write the model into (text, bin), or the .ply file to write.
        output: PathBuf,
        #[arg(long, value_enum)]
        to: ConvertTarget,
        /// For --to ply: write ASCII instead of binary little-endian.
        #[arg(long)]
        ascii: bool,
    },
}

#[derive(Clone, Copy, ValueEnum)]
pub enum ConvertTarget {
    Text,
    Bin,
    Ply,
}

pub fn run(command: ModelCommand) -> Result<()> {
    match command {
        ModelCommand::Stats { dir, json } => {
            let rec = read_model(&dir)
                .with_context(|| format!("reading the model in {}", dir.display()))?;
            let stats = ModelStats::of(&rec);
            if json {
                println!("{}", serde_json::to_string_pretty(&stats)?);
            } else {
                println!("{stats}");
            }
        }
        ModelCommand::Convert {
            input,
            output,
            to,
            ascii,
        } => {
            if ascii && !matches!(to, ConvertTarget::Ply) {
                bail!("--ascii applies to --to ply only");
            }
            let rec = read_model(&input)
                .with_context(|| format!("reading the model in {}", input.display()))?;
            match to {
                ConvertTarget::Text | ConvertTarget::Bin => {
                    let format = if matches!(to, ConvertTarget::Text) {
                        ModelFormat::Text
                    } else {
                        ModelFormat::Binary
                    };
                    write_model(&rec, &output, format)
                        .with_context(|| format!("writing the model to {}", output.display()))?;
                }
                ConvertTarget::Ply => {
                    let encoding = if ascii {
                        PlyEncoding::Ascii
                    } else {
                        PlyEncoding::BinaryLittleEndian
                    };
                    let options = PlyOptions {
                        encoding,
                        ..PlyOptions::default()
                    };
                    write_ply(&output, &PointCloud::from_reconstruction(&rec), options)
                        .with_context(|| format!("writing {}", output.display()))?;
                }
            }
            let stats = ModelStats::of(&rec);
            eprintln!(
                "wrote {} ({} cameras, {} images, {} points)",
                output.display(),
                stats.cameras,
                stats.registered_images,
                stats.points
            );
        }
    }
    Ok(())
}
