//! Writing a run's files so that a crash or a reader never sees half of one.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

use crate::NerfError;

/// Writes `bytes` to a temporary file beside `path`, flushes it to disk and renames it into place:
/// readers (and a resumed run) see the old file or the whole new one, never a part. The temporary file
/// is removed on error.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), NerfError> {
    let tmp = temporary_beside(path);
    let written = File::create(&tmp).and_then(|mut f| {
        f.write_all(bytes)?;
        f.sync_all()
    });
    if let Err(e) = written.and_then(|()| std::fs::rename(&tmp, path)) {
        // Best effort: the temporary file may not exist, and the error to report is the write's.
        let _ = std::fs::remove_file(&tmp);
        return Err(NerfError::file(path, e));
    }
    Ok(())
}

/// `.NAME.PID.tmp` in `path`'s folder: the same file system, so the rename is atomic, and a name no
/// other process writing the same file at the same time uses.
fn temporary_beside(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.{}.tmp", std::process::id()))
}

/// Writes `value` as pretty-printed JSON to `path`, atomically.
pub(crate) fn write_json_atomic(
    path: &Path,
    value: &impl serde::Serialize,
) -> Result<(), NerfError> {
    let json = serde_json::to_vec_pretty(value).map_err(|source| NerfError::Json {
        path: path.to_path_buf(),
        source,
    })?;
    write_atomic(path, &json)
}

pub(crate) fn create_dir(path: &Path) -> Result<(), NerfError> {
    std::fs::create_dir_all(path).map_err(|e| NerfError::file(path, e))
}
