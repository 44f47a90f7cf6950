//! Which pixels the shadows constrained: the per-pixel confidence of the reconstruction.
//!
//! A pixel's surface point `x` is held by the shadows in two ways:
//! - it is **in shadow** in some image: the shadow ray from `x` must meet an occluder, so
//!   moving `x` (or the occluder) changes a predicted visibility;
//! - it **casts** a shadow edge in some image: for a shadowed pixel next to a lit one (an
//!   edge of mask `j`), the ray from its point toward light `j` grazes the occluder, and the
//!   point where it enters the occluder is where the shadow's outline is decided. When the
//!   camera sees that point, its pixel is held by that edge.
//!
//! Every other pixel (lit in every image and casting no edge) carries no information from the
//! shadows: its depth comes from its neighbours through the smoothness prior, from the start
//! surface, or, with `cues` including shading, from the photos' shading. The confidence is
//! the number of lights that hold the pixel, divided by [`FULL_CONFIDENCE_LIGHTS`] and capped
//! at 1; 0 where no light does or no surface is seen.

use std::path::Path;

use nalgebra::{Point3, Vector3};
use rayon::prelude::*;

use super::hits::{camera_rays, hits, lights_in_world};
use super::render::first_hit;
use super::{ReconInput, SdfGrid};
use crate::capture::image_io;

/// Lights holding a pixel at which its confidence is 1. Two: one shadow can be explained by a
/// wrong occluder as well as by a wrong receiver; two independent ones pin the point.
pub const FULL_CONFIDENCE_LIGHTS: f32 = 2.0;

/// A mask value below this is shadow.
const SHADOW: f32 = 0.5;

/// Shadow rays start this many voxels off their surface point (the field's own zero crossing
/// would stop them at once).
const START_VOXELS: f64 = 2.0;

/// A ray's entry into the occluder counts as the camera's visible point when the two are
/// within this many voxels.
const SEEN_VOXELS: f64 = 2.0;

/// The confidence file of a result folder: 8-bit grey, 255 = held by
/// [`FULL_CONFIDENCE_LIGHTS`] or more lights.
pub const CONFIDENCE_PNG: &str = "confidence.png";

/// Per-pixel confidence, row-major, values in [0, 1].
#[derive(Clone, Debug, PartialEq)]
pub struct ConfidenceMap {
    /// Width, px.
    pub width: u32,
    /// Height, px.
    pub height: u32,
    /// One value per pixel.
    pub values: Vec<f32>,
}

impl ConfidenceMap {
    /// Writes the map as an 8-bit PNG (atomically).
    pub fn write_png(&self, path: &Path) -> std::io::Result<()> {
        let bytes: Vec<u8> = self.values.iter().map(|c| (255.0 * c.clamp(0.0, 1.0)).round() as u8).collect();
        image_io::write_png8(path, self.width, self.height, 1, &bytes)
    }

    /// Reads a map written by [`ConfidenceMap::write_png`].
    pub fn read_png(path: &Path) -> Result<Self, crate::capture::CaptureError> {
        let img = image_io::load_linear(path, crate::capture::config::Encoding::Linear)?;
        let values = img.data.chunks(img.channels as usize).map(|c| c[0]).collect();
        Ok(ConfidenceMap { width: img.width, height: img.height, values })
    }
}

/// The confidence of `grid`'s surface: per pixel the share of [`FULL_CONFIDENCE_LIGHTS`]
/// lights that hold its visible point (module doc). Ground pixels of a capture with a ground
/// plane get 0: the ground is not reconstructed.
pub fn shadow_confidence(grid: &SdfGrid, input: &ReconInput) -> ConfidenceMap {
    let (w, h) = (input.width as usize, input.height as usize);
    let npix = w * h;
    let (cam, rays) = camera_rays(input);
    let mut seen: Vec<Option<Vector3<f64>>> = vec![None; npix];
    for hit in hits(grid, input, &cam, &rays, None) {
        if hit.on_object {
            seen[hit.pixel as usize] = Some(Vector3::from(hit.x));
        }
    }
    let lights = lights_in_world(&input.rig);
    let step = 0.5 * grid.voxel;
    let cam_from_world = &input.rig.cam_from_world;
    let camera = &input.rig.camera;
    let per_light: Vec<Vec<bool>> = input
        .masks
        .par_iter()
        .zip(&lights)
        .map(|(mask, light)| {
            let mut held = vec![false; npix];
            for p in 0..npix {
                if mask[p] >= SHADOW {
                    continue;
                }
                held[p] = seen[p].is_some();
                let (x, y) = (p % w, p / w);
                let lit_next = [(0i64, -1i64), (0, 1), (-1, 0), (1, 0)].iter().any(|(dx, dy)| {
                    let (a, b) = (x as i64 + dx, y as i64 + dy);
                    a >= 0
                        && b >= 0
                        && (a as usize) < w
                        && (b as usize) < h
                        && mask[b as usize * w + a as usize] >= SHADOW
                });
                // The edge's start point: the object's visible point, or with a ground plane
                // the ground's (shadows on the board are cast by the object too).
                let start = seen[p].or_else(|| ground_point(input, &cam, rays[p].as_ref()));
                let (true, Some(xp)) = (lit_next, start) else { continue };
                let (l, dist) = light.toward(&xp);
                let o = xp + l * (START_VOXELS * grid.voxel);
                let Some(t) = first_hit(grid, [o.x, o.y, o.z], [l.x, l.y, l.z], step, dist) else { continue };
                let entry = o + l * t;
                let Some(uv) = camera.project(&(cam_from_world * Point3::from(entry))) else { continue };
                let (qu, qv) = (uv.x.round(), uv.y.round());
                if qu < 0.0 || qv < 0.0 || qu >= w as f64 || qv >= h as f64 {
                    continue;
                }
                let q = qv as usize * w + qu as usize;
                if seen[q].is_some_and(|s| (s - entry).norm() <= SEEN_VOXELS * grid.voxel) {
                    held[q] = true;
                }
            }
            held
        })
        .collect();
    let values = (0..npix)
        .map(|p| {
            if seen[p].is_none() {
                return 0.0;
            }
            let n = per_light.iter().filter(|h| h[p]).count() as f32;
            (n / FULL_CONFIDENCE_LIGHTS).min(1.0)
        })
        .collect();
    ConfidenceMap { width: input.width, height: input.height, values }
}

