//! The regularisers on the grid (eikonal, Laplacian smoothness) and the robust loss the data
//! terms use.

use super::grid::{BLOCK, BLOCK3};
use super::SdfGrid;
use crate::rng::SplitMix64;

/// Huber loss (smooth L1 with transition `beta`) and its derivative.
#[inline]
pub(crate) fn huber(r: f32, beta: f32) -> (f32, f32) {
    if r.abs() < beta {
        (0.5 * r * r / beta, r / beta)
    } else {
        (r.abs() - 0.5 * beta, r.signum())
    }
}

/// Eikonal loss at random points of stored blocks where |f| is below half the truncation,
/// accumulated into `grad`; returns the mean loss.
pub(crate) fn eikonal(
    grid: &SdfGrid,
    rng: &mut SplitMix64,
    count: usize,
    weight: f32,
    grad: &mut [f32],
) -> f32 {
    let stored = grid.stored_blocks();
    if stored == 0 || weight == 0.0 {
        return 0.0;
    }
    let nb = grid.blocks();
    let blocks: Vec<usize> = grid.stored_block_list().into_iter().map(|(b, _)| b).collect();
    let inv = (1.0 / grid.voxel) as f32;
    let mut total = 0.0;
    let mut used = 0usize;
    for _ in 0..count {
        let b = blocks[rng.below(blocks.len())];
        let (bx, by, bz) = (b % nb[0], (b / nb[0]) % nb[1], b / (nb[0] * nb[1]));
        let p = [
            grid.origin[0] + grid.voxel * ((bx * BLOCK) as f64 + rng.next_f64() * BLOCK as f64),
            grid.origin[1] + grid.voxel * ((by * BLOCK) as f64 + rng.next_f64() * BLOCK as f64),
            grid.origin[2] + grid.voxel * ((bz * BLOCK) as f64 + rng.next_f64() * BLOCK as f64),
        ];
        let Some(st) = grid.stencil(p) else { continue };
        if st.value().abs() > 0.5 * grid.truncation {
            continue;
        }
        let g = st.gradient(inv);
        let n = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt();
        if n < 1e-12 {
            continue;
        }
        total += (n - 1.0) * (n - 1.0);
        used += 1;
        let coef = 2.0 * (n - 1.0) / n;
        let gw = st.grad_weights(inv);
        for k in 0..8 {
            let idx = st.index[k];
            if idx != usize::MAX {
                let dg = g[0] * gw[k][0] + g[1] * gw[k][1] + g[2] * gw[k][2];
                grad[idx] += weight / count as f32 * coef * dg;
            }
        }
    }
    if used == 0 {
        0.0
    } else {
        total / used as f32
    }
}

/// Laplacian smoothness: mean over stored samples of `(h * Laplacian f)^2` summed over axes
/// (second differences in voxel units), accumulated into `grad`; returns the mean loss.
pub(crate) fn smoothness(grid: &SdfGrid, weight: f32, grad: &mut [f32]) -> f32 {
    if weight == 0.0 {
        return 0.0;
    }
    let stored = grid.stored_blocks();
    let h = grid.voxel as f32;
    let n = (stored * BLOCK3) as f32;
    let mut total = 0.0f64;
    for (b, _) in grid.stored_block_list() {
        for l in 0..BLOCK3 {
            let ijk = grid.block_sample_ijk(b, l);
            let [i, j, k] = ijk;
            for a in 0..3 {
                if ijk[a] == 0 || ijk[a] + 1 >= grid.dims[a] {
                    continue;
                }
                let mut lo = ijk;
                lo[a] -= 1;
                let mut hi = ijk;
                hi[a] += 1;
                let (f0, i0) = grid.sample(lo[0], lo[1], lo[2]);
                let (f1, i1) = grid.sample(i, j, k);
                let (f2, i2) = grid.sample(hi[0], hi[1], hi[2]);
                let lap = (f0 - 2.0 * f1 + f2) / h;
                total += (lap * lap) as f64;
                let c = weight / n * 2.0 * lap / h;
                for (idx, coef) in [(i0, c), (i1, -2.0 * c), (i2, c)] {
                    if idx != usize::MAX {
                        grad[idx] += coef;
                    }
                }
            }
        }
    }
    (total / n as f64) as f32
}
