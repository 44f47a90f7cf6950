//! The runner: [`run`] takes a capture through every stage into `OUT`, skipping the stages
//! whose cache record ([`stage_hashes`]) still holds, as [`plan`] decides, and returns the
//! [`RunSummary`]; [`Progress`] is how it reports while it goes.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::cache::{self, CacheRecord, Reads};
use super::{
    calibrate, calibration_reads, eval_reads, evaluate, export, export_reads, masks, masks_reads,
    read_calibration_in, read_masks, recon_reads, reconstruct, render_warning, report, report_reads,
    stage_err, write_calibration, write_masks, write_reconstruction, Calibration, MaskSet, PipelineError,
    Resume, Settings, Stage,
};
use crate::capture::Capture;
use crate::recon::{LogRow, SdfGrid};

/// What happened to a stage.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    /// Outputs in OUT were valid.
    Cached,
    /// Ran now.
    Ran,
    /// Not needed for this capture (evaluation without `gt/`).
    Skipped,
}

/// One stage in the summary.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct StageSummary {
    /// The stage.
    pub stage: Stage,
    /// Cached, ran or skipped.
    pub status: Status,
    /// Seconds this run spent on it (hashing and checking included).
    pub seconds: f64,
    /// Seconds it took when its outputs were made (the same as `seconds` when it ran).
    pub made_seconds: f64,
    /// Output files, relative to OUT.
    pub outputs: Vec<String>,
}

/// The run summary (`--json`).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RunSummary {
    /// The capture folder.
    pub capture: PathBuf,
    /// The output folder.
    pub out: PathBuf,
    /// The settings.
    pub settings: Settings,
    /// Stages in order.
    pub stages: Vec<StageSummary>,
    /// Ground truth used and other warnings.
    pub warnings: Vec<String>,
    /// `metrics.json` when evaluated.
    pub metrics: Option<serde_json::Value>,
    /// Wall time of the run, seconds.
    pub seconds: f64,
}

/// Progress reporting of the runner; the CLI implements it with indicatif.
pub trait Progress {
    /// A stage starts running (not called for cached stages).
    fn stage_start(&mut self, _stage: Stage) {}
    /// A reconstruction step finished.
    fn recon_step(&mut self, _step: usize, _total: usize, _row: &LogRow) {}
    /// A stage is done.
    fn stage_done(&mut self, _summary: &StageSummary) {}
    /// Reconstruction steps between checkpoints (rounded up by the reconstruction to its
    /// camera-hit refresh interval); each is written for resuming and handed to
    /// [`Progress::recon_checkpoint`].
    fn checkpoint_every(&self) -> usize {
        50
    }
    /// A reconstruction checkpoint was taken (after it was written for resuming); `umbra
    /// bench` scores it. Its time counts in the stage's wall time.
    fn recon_checkpoint(&mut self, _ck: &crate::recon::checkpoint::Checkpoint) {}
}

/// No progress output.
pub struct Silent;
impl Progress for Silent {}

/// Options of [`run`].
pub struct RunOptions<'a> {
    /// The settings.
    pub settings: Settings,
    /// Rerun this stage and the ones that depend on it.
    pub force: Option<Stage>,
    /// Set to stop (Ctrl-C).
    pub cancel: &'a AtomicBool,
}

/// Each stage's declaration of what it reads, in run order (the `*_reads` functions next to
/// the stages' code).
pub fn stage_reads(cap: &Capture, settings: &Settings) -> Vec<(Stage, Reads)> {
    vec![
        (Stage::Calibration, calibration_reads(cap, crate::calib::RigOptions::default().combine_shading)),
        (Stage::Masks, masks_reads(cap)),
        (Stage::Reconstruction, recon_reads(cap, settings)),
        (Stage::Export, export_reads(settings)),
        (Stage::Evaluation, eval_reads(cap, settings)),
        (Stage::Report, report_reads(cap, settings)),
    ]
}

/// The per-stage hashes of a capture under `settings`: each the key of its declaration
/// ([`stage_reads`], [`Reads::key`]).
pub fn stage_hashes(cap: &Capture, settings: &Settings) -> Result<Vec<(Stage, u64)>, PipelineError> {
    hashes_through(cap, settings, Stage::Report)
}

/// [`stage_hashes`] up to and including `last` (the later stages' files are not read).
fn hashes_through(
    cap: &Capture,
    settings: &Settings,
    last: Stage,
) -> Result<Vec<(Stage, u64)>, PipelineError> {
    let mut hashes: Vec<(Stage, u64)> = Vec::new();
    for (stage, reads) in stage_reads(cap, settings) {
        let upstream = |s: Stage| hashes.iter().find(|(t, _)| *t == s).map_or(0, |(_, h)| *h);
        let h = reads.key(stage, &cap.root, upstream).map_err(|(f, e)| stage_err(stage, &f, e))?;
        hashes.push((stage, h));
        if stage == last {
            break;
        }
    }
    Ok(hashes)
}

