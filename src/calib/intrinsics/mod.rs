//! Intrinsic calibration from board views: Zhang's closed form, then Levenberg-Marquardt.
//!
//! **Model** (`geom::CameraModel`, OpenCV's five terms). A board point `X` (board frame,
//! `z = 0`) seen in view `v` projects as
//!
//! ```text
//! X_cam = R(w_v) X + t_v            R(w) = exp([w]x), w the rotation vector
//! (x, y) = (X_cam.x / X_cam.z, X_cam.y / X_cam.z)
//! (xd, yd) = distort(x, y; k1 k2 p1 p2 k3)
//! u = fx xd + cx,  v = fy yd + cy
//! ```
//!
//! **Initialisation** (Zhang 2000). Each view's homography `H = K [r1 r2 t]` gives two
//! linear constraints on `B = K^-T K^-1`: `h1^T B h2 = 0` and `h1^T B h1 = h2^T B h2`.
//! The null vector of the stacked system gives `B`, hence `K`. Pixels are first scaled by a
//! nominal `K0` (focal = image width, centre = image centre) so that the 6 x 6 system is
//! well conditioned. When Zhang's solution is not valid (too few or too similar views), the
//! principal point is fixed at the image centre and only `fx`, `fy` are solved (OpenCV's
//! fallback). Poses follow from `K^-1 H`, re-orthonormalised.
//!
//! **Refinement.** Levenberg-Marquardt on `1/2 sum |r|^2`, `r = project - observed`, over the
//! free intrinsics and every pose. The normal matrix has an arrow shape: a 9 x 9 intrinsics
//! block `U`, 6 x 6 pose blocks `V_v`, and couplings `W_v`. The pose blocks are eliminated
//! (Schur complement `S = U - sum W_v V_v^-1 W_v^T`), so one iteration costs
//! `O(points * 15^2)` instead of a dense QR of the whole `2 N x (9 + 6 V)` Jacobian (what the
//! `levenberg-marquardt` crate would do). Damping is Marquardt's (`diag *= 1 + lambda`).
//! The pose Jacobian uses the right Jacobian of SO(3):
//! `d(R(w) X)/dw = -R [X]x J_r(w)`, `J_r = I - (1 - cos a)/a^2 [w]x + (a - sin a)/a^3 [w]x^2`.
//!
//! **Uncertainty.** At the optimum, `Cov(intrinsics) = s^2 S^-1` with
//! `s^2 = sum |r|^2 / (m - n)` (m residuals, n free parameters). The projection uncertainty
//! at a pixel `q` is the worst-direction standard deviation of `J_q Cov J_q^T`, where `J_q`
//! is the derivative of the projection of the ray seen at `q` with respect to the
//! intrinsics, the camera-frame point held fixed (mrcal also propagates the uncertainty of
//! the frame itself, so its numbers are not the same quantity).
//!
//! **Outliers.** After a solve, a corner whose residual exceeds `k` times the per-coordinate
//! RMS in x or y is dropped, and the problem is solved again, until no corner is dropped.
//!
//! **Model selection.** `k3` (and more) overfits a dozen views of a benign lens. With
//! `k3 = Auto` the views are left out one at a time: the other views fix the intrinsics, the
//! left-out view's pose alone is fitted to its corners, and the RMS of those held-out
//! residuals is compared with and without `k3`. `k3` is freed only if it lowers the held-out
//! error by more than [`K3_MIN_GAIN`].
//!
//! **Cross-validation** (as mrcal): the views are split in two interleaved halves, each half
//! calibrated alone, and the two models compared: a pixel is unprojected by one and
//! projected by the other, over the cells of the image that corners cover and over the whole
//! image (no compensating rotation is fitted).

//!
//! Files: [`model`] (projection and its Jacobians), [`zhang`] (the closed-form start),
//! [`bundle`] (Levenberg-Marquardt with the Schur complement), [`uncertainty`] (covariance
//! and cross-validation); this module holds the records and the outer loop
//! ([`calibrate_from_corners`]: outliers, model selection, cross-validation).

mod bundle;
mod model;
mod uncertainty;
mod zhang;

