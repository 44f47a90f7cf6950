//! The expected signal: per pixel and light, the intensity the pixel would show if lit.
//!
//! Ground pixels (a rig with a ground plane, outside the silhouette) use the plane's irradiance
//! `E_i = max(n . l_i, 0) / r_i^2` and a fit of `I_i = rho E_i + a` (see [`fit_ground`]);
//! object pixels fit `I_i = max(b . g_i, 0) + a` at candidate depths along the ray (see
//! [`fit_free`]); pixels with nothing known take the robust upper statistic `U` (see the
//! parent module's doc for the whole model).

use rayon::prelude::*;

use super::MaskError;
use crate::capture::Capture;
use crate::rig::{Ground, Rig};

/// The second largest value sets the albedo when it is at least this fraction of the largest.
pub const UPPER_STAT_AGREE: f32 = 0.7;

/// Where a pixel's point is and how it is lit, before knowing the shadows; the numbers are
/// written into a [`Scratch`] so that no pixel allocates.
enum PixelModel {
    /// On the ground plane: irradiance per light (cosine over squared distance) in `Scratch::e`.
    Ground,
    /// Somewhere near a known camera-frame point, normal unknown: for each of this many
    /// candidate points, per light the vector `g_i = l_i / r_i^2` (or `l_i` for a directional
    /// light) in `Scratch::cands`, for `I_i = max(b . g_i, 0)`.
    Free(usize),
    /// Nothing known.
    Unknown,
}

/// Per-thread buffers of [`expected_signal`].
#[derive(Default)]
struct Scratch {
    /// The pixel's intensities, one per light.
    vals: Vec<f32>,
    /// Ground irradiance per light.
    e: Vec<f32>,
    /// Candidate-major `g_i` vectors of the free-normal model.
    cands: Vec<nalgebra::Vector3<f64>>,
    /// Prediction of the current candidate.
    pred: Vec<f32>,
    /// Lights taken as lit by a fit.
    lit: Vec<bool>,
    /// Values of the lights taken as shadowed (their median is the offset).
    dark: Vec<f32>,
    /// With light groups: the per-photo sums of `e` or of one candidate's `g_i`.
    e_photo: Vec<f32>,
    /// With light groups: one candidate's `g` vectors summed per photo.
    g_photo: Vec<nalgebra::Vector3<f64>>,
}

/// The robust upper statistic `U` of the module doc.
fn upper_stat(values: impl Iterator<Item = f32>) -> f32 {
    let (mut a0, mut a1) = (0.0f32, 0.0f32);
    for a in values {
        if a > a0 {
            a1 = a0;
            a0 = a;
        } else if a > a1 {
            a1 = a;
        }
    }
    if a1 >= UPPER_STAT_AGREE * a0 {
        a1
    } else {
        a0
    }
}

/// Lights measuring at least this fraction of the brightest start the free-normal fit as lit.
const FIT_LIT_START: f32 = 0.3;
/// After a fit, lights measuring at least this fraction of the prediction count as lit.
const FIT_LIT: f32 = 0.5;
/// Fits of the free-normal model (each re-selects the lit lights).
const FIT_ROUNDS: usize = 4;
/// Lights whose cosine to the fitted normal is under this are left out of the free-normal fit
/// when the fit has an offset (see [`fit_free`]). On rig-chair (object pixels, truth rig, offset
/// always on) 0.03 / 0.07 / 0.15 gave worst light 1997 / 1423 / 2417 wrong pixels, trading
/// light 001 against light 009.
const FIT_COS_MIN: f64 = 0.07;
/// Lights the free-normal fit leaves dark needed to estimate its offset.
const FIT_DARK_MIN: usize = 3;
/// Range of the free-normal fit's offset, as fractions of the pixel's brightest value (see
/// [`fit_free`]). Chosen on object pixels (Python replica of the fit, no hysteresis): [0.02,
/// 0.1] gave worst-light errors 1540 on rig-chair (4888 without the offset) and 2989 on the
/// 512 x 512 synthetic stress capture (2877 without); no lower bound gave 3803 there.
const FIT_OFFSET_MIN: f32 = 0.02;
/// Upper end of the offset range (see [`FIT_OFFSET_MIN`]).
const FIT_OFFSET_MAX: f32 = 0.1;
/// Candidate depths along the ray for a pixel off the ground.
const DEPTH_CANDIDATES: usize = 6;
/// Below this cosine (fitted normal, light) the label is unsure (marked by a negative expected
/// signal), and a pixel brighter than [`GRAZING_MAX_RATIO`] times the direct light expected
/// is taken as lit by light bounced off the object, i.e. in shadow of the lamp.
pub const GRAZING_MAX_RATIO: f32 = 1.3;
/// Cosine under which light grazes a surface of fitted normal.
pub const COS_FLOOR: f64 = 0.25;

