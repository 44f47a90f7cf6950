//! The shading term: the photos' linear intensities against a Lambertian model of the
//! current surface, so the normals are set by shading while shadows set depth, scale and the
//! sides the camera cannot see (`../docs/recon.md`, shading).
//!
//! A camera pixel sees the surface point `x` with normal `n = grad f / |grad f|`. Light `j`
//! (unit direction `l_j`, distance `r_j`, relative intensity `E_j`, soft visibility `V_j` from
//! the shadow renderer) gives it the irradiance `E_j max(0, n . l_j) V_j / r_j^2` (no `r^2` for
//! a directional light). Photo `k` is lit by the lights `S_k` (light `k` alone, or
//! `[lights] groups`), and the model is `I_k = rho s_k` with `s_k` the sum of its lights'
//! irradiances. The dark frame is subtracted from the photos, so there is no ambient term.
//! The albedo `rho` is eliminated per pixel in closed form, `rho* = sum w I s / sum w s^2`,
//! and the pixel's loss is the residual relative to its own brightness,
//! `L = sum_k w_k (I_k - rho* s_k)^2 / sum_k w_k I_k^2` (in [0, 1]: one minus the squared
//! cosine between the observed and the predicted intensities). Because `rho*` is optimal,
//! `dL/ds_k = -2 w_k rho* (I_k - rho* s_k) / sum w I^2` with no term through `rho*`; each
//! light takes the sum of `dL/ds_k` over the photos it lights.
//!
//! Left out of a pixel's fit: photos saturated there (weight 0), intensities under three
//! times the noise, and lights whose `n . l` is under [`MIN_COS`] (the clamp's kink; such a
//! light adds nothing to its photo, and a photo with no light left is left out); a pixel with
//! fewer than three photos left carries no shading. The weights get one Cauchy reweighting on
//! the relative residual, so a highlight or an interreflection in one photo does not bend the
//! normal; they are constants of the step.
//!
//! Gradients reach the grid through the normal (the trilinear gradient, or central
//! differences at half a voxel: [`NormalKind`]), through `V_j` (the shadow-ray backward
//! pass) and through the point `x` (its light direction and distance, then the implicit
//! differentiation of the camera hit, as for shadow rays). The dependence of the normal on
//! `x` (the grid's second derivative) is dropped.

use nalgebra::Vector3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::grid::Stencil;
use super::hits::Hit;
use super::render::{self, Opacity, RaySample};
use super::shadow::CHUNKS;
use super::SdfGrid;
use crate::capture::config::Encoding;
use crate::rig::Light;

/// Samples with `n . l` below this are left out: the clamp `max(0, n . l)` has a kink there.
pub const MIN_COS: f32 = 0.05;

/// The photos the shading term fits, of the fixed view.
#[derive(Clone, Debug, PartialEq)]
pub struct ShadingImages {
    /// Per photo, per pixel: linear grey intensity with the dark frame subtracted.
    pub intensity: Vec<Vec<f32>>,
    /// Per photo, per pixel: weight in [0, 1]; 0 where the photo is saturated.
    pub weight: Vec<Vec<f32>>,
    /// Per light: relative intensity `E_j` (1 for one lamp moved around).
    pub light_scale: Vec<f32>,
    /// Per photo, the lights that lit it together (`[lights] groups`); `None`: photo `j` is
    /// lit by light `j` alone.
    pub groups: Option<Vec<Vec<usize>>>,
    /// The input's masks were thresholded from these photos (not given in `masks/` or
    /// `gt/shadow/`): with groups, the object's masks are then decoded again from the
    /// surface being fitted ([`super::groups`]).
    pub masks_from_photos: bool,
    /// Standard deviation of the noise, in the units of `intensity`.
    pub noise: f32,
    /// How the photos were decoded (the fit check also tries the other encoding).
    pub encoding: Encoding,
}

