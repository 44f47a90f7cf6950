//! The whole rig calibration of a capture: camera, ground plane, lights, as one
//! [`RigCalibration`] (and the [`crate::rig::Rig`] later stages consume).
//!
//! Each stage uses what the capture gives first (`docs/capture-format.md`): `[camera]` over
//! `calib/`, `[ground] R t` over board detection, given lights over `lightcal/`; an input that
//! is present but not used is logged with `tracing::info!` and listed in `notes`.

use nalgebra::{Matrix3, Point3, Vector2, Vector3};
use rayon::prelude::*;

use crate::capture::config::{Frame, LightKind, LightMethod};
use crate::capture::Capture;
use crate::geom::{pose_from_rt, CameraModel, Pose};
use crate::rig::{Bound, Ground, Light, Rig};

use super::ground::{board_pose, plane_of, GroundPose};
use super::intrinsics::board_points;
use super::lights::PinShadow;
use super::{CalibError, CalibOptions, DetectOptions, IntrinsicsReport};

/// Settings of [`calibrate_rig`].
#[derive(Clone, Debug)]
pub struct RigOptions {
    /// Intrinsics calibration (used only when `[camera]` is absent).
    pub intrinsics: CalibOptions,
    /// Corner detection of the fixed view.
    pub detect: DetectOptions,
    /// The shading fit (`method = "shading"`, and the cross-check of pins).
    pub shading: super::shading::ShadingOptions,
    /// With `method = "pins"`, which pin lights are combined with the shading fit of the same
    /// image when the two agree within their covariances ([`combine_weak_pin_lights`]).
    pub combine_shading: CombineShading,
}

/// Which pin lights [`combine_weak_pin_lights`] combines with their shading fits.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum CombineShading {
    /// None: pins alone.
    Off,
    /// Weak ones: a pin shadow or tip missing, or a sigma above [`WEAK_PIN_SHARE`] of the
    /// distance. The default: shading's model (an isotropic lamp, no vignetting) is only
    /// trusted where the pins cannot do better.
    Weak,
    /// All that agree (on the rendered captures, medians halve; on real photos the lamp's
    /// beam pattern and the lens's vignetting bias the shading fit, which the pins do not see).
    All,
}

impl Default for RigOptions {
    fn default() -> Self {
        Self {
            intrinsics: CalibOptions::default(),
            detect: DetectOptions::default(),
            shading: super::shading::ShadingOptions::default(),
            combine_shading: CombineShading::Weak,
        }
    }
}

/// Where the board pose came from.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum GroundSource {
    /// `[ground] R t` in capture.toml.
    Given,
    /// Corners detected in `ground.<ext>`.
    GroundImage,
    /// Corners detected in the per-pixel maximum of `lights/` (no ground image).
    LightsImages,
}

/// One calibrated light.
#[derive(Clone, Debug)]
pub struct LightCalibration {
    /// Name (as in `lights/`).
    pub name: String,
    /// The light, camera frame.
    pub light: Light,
    /// Position or direction, board frame, when there is a board.
    pub board: Option<Vector3<f64>>,
    /// RMS position uncertainty, metres (point) or direction uncertainty, radians
    /// (directional); 0 for given lights.
    pub sigma: f64,
    /// How it was found.
    pub method: LightMethod,
    /// RMS of the whitened residuals (0 for given lights).
    pub residual: f64,
    /// Pin shadows found (pins only).
    pub shadows: Vec<PinShadow>,
    /// Covariance of `board` (pins and shading; `None` for given lights).
    pub cov_board: Option<nalgebra::Matrix3<f64>>,
    /// A pin light combined with its shading fit ([`combine_weak_pin_lights`]).
    pub with_shading: bool,
}

/// The result of [`calibrate_rig`].
#[derive(Clone, Debug)]
pub struct RigCalibration {
    /// Intrinsics.
    pub camera: CameraModel,
    /// The intrinsics report when they came from `calib/`.
    pub intrinsics: Option<IntrinsicsReport>,
    /// Board pose, plane and uncertainty, when there is a board.
    pub ground: Option<GroundPose>,
    /// Where the ground came from.
    pub ground_source: Option<GroundSource>,
    /// One per `lights/` image.
    pub lights: Vec<LightCalibration>,
    /// The rig for reconstruction.
    pub rig: Rig,
    /// Inputs that were present but not used, and similar remarks.
    pub notes: Vec<String>,
    /// Outlines, highlights and residuals of `method = "spheres"`.
    pub spheres: Option<super::lights::spheres::SpheresReport>,
}

