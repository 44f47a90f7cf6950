//! The joint shading fit of all lights with one scale `s` shared by them (one lamp, one
//! exposure): per-light blocks of the normal equations, eliminated through the shared `ln s`
//! (a Schur complement), in a Levenberg-Marquardt loop.

use nalgebra::{Matrix3, Matrix4, Vector3, Vector4};

use super::{
    cauchy_weights, normal_equations, residual_and_grad, robust_sigma, weighted_cost, Obs, ShadingFit,
    IRLS_ROUNDS, LM_ITERS, MIN_HEIGHT_M,
};
use crate::calib::{median, CalibError};

/// Per-light sums of the joint normal equations: `A` (3 x 3 over the position), `b` (position
/// by `ln s`), `c` (`ln s` by itself), and the gradients over the position and `ln s`.
struct JointBlock {
    a: Matrix3<f64>,
    b: Vector3<f64>,
    c: f64,
    g_pos: Vector3<f64>,
    g_s: f64,
}

fn joint_block(pos: &Vector3<f64>, ln_s: f64, obs: &[Obs], w: &[f64]) -> JointBlock {
    let p = Vector4::new(pos.x, pos.y, pos.z, ln_s);
    let (h, g) = normal_equations(&p, obs, w);
    JointBlock {
        a: h.fixed_view::<3, 3>(0, 0).into_owned(),
        b: h.fixed_view::<3, 1>(0, 3).into_owned(),
        c: h[(3, 3)],
        g_pos: g.fixed_rows::<3>(0).into_owned(),
        g_s: g[3],
    }
}

fn joint_cost(pos: &[Vector3<f64>], ln_s: f64, obs: &[Vec<Obs>], w: &[Vec<f64>]) -> Option<f64> {
    let mut sum = 0.0;
    for ((q, o), wk) in pos.iter().zip(obs).zip(w) {
        sum += weighted_cost(&Vector4::new(q.x, q.y, q.z, ln_s), o, wk)?;
    }
    Some(sum)
}

/// Damped Gauss-Newton step of the joint problem through the Schur complement of `ln s`.
fn joint_step(blocks: &[JointBlock], lambda: f64) -> Option<(Vec<Vector3<f64>>, f64)> {
    let mut inv = Vec::with_capacity(blocks.len());
    let (mut s_c, mut s_r) = (0.0, 0.0);
    let mut c_total = 0.0;
    let mut g_s_total = 0.0;
    for bl in blocks {
        let mut a = bl.a;
        for k in 0..3 {
            a[(k, k)] *= 1.0 + lambda;
        }
        let ai = a.try_inverse()?;
        s_c += bl.b.dot(&(ai * bl.b));
        s_r += bl.b.dot(&(ai * bl.g_pos));
        c_total += bl.c;
        g_s_total += bl.g_s;
        inv.push(ai);
    }
    let schur = c_total * (1.0 + lambda) - s_c;
    if schur.abs() < 1e-300 {
        return None;
    }
    let d_s = (-g_s_total + s_r) / schur;
    let d_pos = blocks.iter().zip(&inv).map(|(bl, ai)| ai * (-bl.g_pos - bl.b * d_s)).collect();
    Some((d_pos, d_s))
}

