//! Rendering from the SDF grid: camera-ray hits and shadow-ray visibility with gradients.
//!
//! Shadow ray (ShadowNeuS; `docs/recon.md`): samples `p_i = x + t_i l` with section length
//! `d`, `f_i = f(p_i)`, `c_i = l . grad f(p_i)`, annealed cosine
//! `cc_i = -[(1 - a) relu(0.5 - 0.5 c_i) + a relu(-c_i)]`,
//!
//! ```text
//! A_i = f_i - cc_i d / 2,  B_i = f_i + cc_i d / 2
//! alpha_i = clip(1 - sigmoid(s B_i) / sigmoid(s A_i), 0, 1)
//!         = clip(1 - exp(logsig(s B_i) - logsig(s A_i)), 0, 1)
//! V = prod_i (1 - alpha_i)
//! ```
//!
//! Backward for `g = dL/dV`: `dV/dalpha_j = -T_j S_j` (prefix and suffix products, never
//! `V / (1 - alpha_j)`), with `r = sigmoid(sB)/sigmoid(sA)`:
//! `dalpha/dA = s r (1 - sigmoid(sA))`, `dalpha/dB = -s r (1 - sigmoid(sB))`;
//! `dA/df = dB/df = 1`, `dA/dcc = -d/2`, `dB/dcc = d/2`; `dcc/dc = (1-a) 0.5 [c < 1] + a [c < 0]`;
//! `df_i/dθ_k = w_k(p_i)`, `dc_i/dθ_k = l . grad w_k(p_i)`.

use super::grid::{MarchCell, SdfGrid, Stencil};

/// Settings of the opacity model.
#[derive(Clone, Copy, Debug)]
pub struct Opacity {
    /// Sharpness `s`, 1/metres.
    pub sharpness: f32,
    /// Cosine annealing `a` in [0, 1] (1: exact `relu(-c)`).
    pub anneal: f32,
    /// Sample spacing along the ray, metres.
    pub step: f32,
}

/// `(log sigmoid(x), sigmoid(x))`, stable for both signs, from one `exp(-|x|)`.
#[inline]
fn log_sigmoid_and_sigmoid(x: f32) -> (f32, f32) {
    // log sigmoid = -softplus(-x).
    if x >= 0.0 {
        let e = (-x).exp();
        (-e.ln_1p(), 1.0 / (1.0 + e))
    } else {
        let e = x.exp();
        (x - e.ln_1p(), e / (1.0 + e))
    }
}

/// One sample of a shadow ray kept for the backward pass.
#[derive(Clone, Copy, Debug)]
pub struct RaySample {
    stencil: Stencil,
    t: f32,
    alpha: f32,
    d_alpha_d_a: f32,
    d_alpha_d_b: f32,
    cc_slope: f32,
}

/// Intersection `[t0, t1]` of a ray with the grid's sampled box; `None` when it misses.
pub fn clip_to_box(grid: &SdfGrid, o: [f64; 3], d: [f64; 3]) -> Option<(f64, f64)> {
    let (lo, hi) = grid.extent();
    crate::geom::ray_box(o, d, lo, hi).filter(|(t0, t1)| t1 > t0)
}

