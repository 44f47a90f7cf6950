//! Levenberg-Marquardt over the free intrinsics and every view's pose, with the pose blocks
//! eliminated by the Schur complement (see the parent module's doc, "Refinement"), and the
//! held-out error used by model selection.

use super::*;

/// The state and result of a bundle solve.
#[derive(Clone, Debug)]
pub(crate) struct Solution {
    pub(crate) intr: Vec9,
    pub(crate) poses: Vec<Vec6>,
    /// `sum |r|^2` over used corners.
    pub(crate) sq_sum: f64,
    pub(crate) n_used: usize,
    /// `S^-1` at the optimum, over all 9 intrinsics (zero rows for fixed ones).
    pub(crate) s_inv: Mat9,
}

pub(crate) struct Normal {
    pub(crate) u: Mat9,
    pub(crate) g_a: Vec9,
    pub(crate) v: Vec<Mat6>,
    pub(crate) w: Vec<Mat96>,
    pub(crate) g_v: Vec<Vec6>,
    pub(crate) sq_sum: f64,
    pub(crate) n_used: usize,
}

pub(crate) fn mask_columns(j: &mut SMatrix<f64, 2, 9>, mask: &ParamMask, aspect: f64) {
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

pub(crate) fn cost_only(
    views: &[ViewCorners],
    used: &[Vec<bool>],
    intr: &Vec9,
    poses: &[Vec6],
) -> Option<f64> {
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

pub(crate) fn build_normal(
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
pub(crate) fn solve_step(n: &Normal, lambda: f64) -> Option<(Vec9, Vec<Vec6>, Mat9)> {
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

pub(crate) fn apply_step(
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

pub(crate) fn bundle(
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
pub(crate) fn residuals(views: &[ViewCorners], intr: &Vec9, poses: &[Vec6]) -> Vec<Vec<Vector2<f64>>> {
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
pub(crate) fn heldout_rms(
    views: &[ViewCorners],
    used: &[Vec<bool>],
    base: &Solution,
    mask: &ParamMask,
) -> Option<f64> {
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
