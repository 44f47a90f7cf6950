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

use nalgebra::{DMatrix, Matrix3, SMatrix, SVector, Vector2, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::capture::config::BoardSpec;
use crate::capture::image_io::ImageF32;
use crate::geom::{pose_from_rt, pose_to_rt, CameraModel, Pose};

use super::corners::{detect_chessboard, fit_homography, DetectOptions};
use super::CalibError;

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
    /// Corner detection settings.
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

// ---------------------------------------------------------------------------------------
// Projection and its derivatives

/// Lens distortion and its Jacobian with respect to the ideal point.
fn distort(d: &[f64], x: f64, y: f64) -> (Vector2<f64>, nalgebra::Matrix2<f64>) {
    let (k1, k2, p1, p2, k3) = (d[0], d[1], d[2], d[3], d[4]);
    let r2 = x * x + y * y;
    let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
    let dr = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2);
    let xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
    let yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
    let dxx = radial + 2.0 * x * x * dr + 2.0 * p1 * y + 6.0 * p2 * x;
    let dxy = 2.0 * x * y * dr + 2.0 * p1 * x + 2.0 * p2 * y;
    let dyy = radial + 2.0 * y * y * dr + 6.0 * p1 * y + 2.0 * p2 * x;
    (Vector2::new(xd, yd), nalgebra::Matrix2::new(dxx, dxy, dxy, dyy))
}

/// Projection of a normalised ideal point and `d_pixel_d_intrinsics` (2 x 9).
fn project_normalized(
    intr: &Vec9,
    x: f64,
    y: f64,
) -> (Vector2<f64>, SMatrix<f64, 2, 9>, nalgebra::Matrix2<f64>) {
    let (pd, d_pd_d_xy) = distort(&intr.as_slice()[4..9], x, y);
    let (fx, fy) = (intr[0], intr[1]);
    let uv = Vector2::new(fx * pd.x + intr[2], fy * pd.y + intr[3]);
    let r2 = x * x + y * y;
    let mut j = SMatrix::<f64, 2, 9>::zeros();
    j[(0, 0)] = pd.x;
    j[(1, 1)] = pd.y;
    j[(0, 2)] = 1.0;
    j[(1, 3)] = 1.0;
    j[(0, 4)] = fx * x * r2;
    j[(1, 4)] = fy * y * r2;
    j[(0, 5)] = fx * x * r2 * r2;
    j[(1, 5)] = fy * y * r2 * r2;
    j[(0, 6)] = fx * 2.0 * x * y;
    j[(1, 6)] = fy * (r2 + 2.0 * y * y);
    j[(0, 7)] = fx * (r2 + 2.0 * x * x);
    j[(1, 7)] = fy * 2.0 * x * y;
    j[(0, 8)] = fx * x * r2 * r2 * r2;
    j[(1, 8)] = fy * y * r2 * r2 * r2;
    let d_uv_d_xy = nalgebra::Matrix2::new(fx, 0.0, 0.0, fy) * d_pd_d_xy;
    (uv, j, d_uv_d_xy)
}

fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Right Jacobian of SO(3) at rotation vector `w`.
fn right_jacobian(w: &Vector3<f64>) -> Matrix3<f64> {
    let a2 = w.norm_squared();
    let k = skew(w);
    let (c1, c2) = if a2 < 1e-8 {
        (0.5 - a2 / 24.0, 1.0 / 6.0 - a2 / 120.0)
    } else {
        let a = a2.sqrt();
        ((1.0 - a.cos()) / a2, (a - a.sin()) / (a2 * a))
    };
    Matrix3::identity() - c1 * k + c2 * k * k
}

fn rotation(w: &Vector3<f64>) -> Matrix3<f64> {
    nalgebra::Rotation3::new(*w).into_inner()
}

