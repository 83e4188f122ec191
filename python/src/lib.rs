//! `cairn._cairn`, the native half of the Python package `cairn` (the package re-exports it).
//!
//! Each module wraps one part of the Rust crates and adds no logic of its own beyond converting
//! arguments, arrays and errors: the models ([`model`]), the pipeline's stages ([`pipeline`]), COLMAP databases ([`database`]), the
//! estimators ([`geometry`]), bundle adjustment ([`bundle`]) and radiance fields ([`nerf`]). Native work
//! runs without the GIL; long work goes through [`progress::run`], which honours Ctrl-C.

mod bundle;
mod database;
mod errors;
mod geometry;
mod model;
mod nerf;
mod pipeline;
mod progress;

use pyo3::prelude::*;

#[pymodule]
fn _cairn(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("CairnError", m.py().get_type::<errors::CairnError>())?;
    model::register(m)?;
    pipeline::register(m)?;
    database::register(m)?;
    geometry::register(m)?;
    bundle::register(m)?;
    nerf::register(m)?;
    Ok(())
}
