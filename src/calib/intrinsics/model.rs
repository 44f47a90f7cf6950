//! The projection model with its derivatives: OpenCV's five-term distortion, the rotation
//! vector's exponential and right Jacobian, and the packing of intrinsics and poses into the
//! solver's vectors. [`project_with_jacobians`] is checked against [`numeric_jacobian`].

use super::*;

/// Lens distortion and its Jacobian with respect to the ideal point.
pub(crate) fn distort(d: &[f64], x: f64, y: f64) -> (Vector2<f64>, nalgebra::Matrix2<f64>) {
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
pub(crate) fn project_normalized(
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

pub(crate) fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Right Jacobian of SO(3) at rotation vector `w`.
pub(crate) fn right_jacobian(w: &Vector3<f64>) -> Matrix3<f64> {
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

pub(crate) fn rotation(w: &Vector3<f64>) -> Matrix3<f64> {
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

pub(crate) fn camera_from(intr: &Vec9, w: u32, h: u32) -> CameraModel {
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
