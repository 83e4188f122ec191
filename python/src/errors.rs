//! Rust errors as Python exceptions, with the message the binary prints (`cairn_core::error_message`).
//!
//! - a bad option or argument: `ValueError`;
//! - a missing file or folder: `FileNotFoundError`;
//! - the work was interrupted: `KeyboardInterrupt`;
//! - anything else (a malformed file, a failed stage): `cairn.CairnError`, a `RuntimeError`.

use pyo3::PyErr;
use pyo3::create_exception;
use pyo3::exceptions::{PyFileNotFoundError, PyKeyboardInterrupt, PyRuntimeError, PyValueError};

use cairn_pipeline::PipelineError;

create_exception!(
    cairn,
    CairnError,
    PyRuntimeError,
    "A Cairn stage failed or refused its input; the message names the file, record or option."
);

/// What kind of Python exception an error is.
enum Kind {
    Value,
    NotFound,
    Interrupted,
    Other,
}

fn io_kind(e: &std::io::Error) -> Kind {
    if e.kind() == std::io::ErrorKind::NotFound {
        Kind::NotFound
    } else {
        Kind::Other
    }
}

fn file_kind(e: &cairn_io::IoError) -> Kind {
    match e {
        cairn_io::IoError::Io { source, .. } => io_kind(source),
        _ => Kind::Other,
    }
}

fn pipeline_kind(e: &PipelineError) -> Kind {
    match e {
        PipelineError::InvalidOption { .. } | PipelineError::Core(_) => Kind::Value,
        PipelineError::Interrupted { .. }
        | PipelineError::Sfm(cairn_sfm::SfmError::Interrupted) => Kind::Interrupted,
        PipelineError::Sfm(cairn_sfm::SfmError::InvalidOption { .. }) => Kind::Value,
        PipelineError::Io { source, .. } => io_kind(source),
        PipelineError::File(f) => file_kind(f),
        PipelineError::Nerf(cairn_nerf::NerfError::Config { .. }) => Kind::Value,
        _ => Kind::Other,
    }
}

fn raise(kind: Kind, err: &(dyn std::error::Error + 'static)) -> PyErr {
    let message = cairn_core::error_message(err);
    match kind {
        Kind::Value => PyValueError::new_err(message),
        Kind::NotFound => PyFileNotFoundError::new_err(message),
        Kind::Interrupted => PyKeyboardInterrupt::new_err(message),
        Kind::Other => CairnError::new_err(message),
    }
}

/// Converts a crate error into the exception a Python user expects.
pub trait IntoPyErr {
    fn into_py_err(self) -> PyErr;
}

impl IntoPyErr for PipelineError {
    fn into_py_err(self) -> PyErr {
        raise(pipeline_kind(&self), &self)
    }
}

impl IntoPyErr for cairn_io::IoError {
    fn into_py_err(self) -> PyErr {
        raise(file_kind(&self), &self)
    }
}

impl IntoPyErr for cairn_core::CoreError {
    fn into_py_err(self) -> PyErr {
        raise(Kind::Value, &self)
    }
}

impl IntoPyErr for cairn_scene::SceneError {
    fn into_py_err(self) -> PyErr {
        raise(Kind::Value, &self)
    }
}

impl IntoPyErr for cairn_geometry::GeometryError {
    fn into_py_err(self) -> PyErr {
        raise(Kind::Value, &self)
    }
}

impl IntoPyErr for cairn_optim::OptimError {
    fn into_py_err(self) -> PyErr {
        raise(Kind::Other, &self)
    }
}

impl IntoPyErr for cairn_sfm::SfmError {
    fn into_py_err(self) -> PyErr {
        let kind = match self {
            cairn_sfm::SfmError::InvalidOption { .. } => Kind::Value,
            cairn_sfm::SfmError::Interrupted => Kind::Interrupted,
            _ => Kind::Other,
        };
        raise(kind, &self)
    }
}

impl IntoPyErr for cairn_nerf::NerfError {
    fn into_py_err(self) -> PyErr {
        let kind = match &self {
            cairn_nerf::NerfError::Config { .. } => Kind::Value,
            cairn_nerf::NerfError::File { source, .. } => io_kind(source),
            _ => Kind::Other,
        };
        raise(kind, &self)
    }
}

/// `result.map_err(IntoPyErr::into_py_err)` as a method.
pub trait ResultExt<T> {
    fn py(self) -> pyo3::PyResult<T>;
}

impl<T, E: IntoPyErr> ResultExt<T> for Result<T, E> {
    fn py(self) -> pyo3::PyResult<T> {
        self.map_err(IntoPyErr::into_py_err)
    }
}

/// A `ValueError` naming the argument or field that is wrong.
pub fn value_error(name: &str, reason: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(format!("{name}: {reason}"))
}
