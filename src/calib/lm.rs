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
    mut x: SVector<f64, N>,
    mut cost: f64,
    iters: usize,
    cost_at: impl Fn(&SVector<f64, N>) -> Option<f64>,
    normal_equations: impl Fn(&SVector<f64, N>) -> Option<(SMatrix<f64, N, N>, SVector<f64, N>)>,
) -> Option<LmResult<N>> {
    let mut lambda = 1e-3;
    let mut jtj = SMatrix::<f64, N, N>::zeros();
    for _ in 0..iters {
        let (a0, jtr) = normal_equations(&x)?;
        jtj = a0;
        let mut improved = false;
        for _ in 0..10 {
            let mut a = jtj;
            for k in 0..N {
                a[(k, k)] *= 1.0 + lambda;
            }
            let Some(step) = a.cholesky().map(|c| c.solve(&(-jtr))) else {
                lambda *= 10.0;
                continue;
            };
            let xn = x + step;
            match cost_at(&xn) {
                Some(c) if c <= cost => {
                    let done = cost - c < 1e-12 * cost.max(1e-30) || step.norm() < 1e-12;
                    x = xn;
                    cost = c;
                    lambda = (lambda * 0.3).max(1e-9);
                    improved = !done;
                    break;
                }
                _ => lambda *= 10.0,
            }
        }
        if !improved {
            break;
        }
    }
    Some(LmResult { x, cost, jtj })
}
