//! Stage cache: a 64-bit content hash per stage, stored in `OUT/.cache/<stage>.json`.
//!
//! Each stage declares what it reads ([`Reads`], built by the `reads` function next to the
//! stage's code in `stages/`); its key is the hash of exactly that declaration, the program
//! version and [`CACHE_VERSION`].
//!
//! The hash is FNV-1a (64 bit: offset basis `0xcbf29ce484222325`, prime `0x100000001b3`) over
//! a tagged stream: every input file contributes its path relative to the capture (not the
//! capture's folder, so a copied capture keeps its cache), its length and its bytes; every
//! listing its names; every setting its label and serialised text; every upstream stage its
//! own hash. A stage's cached outputs are
//! valid when the stored hash equals the one computed now and every output file listed in
//! the record exists. FNV is not collision resistant against an adversary, which a cache of
//! one's own outputs does not need; it is fast (one multiply per byte) and has no dependency.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::Stage;

/// Bumped when a stage's outputs change meaning, so old caches are not reused (2: keys are
/// the stages' declarations, files named relative to the capture; 3: a known ground is held
/// in rig.json by its file, and grouped photos get the shading cue; 4: on a known non-planar
/// ground the pins take a second pass, and the maps take skins on the ground for ground; 5: the
/// silhouette leaves out ground that every photo shows as ground; 6: the reconstruction makes
/// labels at grazing light on its surface unsure, and its decode of grouped photos counts a
/// shadowed light's share; 7: the hidden margin of the minimal-volume prior is taken normal to
/// the visible surface).
pub const CACHE_VERSION: u64 = 7;

/// What one stage reads: the declaration its cache key is the hash of.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Reads {
    /// Capture files whose bytes the stage reads (absolute or under the capture's folder).
    pub files: Vec<PathBuf>,
    /// Listings the stage reads without the files' bytes (e.g. the light names of `lights/`):
    /// a label and the names.
    pub names: Vec<(&'static str, Vec<String>)>,
    /// Settings: a label and the setting serialised as text.
    pub settings: Vec<(&'static str, String)>,
    /// The earlier stages whose outputs it reads.
    pub upstream: &'static [Stage],
}

impl Reads {
    /// Adds files (in order; duplicates are kept once, at their first place).
    pub fn files<I: IntoIterator<Item = PathBuf>>(&mut self, files: I) -> &mut Self {
        for f in files {
            if !self.files.contains(&f) {
                self.files.push(f);
            }
        }
        self
    }

    /// Adds one setting.
    pub fn setting(&mut self, label: &'static str, text: impl Into<String>) -> &mut Self {
        self.settings.push((label, text.into()));
        self
    }

    /// The cache key: [`CACHE_VERSION`], the program version, the stage's name, then every
    /// declared file (path relative to `root`, length, bytes), listing, setting, and the
    /// hashes of the upstream stages in declaration order (`upstream_hash` gives each).
    pub fn key(
        &self,
        stage: Stage,
        root: &Path,
        upstream_hash: impl Fn(Stage) -> u64,
    ) -> Result<u64, (PathBuf, std::io::Error)> {
        let mut h = Fnv64::default();
        h.u64(CACHE_VERSION).text(env!("CARGO_PKG_VERSION")).text(stage.name());
        for f in &self.files {
            let rel = f.strip_prefix(root).unwrap_or(f);
            let bytes = std::fs::read(f).map_err(|e| (f.clone(), e))?;
            h.text("file").text(&rel.to_string_lossy()).u64(bytes.len() as u64).bytes(&bytes);
        }
        for (label, names) in &self.names {
            h.text("names").text(label).u64(names.len() as u64);
            for n in names {
                h.text(n);
            }
        }
        for (label, text) in &self.settings {
            h.text("setting").text(label).text(text);
        }
        for &s in self.upstream {
            h.text("upstream").text(s.name()).u64(upstream_hash(s));
        }
        Ok(h.finish())
    }
}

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
