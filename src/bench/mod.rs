//! `umbra bench CAPTURES...`: the whole pipeline ([`crate::pipeline::run`], exactly what
//! `umbra run` does) on each capture, with every stage forced to run, timed, its peak memory
//! measured, and the reconstruction scored at its checkpoints. Writes `OUT/results.csv`,
//! `OUT/report.md` and one `OUT/<scene>_error.svg` per scene; the run's own outputs go to
//! `OUT/<scene>/`, so `umbra eval OUT/<scene> --gt CAPTURE/gt` reproduces the final numbers.
//!
//! **Time.** A stage's wall time is the runner's own (`StageSummary::seconds`) minus the time
//! the bench itself spent inside it: at each reconstruction checkpoint the grid is written to
//! `OUT/<scene>/.bench/` (scored after the run, so neither the export nor the evaluation of a
//! checkpoint is on the clock nor in the stage's memory). A checkpoint's time is the run's
//! time until then: calibration + masks + the reconstruction's own clock at the checkpoint,
//! less the bench's time before it. The final point is calibration + masks + reconstruction +
//! export, i.e. until the mesh and maps are on disk; evaluation and report are not counted.
//!
//! **Peak memory.** Before a stage starts the bench writes `5` to `/proc/self/clear_refs`,
//! which resets the kernel's resident-set high-water mark (`VmHWM`) to the current resident
//! size (Linux 4.0+); `VmHWM` read when the stage ends is then the peak resident memory of
//! the whole process *during that stage* (all threads; it includes what earlier stages still
//! hold, which is also given: `VmRSS` at the stage's start). Where the reset is refused, the
//! peak is `getrusage(RUSAGE_SELF).ru_maxrss`, the process's peak so far: an upper bound for
//! the stage, and the CSV says which method gave each number.
//!
//! **Errors** (`ErrorScores`) come from [`crate::eval::evaluate`] on exported checkpoints, read
//! back through the same JSON paths `umbra eval` prints; the final row is the run's own
//! `metrics.json`.
//!
//! **Failures.** A stage that fails becomes a row with its error message and the later stages
//! rows marked `not run`; the bench goes on with the next capture.
//!
//! **DeepShadow.** A capture written by `umbra import deepshadow` (its `capture.toml` starts
//! with that comment) is compared with the published DeepShadow and ShadowNeuS numbers
//! ([`PUBLISHED`]); a DeepShadow scene folder (`params.json`, `all_object_lights.txt`) given
//! directly is imported into `OUT/captures/<scene>/` first.

mod mem;
pub mod svg;
mod table;

use mem::MemStart;
pub use mem::{process_cpu_seconds, MemMethod};
use table::write_outputs;
pub use table::{report_md, results_csv, CSV_COLUMNS};

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use thiserror::Error;

use crate::capture::{Capture, GroundTruthFiles};
use crate::eval::EvalOptions;
use crate::export::ExportOptions;
use crate::pipeline::{self, Progress, RunOptions, Settings, Stage, StageSummary, Status};
use crate::recon::checkpoint::Checkpoint;
use crate::recon::SdfGrid;
use crate::rig::Rig;

