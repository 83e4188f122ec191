//! `cairn mesh` and `cairn texture`: surfaces from a dense workspace (`cairn_pipeline::mesh`).

use std::path::PathBuf;

use anyhow::Result;
use cairn_pipeline::Workspace;
use cairn_pipeline::mesh::{
    MeshMethod, MeshOptions, TextureStageOptions, mesh as run_mesher, texture as run_texturing,
};
use clap::Args;

use crate::progress::Bars;

/// The options `mesh` and `reconstruct --mesh` share.
#[derive(Args, Clone, Debug)]
pub struct MeshFlags {
    /// `poisson` (screened Poisson: smooth, watertight before trimming) or `delaunay` (a visibility graph
    /// cut on the Delaunay tetrahedra of the cloud: follows the points, no bulges where they end).
    #[arg(long, default_value = "poisson")]
    pub method: MeshMethod,
    /// Poisson: the octree's depth (the finest cells are the scene's extent / 2^depth).
    #[arg(long, default_value_t = MeshOptions::default().poisson.depth)]
    pub poisson_depth: u32,
    /// Poisson: remove faces whose sample density is below this (COLMAP's `trim`; 0 keeps all).
    #[arg(long, default_value_t = MeshOptions::default().poisson.trim)]
    pub poisson_trim: f64,
    /// Leave out the renders of the mesh (and the textured mesh) in `report/`.
    #[arg(long)]
    pub no_mesh_figures: bool,
}

impl MeshFlags {
    pub fn options(&self, model: usize, threads: Option<usize>) -> MeshOptions {
        let mut options = MeshOptions {
            model,
            method: self.method,
            figures: !self.no_mesh_figures,
            threads,
            ..MeshOptions::default()
        };
        options.poisson.depth = self.poisson_depth;
        options.poisson.trim = self.poisson_trim;
        options
    }
}

#[derive(Args)]
pub struct MeshArgs {
    /// The workspace `dense` wrote to; the mesh goes to `dense/K/meshed-METHOD.ply`.
    #[arg(long)]
    pub workspace: PathBuf,
    /// Which dense workspace, `dense/K`.
    #[arg(long, default_value_t = 0)]
    pub model: usize,
    #[command(flatten)]
    pub flags: MeshFlags,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
}

#[derive(Args)]
pub struct TextureArgs {
    /// The workspace `mesh` wrote to; the textured mesh goes to `dense/K/textured.{obj,mtl,glb}`.
    #[arg(long)]
    pub workspace: PathBuf,
    /// Which dense workspace, `dense/K`.
    #[arg(long, default_value_t = 0)]
    pub model: usize,
    /// Which mesh to texture (default: the Delaunay mesh when there is one, else the Poisson mesh).
    #[arg(long)]
    pub mesh: Option<MeshMethod>,
    /// Side of a texture page, in pixels.
    #[arg(long, default_value_t = TextureStageOptions::default().texture.page_size_px)]
    pub page_size: u32,
    /// Keep, per face, the photos whose colour disagrees with the others (the default drops them, as
    /// Waechter et al.'s photo-consistency check: people, cars and trees in front of the surface).
    #[arg(long)]
    pub no_photo_consistency: bool,
    /// Hold every N-th photo out of texturing and report the PSNR of the textured mesh rendered into
    /// them (and of the mesh's vertex colours), in `report/texture.json`.
    #[arg(long)]
    pub hold_out_every: Option<usize>,
    /// Leave out the renders of the textured mesh in `report/`.
    #[arg(long)]
    pub no_figures: bool,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
}

impl TextureArgs {
    pub fn options(&self) -> TextureStageOptions {
        let mut options = TextureStageOptions {
            model: self.model,
            mesh: self.mesh,
            hold_out_every: self.hold_out_every,
            figures: !self.no_figures,
            threads: self.threads,
            ..TextureStageOptions::default()
        };
        options.texture.page_size_px = self.page_size;
        options.texture.photo_consistency = !self.no_photo_consistency;
        options
    }
}

pub fn run_mesh(args: MeshArgs, quiet: bool) -> Result<()> {
    let workspace = Workspace::open(&args.workspace)?;
    mesh_workspace(
        &workspace,
        &args.flags.options(args.model, args.threads),
        quiet,
    )?;
    crate::report::print_path(workspace.root());
    Ok(())
}

/// Meshes and prints the report (also for `reconstruct --mesh`).
pub fn mesh_workspace(workspace: &Workspace, options: &MeshOptions, quiet: bool) -> Result<()> {
    let out = run_mesher(workspace, options, &Bars::new(quiet))?;
    println!("{}", out.report);
    Ok(())
}

pub fn run_texture(args: TextureArgs, quiet: bool) -> Result<()> {
    let workspace = Workspace::open(&args.workspace)?;
    texture_workspace(&workspace, &args.options(), quiet)?;
    crate::report::print_path(workspace.root());
    Ok(())
}

/// Textures and prints the report (also for `reconstruct --texture`).
pub fn texture_workspace(
    workspace: &Workspace,
    options: &TextureStageOptions,
    quiet: bool,
) -> Result<()> {
    let out = run_texturing(workspace, options, &Bars::new(quiet))?;
    println!("{}", out.report);
    Ok(())
}
