//! Continuity for the pixels no shadow holds, in scenes without a ground plane.
//!
//! A pixel lit in every image and casting no shadow edge (confidence 0,
//! [`super::confidence`]) gets no gradient from the shadow term: its surface stays wherever
//! the start or the previous level left it. On panels in relief the raised parts are such
//! pixels, and they stayed at the start plane behind the whole scene.
//!
//! Between levels, their depths are replaced by the membrane through the held pixels: the
//! camera z-depth `z` solving Laplace's equation `sum over 4-neighbours (z_q - z_p) = 0` on the
//! unheld pixels, with the held pixels' depths fixed and no flux across the image border
//! (solved by successive over-relaxation). It is the smoothest surface (least Dirichlet
//! energy) that agrees with everything the shadows say, and is exact for any plane the held
//! pixels lie on, such as a floor around an object. Unheld pixels with no path to a held one
//! keep their depth. The grid's samples that project into the filled pixels are then set to
//! the signed distance of the solid behind the membrane (inside the bound), exact to the
//! voxel (two distance transforms); all other samples keep their values.

use nalgebra::{Point3, Vector3};

use super::confidence::shadow_confidence;
use super::hits::{camera_rays, hits};
use super::level::{dense_map, grid_from_dense};
use super::{ReconInput, SdfGrid};
use crate::raster::squared_distance;

/// Over-relaxation factor of the membrane solve.
const SOR_OMEGA: f64 = 1.9;
/// Sweeps of the solve (the test below: a plane through a 64 x 64 border is recovered to
/// 1e-9 of its depth range).
const SOR_SWEEPS: usize = 400;
/// Least share of the image that must be unheld, and held, for a fill to be worth it.
const MIN_SHARE: f64 = 0.01;

/// What a fill did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FillStats {
    /// Pixels whose depth came from the membrane.
    pub filled: usize,
    /// Pixels the shadows hold.
    pub held: usize,
}

/// The 4-neighbours of pixel `p` in a `w x h` image (`usize::MAX` past the border).
fn neighbours(p: usize, w: usize, h: usize) -> [usize; 4] {
    let (x, y) = (p % w, p / w);
    let mut n = [usize::MAX; 4];
    if x > 0 {
        n[0] = p - 1;
    }
    if x + 1 < w {
        n[1] = p + 1;
    }
    if y > 0 {
        n[2] = p - w;
    }
    if y + 1 < h {
        n[3] = p + w;
    }
    n
}

/// Solves the discrete Laplace equation for `z` on the `active` pixels, the `fixed` ones held,
/// no flux across the border or into pixels that are neither (SOR, Gauss-Seidel order).
fn solve_membrane(z: &mut [f64], fixed: &[bool], active: &[bool], w: usize, h: usize) {
    for _ in 0..SOR_SWEEPS {
        for p in 0..w * h {
            if !active[p] {
                continue;
            }
            let (mut s, mut k) = (0.0, 0usize);
            for q in neighbours(p, w, h) {
                if q != usize::MAX && (fixed[q] || active[q]) {
                    s += z[q];
                    k += 1;
                }
            }
            if k > 0 {
                z[p] += SOR_OMEGA * (s / k as f64 - z[p]);
            }
        }
    }
}