/// What [`run`] does with a stage ([`plan`]).
#[derive(Clone, Debug, PartialEq)]
pub enum Decision {
    /// Its outputs in OUT hold; the record that says so.
    Cached(CacheRecord),
    /// It runs.
    Run,
    /// Not needed for this capture (evaluation without `gt/`).
    Skip,
}

/// What [`run`] of `cap` into `out` under `settings` (rerunning `force` and what reads it) does
/// with each stage, in run order, with each stage's hash: [`run`] follows this plan, so it is
/// also what a run would do, told without running anything. A stage runs when it is forced,
/// when a stage it reads runs, or when `OUT/.cache/<stage>.json` does not hold its hash or
/// an output it lists is missing; evaluation is skipped without `gt/`.
pub fn plan(
    cap: &Capture,
    out: &Path,
    settings: &Settings,
    force: Option<Stage>,
) -> Result<Vec<(Stage, u64, Decision)>, PipelineError> {
    let has_gt = cap.gt.any();
    let mut runs: Vec<Stage> = Vec::new();
    let mut plan = Vec::new();
    for (stage, hash) in stage_hashes(cap, settings)? {
        let decision = if stage == Stage::Evaluation && !has_gt {
            Decision::Skip
        } else {
            let forced = force.is_some_and(|f| stage.depends_on(f));
            let upstream_runs = stage.deps().iter().any(|d| runs.contains(d));
            match (!forced && !upstream_runs).then(|| cache::valid_record(out, stage.name(), hash)).flatten()
            {
                Some(rec) => Decision::Cached(rec),
                None => {
                    runs.push(stage);
                    Decision::Run
                }
            }
        };
        plan.push((stage, hash, decision));
    }
    Ok(plan)
}

/// Writes the cache record of the calibration stage for outputs made outside [`run`] (`umbra
/// calibrate`, which may use other rig options: `combine` is part of the key), so a later
/// `umbra run` with the same inputs reuses them.
pub fn record_calibration(
    cap: &Capture,
    combine: crate::calib::CombineShading,
    out: &Path,
    outputs: Vec<String>,
    seconds: f64,
) -> Result<(), PipelineError> {
    let st = Stage::Calibration;
    let hash =
        calibration_reads(cap, combine).key(st, &cap.root, |_| 0).map_err(|(f, e)| stage_err(st, &f, e))?;
    let rec = CacheRecord { hash: format!("{hash:016x}"), outputs, seconds };
    cache::store(out, st.name(), &rec).map_err(|e| stage_err(st, &cache::record_path(out, st.name()), e))
}

/// Writes the cache record of `stage` for outputs made outside [`run`] by the stage's own
/// function (`umbra masks`, `umbra recon`, the earlier stages those make first), so that a
/// later `umbra run` under `settings` keeps them. The caller vouches that the stage ran with
/// the options `run` under `settings` gives it; this function checks the rest: the record is
/// written only when every stage it reads holds a valid record in `out` under `settings`
/// (its inputs in OUT are the ones `run` would have used). Otherwise none is written, and the
/// next `run` redoes the stage. Returns whether the record was written.
pub fn record_stage(
    cap: &Capture,
    settings: &Settings,
    out: &Path,
    stage: Stage,
    outputs: Vec<String>,
    seconds: f64,
) -> Result<bool, PipelineError> {
    let hashes = hashes_through(cap, settings, stage)?;
    let hash_of = |s: Stage| hashes.iter().find(|(t, _)| *t == s).map(|(_, h)| *h);
    let upstream_valid = stage
        .deps()
        .iter()
        .all(|&d| hash_of(d).is_some_and(|h| cache::valid_record(out, d.name(), h).is_some()));
    let Some(hash) = hash_of(stage).filter(|_| upstream_valid) else { return Ok(false) };
    let rec = CacheRecord { hash: format!("{hash:016x}"), outputs, seconds };
    let name = stage.name();
    cache::store(out, name, &rec).map_err(|e| stage_err(stage, &cache::record_path(out, name), e))?;
    Ok(true)
}

/// What OUT's cache record says of a stage's outputs there ([`upstream_state`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Upstream {
    /// The record holds the stage's hash for the capture as it is now.
    Current,
    /// A record exists, for other inputs: the capture's files (or the program) changed since
    /// the outputs were made, or they are another capture's.
    Stale,
    /// No record: the outputs were made with options outside the presets (`umbra masks
    /// --speck-px`, `umbra calibrate --combine-shading`, given files), so nothing says what
    /// they were made from.
    Unrecorded,
}