use nalgebra::{DMatrix, Matrix3, SMatrix, SVector, Vector2, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::capture::config::BoardSpec;
use crate::capture::image_io::ImageF32;
use crate::geom::{pose_from_rt, pose_to_rt, CameraModel, Pose};

use super::corners::{fit_homography, DetectOptions, Detector};
use super::CalibError;
use bundle::{bundle, heldout_rms, residuals};
use model::{camera_from, project_normalized, rotation};
pub(crate) use model::{intr_vec, pose_from_vec, pose_vec};
pub use model::{numeric_jacobian, project_with_jacobians};
pub use uncertainty::projection_differences;
use uncertainty::{median, projection_uncertainty, sample_pixels};
pub use zhang::initial_guess;
pub(crate) use zhang::pose_from_homography;

/// Number of intrinsic parameters: fx fy cx cy k1 k2 p1 p2 k3.
pub const N_INTR: usize = 9;
/// Held-out RMS must drop by this fraction for `k3` to be kept free.
pub const K3_MIN_GAIN: f64 = 0.01;
/// Views whose board normal is within this angle of the optical axis are fronto-parallel.
const FRONTO_PARALLEL_DEG: f64 = 10.0;
const LM_MAX_ITERS: usize = 200;
/// Residuals below this (pixels, per coordinate) are never outliers: on clean renders the
/// per-coordinate sigma is ~0.025 px and k sigma alone would drop a fifth of the corners.
pub const MIN_OUTLIER_PX: f64 = 0.1;

type Mat9 = SMatrix<f64, 9, 9>;
type Mat6 = SMatrix<f64, 6, 6>;
type Mat96 = SMatrix<f64, 9, 6>;
pub(crate) type Vec9 = SVector<f64, 9>;
pub(crate) type Vec6 = SVector<f64, 6>;
/// One view's share of the normal equations: U, g_a, V, W, g_v, sum of squares, count.
type ViewNormal = (Mat9, Vec9, Mat6, Mat96, Vec6, f64, usize);

/// Whether `k3` is solved for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum K3Mode {
    /// `k3 = 0`.
    Fixed,
    /// `k3` free.
    Free,
    /// Chosen by held-out error.
    Auto,
}

/// Settings of [`calibrate`].
#[derive(Clone, Debug)]
pub struct CalibOptions {
    /// Which detector finds the corners.
    pub detector: Detector,
    /// Settings of the built-in corner detector.
    pub detect: DetectOptions,
    /// `k3` fixed, free, or chosen by held-out error.
    pub k3: K3Mode,
    /// `p1 = p2 = 0`.
    pub fix_tangential: bool,
    /// `fx = fy`.
    pub fix_aspect: bool,
    /// Outlier threshold in per-coordinate sigmas; `None` keeps every corner.
    pub outlier_k: Option<f64>,
    /// Run the two-halves cross-validation.
    pub cross_validate: bool,
}

impl Default for CalibOptions {
    fn default() -> Self {
        Self {
            detector: Detector::default(),
            detect: DetectOptions::default(),
            k3: K3Mode::Auto,
            fix_tangential: false,
            fix_aspect: false,
            outlier_k: Some(3.0),
            cross_validate: true,
        }
    }
}

/// Which intrinsics are free.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ParamMask {
    /// `k3` fixed (at its initial value, 0).
    pub fix_k3: bool,
    /// `p1`, `p2` fixed.
    pub fix_tangential: bool,
    /// `fy / fx` fixed at its initial ratio.
    pub fix_aspect: bool,
    /// Every intrinsic fixed (pose-only fits).
    pub fix_all: bool,
}

impl ParamMask {
    fn fixed(&self, k: usize) -> bool {
        self.fix_all
            || (k == 1 && self.fix_aspect)
            || ((k == 6 || k == 7) && self.fix_tangential)
            || (k == 8 && self.fix_k3)
    }

    fn n_free(&self) -> usize {
        (0..N_INTR).filter(|&k| !self.fixed(k)).count()
    }
}

/// Corners of one view: board points and their observed pixels.
#[derive(Clone, Debug)]
pub struct ViewCorners {
    /// File name (for reports).
    pub file: String,
    /// Board-frame points, metres (`z = 0`).
    pub board_pts: Vec<Vector3<f64>>,
    /// Observed pixels, same order.
    pub pixels: Vec<Vector2<f64>>,
}

/// Per-parameter standard deviations (pixels for fx fy cx cy; unitless for distortion).
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct Stddev {
    /// fx.
    pub fx: f64,
    /// fy.
    pub fy: f64,
    /// cx.
    pub cx: f64,
    /// cy.
    pub cy: f64,
    /// k1 k2 p1 p2 k3.
    pub dist: [f64; 5],
}

