//! Ground plane: the board's pose in the fixed view, and the plane it defines.
//!
//! Known intrinsics, detected corners `u_i` of board points `X_i` (z = 0). The pose starts
//! from the homography `H ~ [r1 r2 t]` between board `(x, y)` and undistorted normalised
//! pixels (Zhang's decomposition, `intrinsics::pose_from_homography` with `K = I`), then
//! Levenberg-Marquardt minimises `sum_i |pi(R X_i + t) - u_i|^2` over the rotation vector and
//! `t` (Jacobians from `intrinsics::project_with_jacobians`, which are finite-difference tested
//! there).
//!
//! Uncertainty: `Cov(pose) = s^2 (J^T J)^-1` with `s^2 = SSR / (2N - 6)`. The plane in the
//! camera frame is `n = R e_z`, `d = -n . t` (so `n . X + d = 0`); its covariance is
//! propagated through the numerical Jacobian of `(n, d)` with respect to the pose. The normal
//! angle sigma is `sqrt(trace Cov(n))` (the RMS angle, both tangent directions together).

use nalgebra::{Matrix3, SMatrix, Vector2, Vector3};

use crate::capture::config::BoardSpec;
use crate::geom::{CameraModel, Pose};

use super::intrinsics::{
    board_points, intr_vec, pose_from_homography, pose_from_vec, pose_vec, project_with_jacobians, Vec6,
};
use super::CalibError;

const LM_ITERS: usize = 50;
/// Step in the pose parameters for the numerical plane Jacobian (rad, m).
const PLANE_FD_STEP: f64 = 1e-7;

/// The board pose and plane in the fixed view.
#[derive(Clone, Debug)]
pub struct GroundPose {
    /// Board to camera.
    pub cam_from_board: Pose,
    /// Unit plane normal (board +z), camera frame.
    pub normal_cam: Vector3<f64>,
    /// Plane offset: `n . X + d = 0`, metres.
    pub d_m: f64,
    /// RMS normal angle uncertainty, degrees.
    pub sigma_normal_deg: f64,
    /// Offset uncertainty, metres.
    pub sigma_offset_m: f64,
    /// RMS reprojection error, pixels.
    pub rms_px: f64,
    /// Detected corners used, pixels.
    pub corners_px: Vec<Vector2<f64>>,
    /// Their board points.
    pub board_pts: Vec<Vector3<f64>>,
    /// Reprojection residual (detected minus projected) per corner, pixels.
    pub residuals_px: Vec<Vector2<f64>>,
    /// Pose covariance (rotation vector, translation).
    pub pose_cov: SMatrix<f64, 6, 6>,
}

/// Plane `(n, d)` in the camera frame of a board pose.
pub fn plane_of(cam_from_board: &Pose) -> (Vector3<f64>, f64) {
    let n = cam_from_board.rotation * Vector3::z();
    (n, -n.dot(&cam_from_board.translation.vector))
}

fn residuals(cam: &CameraModel, pose: &Vec6, pts: &[Vector3<f64>], px: &[Vector2<f64>]) -> Option<f64> {
    let intr = intr_vec(cam);
    let mut ssr = 0.0;
    for (x, u) in pts.iter().zip(px) {
        let (p, _, _) = project_with_jacobians(&intr, pose, x)?;
        ssr += (p - u).norm_squared();
    }
    Some(ssr)
}

