//! The whole job, capture folder to mesh and report: one function per stage, each taking
//! typed inputs and returning typed outputs, and a runner ([`run`]) that caches, times and
//! reports them.
//!
//! Stages, in order, and what they write into `OUT`:
//!
//! | stage | function | inputs (exactly: its `*_reads` declaration) | outputs |
//! |---|---|---|---|
//! | calibration | [`calibrate`] | `capture.toml`, `calib/`, `ground`, `lightcal/`, `dark`, the shading fit's photos, (`gt/truth.json`) | `calibration.json`, `rig.json` |
//! | masks | [`masks`] | `lights/` or `masks/`, `dark`, the rig, silhouette sources | `masks/<name>.png`, `silhouette.png`, `masks_overlay.png`, `masks.json` |
//! | reconstruction | [`reconstruct`] | rig, masks, [`ReconConfig`] | `sdf.bin`, `sdf_carved.bin`, `recon_log.csv`, `recon.json`, `recon_snapshots/` |
//! | export | [`export`] | `sdf.bin`, `recon.json` (the normals' step), rig, [`ExportOptions`] | `mesh.obj`, `mesh.ply`, `mesh.glb`, `depth.exr`, `normal.exr`, `depth.png`, `normal.png`, `export.json` |
//! | evaluation | [`evaluate`] | the outputs above, `sdf_carved.bin`, `recon_snapshots/`, `gt/` | `metrics.json` (skipped without `gt/`; `hull` scores the carved start the same way, `error_vs_time` the snapshots) |
//! | report | [`report::write_report`] | everything | `report.html` |
//!
//! **Fallbacks.** [`calibrate`] runs [`crate::calib::calibrate_rig`] (camera from `[camera]`
//! or `calib/`, board pose from `[ground] R t` or the ground image, lights given or from the
//! `lightcal/` pins). When that fails and the capture has `gt/truth.json`, the board pose and
//! lights come from the truth with a loud warning that travels into `calibration.json`, the
//! run summary and the report; without truth the failure is the stage's error. [`masks`]
//! uses `masks/` when given, else thresholds `lights/` ([`crate::masks`]).
//!
//! **Caching** ([`cache`]): each stage declares what it reads (`calibration_reads`,
//! `masks_reads`, ... next to its code in `stages/`: capture files, listings, settings,
//! upstream stages); its hash covers exactly that and the program version; the stage is
//! skipped when `OUT/.cache/<stage>.json`
//! holds the same hash and its outputs exist. A stage also reruns when a stage it depends
//! on ran in this run (or is forced). The record is removed before a stage runs and written
//! after its outputs, and every output is written to a temporary name and renamed, so an
//! interrupted or failed run leaves no truncated file and the next run redoes only the
//! stages that did not finish.
//!
//! **One writer.** [`run`] holds `OUT/.lock` ([`lock`]) while it runs: a second run on the
//! same OUT is refused with an error naming the file and the process holding it; a lock left
//! by a process that no longer runs is taken over with a warning.
//!
//! **Warnings** name files inside the capture as `$CAPTURE/...` in `calibration.json`, and
//! the run summary and the report put the capture's folder of this run back in
//! ([`render_warning`]): a capture copied elsewhere with its OUT is named as it is now.
//!
//! **Interruption.** The runner takes a cancel flag (set by the CLI's Ctrl-C handler). It is
//! checked between stages and by the reconstruction at each checkpointable step (every
//! camera-hit refresh, 10 steps): it writes `OUT/.cache/recon_checkpoint.bin` and stops; the
//! next run with the same settings resumes from it and ends with the same result as an
//! uninterrupted run.
//!
//! Layout: each stage's function, output type and `write_`/`read_` functions are in
//! `stages/` (one module per stage); the runner ([`run`], [`stage_hashes`], [`Progress`],
//! the summaries) is in `runner.rs`. Everything is re-exported here.

pub mod cache;
pub mod lock;
pub mod report;
mod runner;
mod stages;