/// Visibility along a shadow ray from `x` in unit direction `l` up to `t_max` (the light's
/// distance, or infinity). Samples only inside the grid box and skips absent outside blocks
/// (where alpha is exactly 0). Pushes the samples that carry gradient into `samples`.
pub fn shadow_forward(
    grid: &SdfGrid,
    x: [f64; 3],
    l: [f64; 3],
    t_max: f64,
    op: &Opacity,
    samples: &mut Vec<RaySample>,
) -> f32 {
    samples.clear();
    let Some((t0, t1)) = clip_to_box(grid, x, l) else { return 1.0 };
    let (t0, t1) = (t0.max(0.0), t1.min(t_max));
    if t1 <= t0 {
        return 1.0;
    }
    let step = op.step as f64;
    let n = ((t1 - t0) / step).ceil() as usize;
    let inv_voxel = (1.0 / grid.voxel) as f32;
    let lf = [l[0] as f32, l[1] as f32, l[2] as f32];
    let s = op.sharpness;
    let mut vis = 1.0f32;
    // Beyond this, alpha < exp(-NEGLIGIBLE) = 3e-7: such samples are skipped, and so are the
    // lattice samples that the SDF value proves lie farther than that from the surface.
    const NEGLIGIBLE: f32 = 15.0;
    let mut i = 0usize;
    while i < n {
        let t = t0 + (i as f64 + 0.5) * step;
        i += 1;
        if t > t1 {
            break;
        }
        let p = [x[0] + t * l[0], x[1] + t * l[1], x[2] + t * l[2]];
        // Outside the box, or every corner absent: a constant field there has zero gradient,
        // so cc = 0 and alpha = 0 (A = B).
        let st = match grid.march_cell(p, l) {
            MarchCell::Stored(st) => st,
            MarchCell::Skip(jump) => {
                if let Some(dt) = jump {
                    // Every sample before the block's exit lies in it (less a margin far
                    // above rounding), so skipping them leaves the same samples as visiting
                    // each.
                    let first_unsure = ((t + dt - 1e-3 * grid.voxel - t0) / step - 0.5).ceil();
                    if first_unsure > i as f64 {
                        i = first_unsure as usize;
                    }
                }
                continue;
            }
        };
        let f = st.value();
        let far = f - 0.5 * op.step - NEGLIGIBLE / s;
        if far > 0.0 {
            // |grad f| is near 1 where the eikonal term holds; 0.5 leaves margin for where not.
            i += (0.5 * far / op.step) as usize;
            continue;
        }
        let g = st.gradient(inv_voxel);
        let c = lf[0] * g[0] + lf[1] * g[1] + lf[2] * g[2];
        let a = op.anneal;
        let (cc, cc_slope) = {
            let soft = if c < 1.0 { 0.5 - 0.5 * c } else { 0.0 };
            let hard = if c < 0.0 { -c } else { 0.0 };
            let slope = (1.0 - a) * if c < 1.0 { 0.5 } else { 0.0 } + a * if c < 0.0 { 1.0 } else { 0.0 };
            (-((1.0 - a) * soft + a * hard), slope)
        };
        if cc == 0.0 {
            // A = B: alpha and both its derivatives are exactly 0, and a factor of exactly 1
            // leaves every product of the forward and backward passes unchanged. With the
            // exact cosine (anneal 1) this is every sample where the ray leaves the surface.
            continue;
        }
        let half = 0.5 * op.step;
        let (big_a, big_b) = (f - cc * half, f + cc * half);
        let ((log_sig_b, sig_b), (log_sig_a, sig_a)) =
            (log_sigmoid_and_sigmoid(s * big_b), log_sigmoid_and_sigmoid(s * big_a));
        let log_r = log_sig_b - log_sig_a;
        let r = log_r.exp();
        let raw = 1.0 - r;
        let (alpha, da, db) = if raw <= 0.0 {
            (0.0, 0.0, 0.0)
        } else if raw >= 1.0 {
            (1.0, 0.0, 0.0)
        } else {
            (raw, s * r * (1.0 - sig_a), -s * r * (1.0 - sig_b))
        };
        vis *= 1.0 - alpha;
        samples.push(RaySample {
            stencil: st,
            t: t as f32,
            alpha,
            d_alpha_d_a: da,
            d_alpha_d_b: db,
            cc_slope,
        });
    }
    vis
}

