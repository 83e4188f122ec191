//! Where the real datasets live (`../shared/data` beside the repository).
//!
//! `CAIRN_DATA` overrides the folder (a relative path is taken from the workspace root, where `.ci/run`
//! runs). A test that needs a dataset calls [`dataset`]: when the folder is missing it prints why and the
//! test returns early, unless `CAIRN_REQUIRE_DATA=1` (set by CI), where a missing dataset fails the test.

use std::path::{Path, PathBuf};

/// The workspace root (two levels above this crate).
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .canonicalize()
        .unwrap_or_else(|_| Path::new(env!("CARGO_MANIFEST_DIR")).join("../.."))
}

/// The folder holding all datasets.
pub fn data_root() -> PathBuf {
    match std::env::var_os("CAIRN_DATA") {
        Some(p) => {
            let p = PathBuf::from(p);
            if p.is_absolute() {
                p
            } else {
                workspace_root().join(p)
            }
        }
        None => workspace_root().join("../shared/data"),
    }
}

/// Whether a missing dataset must fail the test (`CAIRN_REQUIRE_DATA=1`).
pub fn data_required() -> bool {
    std::env::var("CAIRN_REQUIRE_DATA").is_ok_and(|v| v == "1" || v.eq_ignore_ascii_case("true"))
}

/// The path of `relative` inside the data root, or `None` (with a message on stderr) when it is missing.
///
/// # Panics
/// When the dataset is missing and [`data_required`] is set: that is the point, in CI.
pub fn dataset(relative: &str) -> Option<PathBuf> {
    let path = data_root().join(relative);
    if path.exists() {
        return Some(path);
    }
    assert!(
        !data_required(),
        "dataset {} is missing and CAIRN_REQUIRE_DATA is set",
        path.display()
    );
    eprintln!(
        "skipped: dataset {} is missing (set CAIRN_DATA)",
        path.display()
    );
    None
}

/// The first JPEG photo of `dir` in name order (`.jpg` or `.jpeg`, any case), for tests that need one real
/// photo of a dataset.
///
/// # Panics
/// When `dir` cannot be read or holds no JPEG: the dataset is not what the test expects.
pub fn first_jpeg(dir: &std::path::Path) -> PathBuf {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .is_some_and(|e| e.eq_ignore_ascii_case("jpg") || e.eq_ignore_ascii_case("jpeg"))
        })
        .collect();
    files.sort();
    assert!(!files.is_empty(), "{}: no JPEG photo", dir.display());
    files.swap_remove(0)
}
