//! A small dense Levenberg-Marquardt for fixed-size problems (a board pose, one light).
//!
//! Damping multiplies the diagonal of `J^T J` by `1 + lambda` (scale-invariant per
//! parameter); a step is taken only if it does not raise the cost, and the solve stops when
//! no damping in ten tries lowers it, or a step changes the cost by under 1e-12 relative.
//! [`damped`] is that loop for any parameter type: the joint shading fit runs it with its own
//! Schur-complement step; intrinsics (every view's pose) keep their own sparse solver.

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
        &Damping::default(),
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

/// The damping schedule of [`damped`]: `lambda` starts at `start`, is multiplied by 10 after
/// each rejected step (up to `tries` per iteration) and by 0.3 after an accepted one, down to
/// `min`. An accepted step shorter than `min_step` also ends the solve.
pub(crate) struct Damping {
    pub start: f64,
    pub tries: usize,
    pub min: f64,
    pub min_step: f64,
}

impl Default for Damping {
    fn default() -> Self {
        Self { start: 1e-3, tries: 10, min: 1e-9, min_step: 1e-12 }
    }
}

/// The damping loop of [`minimise`] for any parameters `X`: per iteration `linearise` once
/// (`None` aborts), then `solve` for a step under damping `lambda` (`None`: raise it) and
/// `apply` it (the new parameters and the step's length). Returns the parameters, their
/// cost and the last linearisation (at the start of its step). The joint shading fit uses it
/// with its own Schur-complement step, the pin lights with a numerical Jacobian.
pub(crate) fn damped<X, L, S>(
    mut x: X,
    mut cost: f64,
    iters: usize,
    damping: &Damping,
    linearise: impl Fn(&X) -> Option<L>,
    solve: impl Fn(&L, f64) -> Option<S>,
    apply: impl Fn(&X, &S) -> (X, f64),
    cost_at: impl Fn(&X) -> Option<f64>,
) -> Option<(X, f64, Option<L>)> {
    let mut lambda = damping.start;
    let mut last = None;
    for _ in 0..iters {
        let lin = linearise(&x)?;
        let mut improved = false;
        for _ in 0..damping.tries {
            let Some(step) = solve(&lin, lambda) else {
                lambda *= 10.0;
                continue;
            };
            let (xn, step_len) = apply(&x, &step);
            match cost_at(&xn) {
                Some(c) if c <= cost => {
                    let done = cost - c < 1e-12 * cost.max(1e-30) || step_len < damping.min_step;
                    x = xn;
                    cost = c;
                    lambda = (lambda * 0.3).max(damping.min);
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