/// Scatters `g = dL/dV` into `grad` (one entry per stored grid value) for the samples of the
/// last [`shadow_forward`] call, and returns `dL/dx`, the derivative with respect to the ray's
/// origin (through the sample positions `p_i = x + t_i l(x)`, with `dl/dx = -(I - l l^T) / D`
/// for a point light at distance `D`, `D = inf` for a directional one; the dependence of
/// `c_i` on `x`, a second derivative of the grid, is dropped).
pub fn shadow_backward(
    grid: &SdfGrid,
    l: [f64; 3],
    light_dist: f64,
    op: &Opacity,
    samples: &[RaySample],
    g: f32,
    grad: &mut [f32],
) -> [f32; 3] {
    let n = samples.len();
    let mut dl_dx = [0.0f32; 3];
    if n == 0 || g == 0.0 {
        return dl_dx;
    }
    let inv_dist = if light_dist.is_finite() { (1.0 / light_dist) as f32 } else { 0.0 };
    // Suffix products S_j = prod_{i > j} (1 - alpha_i); the prefix T_j is built on the way.
    let mut suffix = vec![1.0f32; n];
    for j in (0..n - 1).rev() {
        suffix[j] = suffix[j + 1] * (1.0 - samples[j + 1].alpha);
    }
    let inv_voxel = (1.0 / grid.voxel) as f32;
    let lf = [l[0] as f32, l[1] as f32, l[2] as f32];
    let half = 0.5 * op.step;
    let mut prefix = 1.0f32;
    for (j, smp) in samples.iter().enumerate() {
        let dv_dalpha = -prefix * suffix[j];
        prefix *= 1.0 - smp.alpha;
        let ga = g * dv_dalpha;
        if ga == 0.0 || (smp.d_alpha_d_a == 0.0 && smp.d_alpha_d_b == 0.0) {
            continue;
        }
        let dl_df = ga * (smp.d_alpha_d_a + smp.d_alpha_d_b);
        let dl_dcc = ga * half * (smp.d_alpha_d_b - smp.d_alpha_d_a);
        let dl_dc = dl_dcc * smp.cc_slope;
        let w = smp.stencil.weights();
        let gw = smp.stencil.grad_weights(inv_voxel);
        // Origin derivative: dL/df_i * (I + t_i dl/dx)^T grad f(p_i).
        let gf = smp.stencil.gradient(inv_voxel);
        let lg = lf[0] * gf[0] + lf[1] * gf[1] + lf[2] * gf[2];
        let k_t = smp.t * inv_dist;
        for a in 0..3 {
            dl_dx[a] += dl_df * (gf[a] - k_t * (gf[a] - lf[a] * lg));
        }
        for k in 0..8 {
            let idx = smp.stencil.index[k];
            if idx == usize::MAX {
                continue;
            }
            let dc = lf[0] * gw[k][0] + lf[1] * gw[k][1] + lf[2] * gw[k][2];
            grad[idx] += dl_df * w[k] + dl_dc * dc;
        }
    }
    dl_dx
}

/// Implicit differentiation of a camera-ray surface point `x^` (ray direction `d`):
/// `dx/dθ_k = -d w_k(x^) / (grad f(x^) . d)`, so a loss gradient `dl_dx` at the point becomes
/// `-(dl_dx . d) / (grad f . d) * w_k` on the 8 corner values. Grazing hits, where
/// `|grad f . d|` is small, are clamped to `min_cos` (ShadowNeuS clamps at 1e-4; a larger
/// floor keeps silhouette points from dominating the step).
pub fn scatter_surface_point(
    grid: &SdfGrid,
    x: [f64; 3],
    d: [f64; 3],
    dl_dx: [f32; 3],
    min_cos: f32,
    grad: &mut [f32],
) {
    let Some(st) = grid.stencil(x) else { return };
    let gf = st.gradient((1.0 / grid.voxel) as f32);
    let df = [d[0] as f32, d[1] as f32, d[2] as f32];
    let gd = gf[0] * df[0] + gf[1] * df[1] + gf[2] * df[2];
    // A front-facing hit has grad f . d < 0.
    let gd = if gd > -min_cos { -min_cos } else { gd };
    let coef = -(dl_dx[0] * df[0] + dl_dx[1] * df[1] + dl_dx[2] * df[2]) / gd;
    st.scatter(coef, grad);
}

