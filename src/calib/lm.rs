//! A small dense Levenberg-Marquardt for fixed-size problems (a board pose, one light).
//!
//! Damping multiplies the diagonal of `J^T J` by `1 + lambda` (scale-invariant per
//! parameter); a step is taken only if it does not raise the cost, and the solve stops when
//! no damping in ten tries lowers it, or a step changes the cost by under 1e-12 relative.
//! The larger problems (intrinsics with every view's pose, the joint shading fit) keep their
//! own sparse-structured solvers.

use nalgebra::{SMatrix, SVector};

/// Where the solve ended.
pub(crate) struct LmResult<const N: usize> {
    /// The parameters.
    pub x: SVector<f64, N>,
    /// The cost there.
    pub cost: f64,
    /// `J^T J` of the last iteration (at the start of its step), for a covariance.
    pub jtj: SMatrix<f64, N, N>,
}

/// Minimises from `x` (whose cost is `cost`): `cost_at` is the sum of squared residuals
/// (`None`: infeasible), `normal_equations` gives `(J^T J, J^T r)` (`None` aborts the solve).
pub(crate) fn minimise<const N: usize>(
    x: SVector<f64, N>,
    cost: f64,
    iters: usize,
    cost_at: impl Fn(&SVector<f64, N>) -> Option<f64>,
    normal_equations: impl Fn(&SVector<f64, N>) -> Option<(SMatrix<f64, N, N>, SVector<f64, N>)>,
) -> Option<LmResult<N>> {
    let (x, cost, last) = damped(
        x,
        cost,
        iters,
        normal_equations,
        |(jtj, jtr), lambda| {
            let mut a = *jtj;
            for k in 0..N {
                a[(k, k)] *= 1.0 + lambda;
            }
            a.cholesky().map(|c| c.solve(&(-jtr)))
        },
        |x, step| (x + step, step.norm()),
        cost_at,
    )?;
    Some(LmResult { x, cost, jtj: last.map_or_else(SMatrix::zeros, |(jtj, _)| jtj) })
}

/// The damping loop of [`minimise`] for any parameters `X`: per iteration `linearise` once
/// (`None` aborts), then `solve` for a step under damping `lambda` (`None`: raise it) and
/// `apply` it (the new parameters and the step's length). Returns the parameters, their
/// cost and the last linearisation (at the start of its step). The joint shading fit uses it
/// with its own Schur-complement step.
pub(crate) fn damped<X, L, S>(
    mut x: X,
    mut cost: f64,
    iters: usize,
    linearise: impl Fn(&X) -> Option<L>,
    solve: impl Fn(&L, f64) -> Option<S>,
    apply: impl Fn(&X, &S) -> (X, f64),
    cost_at: impl Fn(&X) -> Option<f64>,
) -> Option<(X, f64, Option<L>)> {
    let mut lambda = 1e-3;
    let mut last = None;
    for _ in 0..iters {
        let lin = linearise(&x)?;
        let mut improved = false;
        for _ in 0..10 {
            let Some(step) = solve(&lin, lambda) else {
                lambda *= 10.0;
                continue;
            };
            let (xn, step_len) = apply(&x, &step);
            match cost_at(&xn) {
                Some(c) if c <= cost => {
                    let done = cost - c < 1e-12 * cost.max(1e-30) || step_len < 1e-12;
                    x = xn;
                    cost = c;
                    lambda = (lambda * 0.3).max(1e-9);
                    improved = !done;
                    break;
                }
                _ => lambda *= 10.0,
            }
        }
        last = Some(lin);
        if !improved {
            break;
        }
    }
    Some((x, cost, last))
}
