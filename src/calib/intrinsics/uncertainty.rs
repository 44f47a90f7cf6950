//! How far two models disagree over the image (cross-validation) and how uncertain a
//! projection is under the intrinsics' covariance (see the parent module's doc,
//! "Uncertainty" and "Cross-validation").

use super::*;

/// Pixels on a coarse grid over the image, and the subset in cells that corners cover.
pub(crate) fn sample_pixels(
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
pub(crate) fn rotated_differences(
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

pub(crate) fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

pub(crate) fn projection_uncertainty(cam: &CameraModel, cov: &Mat9, q: Vector2<f64>) -> f64 {
    let Some(n) = cam.pixel_to_normalized(q.x, q.y) else { return f64::INFINITY };
    let (_, j, _) = project_normalized(&intr_vec(cam), n.x, n.y);
    let c = j * cov * j.transpose();
    c.symmetric_eigen().eigenvalues.max().max(0.0).sqrt()
}