impl ShadingImages {
    /// Fills `obs` (one entry per photo) with pixel `p`'s intensity, mapped through `map`,
    /// and weight in each photo: the observations [`pixel_fit`] takes.
    pub(crate) fn observe(&self, p: usize, map: impl Fn(f32) -> f32, obs: &mut [(f32, f32)]) {
        for (j, o) in obs.iter_mut().enumerate() {
            *o = (map(self.intensity[j][p]), self.weight[j][p]);
        }
    }
}

/// How the normal is taken from the grid.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NormalKind {
    /// The trilinear gradient at the point (discontinuous across cell faces).
    Trilinear,
    /// Central differences at half a voxel along each axis (continuous, smoother).
    #[default]
    Central,
}

/// The grid's gradient at a point, and how to scatter a derivative with respect to it. Built
/// once per pixel on the stack, so the size of the central variant costs nothing.
#[allow(clippy::large_enum_variant)]
enum NormalStencil {
    Trilinear { st: Stencil, inv_voxel: f32 },
    Central { plus: [Stencil; 3], minus: [Stencil; 3], inv_voxel: f32 },
}

impl NormalStencil {
    fn at(g: &SdfGrid, x: [f64; 3], kind: NormalKind) -> Option<(Self, [f32; 3])> {
        let inv_voxel = (1.0 / g.voxel) as f32;
        match kind {
            NormalKind::Trilinear => {
                let st = g.stencil(x)?;
                let gr = st.gradient(inv_voxel);
                Some((NormalStencil::Trilinear { st, inv_voxel }, gr))
            }
            NormalKind::Central => {
                let h = 0.5 * g.voxel;
                let at = |a: usize, s: f64| {
                    let mut p = x;
                    p[a] += s * h;
                    g.stencil(p)
                };
                let plus = [at(0, 1.0)?, at(1, 1.0)?, at(2, 1.0)?];
                let minus = [at(0, -1.0)?, at(1, -1.0)?, at(2, -1.0)?];
                let gr = [0, 1, 2].map(|a| (plus[a].value() - minus[a].value()) * inv_voxel);
                Some((NormalStencil::Central { plus, minus, inv_voxel }, gr))
            }
        }
    }

    /// Adds `dL/dg . dg/dθ` to `grad`.
    fn scatter(&self, dl_dg: [f32; 3], grad: &mut [f32]) {
        match self {
            NormalStencil::Trilinear { st, inv_voxel } => {
                let gw = st.grad_weights(*inv_voxel);
                for k in 0..8 {
                    let idx = st.index[k];
                    if idx != usize::MAX {
                        grad[idx] += dl_dg[0] * gw[k][0] + dl_dg[1] * gw[k][1] + dl_dg[2] * gw[k][2];
                    }
                }
            }
            NormalStencil::Central { plus, minus, inv_voxel } => {
                for a in 0..3 {
                    plus[a].scatter(dl_dg[a] * inv_voxel, grad);
                    minus[a].scatter(-dl_dg[a] * inv_voxel, grad);
                }
            }
        }
    }
}

/// Settings of one pixel's fit.
#[derive(Clone, Copy, Debug)]
pub(crate) struct FitSettings {
    /// Normal from the grid.
    pub normal: NormalKind,
    /// Cauchy scale of the robust reweighting, on the relative residual (0: none).
    pub robust: f32,
    /// Intensities under this are left out (three times the noise).
    pub min_intensity: f32,
}

impl FitSettings {
    /// The settings of `cfg` for `images` (intensities under three times their noise are
    /// left out; without photos, nothing is).
    pub(crate) fn new(cfg: &super::ReconConfig, images: Option<&ShadingImages>) -> Self {
        FitSettings {
            normal: cfg.shading_normal,
            robust: cfg.shading_robust,
            min_intensity: images.map_or(0.0, |s| 3.0 * s.noise),
        }
    }
}

/// The surface's unit normal at `x`, taken from the grid as the shading term takes it; `None`
/// off the grid or where the gradient is under 0.1 (no surface to speak of).
pub(crate) fn unit_normal_at(g: &SdfGrid, x: [f64; 3], kind: NormalKind) -> Option<Vector3<f64>> {
    let (_, gr) = NormalStencil::at(g, x, kind)?;
    let gn = (gr[0] * gr[0] + gr[1] * gr[1] + gr[2] * gr[2]).sqrt();
    if !gn.is_finite() || gn <= 0.1 {
        return None;
    }
    Some(Vector3::new((gr[0] / gn) as f64, (gr[1] / gn) as f64, (gr[2] / gn) as f64))
}

