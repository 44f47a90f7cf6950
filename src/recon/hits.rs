//! What the camera sees: the visible point of each pixel (object, known ground or learned
//! floor), the silhouette pixels that see both, the samples no camera ray observes, and the
//! lights in the world frame.

use nalgebra::{Point3, Vector3};
use rayon::prelude::*;

use super::grid::BLOCK3;
use super::shading::{self, NormalKind};
use super::{floor, render, ReconInput, SdfGrid};
use crate::rig::{Ground, Rig};

/// The visible point of one pixel.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Hit {
    pub(crate) pixel: u32,
    pub(crate) x: [f64; 3],
    pub(crate) on_object: bool,
    /// Set on silhouette pixels: the pixel sees both the object and the ground.
    pub(crate) edge: Option<Edge>,
}

/// A pixel on the object's outline over the ground (`docs/recon.md`, silhouette pixels).
/// Its visibility is the area-weighted blend `a V(object point) + (1 - a) V(ground point)`,
/// with the object's share of the pixel `a = clamp(1/2 - f_min / w, 0, 1)`: `f_min` the
/// field's minimum along the camera ray near the outline (> 0: the ray passes outside,
/// < 0: it cuts through) and `w` the pixel's width at that depth. `a` depends on the grid
/// through `f_min` (the envelope theorem: d f_min / d theta = d f / d theta at the minimum),
/// so the outline's position gets gradient from the pixels it half covers.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Edge {
    /// The other visible point (the ground for an object hit, the object for a ground hit).
    pub(crate) other: [f64; 3],
    /// Object share of the pixel.
    pub(crate) a: f32,
    /// Where the camera ray passes closest to the surface.
    pub(crate) x_min: [f64; 3],
    /// 1 / pixel width at `x_min`.
    pub(crate) inv_w: f32,
}

/// World-frame camera rays of all pixels (pixel centres), with the camera centre.
pub(crate) fn camera_rays(input: &ReconInput) -> (Vector3<f64>, Vec<Option<Vector3<f64>>>) {
    let rig = &input.rig;
    let world_from_cam = rig.cam_from_world.inverse();
    let center = world_from_cam * Point3::origin();
    let w = input.width as usize;
    let rays = (0..(input.width * input.height) as usize)
        .into_par_iter()
        .map(|p| {
            let (u, v) = ((p % w) as f64, (p / w) as f64);
            rig.camera.pixel_ray(u, v).map(|d| world_from_cam.rotation * d)
        })
        .collect();
    (center.coords, rays)
}

/// Whether the world frame has a known ground: the board plane z = 0, or a known surface
/// (`Ground::Surface`, always with a board).
pub(crate) fn world_ground(rig: &Rig) -> bool {
    rig.has_board && rig.ground.is_known()
}

/// Distance along the world ray `cam + t d` (`d` unit, from the camera centre) to the known
/// ground: the plane z = 0, or the surface seen along the ray.
pub(crate) fn ground_t(rig: &Rig, cam: &Vector3<f64>, d: &Vector3<f64>) -> Option<f64> {
    match &rig.ground {
        Ground::Surface(s) => s.point_along(&(rig.cam_from_world.rotation * d)).map(|x| x.norm()),
        _ => (d.z < -1e-12).then(|| -cam.z / d.z),
    }
}

