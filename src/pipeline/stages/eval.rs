//! The evaluation stage: [`evaluate`] scores the outputs against the capture's `gt/` and
//! writes `metrics.json`; [`eval_reads`] declares what it reads (its cache key).

use std::path::Path;

use crate::capture::Capture;
use crate::eval::{EvalOptions, Metrics};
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

/// Evaluation stage: scores `out` against the capture's `gt/`, writes `metrics.json`.
pub fn evaluate(cap: &Capture, opts: &EvalOptions, out: &Path) -> Result<Metrics, PipelineError> {
    let st = Stage::Evaluation;
    let m = crate::eval::evaluate(out, &cap.gt, opts).map_err(|e| stage_err(st, &cap.root.join("gt"), e))?;
    let p = out.join("metrics.json");
    m.write_json(&p).map_err(|e| stage_err(st, &p, e))?;
    Ok(m)
}