/// The object hits of `hit_list` away from the outline, each with its pixel, its point (as a
/// vector) and the surface's unit normal there ([`unit_normal_at`]); hits without a normal
/// are left out. What the decode of grouped photos and the grazing test read.
pub(crate) fn object_normals<'a>(
    g: &'a SdfGrid,
    hit_list: &'a [Hit],
    kind: NormalKind,
) -> impl ParallelIterator<Item = (usize, Vector3<f64>, Vector3<f64>)> + 'a {
    hit_list.par_iter().filter(|h| h.on_object && h.edge.is_none()).filter_map(move |h| {
        let n = unit_normal_at(g, h.x, kind)?;
        Some((h.pixel as usize, Vector3::from(h.x), n))
    })
}

/// One light's part of a pixel's fit.
#[derive(Clone, Copy, Debug)]
struct LightTerm {
    l: [f32; 3],
    dist: f64,
    /// `E / r^2` (or `E`).
    falloff: f32,
    cos: f32,
    vis: f32,
}

impl LightTerm {
    /// The light's predicted irradiance at the point, `E max(0, n . l) V / r^2`.
    fn irradiance(&self) -> f32 {
        self.falloff * self.cos * self.vis
    }
}

/// One photo's part of a pixel's fit: its observation and its lights' summed prediction.
#[derive(Clone, Copy, Debug)]
struct PhotoTerm {
    /// The photo's lights that reach the point: `lit_lights[start..end]` of the fit.
    start: usize,
    end: usize,
    i: f32,
    w: f32,
    /// Predicted irradiance `s`, summed over the photo's lights.
    s: f32,
    /// The same without the visibility (the unshadowed irradiance).
    lit: f32,
}

/// Photo `k`'s lights: `groups[k]`, or `[k]` (held in `one`, so nothing is allocated)
/// without groups.
fn photo_lights<'a>(groups: Option<&'a [Vec<usize>]>, k: usize, one: &'a mut [usize; 1]) -> &'a [usize] {
    match groups {
        Some(gs) => gs.get(k).map_or(&[], Vec::as_slice),
        None => {
            one[0] = k;
            &one[..]
        }
    }
}