pub(super) fn note(notes: &mut Vec<String>, msg: String) {
    tracing::info!("{msg}");
    notes.push(msg);
}

pub(super) fn cap_err(e: crate::capture::CaptureError) -> CalibError {
    CalibError::BadImage(e.to_string())
}

/// Calibrates camera, ground and lights of a capture.
pub fn calibrate_rig(cap: &Capture, opts: &RigOptions) -> Result<RigCalibration, CalibError> {
    let cfg = &cap.config;
    let mut notes = Vec::new();
    // Camera.
    let (camera, intrinsics) = match cap.given_camera() {
        Some(c) => {
            if !cap.calib.is_empty() {
                note(&mut notes, "[camera] is given: calib/ is not used".into());
            }
            (c, None)
        }
        None => {
            let board = cfg
                .board
                .as_ref()
                .ok_or_else(|| CalibError::BadBoard("no [camera] and no [board] for calib/".into()))?;
            if cap.calib.is_empty() {
                return Err(CalibError::Underdetermined("no [camera] and no calib/ images".into()));
            }
            let images = cap
                .calib
                .par_iter()
                .map(|im| cap.load_grey(&im.path).map(|g| (im.name.clone(), g)).map_err(cap_err))
                .collect::<Result<Vec<_>, _>>()?;
            let report = super::calibrate(&images, board, &opts.intrinsics)?;
            (report.camera.clone(), Some(report))
        }
    };
    let (w, h) = (camera.width as usize, camera.height as usize);
    if (camera.width, camera.height) != cap.image_size {
        return Err(CalibError::BadImage(format!(
            "camera is {}x{} but the fixed view is {}x{}",
            camera.width, camera.height, cap.image_size.0, cap.image_size.1
        )));
    }
    let has_board = cfg.board.is_some() && cfg.ground.kind.has_board();
    // Fixed-view images decoded once, in parallel.
    let need_lightcal = matches!(cfg.lights.method, LightMethod::Pins | LightMethod::Shading)
        || (cfg.lights.method == LightMethod::Spheres && !cfg.lights.pins.is_empty() && has_board);
    let ground_img = cap.ground.as_ref().map(|p| cap.load_grey(p).map_err(cap_err)).transpose()?;
    let lightcal: Vec<Vec<f32>> = if need_lightcal {
        cap.lightcal
            .par_iter()
            .map(|im| cap.load_grey(&im.path).map(|g| g.data).map_err(cap_err))
            .collect::<Result<_, _>>()?
    } else {
        if !cap.lightcal.is_empty() && cfg.lights.method != LightMethod::Spheres {
            note(&mut notes, format!("[lights] method = {:?}: lightcal/ is not used", cfg.lights.method));
        }
        Vec::new()
    };
    // Ground.
    let mut ground = None;
    let mut ground_source = None;
    if let (true, Some(board)) = (has_board, cfg.board.as_ref()) {
        if let (Some(r), Some(t)) = (&cfg.ground.r, &cfg.ground.t) {
            if cap.ground.is_some() {
                note(&mut notes, "[ground] R and t are given: ground image not used for the pose".into());
            }
            let pose = pose_from_rt(r, t);
            let (n, d) = plane_of(&pose);
            ground = Some(GroundPose {
                cam_from_board: pose,
                normal_cam: n,
                d_m: d,
                sigma_normal_deg: 0.0,
                sigma_offset_m: 0.0,
                rms_px: 0.0,
                corners_px: Vec::new(),
                board_pts: Vec::new(),
                residuals_px: Vec::new(),
                pose_cov: Default::default(),
            });
            ground_source = Some(GroundSource::Given);
        } else if let Some(g) = &ground_img {
            let det = super::detect_chessboard(g, board, &opts.detect)?
                .ok_or_else(|| CalibError::Solve("no complete board found in ground image".into()))?;
            ground = Some(board_pose(&camera, &board_points(board), &det.corners_px)?);
            ground_source = Some(GroundSource::GroundImage);
        } else {
            // Without ground.<ext>: the per-pixel maximum over lights/ lifts most cast
            // shadows; the object may still hide corners.
            let imgs = cap
                .lights
                .par_iter()
                .map(|im| cap.load_grey(&im.path).map(|g| g.data).map_err(cap_err))
                .collect::<Result<Vec<_>, _>>()?;
            let mut mx = vec![0f32; w * h];
            for im in &imgs {
                for (m, v) in mx.iter_mut().zip(im) {
                    *m = m.max(*v);
                }
            }
            let img = crate::capture::ImageF32 { width: w as u32, height: h as u32, channels: 1, data: mx };
            ground = Some(match super::detect_chessboard(&img, board, &opts.detect)? {
                Some(det) => board_pose(&camera, &board_points(board), &det.corners_px)?,
                None => {
                    let part = super::ground::ground_from_partial_board(&camera, &img, board, &opts.detect)?
                        .ok_or_else(|| {
                            CalibError::Solve(
                                "no ground image and too few board corners are visible in the lights/ images"
                                    .into(),
                            )
                        })?;
                    note(
                        &mut notes,
                        format!(
                            "board partly hidden: pose from {} of {} corners in the per-pixel maximum of lights/",
                            part.indices.len(),
                            part.total
                        ),
                    );
                    part.ground
                }
            });
            ground_source = Some(GroundSource::LightsImages);
        }
    }
    let cam_from_world: Pose = ground.as_ref().map_or_else(Pose::identity, |g| g.cam_from_board);
    // A known ground surface, seen with this camera and pose, is read before the lights: the
    // pins' shadows fall on it.
    let surface = match (&ground, cfg.ground.file.as_ref().filter(|_| cfg.ground.kind.is_surface())) {
        (Some(g), Some(file)) => Some(std::sync::Arc::new(crate::ground::load_in(
            cfg.ground.kind,
            &cap.root,
            file,
            &camera,
            &g.cam_from_board,
        )?)),
        _ => None,
    };
    // Lights.
    let l = &cfg.lights;
    let mut lights = Vec::with_capacity(cap.light_count());
    let mut spheres = None;
    match l.method {
        LightMethod::Given => {
            let to_cam = |light: Light| -> Result<Light, CalibError> {
                match l.frame {
                    Frame::Camera => Ok(light),
                    Frame::Board => {
                        let g = ground.as_ref().ok_or_else(|| {
                            CalibError::Underdetermined("lights in the board frame but no board pose".into())
                        })?;
                        Ok(light.transformed(&g.cam_from_board))
                    }
                }
            };
            let given: Vec<[f64; 3]> = match l.kind {
                LightKind::Point => l.positions.clone().unwrap_or_default(),
                LightKind::Directional => l.directions.clone().unwrap_or_default(),
            };
            if given.len() != cap.light_count() {
                return Err(CalibError::BadBoard(format!(
                    "[lights] gives {} lights for {} lights/ images",
                    given.len(),
                    cap.light_count()
                )));
            }
            for (name, v) in cap.light_names.iter().zip(given) {
                let point = l.kind == LightKind::Point;
                let given =
                    if point { Light::Point { position: v } } else { Light::Directional { direction: v } };
                let c = match to_cam(given)? {
                    Light::Point { position } => Vector3::from(position),
                    Light::Directional { direction } => Vector3::from(direction),
                };
                let board = ground.as_ref().map(|g| {
                    if point {
                        g.cam_from_board.inverse_transform_point(&Point3::from(c)).coords
                    } else {
                        g.cam_from_board.inverse_transform_vector(&c)
                    }
                });
                let light = if point {
                    Light::Point { position: c.into() }
                } else {
                    Light::Directional { direction: c.normalize().into() }
                };
                lights.push(LightCalibration {
                    name: name.clone(),
                    light,
                    board,
                    sigma: 0.0,
                    method: LightMethod::Given,
                    residual: 0.0,
                    shadows: Vec::new(),
                    cov_board: None,
                    with_shading: false,
                });
            }
        }
        LightMethod::Pins => {
            let g = ground
                .as_ref()
                .ok_or_else(|| CalibError::Underdetermined("pins need the board pose".into()))?;
            let solved = super::rig_pins::pin_lights(
                cap,
                &camera,
                g,
                surface.as_deref(),
                &lightcal,
                ground_img.as_ref(),
                &mut notes,
            )?;
            // One shading fit serves the stand-ins and the cross-check.
            let shading = board_shading_fits(cap, &camera, g, opts);
            lights = failed_pins_from_shading(shading.as_ref(), cap, g, solved, &mut notes)?;
            pins_with_shading(shading, cap, g, opts, &mut lights, &mut notes);
        }
        LightMethod::Shading => {
            let (Some(g), Some(board)) = (ground.as_ref(), cfg.board.as_ref()) else {
                return Err(CalibError::Underdetermined("shading needs the board pose".into()));
            };
            if l.kind == LightKind::Directional {
                return Err(CalibError::Underdetermined(
                    "shading cannot find directional lights: their irradiance on a flat board is \
                     the same everywhere (use \"pins\" or \"given\")"
                        .into(),
                ));
            }
            let (fits, source) =
                super::shading::fit_capture(cap, &camera, &g.cam_from_board, board, &opts.shading)?;
            note(&mut notes, format!("shading lights fitted on {source:?} images"));
            for (name, f) in cap.light_names.iter().zip(fits) {
                lights.push(LightCalibration {
                    name: name.clone(),
                    light: Light::Point { position: f.pos_board.into() }.transformed(&g.cam_from_board),
                    board: Some(f.pos_board),
                    sigma: f.cov_board.trace().max(0.0).sqrt(),
                    method: LightMethod::Shading,
                    residual: f.residual,
                    shadows: Vec::new(),
                    cov_board: Some(f.cov_board),
                    with_shading: false,
                });
            }
        }
        LightMethod::Spheres => {
            let pose = ground.as_ref().map(|g| &g.cam_from_board);
            // lightcal/ is decoded already when pins are solved from it too.
            let sc = super::lights::spheres::calibrate_capture_decoded(cap, Some(&camera), pose, &lightcal)?;
            spheres = Some(sc.report(&cap.root));
            for w in &sc.warnings {
                note(&mut notes, w.clone());
            }
            for (name, sl) in cap.light_names.iter().zip(&sc.lights) {
                lights.push(super::lights::spheres::light_calibration(name, sl, pose));
            }
            if let (false, Some(g)) = (l.pins.is_empty(), ground.as_ref()) {
                let found = super::rig_pins::pin_lights(
                    cap,
                    &camera,
                    g,
                    surface.as_deref(),
                    &lightcal,
                    ground_img.as_ref(),
                    &mut notes,
                )
                .and_then(super::rig_pins::all_pin_lights);
                match found {
                    Ok(mut pins) => {
                        // The pins as `method = "pins"` has them: weak ones combined with
                        // their shading fit first.
                        let shading = board_shading_fits(cap, &camera, g, opts);
                        pins_with_shading(shading, cap, g, opts, &mut pins, &mut notes);
                        super::lights::spheres::combine::combine_with_pins(
                            &mut lights,
                            &pins,
                            &g.cam_from_board,
                            &mut notes,
                        );
                    }
                    Err(e) => note(&mut notes, format!("[[lights.pins]] not combined with the spheres: {e}")),
                }
            }
        }
    }
    let rig = Rig {
        camera: camera.clone(),
        cam_from_world,
        has_board: ground.is_some(),
        ground: match (&ground, surface) {
            (_, Some(s)) => Ground::Surface(s),
            (Some(g), None) => Ground::Plane { n_cam: g.normal_cam.into(), d: g.d_m },
            (None, None) => Ground::None,
        },
        lights: lights.iter().map(|l| l.light).collect(),
        bound: cfg.object.as_ref().map(|o| Bound { center: o.center, radius: o.radius }),
    };
    Ok(RigCalibration { camera, intrinsics, ground, ground_source, lights, rig, notes, spheres })
}