/// First surface hit of a ray in the grid: march at `step` to the first sign change from
/// positive to negative, then bisect. Returns the ray parameter.
pub fn first_hit(grid: &SdfGrid, o: [f64; 3], d: [f64; 3], step: f64, t_limit: f64) -> Option<f64> {
    let (t0, t1) = clip_to_box(grid, o, d)?;
    let (t0, t1) = (t0.max(0.0), t1.min(t_limit));
    if t1 <= t0 {
        return None;
    }
    let at = |t: f64| grid.eval([o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]]);
    let mut t_prev = t0;
    let mut f_prev = at(t0);
    let mut t = t0;
    while t < t1 {
        // Empty-space skipping: an SDF value bounds the distance to the surface. Values are
        // truncated, so the bound holds up to the truncation (and a margin for grid error).
        let adv = if f_prev > 0.0 { (f_prev as f64 * 0.9).max(step) } else { step };
        t = (t_prev + adv).min(t1);
        let f = at(t);
        if f_prev > 0.0 && f <= 0.0 {
            let (mut lo, mut hi) = (t_prev, t);
            for _ in 0..20 {
                let mid = 0.5 * (lo + hi);
                if at(mid) > 0.0 {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            return Some(0.5 * (lo + hi));
        }
        if t >= t1 {
            break;
        }
        t_prev = t;
        f_prev = f;
    }
    None
}

/// Where a camera ray passes closest to the surface near a silhouette: the ray parameter
/// and the field value there (positive: the ray passes outside, negative: it cuts through).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Closest {
    /// Ray parameter of the minimum.
    pub t: f64,
    /// Field value at the minimum.
    pub f: f32,
}