/// The shading fit of one surface point: returns the pixel's loss (relative residual, in
/// [0, 1]) and `dL/dx`, and adds `coef * dL/dθ` at fixed `x` to `grad`. `obs[k]` is photo
/// `k`'s (intensity, weight) at the pixel; photo `k` is lit by the lights `groups[k]`
/// together, or by light `k` alone without groups, and predicts the sum of their irradiances.
/// With `op`, visibility is rendered (and differentiated) along each shadow ray; without, it
/// is 1. `bufs` holds one sample buffer per light. `None` when the pixel carries no shading
/// (fewer than three usable photos). The normal is the grid's (`fixed_normal` `None`) or a
/// given unit vector (the learned floor plane's), which then takes no gradient.
#[allow(clippy::too_many_arguments)]
pub(crate) fn pixel_fit(
    g: &SdfGrid,
    x: [f64; 3],
    fixed_normal: Option<[f32; 3]>,
    lights: &[Light],
    light_scale: &[f32],
    groups: Option<&[Vec<usize>]>,
    obs: &[(f32, f32)],
    fit: &FitSettings,
    op: Option<&Opacity>,
    bufs: &mut [Vec<RaySample>],
    coef: f32,
    grad: &mut [f32],
) -> Option<(f32, [f32; 3])> {
    let (nst, n, gn) = match fixed_normal {
        Some(n) => (None, n, 1.0),
        None => {
            let (nst, gr) = NormalStencil::at(g, x, fit.normal)?;
            let gn = (gr[0] * gr[0] + gr[1] * gr[1] + gr[2] * gr[2]).sqrt();
            // A signed distance has |grad f| near 1; a flat spot has no normal to fit.
            if gn.is_nan() || gn <= 0.1 {
                return None;
            }
            (Some(nst), [gr[0] / gn, gr[1] / gn, gr[2] / gn], gn)
        }
    };
    let xv = Vector3::from(x);
    // The photos with a usable observation, and the lights they need.
    let usable = |&(i, w): &(f32, f32)| w > 0.0 && !i.is_nan() && i > fit.min_intensity;
    let mut needed = vec![false; lights.len()];
    for (k, o) in obs.iter().enumerate() {
        if usable(o) {
            let mut one = [0];
            for &j in photo_lights(groups, k, &mut one) {
                if let Some(nj) = needed.get_mut(j) {
                    *nj = true;
                }
            }
        }
    }
    // Each needed light once, in light order; a light whose `n . l` is under MIN_COS
    // contributes nothing (the clamp's kink, and beyond it zero).
    let mut lt: Vec<Option<LightTerm>> = vec![None; lights.len()];
    for (j, light) in lights.iter().enumerate() {
        if !needed[j] {
            continue;
        }
        let (dir, dist) = light.toward(&xv);
        let l = [dir.x as f32, dir.y as f32, dir.z as f32];
        let cos = n[0] * l[0] + n[1] * l[1] + n[2] * l[2];
        if cos < MIN_COS {
            continue;
        }
        let vis = match op {
            Some(op) => render::shadow_forward(g, x, [dir.x, dir.y, dir.z], dist, op, &mut bufs[j]),
            None => 1.0,
        };
        let e = light_scale.get(j).copied().unwrap_or(1.0);
        let falloff = if dist.is_finite() { (e as f64 / (dist * dist)) as f32 } else { e };
        lt[j] = Some(LightTerm { l, dist, falloff, cos, vis });
    }
    let mut lit_lights: Vec<usize> = Vec::with_capacity(lights.len());
    let mut terms: Vec<PhotoTerm> = Vec::with_capacity(obs.len());
    for (k, &(i, w)) in obs.iter().enumerate() {
        if !usable(&(i, w)) {
            continue;
        }
        let start = lit_lights.len();
        let (mut s, mut lit) = (0.0f32, 0.0f32);
        let mut one = [0];
        for &j in photo_lights(groups, k, &mut one) {
            if let Some(t) = lt.get(j).copied().flatten() {
                s += t.irradiance();
                lit += t.falloff * t.cos;
                lit_lights.push(j);
            }
        }
        if lit_lights.len() > start {
            terms.push(PhotoTerm { start, end: lit_lights.len(), i, w, s, lit });
        }
    }
    if terms.len() < 3 {
        return None;
    }
    // A pixel whose every light is (rendered as) shadowed predicts nothing to scale: its
    // albedo would be unbounded. Require the predictions to reach a millionth of the
    // unshadowed irradiance.
    let lit_max = terms.iter().map(|t| t.lit as f64).fold(0.0, f64::max);
    let rho_of = |terms: &[PhotoTerm]| {
        let (mut num, mut den, mut wsum) = (0.0f64, 0.0f64, 0.0f64);
        for t in terms {
            let st = t.s as f64;
            num += (t.w * t.i) as f64 * st;
            den += t.w as f64 * st * st;
            wsum += t.w as f64;
        }
        let rho = num / den;
        (den > wsum * (1e-6 * lit_max).powi(2) && rho.is_finite()).then_some(rho)
    };
    let mut rho = rho_of(&terms)?;
    if fit.robust > 0.0 {
        for t in terms.iter_mut() {
            let pred = rho * t.s as f64;
            let e = (t.i as f64 - pred) / pred.max(t.i as f64).max(1e-30) / fit.robust as f64;
            t.w = (t.w as f64 / (1.0 + e * e)) as f32;
        }
        rho = rho_of(&terms)?;
    }
    let norm: f64 = terms.iter().map(|t| t.w as f64 * (t.i as f64).powi(2)).sum();
    if norm.is_nan() || norm <= 0.0 {
        return None;
    }
    let mut loss = 0.0f64;
    // dL/ds of each photo, gathered per light: a light in several photos adds their parts.
    let mut dl_ds_light = vec![0.0f32; lights.len()];
    for t in &terms {
        let r = t.i as f64 - rho * t.s as f64;
        loss += t.w as f64 * r * r;
        let dl_ds = (-2.0 * t.w as f64 * rho * r / norm) as f32 * coef;
        for &j in &lit_lights[t.start..t.end] {
            dl_ds_light[j] += dl_ds;
        }
    }
    if !loss.is_finite() || dl_ds_light.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let mut dl_dn = [0.0f32; 3];
    let mut dl_dx = [0.0f32; 3];
    for (j, t) in lt.iter().enumerate() {
        let Some(t) = t else { continue };
        let dl_ds = dl_ds_light[j];
        if dl_ds == 0.0 {
            continue;
        }
        // Through the cosine: ds/dn = falloff V l.
        let dl_dc = dl_ds * t.falloff * t.vis;
        for a in 0..3 {
            dl_dn[a] += dl_dc * t.l[a];
        }
        // Through the light direction and distance at x: ds/dx = falloff V (3 c l - n) / r.
        if t.dist.is_finite() {
            let k = dl_ds * t.falloff * t.vis / t.dist as f32;
            for a in 0..3 {
                dl_dx[a] += k * (3.0 * t.cos * t.l[a] - n[a]);
            }
        }
        // Through the visibility.
        if let Some(op) = op {
            let l = [t.l[0] as f64, t.l[1] as f64, t.l[2] as f64];
            let dl_dv = dl_ds * t.falloff * t.cos;
            let dx = render::shadow_backward(g, l, t.dist, op, &bufs[j], dl_dv, grad);
            for a in 0..3 {
                dl_dx[a] += dx[a];
            }
        }
    }
    // n = g / |g|: dn/dg = (I - n n^T) / |g|.
    let nd = dl_dn[0] * n[0] + dl_dn[1] * n[1] + dl_dn[2] * n[2];
    let dl_dg = [0, 1, 2].map(|a| (dl_dn[a] - nd * n[a]) / gn);
    if let Some(nst) = nst {
        nst.scatter(dl_dg, grad);
    }
    Some(((loss / norm) as f32, dl_dx))
}

