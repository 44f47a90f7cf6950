//! One builder for the [`Rig`] every later stage reads: [`build_rig`].
//!
//! [`RigFrom::Capture`] is what `umbra run` and `umbra calibrate` do: the rig calibration proper
//! ([`calibrate_rig`]: camera from `[camera]` or `calib/`, board pose from `[ground] R t` or the
//! board's corners, lights given or from `lightcal/` pins and shading) whenever the capture
//! does not give both pose and lights; when it gives both, they are read as given. Ground truth
//! (`gt/truth.json`) fills only what neither gives or what the calibration failed on, with
//! [`TRUTH_CALIBRATION_WARNING`]. [`RigFrom::Truth`] takes the rig from ground truth alone,
//! for tests of the later stages on their own (`--truth-rig`).

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::rig::{calibrate_rig, GroundSource, RigCalibration, RigOptions};
use super::{CalibError, CalibOptions, IntrinsicsReport};
use crate::capture::config::{Frame, LightKind, LightMethod};
use crate::capture::{Capture, GroundTruth};
use crate::geom::{pose_from_rt, Pose};
use crate::rig::{Bound, Ground, Light, Rig};

/// The warning given whenever a part of the rig comes from ground truth.
pub const TRUTH_CALIBRATION_WARNING: &str =
    "calibration taken from ground truth: the rig calibration did not succeed on this capture";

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

/// Output of [`build_rig`].
#[derive(Clone, Debug, PartialEq)]
pub struct Calibration {
    /// The rig every later stage uses.
    pub rig: Rig,
    /// The intrinsics calibration when the camera came from `calib/`.
    pub intrinsics: Option<IntrinsicsReport>,
    /// Where each part came from.
    pub sources: CalibSources,
    /// Ground truth used and other problems.
    pub warnings: Vec<String>,
    /// Each light's reported 1-sigma uncertainty, in `lights/` order: the RMS position
    /// uncertainty in metres (point lights) or the direction uncertainty in radians
    /// (directional); `None` where the light was given or taken from the truth.
    pub light_sigma: Vec<Option<f64>>,
    /// Outlines, highlights and residuals of `method = "spheres"`.
    pub spheres: Option<super::lights::spheres::SpheresReport>,
}

/// What [`build_rig`] builds the rig from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RigFrom {
    /// The capture's own photos and settings; ground truth only where they fail.
    Capture,
    /// Ground truth alone (camera, pose and lights of `gt/truth.json`; the bound of
    /// `[object]`, else of the truth).
    Truth,
}

fn file_err(path: &Path, msg: impl std::fmt::Display) -> CalibError {
    CalibError::File { path: path.to_path_buf(), msg: msg.to_string() }
}

/// The rig of a capture (see the module doc). Errors name the file that is wrong or missing
/// ([`CalibError::File`]); a failed rig calibration without ground truth is returned as it is.
pub fn build_rig(cap: &Capture, from: RigFrom, opts: &RigOptions) -> Result<Calibration, CalibError> {
    let mut c = match from {
        RigFrom::Capture => from_capture(cap, opts).map(|(c, _)| c)?,
        RigFrom::Truth => from_truth(cap)?,
    };
    known_surface(cap, &mut c.rig)?;
    Ok(c)
}

/// With `[ground] kind = "mesh"` or `"depth"`: the rig's ground becomes that surface, read
/// from `[ground] file` and seen with the calibrated camera and board pose. The rig
/// calibration reads it already (its pin shadows fall on it); a rig taken from the capture's
/// given pose or from the truth reads it here.
fn known_surface(cap: &Capture, rig: &mut Rig) -> Result<(), CalibError> {
    let g = &cap.config.ground;
    let Some(file) = g.file.as_ref().filter(|_| g.kind.is_surface()) else { return Ok(()) };
    if rig.ground.surface().is_some() {
        return Ok(());
    }
    let path = cap.root.join(file);
    if !rig.has_board {
        return Err(file_err(&path, "a known ground surface needs the board pose, and there is none"));
    }
    let s = crate::ground::load_in(g.kind, &cap.root, file, &rig.camera, &rig.cam_from_world)?;
    rig.ground = Ground::Surface(std::sync::Arc::new(s));
    Ok(())
}