/// The pin lights of `solved`, with each light whose pins failed taken from the board's
/// shading alone, with a warning naming its photo: a point light over a board whose shading
/// fit the cross-check already makes (median 1.0-1.4 % of the light's distance on the
/// captures of docs/calib.md, against the pins' 0.3 %), where the failure would otherwise
/// stop the whole calibration. Its covariance carries the shading's shared scale
/// ([`SHADING_SCALE_SHARE`]). Without a board, for directional lights, or when the shading
/// fit fails too, the failures are the error, both reasons given.
fn failed_pins_from_shading(
    shading: Option<&ShadingFits>,
    cap: &Capture,
    g: &GroundPose,
    solved: Vec<Result<LightCalibration, String>>,
    notes: &mut Vec<String>,
) -> Result<Vec<LightCalibration>, CalibError> {
    let (Some(shading), Some(board)) = (shading, cap.config.board.as_ref()) else {
        return super::rig_pins::all_pin_lights(solved);
    };
    if solved.iter().all(Result::is_ok) {
        return super::rig_pins::all_pin_lights(solved);
    }
    let fits = match shading {
        // One fit per light; were it not so, a zip below would drop lights.
        Ok((fits, _)) if fits.len() != solved.len() => return super::rig_pins::all_pin_lights(solved),
        Ok((fits, _)) => fits,
        Err(e) => {
            let cannot = |why: String| format!("{why}; the board's shading cannot stand in: {e}");
            return super::rig_pins::all_pin_lights(solved.into_iter().map(|s| s.map_err(cannot)).collect());
        }
    };
    let centre = board_centre_of(board);
    let mut lights = Vec::with_capacity(solved.len());
    for ((s, f), name) in solved.into_iter().zip(fits).zip(&cap.light_names) {
        let why = match s {
            Ok(lc) => {
                lights.push(Ok(lc));
                continue;
            }
            Err(why) => why,
        };
        let dist = (f.pos_board - centre).norm();
        let u = (f.pos_board - centre).try_normalize(1e-12).unwrap_or_else(Vector3::z);
        let cov = with_shared_scale(f, &u, dist);
        let sigma = cov.trace().max(0.0).sqrt();
        let share = sigma / dist.max(1e-9);
        // A NaN share (a degenerate fit) is refused too.
        if share.is_nan() || share > STAND_IN_MAX_SHARE {
            lights.push(Err(format!(
                "{why}; the board's shading cannot stand in: its fit's sigma is {:.1} % of the light's \
                 distance (at most {:.0} %)",
                100.0 * share,
                100.0 * STAND_IN_MAX_SHARE
            )));
            continue;
        }
        note(
            notes,
            format!(
                "{why}; this light is taken from the board's shading alone (sigma {:.1} mm, {:.1} % of \
                 its distance)",
                sigma * 1e3,
                100.0 * share
            ),
        );
        lights.push(Ok(LightCalibration {
            name: name.clone(),
            light: Light::Point { position: f.pos_board.into() }.transformed(&g.cam_from_board),
            board: Some(f.pos_board),
            sigma,
            method: LightMethod::Shading,
            residual: f.residual,
            shadows: Vec::new(),
            cov_board: Some(cov),
            with_shading: false,
        }));
    }
    super::rig_pins::all_pin_lights(lights)
}