/// The shading term's sums over a batch of pixels.
pub(crate) struct ShadingSums {
    /// Gradient on the grid values.
    pub grad: Vec<f32>,
    /// Summed pixel losses.
    pub loss: f64,
    /// Pixels that carried shading.
    pub used: usize,
    /// `dL/d(a, b, delta)` of the learned floor plane, from its pixels.
    pub plane_grad: [f64; 3],
}

/// What one step's shading term sees.
pub(crate) struct ShadingTerm<'a> {
    /// The field.
    pub g: &'a SdfGrid,
    /// The level's photos.
    pub images: &'a ShadingImages,
    /// The visible points.
    pub hit_list: &'a [Hit],
    /// The lights, world frame.
    pub lights_world: &'a [Light],
    /// Camera rays, world frame, per pixel.
    pub rays: &'a [Option<Vector3<f64>>],
    /// Opacity of this step's shadow rays; `None`: visibility 1.
    pub op: Option<&'a Opacity>,
    /// Fit settings.
    pub fit: FitSettings,
    /// Weight of the term.
    pub weight: f32,
    /// Let the surface point move (implicit differentiation of the camera hit).
    pub surface_gradient: bool,
    /// The learned floor plane and the camera centre (world frame): a pick that hits the
    /// plane is fitted with the plane's normal, and its `dL/dx` goes to the plane's offset.
    pub plane: Option<(&'a super::floor::PlaneParams, Vector3<f64>)>,
}

