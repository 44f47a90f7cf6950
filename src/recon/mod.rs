//! Reconstruction: the object's signed distance field from shadow-ray supervision.
//!
//! Pipeline (`docs/recon.md` has the maths and the measured trade-offs):
//! 1. Shadow carving ([`carve`]) gives a conservative hull; its signed distance transform is
//!    the initial SDF and its blocks are the active region of a sparse grid ([`grid`]).
//! 2. Per step, camera rays find the visible point of each pixel (object or analytic ground);
//!    a batch of (pixel, light) shadow rays renders visibility NeuS-style ([`render`]);
//!    a Huber loss against the masks, eikonal and smoothness terms drive Adam on the grid
//!    values. Rays that cannot meet the bound are never traced.
//! 3. Coarse to fine: the grid is resampled at twice the resolution and optimised again.
//!
//! Deterministic for a seed: batches come from a seeded generator, and gradients are summed
//! from a fixed number of chunks in a fixed order, whatever the thread count.

pub mod carve;
pub mod checkpoint;
pub mod floor;
pub mod grid;
pub mod input;
pub mod render;

use std::time::Instant;

use nalgebra::{Point3, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use thiserror::Error;

pub use grid::SdfGrid;

use crate::rig::{Ground, Rig};
use grid::{ABSENT_INSIDE, ABSENT_OUTSIDE, BLOCK, BLOCK3};
use render::{Opacity, RaySample};

/// Errors of the reconstruction.
#[derive(Debug, Error)]
pub enum ReconError {
    /// Inputs that cannot be reconstructed from.
    #[error("reconstruction input: {0}")]
    Input(String),
    /// A loss or gradient became NaN or infinite.
    #[error(
        "step {step}: the {term} became {value} (not finite); lower the learning rate or check the masks"
    )]
    NotFinite {
        /// Optimisation step.
        step: usize,
        /// Which term.
        term: &'static str,
        /// The value.
        value: f32,
    },
    /// A checkpoint that does not belong to this run.
    #[error("cannot resume: {0}")]
    Resume(String),
    /// Carving removed everything.
    #[error("shadow carving left no occupied voxel: the masks, lights or bound disagree (is the [object] bound right?)")]
    EmptyHull,
}

/// What the reconstruction needs: the rig and one mask per light, all of the fixed view.
#[derive(Clone, Debug)]
pub struct ReconInput {
    /// Calibrated rig (world frame = board frame when it has a board).
    pub rig: Rig,
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Per light, per pixel: 1 lit, 0 shadow (soft values allowed).
    pub masks: Vec<Vec<f32>>,
    /// Per light, per pixel confidence in [0, 1]; `None`: all 1.
    pub confidence: Option<Vec<Vec<f32>>>,
    /// Per pixel: true where the object may be seen (generous); `None`: unknown.
    pub silhouette: Option<Vec<bool>>,
}

/// Settings of the reconstruction.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReconConfig {
    /// Grid samples along the longest axis at each level, coarse to fine.
    pub levels: Vec<usize>,
    /// Optimisation steps at each level.
    pub steps: Vec<usize>,
    /// Shadow rays per step.
    pub batch: usize,
    /// Adam learning rate in voxels per step (scaled by the level's voxel size).
    pub lr_voxels: f32,
    /// Sharpness `s` at the start and end of each level, in 1/voxel.
    pub sharpness_voxels: (f32, f32),
    /// Samples per voxel along shadow rays.
    pub samples_per_voxel: f32,
    /// Eikonal weight.
    pub w_eikonal: f32,
    /// Laplacian smoothness weight.
    pub w_smooth: f32,
    /// Weight of shadow rays that start on the object (ground rays weigh 1).
    pub w_object_rays: f32,
    /// Huber transition, in visibility units (ShadowNeuS: 0.1).
    pub huber_beta: f32,
    /// Seed of the batch sampler.
    pub seed: u64,
    /// Steps between camera-ray updates.
    pub rehit_every: usize,
    /// Let shadow rays that start on the object move their start point (implicit
    /// differentiation of the camera hit).
    pub surface_gradient: bool,
    /// Weight of the minimal-volume prior: pushes the surface inward wherever no shadow
    /// holds it, so space that no camera ray or visible shadow observes ends up empty
    /// instead of keeping the carved hull there. Given for a bound of radius
    /// [`SHRINK_REFERENCE_RADIUS_M`] and scaled by reference / radius, since the data terms'
    /// gradients scale as 1 / length: without that, the same scene in millimetres had a prior
    /// 1000 times stronger (depth L1 2.14 % against 1.65 % of the diameter; docs/stability.md).
    pub w_shrink: f32,
    /// A sample counts as hidden from the camera when it lies this many voxels behind the
    /// visible surface. Measured on fixtures/chair: 2 erodes the back of the thin legs
    /// (4.5 % of object pixels lost), 4 leaves hull remnants (Chamfer 1.9 mm vs 1.5 mm at 3).
    pub hidden_margin_voxels: f64,
    /// Keep the field at or above the carved hull's signed distance. The hull contains the
    /// object, so the object's SDF is at least the hull's everywhere: a hard constraint.
    pub hull_constraint: bool,
    /// Without a ground plane: the initial surface faces the camera this many bound radii
    /// behind the bound's centre (negative: in front).
    pub start_offset: f64,
    /// Blend the visibility of silhouette pixels by the object's share of the pixel, so the
    /// outline gets gradient ([`Edge`]). Only with a ground plane.
    #[serde(default = "default_true")]
    pub silhouette_blend: bool,
    /// Image downsampling factor at each level. The masks are box-filtered over k x k
    /// pixels, so a coarse grid fits soft shadows it can represent, and each camera-ray
    /// update costs 1 / k^2. Empty: chosen per level by [`auto_image_scale`].
    #[serde(default)]
    pub image_scales: Vec<usize>,
    /// Without a ground plane: before each level after the first, rebuild the columns of the
    /// pixels lit in every image (which no shadow moves) as the dominant plane of the
    /// shadowed ones ([`floor`]).
    #[serde(default = "default_true")]
    pub floor_plane: bool,
    /// RANSAC inlier distance of the floor plane, in bound radii.
    #[serde(default = "default_floor_tol")]
    pub floor_tol: f64,
    /// Share of the image the floor plane must explain (inliers plus stale pixels).
    #[serde(default = "default_floor_share")]
    pub floor_min_share: f64,
    /// Learning rate of the floor plane relative to the grid's (0: the plane stays where
    /// each level's fit put it). Measured on cactus (`docs/recon.md`): 0, 0.1, 0.3, 1 gave
    /// nMZE 0.0137 / 0.0146 / 0.0148 / 0.0158, normal MAE 14.3 / 14.1 / 13.9 / 14.3 deg.
    #[serde(default = "default_floor_lr")]
    pub floor_lr: f64,
    /// Set the floor plane's normal on the camera's optical axis when the fitted one is
    /// within [`floor::SNAP_TO_AXIS_DEG`] of it (only its distance is then learned), as in
    /// DeepShadow's scenes, whose floor faces the camera; a floor farther off keeps its fitted
    /// normal. Either way the tilt is learned only when this is off.
    #[serde(default = "default_true")]
    pub floor_view_normal: bool,
}