/// Pixel of board point `x_board` and `d_pixel_d_intrinsics`, `d_pixel_d_pose` (pose =
/// rotation vector then translation). `None` behind the camera.
pub fn project_with_jacobians(
    intr: &Vec9,
    pose: &Vec6,
    x_board: &Vector3<f64>,
) -> Option<(Vector2<f64>, SMatrix<f64, 2, 9>, SMatrix<f64, 2, 6>)> {
    let w = Vector3::new(pose[0], pose[1], pose[2]);
    let r = rotation(&w);
    let xc = r * x_board + Vector3::new(pose[3], pose[4], pose[5]);
    if xc.z <= 1e-9 {
        return None;
    }
    let iz = 1.0 / xc.z;
    let (x, y) = (xc.x * iz, xc.y * iz);
    let (uv, j_intr, d_uv_d_xy) = project_normalized(intr, x, y);
    let d_xy_d_xc = SMatrix::<f64, 2, 3>::new(iz, 0.0, -x * iz, 0.0, iz, -y * iz);
    let d_uv_d_xc = d_uv_d_xy * d_xy_d_xc;
    let d_xc_d_w = -r * skew(x_board) * right_jacobian(&w);
    let mut j_pose = SMatrix::<f64, 2, 6>::zeros();
    j_pose.fixed_view_mut::<2, 3>(0, 0).copy_from(&(d_uv_d_xc * d_xc_d_w));
    j_pose.fixed_view_mut::<2, 3>(0, 3).copy_from(&d_uv_d_xc);
    Some((uv, j_intr, j_pose))
}

pub(crate) fn intr_vec(c: &CameraModel) -> Vec9 {
    Vec9::from_row_slice(&[c.fx, c.fy, c.cx, c.cy, c.dist[0], c.dist[1], c.dist[2], c.dist[3], c.dist[4]])
}

fn camera_from(intr: &Vec9, w: u32, h: u32) -> CameraModel {
    CameraModel {
        width: w,
        height: h,
        fx: intr[0],
        fy: intr[1],
        cx: intr[2],
        cy: intr[3],
        dist: [intr[4], intr[5], intr[6], intr[7], intr[8]],
    }
}

pub(crate) fn pose_vec(p: &Pose) -> Vec6 {
    let w = p.rotation.scaled_axis();
    let t = p.translation.vector;
    Vec6::from_row_slice(&[w.x, w.y, w.z, t.x, t.y, t.z])
}

pub(crate) fn pose_from_vec(v: &Vec6) -> Pose {
    Pose::new(Vector3::new(v[3], v[4], v[5]), Vector3::new(v[0], v[1], v[2]))
}

// ---------------------------------------------------------------------------------------
// Initialisation

fn zhang_v(h: &Matrix3<f64>, i: usize, j: usize) -> SVector<f64, 6> {
    let (hi, hj) = (h.column(i), h.column(j));
    SVector::<f64, 6>::from_row_slice(&[
        hi[0] * hj[0],
        hi[0] * hj[1] + hi[1] * hj[0],
        hi[1] * hj[1],
        hi[2] * hj[0] + hi[0] * hj[2],
        hi[2] * hj[1] + hi[1] * hj[2],
        hi[2] * hj[2],
    ])
}

/// Zhang's closed form on homographies of normalised pixels; `None` when not valid.
fn zhang_k(hs: &[Matrix3<f64>]) -> Option<Matrix3<f64>> {
    if hs.len() < 3 {
        return None;
    }
    let mut vtv = SMatrix::<f64, 6, 6>::zeros();
    for h in hs {
        let a = zhang_v(h, 0, 1);
        let b = zhang_v(h, 0, 0) - zhang_v(h, 1, 1);
        vtv += a * a.transpose() + b * b.transpose();
    }
    let eig = vtv.symmetric_eigen();
    let (imin, _) = eig.eigenvalues.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1))?;
    let b = eig.eigenvectors.column(imin);
    let (b11, b12, b22, b13, b23, b33) = (b[0], b[1], b[2], b[3], b[4], b[5]);
    let den = b11 * b22 - b12 * b12;
    if den.abs() < 1e-300 || b11.abs() < 1e-300 {
        return None;
    }
    let v0 = (b12 * b13 - b11 * b23) / den;
    let lambda = b33 - (b13 * b13 + v0 * (b12 * b13 - b11 * b23)) / b11;
    let a2 = lambda / b11;
    let be2 = lambda * b11 / den;
    if !(a2 > 0.0 && be2 > 0.0) {
        return None;
    }
    let alpha = a2.sqrt();
    let beta = be2.sqrt();
    let gamma = -b12 * alpha * alpha * beta / lambda;
    let u0 = gamma * v0 / beta - b13 * alpha * alpha / lambda;
    let k = Matrix3::new(alpha, 0.0, u0, 0.0, beta, v0, 0.0, 0.0, 1.0);
    k.iter().all(|v| v.is_finite()).then_some(k)
}