/// Per pixel, per light (pixel-major, `npix * n`): the intensity the pixel would show if lit;
/// 0 where the surface faces away from the light, negated where the light grazes it
/// (see [`COS_FLOOR`]).
///
/// With `groups` (photo `i` of `intensity` lit by the lights `groups[i]`, the rig holding one
/// entry per light) the fits run on the photos with each photo's irradiance the sum of its
/// lights' (ground: `sum_j E_j`, exact; object: `g = sum_j g_j`, which ignores a light of the
/// group behind the fitted tangent plane), and the result is per light of the rig
/// (`npix * lights`): `rho E_j` on the ground, `b . g_j` on the object.
pub(crate) fn expected_signal(
    intensity: &[Vec<f32>],
    cap: &Capture,
    rig: Option<&Rig>,
    sil: Option<&[bool]>,
    groups: Option<&[Vec<usize>]>,
) -> Result<(Vec<f32>, Vec<f32>), MaskError> {
    let (w, h) = (cap.image_size.0 as usize, cap.image_size.1 as usize);
    let npix = w * h;
    let n = intensity.len();
    // Entries per pixel of the result: one per photo, or with groups one per light.
    let n_out = match (groups, rig) {
        (Some(_), Some(r)) => r.lights.len(),
        _ => n,
    };
    let groups = groups.filter(|_| rig.is_some());
    if let Some(r) = rig {
        if (r.camera.width as usize, r.camera.height as usize) != (w, h) {
            return Err(MaskError::Invalid(format!(
                "the rig's camera is {}x{} but the images of {} are {w}x{h}",
                r.camera.width,
                r.camera.height,
                cap.root.display()
            )));
        }
    }
    let plane = rig.and_then(|r| match r.ground {
        Ground::Plane { n_cam, d } => Some((nalgebra::Vector3::from(n_cam), d)),
        Ground::None | Ground::Surface(_) => None,
    });
    // A known non-planar ground: its point and true normal per pixel.
    let surface = rig.and_then(|r| r.ground.surface());
    let bound_cam =
        rig.and_then(|r| r.bound.map(|b| (r.cam_from_world * nalgebra::Point3::from(b.center)).coords));
    let light_scale = rig.map_or(1.0, |r| {
        let mut d: Vec<f64> = r
            .lights
            .iter()
            .filter_map(|l| match l {
                crate::rig::Light::Point { position } => Some(nalgebra::Vector3::from(*position).norm()),
                crate::rig::Light::Directional { .. } => None,
            })
            .collect();
        d.sort_by(f64::total_cmp);
        d.get(d.len() / 2).copied().unwrap_or(1.0)
    });
    let model = |p: usize, s: &mut Scratch| -> PixelModel {
        let Some(rig) = rig else { return PixelModel::Unknown };
        let Some(dir) = rig.camera.pixel_ray((p % w) as f64, (p / w) as f64) else {
            return PixelModel::Unknown;
        };
        let ray = crate::geom::Ray { origin: nalgebra::Vector3::zeros(), dir };
        let on_surface = surface.and_then(|g| g.along_ray(&dir));
        let t_plane = plane
            .and_then(|(nv, d)| crate::geom::ray_plane(&ray, &nv, d))
            .filter(|&t| t > 0.0)
            .or(on_surface.map(|(x, _)| x.norm()));
        let on_object = sil.is_some_and(|s| s[p]) || plane.is_none() && surface.is_none();
        if !on_object {
            let ground = match (t_plane, plane) {
                (Some(t), Some((nv, _))) => Some((dir * t, nv)),
                _ => on_surface,
            };
            if let Some((x, nv)) = ground {
                s.e.clear();
                s.e.extend(rig.lights.iter().map(|l| {
                    let (lv, r) = l.toward(&x);
                    let c = nv.dot(&lv).max(0.0);
                    if r.is_finite() {
                        (c / (r * r)) as f32
                    } else {
                        c as f32
                    }
                }));
                return PixelModel::Ground;
            }
        }
        // The point is unknown along the ray: candidates within the bound (or the plane
        // point), the fit with the smallest residual wins.
        let range = match (bound_cam, t_plane) {
            (Some(c), tp) => {
                let b = rig.bound.map_or(0.0, |b| b.radius);
                match crate::geom::ray_sphere(&ray, &c, b) {
                    Some((t0, t1)) => {
                        let t1 = tp.map_or(t1, |tp| t1.min(tp));
                        (t0.max(0.0), t1.max(t0.max(0.0)))
                    }
                    None => {
                        let t = dir.dot(&c).max(0.0);
                        (t, t)
                    }
                }
            }
            (None, Some(tp)) => (tp, tp),
            // No bound, no ground: the scene lies somewhere in front of the camera at the
            // lights' scale (a rig lights its object from about its own distance).
            (None, None) => (0.3 * light_scale, 1.2 * light_scale),
        };
        let steps = if range.1 > range.0 { DEPTH_CANDIDATES } else { 1 };
        s.cands.clear();
        for k in 0..steps {
            let f = if steps > 1 { k as f64 / (steps - 1) as f64 } else { 0.5 };
            let x = dir * (range.0 + f * (range.1 - range.0));
            s.cands.extend(rig.lights.iter().map(|l| {
                let (lv, r) = l.toward(&x);
                if r.is_finite() {
                    lv / (r * r)
                } else {
                    lv
                }
            }));
        }
        PixelModel::Free(steps)
    };
    let mut out = vec![0f32; npix * n_out];
    let mut ambient = vec![0f32; npix];
    if let Some(groups) = groups {
        out.par_chunks_mut(n_out.max(1) * w.max(1))
            .zip(ambient.par_chunks_mut(w.max(1)))
            .enumerate()
            .for_each_init(Scratch::default, |s, (y, (rows, ambs))| {
                for (x, (row, amb)) in rows.chunks_exact_mut(n_out.max(1)).zip(ambs.iter_mut()).enumerate() {
                    let p = y * w + x;
                    s.vals.clear();
                    s.vals.extend(intensity.iter().map(|img| img[p]));
                    let m = model(p, s);
                    grouped_pixel(m, groups, s, row, amb);
                }
            });
        return Ok((out, ambient));
    }
    // Rows in parallel, one scratch per worker: the per-pixel work is a few small fits.
    out.par_chunks_mut(n.max(1) * w.max(1)).zip(ambient.par_chunks_mut(w.max(1))).enumerate().for_each_init(
        Scratch::default,
        |s, (y, (rows, ambs))| {
            for (x, (row, amb)) in rows.chunks_exact_mut(n.max(1)).zip(ambs.iter_mut()).enumerate() {
                let p = y * w + x;
                s.vals.clear();
                s.vals.extend(intensity.iter().map(|img| img[p]));
                match model(p, s) {
                    PixelModel::Ground => {
                        let (rho, a) = fit_ground(&s.e, &s.vals, &mut s.dark);
                        *amb = a;
                        for (r, &e) in row.iter_mut().zip(&s.e) {
                            *r = if e > 0.0 { rho * e } else { 0.0 };
                        }
                    }
                    PixelModel::Free(steps) => {
                        let mut best = f64::INFINITY;
                        s.pred.resize(n, 0.0);
                        // Taken out while `fit_free` borrows the scratch, put back after.
                        let cands = std::mem::take(&mut s.cands);
                        for g in cands.chunks_exact(n.max(1)).take(steps) {
                            if let Some((cost, a, _)) = fit_free(g, s) {
                                if cost < best {
                                    best = cost;
                                    row.copy_from_slice(&s.pred);
                                    *amb = a;
                                }
                            }
                        }
                        s.cands = cands;
                        if !best.is_finite() {
                            row.fill(upper_stat(s.vals.iter().copied()));
                        }
                    }
                    PixelModel::Unknown => row.fill(upper_stat(s.vals.iter().copied())),
                }
            }
        },
    );
    Ok((out, ambient))
}