fn default_floor_lr() -> f64 {
    0.3
}

fn default_floor_tol() -> f64 {
    0.02
}

fn default_floor_share() -> f64 {
    0.4
}

fn default_true() -> bool {
    true
}

impl Default for ReconConfig {
    fn default() -> Self {
        Self {
            levels: vec![48, 96],
            steps: vec![150, 150],
            batch: 16384,
            lr_voxels: 0.15,
            sharpness_voxels: (3.0, 8.0),
            samples_per_voxel: 2.0,
            w_eikonal: 0.05,
            w_smooth: 0.02,
            w_object_rays: 0.5,
            huber_beta: 0.1,
            seed: 1,
            rehit_every: 10,
            surface_gradient: true,
            hull_constraint: true,
            w_shrink: 200.0,
            hidden_margin_voxels: 3.0,
            start_offset: 0.0,
            silhouette_blend: true,
            image_scales: Vec::new(),
            floor_plane: true,
            floor_tol: default_floor_tol(),
            floor_min_share: default_floor_share(),
            floor_lr: default_floor_lr(),
            floor_view_normal: true,
        }
    }
}

/// One row of the loss log.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LogRow {
    /// Level index.
    pub level: usize,
    /// Global step.
    pub step: usize,
    /// Seconds since the start.
    pub seconds: f64,
    /// Shadow (Huber) loss.
    pub shadow: f32,
    /// Eikonal loss.
    pub eikonal: f32,
    /// Smoothness loss.
    pub smooth: f32,
    /// Fraction of batch rays whose rendered visibility agrees with the mask (0.5 threshold).
    pub agreement: f32,
}

/// The result of the reconstruction.
#[derive(Clone, Debug)]
pub struct ReconOutput {
    /// Final SDF (world frame).
    pub grid: SdfGrid,
    /// Grid right after carving at the finest level (the baseline).
    pub carved: SdfGrid,
    /// Loss log.
    pub log: Vec<LogRow>,
}

pub use crate::rng::SplitMix64;

/// The bound radius [`ReconConfig::w_shrink`] is given for: fixtures/chair's, where it was
/// tuned (so results there are unchanged by the scaling).
pub const SHRINK_REFERENCE_RADIUS_M: f64 = 0.08083316151184487;

/// One gradient chunk's sums: grid gradient, weighted loss, agreeing rays, weight, and the
/// floor plane's gradient.
type ChunkSums = (Vec<f32>, f64, usize, f64, [f64; 3]);

/// Number of gradient chunks: fixed, so sums do not depend on the thread count.
const CHUNKS: usize = 16;

/// The visible point of one pixel.
#[derive(Clone, Copy, Debug)]
struct Hit {
    pixel: u32,
    x: [f64; 3],
    on_object: bool,
    /// Set on silhouette pixels: the pixel sees both the object and the ground.
    edge: Option<Edge>,
}

/// A pixel on the object's outline over the ground (`docs/recon.md`, silhouette pixels).
/// Its visibility is the area-weighted blend `a V(object point) + (1 - a) V(ground point)`,
/// with the object's share of the pixel `a = clamp(1/2 - f_min / w, 0, 1)`: `f_min` the
/// field's minimum along the camera ray near the outline (> 0: the ray passes outside,
/// < 0: it cuts through) and `w` the pixel's width at that depth. `a` depends on the grid
/// through `f_min` (the envelope theorem: d f_min / d theta = d f / d theta at the minimum),
/// so the outline's position gets gradient from the pixels it half covers.
#[derive(Clone, Copy, Debug)]
struct Edge {
    /// The other visible point (the ground for an object hit, the object for a ground hit).
    other: [f64; 3],
    /// Object share of the pixel.
    a: f32,
    /// Where the camera ray passes closest to the surface.
    x_min: [f64; 3],
    /// 1 / pixel width at `x_min`.
    inv_w: f32,
}

/// The input seen at 1 / `k` of the resolution: pixel (u, v) covers the full-resolution
/// pixels k u .. k u + k - 1 (a partial last row or column is dropped), its ray passes
/// through their centre, its mask and confidence are their means, its silhouette their union.
/// The camera keeps its distortion (in normalised coordinates) with `f / k` and
/// `c' = (c - (k - 1) / 2) / k`.
pub fn downsample_input(input: &ReconInput, k: usize) -> ReconInput {
    let k = k.max(1);
    let (w, h) = (input.width as usize, input.height as usize);
    let (wd, hd) = ((w / k).max(1), (h / k).max(1));
    let mut rig = input.rig.clone();
    let c = &mut rig.camera;
    let kf = k as f64;
    c.fx /= kf;
    c.fy /= kf;
    c.cx = (c.cx - (kf - 1.0) / 2.0) / kf;
    c.cy = (c.cy - (kf - 1.0) / 2.0) / kf;
    c.width = wd as u32;
    c.height = hd as u32;
    let box_mean = |src: &[f32]| -> Vec<f32> {
        (0..wd * hd)
            .map(|p| {
                let (u, v) = (p % wd, p / wd);
                let mut sum = 0.0f32;
                for y in v * k..(v * k + k).min(h) {
                    for x in u * k..(u * k + k).min(w) {
                        sum += src[y * w + x];
                    }
                }
                sum / (k * k) as f32
            })
            .collect()
    };
    let silhouette = input.silhouette.as_ref().map(|s| {
        (0..wd * hd)
            .map(|p| {
                let (u, v) = (p % wd, p / wd);
                (v * k..(v * k + k).min(h)).any(|y| (u * k..(u * k + k).min(w)).any(|x| s[y * w + x]))
            })
            .collect()
    });
    ReconInput {
        rig,
        width: wd as u32,
        height: hd as u32,
        masks: input.masks.par_iter().map(|m| box_mean(m)).collect(),
        confidence: input.confidence.as_ref().map(|cs| cs.par_iter().map(|c| box_mean(c)).collect()),
        silhouette,
    }
}