/// The visible point of every pixel: the object, else the ground (z = 0 with a board, else
/// the learned floor `plane` if any).
pub(crate) fn hits(
    grid: &SdfGrid,
    input: &ReconInput,
    cam: &Vector3<f64>,
    rays: &[Option<Vector3<f64>>],
    plane: Option<&floor::Plane>,
) -> Vec<Hit> {
    let ground = world_ground(&input.rig);
    let surface = input.rig.ground.surface().is_some();
    let step = grid.voxel * 0.5;
    let bound = input.rig.bound;
    rays.par_iter()
        .enumerate()
        .filter_map(|(p, d)| {
            let d = (*d)?;
            let t_ground =
                if ground { ground_t(&input.rig, cam, &d) } else { plane.and_then(|pl| pl.hit_t(cam, &d)) };
            let limit = t_ground.unwrap_or(f64::INFINITY);
            let o = [cam.x, cam.y, cam.z];
            let dd = [d.x, d.y, d.z];
            // Only rays that meet the bound can see the object.
            let meets = bound.is_none_or(|b| {
                crate::geom::ray_sphere(
                    &crate::geom::Ray { origin: *cam, dir: d },
                    &Vector3::from(b.center),
                    b.radius,
                )
                .is_some_and(|(_, t1)| t1 > 0.0)
            });
            if let Some(t) = meets.then(|| render::first_hit(grid, o, dd, step, limit)).flatten() {
                let x = cam + d * t;
                return Some(Hit { pixel: p as u32, x: [x.x, x.y, x.z], on_object: true, edge: None });
            }
            let t = t_ground?;
            let x = cam + d * t;
            // On the board plane exactly; a known surface's point is the ray's own.
            let z = if ground && !surface { 0.0 } else { x.z };
            Some(Hit { pixel: p as u32, x: [x.x, x.y, z], on_object: false, edge: None })
        })
        .collect()
}

/// Marks the silhouette pixels of `list` (object hits with a ground neighbour and ground hits
/// with an object neighbour, 4-connected) with their [`Edge`]. Only with a ground plane: the
/// ground is the background the blend needs.
pub(crate) fn add_edges(
    grid: &SdfGrid,
    input: &ReconInput,
    cam: &Vector3<f64>,
    rays: &[Option<Vector3<f64>>],
    list: &mut [Hit],
) {
    if !world_ground(&input.rig) {
        return;
    }
    let (w, h) = (input.width as usize, input.height as usize);
    let mut at = vec![u32::MAX; w * h];
    for (i, hit) in list.iter().enumerate() {
        at[hit.pixel as usize] = i as u32;
    }
    let inv_f = 1.0 / input.rig.camera.fx.max(input.rig.camera.fy);
    let surface = input.rig.ground.surface().is_some();
    let reach = 3.0 * grid.voxel;
    let edges: Vec<Option<Edge>> = list
        .par_iter()
        .map(|hit| {
            let p = hit.pixel as usize;
            let (x, y) = (p % w, p / w);
            let mut other: Option<Hit> = None;
            for (nx, ny) in [(x.wrapping_sub(1), y), (x + 1, y), (x, y.wrapping_sub(1)), (x, y + 1)] {
                if nx >= w || ny >= h {
                    continue;
                }
                let j = at[ny * w + nx];
                if j != u32::MAX && list[j as usize].on_object != hit.on_object {
                    other = Some(list[j as usize]);
                    break;
                }
            }
            let (Some(nb), Some(d)) = (other, rays[p]) else { return None };
            let o = [cam.x, cam.y, cam.z];
            let dd = [d.x, d.y, d.z];
            let t_of = |q: &[f64; 3]| (Vector3::from(*q) - cam).dot(&d);
            let t_ground = ground_t(&input.rig, cam, &d).unwrap_or(f64::INFINITY);
            // Search around the object's depth: this pixel's own hit, or its neighbour's.
            let t_obj = if hit.on_object { t_of(&hit.x) } else { t_of(&nb.x) };
            let (t0, t1) = ((t_obj - reach).max(0.0), (t_obj + reach).min(t_ground));
            if t1 <= t0 {
                return None;
            }
            let c = render::closest_approach(grid, o, dd, t0, t1, 13);
            // A minimum at the window's end is no graze: the field still falls there, toward
            // some other part of the surface, and pulling it down would grow a floater.
            let margin = 0.05 * (t1 - t0);
            if c.t < t0 + margin || c.t > t1 - margin {
                return None;
            }
            let x_min = cam + d * c.t;
            // The pixel's width, but at least a voxel: the grid cannot place an outline finer than
            // that, and a transition narrower than a voxel gives gradient to almost no pixel at
            // the coarse levels. Measured (`umbra bench recon fixtures/chair fixtures/knot`):
            // pixel width alone, chair normal MAE 14.6 deg / knot 20.8; at least a voxel, 14.4 / 21.0
            // with chair depth L1 0.67 % instead of 0.70 %.
            let width = (c.t * inv_f).max(grid.voxel);
            let a = (0.5 - c.f as f64 / width).clamp(0.0, 1.0) as f32;
            if a <= 0.0 || a >= 1.0 {
                return None;
            }
            let other = if hit.on_object {
                if !t_ground.is_finite() {
                    return None;
                }
                let g = cam + d * t_ground;
                [g.x, g.y, if surface { g.z } else { 0.0 }]
            } else {
                // The surface point nearest the ray's closest approach.
                let (f, gf) = grid.eval_grad([x_min.x, x_min.y, x_min.z]);
                let n = Vector3::new(gf[0] as f64, gf[1] as f64, gf[2] as f64);
                let n = if n.norm() > 1e-9 { n.normalize() } else { return None };
                let q = x_min - n * f as f64;
                [q.x, q.y, q.z]
            };
            Some(Edge { other, a, x_min: [x_min.x, x_min.y, x_min.z], inv_w: (1.0 / width) as f32 })
        })
        .collect();
    for (hit, edge) in list.iter_mut().zip(edges) {
        hit.edge = edge;
    }
}

