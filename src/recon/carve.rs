//! Shadow carving: a conservative hull of the object from the masks, and its signed distance.
//!
//! Two facts carve space (Savarese et al. 2007, dual form; `docs/recon.md`):
//! - A camera ray through a pixel outside the object's silhouette meets only the ground, so
//!   every point in front of the ground along it is empty.
//! - A ground point seen lit by light j has an empty segment to the light. A point `v` lies on
//!   the segment from its own ground shadow `g_j(v)` (the ground point behind `v` as seen from
//!   the light) to the light, so `v` is empty when the camera sees `g_j(v)` lit.
//!
//! Points whose evidence is unknown (outside the image, hidden by the object from the camera,
//! unsure mask) are kept, so the hull contains the object. Its shadows from the lights are
//! the object's silhouettes seen from the lights: carving is a visual hull from N + 1 views.

use nalgebra::{Point3, Vector3};
use rayon::prelude::*;

use super::ReconInput;
use crate::raster::squared_distance;
use crate::rig::{Ground, Light};

/// Where carving reads "lit": a mask value above this with confidence above
/// [`CARVE_MIN_CONFIDENCE`]. High, since a wrong carve removes object for good.
pub const CARVE_LIT: f32 = 0.8;
/// Minimum confidence for a pixel to carve.
pub const CARVE_MIN_CONFIDENCE: f32 = 0.5;

/// Occupancy of a regular grid of points: `true` where the point may be inside the object.
#[derive(Clone, Debug)]
pub struct Occupancy {
    /// World position of point (0, 0, 0).
    pub origin: [f64; 3],
    /// Spacing, metres.
    pub voxel: f64,
    /// Points per axis.
    pub dims: [usize; 3],
    /// x fastest.
    pub occupied: Vec<bool>,
}

impl Occupancy {
    /// Index of point (i, j, k).
    #[inline]
    pub fn idx(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.dims[0] * (j + self.dims[1] * k)
    }

    /// World position of point (i, j, k).
    pub fn pos(&self, i: usize, j: usize, k: usize) -> [f64; 3] {
        [
            self.origin[0] + self.voxel * i as f64,
            self.origin[1] + self.voxel * j as f64,
            self.origin[2] + self.voxel * k as f64,
        ]
    }

    /// Number of occupied points.
    pub fn count(&self) -> usize {
        self.occupied.iter().filter(|&&o| o).count()
    }
}

/// Bilinear lookup of a per-pixel value; `None` outside the image.
fn sample_bilinear(data: &[f32], w: usize, h: usize, u: f64, v: f64) -> Option<f32> {
    if !(u >= 0.0 && v >= 0.0 && u <= (w - 1) as f64 && v <= (h - 1) as f64) {
        return None;
    }
    let (x0, y0) = ((u.floor() as usize).min(w - 2), (v.floor() as usize).min(h - 2));
    let (fx, fy) = ((u - x0 as f64) as f32, (v - y0 as f64) as f32);
    let at = |x: usize, y: usize| data[y * w + x];
    Some(
        (1.0 - fy) * ((1.0 - fx) * at(x0, y0) + fx * at(x0 + 1, y0))
            + fy * ((1.0 - fx) * at(x0, y0 + 1) + fx * at(x0 + 1, y0 + 1)),
    )
}

/// Nearest-pixel lookup; `None` outside the image.
fn pixel_at(w: usize, h: usize, u: f64, v: f64) -> Option<usize> {
    let (x, y) = (u.round(), v.round());
    if x < 0.0 || y < 0.0 || x >= w as f64 || y >= h as f64 {
        return None;
    }
    Some(y as usize * w + x as usize)
}