/// Focal lengths with the principal point fixed at the origin of the normalised pixels.
fn centred_focal(hs: &[Matrix3<f64>]) -> Option<(f64, f64)> {
    // Unknowns a = 1/fx^2, b = 1/fy^2 in h1^T B h2 = 0 and h1^T B h1 = h2^T B h2.
    let mut ata = nalgebra::Matrix2::zeros();
    let mut atb = Vector2::zeros();
    for h in hs {
        let rows = [
            (Vector2::new(h[(0, 0)] * h[(0, 1)], h[(1, 0)] * h[(1, 1)]), -h[(2, 0)] * h[(2, 1)]),
            (
                Vector2::new(h[(0, 0)].powi(2) - h[(0, 1)].powi(2), h[(1, 0)].powi(2) - h[(1, 1)].powi(2)),
                -(h[(2, 0)].powi(2) - h[(2, 1)].powi(2)),
            ),
        ];
        for (a, b) in rows {
            // Each row scaled to unit norm so every view counts alike.
            let n = a.norm().max(1e-300);
            ata += a * a.transpose() / (n * n);
            atb += a * b / (n * n);
        }
    }
    let s = ata.try_inverse()? * atb;
    (s.x > 0.0 && s.y > 0.0).then(|| (1.0 / s.x.sqrt(), 1.0 / s.y.sqrt()))
}

pub(crate) fn pose_from_homography(k: &Matrix3<f64>, h: &Matrix3<f64>) -> Option<Pose> {
    let m = k.try_inverse()? * h;
    let (m1, m2, m3) = (m.column(0).into_owned(), m.column(1).into_owned(), m.column(2).into_owned());
    let mut lambda = 2.0 / (m1.norm() + m2.norm());
    if (m3 * lambda).z < 0.0 {
        lambda = -lambda;
    }
    let r1 = m1 * lambda;
    let r2 = m2 * lambda;
    let r3 = r1.cross(&r2);
    let t = m3 * lambda;
    let r = [[r1.x, r2.x, r3.x], [r1.y, r2.y, r3.y], [r1.z, r2.z, r3.z]];
    Some(pose_from_rt(&r, &[t.x, t.y, t.z]))
}