/// Per stored value: true when its sample lies behind the visible surface as the camera sees
/// it (farther along its pixel's ray than the pixel's current hit plus the margin), so no
/// camera ray observes it. The margin is `margin` normal to the surface: along a ray that
/// meets an object hit at angle `theta` to the surface's normal it is `margin / cos(theta)`,
/// at most `stretch` times `margin`; ground hits keep `margin`.
pub(crate) fn hidden_samples(
    g: &SdfGrid,
    input: &ReconInput,
    cam: &Vector3<f64>,
    hits: &[Hit],
    margin: f64,
    stretch: f64,
) -> Vec<bool> {
    let npix = (input.width * input.height) as usize;
    // Per pixel: how far along its ray a sample must lie to be hidden.
    let mut t_hidden = vec![f64::INFINITY; npix];
    for h in hits {
        let to_hit = Vector3::from(h.x) - cam;
        let t = to_hit.norm();
        let mut along = margin;
        if stretch > 1.0 && h.on_object {
            if let Some(n) = shading::unit_normal_at(g, h.x, NormalKind::default()) {
                let cos = (n.dot(&to_hit) / t).abs();
                along = margin * (1.0 / cos.max(1e-6)).min(stretch);
            }
        }
        t_hidden[h.pixel as usize] = t + along;
    }
    let (w, hgt) = (input.width as f64, input.height as f64);
    let mut hidden = vec![false; g.values.len()];
    let per_block: Vec<(usize, Vec<bool>)> = g
        .stored_block_list()
        .par_iter()
        .map(|&(b, s)| {
            let flags = (0..BLOCK3)
                .map(|l| {
                    let [i, j, k] = g.block_sample_ijk(b, l);
                    let p = g.sample_pos(i, j, k);
                    let pc = input.rig.cam_from_world * Point3::from(Vector3::from(p));
                    let Some(uv) = input.rig.camera.project(&pc) else { return false };
                    let (u, v) = (uv.x.round(), uv.y.round());
                    if u < 0.0 || v < 0.0 || u >= w || v >= hgt {
                        // Outside the image: never observed by the camera.
                        return true;
                    }
                    (Vector3::from(p) - cam).norm() > t_hidden[v as usize * input.width as usize + u as usize]
                })
                .collect();
            (s, flags)
        })
        .collect();
    for (s, flags) in per_block {
        hidden[s * BLOCK3..(s + 1) * BLOCK3].copy_from_slice(&flags);
    }
    hidden
}

