//! Sub-pixel refinement (step 5 of [`super`]): gradient orthogonality on linear light, on
//! the whole image or on the patch one corner reads.

use super::*;

/// Gradient-orthogonality refinement of one corner; returns the input when it diverges.
pub(super) fn refine_corner(gx: &Plane, gy: &Plane, p0: Vector2<f64>, half: usize) -> Vector2<f64> {
    refine_iterations(gx, gy, p0, half).map_or(p0, |(q, _)| q)
}

/// The iterations of [`refine_corner`]: the last point and the length of the last step;
/// `None` when the normal matrix is singular or the point leaves the window.
pub(super) fn refine_iterations(
    gx: &Plane,
    gy: &Plane,
    p0: Vector2<f64>,
    half: usize,
) -> Option<(Vector2<f64>, f64)> {
    let hw = half as f64;
    let inv2s2 = 1.0 / (hw * hw); // OpenCV's mask: exp(-(d / half)^2)
    let mut q = p0;
    let mut step = f64::MAX;
    for _ in 0..30 {
        let mut a = Matrix2::zeros();
        let mut b = Vector2::zeros();
        for dy in -(half as i32)..=half as i32 {
            for dx in -(half as i32)..=half as i32 {
                let x = q.x + dx as f64;
                let y = q.y + dy as f64;
                let wgt = (-((dx * dx + dy * dy) as f64) * inv2s2).exp();
                let g = Vector2::new(gx.sample(x, y) as f64, gy.sample(x, y) as f64);
                let m = g * g.transpose() * wgt;
                a += m;
                b += m * Vector2::new(x, y);
            }
        }
        let qn = a.try_inverse()? * b;
        step = (qn - q).norm();
        q = qn;
        if (q - p0).norm() > hw || !q.x.is_finite() {
            return None;
        }
        if step < 1e-3 {
            break;
        }
    }
    Some((q, step))
}

/// [`refine_corner`] on the gradients of `linear` blurred by `sigma`, computed only on the
/// patch the refinement can read (the window around any point within `half` of `p0`, plus
/// the gradient and blur footprints): the same values as on the whole image at a fraction
/// of the cost, since the corners cover a small part of it.
pub(super) fn refine_in_patch(linear: &Plane, p0: Vector2<f64>, half: usize, sigma: f64) -> Vector2<f64> {
    if !(p0.x.is_finite() && p0.y.is_finite()) {
        return p0;
    }
    let margin = 2 * half as isize + (3.0 * sigma).ceil() as isize + 3;
    let (w, h) = (linear.w as isize, linear.h as isize);
    let (cx, cy) = (p0.x.floor() as isize, p0.y.floor() as isize);
    let (x0, x1) = ((cx - margin).clamp(0, w - 1), (cx + margin + 1).clamp(0, w - 1));
    let (y0, y1) = ((cy - margin).clamp(0, h - 1), (cy + margin + 1).clamp(0, h - 1));
    let (pw, ph) = ((x1 - x0 + 1) as usize, (y1 - y0 + 1) as usize);
    if pw < 3 || ph < 3 {
        return p0;
    }
    let mut data = Vec::with_capacity(pw * ph);
    for y in y0 as usize..=y1 as usize {
        data.extend_from_slice(&linear.data[y * linear.w + x0 as usize..=y * linear.w + x1 as usize]);
    }
    let (gx, gy) = gradients(&gaussian_blur(&Plane { w: pw, h: ph, data }, sigma));
    let off = Vector2::new(x0 as f64, y0 as f64);
    let q = refine_corner(&gx, &gy, p0 - off, half);
    if q == p0 - off {
        p0
    } else {
        q + off
    }
}

/// As [`refine_corner`], but `None` instead of the start when the refinement diverges or does
/// not converge: a slow crawl after 30 steps is noise around the fixed point, a large step is
/// not.
pub(super) fn refine_corner_opt(
    gx: &Plane,
    gy: &Plane,
    p0: Vector2<f64>,
    half: usize,
) -> Option<Vector2<f64>> {
    refine_iterations(gx, gy, p0, half).filter(|&(_, last)| last < 0.05).map(|(q, _)| q)
}

pub(super) fn gradients(p: &Plane) -> (Plane, Plane) {
    let (w, h) = (p.w, p.h);
    let mut gx = vec![0f32; w * h];
    let mut gy = vec![0f32; w * h];
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            gx[y * w + x] = 0.5 * (p.at(x + 1, y) - p.at(x - 1, y));
            gy[y * w + x] = 0.5 * (p.at(x, y + 1) - p.at(x, y - 1));
        }
    }
    (Plane { w, h, data: gx }, Plane { w, h, data: gy })
}