/// Closed-form intrinsics (no distortion) and poses; the boolean says Zhang's full solution
/// was used rather than the centred fallback.
pub fn initial_guess(
    views: &[ViewCorners],
    width: u32,
    height: u32,
) -> Result<(CameraModel, Vec<Pose>, bool), CalibError> {
    let (w, h) = (width as f64, height as f64);
    let k0 = Matrix3::new(w, 0.0, 0.5 * (w - 1.0), 0.0, w, 0.5 * (h - 1.0), 0.0, 0.0, 1.0);
    let k0_inv = k0.try_inverse().ok_or_else(|| CalibError::Solve("bad image size".into()))?;
    let mut hs = Vec::with_capacity(views.len());
    for v in views {
        let src: Vec<Vector2<f64>> = v.board_pts.iter().map(|p| Vector2::new(p.x, p.y)).collect();
        let dst: Vec<Vector2<f64>> = v
            .pixels
            .iter()
            .map(|p| {
                let q = k0_inv * Vector3::new(p.x, p.y, 1.0);
                Vector2::new(q.x, q.y)
            })
            .collect();
        let hmat = fit_homography(&src, &dst)
            .ok_or_else(|| CalibError::Solve(format!("{}: no homography from its corners", v.file)))?;
        hs.push(hmat);
    }
    let plausible = |k: &Matrix3<f64>| {
        let (fx, fy) = (k[(0, 0)], k[(1, 1)]);
        fx > 0.05
            && fy > 0.05
            && fx < 50.0
            && (fx / fy) > 0.5
            && (fx / fy) < 2.0
            && k[(0, 2)].abs() < 0.5
            && k[(1, 2)].abs() < 0.5
    };
    let (kn, zhang) = match zhang_k(&hs) {
        Some(k) if plausible(&k) => (k, true),
        _ => {
            let (fx, fy) =
                centred_focal(&hs).filter(|(a, b)| a / b > 0.5 && a / b < 2.0).unwrap_or((1.0, 1.0));
            (Matrix3::new(fx, 0.0, 0.0, 0.0, fy, 0.0, 0.0, 0.0, 1.0), false)
        }
    };
    let k = k0 * kn;
    let cam = CameraModel::pinhole(width, height, k[(0, 0)], k[(1, 1)], k[(0, 2)], k[(1, 2)]);
    let kp = cam.k_matrix();
    let mut poses = Vec::with_capacity(views.len());
    for hmat in &hs {
        let hp = k0 * hmat;
        poses.push(pose_from_homography(&kp, &hp).ok_or_else(|| CalibError::Solve("singular K".into()))?);
    }
    Ok((cam, poses, zhang))
}

// ---------------------------------------------------------------------------------------
// Levenberg-Marquardt with the poses eliminated

/// The state and result of a bundle solve.
#[derive(Clone, Debug)]
struct Solution {
    intr: Vec9,
    poses: Vec<Vec6>,
    /// `sum |r|^2` over used corners.
    sq_sum: f64,
    n_used: usize,
    /// `S^-1` at the optimum, over all 9 intrinsics (zero rows for fixed ones).
    s_inv: Mat9,
}

struct Normal {
    u: Mat9,
    g_a: Vec9,
    v: Vec<Mat6>,
    w: Vec<Mat96>,
    g_v: Vec<Vec6>,
    sq_sum: f64,
    n_used: usize,
}

fn mask_columns(j: &mut SMatrix<f64, 2, 9>, mask: &ParamMask, aspect: f64) {
    if mask.fix_aspect && !mask.fix_all {
        // fy = aspect * fx: the fx column carries both.
        for r in 0..2 {
            j[(r, 0)] += aspect * j[(r, 1)];
        }
    }
    for k in 0..N_INTR {
        if mask.fixed(k) {
            j[(0, k)] = 0.0;
            j[(1, k)] = 0.0;
        }
    }
}

fn cost_only(views: &[ViewCorners], used: &[Vec<bool>], intr: &Vec9, poses: &[Vec6]) -> Option<f64> {
    let mut s = 0.0;
    for (vi, v) in views.iter().enumerate() {
        let r = rotation(&Vector3::new(poses[vi][0], poses[vi][1], poses[vi][2]));
        let t = Vector3::new(poses[vi][3], poses[vi][4], poses[vi][5]);
        for (k, (xb, px)) in v.board_pts.iter().zip(&v.pixels).enumerate() {
            if !used[vi][k] {
                continue;
            }
            let xc = r * xb + t;
            if xc.z <= 1e-9 {
                return None;
            }
            let (uv, _, _) = project_normalized(intr, xc.x / xc.z, xc.y / xc.z);
            s += (uv - px).norm_squared();
        }
    }
    Some(s)
}

