//! The closed-form start (Zhang 2000): `K` from the views' homographies, the poses from
//! `K^-1 H` (see the parent module's doc, "Initialisation").

use super::*;

pub(crate) fn zhang_v(h: &Matrix3<f64>, i: usize, j: usize) -> SVector<f64, 6> {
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
pub(crate) fn zhang_k(hs: &[Matrix3<f64>]) -> Option<Matrix3<f64>> {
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
pub(crate) fn centred_focal(hs: &[Matrix3<f64>]) -> Option<(f64, f64)> {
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