/// Whether the outputs of `stage` in `out` were made from `cap` as it is now, by its cache
/// record. The calibration counts as current under any `--combine-shading` (a choice of
/// `umbra calibrate`'s, part of its key); the masks under the default settings, the only
/// ones `umbra masks` records.
pub fn upstream_state(cap: &Capture, out: &Path, stage: Stage) -> Result<Upstream, PipelineError> {
    if !cache::record_path(out, stage.name()).exists() {
        return Ok(Upstream::Unrecorded);
    }
    let current = if stage == Stage::Calibration {
        let mut any = false;
        for &combine in <crate::calib::CombineShading as clap::ValueEnum>::value_variants() {
            let h = calibration_reads(cap, combine)
                .key(stage, &cap.root, |_| 0)
                .map_err(|(f, e)| stage_err(stage, &f, e))?;
            any |= cache::valid_record(out, stage.name(), h).is_some();
        }
        any
    } else {
        let hashes = hashes_through(cap, &Settings::default(), stage)?;
        hashes.iter().any(|&(s, h)| s == stage && cache::valid_record(out, stage.name(), h).is_some())
    };
    Ok(if current { Upstream::Current } else { Upstream::Stale })
}

/// Removes the cache record of `stage` in `out` (before its outputs are replaced outside
/// [`run`]).
pub fn invalidate_record(out: &Path, stage: Stage) -> Result<(), PipelineError> {
    cache::invalidate(out, stage.name())
        .map_err(|e| stage_err(stage, &cache::record_path(out, stage.name()), e))
}

/// Data handed from stage to stage within a run, loaded from OUT when a stage was cached.
#[derive(Default)]
struct Ctx {
    calibration: Option<Calibration>,
    masks: Option<MaskSet>,
    grid: Option<SdfGrid>,
}

impl Ctx {
    /// The calibration, read from `out` when the stage was cached (a known ground's file from
    /// the capture `capture`).
    fn calibration(&mut self, out: &Path, capture: &Path) -> Result<&Calibration, PipelineError> {
        if self.calibration.is_none() {
            self.calibration = Some(read_calibration_in(out, Some(capture))?);
        }
        self.calibration.as_ref().ok_or_else(|| stage_err(Stage::Calibration, out, "not loaded"))
    }
    fn masks(&mut self, out: &Path) -> Result<&MaskSet, PipelineError> {
        if self.masks.is_none() {
            self.masks = Some(read_masks(out)?);
        }
        self.masks.as_ref().ok_or_else(|| stage_err(Stage::Masks, out, "not loaded"))
    }
    fn grid(&mut self, out: &Path) -> Result<&SdfGrid, PipelineError> {
        if self.grid.is_none() {
            let p = out.join("sdf.bin");
            self.grid = Some(SdfGrid::read(&p).map_err(|e| stage_err(Stage::Reconstruction, &p, e))?);
        }
        self.grid.as_ref().ok_or_else(|| stage_err(Stage::Reconstruction, out, "not loaded"))
    }
}