/// The minimum of the field along a ray within `[t0, t1]`, searched on `n` samples then
/// refined by golden-section search on the bracket around the best sample. The field along a
/// ray that grazes a smooth surface is unimodal near the graze, which is all that is asked.
pub fn closest_approach(grid: &SdfGrid, o: [f64; 3], d: [f64; 3], t0: f64, t1: f64, n: usize) -> Closest {
    let at = |t: f64| grid.eval([o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]]);
    let n = n.max(2);
    let h = (t1 - t0) / (n - 1) as f64;
    let (mut best_t, mut best_f) = (t0, at(t0));
    for i in 1..n {
        let t = t0 + h * i as f64;
        let f = at(t);
        if f < best_f {
            (best_t, best_f) = (t, f);
        }
    }
    let (mut a, mut b) = ((best_t - h).max(t0), (best_t + h).min(t1));
    let r = 0.618_033_988_749_894_8;
    let (mut c, mut e) = (b - r * (b - a), a + r * (b - a));
    let (mut fc, mut fe) = (at(c), at(e));
    for _ in 0..16 {
        if fc < fe {
            (b, e, fe) = (e, c, fc);
            c = b - r * (b - a);
            fc = at(c);
        } else {
            (a, c, fc) = (c, e, fe);
            e = a + r * (b - a);
            fe = at(e);
        }
    }
    let (t, f) = if fc < fe { (c, fc) } else { (e, fe) };
    if f < best_f {
        Closest { t, f }
    } else {
        Closest { t: best_t, f: best_f }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn closest_approach_finds_the_graze_and_its_envelope_derivative() {
        let g = blob();
        // A ray passing 0.02 outside the blob's top (the blob: centre (0.1, 0, -0.05),
        // radius 0.45 stretched in y by 1 / 1.3): z = -0.05 + 0.47, along x.
        let o = [-0.8, 0.0, 0.42];
        let d = [1.0, 0.0, 0.0];
        let c = closest_approach(&g, o, d, 0.0, 1.8, 13);
        // Trilinear error of a sphere of radius 0.45 at voxel 0.065: a few 1e-3.
        assert!((c.t - 0.9).abs() < 0.05, "t {}", c.t);
        assert!((c.f - 0.02).abs() < 0.006, "f {}", c.f);
        // Envelope theorem: d f_min / d theta_k = w_k(x_min).
        let x = [o[0] + c.t * d[0], o[1], o[2]];
        let st = g.stencil(x).expect("inside the grid");
        let w = st.weights();
        for k in 0..8 {
            if st.index[k] == usize::MAX || w[k] < 0.05 {
                continue;
            }
            let mut gp = g.clone();
            gp.values[st.index[k]] += 1e-3;
            let cp = closest_approach(&gp, o, d, 0.0, 1.8, 13);
            let fd = (cp.f - c.f) / 1e-3;
            assert!((fd - w[k]).abs() < 0.05, "corner {k}: finite difference {fd}, weight {}", w[k]);
        }
    }

    fn blob() -> SdfGrid {
        SdfGrid::from_fn([-1.0; 3], 2.0 / 31.0, [32; 3], 0.5, "board", |p| {
            let q = [p[0] - 0.1, p[1] * 1.3, p[2] + 0.05];
            ((q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt() - 0.45) as f32
        })
    }

    /// Every derivative of the shadow-ray visibility against central finite differences.
    #[test]
    fn shadow_gradient_matches_finite_differences() {
        let mut grid = blob();
        let x = [-0.9, 0.31, 0.0];
        let l = {
            let v = [1.0f64, 0.02, -0.03];
            let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            [v[0] / n, v[1] / n, v[2] / n]
        };
        for &(sharp, anneal) in &[(20.0f32, 0.3f32), (40.0, 1.0)] {
            let op = Opacity { sharpness: sharp, anneal, step: 0.03 };
            let mut samples = Vec::new();
            let v0 = shadow_forward(&grid, x, l, 10.0, &op, &mut samples);
            assert!(v0 > 0.01 && v0 < 0.99, "visibility {v0} should be in the sensitive range");
            let mut grad = vec![0.0f32; grid.values.len()];
            let dl_dx = shadow_backward(&grid, l, f64::INFINITY, &op, &samples, 1.0, &mut grad);
            // Origin derivative (directional light: l fixed) against finite differences. The
            // analytic form drops the change of c_i with x (a second derivative of the grid),
            // so compare as vectors: measured cosine 0.996 / 0.998 and norm ratio 0.99 / 0.92
            // for the two settings here.
            let mut fd = [0.0f32; 3];
            for a in 0..3 {
                let h = 1e-3;
                let (mut xp, mut xm) = (x, x);
                xp[a] += h;
                xm[a] -= h;
                let vp = shadow_forward(&grid, xp, l, 10.0, &op, &mut samples);
                let vm = shadow_forward(&grid, xm, l, 10.0, &op, &mut samples);
                fd[a] = ((vp - vm) as f64 / (2.0 * h)) as f32;
            }
            let dot: f32 = (0..3).map(|a| fd[a] * dl_dx[a]).sum();
            let (nf, na) = (
                fd.iter().map(|v| v * v).sum::<f32>().sqrt(),
                dl_dx.iter().map(|v| v * v).sum::<f32>().sqrt(),
            );
            assert!(dot / (nf * na) > 0.98, "origin gradient direction: fd {fd:?} analytic {dl_dx:?}");
            assert!((na / nf - 1.0).abs() < 0.15, "origin gradient size: fd {fd:?} analytic {dl_dx:?}");
            let v0 = shadow_forward(&grid, x, l, 10.0, &op, &mut samples);
            let _ = v0;
            let mut order: Vec<usize> = (0..grad.len()).collect();
            order.sort_by(|&a, &b| grad[b].abs().total_cmp(&grad[a].abs()));
            let eps = 1e-3f32;
            let mut checked = 0;
            for &k in order.iter().take(25) {
                let orig = grid.values[k];
                grid.values[k] = orig + eps;
                let vp = shadow_forward(&grid, x, l, 10.0, &op, &mut samples);
                grid.values[k] = orig - eps;
                let vm = shadow_forward(&grid, x, l, 10.0, &op, &mut samples);
                grid.values[k] = orig;
                let fd = (vp - vm) / (2.0 * eps);
                // f32 central differences: error ~ 1e-3 relative plus kinks of relu/clip.
                let tol = 2e-2 * grad[k].abs().max(fd.abs()) + 2e-3;
                assert!((fd - grad[k]).abs() < tol, "value {k}: fd {fd} analytic {}", grad[k]);
                checked += 1;
            }
            assert!(checked > 10);
        }
    }

    #[test]
    fn first_hit_finds_sphere() {
        let grid = SdfGrid::from_fn([-1.0; 3], 2.0 / 63.0, [64; 3], 0.2, "board", |p| {
            ((p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() - 0.5) as f32
        });
        let t = first_hit(&grid, [-3.0, 0.1, 0.0], [1.0, 0.0, 0.0], 0.01, 10.0).unwrap();
        let exact = 3.0 - (0.25f64 - 0.01).sqrt();
        // Trilinear surface error is about h^2 / (8 r) = 2.5e-4 here; bisection adds 1e-6.
        assert!((t - exact).abs() < 1e-3, "{t} vs {exact}");
        assert!(first_hit(&grid, [-3.0, 0.9, 0.0], [1.0, 0.0, 0.0], 0.01, 10.0).is_none());
    }
}