/// A view's board pose, board to camera.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct ViewPose {
    /// Rotation, row-major.
    #[serde(rename = "R")]
    pub r: [[f64; 3]; 3],
    /// Translation, metres.
    pub t: [f64; 3],
}

/// What happened to one image.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct ViewReport {
    /// File name.
    pub file: String,
    /// Board found.
    pub detected: bool,
    /// Corners used in the final solve.
    pub used: usize,
    /// RMS reprojection error over the used corners, pixels.
    pub rms_px: f64,
    /// Angle between the board normal and the optical axis, degrees.
    pub tilt_deg: f64,
    /// Board pose (absent when not detected).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose: Option<ViewPose>,
    /// Each detected corner's reprojection residual at the final solve (projected minus
    /// detected, pixels, in the view's corner order: board order `j * n0 + i`), outliers
    /// included; rounded to [`RESIDUAL_STEP_PX`] and written on one line, so a view costs
    /// about 13 bytes a corner in `calibration.json`. Empty when not detected.
    #[serde(default, skip_serializing_if = "Vec::is_empty", serialize_with = "one_line")]
    pub residuals_px: Vec<[f64; 2]>,
}

/// The step the stored residuals are rounded to, pixels: they are kept for drawing (arrows
/// magnified to a few pixels), where 0.001 px is under 5 % of the 0.03 px RMS of a synthetic
/// capture such as fixtures/chair.
pub const RESIDUAL_STEP_PX: f64 = 1e-3;

/// `residual` rounded to [`RESIDUAL_STEP_PX`]: a whole number of steps divided by their count
/// per pixel, so that it prints as a short decimal (`0.013`, not `0.013000000000000001`).
fn stored_residual(residual: &Vector2<f64>) -> [f64; 2] {
    let per_px = RESIDUAL_STEP_PX.recip().round();
    [residual.x, residual.y].map(|v| (v * per_px).round() / per_px)
}

/// Serialises `v` as compact JSON, kept on one line inside a pretty-printed document.
fn one_line<T: Serialize, S: serde::Serializer>(v: &T, s: S) -> Result<S::Ok, S::Error> {
    let text = serde_json::to_string(v).map_err(serde::ser::Error::custom)?;
    serde_json::value::RawValue::from_string(text).map_err(serde::ser::Error::custom)?.serialize(s)
}

/// A rejected corner.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Outlier {
    /// File name of the view.
    pub file: String,
    /// Corner index in board order (`j * n0 + i`).
    pub corner: usize,
    /// Reprojection error at rejection, pixels.
    pub error_px: f64,
}

/// The distortion model chosen and why.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct ModelChoice {
    /// `k3` solved for.
    pub k3_free: bool,
    /// `p1 p2` fixed at 0.
    pub tangential_fixed: bool,
    /// `fx = fy`.
    pub aspect_fixed: bool,
    /// Held-out RMS (leave one view out) with `k3 = 0`, pixels.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub heldout_rms_k3_fixed: Option<f64>,
    /// Held-out RMS with `k3` free, pixels.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub heldout_rms_k3_free: Option<f64>,
    /// One line on how the choice was made.
    pub reason: String,
}

/// Difference between the models of two halves of the views.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct CrossValidation {
    /// Files of the first half.
    pub half_a: Vec<String>,
    /// Files of the second half.
    pub half_b: Vec<String>,
    /// Median over the image cells that corners cover, pixels.
    pub median_px: f64,
    /// Worst over those cells, pixels.
    pub worst_px: f64,
    /// Median over the whole image, pixels.
    pub median_full_image_px: f64,
    /// Worst over the whole image, pixels.
    pub worst_full_image_px: f64,
}

/// Projection uncertainty (worst-direction standard deviation), pixels.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct ProjectionUncertainty {
    /// At the image centre.
    pub center_px: f64,
    /// At the four image corners: top-left, top-right, bottom-left, bottom-right.
    pub corners_px: [f64; 4],
}