/// With light groups, a ground photo at this fraction of its all-lit prediction or more counts
/// as all lit in the albedo fit: above the partial level of two lights under a 9:1 ratio
/// (the brighter alone gives under 0.9 of all lit), below the sRGB noise on dark squares (a few
/// percent).
const GROUP_LIT_RATIO: f32 = 0.9;

/// One pixel of [`expected_signal`] with light groups: the fit on the photos (each photo's
/// irradiance the sum of its lights'), the prediction per light into `row`.
fn grouped_pixel(m: PixelModel, groups: &[Vec<usize>], s: &mut Scratch, row: &mut [f32], amb: &mut f32) {
    let nl = row.len();
    match m {
        PixelModel::Ground => {
            s.e_photo.clear();
            s.e_photo.extend(groups.iter().map(|g| g.iter().map(|&j| s.e[j]).sum::<f32>()));
            // No ambient offset: the photos under the threshold are not ambient alone here (a
            // photo whose brighter light is shadowed is lit by the others), so their median is
            // not the offset; the dark frame, subtracted, holds the room light.
            // The slope is refitted on the photos within GROUP_LIT_RATIO of all lit (a photo
            // lit by some of its lights only would pull it down).
            let (mut rho, _) = fit_ground(&s.e_photo, &s.vals, &mut s.dark);
            for _ in 0..2 {
                let (mut sev, mut see) = (0f32, 0f32);
                for (&e, &v) in s.e_photo.iter().zip(&s.vals) {
                    if e > 0.0 && v >= GROUP_LIT_RATIO * rho * e {
                        sev += e * v;
                        see += e * e;
                    }
                }
                if see > 0.0 && sev > 0.0 {
                    rho = sev / see;
                }
            }
            *amb = 0.0;
            for (r, &e) in row.iter_mut().zip(&s.e) {
                *r = if e > 0.0 { rho * e } else { 0.0 };
            }
        }
        PixelModel::Free(steps) => {
            let mut best = f64::INFINITY;
            s.pred.resize(groups.len(), 0.0);
            let cands = std::mem::take(&mut s.cands);
            for g in cands.chunks_exact(nl.max(1)).take(steps) {
                let mut gp = std::mem::take(&mut s.g_photo);
                let fit = fit_free_grouped(g, groups, &s.vals, &mut gp);
                s.g_photo = gp;
                if let Some((cost, b)) = fit {
                    if cost < best {
                        best = cost;
                        // As on the ground: the photos left dark are not ambient alone.
                        *amb = 0.0;
                        let bn = b.norm();
                        for (r, gj) in row.iter_mut().zip(g) {
                            let pred = b.dot(gj);
                            let floor = COS_FLOOR * bn * gj.norm();
                            *r = if pred <= 0.0 {
                                0.0
                            } else if pred < floor {
                                -(pred as f32)
                            } else {
                                pred as f32
                            };
                        }
                    }
                }
            }
            s.cands = cands;
            if !best.is_finite() {
                // Nothing fitted: the photo's upper statistic shared among its lights.
                let k = groups.iter().map(Vec::len).sum::<usize>() as f32 / groups.len().max(1) as f32;
                row.fill(upper_stat(s.vals.iter().copied()) / k.max(1.0));
            }
        }
        PixelModel::Unknown => {
            let k = groups.iter().map(Vec::len).sum::<usize>() as f32 / groups.len().max(1) as f32;
            row.fill(upper_stat(s.vals.iter().copied()) / k.max(1.0));
        }
    }
}