/// Largest sigma of a shading fit standing in for a failed pin light, as a share of the
/// light's distance (the shared-scale term included). Lit `lightcal/` photos fit at 1.1-1.6 %
/// (fixtures/chair, a seed-3 render of it, rig-chair; fixtures/knot's eight lights 2.6-3.5 %),
/// a photo with no lamp in it (fixtures/chair's room light only) at 9.5 %.
const STAND_IN_MAX_SHARE: f64 = 0.05;

/// Point pin lights cross-checked with their shading fit on a board, the weak ones combined
/// with it ([`combine_weak_pin_lights`]); directional lights and captures without a board
/// are left alone.
fn pins_with_shading(
    shading: Option<ShadingFits>,
    cap: &Capture,
    g: &GroundPose,
    opts: &RigOptions,
    pins: &mut [LightCalibration],
    notes: &mut Vec<String>,
) {
    let l = &cap.config.lights;
    let (Some(shading), Some(board)) = (shading, cap.config.board.as_ref()) else { return };
    if let Some(fits) = shading_cross_check(shading, board, pins, notes) {
        combine_weak_pin_lights(opts.combine_shading, pins, &fits, &l.pins, &g.cam_from_board, board, notes);
    }
}

/// The board's shading fit of every `lightcal/` photo ([`super::shading::fit_capture`]), with
/// the images it used, or why it failed.
type ShadingFits = Result<(Vec<super::shading::ShadingFit>, super::shading::ShadingSource), CalibError>;