/// Errors of the bench itself (a failing pipeline stage is a result, not an error).
#[derive(Debug, Error)]
pub enum BenchError {
    /// Reading or writing a file.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// Scoring a grid failed.
    #[error("scoring: {0}")]
    Score(String),
    /// Exporting or evaluating a grid to score it.
    #[error("scoring: {0}")]
    Pipeline(#[from] pipeline::PipelineError),
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> BenchError + '_ {
    move |source| BenchError::Io { path: path.to_path_buf(), source }
}

/// Published results on the two shared DeepShadow scenes (ShadowNeuS supplementary, Tables 2
/// and 4): scene, then (DeepShadow, ShadowNeuS) for depth L1, normal MAE (degrees), nMZE.
pub const PUBLISHED: [(&str, [(f64, f64); 3]); 2] = [
    ("cactus", [(0.0091, 0.0063), (20.79, 20.02), (0.1001, 0.0392)]),
    ("sine_surface", [(0.0078, 0.0036), (12.15, 7.04), (0.0952, 0.0381)]),
];

/// Settings of [`run`].
#[derive(Clone, Debug)]
pub struct BenchOptions {
    /// The pipeline settings (as `umbra run --quality ...`).
    pub settings: Settings,
    /// Output folder (`bench/`).
    pub out: PathBuf,
    /// Reconstruction steps between scored checkpoints.
    pub every: usize,
    /// One run per capture and cue (a row each, named `<scene>-<cue>`); empty: one run with
    /// the settings' cues, named `<scene>`.
    pub cues: Vec<crate::recon::Cues>,
}

// ---------------------------------------------------------------------------------------
// Scores

/// The error metrics of one result, as `umbra eval` prints them (`None`: not computed).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ErrorScores {
    /// Depth L1 inside the true mask, metres (scene units for DeepShadow).
    pub depth_l1_m: Option<f64>,
    /// Depth L1 after ICP alignment, metres.
    pub depth_l1_icp_m: Option<f64>,
    /// Normalised mean depth error over all pixels.
    pub nmze: Option<f64>,
    /// Normal MAE inside the mask, degrees.
    pub normal_mae_deg: Option<f64>,
    /// Chamfer distance, metres.
    pub chamfer_m: Option<f64>,
    /// F-score at 1 % of the bound diameter.
    pub fscore: Option<f64>,
}

impl ErrorScores {
    /// From `metrics.json` (or the serialised [`crate::eval::Metrics`]), with the JSON paths
    /// `umbra eval` prints.
    pub fn from_json(v: &serde_json::Value) -> Self {
        let get = |p: &str| v.pointer(p).and_then(serde_json::Value::as_f64);
        ErrorScores {
            depth_l1_m: get("/depth/l1/l1_m"),
            depth_l1_icp_m: get("/depth/l1_icp/l1_m"),
            nmze: get("/depth/nmze"),
            normal_mae_deg: get("/normal/mae_deg"),
            chamfer_m: get("/mesh/chamfer_m"),
            fscore: get("/mesh/fscore"),
        }
    }

