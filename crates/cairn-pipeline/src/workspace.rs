//! The workspace: one folder in COLMAP's layout, which COLMAP, OpenMVS and Cairn's later stages read as it is.
//!
//! ```text
//! ROOT/
//!   images/            the photos (a link to the input folder)
//!   database.db        features, matches, two-view geometries (COLMAP's schema)
//!   sparse/N/          model N: cameras, images, points3D (.bin and .txt), points.ply
//!   dense/N/           the dense workspace of model N (images, sparse, stereo/, fused.ply)
//!   report/            summary.json and figures
//! ```

use std::path::{Path, PathBuf};

use tracing::warn;

use crate::PipelineError;

/// A workspace folder (see the module docs). Paths only: nothing is read until a stage asks.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Workspace {
    root: PathBuf,
}

impl Workspace {
    /// The workspace at `root`, as paths only: nothing is created until a stage writes (so that bad input
    /// leaves no folder behind).
    pub fn at(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }

    /// The workspace at `root`, created when missing.
    pub fn create(root: impl Into<PathBuf>) -> Result<Self, PipelineError> {
        let root = root.into();
        std::fs::create_dir_all(&root).map_err(|source| PipelineError::Io {
            path: root.clone(),
            source,
        })?;
        Ok(Self { root })
    }

    /// The workspace at `root`, which must exist.
    pub fn open(root: impl Into<PathBuf>) -> Result<Self, PipelineError> {
        let root = root.into();
        if !root.is_dir() {
            return Err(PipelineError::Io {
                path: root,
                source: std::io::Error::new(
                    std::io::ErrorKind::NotFound,
                    "no such workspace folder",
                ),
            });
        }
        Ok(Self { root })
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn images(&self) -> PathBuf {
        self.root.join("images")
    }

    pub fn database(&self) -> PathBuf {
        self.root.join("database.db")
    }

    /// `sparse/`, the parent of the models.
    pub fn sparse_root(&self) -> PathBuf {
        self.root.join("sparse")
    }

    /// `sparse/k`, model `k`.
    pub fn sparse(&self, k: usize) -> PathBuf {
        self.sparse_root().join(k.to_string())
    }

    /// `dense/k`, the dense workspace of model `k`.
    pub fn dense(&self, k: usize) -> PathBuf {
        self.root.join("dense").join(k.to_string())
    }

    pub fn report(&self) -> PathBuf {
        self.root.join("report")
    }

    /// The models `sparse/0`, `sparse/1`, … that exist, in order.
    pub fn models(&self) -> Vec<PathBuf> {
        (0..)
            .map(|k| self.sparse(k))
            .take_while(|p| p.is_dir())
            .collect()
    }

    /// Makes `images/` a link to `photos`, so that tools reading the workspace find them. Left alone
    /// when it exists; where links are not possible, the workspace has no `images/` (a warning).
    pub fn link_images(&self, photos: &Path) {
        let link = self.images();
        if link.symlink_metadata().is_ok() {
            return;
        }
        let Ok(target) = photos.canonicalize() else {
            return;
        };
        #[cfg(unix)]
        if let Err(e) = std::os::unix::fs::symlink(&target, &link) {
            warn!(link = %link.display(), error = %e, "could not link the images into the workspace");
        }
        #[cfg(not(unix))]
        let _ = (target, link);
    }
}