/// The shading fit of a capture of point lights over a board; `None` for directional lights or
/// without a board, where the board's shading does not place a light.
fn board_shading_fits(
    cap: &Capture,
    camera: &CameraModel,
    g: &GroundPose,
    opts: &RigOptions,
) -> Option<ShadingFits> {
    let (LightKind::Point, Some(board)) = (cap.config.lights.kind, cap.config.board.as_ref()) else {
        return None;
    };
    Some(super::shading::fit_capture(cap, camera, &g.cam_from_board, board, &opts.shading))
}

/// A shading fit's covariance with the shared scale's radial sigma ([`SHADING_SCALE_SHARE`]
/// of `dist`) along `u`, the unit direction from the board centre.
fn with_shared_scale(f: &super::shading::ShadingFit, u: &Vector3<f64>, dist: f64) -> nalgebra::Matrix3<f64> {
    f.cov_board + u * u.transpose() * (SHADING_SCALE_SHARE * dist).powi(2)
}

/// Centre of the board's inner corners, board frame.
pub(super) fn board_centre_of(board: &crate::capture::config::BoardSpec) -> Vector3<f64> {
    Vector3::new(
        (board.inner_corners[0] as f64 - 1.0) * board.square / 2.0,
        (board.inner_corners[1] as f64 - 1.0) * board.square / 2.0,
        0.0,
    )
}

