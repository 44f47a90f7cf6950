//! The evaluation stage: [`evaluate`] scores the outputs against the capture's `gt/` and
//! writes `metrics.json`; [`eval_reads`] declares what it reads (its cache key).

use std::path::Path;

use crate::capture::Capture;
use crate::capture::GroundTruthFiles;
use crate::eval::{EvalOptions, Metrics};
use crate::export::ExportOptions;
use crate::pipeline::cache::Reads;
use crate::pipeline::{stage_err, PipelineError, Settings, Stage};

/// The stages whose outputs the evaluation stage reads.
pub const EVAL_UPSTREAM: &[Stage] = &[Stage::Calibration, Stage::Masks, Stage::Export];

/// What the evaluation stage reads: the outputs of calibration, masks and export, every file
/// of `gt/`, and the evaluation settings (`[board]` and the sample count).
pub fn eval_reads(cap: &Capture, settings: &Settings) -> Reads {
    let mut r = Reads { upstream: EVAL_UPSTREAM, ..Reads::default() };
    r.files(gt_files(cap));
    r.setting("eval", format!("{:?}", settings.eval(cap)));
    r
}

/// Every file of the capture's `gt/`.
pub(crate) fn gt_files(cap: &Capture) -> Vec<std::path::PathBuf> {
    let gt = &cap.gt;
    let mut files: Vec<_> =
        [&gt.truth, &gt.depth, &gt.normal, &gt.mask, &gt.mesh].into_iter().flatten().cloned().collect();
    files.extend(gt.shadows.iter().map(|i| i.path.clone()));
    files
}

/// Evaluation stage: scores `out` against the capture's `gt/`, and the carved hull beside it
/// when `out` holds one (`sdf_carved.bin`, exported with `export` into a scratch folder that
/// is removed after), writes `metrics.json`.
pub fn evaluate(
    cap: &Capture,
    opts: &EvalOptions,
    export: &ExportOptions,
    out: &Path,
) -> Result<Metrics, PipelineError> {
    let st = Stage::Evaluation;
    let mut m =
        crate::eval::evaluate(out, &cap.gt, opts).map_err(|e| stage_err(st, &cap.root.join("gt"), e))?;
    let carved = out.join("sdf_carved.bin");
    if carved.is_file() {
        m.hull = Some(Box::new(score_hull(&cap.gt, opts, export, out)?));
    }
    let p = out.join("metrics.json");
    m.write_json(&p).map_err(|e| stage_err(st, &p, e))?;
    Ok(m)
}

/// The carved hull of `out` (`sdf_carved.bin`, with `rig.json`) scored against `gt` by
/// [`score_grid`] in a scratch folder beside it: depth, normals and mesh (its masks and
/// calibration are the reconstruction's own, so those are not repeated). `umbra eval` calls
/// it as the evaluation stage does.
pub fn score_hull(
    gt: &GroundTruthFiles,
    opts: &EvalOptions,
    export: &ExportOptions,
    out: &Path,
) -> Result<Metrics, PipelineError> {
    let st = Stage::Evaluation;
    let carved = out.join("sdf_carved.bin");
    let grid = crate::recon::SdfGrid::read(&carved).map_err(|e| stage_err(st, &carved, e))?;
    let rig_path = out.join("rig.json");
    let rig = crate::rig::Rig::read_json(&rig_path).map_err(|e| stage_err(st, &rig_path, e))?;
    let mut m = score_grid(&grid, &rig, gt, export, opts, &out.join(".hull-eval"))?;
    m.shadow = None;
    m.calibration = None;
    m.skipped.clear();
    Ok(m)
}

/// Exports `grid` (OBJ and maps, else as `export`) into `scratch` (emptied first and removed
/// after) and scores it against `gt`: the error of a grid as `umbra export` + `umbra eval`
/// would give it.
pub fn score_grid(
    grid: &crate::recon::SdfGrid,
    rig: &crate::rig::Rig,
    gt: &GroundTruthFiles,
    export: &ExportOptions,
    opts: &EvalOptions,
    scratch: &Path,
) -> Result<Metrics, PipelineError> {
    let st = Stage::Evaluation;
    let _ = std::fs::remove_dir_all(scratch);
    std::fs::create_dir_all(scratch).map_err(|e| stage_err(st, scratch, e))?;
    let export = ExportOptions { formats: vec![crate::export::MeshFormat::Obj], ..export.clone() };
    let scored = crate::export::write_all(grid, rig, scratch, &export)
        .map_err(|e| stage_err(st, scratch, e))
        .and_then(|_| crate::eval::evaluate(scratch, gt, opts).map_err(|e| stage_err(st, scratch, e)));
    let _ = std::fs::remove_dir_all(scratch);
    scored
}