/// Refines every light together with one scale `s` shared by all of them (one lamp, one
/// exposure): the falloff's level then fixes each light's distance, which the shape of the
/// falloff over a small board leaves loose. Starts from the per-light fits.
pub(super) fn fit_shared(obs: &[Vec<Obs>], start: &[ShadingFit]) -> Result<Vec<ShadingFit>, CalibError> {
    use rayon::prelude::*;
    let mut pos: Vec<Vector3<f64>> = start.iter().map(|f| f.pos_board).collect();
    let mut ln_scales: Vec<f64> = start.iter().map(|f| f.scale.ln()).collect();
    let mut ln_s = median(&mut ln_scales);
    tracing::debug!("shading joint start: scales {:?}", start.iter().map(|f| f.scale).collect::<Vec<_>>());
    let weights_of = |pos: &[Vector3<f64>], ln_s: f64| -> (Vec<Vec<f64>>, Vec<f64>) {
        obs.par_iter()
            .zip(pos)
            .map(|(o, q)| {
                let p = Vector4::new(q.x, q.y, q.z, ln_s);
                let sigma = robust_sigma(&p, o);
                (cauchy_weights(&p, o, sigma), sigma)
            })
            .unzip()
    };
    let (mut w, mut sigmas) = weights_of(&pos, ln_s);
    for _ in 0..IRLS_ROUNDS {
        let (pos0, s0) = (pos.clone(), ln_s);
        let cost = joint_cost(&pos, ln_s, obs, &w)
            .ok_or_else(|| CalibError::Solve("shading: a light below the board".into()))?;
        let blocks_at = |(pos, ln_s): &(Vec<Vector3<f64>>, f64)| -> Option<Vec<JointBlock>> {
            Some(obs.par_iter().zip(pos).zip(&w).map(|((o, q), wk)| joint_block(q, *ln_s, o, wk)).collect())
        };
        let apply = |(pos, ln_s): &(Vec<Vector3<f64>>, f64), (d_pos, d_s): &(Vec<Vector3<f64>>, f64)| {
            let pos_n: Vec<Vector3<f64>> = pos.iter().zip(d_pos).map(|(q, d)| q + d).collect();
            let len = (d_pos.iter().map(|d| d.norm_squared()).sum::<f64>() + d_s * d_s).sqrt();
            ((pos_n, ln_s + d_s), len)
        };
        let ((pos_n, ln_s_n), cost, _) = crate::calib::lm::damped(
            (pos, ln_s),
            cost,
            LM_ITERS,
            &crate::calib::lm::Damping::default(),
            blocks_at,
            |blocks, lambda| joint_step(blocks, lambda),
            apply,
            |(pos, ln_s)| joint_cost(pos, *ln_s, obs, &w),
        )
        .ok_or_else(|| CalibError::Solve("shading: the joint fit stopped".into()))?;
        (pos, ln_s) = (pos_n, ln_s_n);
        (w, sigmas) = weights_of(&pos, ln_s);
        tracing::debug!("shading joint round: scale {:.5} cost {cost:.4}", ln_s.exp());
        let moved = pos.iter().zip(&pos0).map(|(a, b)| (a - b).norm()).fold(0.0, f64::max);
        if moved < 1e-7 && (ln_s - s0).abs() < 1e-9 {
            break;
        }
    }
    // Joint covariance: dense over the 3 N + 1 parameters (N is a few dozen at most).
    let n = obs.len();
    let dim = 3 * n + 1;
    let mut h = nalgebra::DMatrix::<f64>::zeros(dim, dim);
    let mut h_textbook = nalgebra::DMatrix::<f64>::zeros(dim, dim);
    let mut meat = nalgebra::DMatrix::<f64>::zeros(dim, dim);
    let mut n_clusters = 0usize;
    for k in 0..n {
        let bl = joint_block(&pos[k], ln_s, &obs[k], &w[k]);
        let wsum: f64 = w[k].iter().sum();
        let p = Vector4::new(pos[k].x, pos[k].y, pos[k].z, ln_s);
        let ssr = weighted_cost(&p, &obs[k], &w[k]).unwrap_or(0.0);
        let s2 = ssr / (wsum - 3.0).max(1.0);
        let mut blk = Matrix4::zeros();
        blk.fixed_view_mut::<3, 3>(0, 0).copy_from(&bl.a);
        blk.fixed_view_mut::<3, 1>(0, 3).copy_from(&bl.b);
        blk.fixed_view_mut::<1, 3>(3, 0).copy_from(&bl.b.transpose());
        blk[(3, 3)] = bl.c;
        let idx = [3 * k, 3 * k + 1, 3 * k + 2, dim - 1];
        for (r, &ir) in idx.iter().enumerate() {
            for (c, &ic) in idx.iter().enumerate() {
                h[(ir, ic)] += blk[(r, c)];
                h_textbook[(ir, ic)] += blk[(r, c)] / s2.max(1e-300);
            }
        }
        let mut g: std::collections::BTreeMap<u32, Vector4<f64>> = Default::default();
        for (o, wi) in obs[k].iter().zip(&w[k]) {
            let (e, j) = residual_and_grad(&p, o);
            *g.entry(o.square).or_insert_with(Vector4::zeros) += j * (wi * e);
        }
        n_clusters += g.len();
        for gc in g.values() {
            for (r, &ir) in idx.iter().enumerate() {
                for (c, &ic) in idx.iter().enumerate() {
                    meat[(ir, ic)] += gc[r] * gc[c];
                }
            }
        }
    }
    let singular = || CalibError::Solve("shading: lights not determined (singular)".into());
    let h_inv = h.try_inverse().ok_or_else(singular)?;
    let textbook = h_textbook.try_inverse().ok_or_else(singular)?;
    let nc = n_clusters as f64;
    let sandwich = &h_inv * meat * &h_inv * (nc / (nc - dim as f64).max(1.0));
    let scale = ln_s.exp();
    (0..n)
        .map(|k| {
            if !pos[k].iter().all(|v| v.is_finite()) || pos[k].z < MIN_HEIGHT_M {
                return Err(CalibError::Solve("shading fit left the half-space above the board".into()));
            }
            let a: Matrix3<f64> = textbook.fixed_view::<3, 3>(3 * k, 3 * k).into_owned();
            let b: Matrix3<f64> = sandwich.fixed_view::<3, 3>(3 * k, 3 * k).into_owned();
            Ok(ShadingFit {
                pos_board: pos[k],
                cov_board: if b.trace() >= a.trace() { b } else { a },
                scale,
                residual: sigmas[k],
                inliers: w[k].iter().filter(|&&x| x > 0.5).count(),
                samples: obs[k].len(),
            })
        })
        .collect()
}