/// Notes how far the shading fit of each light lies from its pin fit, as a share of the
/// light's distance to the board centre (the two methods share no input but the board pose).
fn shading_cross_check(
    shading: ShadingFits,
    board: &crate::capture::config::BoardSpec,
    lights: &[LightCalibration],
    notes: &mut Vec<String>,
) -> Option<Vec<super::shading::ShadingFit>> {
    match shading {
        Ok((fits, source)) => {
            let centre = board_centre_of(board);
            let mut parts = Vec::new();
            let mut rel = Vec::new();
            for (lc, f) in lights.iter().zip(&fits) {
                let (Some(p), LightMethod::Pins) = (lc.board, lc.method) else { continue };
                let d = (f.pos_board - p).norm();
                let r = d / (p - centre).norm().max(1e-9);
                rel.push(r);
                parts.push(format!("{} {:.1} mm", lc.name, d * 1e3));
            }
            rel.sort_by(f64::total_cmp);
            if let (Some(med), Some(worst)) = (rel.get(rel.len() / 2), rel.last()) {
                note(
                    notes,
                    format!(
                        "cross-check: shading ({source:?} images) vs pins: median {:.1} %, worst {:.1} % of \
                         the light distance ({})",
                        med * 100.0,
                        worst * 100.0,
                        parts.join(", ")
                    ),
                );
            }
            Some(fits)
        }
        Err(e) => {
            note(notes, format!("cross-check: shading not possible: {e}"));
            None
        }
    }
}

/// Sigma of a pin light's position, as a share of its distance to the board centre, above
/// which [`combine_weak_pin_lights`] combines it with its shading fit. rig-chair's pin lights
/// are at 0.4-2.6 % (none combined); a light high on the camera's side, whose pin shadows lie
/// under the pins' own images, reaches 4-17 % (synthetic 512^2, seeds 1 and 6).
pub const WEAK_PIN_SHARE: f64 = 0.015;
/// Radial sigma added to a shading fit's covariance, as a share of the light's distance: the
/// scale shared by all lights moves them all toward or away from the board together, which
/// the per-light covariance does not show (distance errors measured: rig-chair median 1.0 %,
/// the rig renderer's captures 0.2-1.4 %, docs/calib.md).
const SHADING_SCALE_SHARE: f64 = 0.01;
/// Squared Mahalanobis distance between the pin and shading fits (3 degrees of freedom, 99 %)
/// above which they disagree and the pin fit is kept alone.
pub(super) const COMBINE_CHI2: f64 = 11.34;