/// The free-normal fit on grouped photos: `I_g = sum_{j in g} V_j max(b . g_j, 0)` with the
/// visibilities `V_j` unknown. Starting from every light lit and `b` fitted on the photos at
/// [`FIT_LIT_START`] of the brightest or more, each round decodes every photo's lit lights as
/// the subset whose predicted sum is nearest the photo, then refits `b` by least squares on
/// the photos with something lit (`I_g = b . sum_{j lit, b . g_j > 0} g_j`, linear once the
/// set is fixed). Returns the residual variance relative to the brightest photo, and `b`.
fn fit_free_grouped(
    g: &[nalgebra::Vector3<f64>],
    groups: &[Vec<usize>],
    vals: &[f32],
    gp: &mut Vec<nalgebra::Vector3<f64>>,
) -> Option<(f64, nalgebra::Vector3<f64>)> {
    let top = vals.iter().copied().fold(0.0f32, f32::max) as f64;
    if top <= 0.0 {
        return None;
    }
    // Per photo, the summed g of the lights taken as lit (all of them to start).
    gp.clear();
    gp.extend(groups.iter().map(|grp| grp.iter().map(|&j| g[j]).sum::<nalgebra::Vector3<f64>>()));
    let mut use_photo: Vec<bool> = vals.iter().map(|&v| v as f64 >= FIT_LIT_START as f64 * top).collect();
    let mut b = nalgebra::Vector3::zeros();
    for _ in 0..FIT_ROUNDS {
        let mut ata = nalgebra::Matrix3::<f64>::zeros();
        let mut atb = nalgebra::Vector3::<f64>::zeros();
        let mut k = 0;
        for (i, gi) in gp.iter().enumerate().filter(|&(i, _)| use_photo[i]) {
            ata += gi * gi.transpose();
            atb += gi * vals[i] as f64;
            k += 1;
        }
        if k < 3 {
            return None;
        }
        b = ata.try_inverse()? * atb;
        // Decode each photo's lit lights at this b.
        let mut changed = false;
        for (i, grp) in groups.iter().enumerate() {
            let kk = grp.len().min(crate::capture::config::MAX_GROUP_LIGHTS);
            let pred: Vec<f64> = grp.iter().take(kk).map(|&j| b.dot(&g[j]).max(0.0)).collect();
            let (mut best, mut best_d) = (0u32, f64::INFINITY);
            for t in 0u32..(1 << kk) {
                let sum: f64 = (0..kk).filter(|&m| t & (1 << m) != 0).map(|m| pred[m]).sum();
                let d = (vals[i] as f64 - sum).abs();
                if d < best_d {
                    best_d = d;
                    best = t;
                }
            }
            let next: nalgebra::Vector3<f64> =
                (0..kk).filter(|&m| best & (1 << m) != 0 && pred[m] > 0.0).map(|m| g[grp[m]]).sum();
            let used = best != 0 && next.norm() > 0.0;
            changed |= used != use_photo[i] || next != gp[i];
            use_photo[i] = used;
            gp[i] = next;
        }
        if !changed {
            break;
        }
    }
    let (mut sse, mut k) = (0f64, 0usize);
    for (i, gi) in gp.iter().enumerate().filter(|&(i, _)| use_photo[i]) {
        sse += (vals[i] as f64 - b.dot(gi)).powi(2);
        k += 1;
    }
    if k < 3 {
        return None;
    }
    Some((sse / (k.saturating_sub(3).max(1) as f64) / top.powi(2), b))
}

