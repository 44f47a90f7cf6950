//! Snapshots of the optimisation: the grid at the end of every level but the last and about
//! every [`super::Control::snapshot_every`] steps, each with its level, step and the
//! reconstruction's clock, so that whoever holds the truth (the evaluation stage) can score
//! the error against time after the run. The reconstruction itself never reads `gt/`.
//!
//! A snapshot is taken where a checkpoint could be (a camera-hit refresh), never at an
//! interruption, and travels in the checkpoint: a resumed run ends with the same list of
//! snapshots as an uninterrupted one (only the clock differs).
//!
//! On disk ([`write_snapshots`], `OUT/recon_snapshots/`): one `step<NNNNNN>.bin` per
//! snapshot in the `sdf.bin` format, and `index.json` ([`SnapshotIndex`]) naming them with
//! their level, step and seconds, and the run's end (its last step and time). Every file is
//! written to a temporary name and renamed, the index last.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::grid::GridError;
use super::{LogRow, SdfGrid};

/// The folder of the snapshots inside OUT.
pub const SNAPSHOT_DIR: &str = "recon_snapshots";
/// The index file inside [`SNAPSHOT_DIR`].
pub const SNAPSHOT_INDEX: &str = "index.json";

/// The grid at one point of the optimisation.
#[derive(Clone, Debug, PartialEq)]
pub struct Snapshot {
    /// Level the grid belongs to.
    pub level: usize,
    /// Global steps done when it was taken.
    pub step: usize,
    /// Seconds of optimisation until then (the clock of `recon_log.csv`).
    pub seconds: f64,
    /// The grid (world frame; a learned floor baked in, as in `sdf.bin`).
    pub grid: SdfGrid,
}

/// One snapshot in `index.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SnapshotEntry {
    /// Level of the grid.
    pub level: usize,
    /// Global steps done.
    pub step: usize,
    /// Seconds of optimisation until then.
    pub seconds: f64,
    /// The grid's file, relative to the snapshot folder.
    pub file: String,
}

/// The end of the run in `index.json`: where `sdf.bin` was made.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunEnd {
    /// Global steps of the run.
    pub step: usize,
    /// Seconds of optimisation (the last log row's).
    pub seconds: f64,
}

/// `recon_snapshots/index.json`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SnapshotIndex {
    /// The snapshots in step order.
    pub snapshots: Vec<SnapshotEntry>,
    /// The run's end (`None` for a run without steps).
    pub end: Option<RunEnd>,
}

/// Errors writing or reading the snapshots.
#[derive(Debug, Error)]
pub enum SnapshotError {
    /// A file or folder could not be written, read or removed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// `index.json` is not a snapshot index.
    #[error("{}: not a snapshot index: {source}", path.display())]
    Index {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: serde_json::Error,
    },
    /// A snapshot grid.
    #[error(transparent)]
    Grid(#[from] GridError),
}

/// The file name of the snapshot at `step`.
fn file_name(step: usize) -> String {
    format!("step{step:06}.bin")
}

/// Writes `snapshots` and their index into `dir` (created if missing; `step*.bin` files of an
/// earlier run that are not in the new list are removed), with the run's end from `log`.
/// Returns the files written, index last, relative to `dir`.
pub fn write_snapshots(
    snapshots: &[Snapshot],
    log: &[LogRow],
    dir: &Path,
) -> Result<Vec<String>, SnapshotError> {
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| SnapshotError::Io { path, source }
    };
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let keep: Vec<String> = snapshots.iter().map(|s| file_name(s.step)).collect();
    for entry in std::fs::read_dir(dir).map_err(io(dir))? {
        let entry = entry.map_err(io(dir))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if name.starts_with("step") && name.ends_with(".bin") && !keep.contains(&name) {
            std::fs::remove_file(entry.path()).map_err(io(&entry.path()))?;
        }
    }
    let mut index = SnapshotIndex {
        snapshots: Vec::with_capacity(snapshots.len()),
        end: log.last().map(|r| RunEnd { step: r.step + 1, seconds: r.seconds }),
    };
    for (s, name) in snapshots.iter().zip(&keep) {
        s.grid.write(&dir.join(name))?;
        index.snapshots.push(SnapshotEntry {
            level: s.level,
            step: s.step,
            seconds: s.seconds,
            file: name.clone(),
        });
    }
    let p = dir.join(SNAPSHOT_INDEX);
    let text = serde_json::to_string_pretty(&index)
        .map_err(|source| SnapshotError::Index { path: p.clone(), source })?;
    crate::io::write_atomic(&p, text.as_bytes()).map_err(io(&p))?;
    let mut files = keep;
    files.push(SNAPSHOT_INDEX.into());
    Ok(files)
}

/// Reads `dir/index.json`.
pub fn read_index(dir: &Path) -> Result<SnapshotIndex, SnapshotError> {
    let p = dir.join(SNAPSHOT_INDEX);
    let text = std::fs::read_to_string(&p).map_err(|source| SnapshotError::Io { path: p.clone(), source })?;
    serde_json::from_str(&text).map_err(|source| SnapshotError::Index { path: p, source })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(v: f32) -> SdfGrid {
        SdfGrid::from_fn([0.0; 3], 0.01, [9, 9, 9], 0.04, "board", |p| (p[0] - 0.04) as f32 + v)
    }

    fn row(step: usize, seconds: f64) -> LogRow {
        LogRow {
            level: 1,
            step,
            seconds,
            shadow: 0.0,
            eikonal: 0.0,
            smooth: 0.0,
            agreement: 1.0,
            shading: 0.0,
        }
    }

    #[test]
    fn snapshots_round_trip_and_stale_files_go() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join(SNAPSHOT_DIR);
        let snaps: Vec<Snapshot> = [(0, 30, 1.5, 0.0), (1, 50, 2.5, 0.001), (1, 100, 4.0, 0.002)]
            .into_iter()
            .map(|(level, step, seconds, v)| Snapshot { level, step, seconds, grid: grid(v) })
            .collect();
        let files = write_snapshots(&snaps, &[row(119, 5.0)], &dir).unwrap();
        assert_eq!(files, ["step000030.bin", "step000050.bin", "step000100.bin", "index.json"]);
        let index = read_index(&dir).unwrap();
        assert_eq!(index.end, Some(RunEnd { step: 120, seconds: 5.0 }));
        assert_eq!(index.snapshots.len(), 3);
        for (e, s) in index.snapshots.iter().zip(&snaps) {
            assert_eq!((e.level, e.step, e.seconds), (s.level, s.step, s.seconds));
            assert_eq!(SdfGrid::read(&dir.join(&e.file)).unwrap(), s.grid);
        }
        // A second run with fewer snapshots leaves none of the first's behind.
        write_snapshots(&snaps[..1], &[row(59, 3.0)], &dir).unwrap();
        let mut names: Vec<String> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into())
            .collect();
        names.sort();
        assert_eq!(names, ["index.json", "step000030.bin"]);
    }

    #[test]
    fn a_broken_index_names_its_file() {
        let tmp = tempfile::tempdir().unwrap();
        std::fs::write(tmp.path().join(SNAPSHOT_INDEX), "{").unwrap();
        let e = read_index(tmp.path()).unwrap_err().to_string();
        assert!(e.contains("index.json") && e.contains("not a snapshot index"), "{e}");
    }
}
