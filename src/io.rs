//! Writing files so that a reader never sees half of one: every output goes to a temporary
//! name beside its target ([`tmp_path`]) and is renamed over it ([`write_atomic`]). A rename
//! within one folder is atomic on the filesystems umbra runs on, so an interrupted or failed
//! write leaves the previous file (or none), never a truncated one.

use std::path::{Path, PathBuf};

/// Writes `bytes` to `path` through a temporary file in the same folder, then renames, so a
/// failed or interrupted write never leaves a truncated file in place of a good one.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let tmp = tmp_path(path);
    std::fs::write(&tmp, bytes)?;
    std::fs::rename(&tmp, path)
}

/// The temporary name used by the atomic writers: `.<name>.tmp` beside the target.
pub fn tmp_path(path: &Path) -> PathBuf {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    path.with_file_name(format!(".{name}.tmp"))
}
