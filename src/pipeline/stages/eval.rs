//! The evaluation stage: [`evaluate`] scores the outputs against the capture's `gt/` and
//! writes `metrics.json`.

use std::path::Path;

use crate::capture::Capture;
use crate::eval::{EvalOptions, Metrics};
use crate::pipeline::{stage_err, PipelineError, Stage};

/// Evaluation stage: scores `out` against the capture's `gt/`, writes `metrics.json`.
pub fn evaluate(cap: &Capture, opts: &EvalOptions, out: &Path) -> Result<Metrics, PipelineError> {
    let st = Stage::Evaluation;
    let m = crate::eval::evaluate(out, &cap.gt, opts).map_err(|e| stage_err(st, &cap.root.join("gt"), e))?;
    let p = out.join("metrics.json");
    m.write_json(&p).map_err(|e| stage_err(st, &p, e))?;
    Ok(m)
}
