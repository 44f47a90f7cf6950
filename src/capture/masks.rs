//! Shadow masks from the `lights/` photos: for each light, which pixels see a point the light
//! reaches, and how sure that is.
//!
//! A fixed grey threshold fails on photos (a lit black square is darker than a shadowed white
//! one, ambient light lifts shadows, grazing light makes lit surfaces dark), so each pixel is
//! compared with what it would show if lit:
//!
//! ```text
//! I_i(p)   = max(L_i(p) - D(p), 0)            linear luminance of light i minus the dark frame
//! E_i(p)   = max(n . l_i, 0) / r_i^2          ground pixels with a rig: irradiance of the plane
//!                                             point X(p) (n up, l_i unit toward the light,
//!                                             r_i = |light - X|; max(n . l_i, 0) if directional)
//! E_i(p)   = 1                                no rig: unknown, uniform (object: see below)
//! rho(p)   = U_i { I_i(p) / E_i(p) : E_i(p) > 0 }   robust upper statistic over the lights
//! r_i(p)   = I_i(p) / (rho(p) E_i(p))         about 1 when lit, about 0 in shadow
//! ```
//!
//! `U` is the second largest value when it is within [`UPPER_STAT_AGREE`] of the largest (one
//! bright outlier does not set the albedo), else the largest (a pixel lit by one light only).
//! On the ground `U` only starts a fit of `I_i = rho E_i + a` with an ambient offset `a` (see
//! `fit_ground`), and the ratio is `(I_i - a) / (rho E_i)`.
//!
//! On the object (inside the silhouette) with a rig the normal is unknown but the point lies
//! within the bound: at [`DEPTH_CANDIDATES`] depths along the ray, `I_i = max(b . g_i, 0) + a`
//! is fitted (`g_i = l_i / r_i^2`, `b` = albedo times normal, `a` the ambient and bounced light
//! that reaches the point whatever the lamp does; see `fit_free`), the smallest residual wins,
//! and the ratio is `(I_i - a) / (b . g_i)`. Lights at a grazing fitted angle are unsure, and
//! one brighter than [`GRAZING_MAX_RATIO`] times its prediction is taken as lit by bounce only.
//!
//! Without a ground plane (e.g. DeepShadow imports, bound or not) the
//! expected signal is unknown and a ratio to the upper statistic fails (grazing light makes lit
//! pixels darker than shadows lifted by bounced light); each photo is then split by intensity:
//! shadow under `FLOOR_FRACTION` of the Otsu split of `ln(I + eps)` ([`floor_split`]), no
//! hysteresis, specks under `npix / FLOOR_SPECK_DIV` flipped.
//!
//! Per image the ratio is thresholded automatically: Otsu's two-class split `t` of the histogram
//! of `r_i` over the pixels with a usable expected signal, with class means `m0 < t < m1`.
//! Hysteresis: pixels below `t - h (t - m0)` are shadow seeds, pixels below `t + h (m1 - t)`
//! are shadow when 4-connected to a seed. Then connected regions (shadow or lit) smaller than
//! `speck_px` are flipped.
//!
//! Confidence, in [0, 1]: `min(1, |r - t| / (s (m - t)))` with `m` the mean of the class `r` is
//! in and `s` = [`CONFIDENCE_SPAN`], times `min(1, rho E / min_signal)` (a tiny expected signal
//! is noise), capped at [`UNSURE`] for saturated input pixels and pixels whose label the
//! hysteresis or the speck filter changed.
//!
//! Given masks (`masks/`) are used as they are: 1 lit, 0 shadow, soft values between, confidence
//! `|2 m - 1|` (1 for binary masks).
//!
//! The silhouette ([`silhouette`]: where the object may be seen) uses what the capture holds;
//! see its documentation.

use rayon::prelude::*;
use thiserror::Error;

use super::config::Encoding;
use super::{image_io, Capture, CaptureError};
use crate::rig::{Ground, Rig};

/// The second largest value sets the albedo when it is at least this fraction of the largest.
pub const UPPER_STAT_AGREE: f32 = 0.7;
/// Distance from the threshold, as a fraction of the distance to the class mean, at which a
/// pixel is fully confident.
pub const CONFIDENCE_SPAN: f32 = 0.5;
/// Confidence given to pixels that are unsure by nature (saturated, relabelled).
pub const UNSURE: f32 = 0.3;