impl ShadingTerm<'_> {
    /// Loss and gradient of the pixels `picks` (indices into `hit_list`), summed over
    /// [`CHUNKS`] chunks in a fixed order.
    pub(crate) fn batch(&self, picks: &[u32]) -> ShadingSums {
        let ShadingTerm { g, images, hit_list, lights_world, rays, op, fit, weight, surface_gradient, plane } =
            *self;
        let floor_normal = plane.map(|(pp, _)| {
            let n = pp.plane().n;
            [n.x as f32, n.y as f32, n.z as f32]
        });
        let nl = lights_world.len();
        let photos = images.intensity.len();
        let coef = weight / picks.len().max(1) as f32;
        let chunk = picks.len().div_ceil(CHUNKS).max(1);
        let parts: Vec<ShadingSums> = picks
            .par_chunks(chunk)
            .map(|part| {
                let mut grad = vec![0.0f32; g.values.len()];
                let mut bufs: Vec<Vec<RaySample>> = vec![Vec::new(); nl];
                let mut obs = vec![(0.0f32, 0.0f32); photos];
                let (mut loss, mut used) = (0.0f64, 0usize);
                let mut plane_grad = [0.0f64; 3];
                for &hi in part {
                    let h = hit_list[hi as usize];
                    let p = h.pixel as usize;
                    // A floor hit takes the plane's normal; without a plane it carries none.
                    let fixed = match (h.on_object, floor_normal) {
                        (true, _) => None,
                        (false, Some(n)) => Some(n),
                        (false, None) => continue,
                    };
                    images.observe(p, |v| v, &mut obs);
                    let Some((l, dl_dx)) = pixel_fit(
                        g,
                        h.x,
                        fixed,
                        lights_world,
                        &images.light_scale,
                        images.groups.as_deref(),
                        &obs,
                        &fit,
                        op,
                        &mut bufs,
                        coef,
                        &mut grad,
                    ) else {
                        continue;
                    };
                    loss += l as f64;
                    used += 1;
                    match (h.on_object, plane, rays[p]) {
                        (true, _, Some(d)) if surface_gradient => {
                            render::scatter_surface_point(g, h.x, [d.x, d.y, d.z], dl_dx, 0.2, &mut grad);
                        }
                        (false, Some((pp, cam)), Some(d)) => {
                            pp.add_hit_grad(&cam, &d, dl_dx, &mut plane_grad);
                        }
                        _ => {}
                    }
                }
                ShadingSums { grad, loss, used, plane_grad }
            })
            .collect();
        let mut grad = vec![0.0f32; g.values.len()];
        let (mut loss, mut used) = (0.0f64, 0usize);
        let mut plane_grad = [0.0f64; 3];
        for part in &parts {
            grad.iter_mut().zip(&part.grad).for_each(|(a, b)| *a += b);
            loss += part.loss;
            used += part.used;
            plane_grad.iter_mut().zip(part.plane_grad).for_each(|(a, b)| *a += b);
        }
        ShadingSums { grad, loss, used, plane_grad }
    }
}

/// The hits whose pixel can carry shading: object hits off the silhouette band, with at
/// least three photos usable there.
pub(crate) fn shading_pixels(hit_list: &[Hit], images: &ShadingImages, min_intensity: f32) -> Vec<u32> {
    usable_pixels(hit_list, images, min_intensity, true)
}

/// The same for the hits on the learned floor plane.
pub(crate) fn floor_shading_pixels(hit_list: &[Hit], images: &ShadingImages, min_intensity: f32) -> Vec<u32> {
    usable_pixels(hit_list, images, min_intensity, false)
}

fn usable_pixels(hit_list: &[Hit], images: &ShadingImages, min_intensity: f32, on_object: bool) -> Vec<u32> {
    hit_list
        .iter()
        .enumerate()
        .filter(|(_, h)| h.on_object == on_object && h.edge.is_none())
        .filter(|(_, h)| {
            let p = h.pixel as usize;
            let usable = (0..images.intensity.len())
                .filter(|&j| images.weight[j][p] > 0.0 && images.intensity[j][p] > min_intensity)
                .count();
            usable >= 3
        })
        .map(|(i, _)| i as u32)
        .collect()
}

#[cfg(test)]
mod tests;
