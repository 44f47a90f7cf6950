//! The calibration stage: [`calibrate`] (camera, ground plane and lights, from the rig
//! calibration or, when it fails, from `gt/truth.json`), its output [`Calibration`], and
//! [`write_calibration`] / [`read_calibration`] for `calibration.json` and `rig.json`;
//! [`calibration_reads`] declares what it reads (its cache key).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::calib::{CalibOptions, IntrinsicsReport};
use crate::capture::config::{Frame, GroundKind, LightKind, LightMethod};
use crate::capture::{image_io, Capture};
use crate::eval::CalibrationFile;
use crate::geom::{pose_from_rt, Pose};
use crate::pipeline::cache::Reads;
use crate::pipeline::{stage_err, PipelineError, Stage, TRUTH_CALIBRATION_WARNING};
use crate::rig::{Bound, Ground, Light, Rig};

/// Where each part of the rig came from.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CalibSources {
    /// `[camera]`, `calib/` or `gt/truth.json`.
    pub camera: String,
    /// `[ground] R t`, `gt/truth.json` or `none`.
    pub ground: String,
    /// `[lights] positions`, `[lights] directions` or `gt/truth.json`.
    pub lights: String,
}

/// Output of [`calibrate`].
#[derive(Clone, Debug, PartialEq)]
pub struct Calibration {
    /// The rig every later stage uses.
    pub rig: Rig,
    /// The intrinsics calibration when the camera came from `calib/`.
    pub intrinsics: Option<IntrinsicsReport>,
    /// Where each part came from.
    pub sources: CalibSources,
    /// Stand-ins used and other problems.
    pub warnings: Vec<String>,
}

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
    let gives_pose = cfg.ground.r.is_some() || cfg.board.is_none();
    if !(gives_pose && cfg.lights.method == LightMethod::Given) {
        r.files(cap.ground.clone());
        if matches!(cfg.lights.method, LightMethod::Pins | LightMethod::Shading) {
            r.files(cap.lightcal.iter().map(|i| i.path.clone()));
        }
        let on_board = cfg.board.is_some() && cfg.ground.kind == GroundKind::Board;
        let pose_given = cfg.ground.r.is_some() && cfg.ground.t.is_some();
        if on_board && !pose_given && cap.ground.is_none() {
            r.files(cap.lights.iter().map(|i| i.path.clone()));
        }
        if cfg.lights.method == LightMethod::Pins {
            r.files(cap.dark.clone());
        }
        let shading_method = matches!(cfg.lights.method, LightMethod::Pins | LightMethod::Shading);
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
    let lightcal = !cap.lightcal.is_empty() && cap.lightcal.len() == cap.lights.len();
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
    let toml = cap.root.join("capture.toml");
    let mut warnings = Vec::new();
    let mut sources = CalibSources::default();
    let truth = cap.ground_truth().map_err(|e| stage_err(st, cap.gt.truth.as_deref().unwrap_or(&toml), e))?;
    let truth_path = cap.gt.truth.clone().unwrap_or_else(|| cap.root.join("gt/truth.json"));
    let mut used_truth = false;

    // The rig calibration proper (board pose from ground.<ext>, lights from lightcal/ pins)
    // whenever the capture does not give both; ground truth is only a fallback when it fails.
    let gives_pose = cap.config.ground.r.is_some() || cap.config.board.is_none();
    let gives_lights = cap.config.lights.method == LightMethod::Given;
    if !(gives_pose && gives_lights) {
        match crate::calib::calibrate_rig(cap, opts) {
            Ok(rc) => {
                let sources = CalibSources {
                    camera: if rc.intrinsics.is_some() { "calib/".into() } else { "[camera]".into() },
                    ground: match rc.ground_source {
                        Some(crate::calib::rig::GroundSource::Given) => "[ground] R t".into(),
                        Some(crate::calib::rig::GroundSource::GroundImage) => {
                            "board corners in ground image".into()
                        }
                        Some(crate::calib::rig::GroundSource::LightsImages) => {
                            "board corners in lights/".into()
                        }
                        None => "none".into(),
                    },
                    lights: format!("{:?}", cap.config.lights.method).to_lowercase(),
                };
                let c = Calibration {
                    rig: rc.rig.clone(),
                    intrinsics: rc.intrinsics.clone(),
                    sources,
                    warnings: rc.notes.clone(),
                };
                return Ok((c, Some(rc)));
            }
            Err(e) if truth.is_some() => {
                let msg = format!("rig calibration failed ({e}); falling back to gt/truth.json");
                tracing::warn!("{msg}");
                warnings.push(msg);
            }
            Err(e) => return Err(stage_err(st, &cap.root, e)),
        }
    }

    let mut intrinsics = None;
    let camera = if let Some(c) = cap.given_camera() {
        sources.camera = "[camera]".into();
        c
    } else if !cap.calib.is_empty() {
        let board = cap.config.board.as_ref().ok_or_else(|| {
            stage_err(st, &toml, "calib/ photos need a [board] to calibrate the camera from")
        })?;
        let images = {
            use rayon::prelude::*;
            cap.calib
                .par_iter()
                .map(|i| {
                    let name =
                        i.path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
                    cap.load_grey(&i.path).map(|im| (name, im)).map_err(|e| stage_err(st, &i.path, e))
                })
                .collect::<Result<Vec<_>, _>>()?
        };
        let report = crate::calib::calibrate(&images, board, &CalibOptions::default())
            .map_err(|e| stage_err(st, &cap.root.join("calib"), e))?;
        sources.camera = "calib/".into();
        let cam = report.camera.clone();
        intrinsics = Some(report);
        cam
    } else if let Some(gt) = &truth {
        sources.camera = "gt/truth.json".into();
        used_truth = true;
        gt.camera()
    } else {
        return Err(stage_err(
            st,
            &toml,
            "no camera: give [camera] in capture.toml or checkerboard photos in calib/",
        ));
    };

    let has_board = cap.config.board.is_some();
    let given_pose = match (&cap.config.ground.r, &cap.config.ground.t) {
        (Some(r), Some(t)) => Some(pose_from_rt(r, t)),
        _ => None,
    };
    let cam_from_world: Pose = if !has_board {
        sources.ground = "none (no board: world = camera frame)".into();
        Pose::identity()
    } else if let Some(p) = given_pose {
        sources.ground = "[ground] R t".into();
        p
    } else if let Some(p) = truth.as_ref().and_then(|g| g.cam_from_board()) {
        sources.ground = "gt/truth.json".into();
        used_truth = true;
        p
    } else {
        return Err(stage_err(
            st,
            &toml,
            "no board pose: give [ground] R and t, or a ground.<ext> with the board fully visible",
        ));
    };
    let ground = if has_board && cap.config.ground.kind == GroundKind::Board {
        let n = cam_from_world.rotation * nalgebra::Vector3::z();
        Ground::Plane { n_cam: [n.x, n.y, n.z], d: -n.dot(&cam_from_world.translation.vector) }
    } else {
        Ground::None
    };

    let ls = &cap.config.lights;
    let to_cam_point = |p: &[f64; 3]| match ls.frame {
        Frame::Camera => *p,
        Frame::Board => {
            let q = cam_from_world * nalgebra::Point3::from(*p);
            [q.x, q.y, q.z]
        }
    };
    let to_cam_dir = |d: &[f64; 3]| match ls.frame {
        Frame::Camera => *d,
        Frame::Board => {
            let q = cam_from_world.rotation * nalgebra::Vector3::from(*d);
            [q.x, q.y, q.z]
        }
    };
    let lights: Vec<Light> = match (ls.method, &ls.positions, &ls.directions) {
        (LightMethod::Given, Some(p), _) if ls.kind == LightKind::Point => {
            sources.lights = "[lights] positions".into();
            p.iter().map(|p| Light::Point { pos_cam: to_cam_point(p) }).collect()
        }
        (LightMethod::Given, _, Some(d)) if ls.kind == LightKind::Directional => {
            sources.lights = "[lights] directions".into();
            d.iter().map(|d| Light::Directional { dir_cam: to_cam_dir(d) }).collect()
        }
        _ => match &truth {
            Some(gt) => {
                sources.lights = "gt/truth.json".into();
                used_truth = true;
                gt.lights_camera
                    .iter()
                    .map(|p| match gt.light_kind {
                        LightKind::Point => Light::Point { pos_cam: *p },
                        LightKind::Directional => Light::Directional { dir_cam: *p },
                    })
                    .collect()
            }
            None => {
                return Err(stage_err(
                    st,
                    &toml,
                    format!(
                        "no light positions: light calibration (method {:?}) found none; give [lights] method = \"given\" with positions or directions",
                        ls.method
                    ),
                ))
            }
        },
    };
    if lights.len() != cap.lights.len() {
        return Err(stage_err(
            st,
            if sources.lights == "gt/truth.json" { &truth_path } else { &toml },
            format!("{} lights for {} images in lights/", lights.len(), cap.lights.len()),
        ));
    }
    let bound = cap.config.object.as_ref().map(|o| Bound { center: o.center, radius: o.radius }).or(truth
        .as_ref()
        .and_then(|g| g.object_bound.as_ref())
        .map(|b| Bound { center: b.center, radius: b.radius }));
    if used_truth {
        tracing::warn!("{TRUTH_CALIBRATION_WARNING}");
        warnings.push(format!("{TRUTH_CALIBRATION_WARNING} ({})", truth_path.display()));
    }
    if let Some(r) = &intrinsics {
        warnings.extend(r.warnings.iter().map(|w| format!("intrinsics: {w}")));
    }
    let c = Calibration {
        rig: Rig { camera, cam_from_world, has_board, ground, lights, bound },
        intrinsics,
        sources,
        warnings,
    };
    Ok((c, None))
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
    image_io::write_atomic(&path, text.as_bytes()).map_err(|e| stage_err(st, &path, e))?;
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
