//! # cairn-io: model and point-cloud files
//!
//! - [`colmap`]: COLMAP's `cameras`, `images` and `points3D` files, text and binary, byte-compatible with
//!   COLMAP (numbers in text as C's `%.17g`, which round-trips every `f64`). COLMAP ≥ 3.12's extra
//!   `rigs`/`frames` files are ignored. Also the dense workspace's files: depth and normal maps,
//!   `fused.ply.vis`, and the stereo tools' `patch-match.cfg` and `fusion.cfg`.
//! - [`ground_truth`]: benchmark cameras (Middlebury `*_par.txt`, Strecha `.camera`, a COLMAP model).
//! - [`course`]: the course's match files (`matchingI.txt`) and `calibration.txt`.
//! - [`nerf_data`]: posed images for radiance fields (Blender `transforms_*.json`, LLFF, COLMAP + images).
//! - [`ply`]: PLY point clouds, binary little-endian and ASCII, with xyz, optional rgb and normals.
//! - [`mesh`]: triangle meshes (vertex-coloured and textured) in memory.
//! - [`obj`] and [`glb`]: textured meshes as OBJ + MTL + PNG pages, and as binary glTF 2.0 with the pages
//!   embedded.
//!
//! Readers validate everything they read and name the file and the line (text) or byte offset (binary)
//! of what is wrong. Writers write to a temporary file beside the target and rename it into place, so a
//! failed write leaves no partial file.

mod atomic;
pub mod bal;
pub mod colmap;
pub mod course;
mod error;
pub mod glb;
pub mod ground_truth;
pub mod mesh;
pub mod nerf_data;
mod numfmt;
pub mod obj;
pub mod ply;

pub use atomic::write_atomic;
pub use error::IoError;
pub use numfmt::fmt_g17;