/// The membrane fill of `g` (module doc), or `None` when too few pixels are unheld or held.
pub(crate) fn fill_unheld(g: &SdfGrid, input: &ReconInput) -> Option<(SdfGrid, FillStats)> {
    let (w, h) = (input.width as usize, input.height as usize);
    let npix = w * h;
    let (cam, rays) = camera_rays(input);
    let cam_from_world = &input.rig.cam_from_world;
    let mut depth: Vec<Option<f64>> = vec![None; npix];
    for hit in hits(g, input, &cam, &rays, None) {
        if hit.on_object {
            depth[hit.pixel as usize] = Some((cam_from_world * Point3::from(Vector3::from(hit.x))).z);
        }
    }
    let conf = shadow_confidence(g, input);
    let held: Vec<bool> = (0..npix).map(|p| conf.values[p] > 0.0 && depth[p].is_some()).collect();
    let n_held = held.iter().filter(|&&b| b).count();
    let free: Vec<bool> = (0..npix).map(|p| !held[p] && rays[p].is_some()).collect();
    let n_free = free.iter().filter(|&&b| b).count();
    if (n_held as f64) < MIN_SHARE * npix as f64 || (n_free as f64) < MIN_SHARE * npix as f64 {
        return None;
    }
    let neighbours = |p: usize| neighbours(p, w, h);
    // Unheld pixels connected to a held one (breadth-first from the held pixels).
    let mut reach = vec![false; npix];
    let mut queue: std::collections::VecDeque<usize> = (0..npix).filter(|&p| held[p]).collect();
    while let Some(p) = queue.pop_front() {
        for q in neighbours(p) {
            if q != usize::MAX && free[q] && !reach[q] {
                reach[q] = true;
                queue.push_back(q);
            }
        }
    }
    let mean_held = (0..npix).filter(|&p| held[p]).filter_map(|p| depth[p]).sum::<f64>() / n_held as f64;
    let mut z: Vec<f64> = (0..npix).map(|p| depth[p].unwrap_or(mean_held)).collect();
    solve_membrane(&mut z, &held, &reach, w, h);
    let filled = reach.iter().filter(|&&b| b).count();
    if filled == 0 {
        return None;
    }

    // The solid behind the membrane in the filled columns, the grid's own solid elsewhere.
    let bound = input.rig.bound?;
    let center = Vector3::from(bound.center);
    let camera = &input.rig.camera;
    let column = |p: [f64; 3]| -> Option<(usize, f64)> {
        let pc = cam_from_world * Point3::from(Vector3::from(p));
        if pc.z <= 0.0 {
            return None;
        }
        let uv = camera.project(&pc)?;
        let (u, v) = (uv.x.round(), uv.y.round());
        if u < 0.0 || v < 0.0 || u >= w as f64 || v >= h as f64 {
            return None;
        }
        let q = v as usize * w + u as usize;
        reach[q].then_some((q, pc.z))
    };
    let cells: Vec<(bool, bool)> = dense_map(g, |p, f| match column(p) {
        Some((q, zc)) => (zc >= z[q] && (Vector3::from(p) - center).norm() <= bound.radius, true),
        None => (f < 0.0, false),
    });
    let occupied: Vec<bool> = cells.iter().map(|c| c.0).collect();
    let empty: Vec<bool> = occupied.iter().map(|o| !o).collect();
    let d_out = squared_distance(&occupied, g.dims);
    let d_in = squared_distance(&empty, g.dims);
    let voxel = g.voxel as f32;
    let band = g.truncation;
    let old = dense_map(g, |_, f| f);
    let dense: Vec<f32> = (0..old.len())
        .map(|i| {
            if !cells[i].1 {
                return old[i];
            }
            let d = if occupied[i] { -(d_in[i].sqrt() - 0.5) } else { d_out[i].sqrt() - 0.5 };
            (d * voxel).clamp(-band, band)
        })
        .collect();
    let grid = grid_from_dense(g.origin, g.voxel, g.dims, &dense, band, &g.frame);
    Some((grid, FillStats { filled, held: n_held }))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A plane is harmonic: fixed on a 64 x 64 image's border, the solve recovers it inside.
    #[test]
    fn membrane_recovers_a_plane_from_its_border() {
        let (w, h) = (64usize, 64usize);
        let plane = |p: usize| 7.0 + 0.01 * (p % w) as f64 - 0.02 * (p / w) as f64;
        let fixed: Vec<bool> =
            (0..w * h).map(|p| p % w == 0 || p % w == w - 1 || p / w == 0 || p / w == h - 1).collect();
        let active: Vec<bool> = fixed.iter().map(|f| !f).collect();
        let mut z: Vec<f64> = (0..w * h).map(|p| if fixed[p] { plane(p) } else { 8.0 }).collect();
        solve_membrane(&mut z, &fixed, &active, w, h);
        let worst = (0..w * h).map(|p| (z[p] - plane(p)).abs()).fold(0.0, f64::max);
        // Depth range 1.9: the error left after the sweeps is below 1e-9 of it.
        assert!(worst < 2e-9, "worst {worst}");
    }
}
