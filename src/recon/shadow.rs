//! The shadow term: the visibility of each (pixel, light) shadow ray, rendered NeuS-style
//! ([`render`]), against the mask with a Huber loss, and its gradient on the grid values, the
//! moving surface point and the learned floor plane.

use nalgebra::Vector3;
use rayon::prelude::*;

use super::floor::PlaneParams;
use super::hits::Hit;
use super::losses::huber;
use super::render::{self, Opacity, RaySample};
use super::{ReconConfig, ReconInput, SdfGrid};
use crate::rig::{Bound, Light};

/// Number of gradient chunks: fixed, so sums do not depend on the thread count.
pub(crate) const CHUNKS: usize = 16;

/// The (hit, light) pairs whose shadow ray meets the bound before the light: only those can
/// be shadowed by the object.
pub(crate) fn shadow_pairs(hit_list: &[Hit], lights_world: &[Light], bound: &Bound) -> Vec<(u32, u16)> {
    let mut pairs = Vec::new();
    for (hi, h) in hit_list.iter().enumerate() {
        let x = Vector3::from(h.x);
        for (j, l) in lights_world.iter().enumerate() {
            let (dir, dist) = l.toward(&x);
            let ray = crate::geom::Ray { origin: x, dir };
            let meets = crate::geom::ray_sphere(&ray, &Vector3::from(bound.center), bound.radius)
                .is_some_and(|(t0, t1)| t1 > 0.0 && t0 < dist);
            if meets {
                pairs.push((hi as u32, j as u16));
            }
        }
    }
    pairs
}

/// What one step's shadow term sees.
pub(crate) struct ShadowTerm<'a> {
    /// The field.
    pub g: &'a SdfGrid,
    /// The level's view of the input.
    pub lin: &'a ReconInput,
    /// The visible points.
    pub hit_list: &'a [Hit],
    /// The lights, world frame.
    pub lights_world: &'a [Light],
    /// Camera rays, world frame, per pixel of `lin`.
    pub rays: &'a [Option<Vector3<f64>>],
    /// Camera centre, world frame.
    pub cam: &'a Vector3<f64>,
    /// The learned floor plane, if any.
    pub plane: Option<&'a PlaneParams>,
    /// Opacity settings of this step.
    pub op: &'a Opacity,
    /// Settings.
    pub cfg: &'a ReconConfig,
    /// The scene has a known ground plane.
    pub ground: bool,
}

/// The shadow term's sums over a batch.
pub(crate) struct ShadowSums {
    /// Gradient on the grid values.
    pub grad: Vec<f32>,
    /// Weighted Huber loss.
    pub loss: f64,
    /// Rays whose rendered visibility agrees with the mask (0.5 threshold).
    pub agree: usize,
    /// Sum of the weights.
    pub wsum: f64,
    /// Gradient on the floor plane's parameters.
    pub plane_grad: [f64; 3],
}

impl ShadowTerm<'_> {
    /// Loss and gradient of `batch`, summed over [`CHUNKS`] chunks in a fixed order.
    pub(crate) fn batch(&self, batch: &[(u32, u16)]) -> ShadowSums {
        let ShadowTerm { g, lin, hit_list, lights_world, rays, cam, plane, op, cfg, ground } = *self;
        let chunk = batch.len().div_ceil(CHUNKS);
        let parts: Vec<ShadowSums> = batch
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
                    let (dir, dist) = light.toward(&x);
                    let l = [dir.x, dir.y, dir.z];
                    let vis_self = render::shadow_forward(g, h.x, l, dist, op, &mut samples);
                    // Silhouette pixel: blend with the other visible point by area.
                    let other = h.edge.map(|e| {
                        let (dir2, dist2) = light.toward(&Vector3::from(e.other));
                        let l2 = [dir2.x, dir2.y, dir2.z];
                        let v2 = render::shadow_forward(g, e.other, l2, dist2, op, &mut samples_other);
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
                    let dl_dx = render::shadow_backward(g, l, dist, op, &samples, g_vis * share, &mut grad);
                    if let Some((e, v2, l2, dist2)) = other {
                        render::shadow_backward(
                            g,
                            l2,
                            dist2,
                            op,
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
                        pp.add_hit_grad(cam, &d, dl_dx, &mut plane_grad);
                    }
                    if h.on_object && cfg.surface_gradient {
                        if let Some(d) = rays[h.pixel as usize] {
                            render::scatter_surface_point(g, h.x, [d.x, d.y, d.z], dl_dx, 0.2, &mut grad);
                        }
                    }
                }
                ShadowSums { grad, loss, agree, wsum, plane_grad }
            })
            .collect();
        let mut grad = vec![0.0f32; g.values.len()];
        let (mut loss, mut agree, mut wsum) = (0.0f64, 0usize, 0.0f64);
        let mut plane_grad = [0.0f64; 3];
        for part in &parts {
            grad.iter_mut().zip(&part.grad).for_each(|(a, b)| *a += b);
            plane_grad.iter_mut().zip(part.plane_grad).for_each(|(a, b)| *a += b);
            loss += part.loss;
            agree += part.agree;
            wsum += part.wsum;
        }
        ShadowSums { grad, loss, agree, wsum, plane_grad }
    }
}
