//! Surfaces from a dense cloud: screened Poisson reconstruction, Delaunay tetrahedralisation with a
//! visibility graph cut, and texturing of the result from the photos.
//!
//! This crate works on clouds, meshes and images in memory (the types of `cairn-io`'s [`mesh`] module);
//! `cairn-pipeline` reads the dense workspace, runs the stages and writes the files.
//!
//! [`mesh`]: cairn_io::mesh

mod error;
pub mod render;
pub mod texture;

pub use cairn_io::mesh::{TexturePage, TexturedMesh, TriangleMesh};
pub use error::MeshError;
pub use texture::{
    DataTerm, TextureOptions, TextureReport, TextureTimes, TextureView, texture_mesh,
};