/// Everything a calibration produces.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct IntrinsicsReport {
    /// The calibrated camera.
    pub camera: CameraModel,
    /// OpenCV's RMS: sqrt of the mean squared 2D error over all used corners, pixels.
    pub rms_px: f64,
    /// Standard deviation of each parameter.
    pub stddev: Stddev,
    /// One entry per input image, in input order.
    pub views: Vec<ViewReport>,
    /// Rejected corners.
    pub outliers: Vec<Outlier>,
    /// Distortion model.
    pub model: ModelChoice,
    /// Two-halves cross-validation.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cross_validation: Option<CrossValidation>,
    /// Projection uncertainty.
    pub projection_uncertainty: ProjectionUncertainty,
    /// Problems with the data (unobservable setups, poor coverage).
    pub warnings: Vec<String>,
    /// Wall time of corner detection, seconds (0 when corners were given).
    pub detect_s: f64,
    /// Wall time of the solves (including model selection and cross-validation), seconds.
    pub solve_s: f64,
}

/// Calibrates from corners already found (one entry per view); `width`, `height` in pixels.
pub fn calibrate_from_corners(
    views: &[ViewCorners],
    width: u32,
    height: u32,
    opts: &CalibOptions,
) -> Result<IntrinsicsReport, CalibError> {
    let t0 = std::time::Instant::now();
    let mut warnings = Vec::new();
    let usable: Vec<ViewCorners> = views
        .iter()
        .filter(|v| v.pixels.len() >= 4 && v.pixels.len() == v.board_pts.len())
        .cloned()
        .collect();
    if usable.len() < 2 {
        return Err(CalibError::Underdetermined(format!(
            "{} usable views: at least 2 are needed (3 or more to be trusted)",
            usable.len()
        )));
    }
    if usable.len() < 3 {
        warnings.push(format!(
            "only {} usable views: the principal point and focal length are not both observable",
            usable.len()
        ));
    }
    let (cam0, poses0, zhang) = initial_guess(&usable, width, height)?;
    if !zhang {
        warnings.push("Zhang's closed form failed (views too similar?); the principal point was started at the image centre".into());
    }
    let mut used: Vec<Vec<bool>> = usable.iter().map(|v| vec![true; v.pixels.len()]).collect();
    let base_mask = ParamMask {
        fix_k3: false,
        fix_tangential: opts.fix_tangential,
        fix_aspect: opts.fix_aspect,
        fix_all: false,
    };
    let first_mask = ParamMask { fix_k3: opts.k3 == K3Mode::Fixed, ..base_mask };
    // A pinhole pass first: the full model started from zero distortion with poorly
    // initialised poses can wander into a wrong basin on strongly distorted lenses.
    let pin_mask = ParamMask { fix_k3: true, ..first_mask };
    let pin = bundle(&usable, &used, intr_vec(&cam0), poses0.iter().map(pose_vec).collect(), &pin_mask)?;
    let mut sol = bundle(&usable, &used, pin.intr, pin.poses.clone(), &first_mask)?;
    let mut outliers = Vec::new();
    if let Some(k) = opts.outlier_k {
        for _round in 0..10 {
            let res = residuals(&usable, &sol.intr, &sol.poses);
            let sigma = (sol.sq_sum / (2.0 * sol.n_used.max(1) as f64)).sqrt();
            let limit = (k * sigma).max(MIN_OUTLIER_PX);
            let mut new = 0;
            for (vi, rv) in res.iter().enumerate() {
                for (ci, r) in rv.iter().enumerate() {
                    if used[vi][ci] && (r.x.abs() > limit || r.y.abs() > limit) {
                        used[vi][ci] = false;
                        outliers.push(Outlier {
                            file: usable[vi].file.clone(),
                            corner: ci,
                            error_px: r.norm(),
                        });
                        new += 1;
                    }
                }
            }
            if new == 0 {
                break;
            }
            sol = bundle(&usable, &used, sol.intr, sol.poses.clone(), &first_mask)?;
        }
    }
    let mut model = ModelChoice {
        k3_free: !first_mask.fix_k3,
        tangential_fixed: opts.fix_tangential,
        aspect_fixed: opts.fix_aspect,
        heldout_rms_k3_fixed: None,
        heldout_rms_k3_free: None,
        reason: String::new(),
    };
    match opts.k3 {
        K3Mode::Fixed => model.reason = "k3 fixed at 0 by request".into(),
        K3Mode::Free => model.reason = "k3 free by request".into(),
        K3Mode::Auto if usable.len() < 4 => {
            model.k3_free = false;
            model.reason = "k3 fixed at 0: too few views to judge it by held-out error".into();
        }
        K3Mode::Auto => {
            let fixed_mask = ParamMask { fix_k3: true, ..base_mask };
            let mut fixed_start = sol.clone();
            fixed_start.intr[8] = 0.0;
            let fixed_sol = bundle(&usable, &used, fixed_start.intr, fixed_start.poses.clone(), &fixed_mask)?;
            let h_fixed = heldout_rms(&usable, &used, &fixed_sol, &fixed_mask);
            let h_free = heldout_rms(&usable, &used, &sol, &base_mask);
            model.heldout_rms_k3_fixed = h_fixed;
            model.heldout_rms_k3_free = h_free;
            match (h_fixed, h_free) {
                (Some(a), Some(b)) if b < a * (1.0 - K3_MIN_GAIN) => {
                    model.k3_free = true;
                    model.reason = format!("k3 free: held-out RMS {b:.4} px against {a:.4} px with k3 = 0");
                }
                (Some(a), Some(b)) => {
                    model.k3_free = false;
                    model.reason = format!("k3 fixed at 0: freeing it changes the held-out RMS from {a:.4} to {b:.4} px, less than {:.0} % better", K3_MIN_GAIN * 100.0);
                    sol = fixed_sol;
                }
                _ => {
                    model.k3_free = false;
                    model.reason = "k3 fixed at 0: held-out fits failed".into();
                    sol = fixed_sol;
                }
            }
        }
    }
    let final_mask = ParamMask { fix_k3: !model.k3_free, ..base_mask };
    let cam = camera_from(&sol.intr, width, height);
    let n_free = final_mask.n_free() + 6 * usable.len();
    let m = 2 * sol.n_used;
    let s2 = if m > n_free { sol.sq_sum / (m - n_free) as f64 } else { f64::NAN };
    if m <= n_free {
        warnings.push("as many unknowns as measurements: no uncertainty estimate".into());
    }
    let cov = sol.s_inv * s2;
    let sd = |k: usize| cov[(k, k)].max(0.0).sqrt();
    let stddev =
        Stddev { fx: sd(0), fy: sd(1), cx: sd(2), cy: sd(3), dist: [sd(4), sd(5), sd(6), sd(7), sd(8)] };
    let (w, h) = (width as f64 - 1.0, height as f64 - 1.0);
    let projection_uncertainty = ProjectionUncertainty {
        center_px: projection_uncertainty(&cam, &cov, Vector2::new(0.5 * w, 0.5 * h)),
        corners_px: [
            projection_uncertainty(&cam, &cov, Vector2::new(0.0, 0.0)),
            projection_uncertainty(&cam, &cov, Vector2::new(w, 0.0)),
            projection_uncertainty(&cam, &cov, Vector2::new(0.0, h)),
            projection_uncertainty(&cam, &cov, Vector2::new(w, h)),
        ],
    };
    let res = residuals(&usable, &sol.intr, &sol.poses);
    let mut reports = Vec::with_capacity(views.len());
    let mut ui = 0;
    let mut max_tilt: f64 = 0.0;
    for v in views {
        if ui < usable.len() && usable[ui].file == v.file && usable[ui].pixels.len() == v.pixels.len() {
            let (s, n) = res[ui]
                .iter()
                .zip(&used[ui])
                .filter(|(_, &u)| u)
                .fold((0.0, 0), |(s, n), (r, _)| (s + r.norm_squared(), n + 1));
            let pose = pose_from_vec(&sol.poses[ui]);
            let normal_cam = pose.rotation * Vector3::z();
            let tilt = normal_cam.z.abs().clamp(0.0, 1.0).acos().to_degrees();
            max_tilt = max_tilt.max(tilt);
            let (r, t) = pose_to_rt(&pose);
            reports.push(ViewReport {
                file: v.file.clone(),
                detected: true,
                used: n,
                rms_px: if n > 0 { (s / n as f64).sqrt() } else { f64::NAN },
                tilt_deg: tilt,
                pose: Some(ViewPose { r, t }),
                residuals_px: res[ui].iter().map(stored_residual).collect(),
            });
            ui += 1;
        } else {
            reports.push(ViewReport {
                file: v.file.clone(),
                detected: false,
                used: 0,
                rms_px: f64::NAN,
                tilt_deg: f64::NAN,
                pose: None,
                residuals_px: Vec::new(),
            });
        }
    }
    if max_tilt < FRONTO_PARALLEL_DEG {
        warnings.push(format!(
            "every view is within {max_tilt:.1} deg of fronto-parallel: the focal length is poorly determined (tilt the board 20-50 deg)"
        ));
    }
    if stddev.fx > 0.01 * cam.fx {
        warnings.push(format!(
            "fx is uncertain: sigma {:.2} px ({:.1} %)",
            stddev.fx,
            100.0 * stddev.fx / cam.fx
        ));
    }
    let (all_px, cov_px) = sample_pixels(width, height, &usable, &used);
    if (cov_px.len() as f64) < 0.3 * all_px.len() as f64 {
        warnings.push(format!(
            "the corners cover {:.0} % of the image: the distortion is extrapolated elsewhere",
            100.0 * cov_px.len() as f64 / all_px.len() as f64
        ));
    }
    let cross_validation = if opts.cross_validate && usable.len() >= 6 {
        let halves: [Vec<usize>; 2] =
            [(0..usable.len()).step_by(2).collect(), (1..usable.len()).step_by(2).collect()];
        let sols: Vec<Option<CameraModel>> = halves
            .par_iter()
            .map(|idx| {
                let hv: Vec<ViewCorners> = idx.iter().map(|&i| usable[i].clone()).collect();
                let hu: Vec<Vec<bool>> = idx.iter().map(|&i| used[i].clone()).collect();
                let hp: Vec<Vec6> = idx.iter().map(|&i| sol.poses[i]).collect();
                bundle(&hv, &hu, sol.intr, hp, &final_mask).ok().map(|s| camera_from(&s.intr, width, height))
            })
            .collect();
        match (&sols[0], &sols[1]) {
            (Some(a), Some(b)) => {
                let mut dc = projection_differences(a, b, &cov_px, &cov_px);
                let mut da = projection_differences(a, b, &cov_px, &all_px);
                let worst = dc.iter().cloned().fold(0.0, f64::max);
                let worst_all = da.iter().cloned().fold(0.0, f64::max);
                Some(CrossValidation {
                    half_a: halves[0].iter().map(|&i| usable[i].file.clone()).collect(),
                    half_b: halves[1].iter().map(|&i| usable[i].file.clone()).collect(),
                    median_px: median(&mut dc),
                    worst_px: worst,
                    median_full_image_px: median(&mut da),
                    worst_full_image_px: worst_all,
                })
            }
            _ => {
                warnings.push("cross-validation: a half did not solve".into());
                None
            }
        }
    } else {
        None
    };
    let rms_px = (sol.sq_sum / sol.n_used.max(1) as f64).sqrt();
    Ok(IntrinsicsReport {
        camera: cam,
        rms_px,
        stddev,
        views: reports,
        outliers,
        model,
        cross_validation,
        projection_uncertainty,
        warnings,
        detect_s: 0.0,
        solve_s: t0.elapsed().as_secs_f64(),
    })
}