/// The lights in the world frame.
pub(crate) fn lights_in_world(rig: &Rig) -> Vec<crate::rig::Light> {
    let world_from_cam = rig.cam_from_world.inverse();
    rig.lights.iter().map(|l| l.transformed(&world_from_cam)).collect()
}

#[cfg(test)]
mod tests {
    use nalgebra::Isometry3;

    use super::*;
    use crate::geom::CameraModel;
    use crate::rig::Ground;

    /// Whether the sample at `p` (a grid point) is flagged hidden.
    fn hidden_at(g: &SdfGrid, hidden: &[bool], p: [f64; 3]) -> bool {
        let (b, s) = g
            .stored_block_list()
            .into_iter()
            .find(|&(b, _)| (0..BLOCK3).any(|l| near(g, b, l, p)))
            .expect("a stored sample at p");
        let l = (0..BLOCK3).find(|&l| near(g, b, l, p)).unwrap();
        hidden[s * BLOCK3 + l]
    }

    fn near(g: &SdfGrid, b: usize, l: usize, p: [f64; 3]) -> bool {
        let [i, j, k] = g.block_sample_ijk(b, l);
        let q = g.sample_pos(i, j, k);
        (0..3).all(|c| (q[c] - p[c]).abs() < 1e-9)
    }

    /// The plane z = 0 seen at 80 degrees from its normal, through one pixel that every
    /// sample projects into. Along the ray the margin (3 voxels) reaches only half a voxel
    /// into the solid, so a sample one voxel under the face, 2.39 from the camera against the
    /// hit's 2 + 0.375, counts as hidden; with the margin taken normal to the face (stretch
    /// 4: 1.5 along the ray) it does not, and a cap of 2 (0.75) still hides a sample 2.97
    /// away.
    #[test]
    fn the_hidden_margin_is_taken_normal_to_a_grazing_face() {
        let voxel = 0.125;
        let g = SdfGrid::from_fn([-1.0, -1.0, -1.0], voxel, [16, 16, 16], 4.0, "board", |p| p[2] as f32);
        let theta = 80f64.to_radians();
        let ray = Vector3::new(0.0, theta.sin(), -theta.cos());
        let hit = Point3::origin();
        let eye = hit - 2.0 * ray;
        // One pixel that every point in front of the camera projects into.
        let world_from_cam = Isometry3::face_towards(&eye, &hit, &Vector3::z());
        let input = ReconInput {
            rig: Rig {
                camera: CameraModel::pinhole(1, 1, 1e-3, 1e-3, 0.0, 0.0),
                cam_from_world: world_from_cam.inverse(),
                lights: Vec::new(),
                has_board: false,
                ground: Ground::None,
                bound: None,
            },
            width: 1,
            height: 1,
            masks: Vec::new(),
            confidence: None,
            silhouette: None,
            shading: None,
        };
        let hits = [Hit { pixel: 0, x: [0.0, 0.0, 0.0], on_object: true, edge: None }];
        let margin = 3.0 * voxel;
        let under_face = [0.0, 0.375, -0.125];
        let far_along = [0.0, 0.875, -0.5];
        let along_ray = hidden_samples(&g, &input, &eye.coords, &hits, margin, 1.0);
        assert!(hidden_at(&g, &along_ray, under_face));
        let normal = hidden_samples(&g, &input, &eye.coords, &hits, margin, 4.0);
        assert!(!hidden_at(&g, &normal, under_face));
        assert!(!hidden_at(&g, &normal, far_along));
        // Capped at twice the margin: the far sample is hidden again, the near one is not.
        let capped = hidden_samples(&g, &input, &eye.coords, &hits, margin, 2.0);
        assert!(hidden_at(&g, &capped, far_along));
        assert!(!hidden_at(&g, &capped, under_face));
        // A ground hit keeps the margin along the ray.
        let ground = [Hit { on_object: false, ..hits[0] }];
        assert!(hidden_at(&g, &hidden_samples(&g, &input, &eye.coords, &ground, margin, 4.0), under_face));
    }
}
