//! The calibration stage: [`calibrate`] (camera, ground plane and lights, from the rig
//! calibration or, when it fails, from `gt/truth.json`), its output [`Calibration`], and
//! [`write_calibration`] / [`read_calibration`] for `calibration.json` and `rig.json`;
//! [`calibration_reads`] declares what it reads (its cache key).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::calib::file::CalibrationFile;
pub use crate::calib::{build_rig, CalibSources, Calibration, RigFrom};
use crate::calib::{CalibError, IntrinsicsReport};
use crate::capture::config::{LightKind, LightMethod};
use crate::capture::Capture;
use crate::pipeline::cache::Reads;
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
    #[serde(default, skip_serializing_if = "Option::is_none")]
    spheres: Option<crate::calib::lights::spheres::SpheresReport>,
}

/// The stages whose outputs the calibration stage reads.
pub const CALIBRATION_UPSTREAM: &[Stage] = &[];

/// What the calibration stage reads of `cap` (the files as [`crate::calib::calibrate_rig`]
/// and [`calibrate`] open them; [`crate::pipeline::cache::Reads`]):
///
/// - `capture.toml`, the names of `lights/` (one light per photo), `gt/truth.json` when
///   present (parsed for the fallback);
/// - `calib/*` unless `[camera]` is given;
/// - when the capture does not give both the board pose and the lights, the rig calibration
///   proper: `ground.<ext>` when present; `lightcal/*` for `method = "pins"` or `"shading"`;
///   `lights/*` when the board pose must come from them (a board, no `[ground] R t`, no
///   ground image); `dark.<ext>` for pins; and the shading fit (point lights on a board,
///   `pins` as its cross-check or `shading`), see [`shading_fit_reads`];
/// - the [`RigOptions`](crate::calib::RigOptions) setting `combine_shading`.
pub fn calibration_reads(cap: &Capture, combine: crate::calib::CombineShading) -> Reads {
    let cfg = &cap.config;
    let mut r = Reads { upstream: CALIBRATION_UPSTREAM, ..Reads::default() };
    r.files([cap.root.join("capture.toml")]);
    r.names.push(("lights", cap.lights.iter().map(|l| l.name.clone()).collect()));
    r.files(cap.gt.truth.clone());
    if cap.given_camera().is_none() {
        r.files(cap.calib.iter().map(|i| i.path.clone()));
    }
    // The known ground surface is rasterised with the calibrated camera and pose.
    r.files(cfg.ground.file.as_ref().map(|f| cap.root.join(f)));
    let gives_pose = cfg.ground.r.is_some() || cfg.board.is_none();
    if !(gives_pose && cfg.lights.method == LightMethod::Given) {
        r.files(cap.ground.clone());
        if matches!(cfg.lights.method, LightMethod::Pins | LightMethod::Shading | LightMethod::Spheres) {
            r.files(cap.lightcal.iter().map(|i| i.path.clone()));
            r.files(cap.spheres_image());
        }
        let on_board = cfg.board.is_some() && cfg.ground.kind.has_board();
        let pose_given = cfg.ground.r.is_some() && cfg.ground.t.is_some();
        if on_board && !pose_given && cap.ground.is_none() {
            r.files(cap.lights.iter().map(|i| i.path.clone()));
        }
        // `method = "spheres"` with pins listed solves the pins too (as `method = "pins"`).
        let pins = cfg.lights.method == LightMethod::Pins
            || (cfg.lights.method == LightMethod::Spheres && !cfg.lights.pins.is_empty());
        if pins {
            r.files(cap.dark.clone());
        }
        let shading_method = pins || cfg.lights.method == LightMethod::Shading;
        if on_board && cfg.lights.kind == LightKind::Point && shading_method {
            r.files(shading_fit_reads(cap));
        }
    }
    r.setting("combine_shading", format!("{combine:?}"));
    r
}

/// What the shading fit of the lights ([`crate::calib::shading::fit_capture`]) reads: the
/// `lightcal/` photos when there is one per light, else `lights/` and `masks/`; the dark
/// frame; with `lightcal/` and a dark frame, `ground` and `scene` (the object's halo); and the
/// silhouette's files ([`super::masks::silhouette_reads`]) when it works on `lights/` or has a
/// dark frame.
fn shading_fit_reads(cap: &Capture) -> Vec<std::path::PathBuf> {
    let paths = |v: &[crate::capture::NamedImage]| v.iter().map(|i| i.path.clone()).collect::<Vec<_>>();
    let lightcal = !cap.lightcal.is_empty() && cap.lightcal.len() == cap.light_count();
    let mut files = Vec::new();
    if !lightcal || cap.dark.is_some() {
        files.extend(super::masks::silhouette_reads(cap));
    }
    files.extend(cap.dark.clone());
    if lightcal {
        if cap.dark.is_some() {
            files.extend([&cap.ground, &cap.scene].into_iter().flatten().cloned());
        }
        files.extend(paths(&cap.lightcal));
    } else {
        files.extend(paths(&cap.lights));
        files.extend(paths(&cap.masks));
    }
    files
}

