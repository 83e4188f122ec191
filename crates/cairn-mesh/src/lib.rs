//! Surfaces from a dense cloud: screened Poisson reconstruction, Delaunay tetrahedralisation with a
//! visibility graph cut, and texturing of the result from the photos.
//!
//! This crate works on clouds, meshes and images in memory (the types of `cairn-io`'s [`mesh`] module);
//! `cairn-pipeline` reads the dense workspace, runs the stages and writes the files.
//!
//! [`mesh`]: cairn_io::mesh

pub mod delaunay;
mod error;
pub mod marching_cubes;
pub mod maxflow;
pub mod poisson;
pub mod render;
pub mod texture;
pub mod topology;

pub use cairn_io::mesh::{TexturePage, TexturedMesh, TriangleMesh};
pub use delaunay::{DelaunayOptions, DelaunayReport, DelaunayTimes, delaunay_mesh};
pub use error::MeshError;
pub use marching_cubes::marching_cubes;
pub use poisson::{PoissonOptions, PoissonReport, PoissonTimes, poisson};
pub use texture::{
    DataTerm, TextureOptions, TextureReport, TextureTimes, TextureView, texture_mesh,
};
pub use topology::{Topology, topology};