/// The ground point seen through `ray` (the board's z = 0, or the known surface), with a
/// known ground; else none.
fn ground_point(input: &ReconInput, cam: &Vector3<f64>, ray: Option<&Vector3<f64>>) -> Option<Vector3<f64>> {
    let d = ray?;
    if input.rig.ground.surface().is_some() {
        return super::hits::ground_t(&input.rig, cam, d).map(|t| cam + d * t);
    }
    if !super::hits::world_ground(&input.rig) || d.z > -1e-12 {
        return None;
    }
    let t = -cam.z / d.z;
    (t > 0.0).then(|| cam + d * t)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::{CameraModel, Pose};
    use crate::rig::{Ground, Light, Rig};
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};

    /// A box standing on a floor that fills the view, seen from above, one light to the side:
    /// the box's top is lit and casts the shadow's far edge, the floor in the shadow is held,
    /// and the lit floor away from the shadow is not.
    #[test]
    fn shadowed_and_casting_pixels_are_held() {
        let (w, h) = (64u32, 64u32);
        let camera = CameraModel::pinhole(w, h, 64.0, 64.0, 31.5, 31.5);
        // Camera 4 units above the world origin looking down -z (world = board-like frame).
        let cam_from_world: Pose = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 4.0),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
        );
        // The field: a floor slab below z = 0 and a box |x|,|y| < 0.3, z < 0.6.
        let sdf = |p: [f64; 3]| -> f32 {
            let floor = p[2];
            let q = [p[0].abs() - 0.3, p[1].abs() - 0.3, p[2] - 0.6];
            let outside = Vector3::new(q[0].max(0.0), q[1].max(0.0), q[2].max(0.0)).norm();
            let inside = q[0].max(q[1]).max(q[2]).min(0.0);
            floor.min(outside + inside) as f32
        };
        let grid = SdfGrid::from_fn([-2.0, -2.0, -0.5], 4.0 / 96.0, [97, 97, 40], 0.3, "world", sdf);
        // Light at -x, 45 degrees up: the shadow falls on the floor at +x beside the box.
        let light_world = Vector3::new(-20.0, 0.0, 20.0);
        let light_cam = cam_from_world * Point3::from(light_world);
        let rig = Rig {
            camera: camera.clone(),
            cam_from_world,
            lights: vec![Light::Point { position: [light_cam.x, light_cam.y, light_cam.z] }],
            has_board: false,
            ground: Ground::None,
            bound: None,
        };
        // The mask from the field itself: shadowed where the ray to the light meets the box.
        let probe = ReconInput {
            rig: rig.clone(),
            width: w,
            height: h,
            masks: vec![vec![1.0; (w * h) as usize]],
            confidence: None,
            silhouette: None,
            shading: None,
        };
        let (cam, rays) = camera_rays(&probe);
        let mut mask = vec![1.0f32; (w * h) as usize];
        for hit in hits(&grid, &probe, &cam, &rays, None) {
            let x = Vector3::from(hit.x);
            let (l, dist) = ((light_world - x).normalize(), (light_world - x).norm());
            let o = x + l * (2.0 * grid.voxel);
            if first_hit(&grid, [o.x, o.y, o.z], [l.x, l.y, l.z], grid.voxel * 0.5, dist).is_some() {
                mask[hit.pixel as usize] = 0.0;
            }
        }
        let input = ReconInput { masks: vec![mask.clone()], ..probe };
        let c = shadow_confidence(&grid, &input).values;
        let px = |x: f64, y: f64| {
            let uv = camera.project(&(cam_from_world * Point3::new(x, y, 0.0))).unwrap();
            uv.y.round() as usize * w as usize + uv.x.round() as usize
        };
        // In the shadow (floor just past the box on the far side from the light).
        let in_shadow = px(0.5, 0.0);
        assert_eq!(mask[in_shadow], 0.0, "the probe point must be shadowed");
        assert!(c[in_shadow] > 0.0);
        // Lit floor far from the shadow: not held.
        assert_eq!(c[px(-1.5, 1.5)], 0.0);
        // The box top's edge toward the shadow casts it: some pixel on the box top is held.
        let top_held = (0..(w * h) as usize).filter(|&p| c[p] > 0.0 && mask[p] == 1.0).count();
        assert!(top_held > 0, "no caster found");
        assert!(c.iter().all(|v| v.is_finite() && (0.0..=1.0).contains(v)));
    }
}