/// [`build_rig`] from the capture, with the rig calibration's full result when it ran and
/// succeeded (what `umbra calibrate` prints and draws).
pub fn build_rig_detailed(
    cap: &Capture,
    opts: &RigOptions,
) -> Result<(Calibration, Option<RigCalibration>), CalibError> {
    let (mut c, rc) = from_capture(cap, opts)?;
    known_surface(cap, &mut c.rig)?;
    Ok((c, rc))
}

fn from_capture(
    cap: &Capture,
    opts: &RigOptions,
) -> Result<(Calibration, Option<RigCalibration>), CalibError> {
    let toml = cap.root.join("capture.toml");
    let mut warnings = Vec::new();
    let mut sources = CalibSources::default();
    let truth = cap.ground_truth()?;
    let truth_path = cap.gt.truth.clone().unwrap_or_else(|| cap.root.join("gt/truth.json"));
    let mut used_truth = false;

    // The rig calibration proper (board pose from ground.<ext>, lights from lightcal/ pins)
    // whenever the capture does not give both; ground truth is only a fallback when it fails.
    let gives_pose = cap.config.ground.r.is_some() || cap.config.board.is_none();
    let gives_lights = cap.config.lights.method == LightMethod::Given;
    if !(gives_pose && gives_lights) {
        match calibrate_rig(cap, opts) {
            Ok(rc) => {
                let sources = CalibSources {
                    camera: if rc.intrinsics.is_some() { "calib/".into() } else { "[camera]".into() },
                    ground: match rc.ground_source {
                        Some(GroundSource::Given) => "[ground] R t".into(),
                        Some(GroundSource::GroundImage) => "board corners in ground image".into(),
                        Some(GroundSource::LightsImages) => "board corners in lights/".into(),
                        None => "none".into(),
                    },
                    lights: format!("{:?}", cap.config.lights.method).to_lowercase(),
                };
                let c = Calibration {
                    rig: rc.rig.clone(),
                    intrinsics: rc.intrinsics.clone(),
                    sources,
                    warnings: rc.notes.clone(),
                    light_sigma: rc
                        .lights
                        .iter()
                        .map(|l| (l.method != LightMethod::Given).then_some(l.sigma))
                        .collect(),
                    spheres: rc.spheres.clone(),
                };
                return Ok((c, Some(rc)));
            }
            // A ground file that cannot be read is the user's to fix, whatever gt/ holds.
            Err(e) if truth.is_some() && !matches!(e, CalibError::Ground(_)) => {
                let msg = format!("rig calibration failed ({e}); falling back to gt/truth.json");
                tracing::warn!("{msg}");
                warnings.push(msg);
            }
            Err(e) => return Err(e),
        }
    }

    let mut intrinsics = None;
    let camera = if let Some(c) = cap.given_camera() {
        sources.camera = "[camera]".into();
        c
    } else if !cap.calib.is_empty() {
        let board =
            cap.config.board.as_ref().ok_or_else(|| {
                file_err(&toml, "calib/ photos need a [board] to calibrate the camera from")
            })?;
        let images = {
            use rayon::prelude::*;
            cap.calib
                .par_iter()
                .map(|i| {
                    let name =
                        i.path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
                    cap.load_grey(&i.path).map(|im| (name, im)).map_err(|e| file_err(&i.path, e))
                })
                .collect::<Result<Vec<_>, _>>()?
        };
        let report = super::calibrate(&images, board, &CalibOptions::default())
            .map_err(|e| file_err(&cap.root.join("calib"), e))?;
        sources.camera = "calib/".into();
        let cam = report.camera.clone();
        intrinsics = Some(report);
        cam
    } else if let Some(gt) = &truth {
        sources.camera = "gt/truth.json".into();
        used_truth = true;
        gt.camera()
    } else {
        return Err(file_err(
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
        return Err(file_err(
            &toml,
            "no board pose: give [ground] R and t, or a ground.<ext> with the board fully visible",
        ));
    };
    let ground = board_ground(cap, has_board, &cam_from_world);

    let ls = &cap.config.lights;
    // Given lights are in the frame `[lights] frame` names; the rig holds them in the camera's.
    let to_cam = |l: Light| match ls.frame {
        Frame::Camera => l,
        Frame::Board => l.transformed(&cam_from_world),
    };
    let lights: Vec<Light> = match (ls.method, &ls.positions, &ls.directions) {
        (LightMethod::Given, Some(p), _) if ls.kind == LightKind::Point => {
            sources.lights = "[lights] positions".into();
            p.iter().map(|p| to_cam(Light::Point { position: *p })).collect()
        }
        (LightMethod::Given, _, Some(d)) if ls.kind == LightKind::Directional => {
            sources.lights = "[lights] directions".into();
            d.iter().map(|d| to_cam(Light::Directional { direction: *d })).collect()
        }
        _ => match &truth {
            Some(gt) => {
                sources.lights = "gt/truth.json".into();
                used_truth = true;
                truth_lights(gt)
            }
            None => {
                return Err(file_err(
                    &toml,
                    format!(
                        "no light positions: light calibration (method {:?}) found none; give [lights] method = \"given\" with positions or directions",
                        ls.method
                    ),
                ))
            }
        },
    };
    if lights.len() != cap.light_count() {
        return Err(file_err(
            if sources.lights == "gt/truth.json" { &truth_path } else { &toml },
            format!(
                "{} lights for {} lights (the images in lights/, or the groups' lights)",
                lights.len(),
                cap.light_count()
            ),
        ));
    }
    let bound = bound_of(cap, truth.as_ref());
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
        light_sigma: Vec::new(),
        spheres: None,
    };
    Ok((c, None))
}

fn from_truth(cap: &Capture) -> Result<Calibration, CalibError> {
    let gt = cap.ground_truth()?.ok_or_else(|| file_err(&cap.root, "no gt/truth.json"))?;
    let has_board = cap.config.board.is_some() && gt.r.is_some();
    let cam_from_world = gt.cam_from_board().filter(|_| has_board).unwrap_or_else(Pose::identity);
    let truth = "gt/truth.json".to_string();
    Ok(Calibration {
        rig: Rig {
            camera: gt.camera(),
            cam_from_world,
            has_board,
            ground: board_ground(cap, has_board, &cam_from_world),
            lights: truth_lights(&gt),
            bound: bound_of(cap, Some(&gt)),
        },
        intrinsics: None,
        sources: CalibSources { camera: truth.clone(), ground: truth.clone(), lights: truth },
        warnings: Vec::new(),
        light_sigma: Vec::new(),
        spheres: None,
    })
}

/// The board plane `n . X + d = 0` (camera frame, `n` the board's z axis) when the board is
/// the ground, else no ground.
fn board_ground(cap: &Capture, has_board: bool, cam_from_board: &Pose) -> Ground {
    if has_board && cap.config.ground.kind.has_board() {
        let n = cam_from_board.rotation * nalgebra::Vector3::z();
        Ground::Plane { n_cam: [n.x, n.y, n.z], d: -n.dot(&cam_from_board.translation.vector) }
    } else {
        Ground::None
    }
}

/// The lights of the truth, camera frame.
fn truth_lights(gt: &GroundTruth) -> Vec<Light> {
    gt.lights_camera
        .iter()
        .map(|p| match gt.light_kind {
            LightKind::Point => Light::Point { position: *p },
            LightKind::Directional => Light::Directional { direction: *p },
        })
        .collect()
}

/// The object's bound: `[object]` of `capture.toml`, else the truth's.
fn bound_of(cap: &Capture, truth: Option<&GroundTruth>) -> Option<Bound> {
    let given = cap.config.object.as_ref().map(|o| Bound { center: o.center, radius: o.radius });
    given
        .or(truth.and_then(|g| g.object_bound.as_ref()).map(|b| Bound { center: b.center, radius: b.radius }))
}