fn build_normal(
    views: &[ViewCorners],
    used: &[Vec<bool>],
    intr: &Vec9,
    poses: &[Vec6],
    mask: &ParamMask,
    aspect: f64,
) -> Option<Normal> {
    let per_view: Vec<Option<ViewNormal>> = views
        .iter()
        .enumerate()
        .map(|(vi, v)| {
            let (mut u, mut ga, mut vv, mut w, mut gv) =
                (Mat9::zeros(), Vec9::zeros(), Mat6::zeros(), Mat96::zeros(), Vec6::zeros());
            let mut sq = 0.0;
            let mut n = 0;
            for (k, (xb, px)) in v.board_pts.iter().zip(&v.pixels).enumerate() {
                if !used[vi][k] {
                    continue;
                }
                let (uv, mut ja, jb) = project_with_jacobians(intr, &poses[vi], xb)?;
                mask_columns(&mut ja, mask, aspect);
                let r = uv - px;
                sq += r.norm_squared();
                n += 1;
                u += ja.transpose() * ja;
                ga += ja.transpose() * r;
                vv += jb.transpose() * jb;
                w += ja.transpose() * jb;
                gv += jb.transpose() * r;
            }
            Some((u, ga, vv, w, gv, sq, n))
        })
        .collect();
    let mut nrm = Normal {
        u: Mat9::zeros(),
        g_a: Vec9::zeros(),
        v: vec![],
        w: vec![],
        g_v: vec![],
        sq_sum: 0.0,
        n_used: 0,
    };
    for pv in per_view {
        let (u, ga, vv, w, gv, sq, n) = pv?;
        nrm.u += u;
        nrm.g_a += ga;
        nrm.v.push(vv);
        nrm.w.push(w);
        nrm.g_v.push(gv);
        nrm.sq_sum += sq;
        nrm.n_used += n;
    }
    for k in 0..N_INTR {
        if mask.fixed(k) {
            nrm.u.row_mut(k).fill(0.0);
            nrm.u.column_mut(k).fill(0.0);
            nrm.u[(k, k)] = 1.0;
            nrm.g_a[k] = 0.0;
            for w in &mut nrm.w {
                w.row_mut(k).fill(0.0);
            }
        }
    }
    Some(nrm)
}

/// Solves the damped system; returns the intrinsics step, pose steps and `S^-1`.
fn solve_step(n: &Normal, lambda: f64) -> Option<(Vec9, Vec<Vec6>, Mat9)> {
    let mut s = n.u;
    for k in 0..N_INTR {
        s[(k, k)] *= 1.0 + lambda;
    }
    let mut rhs = -n.g_a;
    let mut v_inv = Vec::with_capacity(n.v.len());
    for (vi, v) in n.v.iter().enumerate() {
        let mut vd = *v;
        for k in 0..6 {
            vd[(k, k)] = vd[(k, k)] * (1.0 + lambda) + 1e-12;
        }
        let vinv = vd.cholesky()?.inverse();
        let wv = n.w[vi] * vinv;
        s -= wv * n.w[vi].transpose();
        rhs += wv * n.g_v[vi];
        v_inv.push(vinv);
    }
    let s_inv = s.cholesky()?.inverse();
    let da = s_inv * rhs;
    let dv = (0..n.v.len()).map(|vi| v_inv[vi] * (-n.g_v[vi] - n.w[vi].transpose() * da)).collect();
    Some((da, dv, s_inv))
}

fn apply_step(
    intr: &Vec9,
    poses: &[Vec6],
    da: &Vec9,
    dv: &[Vec6],
    mask: &ParamMask,
    aspect: f64,
) -> (Vec9, Vec<Vec6>) {
    let mut ni = intr + da;
    if mask.fix_aspect && !mask.fix_all {
        ni[1] = aspect * ni[0];
    }
    let np = poses.iter().zip(dv).map(|(p, d)| p + d).collect();
    (ni, np)
}