/// Image downsampling for a level of voxel size `voxel`: about one image pixel per 1.5
/// voxels (rounded), with a ground plane; none without. Measured (`umbra recon CAPTURE
/// --gt-masks --set image_scales=[..]`, depth L1 / normal MAE / Chamfer; `docs/recon.md`):
/// the rendered 512 x 512 chair (5.6 and 2.8 px per voxel) [4, 2] against [1, 1]: 1.08 mm /
/// 14.1 deg / 1.45 mm against 1.20 / 15.0 / 1.50, 13 % faster; fixtures/chair (2.8, 1.4 px)
/// [2, 1]: 1.04 / 14.0 / 1.50 against 1.08 / 14.4 / 1.50; fixtures/knot (1.6, 0.8 px) [2, 1]
/// was worse (2.05 mm against 1.81), so 1.6 px per voxel rounds to 1. DeepShadow's scenes
/// (no ground, 4 / 2 / 1 px per voxel) were worse with [2, 1, 1] and [4, 2, 1] (cactus nMZE
/// 0.086 -> 0.102 / 0.110, sine_surface 0.026 -> 0.032 / 0.042).
pub fn auto_image_scale(input: &ReconInput, bound: &crate::rig::Bound, voxel: f64) -> usize {
    if !world_ground(&input.rig) {
        return 1;
    }
    let cam = input.rig.cam_from_world.inverse() * Point3::origin();
    let dist = (Vector3::from(bound.center) - cam.coords).norm();
    if dist <= 0.0 || !dist.is_finite() {
        return 1;
    }
    let px_per_voxel = voxel * input.rig.camera.fx.max(input.rig.camera.fy) / dist;
    ((px_per_voxel / 1.5).round() as usize).clamp(1, 8)
}