pub use runner::*;
pub use stages::calibrate::*;
pub use stages::eval::*;
pub use stages::export::*;
pub use stages::masks::*;
pub use stages::recon::*;
pub use stages::report::*;

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::capture::Capture;
use crate::eval::EvalOptions;
use crate::export::ExportOptions;
use crate::recon::ReconConfig;

pub use crate::calib::TRUTH_CALIBRATION_WARNING;

/// The stages, in run order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Stage {
    /// Camera, ground plane, lights.
    Calibration,
    /// Shadow masks, silhouette.
    Masks,
    /// The SDF.
    Reconstruction,
    /// Meshes and maps.
    Export,
    /// Metrics against `gt/`.
    Evaluation,
    /// `report.html`.
    Report,
}

impl Stage {
    /// Every stage in run order.
    pub const ALL: [Stage; 6] = [
        Stage::Calibration,
        Stage::Masks,
        Stage::Reconstruction,
        Stage::Export,
        Stage::Evaluation,
        Stage::Report,
    ];

    /// The name used on the command line, in `.cache/` and in the summary.
    pub fn name(self) -> &'static str {
        match self {
            Stage::Calibration => "calibration",
            Stage::Masks => "masks",
            Stage::Reconstruction => "reconstruction",
            Stage::Export => "export",
            Stage::Evaluation => "evaluation",
            Stage::Report => "report",
        }
    }

    /// Parses a stage name (also `recon`, `eval`).
    pub fn parse(s: &str) -> Option<Stage> {
        match s.trim().to_ascii_lowercase().as_str() {
            "calibration" | "calib" => Some(Stage::Calibration),
            "masks" => Some(Stage::Masks),
            "reconstruction" | "recon" => Some(Stage::Reconstruction),
            "export" => Some(Stage::Export),
            "evaluation" | "eval" => Some(Stage::Evaluation),
            "report" => Some(Stage::Report),
            _ => None,
        }
    }

    /// The stages whose outputs this one reads (each stage's declaration, `stages/`).
    pub fn deps(self) -> &'static [Stage] {
        match self {
            Stage::Calibration => CALIBRATION_UPSTREAM,
            Stage::Masks => MASKS_UPSTREAM,
            Stage::Reconstruction => RECON_UPSTREAM,
            Stage::Export => EXPORT_UPSTREAM,
            Stage::Evaluation => EVAL_UPSTREAM,
            Stage::Report => REPORT_UPSTREAM,
        }
    }

    /// True when `self` is `other` or reads (directly or not) its outputs.
    pub fn depends_on(self, other: Stage) -> bool {
        self == other || self.deps().iter().any(|d| d.depends_on(other))
    }
}

impl std::fmt::Display for Stage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Errors of a run. Every one names the stage, and where a file is involved, the file.
#[derive(Debug, Error)]
pub enum PipelineError {
    /// A stage failed.
    #[error("stage {stage}: {}: {cause}", file.display())]
    Stage {
        /// The stage.
        stage: Stage,
        /// The file involved (the output folder when none is more precise).
        file: PathBuf,
        /// What went wrong.
        cause: String,
    },
    /// `rig.json` could not be read; the rig file's error names the file.
    #[error("stage {stage}: {source}")]
    Rig {
        /// The stage that read it.
        stage: Stage,
        /// What went wrong, with the file.
        #[source]
        source: Box<crate::rig::RigFileError>,
    },
    /// Another run is writing into OUT (`OUT/.lock`).
    #[error(transparent)]
    Locked(#[from] lock::LockError),
    /// Ctrl-C.
    #[error("stage {stage}: interrupted; finished stages are kept and the next run redoes this one")]
    Cancelled {
        /// The stage that was running.
        stage: Stage,
    },
}

fn stage_err(stage: Stage, file: &Path, cause: impl std::fmt::Display) -> PipelineError {
    PipelineError::Stage { stage, file: file.to_path_buf(), cause: cause.to_string() }
}

/// Time against accuracy.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Quality {
    /// Coarse grids, few steps: a look in seconds (the tests use it).
    Draft,
    /// The README's command: under 2 minutes on 2 cores.
    #[default]
    Default,
    /// The reconstruction's own defaults and a finer mesh.
    High,
}

