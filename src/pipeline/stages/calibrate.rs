//! The calibration stage: [`calibrate`] (camera, ground plane and lights, from the rig
//! calibration or, when it fails, from `gt/truth.json`), its output [`Calibration`], and
//! [`write_calibration`] / [`read_calibration`] for `calibration.json` and `rig.json`.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::calib::file::CalibrationFile;
pub use crate::calib::{build_rig, CalibSources, Calibration, RigFrom};
use crate::calib::{CalibError, IntrinsicsReport, RigOptions};
use crate::capture::Capture;
use crate::pipeline::{stage_err, PipelineError, Stage};
use crate::rig::Rig;

/// `calibration.json`: the facts `eval` reads (camera, ground, lights) and the rest. The one
/// `umbra calibrate CAPTURE -o OUT` writes ([`crate::calib::report::calibration_json`]) reads
/// too: it has no `sources`, and its `notes` are the warnings.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct CalibrationJson {
    #[serde(flatten)]
    facts: CalibrationFile,
    #[serde(default)]
    sources: CalibSources,
    #[serde(default, alias = "notes")]
    warnings: Vec<String>,
    #[serde(default)]
    intrinsics: Option<IntrinsicsReport>,
}

/// Calibration stage: intrinsics, ground plane and lights from the rig calibration, or from
/// `gt/truth.json` when it fails ([`crate::calib::build_rig`] with [`RigFrom::Capture`]).
pub fn calibrate(cap: &Capture) -> Result<Calibration, PipelineError> {
    let st = Stage::Calibration;
    build_rig(cap, RigFrom::Capture, &RigOptions::default()).map_err(|e| match e {
        CalibError::File { path, msg } => stage_err(st, &path, msg),
        CalibError::Capture(e) => {
            let toml = cap.root.join("capture.toml");
            stage_err(st, cap.gt.truth.as_deref().unwrap_or(&toml), e)
        }
        e => stage_err(st, &cap.root, e),
    })
}

/// Writes `calibration.json` and `rig.json`; returns their names.
pub fn write_calibration(c: &Calibration, out: &Path) -> Result<Vec<String>, PipelineError> {
    let st = Stage::Calibration;
    let path = out.join("calibration.json");
    let json = CalibrationJson {
        facts: CalibrationFile::from_rig(&c.rig),
        sources: c.sources.clone(),
        warnings: c.warnings.clone(),
        intrinsics: c.intrinsics.clone(),
    };
    let text = serde_json::to_string_pretty(&json).map_err(|e| stage_err(st, &path, e))?;
    crate::io::write_atomic(&path, text.as_bytes()).map_err(|e| stage_err(st, &path, e))?;
    let rig = out.join("rig.json");
    c.rig.write_json(&rig).map_err(|e| stage_err(st, &rig, e))?;
    Ok(vec!["calibration.json".into(), "rig.json".into()])
}

/// Reads what [`write_calibration`] wrote.
pub fn read_calibration(out: &Path) -> Result<Calibration, PipelineError> {
    let st = Stage::Calibration;
    let rig_path = out.join("rig.json");
    let rig = Rig::read_json(&rig_path).map_err(|e| stage_err(st, &rig_path, e))?;
    let path = out.join("calibration.json");
    let text = std::fs::read_to_string(&path).map_err(|e| stage_err(st, &path, e))?;
    let json: CalibrationJson = serde_json::from_str(&text).map_err(|e| stage_err(st, &path, e))?;
    Ok(Calibration { rig, intrinsics: json.intrinsics, sources: json.sources, warnings: json.warnings })
}