/// World-frame camera rays of all pixels (pixel centres), with the camera centre.
fn camera_rays(input: &ReconInput) -> (Vector3<f64>, Vec<Option<Vector3<f64>>>) {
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

/// The ground plane in the world frame: z = 0 for a board, or none.
fn world_ground(rig: &Rig) -> bool {
    rig.has_board && matches!(rig.ground, Ground::Plane { .. })
}

/// The visible point of every pixel: the object, else the ground (z = 0 with a board, else
/// the learned floor `plane` if any).
fn hits(
    grid: &SdfGrid,
    input: &ReconInput,
    cam: &Vector3<f64>,
    rays: &[Option<Vector3<f64>>],
    plane: Option<&floor::Plane>,
) -> Vec<Hit> {
    let ground = world_ground(&input.rig);
    let step = grid.voxel * 0.5;
    let bound = input.rig.bound;
    rays.par_iter()
        .enumerate()
        .filter_map(|(p, d)| {
            let d = (*d)?;
            let t_ground = if ground {
                (d.z < -1e-12).then(|| -cam.z / d.z)
            } else {
                plane.and_then(|pl| pl.hit_t(cam, &d))
            };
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
            let z = if ground { 0.0 } else { x.z };
            Some(Hit { pixel: p as u32, x: [x.x, x.y, z], on_object: false, edge: None })
        })
        .collect()
}

/// Marks the silhouette pixels of `list` (object hits with a ground neighbour and ground hits
/// with an object neighbour, 4-connected) with their [`Edge`]. Only with a ground plane: the
/// ground is the background the blend needs.
fn add_edges(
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
            let t_ground = if d.z < -1e-12 { -cam.z / d.z } else { f64::INFINITY };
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
                [g.x, g.y, 0.0]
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

/// Builds the sparse grid from dense samples: blocks with any sample below `band` are stored.
fn grid_from_dense(
    origin: [f64; 3],
    voxel: f64,
    dims: [usize; 3],
    dense: &[f32],
    band: f32,
    frame: &str,
) -> SdfGrid {
    let nb = [dims[0] / BLOCK, dims[1] / BLOCK, dims[2] / BLOCK];
    let mut table = vec![ABSENT_OUTSIDE; nb[0] * nb[1] * nb[2]];
    let mut values = Vec::new();
    for bz in 0..nb[2] {
        for by in 0..nb[1] {
            for bx in 0..nb[0] {
                let mut block = Vec::with_capacity(BLOCK3);
                for lz in 0..BLOCK {
                    for ly in 0..BLOCK {
                        for lx in 0..BLOCK {
                            let (i, j, k) = (bx * BLOCK + lx, by * BLOCK + ly, bz * BLOCK + lz);
                            block.push(dense[i + dims[0] * (j + dims[1] * k)].min(band));
                        }
                    }
                }
                let b = bx + nb[0] * (by + nb[1] * bz);
                if block.iter().any(|&v| v < band) {
                    if block.iter().all(|&v| v < -band) {
                        table[b] = ABSENT_INSIDE;
                        continue;
                    }
                    table[b] = (values.len() / BLOCK3) as u32;
                    values.extend_from_slice(&block);
                }
            }
        }
    }
    SdfGrid { origin, voxel, dims, truncation: band, frame: frame.into(), block_table: table, values }
}

/// The grid box of a level: the bound's box (cut below the board), `n` samples on the
/// longest axis, rounded up to whole blocks.
fn level_box(input: &ReconInput, n: usize) -> Result<([f64; 3], f64, [usize; 3]), ReconError> {
    let b = input
        .rig
        .bound
        .ok_or_else(|| ReconError::Input("no bounding sphere ([object] in capture.toml)".into()))?;
    let (mut lo, mut hi) = ([0.0; 3], [0.0; 3]);
    for a in 0..3 {
        lo[a] = b.center[a] - b.radius;
        hi[a] = b.center[a] + b.radius;
    }
    if !world_ground(&input.rig) {
        // Everything seen is learned, so only the part of the bound inside the view matters:
        // its box is far smaller than the sphere's for a scene that fills the view.
        (lo, hi) = visible_box(input, &b).unwrap_or((lo, hi));
    }
    let extent = (0..3).map(|a| hi[a] - lo[a]).fold(0.0, f64::max);
    let voxel = extent / (n as f64 - 1.0);
    if world_ground(&input.rig) {
        lo[2] = lo[2].max(-3.0 * voxel);
    }
    let dims = [0, 1, 2].map(|a| (((hi[a] - lo[a]) / voxel).ceil() as usize + 1).div_ceil(BLOCK) * BLOCK);
    Ok((lo, voxel, dims))
}

/// The box around the points of the bound that project into the image, padded by one
/// lattice step; `None` when none does.
fn visible_box(input: &ReconInput, b: &crate::rig::Bound) -> Option<([f64; 3], [f64; 3])> {
    const N: usize = 48;
    let step = 2.0 * b.radius / N as f64;
    let (w, h) = (input.width as f64, input.height as f64);
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for k in 0..=N {
        for j in 0..=N {
            for i in 0..=N {
                let p = Vector3::new(
                    b.center[0] - b.radius + step * i as f64,
                    b.center[1] - b.radius + step * j as f64,
                    b.center[2] - b.radius + step * k as f64,
                );
                if (p - Vector3::from(b.center)).norm() > b.radius {
                    continue;
                }
                let pc = input.rig.cam_from_world * Point3::from(p);
                let Some(uv) = input.rig.camera.project(&pc) else { continue };
                if pc.z <= 0.0 || uv.x < -1.0 || uv.y < -1.0 || uv.x > w || uv.y > h {
                    continue;
                }
                for a in 0..3 {
                    lo[a] = lo[a].min(p[a] - step);
                    hi[a] = hi[a].max(p[a] + step);
                }
            }
        }
    }
    (lo[0] <= hi[0]).then_some((lo, hi))
}

/// Resamples `src` trilinearly onto a new box (coarse to fine).
fn resample(src: &SdfGrid, origin: [f64; 3], voxel: f64, dims: [usize; 3], band: f32) -> SdfGrid {
    let n = dims[0] * dims[1] * dims[2];
    let dense: Vec<f32> = (0..n)
        .into_par_iter()
        .map(|idx| {
            let (i, j, k) = (idx % dims[0], (idx / dims[0]) % dims[1], idx / (dims[0] * dims[1]));
            src.eval([
                origin[0] + voxel * i as f64,
                origin[1] + voxel * j as f64,
                origin[2] + voxel * k as f64,
            ])
        })
        .collect();
    grid_from_dense(origin, voxel, dims, &dense, band, &src.frame)
}

/// The floor of a scene without ground ([`floor::find_floor`]) from the camera hits of `g`
/// at full resolution.
fn find_floor_of(
    g: &SdfGrid,
    input: &ReconInput,
    (cam, rays): (&Vector3<f64>, &[Option<Vector3<f64>>]),
    bound: &crate::rig::Bound,
    cfg: &ReconConfig,
) -> Option<floor::Floor> {
    let list: Vec<(usize, Vector3<f64>)> = hits(g, input, cam, rays, None)
        .into_iter()
        .filter(|h| h.on_object)
        .map(|h| (h.pixel as usize, Vector3::from(h.x)))
        .collect();
    let start_depth = (input.rig.cam_from_world * Point3::from(Vector3::from(bound.center))).z
        + cfg.start_offset * bound.radius;
    floor::find_floor(
        input,
        &list,
        start_depth,
        0.05 * bound.radius,
        cfg.floor_tol * bound.radius,
        g.voxel,
        cfg.floor_min_share,
        cfg.seed ^ 0x5EED_F100,
    )
}

/// Separates a floor of `g` into its learned plane: the rest is cut one voxel behind the
/// plane, and the floor's columns hold only the (Euclidean, voxel-exact) distance to that
/// rest, so the scene is `min(grid, plane)` with the plane alone where the floor is seen.
/// Not a constant there: a jump to the truncation at the object's outline made the
/// smoothness and eikonal terms erode the object's base (cactus: 5 % of the image lost to
/// the floor within one level).
fn extract_floor(g: &SdfGrid, input: &ReconInput, fl: &floor::Floor) -> SdfGrid {
    let (w, h) = (input.width as f64, input.height as f64);
    let band = g.truncation;
    let column = |p: [f64; 3]| {
        let pc = input.rig.cam_from_world * Point3::from(Vector3::from(p));
        (pc.z > 0.0)
            .then(|| input.rig.camera.project(&pc))
            .flatten()
            .map(|uv| (uv.x.round(), uv.y.round()))
            .filter(|&(u, v)| u >= 0.0 && v >= 0.0 && u < w && v < h)
            .is_some_and(|(u, v)| fl.columns[v as usize * input.width as usize + u as usize])
    };
    let cut: Vec<(f32, bool)> = dense_map(g, |p, f| {
        let c = column(p);
        (if c { band } else { f.max((-fl.plane.sd(&Vector3::from(p)) - g.voxel) as f32) }, c)
    });
    let occupied: Vec<bool> = cut.iter().map(|&(f, _)| f < 0.0).collect();
    let d2 = carve::squared_distance(&occupied, g.dims);
    let voxel = g.voxel as f32;
    let dense: Vec<f32> = cut
        .iter()
        .zip(&d2)
        .map(|(&(f, c), &d)| if c { ((d.sqrt() - 0.5) * voxel).clamp(0.5 * voxel, band) } else { f })
        .collect();
    grid_from_dense(g.origin, g.voxel, g.dims, &dense, band, &g.frame)
}

/// `min(g, plane)`, the plane cut by the bound like the start: the scene as one grid.
fn bake_floor(g: &SdfGrid, plane: &floor::Plane, bound: &crate::rig::Bound) -> SdfGrid {
    let center = Vector3::from(bound.center);
    let dense = dense_map(g, |p, f| {
        let pw = Vector3::from(p);
        f.min(plane.sd(&pw).max((pw - center).norm() - bound.radius) as f32)
    });
    grid_from_dense(g.origin, g.voxel, g.dims, &dense, g.truncation, &g.frame)
}

/// `map(position, value)` at every sample of `g`'s box, densely.
fn dense_map<T: Send>(g: &SdfGrid, map: impl Fn([f64; 3], f32) -> T + Sync) -> Vec<T> {
    let dims = g.dims;
    (0..dims[0] * dims[1] * dims[2])
        .into_par_iter()
        .map(|idx| {
            let (i, j, k) = (idx % dims[0], (idx / dims[0]) % dims[1], idx / (dims[0] * dims[1]));
            map(g.sample_pos(i, j, k), g.sample(i, j, k).0)
        })
        .collect()
}

/// Per stored value: true when its sample lies behind the visible surface as the camera sees
/// it (farther than the pixel's current hit plus `margin`), so no camera ray observes it.
fn hidden_samples(
    g: &SdfGrid,
    input: &ReconInput,
    cam: &Vector3<f64>,
    hits: &[Hit],
    margin: f64,
) -> Vec<bool> {
    let npix = (input.width * input.height) as usize;
    let mut t_vis = vec![f64::INFINITY; npix];
    for h in hits {
        t_vis[h.pixel as usize] = (Vector3::from(h.x) - cam).norm();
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
                    let t = t_vis[v as usize * input.width as usize + u as usize];
                    (Vector3::from(p) - cam).norm() > t + margin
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

/// The dense hull distance (clamped to the band) at every stored sample of `g`.
fn hull_floor(g: &SdfGrid, dense: &[f32], band: f32) -> Vec<f32> {
    let mut floor = vec![f32::NEG_INFINITY; g.values.len()];
    for (b, s) in g.stored_block_list() {
        for l in 0..BLOCK3 {
            let [i, j, k] = g.block_sample_ijk(b, l);
            floor[s * BLOCK3 + l] = dense[i + g.dims[0] * (j + g.dims[1] * k)].min(band);
        }
    }
    floor
}

/// Huber loss (smooth L1 with transition `beta`) and its derivative.
#[inline]
fn huber(r: f32, beta: f32) -> (f32, f32) {
    if r.abs() < beta {
        (0.5 * r * r / beta, r / beta)
    } else {
        (r.abs() - 0.5 * beta, r.signum())
    }
}

/// Adam state for the grid values.
struct Adam {
    m: Vec<f32>,
    v: Vec<f32>,
    t: i32,
}

impl Adam {
    fn new(n: usize) -> Self {
        Self { m: vec![0.0; n], v: vec![0.0; n], t: 0 }
    }

    fn step(&mut self, x: &mut [f32], g: &[f32], lr: f32) {
        const B1: f32 = 0.9;
        const B2: f32 = 0.99;
        // Gradients here are per metre of SDF, tiny in absolute terms: keep eps far below them.
        const EPS: f32 = 1e-20;
        self.t += 1;
        let (c1, c2) = (1.0 - B1.powi(self.t), 1.0 - B2.powi(self.t));
        x.par_iter_mut().zip(self.m.par_iter_mut().zip(self.v.par_iter_mut())).zip(g.par_iter()).for_each(
            |((x, (m, v)), &g)| {
                *m = B1 * *m + (1.0 - B1) * g;
                *v = B2 * *v + (1.0 - B2) * g * g;
                let mh = *m / c1;
                let vh = *v / c2;
                *x -= lr * mh / (vh.sqrt() + EPS);
            },
        );
    }
}

/// Eikonal loss at random points of stored blocks where |f| is below half the truncation,
/// accumulated into `grad`; returns the mean loss.
fn eikonal(grid: &SdfGrid, rng: &mut SplitMix64, count: usize, weight: f32, grad: &mut [f32]) -> f32 {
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
fn smoothness(grid: &SdfGrid, weight: f32, grad: &mut [f32]) -> f32 {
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

/// The lights in the world frame.
fn lights_in_world(rig: &Rig) -> Vec<crate::rig::Light> {
    let world_from_cam = rig.cam_from_world.inverse();
    rig.lights
        .iter()
        .map(|l| match l {
            crate::rig::Light::Point { pos_cam } => {
                let p = world_from_cam * Point3::from(Vector3::from(*pos_cam));
                crate::rig::Light::Point { pos_cam: [p.x, p.y, p.z] }
            }
            crate::rig::Light::Directional { dir_cam } => {
                let d = world_from_cam.rotation * Vector3::from(*dir_cam);
                crate::rig::Light::Directional { dir_cam: [d.x, d.y, d.z] }
            }
        })
        .collect()
}

/// Unit direction from world point `x` toward a world-frame light, and its distance.
fn toward(l: &crate::rig::Light, x: &Vector3<f64>) -> (Vector3<f64>, f64) {
    match l {
        crate::rig::Light::Point { pos_cam } => {
            let d = Vector3::from(*pos_cam) - x;
            let n = d.norm();
            (d / n.max(1e-300), n)
        }
        crate::rig::Light::Directional { dir_cam } => (Vector3::from(*dir_cam).normalize(), f64::INFINITY),
    }
}

/// Renders the shadow masks of the fixed view from an SDF: per light, per pixel, the
/// visibility of the point the pixel sees (object or ground; 1 where the pixel sees
/// nothing), with the final opacity settings of `cfg`. Used to check a reconstruction
/// against its input masks.
pub fn render_shadow_masks(grid: &SdfGrid, input: &ReconInput, cfg: &ReconConfig) -> Vec<Vec<f32>> {
    let (cam, rays) = camera_rays(input);
    let hit_list = hits(grid, input, &cam, &rays, None);
    let lights = lights_in_world(&input.rig);
    let op = Opacity {
        sharpness: cfg.sharpness_voxels.1 / grid.voxel as f32,
        anneal: 1.0,
        step: grid.voxel as f32 / cfg.samples_per_voxel,
    };
    let npix = (input.width * input.height) as usize;
    lights
        .par_iter()
        .map(|l| {
            let mut mask = vec![1.0f32; npix];
            let mut samples = Vec::new();
            for h in &hit_list {
                let (dir, dist) = toward(l, &Vector3::from(h.x));
                mask[h.pixel as usize] =
                    render::shadow_forward(grid, h.x, [dir.x, dir.y, dir.z], dist, &op, &mut samples);
            }
            mask
        })
        .collect()
}

/// Interruption and resumption of a run.
#[derive(Default)]
pub struct Control<'a> {
    /// Set (e.g. by a Ctrl-C handler) to stop at the next checkpointable step.
    pub cancel: Option<&'a std::sync::atomic::AtomicBool>,
    /// State to resume from.
    pub resume: Option<checkpoint::Checkpoint>,
    /// Take a checkpoint about every this many steps (0: never; rounded to the camera-hit
    /// refresh interval).
    pub checkpoint_every: usize,
    /// Called with each checkpoint (e.g. to write it to disk).
    pub on_checkpoint: Option<&'a mut dyn FnMut(&checkpoint::Checkpoint)>,
}

/// How a run ended.
#[derive(Debug)]
pub enum Outcome {
    /// Finished.
    Done(Box<ReconOutput>),
    /// Stopped by the cancel flag; resume from this.
    Cancelled(Box<checkpoint::Checkpoint>),
}

/// Runs the reconstruction to the end. `progress` is called after every step with
/// (step, total, row).
pub fn reconstruct(
    input: &ReconInput,
    cfg: &ReconConfig,
    progress: impl FnMut(usize, usize, &LogRow),
) -> Result<ReconOutput, ReconError> {
    match reconstruct_with(input, cfg, Control::default(), progress)? {
        Outcome::Done(out) => Ok(*out),
        Outcome::Cancelled(_) => Err(ReconError::Input("cancelled".into())),
    }
}

/// Runs the reconstruction with interruption, checkpoints and resumption.
pub fn reconstruct_with(
    input: &ReconInput,
    cfg: &ReconConfig,
    mut control: Control<'_>,
    mut progress: impl FnMut(usize, usize, &LogRow),
) -> Result<Outcome, ReconError> {
    let npix = (input.width * input.height) as usize;
    if input.masks.len() != input.rig.lights.len() || input.masks.is_empty() {
        return Err(ReconError::Input(format!(
            "{} masks for {} lights",
            input.masks.len(),
            input.rig.lights.len()
        )));
    }
    if input.masks.iter().any(|m| m.len() != npix) {
        return Err(ReconError::Input("a mask does not match the image size".into()));
    }
    if cfg.levels.is_empty() || cfg.levels.len() != cfg.steps.len() {
        return Err(ReconError::Input("levels and steps must be non-empty and of equal length".into()));
    }
    let start = Instant::now();
    let frame = if input.rig.has_board { "board" } else { "camera" };
    let lights_world = lights_in_world(&input.rig);
    let bound = input.rig.bound.ok_or_else(|| ReconError::Input("no bounding sphere".into()))?;
    let total_steps: usize = cfg.steps.iter().sum();
    let mut rng = SplitMix64(cfg.seed);
    let mut log = Vec::new();
    let mut grid: Option<SdfGrid> = None;
    let mut carved_finest = None;
    let mut global_step = 0;
    let mut resume = control.resume.take();
    let mut clock_offset = 0.0;
    if let Some(ck) = &resume {
        if ck.config != *cfg {
            return Err(ReconError::Resume(
                "the checkpoint was made with other reconstruction settings".into(),
            ));
        }
        if ck.level >= cfg.levels.len() {
            return Err(ReconError::Resume("the checkpoint's level is past the last level".into()));
        }
        rng = SplitMix64(ck.rng);
        log = ck.log.clone();
        global_step = ck.global_step;
        clock_offset = ck.seconds;
    }
    let rehit = cfg.rehit_every.max(1);
    let ckpt_every =
        if control.checkpoint_every == 0 { 0 } else { control.checkpoint_every.div_ceil(rehit) * rehit };
    for (level, (&res, &steps)) in cfg.levels.iter().zip(&cfg.steps).enumerate() {
        if resume.as_ref().is_some_and(|ck| level < ck.level) {
            continue;
        }
        let (origin, voxel, dims) = level_box(input, res)?;
        let band = (4.0 * voxel) as f32;
        let occ = carve::carve(input, origin, voxel, dims, cfg.start_offset);
        if occ.count() == 0 {
            return Err(ReconError::EmptyHull);
        }
        let carved_dense = carve::signed_distance(&occ);
        let carved = grid_from_dense(origin, voxel, dims, &carved_dense, band, frame);
        // This level's view of the images (carving above always uses the full resolution).
        let scale = if cfg.image_scales.is_empty() {
            auto_image_scale(input, &bound, voxel)
        } else {
            cfg.image_scales.get(level).copied().unwrap_or(1).max(1)
        };
        let scaled = (scale > 1).then(|| downsample_input(input, scale));
        let lin: &ReconInput = scaled.as_ref().unwrap_or(input);
        let (cam, rays) = camera_rays(lin);
        let resumed = resume.take();
        let mut g = match (&resumed, &grid) {
            (Some(ck), _) => {
                if ck.grid.dims != dims || ck.grid.values.len() != ck.adam_m.len() {
                    return Err(ReconError::Resume(
                        "the checkpoint's grid does not match this capture".into(),
                    ));
                }
                ck.grid.clone()
            }
            (None, None) => carved.clone(),
            (None, Some(prev)) => {
                // Finer level: the optimised coarse field, but never outside the finer hull.
                let mut r = resample(prev, origin, voxel, dims, band);
                if world_ground(&input.rig) {
                    let floor = hull_floor(&r, &carved_dense, band);
                    r.values.iter_mut().zip(&floor).for_each(|(v, f)| *v = v.max(*f));
                }
                r
            }
        };
        // Without ground, the floor seen by the previous level becomes a learned plane
        // (`floor`). Not on a resumed level: its Adam state is for the grid as saved.
        let mut plane: Option<floor::PlaneParams> = None;
        if level > 0 && resumed.is_none() && cfg.floor_plane && !world_ground(&input.rig) {
            let (cam_full, rays_full) = camera_rays(input);
            if let Some(mut fl) = find_floor_of(&g, input, (&cam_full, &rays_full), &bound, cfg) {
                let facing = floor::facing_camera(&fl, input, &cam_full, &rays_full);
                let off_axis_deg = fl.plane.n.dot(&facing.n).clamp(-1.0, 1.0).acos().to_degrees();
                let snap = cfg.floor_view_normal && off_axis_deg <= floor::SNAP_TO_AXIS_DEG;
                tracing::info!(
                    "level {level}: floor plane found, normal {off_axis_deg:.2} deg off the optical axis{}",
                    if snap { ", set on the axis" } else { "" }
                );
                if snap {
                    fl.plane = facing;
                }
                g = extract_floor(&g, input, &fl);
                plane = Some(floor::PlaneParams::new(fl.plane));
            }
        }
        // Per stored value of `g`, the hull's signed distance at that sample (the floor).
        // Without ground the start is no hull, so neither the floor nor the shrink prior holds.
        let ground = world_ground(&input.rig);
        let floor: Vec<f32> =
            if cfg.hull_constraint && ground { hull_floor(&g, &carved_dense, band) } else { Vec::new() };
        let w_shrink =
            if ground { cfg.w_shrink * (SHRINK_REFERENCE_RADIUS_M / bound.radius) as f32 } else { 0.0 };
        carved_finest = Some(carved);
        let mut adam = Adam::new(g.values.len());
        let mut first_step = 0;
        if let Some(ck) = &resumed {
            adam.m.clone_from(&ck.adam_m);
            adam.v.clone_from(&ck.adam_v);
            adam.t = ck.adam_t;
            first_step = ck.step_in_level;
        }
        let mut hit_list: Vec<Hit> = Vec::new();
        let mut pairs: Vec<(u32, u16)> = Vec::new();
        let op_step = (voxel as f32) / cfg.samples_per_voxel;
        let mut hidden: Vec<bool> = Vec::new();
        for step in first_step..steps {
            if step % rehit == 0 {
                let cancel = control.cancel.is_some_and(|c| c.load(std::sync::atomic::Ordering::Relaxed));
                let due = ckpt_every > 0 && step > first_step && global_step % ckpt_every == 0;
                if cancel || due {
                    let ck = checkpoint::Checkpoint {
                        level,
                        step_in_level: step,
                        global_step,
                        seconds: clock_offset + start.elapsed().as_secs_f64(),
                        config: cfg.clone(),
                        rng: rng.0,
                        adam_t: adam.t,
                        adam_m: adam.m.clone(),
                        adam_v: adam.v.clone(),
                        grid: plane
                            .as_ref()
                            .map_or_else(|| g.clone(), |p| bake_floor(&g, &p.plane(), &bound)),
                        log: log.clone(),
                    };
                    if let Some(cb) = control.on_checkpoint.as_mut() {
                        cb(&ck);
                    }
                    if cancel {
                        return Ok(Outcome::Cancelled(Box::new(ck)));
                    }
                }
                hit_list = hits(&g, lin, &cam, &rays, plane.as_ref().map(|p| p.plane()).as_ref());
                if cfg.silhouette_blend {
                    add_edges(&g, lin, &cam, &rays, &mut hit_list);
                }
                if w_shrink > 0.0 {
                    hidden = hidden_samples(&g, lin, &cam, &hit_list, cfg.hidden_margin_voxels * voxel);
                }
                pairs.clear();
                for (hi, h) in hit_list.iter().enumerate() {
                    let x = Vector3::from(h.x);
                    for (j, l) in lights_world.iter().enumerate() {
                        let (dir, dist) = toward(l, &x);
                        let ray = crate::geom::Ray { origin: x, dir };
                        let meets = crate::geom::ray_sphere(&ray, &Vector3::from(bound.center), bound.radius)
                            .is_some_and(|(t0, t1)| t1 > 0.0 && t0 < dist);
                        if meets {
                            pairs.push((hi as u32, j as u16));
                        }
                    }
                }
                if pairs.is_empty() {
                    return Err(ReconError::Input("no shadow ray meets the bound".into()));
                }
            }
            let frac = step as f32 / steps.max(1) as f32;
            let kv = cfg.sharpness_voxels.0 + (cfg.sharpness_voxels.1 - cfg.sharpness_voxels.0) * frac;
            let op = Opacity {
                sharpness: kv / voxel as f32,
                anneal: if level == 0 { (frac * 2.0).min(1.0) } else { 1.0 },
                step: op_step,
            };
            let batch: Vec<(u32, u16)> =
                (0..cfg.batch.min(pairs.len() * 4)).map(|_| pairs[rng.below(pairs.len())]).collect();
            let chunk = batch.len().div_ceil(CHUNKS);
            let parts: Vec<ChunkSums> = batch
                .par_chunks(chunk.max(1))
                .map(|part| {
                    let mut grad = vec![0.0f32; g.values.len()];
                    let mut samples: Vec<RaySample> = Vec::new();
                    let mut samples_other: Vec<RaySample> = Vec::new();
                    let (mut loss, mut agree, mut wsum) = (0.0f64, 0usize, 0.0f64);
                    let mut plane_grad = [0.0f64; 3];
                    for &(hi, j) in part {
                        let h = hit_list[hi as usize];
                        let x = Vector3::from(h.x);
                        let light = &lights_world[j as usize];
                        let (dir, dist) = toward(light, &x);
                        let l = [dir.x, dir.y, dir.z];
                        let vis_self = render::shadow_forward(&g, h.x, l, dist, &op, &mut samples);
                        // Silhouette pixel: blend with the other visible point by area.
                        let other = h.edge.map(|e| {
                            let (dir2, dist2) = toward(light, &Vector3::from(e.other));
                            let l2 = [dir2.x, dir2.y, dir2.z];
                            let v2 = render::shadow_forward(&g, e.other, l2, dist2, &op, &mut samples_other);
                            (e, v2, l2, dist2)
                        });
                        // This hit's share of the pixel (the object's share `a` for an object hit).
                        let share = h.edge.map_or(1.0, |e| if h.on_object { e.a } else { 1.0 - e.a });
                        let vis = share * vis_self + other.map_or(0.0, |o| (1.0 - share) * o.1);
                        let m = lin.masks[j as usize][h.pixel as usize];
                        let conf = lin.confidence.as_ref().map_or(1.0, |c| c[j as usize][h.pixel as usize]);
                        // The learned floor weighs as the object it was before (the known
                        // ground weighs 1).
                        let w = conf * if h.on_object || !ground { cfg.w_object_rays } else { 1.0 };
                        let (lv, dv) = huber(vis - m, cfg.huber_beta);
                        loss += (w * lv) as f64;
                        wsum += w as f64;
                        if (vis > 0.5) == (m > 0.5) {
                            agree += 1;
                        }
                        let g_vis = w * dv / batch.len() as f32;
                        let dl_dx =
                            render::shadow_backward(&g, l, dist, &op, &samples, g_vis * share, &mut grad);
                        if let Some((e, v2, l2, dist2)) = other {
                            render::shadow_backward(
                                &g,
                                l2,
                                dist2,
                                &op,
                                &samples_other,
                                g_vis * (1.0 - share),
                                &mut grad,
                            );
                            // d V / d a = V(object) - V(ground); d a / d theta = -w_k(x_min) / width.
                            let (v_obj, v_ground) = if h.on_object { (vis_self, v2) } else { (v2, vis_self) };
                            if let Some(st) = g.stencil(e.x_min) {
                                st.scatter(-g_vis * (v_obj - v_ground) * e.inv_w, &mut grad);
                            }
                        }
                        if let (false, Some(pp), Some(d)) = (h.on_object, &plane, rays[h.pixel as usize]) {
                            let gx = Vector3::new(dl_dx[0] as f64, dl_dx[1] as f64, dl_dx[2] as f64);
                            let gp = pp.hit_grad(&cam, &d, &gx);
                            plane_grad.iter_mut().zip(gp).for_each(|(a, b)| *a += b);
                        }
                        if h.on_object && cfg.surface_gradient {
                            if let Some(d) = rays[h.pixel as usize] {
                                render::scatter_surface_point(
                                    &g,
                                    h.x,
                                    [d.x, d.y, d.z],
                                    dl_dx,
                                    0.2,
                                    &mut grad,
                                );
                            }
                        }
                    }
                    (grad, loss, agree, wsum, plane_grad)
                })
                .collect();
            let mut grad = vec![0.0f32; g.values.len()];
            let (mut loss, mut agree, mut wsum) = (0.0f64, 0usize, 0.0f64);
            let mut plane_grad = [0.0f64; 3];
            for (pg, pl, pa, pw, pp) in &parts {
                grad.iter_mut().zip(pg).for_each(|(a, b)| *a += b);
                plane_grad.iter_mut().zip(pp).for_each(|(a, b)| *a += b);
                loss += pl;
                agree += pa;
                wsum += pw;
            }
            let shadow_loss = (loss / wsum.max(1e-12)) as f32;
            let eik = eikonal(&g, &mut rng, 4096, cfg.w_eikonal, &mut grad);
            let smooth = smoothness(&g, cfg.w_smooth, &mut grad);
            if w_shrink > 0.0 {
                let (lo, w) = (-0.5 * band, w_shrink / g.values.len() as f32);
                grad.par_iter_mut().zip(g.values.par_iter()).zip(hidden.par_iter()).for_each(
                    |((gr, &v), &hid)| {
                        if hid && v < 0.0 && v > lo {
                            *gr -= w;
                        }
                    },
                );
            }
            for (term, v) in
                [("shadow loss", shadow_loss), ("eikonal loss", eik), ("smoothness loss", smooth)]
            {
                if !v.is_finite() {
                    return Err(ReconError::NotFinite { step: global_step, term, value: v });
                }
            }
            if let Some(bad) = plane_grad.iter().find(|v| !v.is_finite()) {
                return Err(ReconError::NotFinite {
                    step: global_step,
                    term: "floor plane gradient",
                    value: *bad as f32,
                });
            }
            if let Some(bad) = grad.iter().find(|v| !v.is_finite()) {
                return Err(ReconError::NotFinite { step: global_step, term: "gradient", value: *bad });
            }
            // Warm-up then cosine decay to 10 % within each level.
            let warm = (step as f32 / 10.0).min(1.0);
            let cosine = 0.1 + 0.9 * 0.5 * (1.0 + (std::f32::consts::PI * frac).cos());
            adam.step(&mut g.values, &grad, cfg.lr_voxels * voxel as f32 * warm * cosine);
            if let Some(pp) = plane.as_mut() {
                // The offset moves like a grid value; a tilt of a moves points a bound radius
                // away by a radius times a.
                let lr = (cfg.lr_voxels * warm * cosine) as f64 * voxel * cfg.floor_lr;
                let lr_tilt = if cfg.floor_view_normal { 0.0 } else { lr / bound.radius };
                pp.adam_step(plane_grad, lr_tilt, lr);
            }
            if !floor.is_empty() {
                g.values.par_iter_mut().zip(floor.par_iter()).for_each(|(v, &f)| *v = v.max(f));
            }
            let row = LogRow {
                level,
                step: global_step,
                seconds: clock_offset + start.elapsed().as_secs_f64(),
                shadow: shadow_loss,
                eikonal: eik,
                smooth,
                agreement: agree as f32 / batch.len().max(1) as f32,
            };
            progress(global_step, total_steps, &row);
            log.push(row);
            global_step += 1;
        }
        grid = Some(match &plane {
            Some(pp) => bake_floor(&g, &pp.plane(), &bound),
            None => g,
        });
    }
    let grid = grid.ok_or_else(|| ReconError::Input("no level ran".into()))?;
    let carved = carved_finest.unwrap_or_else(|| grid.clone());
    Ok(Outcome::Done(Box::new(ReconOutput { grid, carved, log })))
}
