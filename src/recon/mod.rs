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
pub mod confidence;
mod cues;
mod fill;
pub mod floor;
mod grazing;
pub mod grid;
mod groups;
mod hits;
pub mod input;
mod level;
mod losses;
mod optim;
pub mod render;
pub mod shading;
mod shadow;
pub mod snapshot;
mod types;

use std::time::Instant;

use nalgebra::Vector3;
use rayon::prelude::*;

pub use grid::SdfGrid;
pub use level::{auto_image_scale, downsample_input};
pub use types::*;

use floor::{bake_floor, extract_floor, find_floor_of};
use hits::{add_edges, camera_rays, hidden_samples, hits, lights_in_world, world_ground, Hit};
use level::{grid_from_dense, hull_floor, level_box, resample};
use losses::{eikonal, smoothness};
use optim::Adam;
use render::Opacity;
use shadow::{shadow_pairs, ShadowSums, ShadowTerm};

pub use crate::rng::SplitMix64;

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
                let (dir, dist) = l.toward(&Vector3::from(h.x));
                mask[h.pixel as usize] =
                    render::shadow_forward(grid, h.x, [dir.x, dir.y, dir.z], dist, &op, &mut samples);
            }
            mask
        })
        .collect()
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
    let mut cues = cues::initial(input, cfg)?;
    let mut snapshots: Vec<snapshot::Snapshot> = Vec::new();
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
        cues = ck.cues.clone();
        snapshots = ck.snapshots.clone();
    }
    let rehit = cfg.rehit_every.max(1);
    let ckpt_every =
        if control.checkpoint_every == 0 { 0 } else { control.checkpoint_every.div_ceil(rehit) * rehit };
    let snap_every =
        if control.snapshot_every == 0 { 0 } else { control.snapshot_every.div_ceil(rehit) * rehit };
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
        if level > 0 && resumed.is_none() && cfg.fill_unheld && !world_ground(&input.rig) {
            if let Some((filled, st)) = fill::fill_unheld(&g, input) {
                tracing::info!(
                    "level {level}: {} pixels no shadow holds filled from {} held ones",
                    st.filled,
                    st.held
                );
                g = filled;
            }
        }
        if level > 0 && resumed.is_none() && cfg.floor_plane && !world_ground(&input.rig) {
            let (cam_full, rays_full) = camera_rays(input);
            if let Some(mut fl) = find_floor_of(&g, input, (&cam_full, &rays_full), &bound, cfg) {
                let facing = floor::facing_camera(&fl, input, &cam_full, &rays_full);
                let off_axis_deg = fl.plane.n.dot(&facing.n).clamp(-1.0, 1.0).acos().to_degrees();
                let snap = cfg.floor_view_normal && off_axis_deg <= cfg.floor_snap_deg;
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
        // The shading cue starts at its level, once `auto` has checked the fit there. Not on a
        // resumed level: the checkpoint holds the decision.
        if level == cfg.shading_from_level && resumed.is_none() && cues.shading {
            let (cam_l, rays_l) = (&cam, &rays);
            let hit_list = hits(&g, lin, cam_l, rays_l, plane.as_ref().map(|p| p.plane()).as_ref());
            cues = cues::check_fit(&g, lin, &hit_list, &lights_world, cfg, cues);
        }
        let shading_on = cues.shading && level >= cfg.shading_from_level;
        let shading_fit = shading::FitSettings::new(cfg, lin.shading.as_ref());
        let mut shade_px: Vec<u32> = Vec::new();
        let mut floor_px: Vec<u32> = Vec::new();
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
        // With the shading on and masks thresholded from the photos: the object's masks decoded
        // from the surface (grouped photos), or their grazing lights made unsure (one per photo).
        let mut labels_from_surface: Option<ReconInput> = None;
        for step in first_step..steps {
            if step % rehit == 0 {
                let cancel = control.cancel.is_some_and(|c| c.load(std::sync::atomic::Ordering::Relaxed));
                let due = ckpt_every > 0 && step > first_step && global_step % ckpt_every == 0;
                // Not at the resumed step itself: the interrupted run took that one already.
                let snap_due = snap_every > 0 && step > first_step && global_step % snap_every == 0;
                if snap_due {
                    snapshots.push(snapshot::Snapshot {
                        level,
                        step: global_step,
                        seconds: clock_offset + start.elapsed().as_secs_f64(),
                        grid: plane
                            .as_ref()
                            .map_or_else(|| g.clone(), |p| bake_floor(&g, &p.plane(), &bound)),
                    });
                }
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
                        cues: cues.clone(),
                        snapshots: snapshots.clone(),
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
                    hidden = hidden_samples(
                        &g,
                        lin,
                        &cam,
                        &hit_list,
                        cfg.hidden_margin_voxels * voxel,
                        cfg.hidden_margin_stretch,
                    );
                }
                pairs = shadow_pairs(&hit_list, &lights_world, &bound);
                if let (true, Some(images)) = (shading_on, lin.shading.as_ref()) {
                    shade_px = shading::shading_pixels(&hit_list, images, shading_fit.min_intensity);
                    if plane.is_some() && cfg.shading_floor_pixels > 0 {
                        floor_px =
                            shading::floor_shading_pixels(&hit_list, images, shading_fit.min_intensity);
                    }
                    labels_from_surface =
                        groups::redecode(&g, lin, images, &hit_list, &lights_world, shading_fit.normal);
                    if labels_from_surface.is_none() {
                        labels_from_surface = grazing::unsure_at_grazing(
                            &g,
                            lin,
                            images,
                            &hit_list,
                            &lights_world,
                            shading_fit.normal,
                        );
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
            let term = ShadowTerm {
                g: &g,
                lin: labels_from_surface.as_ref().unwrap_or(lin),
                hit_list: &hit_list,
                lights_world: &lights_world,
                rays: &rays,
                cam: &cam,
                plane: plane.as_ref(),
                op: &op,
                cfg,
                ground,
            };
            let ShadowSums { mut grad, loss, agree, wsum, mut plane_grad } = term.batch(&batch);
            let shadow_loss = (loss / wsum.max(1e-12)) as f32;
            let mut shading_loss = 0.0f32;
            if let (false, Some(images)) = (shade_px.is_empty(), lin.shading.as_ref()) {
                // Its own generator, seeded by the step, so the shadow batches are the same with
                // and without shading and a checkpoint needs no second state.
                let mut srng =
                    SplitMix64(cfg.seed ^ (global_step as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
                let picks: Vec<u32> = (0..cfg.shading_pixels.min(shade_px.len() * 2))
                    .map(|_| shade_px[srng.below(shade_px.len())])
                    .collect();
                let term = shading::ShadingTerm {
                    g: &g,
                    images,
                    hit_list: &hit_list,
                    lights_world: &lights_world,
                    rays: &rays,
                    op: Some(&op),
                    fit: shading_fit,
                    weight: cfg.w_shading,
                    surface_gradient: cfg.surface_gradient,
                    plane: None,
                };
                let sums = term.batch(&picks);
                grad.iter_mut().zip(&sums.grad).for_each(|(a, b)| *a += b);
                shading_loss = (sums.loss / sums.used.max(1) as f64) as f32;
                if let (false, Some(pp)) = (floor_px.is_empty(), plane.as_ref()) {
                    // The floor's own batch, drawn after the object's so that one is the same
                    // with and without it.
                    let picks: Vec<u32> = (0..cfg.shading_floor_pixels.min(floor_px.len() * 2))
                        .map(|_| floor_px[srng.below(floor_px.len())])
                        .collect();
                    let term = shading::ShadingTerm { plane: Some((pp, cam)), ..term };
                    let sums = term.batch(&picks);
                    grad.iter_mut().zip(&sums.grad).for_each(|(a, b)| *a += b);
                    plane_grad.iter_mut().zip(sums.plane_grad).for_each(|(a, b)| *a += b);
                }
            }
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
            for (term, v) in [
                ("shadow loss", shadow_loss),
                ("shading loss", shading_loss),
                ("eikonal loss", eik),
                ("smoothness loss", smooth),
            ] {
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
                shading: shading_loss,
            };
            progress(global_step, total_steps, &row);
            log.push(row);
            global_step += 1;
        }
        let done = match &plane {
            Some(pp) => bake_floor(&g, &pp.plane(), &bound),
            None => g,
        };
        // The last level's grid is the result itself (`sdf.bin`).
        if snap_every > 0 && level + 1 < cfg.levels.len() {
            let seconds = clock_offset + start.elapsed().as_secs_f64();
            snapshots.push(snapshot::Snapshot { level, step: global_step, seconds, grid: done.clone() });
        }
        grid = Some(done);
    }
    let grid = grid.ok_or_else(|| ReconError::Input("no level ran".into()))?;
    let carved = carved_finest.unwrap_or_else(|| grid.clone());
    let confidence = confidence::shadow_confidence(&grid, input);
    Ok(Outcome::Done(Box::new(ReconOutput { grid, carved, log, cues, confidence, snapshots })))
}