/// Rounds of the ground pixel's (albedo, ambient) fit.
const GROUND_ROUNDS: usize = 3;

/// Albedo-times-scale `rho` and ambient `a` of a ground pixel from `I_i = rho E_i + a` (lit
/// lights) and `I_i = a` (shadowed ones): starting from the upper statistic and no ambient, the
/// lights under `a + rho E_i / 2` are shadowed, `a` is their median (0 when the pixel is never
/// shadowed: then every light is lit and no offset is needed to split), and `rho` the least
/// squares slope of `I_i - a` over `E_i` on the lit ones (noise is about uniform in `I`, so
/// bright lights weigh most, which a ratio statistic does not do).
fn fit_ground(e: &[f32], vals: &[f32], dark: &mut Vec<f32>) -> (f32, f32) {
    let mut rho = upper_stat(e.iter().zip(vals).filter(|(&ei, _)| ei > 0.0).map(|(&ei, &v)| v / ei));
    let mut a = 0f32;
    // The split as a bit set (when the lights fit in one): the same split as the round before
    // gives the same (rho, a) again, so the fit has converged.
    let mut last_split: Option<u64> = None;
    for _ in 0..GROUND_ROUNDS {
        dark.clear();
        let mut split = 0u64;
        // One pass: sum e (v - a') = sum e v - a' sum e, with a' known only after the split.
        let (mut sev, mut se, mut see) = (0f32, 0f32, 0f32);
        for (i, (&ei, &v)) in e.iter().zip(vals).enumerate() {
            if ei <= 0.0 || v < a + 0.5 * rho * ei {
                dark.push(v);
                split |= 1u64.checked_shl(i as u32).unwrap_or(0);
            } else {
                sev += ei * v;
                se += ei;
                see += ei * ei;
            }
        }
        if e.len() <= 64 && last_split == Some(split) {
            break;
        }
        last_split = Some(split);
        a = lower_median(dark);
        let sxy = sev - a * se;
        if see > 0.0 && sxy > 0.0 {
            rho = sxy / see;
        }
    }
    (rho, a)
}

/// The lower median of `v` (reordered), 0 when empty.
fn lower_median(v: &mut [f32]) -> f32 {
    if v.is_empty() {
        return 0.0;
    }
    let k = (v.len() - 1) / 2;
    *v.select_nth_unstable_by(k, f32::total_cmp).1
}