/// Carves the grid `origin + voxel * (i, j, k)` (`dims` points) with the silhouette and the
/// masks of `input`. Without a ground plane (no carving fact holds) the start is the part of
/// the bound behind the plane facing the camera at `start_offset` bound radii behind its
/// centre.
pub fn carve(
    input: &ReconInput,
    origin: [f64; 3],
    voxel: f64,
    dims: [usize; 3],
    start_offset: f64,
) -> Occupancy {
    let rig = &input.rig;
    let world_from_cam = rig.cam_from_world.inverse();
    let has_ground = matches!(rig.ground, Ground::Plane { .. }) && rig.has_board;
    if let Some(s) = rig.ground.surface() {
        return carve_over_surface(input, s, origin, voxel, dims);
    }
    let n = dims[0] * dims[1] * dims[2];
    let bound = rig.bound;
    // Without a ground plane no carving fact applies (they are about lit ground points): the
    // start is the half of the bound behind its centre as the camera sees it, a surface that
    // covers every pixel and that the shadows then reshape (see `docs/recon.md`).
    let z_mid = bound
        .map(|b| (rig.cam_from_world * Point3::from(Vector3::from(b.center))).z + start_offset * b.radius);
    let occupied: Vec<bool> = (0..n)
        .into_par_iter()
        .map(|idx| {
            let Some(p) = voxel_in_bound(idx, origin, voxel, dims, bound) else { return false };
            let pw = Vector3::from(p);
            if has_ground && p[2] < 0.0 {
                // Below the board nothing is seen; keep a thin layer so the base is closed.
                return p[2] > -2.0 * voxel;
            }
            let pc = rig.cam_from_world * Point3::from(pw);
            if !has_ground {
                return z_mid.is_none_or(|z| pc.z >= z);
            }
            // Camera evidence: outside the silhouette the ray sees only ground (behind p).
            if outside_silhouette(input, &pc) {
                return false;
            }
            for (j, light) in rig.lights.iter().enumerate() {
                // Ground shadow of p from light j (world frame, plane z = 0).
                let g = match light.transformed(&world_from_cam) {
                    Light::Point { position } => {
                        let lw = Point3::from(position);
                        if lw.z <= p[2] + 1e-9 {
                            continue;
                        }
                        let s = lw.z / (lw.z - p[2]);
                        lw.coords + (pw - lw.coords) * s
                    }
                    Light::Directional { direction } => {
                        let dw = Vector3::from(direction);
                        if dw.z <= 1e-9 {
                            continue;
                        }
                        pw - dw * (p[2] / dw.z)
                    }
                };
                if lit_ground(input, j, &(rig.cam_from_world * Point3::from(g))) {
                    return false;
                }
            }
            true
        })
        .collect();
    Occupancy { origin, voxel, dims, occupied }
}

/// The centre of voxel `idx` (x fastest), world frame, when it is inside the bound.
fn voxel_in_bound(
    idx: usize,
    origin: [f64; 3],
    voxel: f64,
    dims: [usize; 3],
    bound: Option<crate::rig::Bound>,
) -> Option<[f64; 3]> {
    let (i, j, k) = (idx % dims[0], (idx / dims[0]) % dims[1], idx / (dims[0] * dims[1]));
    let p = [origin[0] + voxel * i as f64, origin[1] + voxel * j as f64, origin[2] + voxel * k as f64];
    match bound {
        Some(b) if (Vector3::from(p) - Vector3::from(b.center)).norm() > b.radius => None,
        _ => Some(p),
    }
}

/// The camera sees `pc` (camera frame) outside the object's silhouette.
fn outside_silhouette(input: &ReconInput, pc: &Point3<f64>) -> bool {
    let (w, h) = (input.width as usize, input.height as usize);
    let (Some(sil), Some(uv)) = (&input.silhouette, input.rig.camera.project(pc)) else { return false };
    pixel_at(w, h, uv.x, uv.y).is_some_and(|q| !sil[q])
}

/// The ground point `gc` (camera frame) is seen as ground, not object, and lit by light `j`
/// with enough confidence: whatever casts its shadow there is not in the way.
fn lit_ground(input: &ReconInput, j: usize, gc: &Point3<f64>) -> bool {
    let (w, h) = (input.width as usize, input.height as usize);
    let Some(uv) = input.rig.camera.project(gc) else { return false };
    let Some(q) = pixel_at(w, h, uv.x, uv.y) else { return false };
    // The camera must see the ground there, not the object.
    if input.silhouette.as_ref().is_none_or(|s| s[q]) {
        return false;
    }
    let m = sample_bilinear(&input.masks[j], w, h, uv.x, uv.y).unwrap_or(0.0);
    let c = input.confidence.as_ref().map_or(1.0, |c| c[j][q]);
    m > CARVE_LIT && c >= CARVE_MIN_CONFIDENCE
}