/// Runs every stage of `capture_dir` into `out`; see the module doc.
pub fn run(
    capture_dir: &Path,
    out: &Path,
    opts: &RunOptions,
    progress: &mut dyn Progress,
) -> Result<RunSummary, PipelineError> {
    let t_run = Instant::now();
    let cap = Capture::load(capture_dir).map_err(|e| stage_err(Stage::Calibration, capture_dir, e))?;
    std::fs::create_dir_all(out).map_err(|e| stage_err(Stage::Calibration, out, e))?;
    let (_lock, lock_warning) = super::lock::OutLock::acquire(out)?;
    let plan = plan(&cap, out, &opts.settings, opts.force)?;
    let mut ctx = Ctx::default();
    let mut stages = Vec::new();
    let mut warnings: Vec<String> = lock_warning.into_iter().collect();
    let has_gt = cap.gt.any();
    for (stage, hash, decision) in plan {
        if opts.cancel.load(Ordering::Relaxed) {
            return Err(PipelineError::Cancelled { stage });
        }
        let t0 = Instant::now();
        let name = stage.name();
        match decision {
            Decision::Skip => {
                let s = StageSummary {
                    stage,
                    status: Status::Skipped,
                    seconds: 0.0,
                    made_seconds: 0.0,
                    outputs: vec![],
                };
                progress.stage_done(&s);
                stages.push(s);
                continue;
            }
            Decision::Cached(rec) => {
                let s = StageSummary {
                    stage,
                    status: Status::Cached,
                    seconds: t0.elapsed().as_secs_f64(),
                    made_seconds: rec.seconds,
                    outputs: rec.outputs,
                };
                progress.stage_done(&s);
                stages.push(s);
                continue;
            }
            Decision::Run => {}
        }
        cache::invalidate(out, name).map_err(|e| stage_err(stage, &cache::record_path(out, name), e))?;
        progress.stage_start(stage);
        let outputs = match stage {
            Stage::Calibration => {
                let c = calibrate(&cap)?;
                let mut o = write_calibration(&c, out)?;
                if let Some(r) = &c.spheres {
                    let pic = crate::calib::report::write_spheres_picture(r, &cap, out)
                        .map_err(|e| stage_err(stage, &out.join("calib"), e))?;
                    o.push(pic);
                }
                ctx.calibration = Some(c);
                o
            }
            Stage::Masks => {
                let rig = ctx.calibration(out, &cap.root)?.rig.clone();
                let m = masks(&cap, Some(&rig))?;
                let o = write_masks(&m, &cap, out)?;
                // What the reconstruction reads is what is on disk (8-bit), cached or not.
                ctx.masks = Some(read_masks(out)?);
                o
            }
            Stage::Reconstruction => {
                let rig = ctx.calibration(out, &cap.root)?.rig.clone();
                let m = ctx.masks(out)?;
                let ckpt = out.join(".cache").join("recon_checkpoint.bin");
                let ground = rig.ground.is_known();
                let cfg = opts.settings.recon(ground);
                // The photos are read only when the shading may be fitted.
                let shading = if cfg.cues == crate::recon::Cues::Shadows {
                    None
                } else {
                    crate::recon::input::shading_images(&cap)
                        .map_err(|e| stage_err(Stage::Reconstruction, &cap.root.join("lights"), e))?
                };
                let r = reconstruct(&rig, m, shading, &cfg, opts.cancel, &ckpt, Resume::IfValid, progress)?;
                let o = write_reconstruction(&r, out)?;
                ctx.grid = Some(r.grid);
                o
            }
            Stage::Export => {
                let rig = ctx.calibration(out, &cap.root)?.rig.clone();
                let r = export(
                    ctx.grid(out)?,
                    &rig,
                    &crate::pipeline::export_for(opts.settings.export(), out)?,
                    out,
                )?;
                let mut o: Vec<String> = r
                    .files
                    .iter()
                    .filter_map(|f| f.file_name().map(|n| n.to_string_lossy().into_owned()))
                    .collect();
                o.push("export.json".into());
                o
            }
            Stage::Evaluation => {
                evaluate(
                    &cap,
                    &opts.settings.eval(&cap),
                    &crate::pipeline::export_for(opts.settings.export(), out)?,
                    out,
                )?;
                vec!["metrics.json".into()]
            }
            Stage::Report => {
                let mut partial = stages.clone();
                partial.push(StageSummary {
                    stage,
                    status: Status::Ran,
                    seconds: 0.0,
                    made_seconds: 0.0,
                    outputs: vec!["report.html".into()],
                });
                let cal = ctx.calibration(out, &cap.root)?.clone();
                report::write_report(&cap, out, &cal, &partial, &opts.settings)
                    .map_err(|(f, e)| stage_err(stage, &f, e))?;
                vec!["report.html".into()]
            }
        };
        let seconds = t0.elapsed().as_secs_f64();
        let rec = CacheRecord { hash: format!("{hash:016x}"), outputs: outputs.clone(), seconds };
        cache::store(out, name, &rec).map_err(|e| stage_err(stage, &cache::record_path(out, name), e))?;
        let s = StageSummary { stage, status: Status::Ran, seconds, made_seconds: seconds, outputs };
        progress.stage_done(&s);
        stages.push(s);
    }
    // Warnings are read back from the stage files, so a cached run reports them too, naming
    // the capture as it is now.
    for (file, key) in [("calibration.json", "warnings"), ("masks.json", "warnings")] {
        if let Some(v) = read_json(&out.join(file)).and_then(|j| j.get(key).cloned()) {
            let stored = v.as_array().into_iter().flatten().filter_map(|w| w.as_str());
            warnings.extend(stored.map(|w| render_warning(w, &cap.root)));
        }
    }
    Ok(RunSummary {
        capture: capture_dir.to_path_buf(),
        out: out.to_path_buf(),
        settings: opts.settings.clone(),
        stages,
        warnings,
        metrics: read_json(&out.join("metrics.json")).filter(|_| has_gt),
        seconds: t_run.elapsed().as_secs_f64(),
    })
}

fn read_json(path: &Path) -> Option<serde_json::Value> {
    serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()
}