fn bundle(
    views: &[ViewCorners],
    used: &[Vec<bool>],
    intr0: Vec9,
    poses0: Vec<Vec6>,
    mask: &ParamMask,
) -> Result<Solution, CalibError> {
    let aspect = intr0[1] / intr0[0];
    let mut intr = intr0;
    if mask.fix_k3 {
        intr[8] = 0.0;
    }
    if mask.fix_tangential {
        intr[6] = 0.0;
        intr[7] = 0.0;
    }
    let mut poses = poses0;
    let mut lambda = 1e-3;
    let fail = || CalibError::Solve("a board point fell behind the camera".into());
    let mut n = build_normal(views, used, &intr, &poses, mask, aspect).ok_or_else(fail)?;
    for _ in 0..LM_MAX_ITERS {
        let mut accepted = false;
        for _ in 0..12 {
            let Some((da, dv, _)) = solve_step(&n, lambda) else {
                lambda *= 10.0;
                continue;
            };
            let (ni, np) = apply_step(&intr, &poses, &da, &dv, mask, aspect);
            match cost_only(views, used, &ni, &np) {
                Some(c) if c < n.sq_sum => {
                    let rel = (n.sq_sum - c) / n.sq_sum.max(1e-300);
                    intr = ni;
                    poses = np;
                    n = build_normal(views, used, &intr, &poses, mask, aspect).ok_or_else(fail)?;
                    lambda = (lambda / 3.0).max(1e-12);
                    // Exact data (synthetic, noise-free) reaches round-off: stop there
                    // rather than creep on by relative steps.
                    accepted = rel > 1e-12 && c > 1e-18 * n.n_used.max(1) as f64;
                    break;
                }
                _ => lambda *= 4.0,
            }
        }
        if !accepted {
            break;
        }
    }
    let (_, _, s_inv) = solve_step(&n, 0.0)
        .ok_or_else(|| CalibError::Solve("singular normal matrix at the optimum".into()))?;
    let mut s_inv = s_inv;
    for k in 0..N_INTR {
        if mask.fixed(k) {
            s_inv.row_mut(k).fill(0.0);
            s_inv.column_mut(k).fill(0.0);
        }
    }
    if mask.fix_aspect && !mask.fix_all {
        // fy moves with fx: its variance is aspect^2 that of fx.
        let vfx = s_inv[(0, 0)];
        s_inv[(1, 1)] = aspect * aspect * vfx;
        s_inv[(0, 1)] = aspect * vfx;
        s_inv[(1, 0)] = aspect * vfx;
    }
    Ok(Solution { intr, poses, sq_sum: n.sq_sum, n_used: n.n_used, s_inv })
}

/// Per-corner reprojection errors (pixels) of every corner, used or not.
fn residuals(views: &[ViewCorners], intr: &Vec9, poses: &[Vec6]) -> Vec<Vec<Vector2<f64>>> {
    views
        .iter()
        .zip(poses)
        .map(|(v, p)| {
            let cam = camera_from(intr, 1, 1);
            let pose = pose_from_vec(p);
            v.board_pts
                .iter()
                .zip(&v.pixels)
                .map(|(xb, px)| {
                    let xc = pose * nalgebra::Point3::from(*xb);
                    cam.project(&xc).map(|uv| uv - px).unwrap_or(Vector2::new(1e6, 1e6))
                })
                .collect()
        })
        .collect()
}

/// Leave-one-view-out RMS of held-out residuals, pixels.
fn heldout_rms(views: &[ViewCorners], used: &[Vec<bool>], base: &Solution, mask: &ParamMask) -> Option<f64> {
    let folds: Vec<Option<(f64, usize)>> = (0..views.len())
        .into_par_iter()
        .map(|out| {
            let keep: Vec<usize> = (0..views.len()).filter(|&v| v != out).collect();
            let tv: Vec<ViewCorners> = keep.iter().map(|&v| views[v].clone()).collect();
            let tu: Vec<Vec<bool>> = keep.iter().map(|&v| used[v].clone()).collect();
            let tp: Vec<Vec6> = keep.iter().map(|&v| base.poses[v]).collect();
            let sol = bundle(&tv, &tu, base.intr, tp, mask).ok()?;
            let pose_only = ParamMask { fix_all: true, ..*mask };
            let hv = [views[out].clone()];
            let hu = [used[out].clone()];
            let hs = bundle(&hv, &hu, sol.intr, vec![base.poses[out]], &pose_only).ok()?;
            Some((hs.sq_sum, hs.n_used))
        })
        .collect();
    let (mut s, mut n) = (0.0, 0);
    for f in folds {
        let (a, b) = f?;
        s += a;
        n += b;
    }
    (n > 0).then(|| (s / n as f64).sqrt())
}