/// Combines each weak pin light with the shading fit of the same `lightcal/` image.
///
/// The two share no input but the board pose: the pins see shadow lines and tips, the
/// shading sees the falloff of the lamp's light over the white squares. A pin fit is weak
/// when a pin's shadow was not found (a light high on the camera's side puts a short shadow
/// under its pin's own image) or its sigma exceeds [`WEAK_PIN_SHARE`] of the light's distance;
/// then, when the two agree (squared Mahalanobis distance of their difference under the sum of
/// their covariances at most [`COMBINE_CHI2`]), the light becomes their information-weighted
/// mean `C (Cp^-1 xp + Cs^-1 xs)`, `C = (Cp^-1 + Cs^-1)^-1`, with covariance `C`. Lights whose
/// pin fit is strong are left alone: shading's shared scale carries a common error of about
/// 1 % (docs/calib.md) that its per-light covariance does not show.
pub fn combine_weak_pin_lights(
    mode: CombineShading,
    lights: &mut [LightCalibration],
    fits: &[super::shading::ShadingFit],
    pins: &[crate::capture::config::PinSpec],
    cam_from_board: &Pose,
    board: &crate::capture::config::BoardSpec,
    notes: &mut Vec<String>,
) {
    if mode == CombineShading::Off {
        return;
    }
    let centre = board_centre_of(board);
    for (lc, f) in lights.iter_mut().zip(fits) {
        if lc.method != LightMethod::Pins {
            continue;
        }
        let (Some(xp), Some(cp), Light::Point { .. }) = (lc.board, lc.cov_board, lc.light) else { continue };
        let dist = (xp - centre).norm();
        let tips = lc.shadows.iter().filter(|s| s.s_tip_m.is_some()).count();
        let weak = lc.shadows.len() < pins.len() || tips < pins.len() || lc.sigma > WEAK_PIN_SHARE * dist;
        if !weak && mode != CombineShading::All {
            continue;
        }
        let Some(u) = (f.pos_board - centre).try_normalize(1e-12) else { continue };
        let cs = with_shared_scale(f, &u, dist);
        let diff = f.pos_board - xp;
        let Some(sum_inv) = (cp + cs).try_inverse() else { continue };
        let m2 = (diff.transpose() * sum_inv * diff)[(0, 0)];
        if !m2.is_finite() || m2 > COMBINE_CHI2 {
            if tips == 1 && lc.shadows.len() >= 2 {
                if let Some((x, c)) = foot_from_lines_height_from_shading(&xp, &cp, &f.pos_board, &cs) {
                    note(
                        notes,
                        format!(
                            "{}: its one pin tip disagrees with the shading fit (Mahalanobis {:.1}): \
                             foot from the {} pin lines, height from the shading; moved {:.1} mm",
                            lc.name,
                            m2.sqrt(),
                            lc.shadows.len(),
                            (x - xp).norm() * 1e3
                        ),
                    );
                    set_with_shading(lc, x, c, cam_from_board);
                    continue;
                }
            }
            note(
                notes,
                format!(
                    "{}: weak pin fit not combined with shading: they disagree (Mahalanobis {:.1})",
                    lc.name,
                    m2.sqrt()
                ),
            );
            continue;
        }
        let (Some(ip), Some(is)) = (cp.try_inverse(), cs.try_inverse()) else { continue };
        let Some(c) = (ip + is).try_inverse() else { continue };
        let x = c * (ip * xp + is * f.pos_board);
        if !x.iter().all(|v| v.is_finite()) || x.z <= 0.0 {
            continue;
        }
        note(
            notes,
            format!(
                "{}: weak pin fit (sigma {:.1} % of its distance, {} of {} pin shadows) combined with \
                 its shading fit; moved {:.1} mm",
                lc.name,
                100.0 * lc.sigma / dist.max(1e-9),
                lc.shadows.len(),
                pins.len(),
                (x - xp).norm() * 1e3
            ),
        );
        set_with_shading(lc, x, c, cam_from_board);
    }
}

/// Makes `lc` the point light at `x` (board frame) with covariance `c`, from pins and shading.
fn set_with_shading(lc: &mut LightCalibration, x: Vector3<f64>, c: Matrix3<f64>, cam_from_board: &Pose) {
    lc.board = Some(x);
    lc.cov_board = Some(c);
    lc.sigma = c.trace().max(0.0).sqrt();
    lc.light = Light::Point { position: x.into() }.transformed(cam_from_board);
    lc.with_shading = true;
}

/// A point light from the pin fit's foot and the shading fit's height: the information the
/// pin fit holds about board x y (its marginal covariance there) added to all of the shading
/// fit's. For a pin light whose height rests on one tip: nothing checks that tip (a shadow's
/// end found short or long, as over a bump that casts its own shadow), while its two or more
/// lines fix the foot and agree with each other. Measured: `umbra synth chair|knot --seed 2
/// --ground-bumps 10`, lights 005 and 000, 7.0 % and 20 % of their distance from pins alone.
fn foot_from_lines_height_from_shading(
    xp: &Vector3<f64>,
    cp: &Matrix3<f64>,
    xs: &Vector3<f64>,
    cs: &Matrix3<f64>,
) -> Option<(Vector3<f64>, Matrix3<f64>)> {
    let ixy = cp.fixed_view::<2, 2>(0, 0).into_owned().try_inverse()?;
    let mut ip = Matrix3::zeros();
    ip.fixed_view_mut::<2, 2>(0, 0).copy_from(&ixy);
    let is = cs.try_inverse()?;
    let c = (ip + is).try_inverse()?;
    let x = c * (ip * xp + is * xs);
    (x.iter().all(|v| v.is_finite()) && x.z > 0.0).then_some((x, c))
}

