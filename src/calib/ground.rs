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
    let x = pose_vec(&init);
    let intr = intr_vec(cam);
    let cost = residuals(cam, &x, board_pts, corners_px)
        .ok_or_else(|| CalibError::Solve("board behind the camera".into()))?;
    let normal_equations = |x: &Vec6| {
        let mut jtj = SMatrix::<f64, 6, 6>::zeros();
        let mut jtr = Vec6::zeros();
        for (p, u) in board_pts.iter().zip(corners_px) {
            let (q, _, jp) = project_with_jacobians(&intr, x, p)?;
            let r = q - u;
            jtj += jp.transpose() * jp;
            jtr += jp.transpose() * r;
        }
        Some((jtj, jtr))
    };
    let solved = super::lm::minimise(
        x,
        cost,
        LM_ITERS,
        |x| residuals(cam, x, board_pts, corners_px),
        normal_equations,
    )
    .ok_or_else(|| CalibError::Solve("board behind the camera".into()))?;
    let (x, cost, jtj) = (solved.x, solved.cost, solved.jtj);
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

/// Which board corners a partial-board fit kept.
#[derive(Clone, Debug)]
pub struct PartialBoard {
    /// The pose from the kept corners.
    pub ground: GroundPose,
    /// Board indices `(x, y)` of the kept corners (the order of `ground.corners_px`).
    pub indices: Vec<(u32, u32)>,
    /// Corners of the board, `inner_corners[0] * inner_corners[1]`.
    pub total: usize,
}

/// Smallest number of corners a partial board pose is solved from.
const PARTIAL_MIN_CORNERS: usize = 8;
/// A refined corner farther than this share of the local square size from its prediction
/// is taken for a different feature (the object's own edges, a neighbour).
const PARTIAL_MAX_SHIFT: f64 = 0.25;
/// Residual rejection: a corner whose reprojection error exceeds this many robust sigmas
/// (1.4826 MAD of the residual norms), and at least `PARTIAL_MIN_REJECT_PX`, is dropped.
const PARTIAL_REJECT_SIGMAS: f64 = 4.0;
const PARTIAL_MIN_REJECT_PX: f64 = 0.3;

/// Board corner indices `(x, y)` with their pixels.
type Labelled = Vec<((i32, i32), Vector2<f64>)>;

fn apply_h(h: &Matrix3<f64>, x: f64, y: f64) -> Option<Vector2<f64>> {
    let q = h * Vector3::new(x, y, 1.0);
    (q.z.abs() > 1e-12).then(|| Vector2::new(q.x / q.z, q.y / q.z))
}