/// Calibration stage: intrinsics, ground plane and lights from the rig calibration, or from
/// `gt/truth.json` when it fails (the module doc), with the default
/// [`RigOptions`](crate::calib::RigOptions).
pub fn calibrate(cap: &Capture) -> Result<Calibration, PipelineError> {
    calibrate_with(cap, &crate::calib::RigOptions::default()).map(|(c, _)| c)
}

/// [`calibrate`] with other rig options; also returns the rig calibration's full result when
/// it ran and succeeded (what `umbra calibrate` prints and draws). The warnings name files
/// relative to the capture ([`capture_relative`]).
pub fn calibrate_with(
    cap: &Capture,
    opts: &crate::calib::RigOptions,
) -> Result<(Calibration, Option<crate::calib::RigCalibration>), PipelineError> {
    let (mut c, rc) = calibrate_inner(cap, opts)?;
    c.warnings = c.warnings.iter().map(|w| capture_relative(w, &cap.root)).collect();
    Ok((c, rc))
}

/// The placeholder for the capture's folder in stored warnings: `calibration.json` is kept
/// when the capture and OUT are copied elsewhere, so the paths it names are relative to the
/// capture and [`render_warning`] puts the capture's folder of the run back in.
pub const CAPTURE_PLACEHOLDER: &str = "$CAPTURE";

/// `warning` with every path under `root` written as `$CAPTURE/...`. A match counts only at
/// the start of a path (at the start of the text or after a space, `(`, `'`, `"` or `=`).
pub fn capture_relative(warning: &str, root: &Path) -> String {
    let root = root.display().to_string();
    let root = root.trim_end_matches('/');
    if root.is_empty() {
        return warning.to_string();
    }
    let pat = format!("{root}/");
    let mut out = String::with_capacity(warning.len());
    let mut last = 0;
    for (i, _) in warning.match_indices(&pat) {
        if warning[..i].chars().next_back().is_none_or(|c| " ('\"=".contains(c)) {
            out.push_str(&warning[last..i]);
            out.push_str(CAPTURE_PLACEHOLDER);
            out.push('/');
            last = i + pat.len();
        }
    }
    out.push_str(&warning[last..]);
    out
}

/// A stored warning with `$CAPTURE` replaced by the capture's folder as it is now.
pub fn render_warning(warning: &str, root: &Path) -> String {
    warning.replace(&format!("{CAPTURE_PLACEHOLDER}/"), &format!("{}/", root.display()))
}

fn calibrate_inner(
    cap: &Capture,
    opts: &crate::calib::RigOptions,
) -> Result<(Calibration, Option<crate::calib::RigCalibration>), PipelineError> {
    let st = Stage::Calibration;
    crate::calib::build_rig_detailed(cap, opts).map_err(|e| match e {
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
        facts: CalibrationFile::from_rig_with_sigmas(&c.rig, &c.light_sigma),
        sources: c.sources.clone(),
        warnings: c.warnings.clone(),
        intrinsics: c.intrinsics.clone(),
        spheres: c.spheres.clone(),
    };
    let text = serde_json::to_string_pretty(&json).map_err(|e| stage_err(st, &path, e))?;
    crate::io::write_atomic(&path, text.as_bytes()).map_err(|e| stage_err(st, &path, e))?;
    let rig = out.join("rig.json");
    c.rig.write_json(&rig).map_err(|e| stage_err(st, &rig, e))?;
    Ok(vec!["calibration.json".into(), "rig.json".into()])
}

/// Reads what [`write_calibration`] wrote.
pub fn read_calibration(out: &Path) -> Result<Calibration, PipelineError> {
    read_calibration_in(out, None)
}

/// [`read_calibration`], a known ground's file read from the capture folder `capture` when
/// given ([`Rig::read_json_in`]).
pub fn read_calibration_in(out: &Path, capture: Option<&Path>) -> Result<Calibration, PipelineError> {
    let st = Stage::Calibration;
    let rig_path = out.join("rig.json");
    let rig = Rig::read_json_in(&rig_path, capture)
        .map_err(|e| PipelineError::Rig { stage: st, source: Box::new(e) })?;
    let path = out.join("calibration.json");
    let text = std::fs::read_to_string(&path).map_err(|e| stage_err(st, &path, e))?;
    let json: CalibrationJson = serde_json::from_str(&text).map_err(|e| stage_err(st, &path, e))?;
    let light_sigma = json.facts.lights.iter().flatten().map(|l| l.sigma()).collect();
    Ok(Calibration {
        rig,
        intrinsics: json.intrinsics,
        sources: json.sources,
        warnings: json.warnings,
        light_sigma,
        spheres: json.spheres,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A missing `rig.json` is named once, after the stage, with the OS's reason.
    #[test]
    fn a_missing_rig_file_is_named_once() {
        let dir = tempfile::tempdir().unwrap();
        let e = read_calibration(dir.path()).expect_err("no rig.json must be an error");
        let msg = e.to_string();
        assert!(msg.starts_with("stage calibration: "), "{msg}");
        assert_eq!(msg.matches("rig.json").count(), 1, "{msg}");
        assert!(std::error::Error::source(&e).is_some(), "the rig file's error is kept as the cause");
    }
}