/// Pixels on a coarse grid over the image, and the subset in cells that corners cover.
fn sample_pixels(
    width: u32,
    height: u32,
    views: &[ViewCorners],
    used: &[Vec<bool>],
) -> (Vec<Vector2<f64>>, Vec<Vector2<f64>>) {
    const CELLS: usize = 16;
    let (w, h) = (width as f64, height as f64);
    let mut covered = vec![false; CELLS * CELLS];
    for (v, u) in views.iter().zip(used) {
        for (p, &ok) in v.pixels.iter().zip(u) {
            if ok {
                let i = ((p.x / w * CELLS as f64) as usize).min(CELLS - 1);
                let j = ((p.y / h * CELLS as f64) as usize).min(CELLS - 1);
                covered[j * CELLS + i] = true;
            }
        }
    }
    let (mut all, mut cov) = (Vec::new(), Vec::new());
    for j in 0..CELLS {
        for i in 0..CELLS {
            let q = Vector2::new(
                (i as f64 + 0.5) * w / CELLS as f64 - 0.5,
                (j as f64 + 0.5) * h / CELLS as f64 - 0.5,
            );
            all.push(q);
            if covered[j * CELLS + i] {
                cov.push(q);
            }
        }
    }
    (all, cov)
}

/// Distance between where two models put the ray that `a` sees at each pixel, pixels,
/// after rotating `a`'s rays by `a_to_b` (a rotation vector).
fn rotated_differences(
    a: &CameraModel,
    b: &CameraModel,
    pixels: &[Vector2<f64>],
    a_to_b: &Vector3<f64>,
) -> Vec<f64> {
    let r = rotation(a_to_b);
    pixels
        .iter()
        .map(|q| {
            a.pixel_to_normalized(q.x, q.y)
                .and_then(|n| b.project(&nalgebra::Point3::from(r * Vector3::new(n.x, n.y, 1.0))))
                .map_or(f64::INFINITY, |p| (p - q).norm())
        })
        .collect()
}