/// [`carve`] over a known surface ([`crate::ground`]): the same two facts, with "below the
/// board" read as "behind the ground the camera sees" and a point's ground shadow found by
/// marching its light ray, past the point, over the heights the ground spans. Nothing behind
/// the ground is kept (no slab as under the board: export has no clip to cut it), so the
/// hull's base is the ground itself.
fn carve_over_surface(
    input: &ReconInput,
    surface: &crate::ground::GroundSurface,
    origin: [f64; 3],
    voxel: f64,
    dims: [usize; 3],
) -> Occupancy {
    let rig = &input.rig;
    let world_from_cam = rig.cam_from_world.inverse();
    let lights_world: Vec<Light> = rig.lights.iter().map(|l| l.transformed(&world_from_cam)).collect();
    let [z_lo, z_hi] = surface.z_range_world;
    // Past the lowest ground point by a voxel, so a ray grazing it still crosses.
    let z_end = z_lo - voxel;
    let n = dims[0] * dims[1] * dims[2];
    let bound = rig.bound;
    let occupied: Vec<bool> = (0..n)
        .into_par_iter()
        .map(|idx| {
            let Some(p) = voxel_in_bound(idx, origin, voxel, dims, bound) else { return false };
            let pw = Vector3::from(p);
            if p[2] < z_end {
                return false;
            }
            let pc = (rig.cam_from_world * Point3::from(pw)).coords;
            if surface.behind_m(&pc).is_some_and(|b| b > 0.0) {
                return false;
            }
            if outside_silhouette(input, &Point3::from(pc)) {
                return false;
            }
            for (j, light) in lights_world.iter().enumerate() {
                // Unit direction of the light ray past p, away from the light.
                let u = match light {
                    Light::Point { position } => {
                        let away = pw - Vector3::from(*position);
                        let len = away.norm();
                        if len < 1e-12 {
                            continue;
                        }
                        away / len
                    }
                    Light::Directional { direction } => -Vector3::from(*direction).normalize(),
                };
                if u.z >= -1e-9 {
                    continue;
                }
                // The stretch of the ray between the heights z_hi and z_end.
                let s0 = ((z_hi - p[2]) / u.z).max(0.0);
                let s1 = (z_end - p[2]) / u.z;
                if s1 <= s0 {
                    continue;
                }
                let (a, b) = (pw + u * s0, pw + u * s1);
                let to_cam = |x: Vector3<f64>| (rig.cam_from_world * Point3::from(x)).coords;
                let steps = ((s1 - s0) / (0.5 * voxel)).ceil().clamp(1.0, 256.0) as usize;
                let Some(gc) = surface.first_behind(&to_cam(a), &to_cam(b), steps) else { continue };
                if lit_ground(input, j, &Point3::from(gc)) {
                    return false;
                }
            }
            true
        })
        .collect();
    Occupancy { origin, voxel, dims, occupied }
}

/// Signed distance (metres, negative inside) of an occupancy grid, from exact Euclidean
/// distance transforms of both sides; the surface sits half a voxel between them.
pub fn signed_distance(occ: &Occupancy) -> Vec<f32> {
    let inside = squared_distance(&occ.occupied, occ.dims);
    let empty: Vec<bool> = occ.occupied.iter().map(|&o| !o).collect();
    let outside = squared_distance(&empty, occ.dims);
    let h = occ.voxel as f32;
    occ.occupied
        .iter()
        .zip(inside.iter().zip(&outside))
        .map(|(&o, (&di, &de))| if o { -(de.sqrt() - 0.5) * h } else { (di.sqrt() - 0.5) * h })
        .collect()
}