impl Quality {
    /// Parses `draft`, `default` or `high`.
    pub fn parse(s: &str) -> Option<Quality> {
        match s {
            "draft" => Some(Quality::Draft),
            "default" => Some(Quality::Default),
            "high" => Some(Quality::High),
            _ => None,
        }
    }

    /// The reconstruction settings of the preset (timings in `README.md`).
    pub fn recon_config(self, ground: bool) -> ReconConfig {
        let base = ReconConfig::default();
        if !ground {
            // Everything seen is learned: a coarser start (the initial surface is far from the
            // shape), a finer end (the whole view is surface), more smoothing and a sharper
            // end of each level (s to 24 / voxel instead of 8: the soft visibility of a wide
            // surface blurs its relief; sine_surface normal MAE 7.43 -> 6.34 deg, cactus
            // 14.9 -> 13.5 deg; 32 is worse on both). Measured on DeepShadow's two scenes
            // (docs/recon.md). 1024 shading pixels a step: 2048 gave worse nMZE on five of
            // the validation set's first six scenes (docs/recon.md, more shading work).
            let base = ReconConfig {
                levels: vec![32, 64, 128],
                steps: vec![150, 150, 150],
                w_smooth: 0.1,
                sharpness_voxels: (3.0, 24.0),
                shading_pixels: 1024,
                ..base
            };
            return match self {
                Quality::Draft => ReconConfig { levels: vec![32, 64], steps: vec![40, 40], ..base },
                Quality::Default => base,
                Quality::High => ReconConfig { steps: vec![200, 200, 250], ..base },
            };
        }
        match self {
            Quality::Draft => ReconConfig { levels: vec![32, 64], steps: vec![30, 30], batch: 8192, ..base },
            Quality::Default => base,
            Quality::High => ReconConfig { steps: vec![200, 300], ..base },
        }
    }

    /// Samples along the longest axis the mesh is extracted at (`None`: the grid's own).
    pub fn export_resolution(self) -> Option<usize> {
        match self {
            Quality::Draft | Quality::Default => None,
            Quality::High => Some(160),
        }
    }

    /// Surface samples per mesh for Chamfer and F-score.
    pub fn eval_samples(self) -> usize {
        match self {
            Quality::Draft => 20_000,
            Quality::Default | Quality::High => 50_000,
        }
    }
}

/// Everything a run can be told, serialised into the stage hashes.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Settings {
    /// The preset.
    pub quality: Quality,
    /// Overrides the preset's seed of the ray sampler.
    pub seed: Option<u64>,
    /// Overrides the preset's export resolution.
    pub export_resolution: Option<usize>,
    /// The cues the reconstruction fits.
    #[serde(default)]
    pub cues: crate::recon::Cues,
}

impl Settings {
    /// Reconstruction settings for a rig with (`ground`) or without a ground plane.
    pub fn recon(&self, ground: bool) -> ReconConfig {
        let mut c = self.quality.recon_config(ground);
        c.cues = self.cues;
        if let Some(s) = self.seed {
            c.seed = s;
        }
        c
    }

    /// The settings of a run whose reconstruction, on a rig with (`ground`) or without a
    /// ground plane, is `cfg`: a preset with `cfg`'s seed and cues, if one gives exactly
    /// `cfg`. What `umbra recon` makes with `cfg` is then what `umbra run` makes with them.
    pub fn matching_recon(cfg: &ReconConfig, ground: bool) -> Option<Settings> {
        [Quality::Draft, Quality::Default, Quality::High]
            .into_iter()
            .map(|quality| Settings { quality, seed: Some(cfg.seed), cues: cfg.cues, ..Settings::default() })
            .find(|s| s.recon(ground) == *cfg)
    }

    /// Export settings.
    pub fn export(&self) -> ExportOptions {
        ExportOptions {
            resolution: self.export_resolution.or(self.quality.export_resolution()),
            ..ExportOptions::default()
        }
    }

    /// Evaluation settings for a capture.
    pub fn eval(&self, cap: &Capture) -> EvalOptions {
        EvalOptions {
            board: cap.config.board.clone(),
            mesh_samples: self.quality.eval_samples(),
            ..EvalOptions::default()
        }
    }
}