/// Board pose from the corners that stay visible around an object.
///
/// 1. The largest grid-connected patch of saddle candidates (the detector's grid growing,
///    `corners::CornerImages::largest_patch`) gives cells `(i, j)` in its own labelling.
/// 2. Its placement on the board, one of the 4 rotations (the right-handed ones of the 8
///    signed permutations) and an offset that keeps every cell on the board, is chosen by the
///    square colours (inner square `(a, b)` black iff `a + b` even) and then by the number of
///    predicted board corners that refine to a corner of the expected polarity, minus twice
///    those predicted just off the board that do (there are none on a real board).
/// 3. The patch's pose predicts every board corner; each is refined (gradient orthogonality)
///    and kept when it converges within `PARTIAL_MAX_SHIFT` of the local square size, passes
///    the ring test and has the expected bright-sector axis. The pose is solved from the kept
///    corners ([`board_pose`]), residual outliers dropped, and the prediction repeated once.
pub fn ground_from_partial_board(
    cam: &CameraModel,
    img: &crate::capture::ImageF32,
    board: &BoardSpec,
    detect: &super::DetectOptions,
) -> Result<Option<PartialBoard>, CalibError> {
    let (n0, n1) = (board.inner_corners[0] as i32, board.inner_corners[1] as i32);
    let ci = super::corners::CornerImages::new(img, detect)?;
    let Some(patch) = ci.largest_patch(n0.max(n1) + 2) else { return Ok(None) };
    if patch.cells.len() < PARTIAL_MIN_CORNERS {
        return Ok(None);
    }
    let (wmin, wmax) = detect.window_limits;
    let half_for =
        |spacing: f64| ((detect.window_fraction * spacing).floor() as usize).clamp(wmin, wmax.max(wmin));
    // Expected bright-sector axis at board corner (x, y) under the pixel map `at`: the
    // diagonal through the white squares (inner square (x, y) is black iff x + y even).
    let expected_axis = |at: &dyn Fn(f64, f64) -> Option<Vector2<f64>>, x: f64, y: f64| -> Option<f64> {
        let p = at(x, y)?;
        let q = if (x as i64 + y as i64).rem_euclid(2) == 0 {
            at(x + 1.0, y - 1.0)?
        } else {
            at(x + 1.0, y + 1.0)?
        };
        let d = q - p;
        Some(d.y.atan2(d.x).rem_euclid(std::f64::consts::PI))
    };
    // Refines a prediction at board corner (x, y); Some(pixel) when it is a visible corner.
    let check = |at: &dyn Fn(f64, f64) -> Option<Vector2<f64>>, x: f64, y: f64| -> Option<Vector2<f64>> {
        let p = at(x, y)?;
        let spacing = [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)]
            .iter()
            .filter_map(|(dx, dy)| at(x + dx, y + dy).map(|q| (q - p).norm()))
            .fold(f64::MAX, f64::min);
        if !(spacing.is_finite() && spacing > 4.0) {
            return None;
        }
        let (q, axis) = ci.refine_checked(p, half_for(spacing))?;
        if (q - p).norm() > PARTIAL_MAX_SHIFT * spacing {
            return None;
        }
        let want = expected_axis(at, x, y)?;
        (super::corners::axis_angle_diff(axis, want) < std::f64::consts::FRAC_PI_4).then_some(q)
    };
    // 2. Placement.
    let perms: [(i32, i32, bool); 8] = [
        (1, 1, false),
        (-1, 1, false),
        (1, -1, false),
        (-1, -1, false),
        (1, 1, true),
        (-1, 1, true),
        (1, -1, true),
        (-1, -1, true),
    ];
    let mut best: Option<(i64, Labelled)> = None;
    for (si, sj, swap) in perms {
        let mapped: Vec<((i32, i32), Vector2<f64>)> = patch
            .cells
            .iter()
            .map(|&((i, j), p)| (if swap { (sj * j, si * i) } else { (si * i, sj * j) }, p))
            .collect();
        let (xmin, xmax) =
            mapped.iter().fold((i32::MAX, i32::MIN), |a, c| (a.0.min(c.0 .0), a.1.max(c.0 .0)));
        let (ymin, ymax) =
            mapped.iter().fold((i32::MAX, i32::MIN), |a, c| (a.0.min(c.0 .1), a.1.max(c.0 .1)));
        if xmax - xmin >= n0 || ymax - ymin >= n1 {
            continue;
        }
        for oy in -ymin..=(n1 - 1 - ymax) {
            for ox in -xmin..=(n0 - 1 - xmax) {
                let cells: Vec<((i32, i32), Vector2<f64>)> =
                    mapped.iter().map(|&((x, y), p)| ((x + ox, y + oy), p)).collect();
                let src: Vec<Vector2<f64>> =
                    cells.iter().map(|c| Vector2::new(c.0 .0 as f64, c.0 .1 as f64)).collect();
                let dst: Vec<Vector2<f64>> = cells.iter().map(|c| c.1).collect();
                let Some(h) = super::corners::fit_homography(&src, &dst) else { continue };
                let at = |x: f64, y: f64| apply_h(&h, x, y);
                // Right-handed with z toward the camera: cross(du/dx, du/dy) < 0.
                let c = src[0];
                let (Some(p), Some(px), Some(py)) = (at(c.x, c.y), at(c.x + 1.0, c.y), at(c.x, c.y + 1.0))
                else {
                    continue;
                };
                let (dx, dy) = (px - p, py - p);
                if dx.x * dy.y - dx.y * dy.x >= 0.0 {
                    continue;
                }
                // Colours of the inner squares whose four corners are in the patch.
                let set: std::collections::HashSet<(i32, i32)> = cells.iter().map(|c| c.0).collect();
                let mut colour = 0f32;
                for &(a, b) in &set {
                    if set.contains(&(a + 1, b)) && set.contains(&(a, b + 1)) && set.contains(&(a + 1, b + 1))
                    {
                        let Some(m) = at(a as f64 + 0.5, b as f64 + 0.5) else { continue };
                        let v = ci.level(m);
                        colour += if (a + b).rem_euclid(2) == 1 { v } else { -v };
                    }
                }
                if colour <= 0.0 {
                    continue;
                }
                let mut score = 0i64;
                for y in -1..=n1 {
                    for x in -1..=n0 {
                        let inside = x >= 0 && y >= 0 && x < n0 && y < n1;
                        if check(&at, x as f64, y as f64).is_some() {
                            score += if inside { 1 } else { -2 };
                        }
                    }
                }
                if best.as_ref().is_none_or(|b| score > b.0) {
                    best = Some((score, cells));
                }
            }
        }
    }
    let Some((_, cells)) = best else { return Ok(None) };
    // 3. Pose of the patch, then every corner predicted through it.
    let pts = |idx: &[(i32, i32)]| -> Vec<Vector3<f64>> {
        idx.iter()
            .map(|&(x, y)| Vector3::new(x as f64 * board.square, y as f64 * board.square, 0.0))
            .collect()
    };
    let idx: Vec<(i32, i32)> = cells.iter().map(|c| c.0).collect();
    let px: Vec<Vector2<f64>> = cells.iter().map(|c| c.1).collect();
    let mut pose = board_pose(cam, &pts(&idx), &px)?;
    for _round in 0..2 {
        let at = |x: f64, y: f64| {
            cam.project(
                &(pose.cam_from_board * nalgebra::Point3::new(x * board.square, y * board.square, 0.0)),
            )
        };
        let mut kept: Vec<((i32, i32), Vector2<f64>)> = Vec::new();
        for y in 0..n1 {
            for x in 0..n0 {
                if let Some(q) = check(&at, x as f64, y as f64) {
                    kept.push(((x, y), q));
                }
            }
        }
        // Residual rejection (partly hidden corners that still look like corners).
        loop {
            if kept.len() < PARTIAL_MIN_CORNERS {
                return Ok(None);
            }
            let idx: Vec<(i32, i32)> = kept.iter().map(|c| c.0).collect();
            let px: Vec<Vector2<f64>> = kept.iter().map(|c| c.1).collect();
            let g = board_pose(cam, &pts(&idx), &px)?;
            let mut norms: Vec<f64> = g.residuals_px.iter().map(|r| r.norm()).collect();
            norms.sort_by(f64::total_cmp);
            let med = norms[norms.len() / 2];
            let mut dev: Vec<f64> = norms.iter().map(|r| (r - med).abs()).collect();
            dev.sort_by(f64::total_cmp);
            let limit =
                (med + PARTIAL_REJECT_SIGMAS * 1.4826 * dev[dev.len() / 2]).max(PARTIAL_MIN_REJECT_PX);
            let worst = g
                .residuals_px
                .iter()
                .enumerate()
                .max_by(|a, b| a.1.norm().total_cmp(&b.1.norm()))
                .map(|(k, r)| (k, r.norm()));
            pose = g;
            match worst {
                Some((k, r)) if r > limit => {
                    kept.remove(k);
                }
                _ => break,
            }
        }
    }
    let indices = pose
        .board_pts
        .iter()
        .map(|p| ((p.x / board.square).round() as u32, (p.y / board.square).round() as u32))
        .collect();
    Ok(Some(PartialBoard { ground: pose, indices, total: (n0 * n1) as usize }))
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