/// Distance between where two models put the ray that `a` sees at each pixel, pixels.
/// As mrcal's `projection_diff`, the rotation between the two camera frames that best
/// aligns the models over `fit_pixels` is fitted first (each calibration fixes its camera
/// frame only up to what its own views constrain). Gauss-Newton on 3 parameters with
/// central-difference derivatives, a problem of a few hundred points.
pub fn projection_differences(
    a: &CameraModel,
    b: &CameraModel,
    fit_pixels: &[Vector2<f64>],
    pixels: &[Vector2<f64>],
) -> Vec<f64> {
    let resid = |w: &Vector3<f64>| -> Vec<Vector2<f64>> {
        let r = rotation(w);
        fit_pixels
            .iter()
            .filter_map(|q| {
                let n = a.pixel_to_normalized(q.x, q.y)?;
                let p = b.project(&nalgebra::Point3::from(r * Vector3::new(n.x, n.y, 1.0)))?;
                Some(p - q)
            })
            .collect()
    };
    let mut w = Vector3::zeros();
    for _ in 0..5 {
        let r0 = resid(&w);
        let mut jtj = Matrix3::zeros();
        let mut jtr = Vector3::zeros();
        let eps = 1e-7;
        let cols: Vec<Vec<Vector2<f64>>> = (0..3)
            .map(|k| {
                let (mut wp, mut wm) = (w, w);
                wp[k] += eps;
                wm[k] -= eps;
                resid(&wp).iter().zip(resid(&wm)).map(|(p, m)| (p - m) / (2.0 * eps)).collect()
            })
            .collect();
        if cols.iter().any(|c| c.len() != r0.len()) || r0.len() < 3 {
            break;
        }
        for i in 0..r0.len() {
            let j = nalgebra::Matrix2x3::from_columns(&[cols[0][i], cols[1][i], cols[2][i]]);
            jtj += j.transpose() * j;
            jtr += j.transpose() * r0[i];
        }
        let Some(inv) = jtj.try_inverse() else { break };
        let step = -(inv * jtr);
        w += step;
        if step.norm() < 1e-12 {
            break;
        }
    }
    rotated_differences(a, b, pixels, &w)
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn projection_uncertainty(cam: &CameraModel, cov: &Mat9, q: Vector2<f64>) -> f64 {
    let Some(n) = cam.pixel_to_normalized(q.x, q.y) else { return f64::INFINITY };
    let (_, j, _) = project_normalized(&intr_vec(cam), n.x, n.y);
    let c = j * cov * j.transpose();
    c.symmetric_eigen().eigenvalues.max().max(0.0).sqrt()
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
    let t0 = std::time::Instant::now();
    let detections: Vec<Result<Option<Vec<Vector2<f64>>>, CalibError>> = images
        .par_iter()
        .map(|(_, im)| detect_chessboard(im, board, &opts.detect).map(|d| d.map(|d| d.corners_px)))
        .collect();
    let pts = board_points(board);
    let mut views = Vec::with_capacity(images.len());
    for ((name, _), det) in images.iter().zip(detections) {
        let pixels = det?.unwrap_or_default();
        let board_pts = if pixels.is_empty() { Vec::new() } else { pts.clone() };
        views.push(ViewCorners { file: name.clone(), board_pts, pixels });
    }
    let detect_s = t0.elapsed().as_secs_f64();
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

/// The whole `2 x 15` Jacobian of one projection by central differences (for tests).
pub fn numeric_jacobian(intr: &Vec9, pose: &Vec6, x_board: &Vector3<f64>, eps: f64) -> Option<DMatrix<f64>> {
    let mut j = DMatrix::zeros(2, 15);
    for k in 0..15 {
        let (mut ip, mut pp, mut im, mut pm) = (*intr, *pose, *intr, *pose);
        if k < 9 {
            ip[k] += eps;
            im[k] -= eps;
        } else {
            pp[k - 9] += eps;
            pm[k - 9] -= eps;
        }
        let a = project_with_jacobians(&ip, &pp, x_board)?.0;
        let b = project_with_jacobians(&im, &pm, x_board)?.0;
        let d = (a - b) / (2.0 * eps);
        j[(0, k)] = d.x;
        j[(1, k)] = d.y;
    }
    Some(j)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jacobians_match_finite_differences() {
        let intr = Vec9::from_row_slice(&[530.0, 531.0, 320.5, 239.0, -0.28, 0.09, 0.001, -0.0005, 0.02]);
        let pose = Vec6::from_row_slice(&[0.3, -0.5, 2.2, -0.1, 0.05, 0.5]);
        for xb in [Vector3::new(0.0, 0.0, 0.0), Vector3::new(0.1, 0.075, 0.0), Vector3::new(0.2, -0.05, 0.0)]
        {
            let (_, ja, jb) = project_with_jacobians(&intr, &pose, &xb).unwrap();
            let num = numeric_jacobian(&intr, &pose, &xb, 1e-6).unwrap();
            for r in 0..2 {
                for k in 0..15 {
                    let a = if k < 9 { ja[(r, k)] } else { jb[(r, k - 9)] };
                    let n = num[(r, k)];
                    // Central differences at eps 1e-6 are good to ~1e-7 relative here.
                    assert!((a - n).abs() <= 1e-5 * (1.0 + n.abs()), "row {r} col {k}: {a} vs {n}");
                }
            }
        }
        // Near the identity rotation the series branch of J_r is used.
        let pose0 = Vec6::from_row_slice(&[1e-6, -2e-6, 1e-6, 0.0, 0.0, 0.5]);
        let xb = Vector3::new(0.05, 0.02, 0.0);
        let (_, _, jb) = project_with_jacobians(&intr, &pose0, &xb).unwrap();
        let num = numeric_jacobian(&intr, &pose0, &xb, 1e-7).unwrap();
        for r in 0..2 {
            for k in 0..6 {
                assert!((jb[(r, k)] - num[(r, k + 9)]).abs() < 1e-4 * (1.0 + num[(r, k + 9)].abs()));
            }
        }
    }
}