    /// Name, value, unit of each metric, in CSV column order.
    pub fn fields(&self) -> [(&'static str, Option<f64>); 6] {
        [
            ("depth_l1_m", self.depth_l1_m),
            ("depth_l1_icp_m", self.depth_l1_icp_m),
            ("nmze", self.nmze),
            ("normal_mae_deg", self.normal_mae_deg),
            ("chamfer_m", self.chamfer_m),
            ("fscore", self.fscore),
        ]
    }
}

/// The error of `grid` as `umbra export` + `umbra eval` would give it
/// ([`pipeline::score_grid`], in `scratch`).
pub fn score_grid(
    grid: &SdfGrid,
    rig: &Rig,
    gt: &GroundTruthFiles,
    export: &ExportOptions,
    eval: &EvalOptions,
    scratch: &Path,
) -> Result<ErrorScores, BenchError> {
    let m = pipeline::score_grid(grid, rig, gt, export, eval, scratch)?;
    let json = serde_json::to_value(&m).map_err(|e| BenchError::Score(e.to_string()))?;
    Ok(ErrorScores::from_json(&json))
}

// ---------------------------------------------------------------------------------------
// Memory

// ---------------------------------------------------------------------------------------
// Results

/// One stage of one scene.
#[derive(Clone, Debug, PartialEq)]
pub struct StageRow {
    /// The stage.
    pub stage: Stage,
    /// `ran`, `skipped`, `cached`, `failed` or `not run`.
    pub status: String,
    /// Wall time without the bench's own work, seconds.
    pub seconds: Option<f64>,
    /// CPU time of the process during the stage (user + system, all threads), seconds;
    /// includes the bench's own work. On a loaded machine this is steadier than wall time.
    pub cpu_seconds: Option<f64>,
    /// The bench's own work inside the stage (writing checkpoint grids), seconds.
    pub bench_seconds: f64,
    /// Peak resident memory, MiB (see [`MemMethod`]).
    pub peak_rss_mib: Option<f64>,
    /// Resident memory when the stage started, MiB.
    pub start_rss_mib: Option<f64>,
    /// How the peak was measured.
    pub mem_method: MemMethod,
    /// The error of a failed stage.
    pub error: Option<String>,
}

impl StageRow {
    /// A stage that never started (an earlier stage or the import failed).
    fn not_run(stage: Stage) -> Self {
        StageRow {
            stage,
            status: "not run".into(),
            seconds: None,
            cpu_seconds: None,
            bench_seconds: 0.0,
            peak_rss_mib: None,
            start_rss_mib: None,
            mem_method: MemMethod::Unavailable,
            error: None,
        }
    }
}

/// One scored point of the reconstruction.
#[derive(Clone, Debug, PartialEq)]
pub struct CheckpointRow {
    /// `hull` (the carved visual hull), `checkpoint` or `final`.
    pub label: String,
    /// Level of the grid (`None` for the final result).
    pub level: Option<usize>,
    /// Reconstruction steps done.
    pub step: usize,
    /// Seconds of the reconstruction's own clock (without the bench's work).
    pub recon_seconds: f64,
    /// Seconds of the run until this result (see the module doc).
    pub seconds: f64,
    /// Its errors.
    pub scores: ErrorScores,
}

/// Everything measured on one capture.
#[derive(Clone, Debug, PartialEq)]
pub struct SceneResult {
    /// Name in the tables (the capture folder's name).
    pub name: String,
    /// The capture folder.
    pub capture: PathBuf,
    /// The run's output folder.
    pub out: PathBuf,
    /// The DeepShadow scene name when the capture was imported from DeepShadow.
    pub deepshadow: Option<String>,
    /// Per stage.
    pub stages: Vec<StageRow>,
    /// Per checkpoint, in time order, the final result last.
    pub checkpoints: Vec<CheckpointRow>,
    /// Surface samples per mesh of the Chamfer distance (for `umbra eval --samples`).
    pub mesh_samples: usize,
    /// Problems that did not stop the bench (a failed stage, a checkpoint not scored).
    pub errors: Vec<String>,
    /// For DeepShadow scenes: 0.7 / radius of the true depth cloud's bounding sphere about
    /// its centroid, the rescaling ShadowNeuS's loader applies (see the report).
    pub shadowneus_scale: Option<f64>,
}

/// The DeepShadow scene name of a capture written by `umbra import deepshadow`.
pub fn deepshadow_scene(capture: &Path) -> Option<String> {
    let text = std::fs::read_to_string(capture.join("capture.toml")).ok()?;
    let first = text.lines().next()?;
    let from = first.strip_prefix("# Imported by `umbra import deepshadow` from ")?;
    let name = Path::new(from.trim()).file_name()?.to_string_lossy().into_owned();
    Some(name)
}

/// True for a DeepShadow scene folder (not yet imported).
pub fn is_deepshadow_dir(dir: &Path) -> bool {
    dir.join("params.json").is_file() && dir.join("all_object_lights.txt").is_file()
}

struct SavedCheckpoint {
    level: usize,
    step: usize,
    recon_seconds: f64,
    path: PathBuf,
}

/// The [`Progress`] of a bench run: times and memory per stage, checkpoint grids to disk.
struct Recorder {
    every: usize,
    ck_dir: PathBuf,
    current: Option<(Stage, MemStart)>,
    stages: Vec<StageRow>,
    saved: Vec<SavedCheckpoint>,
    /// Bench time inside the reconstruction so far.
    overhead_s: f64,
    errors: Vec<String>,
}

impl Progress for Recorder {
    fn stage_start(&mut self, stage: Stage) {
        self.current = Some((stage, MemStart::now()));
    }
    fn stage_done(&mut self, s: &StageSummary) {
        let mem = self.current.take().filter(|(st, _)| *st == s.stage).map(|(_, m)| m);
        let (peak, method) = mem.as_ref().map_or((None, MemMethod::Unavailable), MemStart::peak);
        let bench_seconds = if s.stage == Stage::Reconstruction { self.overhead_s } else { 0.0 };
        let status = match s.status {
            Status::Ran => "ran",
            Status::Cached => "cached",
            Status::Skipped => "skipped",
        };
        self.stages.push(StageRow {
            stage: s.stage,
            status: status.into(),
            seconds: (s.status != Status::Skipped).then_some(s.seconds - bench_seconds),
            cpu_seconds: mem.as_ref().and_then(MemStart::cpu_since),
            bench_seconds,
            peak_rss_mib: peak.map(|k| k / 1024.0),
            start_rss_mib: mem.and_then(|m| m.rss_kib).map(|k| k / 1024.0),
            mem_method: method,
            error: None,
        });
    }
    fn checkpoint_every(&self) -> usize {
        self.every
    }
    fn recon_checkpoint(&mut self, ck: &Checkpoint) {
        let t = Instant::now();
        let path = self.ck_dir.join(format!("step{:06}.bin", ck.global_step));
        match ck.grid.write(&path) {
            Ok(()) => self.saved.push(SavedCheckpoint {
                level: ck.level,
                step: ck.global_step,
                recon_seconds: ck.seconds - self.overhead_s,
                path,
            }),
            Err(e) => self.errors.push(format!("checkpoint at step {}: {e}", ck.global_step)),
        }
        self.overhead_s += t.elapsed().as_secs_f64();
    }
}

fn scene_name(path: &Path) -> String {
    path.file_name().map_or_else(|| path.display().to_string(), |n| n.to_string_lossy().into_owned())
}

/// Benchmarks one capture folder into `out` (its run output folder).
pub fn bench_capture(
    name: &str,
    capture: &Path,
    out: &Path,
    opts: &BenchOptions,
) -> Result<SceneResult, BenchError> {
    std::fs::create_dir_all(out).map_err(io_err(out))?;
    // A fresh run: no stage cache and no resume file, so nothing is skipped or resumed.
    let cache = out.join(".cache");
    if cache.exists() {
        std::fs::remove_dir_all(&cache).map_err(io_err(&cache))?;
    }
    let ck_dir = out.join(".bench");
    let _ = std::fs::remove_dir_all(&ck_dir);
    std::fs::create_dir_all(&ck_dir).map_err(io_err(&ck_dir))?;
    let never = AtomicBool::new(false);
    let run_opts =
        RunOptions { settings: opts.settings.clone(), force: Some(Stage::Calibration), cancel: &never };
    let mut rec = Recorder {
        every: opts.every.max(1),
        ck_dir: ck_dir.clone(),
        current: None,
        stages: Vec::new(),
        saved: Vec::new(),
        overhead_s: 0.0,
        errors: Vec::new(),
    };
    tracing::info!("bench {name}: {}", capture.display());
    let outcome = pipeline::run(capture, out, &run_opts, &mut rec);
    if let Err(e) = outcome {
        let failed = match (&rec.current, &e) {
            (Some((s, _)), _) => *s,
            (None, pipeline::PipelineError::Stage { stage, .. }) => *stage,
            (None, pipeline::PipelineError::Rig { stage, .. }) => *stage,
            (None, pipeline::PipelineError::Cancelled { stage }) => *stage,
            // OUT is locked by another run: refused before the first stage.
            (None, pipeline::PipelineError::Locked(_)) => pipeline::Stage::Calibration,
        };
        let mem = rec.current.take().map(|(_, m)| m);
        let (peak, method) = mem.as_ref().map_or((None, MemMethod::Unavailable), MemStart::peak);
        rec.stages.push(StageRow {
            stage: failed,
            status: "failed".into(),
            seconds: None,
            cpu_seconds: mem.as_ref().and_then(MemStart::cpu_since),
            bench_seconds: 0.0,
            peak_rss_mib: peak.map(|k| k / 1024.0),
            start_rss_mib: mem.and_then(|m| m.rss_kib).map(|k| k / 1024.0),
            mem_method: method,
            error: Some(e.to_string()),
        });
        rec.errors.push(e.to_string());
        for s in Stage::ALL {
            if !rec.stages.iter().any(|r| r.stage == s) {
                rec.stages.push(StageRow::not_run(s));
            }
        }
    }
    let secs = |s: Stage| {
        rec.stages.iter().find(|r| r.stage == s && r.status == "ran").and_then(|r| r.seconds).unwrap_or(0.0)
    };
    let before_recon = secs(Stage::Calibration) + secs(Stage::Masks);
    let mut checkpoints = Vec::new();
    let mut errors = std::mem::take(&mut rec.errors);
    let mesh_samples = opts.settings.quality.eval_samples();

    // Score after the run: the stages' time and memory do not include it.
    let cap = Capture::load(capture).ok();
    let rig = pipeline::read_calibration_in(out, cap.as_ref().map(|c| c.root.as_path())).ok().map(|c| c.rig);
    if let (Some(cap), Some(rig)) = (&cap, &rig) {
        if cap.gt.any() {
            let obj =
                ExportOptions { formats: vec![crate::export::MeshFormat::Obj], ..opts.settings.export() };
            let export = pipeline::export_for(obj.clone(), out).unwrap_or_else(|e| {
                errors.push(format!("scores: {e}; the maps take the shadows-only normal step"));
                obj
            });
            let eval = opts.settings.eval(cap);
            let scratch = ck_dir.join("score");
            let mut score = |label: &str, level: Option<usize>, step: usize, recon_s: f64, path: &Path| {
                let r = SdfGrid::read(path)
                    .map_err(|e| BenchError::Score(format!("{}: {e}", path.display())))
                    .and_then(|g| score_grid(&g, rig, &cap.gt, &export, &eval, &scratch));
                match r {
                    Ok(scores) => checkpoints.push(CheckpointRow {
                        label: label.into(),
                        level,
                        step,
                        recon_seconds: recon_s,
                        seconds: before_recon + recon_s,
                        scores,
                    }),
                    Err(e) => errors.push(format!("{label} at step {step}: {e}")),
                }
            };
            for ck in &rec.saved {
                score("checkpoint", Some(ck.level), ck.step, ck.recon_seconds, &ck.path);
            }
        }
    }
    let metrics = std::fs::read_to_string(out.join("metrics.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok());
    // The carved hull, as the run's evaluation stage scored it (`metrics.json` `hull`).
    if let Some(hull) = metrics.as_ref().and_then(|m| m.get("hull")) {
        let row = CheckpointRow {
            label: "hull".into(),
            level: None,
            step: 0,
            recon_seconds: 0.0,
            seconds: before_recon,
            scores: ErrorScores::from_json(hull),
        };
        checkpoints.insert(0, row);
    }
    let recon_done = rec.stages.iter().any(|r| r.stage == Stage::Export && r.status == "ran");
    if let (Some(m), true) = (metrics, recon_done) {
        let ground = cap.as_ref().is_none_or(|c| c.config.ground.kind.has_board());
        let steps: usize = opts.settings.recon(ground).steps.iter().sum();
        checkpoints.push(CheckpointRow {
            label: "final".into(),
            level: None,
            step: steps,
            recon_seconds: secs(Stage::Reconstruction),
            seconds: before_recon + secs(Stage::Reconstruction) + secs(Stage::Export),
            scores: ErrorScores::from_json(&m),
        });
    }
    let _ = std::fs::remove_dir_all(&ck_dir);
    let deepshadow = deepshadow_scene(capture);
    let shadowneus_scale = deepshadow.as_ref().and(cap.as_ref()).and_then(|c| cloud_scale(&c.gt));
    Ok(SceneResult {
        name: name.into(),
        capture: capture.to_path_buf(),
        out: out.to_path_buf(),
        deepshadow,
        stages: rec.stages,
        checkpoints,
        mesh_samples,
        errors,
        shadowneus_scale,
    })
}

/// 0.7 / (largest distance of the true depth cloud, inside the true mask, from its centroid).
fn cloud_scale(gt: &GroundTruthFiles) -> Option<f64> {
    let truth = crate::capture::GroundTruth::read(gt.truth.as_deref()?).ok()?;
    let cam = truth.camera();
    let depth = crate::eval::read_depth(gt.depth.as_deref()?).ok()?;
    let mask = gt.mask.as_deref().and_then(|p| crate::eval::read_mask(p).ok()).map(|m| m.to_mask(0.5));
    let w = depth.width as usize;
    let pts: Vec<nalgebra::Vector3<f64>> = (0..depth.data.len())
        .filter(|&i| mask.as_ref().is_none_or(|m| m[i]))
        .filter(|&i| crate::eval::metrics::depth_valid(depth.data[i]))
        .filter_map(|i| {
            let n = cam.pixel_to_normalized((i % w) as f64, (i / w) as f64)?;
            let z = f64::from(depth.data[i]);
            Some(nalgebra::Vector3::new(n.x * z, n.y * z, z))
        })
        .collect();
    if pts.is_empty() {
        return None;
    }
    let c = pts.iter().sum::<nalgebra::Vector3<f64>>() / pts.len() as f64;
    let r = pts.iter().map(|p| (p - c).norm()).fold(0.0, f64::max);
    (r > 0.0).then(|| 0.7 / r)
}

/// Benchmarks every capture (DeepShadow scene folders are imported first) and writes
/// `results.csv`, `report.md` and the plots into `opts.out`.
pub fn run(captures: &[PathBuf], opts: &BenchOptions) -> Result<Vec<SceneResult>, BenchError> {
    std::fs::create_dir_all(&opts.out).map_err(io_err(&opts.out))?;
    let mut results: Vec<SceneResult> = Vec::new();
    for path in captures {
        let mut name = scene_name(path);
        while results.iter().any(|r| r.name == name) || name == "captures" {
            name.push('_');
        }
        let capture = if is_deepshadow_dir(path) {
            let dst = opts.out.join("captures").join(&name);
            match crate::eval::deepshadow::import(path, &dst) {
                Ok(_) => dst,
                Err(e) => {
                    results.push(failed_import(&name, path, &opts.out.join(&name), e.to_string()));
                    continue;
                }
            }
        } else {
            path.clone()
        };
        let runs: Vec<(String, BenchOptions)> = if opts.cues.is_empty() {
            vec![(name.clone(), opts.clone())]
        } else {
            opts.cues
                .iter()
                .map(|&c| {
                    let label = format!("{name}-{}", format!("{c:?}").to_lowercase());
                    (
                        label,
                        BenchOptions {
                            settings: Settings { cues: c, ..opts.settings.clone() },
                            ..opts.clone()
                        },
                    )
                })
                .collect()
        };
        for (label, run_opts) in runs {
            let r = bench_capture(&label, &capture, &opts.out.join(&label), &run_opts)?;
            let svg_path = opts.out.join(format!("{label}_error.svg"));
            crate::io::write_atomic(&svg_path, svg::error_plot(&r).as_bytes()).map_err(io_err(&svg_path))?;
            results.push(r);
            // Written after every run, so a long bench leaves its results so far.
            write_outputs(&results, opts)?;
        }
    }
    write_outputs(&results, opts)?;
    Ok(results)
}

fn failed_import(name: &str, path: &Path, out: &Path, msg: String) -> SceneResult {
    let mut stages: Vec<StageRow> = Stage::ALL.iter().map(|&s| StageRow::not_run(s)).collect();
    stages[0].status = "failed".into();
    stages[0].error = Some(format!("import deepshadow: {msg}"));
    SceneResult {
        name: name.into(),
        capture: path.to_path_buf(),
        out: out.to_path_buf(),
        deepshadow: Some(scene_name(path)),
        stages,
        checkpoints: Vec::new(),
        mesh_samples: 0,
        errors: vec![msg],
        shadowneus_scale: None,
    }
}
