//! The whole rig calibration of a capture: camera, ground plane, lights, as one
//! [`RigCalibration`] (and the [`crate::rig::Rig`] later stages consume).
//!
//! Each stage uses what the capture gives first (`docs/capture-format.md`): `[camera]` over
//! `calib/`, `[ground] R t` over board detection, given lights over `lightcal/`; an input that
//! is present but not used is logged with `tracing::info!` and listed in `notes`.

use nalgebra::{Point3, Vector2, Vector3};
use rayon::prelude::*;

use crate::capture::config::{Frame, LightKind, LightMethod};
use crate::capture::Capture;
use crate::geom::{pose_from_rt, CameraModel, Pose};
use crate::rig::{Bound, Ground, Light, Rig};

use super::ground::{board_pose, plane_of, GroundPose};
use super::intrinsics::board_points;
use super::lights::PinShadow;
use super::rig_shading::{board_shading_fits, failed_pins_from_shading, pins_with_shading};
pub use super::rig_shading::{combine_weak_pin_lights, WEAK_PIN_SHARE};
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

/// Centre of the board's inner corners, board frame.
pub(crate) fn board_centre_of(board: &crate::capture::config::BoardSpec) -> Vector3<f64> {
    Vector3::new(
        (board.inner_corners[0] as f64 - 1.0) * board.square / 2.0,
        (board.inner_corners[1] as f64 - 1.0) * board.square / 2.0,
        0.0,
    )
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
    use nalgebra::Matrix3;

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
        // height becomes the shading's but for `sigma_z^2 COMBINE_CHI2 / 0.1 m` toward the
        // tip (`rig_shading::one_tip_with_shading`), 0.83 mm here.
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
        // radial term: x y within a millimetre of the truth, and z above the shading's by
        // under 1.5 mm.
        assert!((b.xy() - truth.xy()).norm() < 1e-3 && b.z > truth.z && b.z - truth.z < 1.5e-3, "{b:?}");
        assert!(notes.iter().any(|n| n.starts_with("one tip: its one pin tip disagrees")), "{notes:?}");
        // `All` combines the strong light too.
        combine_weak_pin_lights(CombineShading::All, &mut lights, &fits, &pins, &pose, &board, &mut notes);
        assert!(lights[0].with_shading);
    }
}