/// Lambertian fit with a free normal and an offset: `I_i = max(b . g_i, 0) + a` over the
/// lights taken as lit, least squares in `b`, re-selecting the lit lights from the prediction.
/// `a` is the light that arrives without the lamp (ambient, and light bounced off the rest of
/// the object: it lifts every light alike, shadowed or not): the median of the lights the fit
/// does not light, when at least [`FIT_DARK_MIN`] of them and when it lies within
/// [`FIT_OFFSET_MIN`, `FIT_OFFSET_MAX`] of the brightest value (else 0: below, it is sensor
/// noise clamped at 0; above, the "dark" lights are dim lit ones). Without it the lit values
/// carry the offset and tilt `b` toward the lights that only bounce reaches. With an offset,
/// lights whose fitted cosine is under [`FIT_COS_MIN`] are left out of the least squares:
/// bounce outweighs their direct light, and a shadowed one of them taken as lit turns the
/// normal toward itself (rig-chair light 001 on the chair back, cosine -0.04, was predicted lit
/// at its bounce level). Without bounce (the rig renderer) the grazing lights are kept: there a
/// lit one (cosine 0.045 on the same chair back) is signal, and leaving it out costs more.
///
/// Reads `s.vals`, writes the prediction (without the offset) to `s.pred`; returns the residual
/// variance (relative to the brightest value) and `a`; `None` when fewer than three lights are
/// lit or the system is degenerate.
fn fit_free(g: &[nalgebra::Vector3<f64>], s: &mut Scratch) -> Option<(f64, f32, nalgebra::Vector3<f64>)> {
    let n = g.len();
    let vals = &s.vals;
    let top = vals.iter().copied().fold(0.0f32, f32::max);
    if top <= 0.0 {
        return None;
    }
    s.lit.clear();
    s.lit.extend(vals.iter().map(|&v| v >= FIT_LIT_START * top));
    let lit = &mut s.lit;
    let mut b = nalgebra::Vector3::zeros();
    let mut a = 0f32;
    for _ in 0..FIT_ROUNDS {
        let mut ata = nalgebra::Matrix3::<f64>::zeros();
        let mut atb = nalgebra::Vector3::<f64>::zeros();
        let mut k = 0;
        for i in (0..n).filter(|&i| lit[i]) {
            ata += g[i] * g[i].transpose();
            atb += g[i] * (vals[i] - a) as f64;
            k += 1;
        }
        if k < 3 {
            return None;
        }
        b = ata.try_inverse()? * atb;
        let bn = b.norm();
        s.dark.clear();
        for i in 0..n {
            let pred = b.dot(&g[i]) as f32;
            if !(pred > 0.0 && vals[i] - a >= FIT_LIT * pred) {
                s.dark.push(vals[i]);
            }
        }
        let mut a_next = if s.dark.len() >= FIT_DARK_MIN { lower_median(&mut s.dark) } else { 0.0 };
        if !(FIT_OFFSET_MIN * top..=FIT_OFFSET_MAX * top).contains(&a_next) {
            a_next = 0.0;
        }
        let mut changed = a_next != a;
        for i in 0..n {
            let pred = b.dot(&g[i]);
            let next = pred > 0.0
                && vals[i] - a_next >= FIT_LIT * pred as f32
                && (a_next == 0.0 || pred >= FIT_COS_MIN * bn * g[i].norm());
            changed |= next != lit[i];
            lit[i] = next;
        }
        a = a_next;
        if !changed {
            break;
        }
    }
    let (mut sse, mut k) = (0f64, 0usize);
    let bn = b.norm();
    for i in 0..n {
        let pred = b.dot(&g[i]);
        // Light arriving from near the tangent plane: the fitted normal is least sure there,
        // and light bounced off the object outweighs the direct light.
        let floor = COS_FLOOR * bn * g[i].norm();
        s.pred[i] = if pred <= 0.0 {
            0.0
        } else if pred < floor {
            -(pred as f32)
        } else {
            pred as f32
        };
        if lit[i] {
            sse += ((vals[i] - a) as f64 - pred).powi(2);
            k += 1;
        }
    }
    if k < 3 {
        return None;
    }
    // Residual variance per degree of freedom, relative to the signal.
    Some((sse / (k.saturating_sub(3).max(1) as f64) / (top as f64).powi(2), a, b))
}