/// What can go wrong while making masks.
#[derive(Debug, Error)]
pub enum MaskError {
    /// Reading the capture.
    #[error(transparent)]
    Capture(#[from] CaptureError),
    /// Inputs that do not fit together.
    #[error("{0}")]
    Invalid(String),
}

/// Settings of the thresholding.
#[derive(Clone, Debug, PartialEq)]
pub struct MaskOptions {
    /// Shadow or lit regions smaller than this many pixels are flipped.
    pub speck_px: usize,
    /// Hysteresis band, as a fraction of the distance from the threshold to each class mean.
    pub hysteresis: f32,
    /// Expected signal (linear, 1 = white) below which a pixel is unsure; the default is the
    /// linear value of 8/255 in sRGB, a few 8-bit noise steps.
    pub min_signal: f32,
    /// Input values (linear) at or above this are saturated.
    pub saturation: f32,
    /// Dilation of the silhouette, pixels (it only has to be generous).
    pub silhouette_grow_px: usize,
}

impl Default for MaskOptions {
    fn default() -> Self {
        MaskOptions {
            speck_px: 6,
            hysteresis: 0.3,
            min_signal: image_io::srgb_to_linear(8.0 / 255.0),
            saturation: image_io::srgb_to_linear(254.5 / 255.0),
            silhouette_grow_px: 2,
        }
    }
}

/// The masks of a capture: what the reconstruction reads.
#[derive(Clone, Debug, PartialEq)]
pub struct ShadowObservations {
    /// Per light, per pixel: 1 lit, 0 shadow (soft values only when given so).
    pub masks: Vec<Vec<f32>>,
    /// Per light, per pixel confidence in [0, 1].
    pub confidence: Vec<Vec<f32>>,
    /// Per pixel: true where the object may be seen; `None` when the capture cannot tell.
    pub silhouette: Option<Vec<bool>>,
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Per light: the ratio threshold used (`None` for given masks).
    pub thresholds: Vec<Option<f32>>,
    /// True when the masks came from `masks/`.
    pub given: bool,
}

fn load_grey_all(cap: &Capture, paths: &[&std::path::Path]) -> Result<Vec<Vec<f32>>, MaskError> {
    paths.par_iter().map(|p| cap.load_grey(p).map(|i| i.data).map_err(MaskError::from)).collect()
}

/// Shadow masks for every light of `cap`: given ones, or thresholded from `lights/`.
pub fn threshold(
    cap: &Capture,
    rig: Option<&Rig>,
    opts: &MaskOptions,
) -> Result<ShadowObservations, MaskError> {
    let (width, height) = cap.image_size;
    let npix = (width * height) as usize;
    let n = cap.lights.len();
    if let Some(r) = rig {
        if r.lights.len() != n {
            return Err(MaskError::Invalid(format!(
                "the rig has {} lights but {} has {n} images in lights/",
                r.lights.len(),
                cap.root.display()
            )));
        }
    }
    if !cap.masks.is_empty() {
        let sil = silhouette_from(cap, opts, None)?;
        let masks: Vec<Vec<f32>> = cap
            .masks
            .par_iter()
            .map(|m| {
                image_io::load_linear(&m.path, Encoding::Linear)
                    .map(|i| i.to_grey().data.into_iter().map(|v| v.clamp(0.0, 1.0)).collect::<Vec<f32>>())
            })
            .collect::<Result<_, _>>()?;
        let confidence = masks.iter().map(|m| m.iter().map(|&v| (2.0 * v - 1.0).abs()).collect()).collect();
        return Ok(ShadowObservations {
            masks,
            confidence,
            silhouette: sil,
            width,
            height,
            thresholds: vec![None; n],
            given: true,
        });
    }

    let no_geometry = match rig {
        Some(r) => matches!(r.ground, Ground::None),
        None => cap.config.board.is_none(),
    };
    let paths: Vec<&std::path::Path> = cap.lights.iter().map(|l| l.path.as_path()).collect();
    let mut raw = load_grey_all(cap, &paths)?;
    let mut dark = match &cap.dark {
        Some(p) => Some(cap.load_grey(p)?.data),
        None => None,
    };
    // The geometry-free split and its silhouette (`floor_split`, FLOOR_LOG_EPS, FLOOR_FRACTION,
    // the speck size) were measured on DeepShadow's photos passed through the sRGB curve
    // (worst light 0.996 cactus, 0.986 sine_surface); read as the linear values they are, the
    // same constants gave 0.987 and 0.840. So that split works on the curve's contrast
    // whatever the encoding.
    if no_geometry && cap.config.encoding == crate::capture::config::Encoding::Linear {
        let curve = crate::capture::image_io::srgb_to_linear;
        raw.par_iter_mut().for_each(|l| l.iter_mut().for_each(|v| *v = curve(*v)));
        if let Some(d) = dark.as_mut() {
            d.iter_mut().for_each(|v| *v = curve(*v));
        }
    }
    // The silhouette reuses the decoded photos (decoding is most of the time).
    let sil = silhouette_from(cap, opts, Some((&raw, dark.as_deref())))?;
    let intensity: Vec<Vec<f32>> = raw
        .par_iter()
        .map(|l| match &dark {
            Some(d) => l.iter().zip(d).map(|(&a, &b)| (a - b).max(0.0)).collect(),
            None => l.clone(),
        })
        .collect();
    let (w, h) = (width as usize, height as usize);
    // No ground plane: nothing known has a known normal (a bound says where the surface may
    // be, not how it faces the light), so the expected signal is unknown; the photo itself is
    // split into its dark (shadow) and bright classes (see `floor_split`). DeepShadow imports
    // carry a bound: the bound-based candidates gave 0.75 / 0.93 worst agreement there
    // against 0.986 / 0.996 for the split.
    if no_geometry {
        let speck = opts.speck_px.max(npix / FLOOR_SPECK_DIV);
        let per_light: Vec<(Vec<f32>, Vec<f32>, f32)> = intensity
            .par_iter()
            .zip(&raw)
            .map(|(img, raw_i)| {
                let floor = floor_split(img);
                let ratio: Vec<f32> = img.iter().map(|&v| v / (2.0 * floor)).collect();
                let signal = vec![2.0 * floor; npix];
                let saturated: Vec<bool> = raw_i.iter().map(|&v| v >= opts.saturation).collect();
                let facing = vec![true; npix];
                let split = class_means(&ratio, 0.5);
                let o = MaskOptions { speck_px: speck, hysteresis: 0.0, ..opts.clone() };
                let (m, c, _) = label_image(&ratio, &signal, &saturated, &facing, w, h, &o, Some(split));
                (m, c, floor)
            })
            .collect();
        return Ok(collect_labels(per_light, sil, width, height));
    }
    let (expected, ambient) = expected_signal(&intensity, cap, rig, sil.as_deref())?;

    let per_light: Vec<(Vec<f32>, Vec<f32>, f32)> = (0..n)
        .into_par_iter()
        .map(|i| {
            let mut ratio = vec![0f32; npix];
            let mut signal = vec![0f32; npix];
            let mut facing = vec![true; npix];
            let mut unsure = vec![false; npix];
            for p in 0..npix {
                let mut s = expected[p * n + i];
                // Negative and non-zero: grazing light, with the floor's expected signal.
                if s < 0.0 {
                    s = -s;
                    unsure[p] = true;
                }
                signal[p] = s;
                facing[p] = s > 0.0;
                ratio[p] = if s > 0.0 { (intensity[i][p] - ambient[p]) / s } else { 0.0 };
                if unsure[p] && ratio[p] > GRAZING_MAX_RATIO {
                    ratio[p] = 0.0;
                }
            }
            let saturated: Vec<bool> =
                raw[i].iter().zip(&unsure).map(|(&v, &u)| u || v >= opts.saturation).collect();
            label_image(&ratio, &signal, &saturated, &facing, w, h, opts, None)
        })
        .collect();
    Ok(collect_labels(per_light, sil, width, height))
}

fn collect_labels(
    per_light: Vec<(Vec<f32>, Vec<f32>, f32)>,
    sil: Option<Vec<bool>>,
    width: u32,
    height: u32,
) -> ShadowObservations {
    let mut masks = Vec::with_capacity(per_light.len());
    let mut confidence = Vec::with_capacity(per_light.len());
    let mut thresholds = Vec::with_capacity(per_light.len());
    for (m, c, t) in per_light {
        masks.push(m);
        confidence.push(c);
        thresholds.push(Some(t));
    }
    ShadowObservations { masks, confidence, silhouette: sil, width, height, thresholds, given: false }
}

/// Offset added to the intensity before its logarithm in [`floor_split`] (linear; about the
/// 8-bit sRGB quantum near black).
pub const FLOOR_LOG_EPS: f32 = 1e-3;
/// Fraction of the log-Otsu split taken as the shadow ceiling in [`floor_split`].
pub const FLOOR_FRACTION: f32 = 0.5;
/// Without geometry, regions smaller than the image's pixel count over this are flipped.
pub const FLOOR_SPECK_DIV: usize = 800;

/// Without an expected signal: the intensity under which a pixel is taken as shadow. Otsu's
/// split `t` of `ln(I + eps)` separates the dark class (shadow: ambient and bounced light only)
/// from the lit class, whose shading spreads it over decades; the split lies inside the
/// lit class's long dark tail (grazing light), so the shadow ceiling is `FLOOR_FRACTION` of it.
pub fn floor_split(img: &[f32]) -> f32 {
    let eps = FLOOR_LOG_EPS;
    let lo = eps.ln();
    let hi = (1.0 + eps).ln() - lo;
    let t = otsu(img.iter().map(|&v| (v.max(0.0) + eps).ln() - lo), hi).map_or(0.5 * hi, |s| s.0);
    (FLOOR_FRACTION * ((t + lo).exp() - eps)).max(1e-6)
}

/// (t, mean below t, mean above t) of `ratio` clamped to [0, 1.5].
fn class_means(ratio: &[f32], t: f32) -> (f32, f32, f32) {
    let (mut s0, mut n0, mut s1, mut n1) = (0f64, 0usize, 0f64, 0usize);
    for &r in ratio {
        let r = r.clamp(0.0, 1.5) as f64;
        if r < t as f64 {
            s0 += r;
            n0 += 1;
        } else {
            s1 += r;
            n1 += 1;
        }
    }
    let m0 = if n0 > 0 { (s0 / n0 as f64) as f32 } else { 0.0 };
    let m1 = if n1 > 0 { (s1 / n1 as f64) as f32 } else { 1.0 };
    (t, m0, m1)
}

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
const COS_FLOOR: f64 = 0.25;

/// Per pixel, per light (pixel-major, `npix * n`): the intensity the pixel would show if lit;
/// 0 where the surface faces away from the light, negated where the light grazes it
/// (see [`COS_FLOOR`]).
fn expected_signal(
    intensity: &[Vec<f32>],
    cap: &Capture,
    rig: Option<&Rig>,
    sil: Option<&[bool]>,
) -> Result<(Vec<f32>, Vec<f32>), MaskError> {
    let (w, h) = (cap.image_size.0 as usize, cap.image_size.1 as usize);
    let npix = w * h;
    let n = intensity.len();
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
        Ground::None => None,
    });
    let bound_cam =
        rig.and_then(|r| r.bound.map(|b| (r.cam_from_world * nalgebra::Point3::from(b.center)).coords));
    let light_scale = rig.map_or(1.0, |r| {
        let mut d: Vec<f64> = r
            .lights
            .iter()
            .filter_map(|l| match l {
                crate::rig::Light::Point { pos_cam } => Some(nalgebra::Vector3::from(*pos_cam).norm()),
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
        let t_plane = plane.and_then(|(nv, d)| crate::geom::ray_plane(&ray, &nv, d)).filter(|&t| t > 0.0);
        let on_object = sil.is_some_and(|s| s[p]) || plane.is_none();
        if !on_object {
            if let (Some(t), Some((nv, _))) = (t_plane, plane) {
                let x = dir * t;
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
    let mut out = vec![0f32; npix * n];
    let mut ambient = vec![0f32; npix];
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
                            if let Some((cost, a)) = fit_free(g, s) {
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
fn fit_free(g: &[nalgebra::Vector3<f64>], s: &mut Scratch) -> Option<(f64, f32)> {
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
    Some((sse / (k.saturating_sub(3).max(1) as f64) / (top as f64).powi(2), a))
}

/// Otsu's threshold of `values` (clamped to [0, hi]) over 256 bins; returns (t, m0, m1).
pub fn otsu(values: impl Iterator<Item = f32>, hi: f32) -> Option<(f32, f32, f32)> {
    const BINS: usize = 256;
    let mut hist = [0u64; BINS];
    let mut total = 0u64;
    for v in values {
        // Adding a half and truncating rounds these non-negative values (faster than round()).
        let b = ((v.clamp(0.0, hi) / hi) * (BINS as f32 - 1.0) + 0.5) as usize;
        hist[b] += 1;
        total += 1;
    }
    if total == 0 {
        return None;
    }
    let centre = |b: usize| (b as f64) * hi as f64 / (BINS as f64 - 1.0);
    let sum_all: f64 = hist.iter().enumerate().map(|(b, &c)| c as f64 * centre(b)).sum();
    let (mut w0, mut s0) = (0f64, 0f64);
    let mut best: Option<(f64, usize, f64, f64)> = None;
    // Empty bins after the best split give the same score: the split goes mid-gap.
    let mut best_end = 0usize;
    for b in 0..BINS - 1 {
        w0 += hist[b] as f64;
        s0 += hist[b] as f64 * centre(b);
        let w1 = total as f64 - w0;
        if w0 == 0.0 || w1 == 0.0 {
            continue;
        }
        let (m0, m1) = (s0 / w0, (sum_all - s0) / w1);
        let between = w0 * w1 * (m0 - m1) * (m0 - m1);
        if best.is_none_or(|bst| between > bst.0 * (1.0 + 1e-12)) {
            best = Some((between, b, m0, m1));
            best_end = b;
        } else if best
            .is_some_and(|bst| hist[b] == 0 && best_end + 1 == b && between >= bst.0 * (1.0 - 1e-12))
        {
            best_end = b;
        }
    }
    let (_, b, m0, m1) = best?;
    // The split lies between bin b and b + 1 (or mid-way across the empty bins after b).
    let t = (centre(b) + centre(best_end + 1)) / 2.0;
    Some((t as f32, m0 as f32, m1 as f32))
}

/// Thresholds one ratio image; returns (mask, confidence, threshold).
fn label_image(
    ratio: &[f32],
    signal: &[f32],
    saturated: &[bool],
    facing: &[bool],
    w: usize,
    h: usize,
    opts: &MaskOptions,
    split: Option<(f32, f32, f32)>,
) -> (Vec<f32>, Vec<f32>, f32) {
    const HI: f32 = 1.5;
    let usable = |p: usize| facing[p] && signal[p] >= opts.min_signal && !saturated[p];
    let (t, m0, m1) = split.unwrap_or_else(|| {
        otsu((0..ratio.len()).filter(|&p| usable(p)).map(|p| ratio[p]), HI).unwrap_or((0.5, 0.0, 1.0))
    });
    let t_lo = t - opts.hysteresis * (t - m0);
    let t_hi = t + opts.hysteresis * (m1 - t);
    // Hysteresis: flood shadow from the seeds through the candidates.
    let mut shadow = vec![false; ratio.len()];
    let mut stack: Vec<usize> = Vec::new();
    for p in 0..ratio.len() {
        if !facing[p] || ratio[p] < t_lo {
            shadow[p] = true;
            stack.push(p);
        }
    }
    while let Some(p) = stack.pop() {
        let (x, y) = (p % w, p / w);
        let mut visit = |q: usize| {
            if !shadow[q] && ratio[q] < t_hi {
                shadow[q] = true;
                stack.push(q);
            }
        };
        if x > 0 {
            visit(p - 1);
        }
        if x + 1 < w {
            visit(p + 1);
        }
        if y > 0 {
            visit(p - w);
        }
        if y + 1 < h {
            visit(p + w);
        }
    }
    remove_specks(&mut shadow, w, h, opts.speck_px);
    let mut mask = vec![0f32; ratio.len()];
    let mut conf = vec![0f32; ratio.len()];
    for p in 0..ratio.len() {
        mask[p] = if shadow[p] { 0.0 } else { 1.0 };
        if !facing[p] {
            conf[p] = 1.0;
            continue;
        }
        let r = ratio[p];
        let raw_shadow = r < t;
        let span = if raw_shadow { t - m0 } else { m1 - t }.max(1e-6);
        let mut c = ((r - t).abs() / (CONFIDENCE_SPAN * span)).min(1.0);
        c *= (signal[p] / opts.min_signal).min(1.0);
        if saturated[p] || raw_shadow != shadow[p] {
            c = c.min(UNSURE);
        }
        conf[p] = c;
    }
    (mask, conf, t)
}

/// Flips 4-connected regions of either label smaller than `min_px` (shadow first, then lit).
pub fn remove_specks(label: &mut [bool], w: usize, h: usize, min_px: usize) {
    remove_regions(label, w, h, min_px, &[true, false]);
}

/// Flips the 4-connected regions of the labels in `targets` smaller than `min_px`.
fn remove_regions(label: &mut [bool], w: usize, h: usize, min_px: usize, targets: &[bool]) {
    if min_px <= 1 {
        return;
    }
    let mut seen = vec![false; label.len()];
    for &target in targets {
        seen.fill(false);
        let mut region = Vec::new();
        let mut stack = Vec::new();
        for start in 0..label.len() {
            if seen[start] || label[start] != target {
                continue;
            }
            region.clear();
            stack.push(start);
            seen[start] = true;
            while let Some(p) = stack.pop() {
                region.push(p);
                for q in neighbours4(p, w, h) {
                    if !seen[q] && label[q] == target {
                        seen[q] = true;
                        stack.push(q);
                    }
                }
            }
            if region.len() < min_px {
                for &p in &region {
                    label[p] = !target;
                }
            }
        }
    }
}

/// Square dilation by `r` pixels (separable: rows, then columns).
pub fn dilate(m: &[bool], w: usize, h: usize, r: usize) -> Vec<bool> {
    if r == 0 {
        return m.to_vec();
    }
    let mut rows = vec![false; m.len()];
    for y in 0..h {
        dilate_line(m, &mut rows, y * w, 1, w, r);
    }
    let mut out = vec![false; m.len()];
    for x in 0..w {
        dilate_line(&rows, &mut out, x, w, h, r);
    }
    out
}

/// 1-D dilation by `r` of the `len` samples at `start + k * stride`: a sample is set when a
/// set input lies within `r` before it (forward pass) or after it (backward pass).
fn dilate_line(input: &[bool], out: &mut [bool], start: usize, stride: usize, len: usize, r: usize) {
    let at = |k: usize| start + k * stride;
    let mut last: Option<usize> = None;
    for k in 0..len {
        if input[at(k)] {
            last = Some(k);
        }
        if last.is_some_and(|l| k - l <= r) {
            out[at(k)] = true;
        }
    }
    let mut next: Option<usize> = None;
    for k in (0..len).rev() {
        if input[at(k)] {
            next = Some(k);
        }
        if next.is_some_and(|n| n - k <= r) {
            out[at(k)] = true;
        }
    }
}

/// Where the object may be seen, with the default options. See [`silhouette_with`].
pub fn silhouette(cap: &Capture, rig: Option<&Rig>) -> Result<Option<Vec<bool>>, MaskError> {
    silhouette_with(cap, rig, &MaskOptions::default())
}

/// Where the object may be seen (generous: it must not miss object pixels).
///
/// `object_mask.png` when given. Else candidates `C` where `scene` differs from `ground` by more
/// than [`SCENE_CHANGE`] (relative): the object, and the ground darkened around it by its
/// occlusion of the ambient light. With `lightcal/` (the same view and lights without the
/// object) each candidate is tested against the shadow hypothesis: on the ground,
/// `q_i = (L_i - D) / (C_i - D)` is about 1 (lit) or about 0 (shadow) for every light. A
/// candidate is object when `q_i > 1 + BRIGHTER` for a light (a shadow never brightens),
/// when `q_i` lies in the band between shadow and lit for more than [`MIDDLE_LIGHTS`]
/// lights (a ground pixel is in a penumbra for few lights), when no light lights it as it lights
/// the ground, or where `scene` is brighter than `ground`. The result is grown by [`CLOSE_PX`]
/// within `C`, its holes are filled, then it is dilated by `silhouette_grow_px`.
pub fn silhouette_with(
    cap: &Capture,
    rig: Option<&Rig>,
    opts: &MaskOptions,
) -> Result<Option<Vec<bool>>, MaskError> {
    let _ = rig;
    silhouette_from(cap, opts, None)
}

/// Decoded `lights/` photos and dark frame, linear grey, when already at hand.
type Decoded<'a> = (&'a [Vec<f32>], Option<&'a [f32]>);

/// [`silhouette_with`], reusing decoded photos when given.
fn silhouette_from(
    cap: &Capture,
    opts: &MaskOptions,
    decoded: Option<Decoded<'_>>,
) -> Result<Option<Vec<bool>>, MaskError> {
    let (w, h) = (cap.image_size.0 as usize, cap.image_size.1 as usize);
    let npix = w * h;
    if let Some(p) = &cap.object_mask {
        let m = image_io::load_linear(p, Encoding::Linear)?.to_grey();
        return Ok(Some(m.data.iter().map(|&v| v > 0.5).collect()));
    }
    let (Some(g), Some(s)) = (&cap.ground, &cap.scene) else { return Ok(None) };
    let g = cap.load_grey(g)?.data;
    let s = cap.load_grey(s)?.data;
    let cand: Vec<bool> =
        g.iter().zip(&s).map(|(&a, &b)| (a - b).abs() > SCENE_CHANGE * a.max(b).max(0.02)).collect();
    if cap.lightcal.is_empty() {
        return Ok(Some(dilate(&cand, w, h, opts.silhouette_grow_px)));
    }
    let cp: Vec<&std::path::Path> = cap.lightcal.iter().map(|l| l.path.as_path()).collect();
    let cal = load_grey_all(cap, &cp)?;
    let loaded;
    let (lights, dark_given) = match decoded {
        Some(d) => d,
        None => {
            let lp: Vec<&std::path::Path> = cap.lights.iter().map(|l| l.path.as_path()).collect();
            loaded = load_grey_all(cap, &lp)?;
            (loaded.as_slice(), None)
        }
    };
    let dark_loaded;
    let dark: &[f32] = match (dark_given, &cap.dark) {
        (Some(d), _) => d,
        (None, Some(p)) => {
            dark_loaded = cap.load_grey(p)?.data;
            &dark_loaded
        }
        (None, None) => {
            dark_loaded = vec![0.0; npix];
            &dark_loaded
        }
    };
    let floor = opts.min_signal;
    let evidence: Vec<bool> = (0..npix)
        .into_par_iter()
        .with_min_len(4096)
        .map(|p| {
            if !cand[p] {
                return false;
            }
            if s[p] > g[p] * (1.0 + SCENE_CHANGE) {
                return true;
            }
            let (mut middle, mut lit, mut usable) = (0usize, 0usize, 0usize);
            for i in 0..lights.len() {
                let c = mean3(&cal[i], dark, w, h, p);
                if c < floor {
                    continue;
                }
                usable += 1;
                let q = mean3(&lights[i], dark, w, h, p) / c;
                if q > 1.0 + BRIGHTER {
                    return true;
                }
                if q > 1.0 - LIT_BAND {
                    lit += 1;
                } else if q > SHADOW_BAND {
                    middle += 1;
                }
            }
            usable > 0 && (lit == 0 || middle > MIDDLE_LIGHTS)
        })
        .collect();
    // Close the evidence within the candidates, so object pixels that happen to look like the
    // ground under every light but sit between evidence pixels are kept.
    let grown = dilate(&evidence, w, h, CLOSE_PX);
    let mut obj: Vec<bool> = (0..npix).map(|p| evidence[p] || (grown[p] && cand[p])).collect();
    // Sensor noise on dark, weakly lit ground passes the tests above here and there, in
    // isolated clumps; the object is one large region.
    // The object's parts may be apart in the evidence (thin legs): regions are measured after a
    // dilation by SIL_JOIN_PX.
    let mut joined = dilate(&obj, w, h, SIL_JOIN_PX);
    remove_regions(&mut joined, w, h, (npix / SIL_SPECK_DIV).max(1), &[true]);
    for (o, j) in obj.iter_mut().zip(&joined) {
        *o &= *j;
    }
    Ok(Some(dilate(&fill_holes(&obj, w, h), w, h, opts.silhouette_grow_px)))
}

/// Relative change between `ground` and `scene` that makes a pixel a candidate: far above sensor
/// noise (sigma 1-3/255 in sRGB, under 2 % relative on lit white squares).
pub const SCENE_CHANGE: f32 = 0.15;
/// `q` above `1 + BRIGHTER` under some light: brighter than the empty view, so object.
pub const BRIGHTER: f32 = 0.25;
/// `q` within `LIT_BAND` of 1: lit as the empty ground.
pub const LIT_BAND: f32 = 0.15;
/// `q` below this: shadow.
pub const SHADOW_BAND: f32 = 0.3;
/// More lights than this with `q` between shadow and lit: object.
pub const MIDDLE_LIGHTS: usize = 2;
/// Object regions smaller than the image's pixel count over this are dropped (noise).
pub const SIL_SPECK_DIV: usize = 1000;
/// Dilation, pixels, joining parts of the object before small regions are dropped.
pub const SIL_JOIN_PX: usize = 1;
/// Closing radius of the evidence within the candidates, pixels.
pub const CLOSE_PX: usize = 1;

/// 3x3 box mean of `a - b` (clamped at 0) at pixel `p`, the window clipped at the border:
/// noise on dark squares matters more than sharpness. Computed only where the silhouette test
/// needs it (the candidates are a small part of the image).
fn mean3(a: &[f32], b: &[f32], w: usize, h: usize, p: usize) -> f32 {
    let (x, y) = (p % w, p / w);
    let (x0, x1) = (x.saturating_sub(1), (x + 2).min(w));
    let (y0, y1) = (y.saturating_sub(1), (y + 2).min(h));
    let mut sum = 0f32;
    for yy in y0..y1 {
        let row = yy * w;
        for (&u, &v) in a[row + x0..row + x1].iter().zip(&b[row + x0..row + x1]) {
            sum += (u - v).max(0.0);
        }
    }
    sum / ((y1 - y0) * (x1 - x0)) as f32
}

/// Agreement of one estimated mask with the truth, away from true shadow edges.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct LightScore {
    /// Fraction of the counted pixels where estimate and truth agree.
    pub agreement: f64,
    /// Same, over the counted pixels with confidence >= 0.5.
    pub confident_agreement: f64,
    /// Fraction of the counted pixels with confidence >= 0.5.
    pub confident_fraction: f64,
    /// Pixels counted (farther than `edge_px` from a true shadow edge).
    pub pixels: usize,
}

/// Scores `mask` (1 lit) and `confidence` against `truth` (1 lit), skipping pixels within
/// `edge_px` (Chebyshev) of a true shadow edge, as `eval::metrics::shadow_agreement` does.
pub fn score_light(
    mask: &[f32],
    confidence: &[f32],
    truth: &[f32],
    w: u32,
    h: u32,
    edge_px: u32,
) -> LightScore {
    let lit_true: Vec<bool> = truth.iter().map(|&v| v >= 0.5).collect();
    let skip = crate::eval::metrics::near_edge(&lit_true, w, h, edge_px);
    let (mut n, mut same, mut nc, mut same_c) = (0usize, 0usize, 0usize, 0usize);
    for p in 0..lit_true.len() {
        if skip[p] {
            continue;
        }
        let ok = (mask[p] >= 0.5) == lit_true[p];
        n += 1;
        same += usize::from(ok);
        if confidence[p] >= 0.5 {
            nc += 1;
            same_c += usize::from(ok);
        }
    }
    let frac = |a: usize, b: usize| if b > 0 { a as f64 / b as f64 } else { 0.0 };
    LightScore {
        agreement: frac(same, n),
        confident_agreement: frac(same_c, nc),
        confident_fraction: frac(nc, n),
        pixels: n,
    }
}

/// Object pixels a silhouette misses and pixels it adds, against a true object mask.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct SilhouetteScore {
    /// True object pixels.
    pub object_px: usize,
    /// Pixels marked.
    pub marked_px: usize,
    /// Object pixels not marked, as a fraction of the object pixels.
    pub missed_fraction: f64,
    /// Marked pixels that are not object.
    pub extra_px: usize,
}

/// Compares a silhouette with the true object mask.
pub fn score_silhouette(est: &[bool], truth: &[bool]) -> SilhouetteScore {
    let object_px = truth.iter().filter(|&&t| t).count();
    let missed = est.iter().zip(truth).filter(|(&e, &t)| t && !e).count();
    let extra_px = est.iter().zip(truth).filter(|(&e, &t)| e && !t).count();
    SilhouetteScore {
        object_px,
        marked_px: est.iter().filter(|&&e| e).count(),
        missed_fraction: if object_px > 0 { missed as f64 / object_px as f64 } else { 0.0 },
        extra_px,
    }
}

/// Writes `out/masks/<name>.png` (255 lit, 0 shadow), `out/masks/<name>_confidence.png`,
/// `out/silhouette.png` (when known) and `out/masks_overview.png`.
pub fn write_outputs(
    cap: &Capture,
    obs: &ShadowObservations,
    out: &std::path::Path,
) -> Result<(), MaskError> {
    let dir = out.join("masks");
    let io = |path: &std::path::Path| {
        let path = path.to_path_buf();
        move |source| MaskError::Capture(CaptureError::Io { path, source })
    };
    std::fs::create_dir_all(&dir).map_err(io(&dir))?;
    let (w, h) = (obs.width, obs.height);
    let to_u8 = |v: f32| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
    cap.lights.par_iter().enumerate().try_for_each(|(i, l)| {
        let p = dir.join(format!("{}.png", l.name));
        let m: Vec<u8> = obs.masks[i].iter().map(|&v| to_u8(v)).collect();
        image_io::write_png8(&p, w, h, 1, &m).map_err(io(&p))?;
        let p = dir.join(format!("{}_confidence.png", l.name));
        let c: Vec<u8> = obs.confidence[i].iter().map(|&v| to_u8(v)).collect();
        image_io::write_png8(&p, w, h, 1, &c).map_err(io(&p))
    })?;
    if let Some(s) = &obs.silhouette {
        let p = out.join("silhouette.png");
        let m: Vec<u8> = s.iter().map(|&v| if v { 255 } else { 0 }).collect();
        image_io::write_png8(&p, w, h, 1, &m).map_err(io(&p))?;
    }
    let p = out.join("masks_overview.png");
    let (ow, oh, rgb) = overview(cap, obs)?;
    image_io::write_png8(&p, ow, oh, 3, &rgb).map_err(io(&p))
}

/// All masks in a grid over their images: lit pixels as the photo, shadow tinted blue, unsure
/// pixels (confidence < 0.5) yellow, the silhouette outline red.
pub fn overview(cap: &Capture, obs: &ShadowObservations) -> Result<(u32, u32, Vec<u8>), MaskError> {
    const MAX_TILE: usize = 320;
    const GAP: usize = 4;
    let (w, h) = (obs.width as usize, obs.height as usize);
    let n = obs.masks.len();
    let step = w.max(h).div_ceil(MAX_TILE).max(1);
    let (tw, th) = (w.div_ceil(step), h.div_ceil(step));
    let cols = (n as f64).sqrt().ceil().max(1.0) as usize;
    let rows = n.div_ceil(cols).max(1);
    let (ow, oh) = (cols * (tw + GAP) + GAP, rows * (th + GAP) + GAP);
    let mut rgb = vec![40u8; ow * oh * 3];
    let paths: Vec<&std::path::Path> = cap.lights.iter().map(|l| l.path.as_path()).collect();
    let imgs = load_grey_all(cap, &paths)?;
    let edge = obs.silhouette.as_ref().map(|s| {
        let grown = dilate(s, w, h, 1);
        (0..w * h).map(|p| grown[p] && !s[p]).collect::<Vec<bool>>()
    });
    for (i, img) in imgs.iter().enumerate() {
        let (ox, oy) = (GAP + (i % cols) * (tw + GAP), GAP + (i / cols) * (th + GAP));
        // Brightness normalised per image so dim lights stay visible.
        let mut sorted: Vec<f32> = img.iter().step_by(7).copied().collect();
        sorted.sort_by(f32::total_cmp);
        let top = sorted.get(sorted.len() * 99 / 100).copied().unwrap_or(1.0).max(1e-6);
        for ty in 0..th {
            for tx in 0..tw {
                let p = (ty * step).min(h - 1) * w + (tx * step).min(w - 1);
                let g = image_io::linear_to_srgb(img[p] / top) * 255.0;
                let lit = obs.masks[i][p] >= 0.5;
                let c = [g, g, g];
                let mut c = if lit { c } else { [0.45 * g, 0.55 * g, 0.5 * g + 110.0] };
                if obs.confidence[i][p] < 0.5 {
                    c = [0.5 * c[0] + 120.0, 0.5 * c[1] + 110.0, 0.5 * c[2]];
                }
                if edge.as_ref().is_some_and(|e| e[p]) {
                    c = [255.0, 30.0, 30.0];
                }
                let o = ((oy + ty) * ow + ox + tx) * 3;
                for k in 0..3 {
                    rgb[o + k] = c[k].clamp(0.0, 255.0) as u8;
                }
            }
        }
    }
    Ok((ow as u32, oh as u32, rgb))
}

/// Fills the holes of `m`: pixels not 4-connected to the image border through `false` pixels.
pub fn fill_holes(m: &[bool], w: usize, h: usize) -> Vec<bool> {
    let mut outside = vec![false; m.len()];
    let mut stack: Vec<usize> = Vec::new();
    for p in 0..m.len() {
        let (x, y) = (p % w, p / w);
        if (x == 0 || y == 0 || x + 1 == w || y + 1 == h) && !m[p] {
            outside[p] = true;
            stack.push(p);
        }
    }
    while let Some(p) = stack.pop() {
        for q in neighbours4(p, w, h) {
            if !outside[q] && !m[q] {
                outside[q] = true;
                stack.push(q);
            }
        }
    }
    outside.iter().map(|&o| !o).collect()
}

/// The 4-connected neighbours of pixel `p` in a `w` x `h` image.
fn neighbours4(p: usize, w: usize, h: usize) -> impl Iterator<Item = usize> {
    let (x, y) = (p % w, p / w);
    [(x > 0).then(|| p - 1), (x + 1 < w).then(|| p + 1), (y > 0).then(|| p - w), (y + 1 < h).then(|| p + w)]
        .into_iter()
        .flatten()
}