/// Detects the board in every image (in parallel) and calibrates. Images where no board is
/// found are reported in `views` with `detected = false`.
pub fn calibrate(
    images: &[(String, ImageF32)],
    board: &BoardSpec,
    opts: &CalibOptions,
) -> Result<IntrinsicsReport, CalibError> {
    let first = images.first().ok_or_else(|| CalibError::Underdetermined("no images".into()))?;
    let (width, height) = (first.1.width, first.1.height);
    if let Some((name, _)) = images.iter().find(|(_, im)| im.width != width || im.height != height) {
        return Err(CalibError::BadImage(format!(
            "{name}: size differs from {}'s {width} x {height}",
            first.0
        )));
    }
    let (views, detect_s) = crate::calib::views::detect_views(images, board, opts.detector, &opts.detect)?;
    let mut report = calibrate_from_corners(&views, width, height, opts)?;
    report.detect_s = detect_s;
    Ok(report)
}

/// Board-frame points of every inner corner in board order (`j * n0 + i`), metres.
pub fn board_points(board: &BoardSpec) -> Vec<Vector3<f64>> {
    let (n0, n1) = (board.inner_corners[0] as usize, board.inner_corners[1] as usize);
    (0..n1)
        .flat_map(|j| {
            (0..n0).map(move |i| Vector3::new(i as f64 * board.square, j as f64 * board.square, 0.0))
        })
        .collect()
}
