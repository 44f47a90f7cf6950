//! Stage cache: a 64-bit content hash per stage, stored in `OUT/.cache/<stage>.json`.
//!
//! The hash is FNV-1a (64 bit: offset basis `0xcbf29ce484222325`, prime `0x100000001b3`) over
//! a tagged stream: every input file contributes its name and length and bytes, every setting
//! its serialised text, every upstream stage its own hash. A stage's cached outputs are
//! valid when the stored hash equals the one computed now and every output file listed in
//! the record exists. FNV is not collision resistant against an adversary, which a cache of
//! one's own outputs does not need; it is fast (one multiply per byte) and has no dependency.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// FNV-1a, 64 bit.
#[derive(Clone, Copy, Debug)]
pub struct Fnv64(u64);

impl Default for Fnv64 {
    fn default() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
}

impl Fnv64 {
    /// Mixes `bytes` in.
    pub fn bytes(&mut self, bytes: &[u8]) -> &mut Self {
        let mut h = self.0;
        for &b in bytes {
            h ^= b as u64;
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
        self.0 = h;
        self
    }

    /// Mixes a length-prefixed string in (so `"ab" + "c"` differs from `"a" + "bc"`).
    pub fn text(&mut self, s: &str) -> &mut Self {
        self.bytes(&(s.len() as u64).to_le_bytes()).bytes(s.as_bytes())
    }

    /// Mixes a 64-bit value in.
    pub fn u64(&mut self, v: u64) -> &mut Self {
        self.bytes(&v.to_le_bytes())
    }

    /// Mixes a file in: its name (not its folder, so a copied capture keeps its cache), its
    /// length and its bytes.
    pub fn file(&mut self, path: &Path) -> std::io::Result<&mut Self> {
        let bytes = std::fs::read(path)?;
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        Ok(self.text(&name).u64(bytes.len() as u64).bytes(&bytes))
    }

    /// The hash so far.
    pub fn finish(&self) -> u64 {
        self.0
    }
}

/// `OUT/.cache/<stage>.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CacheRecord {
    /// Hash of the inputs and settings, hex.
    pub hash: String,
    /// Output files, relative to OUT.
    pub outputs: Vec<String>,
    /// Seconds the stage took when it ran.
    pub seconds: f64,
}

/// Where a stage's record lives.
pub fn record_path(out: &Path, stage: &str) -> PathBuf {
    out.join(".cache").join(format!("{stage}.json"))
}

/// The record of `stage` if it exists, parses, matches `hash` and all its outputs exist.
pub fn valid_record(out: &Path, stage: &str, hash: u64) -> Option<CacheRecord> {
    let text = std::fs::read_to_string(record_path(out, stage)).ok()?;
    let rec: CacheRecord = serde_json::from_str(&text).ok()?;
    (rec.hash == format!("{hash:016x}") && rec.outputs.iter().all(|o| out.join(o).exists())).then_some(rec)
}

/// Removes the record of `stage` (before the stage runs, so that an interrupted run cannot
/// leave a record next to half-replaced outputs).
pub fn invalidate(out: &Path, stage: &str) -> std::io::Result<()> {
    match std::fs::remove_file(record_path(out, stage)) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(e),
        _ => Ok(()),
    }
}

/// Writes the record atomically, after the outputs.
pub fn store(out: &Path, stage: &str, rec: &CacheRecord) -> std::io::Result<()> {
    let path = record_path(out, stage);
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let text = serde_json::to_string_pretty(rec).map_err(std::io::Error::other)?;
    crate::io::write_atomic(&path, text.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fnv_reference_values() {
        // Published FNV-1a 64 test vectors (Fowler/Noll/Vo): "" and "a".
        assert_eq!(Fnv64::default().finish(), 0xcbf29ce484222325);
        assert_eq!(Fnv64::default().bytes(b"a").finish(), 0xaf63dc4c8601ec8c);
        assert_ne!(
            Fnv64::default().text("ab").text("c").finish(),
            Fnv64::default().text("a").text("bc").finish()
        );
    }
}
