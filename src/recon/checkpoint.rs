//! Checkpoints of the optimisation, so an interrupted reconstruction resumes where it stopped
//! and ends with the same result as an uninterrupted one.
//!
//! A checkpoint is taken only at steps where the camera hits are recomputed, so the state it
//! holds (grid values, Adam moments, generator state, level and step) is all a resumed run
//! needs to repeat exactly the steps the first run would have taken.
//!
//! File (`checkpoint.bin`, little endian): 8 bytes `UMBRACKP`, u32 version (2), u32 length N
//! of a JSON header ([`CheckpointHeader`]), the header, u64 length of the grid's `sdf.bin`
//! bytes, those bytes, the Adam first and second moments (one f32 per grid value each), then
//! the snapshots' grids so far ([`super::snapshot`]), each in the `sdf.bin` format, of the
//! lengths the header lists. Version 1 (no snapshots) is read too.

use serde::{Deserialize, Serialize};

use super::snapshot::Snapshot;
use super::{CueReport, LogRow, ReconConfig, SdfGrid};

const MAGIC: &[u8; 8] = b"UMBRACKP";
const VERSION: u32 = 2;

/// The optimisation state between two steps.
#[derive(Clone, Debug)]
pub struct Checkpoint {
    /// Level being optimised.
    pub level: usize,
    /// Next step within the level.
    pub step_in_level: usize,
    /// Next global step.
    pub global_step: usize,
    /// Seconds of optimisation before this checkpoint (added to the resumed run's clock).
    pub seconds: f64,
    /// The settings the run started with; a resume with other settings is refused.
    pub config: ReconConfig,
    /// Generator state.
    pub rng: u64,
    /// Adam step count.
    pub adam_t: i32,
    /// Adam first moments.
    pub adam_m: Vec<f32>,
    /// Adam second moments.
    pub adam_v: Vec<f32>,
    /// The grid at this level.
    pub grid: SdfGrid,
    /// Log rows so far.
    pub log: Vec<LogRowOwned>,
    /// The cues chosen so far.
    pub cues: CueReport,
    /// The snapshots taken so far.
    pub snapshots: Vec<Snapshot>,
}

/// A snapshot's place in the header: its grid's bytes follow the Adam moments.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct SnapshotMeta {
    level: usize,
    step: usize,
    seconds: f64,
    bytes: usize,
}

/// A log row as stored in a checkpoint.
pub type LogRowOwned = LogRow;

/// JSON header of `checkpoint.bin`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CheckpointHeader {
    level: usize,
    step_in_level: usize,
    global_step: usize,
    seconds: f64,
    config: ReconConfig,
    rng: u64,
    adam_t: i32,
    log: Vec<LogRow>,
    #[serde(default)]
    cues: CueReport,
    #[serde(default)]
    snapshots: Vec<SnapshotMeta>,
}

impl Checkpoint {
    /// Serialises to the `checkpoint.bin` format.
    pub fn to_bytes(&self) -> Vec<u8> {
        let snapshot_bytes: Vec<Vec<u8>> = self.snapshots.iter().map(|s| s.grid.to_bytes()).collect();
        let header = CheckpointHeader {
            level: self.level,
            step_in_level: self.step_in_level,
            global_step: self.global_step,
            seconds: self.seconds,
            config: self.config.clone(),
            rng: self.rng,
            adam_t: self.adam_t,
            log: self.log.clone(),
            cues: self.cues.clone(),
            snapshots: self
                .snapshots
                .iter()
                .zip(&snapshot_bytes)
                .map(|(s, b)| SnapshotMeta {
                    level: s.level,
                    step: s.step,
                    seconds: s.seconds,
                    bytes: b.len(),
                })
                .collect(),
        };
        let h = serde_json::to_vec(&header).unwrap_or_default();
        let grid = self.grid.to_bytes();
        let mut out = Vec::with_capacity(24 + h.len() + grid.len() + 8 * self.adam_m.len());
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&VERSION.to_le_bytes());
        out.extend_from_slice(&(h.len() as u32).to_le_bytes());
        out.extend_from_slice(&h);
        out.extend_from_slice(&(grid.len() as u64).to_le_bytes());
        out.extend_from_slice(&grid);
        for v in self.adam_m.iter().chain(&self.adam_v) {
            out.extend_from_slice(&v.to_le_bytes());
        }
        for b in &snapshot_bytes {
            out.extend_from_slice(b);
        }
        out
    }

    /// Parses the `checkpoint.bin` format.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, String> {
        let rd = super::grid::ByteReader(bytes);
        let take = |at: usize, n: usize| rd.take(at, n);
        if take(0, 8)? != MAGIC {
            return Err("not an umbra checkpoint (magic)".into());
        }
        let u32_at = |at: usize| rd.u32_at(at);
        if !(1..=VERSION).contains(&u32_at(8)?) {
            return Err("checkpoint version not supported".into());
        }
        let hlen = u32_at(12)? as usize;
        let header: CheckpointHeader =
            serde_json::from_slice(take(16, hlen)?).map_err(|e| format!("checkpoint header: {e}"))?;
        let mut at = 16 + hlen;
        let gl = take(at, 8)?;
        let glen = u64::from_le_bytes(gl.try_into().map_err(|_| "bad length")?) as usize;
        at += 8;
        let grid = SdfGrid::from_bytes(take(at, glen)?)?;
        at += glen;
        let n = grid.values.len();
        let floats = rd.f32s(at, 2 * n)?;
        at += 8 * n;
        let mut snapshots = Vec::with_capacity(header.snapshots.len());
        for s in &header.snapshots {
            let grid = SdfGrid::from_bytes(take(at, s.bytes)?)
                .map_err(|e| format!("snapshot at step {}: {e}", s.step))?;
            at += s.bytes;
            snapshots.push(Snapshot { level: s.level, step: s.step, seconds: s.seconds, grid });
        }
        if bytes.len() != at {
            return Err("checkpoint has trailing bytes".into());
        }
        if floats.iter().any(|v| !v.is_finite()) {
            return Err("checkpoint holds a non-finite optimiser state".into());
        }
        Ok(Checkpoint {
            level: header.level,
            step_in_level: header.step_in_level,
            global_step: header.global_step,
            seconds: header.seconds,
            config: header.config,
            rng: header.rng,
            adam_t: header.adam_t,
            adam_m: floats[..n].to_vec(),
            adam_v: floats[n..].to_vec(),
            grid,
            log: header.log,
            cues: header.cues,
            snapshots,
        })
    }
}