/// Board pose from corners of known board points, refined with LM.
pub fn board_pose(
    cam: &CameraModel,
    board_pts: &[Vector3<f64>],
    corners_px: &[Vector2<f64>],
) -> Result<GroundPose, CalibError> {
    if board_pts.len() != corners_px.len() || board_pts.len() < 6 {
        return Err(CalibError::Underdetermined(format!(
            "board pose needs at least 6 corners, got {}",
            corners_px.len().min(board_pts.len())
        )));
    }
    let src: Vec<Vector2<f64>> = board_pts.iter().map(|p| Vector2::new(p.x, p.y)).collect();
    let mut dst = Vec::with_capacity(corners_px.len());
    for u in corners_px {
        dst.push(cam.pixel_to_normalized(u.x, u.y).ok_or_else(|| {
            CalibError::Solve(format!("corner ({:.1}, {:.1}) cannot be undistorted", u.x, u.y))
        })?);
    }
    let h = super::corners::fit_homography(&src, &dst)
        .ok_or_else(|| CalibError::Solve("board homography is degenerate".into()))?;
    let init = pose_from_homography(&Matrix3::identity(), &h)
        .ok_or_else(|| CalibError::Solve("board homography has no pose".into()))?;
    // Zhang's rotation is not exactly orthonormal; re-orthonormalise through the quaternion.
    let mut x = pose_vec(&init);
    let intr = intr_vec(cam);
    let mut lambda = 1e-3;
    let mut cost = residuals(cam, &x, board_pts, corners_px)
        .ok_or_else(|| CalibError::Solve("board behind the camera".into()))?;
    let mut jtj = SMatrix::<f64, 6, 6>::zeros();
    for _ in 0..LM_ITERS {
        jtj = SMatrix::<f64, 6, 6>::zeros();
        let mut jtr = Vec6::zeros();
        for (p, u) in board_pts.iter().zip(corners_px) {
            let (q, _, jp) = project_with_jacobians(&intr, &x, p)
                .ok_or_else(|| CalibError::Solve("board behind the camera".into()))?;
            let r = q - u;
            jtj += jp.transpose() * jp;
            jtr += jp.transpose() * r;
        }
        let mut improved = false;
        for _ in 0..10 {
            let mut a = jtj;
            for k in 0..6 {
                a[(k, k)] *= 1.0 + lambda;
            }
            let Some(step) = a.cholesky().map(|c| c.solve(&(-jtr))) else {
                lambda *= 10.0;
                continue;
            };
            let xn = x + step;
            match residuals(cam, &xn, board_pts, corners_px) {
                Some(c) if c <= cost => {
                    let done = cost - c < 1e-12 * cost.max(1e-30) || step.norm() < 1e-12;
                    x = xn;
                    cost = c;
                    lambda = (lambda * 0.3).max(1e-9);
                    improved = !done;
                    break;
                }
                _ => lambda *= 10.0,
            }
        }
        if !improved {
            break;
        }
    }
    let n = board_pts.len();
    let s2 = cost / ((2 * n) as f64 - 6.0).max(1.0);
    let pose_cov = jtj
        .try_inverse()
        .ok_or_else(|| CalibError::Solve("board pose is not determined (singular normal matrix)".into()))?
        * s2;
    let pose = pose_from_vec(&x);
    let (normal_cam, d_m) = plane_of(&pose);
    // d(n, d)/d(pose) by central differences.
    let mut jp = SMatrix::<f64, 4, 6>::zeros();
    for k in 0..6 {
        let (mut a, mut b) = (x, x);
        a[k] += PLANE_FD_STEP;
        b[k] -= PLANE_FD_STEP;
        let (na, da) = plane_of(&pose_from_vec(&a));
        let (nb, db) = plane_of(&pose_from_vec(&b));
        for r in 0..3 {
            jp[(r, k)] = (na[r] - nb[r]) / (2.0 * PLANE_FD_STEP);
        }
        jp[(3, k)] = (da - db) / (2.0 * PLANE_FD_STEP);
    }
    let plane_cov = jp * pose_cov * jp.transpose();
    let sigma_normal_deg =
        (plane_cov[(0, 0)] + plane_cov[(1, 1)] + plane_cov[(2, 2)]).max(0.0).sqrt().to_degrees();
    let sigma_offset_m = plane_cov[(3, 3)].max(0.0).sqrt();
    let residuals_px: Vec<Vector2<f64>> = board_pts
        .iter()
        .zip(corners_px)
        .map(|(p, u)| u - cam.project(&(pose * nalgebra::Point3::from(*p))).unwrap_or(*u))
        .collect();
    Ok(GroundPose {
        cam_from_board: pose,
        normal_cam,
        d_m,
        sigma_normal_deg,
        sigma_offset_m,
        rms_px: (cost / n as f64).sqrt(),
        corners_px: corners_px.to_vec(),
        board_pts: board_pts.to_vec(),
        residuals_px,
        pose_cov,
    })
}

/// Detects the full board in `img` and solves its pose; `Ok(None)` when no board is found.
pub fn ground_from_image(
    cam: &CameraModel,
    img: &crate::capture::ImageF32,
    board: &BoardSpec,
    detect: &super::DetectOptions,
) -> Result<Option<GroundPose>, CalibError> {
    let Some(det) = super::detect_chessboard(img, board, detect)? else { return Ok(None) };
    board_pose(cam, &board_points(board), &det.corners_px).map(Some)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::pose_from_rt;

    #[test]
    fn recovers_pose_from_exact_corners() {
        let cam = CameraModel::pinhole(512, 512, 700.0, 700.0, 256.0, 250.0);
        let pose = pose_from_rt(&[[1.0, 0.0, 0.0], [0.0, -0.8, -0.6], [0.0, 0.6, -0.8]], &[-0.08, 0.05, 0.4]);
        let board = BoardSpec { inner_corners: [9, 6], square: 0.02 };
        let pts = board_points(&board);
        let px: Vec<_> =
            pts.iter().map(|p| cam.project(&(pose * nalgebra::Point3::from(*p))).unwrap()).collect();
        let g = board_pose(&cam, &pts, &px).unwrap();
        assert!((g.cam_from_board.translation.vector - pose.translation.vector).norm() < 1e-9);
        assert!(g.cam_from_board.rotation.angle_to(&pose.rotation) < 1e-9);
        assert!(g.rms_px < 1e-6);
    }
}