/// Pixel of a board point through the calibrated camera.
pub fn project_board(cal: &RigCalibration, x_board: &Vector3<f64>) -> Option<Vector2<f64>> {
    cal.camera.project(&(cal.rig.cam_from_world * Point3::from(*x_board)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calib::shading::ShadingFit;
    use crate::capture::config::{BoardSpec, PinSpec};

    fn pin_light(name: &str, board: Vector3<f64>, sigma_m: f64, shadows: usize) -> LightCalibration {
        let shadow = PinShadow {
            pin: 0,
            phi: 0.0,
            sigma_phi: 0.01,
            s_tip_m: Some(0.02),
            sigma_s_m: 0.001,
            s_end_m: 0.02,
            radius_m: 0.0015,
            darkness: 0.9,
            end_z_m: 0.0,
            end_dz_ds: 0.0,
        };
        let cov = Matrix3::identity() * (sigma_m * sigma_m / 3.0);
        LightCalibration {
            name: name.into(),
            light: Light::Point { position: board.into() },
            board: Some(board),
            sigma: cov.trace().sqrt(),
            method: LightMethod::Pins,
            residual: 1.0,
            shadows: vec![shadow; shadows],
            cov_board: Some(cov),
            with_shading: false,
        }
    }

    fn fit(pos_board: Vector3<f64>, sigma_m: f64) -> ShadingFit {
        ShadingFit {
            pos_board,
            cov_board: Matrix3::identity() * (sigma_m * sigma_m / 3.0),
            scale: 1.0,
            residual: 0.01,
            inliers: 1000,
            samples: 1000,
        }
    }

    #[test]
    fn only_weak_consistent_pin_lights_are_combined() {
        let board = BoardSpec { inner_corners: [9, 6], square: 0.02 };
        let pins: Vec<PinSpec> =
            (0..3).map(|k| PinSpec { at: [0.08 * k as f64, 0.0], height: 0.04 }).collect();
        let truth = Vector3::new(0.1, -0.2, 0.4);
        let dist = (truth - board_centre_of(&board)).norm();
        let mut lights = vec![
            // Strong: 0.5 % sigma, all three shadows: left alone.
            pin_light("strong", truth + Vector3::new(0.001, 0.0, 0.0), 0.005 * dist, 3),
            // Weak (10 % sigma), 2 cm off, with a consistent shading fit 2 mm off.
            pin_light("weak", truth + Vector3::new(0.02, 0.0, 0.0), 0.1 * dist, 3),
            // One shadow missing, far from its shading fit: kept, with a note.
            pin_light("disagree", truth, 0.005 * dist, 2),
        ];
        let fits = vec![
            fit(truth, 0.002),
            fit(truth + Vector3::new(0.002, 0.0, 0.0), 0.002),
            fit(truth + Vector3::new(0.0, 0.0, 0.1), 0.002),
        ];
        let mut notes = Vec::new();
        let pose = Pose::identity();
        combine_weak_pin_lights(CombineShading::Weak, &mut lights, &fits, &pins, &pose, &board, &mut notes);
        assert!(!lights[0].with_shading);
        assert_eq!(lights[0].board, Some(truth + Vector3::new(0.001, 0.0, 0.0)));
        assert!(lights[1].with_shading);
        let b = lights[1].board.unwrap();
        // The pins' variance is (0.1 d)^2 / 3 per axis, the shading's (2 mm)^2 / 3 plus the
        // radial scale term: the mean lies within 1 mm of the shading fit, and its sigma is
        // below both.
        assert!((b - fits[1].pos_board).norm() < 1e-3, "{b:?}");
        assert!(lights[1].sigma < 0.1 * dist && lights[1].sigma > 0.0);
        assert!(!lights[2].with_shading);
        assert_eq!(lights[2].board, Some(truth));
        assert!(notes.iter().any(|n| n.starts_with("disagree: weak pin fit not combined")), "{notes:?}");
        // One tip of three, its height 10 cm off the shading's: the foot stays the pins', the
        // height becomes the shading's.
        let mut one_tip = pin_light("one tip", truth + Vector3::new(0.0, 0.0, 0.1), 0.005 * dist, 3);
        one_tip.shadows[1].s_tip_m = None;
        one_tip.shadows[2].s_tip_m = None;
        let mut more = vec![one_tip];
        combine_weak_pin_lights(
            CombineShading::Weak,
            &mut more,
            &fits[..1],
            &pins,
            &pose,
            &board,
            &mut notes,
        );
        let b = more[0].board.unwrap();
        assert!(more[0].with_shading);
        // The pins' x y variance is (0.5 % d)^2 / 3, the shading's (2 mm)^2 / 3 plus its
        // radial term: x y within a millimetre of the truth, and z the shading's to 0.1 mm.
        assert!((b.xy() - truth.xy()).norm() < 1e-3 && (b.z - truth.z).abs() < 1e-4, "{b:?}");
        assert!(notes.iter().any(|n| n.starts_with("one tip: its one pin tip disagrees")), "{notes:?}");
        // `All` combines the strong light too.
        combine_weak_pin_lights(CombineShading::All, &mut lights, &fits, &pins, &pose, &board, &mut notes);
        assert!(lights[0].with_shading);
    }
}
