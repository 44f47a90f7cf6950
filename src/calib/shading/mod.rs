//! Point lights from the shading of the board's white squares (`[lights] method = "shading"`).
//!
//! **Model.** A Lambertian board point `X = (x, y, 0)` (board frame) lit by an isotropic point
//! light at `L` is seen with the linear value
//!
//! ```text
//! I(X) = s * cos(theta) / r^2 = s * Lz / r^3,     r^2 = (Lx - x)^2 + (Ly - y)^2 + Lz^2
//! ```
//!
//! where `s` folds together albedo / pi, the light's intensity and the exposure. `s` is one
//! unknown per light: lamps, exposures and white balance differ between light settings in real
//! captures, and a shared `s` would let one mis-exposed photo bias every light. What fixes `L`
//! is the shape of the falloff across the board, not its level.
//!
//! **Samples.** Every pixel whose ray meets the board inside a white square (square
//! `(a, b) = [a s, (a+1) s] x [b s, (b+1) s]`, `a + b` odd, `docs/conventions.md`), with the
//! white mask eroded by [`ShadingOptions::erode_px`] pixels (edges blur black into white), not
//! excluded by the caller (object outline, given shadow masks), and not saturated. The
//! observation is `I - dark` when `dark.<ext>` exists (the room light's share).
//!
//! **Fit.** Residuals in the log domain, `e_i = ln I_i - ln s - ln Lz + 1.5 ln r_i^2`, over the
//! parameters `p = (Lx, Ly, Lz, ln s)`: relative errors, so bright and dim parts of the board
//! count alike, and `ln s` enters linearly. Jacobian:
//!
//! ```text
//! de/dLx = 3 (Lx - x) / r^2,  de/dLy = 3 (Ly - y) / r^2,  de/dLz = 3 Lz / r^2 - 1 / Lz,
//! de/dln s = -1
//! ```
//!
//! (finite-difference tested below). Shadows of the object, the object itself and its
//! interreflections are outliers: iteratively reweighted least squares with Cauchy weights
//! `w = 1 / (1 + (e / (c sigma))^2)`, `sigma` = 1.4826 MAD of the residuals, `c` = 2.385, each
//! round a Levenberg-Marquardt solve with the weights fixed. The start is the best of a coarse
//! grid of positions around the board (distance, elevation, azimuth) under a truncated L1 cost
//! with `ln s` at the median.
//!
//! **Uncertainty.** Residuals of neighbouring pixels are correlated (an unmodelled bounce of
//! light lifts a whole patch), so the textbook `sigma^2 (J^T W J)^-1` is far too optimistic.
//! The covariance is the cluster-robust sandwich with one cluster per white square:
//! `H^-1 (sum_c g_c g_c^T) H^-1 * C / (C - 1)`, `H = sum w J^T J`, `g_c = sum_{i in c} w J^T e`;
//! the larger (by trace) of it and the textbook one is reported.
//!
//! **Directional lights** cannot be calibrated this way: on a plane their irradiance is the
//! same everywhere, so the shading carries no direction at all; [`fit_point_light`] is the only
//! fit and `calibrate_rig` reports directional shading as underdetermined.

use nalgebra::{Matrix3, Matrix4, Point3, Vector3, Vector4};

use crate::capture::config::BoardSpec;
use crate::capture::silhouette::SilhouetteOptions;
use crate::geom::{CameraModel, Pose};
use crate::raster::dilate;

use super::{median, CalibError};

mod shared;
use shared::fit_shared;

/// Cauchy constant (95 % efficiency under Gaussian noise).
const CAUCHY_C: f64 = 2.385;
/// MAD to Gaussian sigma.
const MAD_TO_SIGMA: f64 = 1.4826;
/// Truncation of the start search's L1 cost, in log units (10 % relative error).
const INIT_TRUNCATION: f64 = 0.1;
/// Samples used by the start search.
const INIT_SAMPLES: usize = 1500;
/// Rounds of reweighting.
const IRLS_ROUNDS: usize = 12;
/// Levenberg-Marquardt iterations per round.
const LM_ITERS: usize = 30;
/// Observations below this linear value are taken as fully shadowed (log undefined).
const MIN_VALUE: f32 = 1e-4;
/// Lowest light height accepted, metres (a light in the board plane gives it no shading).
const MIN_HEIGHT_M: f64 = 1e-3;

/// Settings of the shading fit.
#[derive(Clone, Debug)]
pub struct ShadingOptions {
    /// Erosion of the white-square mask, pixels.
    pub erode_px: usize,
    /// Raw linear values at or above this count as saturated.
    pub saturated: f32,
    /// At most this many samples per light (an even stride over all of them): the error is
    /// systematic long before the pixel count matters, and the fit's time is linear in it.
    pub max_samples: usize,
    /// One scale `s` for all lights (one lamp, one exposure), refined jointly after the
    /// per-light fits; `false` keeps one scale per light.
    pub shared_scale: bool,
}

impl Default for ShadingOptions {
    fn default() -> Self {
        Self { erode_px: 2, saturated: 0.98, max_samples: 5_000, shared_scale: true }
    }
}

/// A pixel that sees a white square of the board.
#[derive(Clone, Copy, Debug)]
pub struct WhiteSample {
    /// Pixel index `v * width + u`.
    pub pixel: usize,
    /// Board point seen, board frame, metres (z = 0).
    pub x_m: f64,
    /// Board point seen, board frame, metres.
    pub y_m: f64,
    /// Index of the white square (the uncertainty's cluster).
    pub square: u32,
}

/// One light from shading.
#[derive(Clone, Debug)]
pub struct ShadingFit {
    /// Position, board frame, metres.
    pub pos_board: Vector3<f64>,
    /// Covariance of `pos_board`, m^2.
    pub cov_board: Matrix3<f64>,
    /// The scale `s` (linear value of a white square at unit `cos / r^2`).
    pub scale: f64,
    /// Robust sigma (1.4826 MAD) of the log residuals: the model's relative misfit.
    pub residual: f64,
    /// Samples with a weight above one half (not shadow, not object).
    pub inliers: usize,
    /// Samples fitted.
    pub samples: usize,
}

/// Board point seen at pixel `(u, v)`; `None` when the ray misses the board's front.
fn board_point(cam: &CameraModel, board_from_cam: &Pose, u: f64, v: f64) -> Option<(f64, f64)> {
    let ray_cam = cam.pixel_ray(u, v)?;
    let o = board_from_cam * Point3::origin();
    let d = board_from_cam.rotation * ray_cam;
    if d.z >= -1e-12 || o.z <= 0.0 {
        return None;
    }
    let t = -o.z / d.z;
    Some((o.x + t * d.x, o.y + t * d.y))
}

/// White-square pixels of the fixed view, eroded, minus `exclude` (true = not usable).
pub fn white_samples(
    cam: &CameraModel,
    cam_from_board: &Pose,
    board: &BoardSpec,
    exclude: Option<&[bool]>,
    opts: &ShadingOptions,
) -> Result<Vec<WhiteSample>, CalibError> {
    let (w, h) = (cam.width as usize, cam.height as usize);
    if exclude.is_some_and(|e| e.len() != w * h) {
        return Err(CalibError::BadImage("exclusion mask size differs from the camera".into()));
    }
    white_samples_where(cam, cam_from_board, board, |s| !exclude.is_some_and(|e| e[s.pixel]), opts)
}

/// [`white_samples`] keeping only the samples `keep` accepts (before the even stride).
fn white_samples_where(
    cam: &CameraModel,
    cam_from_board: &Pose,
    board: &BoardSpec,
    keep: impl Fn(&WhiteSample) -> bool,
    opts: &ShadingOptions,
) -> Result<Vec<WhiteSample>, CalibError> {
    let (w, h) = (cam.width as usize, cam.height as usize);
    if board.square.is_nan() || board.square <= 0.0 {
        return Err(CalibError::BadBoard("square must be positive".into()));
    }
    let board_from_cam = cam_from_board.inverse();
    let (n0, n1) = (board.inner_corners[0] as i64, board.inner_corners[1] as i64);
    let n_sq_x = (n0 + 1) as u32;
    let mut square = vec![u32::MAX; w * h];
    for v in 0..h {
        for u in 0..w {
            let Some((x, y)) = board_point(cam, &board_from_cam, u as f64, v as f64) else { continue };
            let (a, b) = ((x / board.square).floor() as i64, (y / board.square).floor() as i64);
            if a < -1 || b < -1 || a > n0 - 1 || b > n1 - 1 || (a + b).rem_euclid(2) != 1 {
                continue;
            }
            square[v * w + u] = (b + 1) as u32 * n_sq_x + (a + 1) as u32;
        }
    }
    // Erosion of the white set = dilation of its complement.
    let not_white: Vec<bool> = square.iter().map(|&s| s == u32::MAX).collect();
    let not_white = dilate(&not_white, w, h, opts.erode_px);
    let mut out = Vec::new();
    for (i, (&sq, &nw)) in square.iter().zip(&not_white).enumerate() {
        if nw {
            continue;
        }
        let Some((x, y)) = board_point(cam, &board_from_cam, (i % w) as f64, (i / w) as f64) else {
            continue;
        };
        let s = WhiteSample { pixel: i, x_m: x, y_m: y, square: sq };
        if keep(&s) {
            out.push(s);
        }
    }
    if out.len() > opts.max_samples.max(1) {
        let stride = out.len().div_ceil(opts.max_samples.max(1));
        out = out.into_iter().step_by(stride).collect();
    }
    Ok(out)
}

#[derive(Clone, Copy)]
struct Obs {
    x: f64,
    y: f64,
    ln_i: f64,
    square: u32,
}

/// Log residual `ln I - ln s - ln f(L)` and its gradient over `(Lx, Ly, Lz, ln s)`.
#[inline]
fn residual_and_grad(p: &Vector4<f64>, o: &Obs) -> (f64, Vector4<f64>) {
    let (dx, dy, lz) = (p[0] - o.x, p[1] - o.y, p[2]);
    let r2 = dx * dx + dy * dy + lz * lz;
    let e = o.ln_i - p[3] - lz.ln() + 1.5 * r2.ln();
    (e, Vector4::new(3.0 * dx / r2, 3.0 * dy / r2, 3.0 * lz / r2 - 1.0 / lz, -1.0))
}

#[inline]
fn residual(p: &Vector4<f64>, o: &Obs) -> f64 {
    let (dx, dy, lz) = (p[0] - o.x, p[1] - o.y, p[2]);
    o.ln_i - p[3] - lz.ln() + 1.5 * (dx * dx + dy * dy + lz * lz).ln()
}

/// Robust sigma of the residuals at `p`.
fn robust_sigma(p: &Vector4<f64>, obs: &[Obs]) -> f64 {
    let mut a: Vec<f64> = obs.iter().map(|o| residual(p, o).abs()).collect();
    (MAD_TO_SIGMA * median(&mut a)).max(1e-6)
}

/// Best start on a coarse grid of positions around `centre` (board frame).
fn initial_guess(obs: &[Obs], centre: (f64, f64)) -> Option<Vector4<f64>> {
    let stride = obs.len().div_ceil(INIT_SAMPLES).max(1);
    let sub: Vec<Obs> = obs.iter().step_by(stride).copied().collect();
    let mut best: Option<(f64, Vector4<f64>)> = None;
    let mut l = vec![0.0; sub.len()];
    for &rho in &[0.15, 0.25, 0.4, 0.6, 0.9, 1.4, 2.2] {
        for ie in 0..9 {
            let elev = (5.0 + 10.0 * ie as f64).to_radians();
            let n_az = if ie == 8 { 1 } else { 24 };
            for ia in 0..n_az {
                let az = (ia as f64 * 360.0 / n_az as f64).to_radians();
                let mut p = Vector4::new(
                    centre.0 + rho * elev.cos() * az.cos(),
                    centre.1 + rho * elev.cos() * az.sin(),
                    rho * elev.sin(),
                    0.0,
                );
                for (li, o) in l.iter_mut().zip(&sub) {
                    *li = residual(&p, o);
                }
                let mut tmp = l.clone();
                let off = median(&mut tmp);
                let cost: f64 = l.iter().map(|e| (e - off).abs().min(INIT_TRUNCATION)).sum();
                p[3] = off;
                if best.as_ref().is_none_or(|(c, _)| cost < *c) {
                    best = Some((cost, p));
                }
            }
        }
    }
    best.map(|(_, p)| p)
}

fn weighted_cost(p: &Vector4<f64>, obs: &[Obs], w: &[f64]) -> Option<f64> {
    if p[2] < MIN_HEIGHT_M {
        return None;
    }
    Some(obs.iter().zip(w).map(|(o, wi)| wi * residual(p, o).powi(2)).sum())
}

fn normal_equations(p: &Vector4<f64>, obs: &[Obs], w: &[f64]) -> (Matrix4<f64>, Vector4<f64>) {
    let mut jtj = Matrix4::zeros();
    let mut jte = Vector4::zeros();
    for (o, wi) in obs.iter().zip(w) {
        let (e, g) = residual_and_grad(p, o);
        jtj += g * g.transpose() * *wi;
        jte += g * (e * wi);
    }
    (jtj, jte)
}

/// Levenberg-Marquardt on the weighted log residuals, weights fixed.
fn lm(p: Vector4<f64>, obs: &[Obs], w: &[f64]) -> Vector4<f64> {
    let Some(cost) = weighted_cost(&p, obs, w) else { return p };
    super::lm::minimise(
        p,
        cost,
        LM_ITERS,
        |q| weighted_cost(q, obs, w),
        |q| Some(normal_equations(q, obs, w)),
    )
    .map_or(p, |r| r.x)
}

fn cauchy_weights(p: &Vector4<f64>, obs: &[Obs], sigma: f64) -> Vec<f64> {
    let c = CAUCHY_C * sigma;
    obs.iter().map(|o| 1.0 / (1.0 + (residual(p, o) / c).powi(2))).collect()
}

/// Fits one point light to the board samples of one image.
///
/// `image` is the linear grey image (dark frame already subtracted), `raw` the same before
/// the subtraction (for the saturation test); both `width * height`.
pub fn fit_point_light(
    samples: &[WhiteSample],
    image: &[f32],
    raw: &[f32],
    opts: &ShadingOptions,
) -> Result<ShadingFit, CalibError> {
    fit_obs(&observations(samples, image, raw, opts)?)
}

/// The usable samples of one image: finite, not saturated, logarithm taken.
fn observations(
    samples: &[WhiteSample],
    image: &[f32],
    raw: &[f32],
    opts: &ShadingOptions,
) -> Result<Vec<Obs>, CalibError> {
    let obs: Vec<Obs> = samples
        .iter()
        .filter_map(|s| {
            let (v, r) = (*image.get(s.pixel)?, *raw.get(s.pixel)?);
            (r < opts.saturated && v.is_finite()).then(|| Obs {
                x: s.x_m,
                y: s.y_m,
                ln_i: (v.max(MIN_VALUE) as f64).ln(),
                square: s.square,
            })
        })
        .collect();
    if obs.len() < 50 {
        return Err(CalibError::Underdetermined(format!(
            "shading needs white-square pixels, only {} usable",
            obs.len()
        )));
    }
    Ok(obs)
}

fn fit_obs(obs: &[Obs]) -> Result<ShadingFit, CalibError> {
    let n = obs.len() as f64;
    let centre = (obs.iter().map(|o| o.x).sum::<f64>() / n, obs.iter().map(|o| o.y).sum::<f64>() / n);
    let mut p =
        initial_guess(obs, centre).ok_or_else(|| CalibError::Solve("shading: no start position".into()))?;
    let mut sigma = robust_sigma(&p, obs);
    let mut w = cauchy_weights(&p, obs, sigma);
    for _ in 0..IRLS_ROUNDS {
        let pn = lm(p, obs, &w);
        let moved = (pn.fixed_rows::<3>(0) - p.fixed_rows::<3>(0)).norm();
        p = pn;
        sigma = robust_sigma(&p, obs);
        w = cauchy_weights(&p, obs, sigma);
        if moved < 1e-7 {
            break;
        }
    }
    if !p.iter().all(|v| v.is_finite()) || p[2] < MIN_HEIGHT_M {
        return Err(CalibError::Solve("shading fit left the half-space above the board".into()));
    }
    // Covariances: textbook and cluster-robust (one cluster per white square).
    let (h, _) = normal_equations(&p, obs, &w);
    let h_inv = h
        .try_inverse()
        .ok_or_else(|| CalibError::Solve("shading: light position not determined (singular)".into()))?;
    let wsum: f64 = w.iter().sum();
    let ssr: f64 = obs.iter().zip(&w).map(|(o, wi)| wi * residual(&p, o).powi(2)).sum();
    let textbook = h_inv * (ssr / (wsum - 4.0).max(1.0));
    let mut g: std::collections::BTreeMap<u32, Vector4<f64>> = Default::default();
    for (o, wi) in obs.iter().zip(&w) {
        let (e, j) = residual_and_grad(&p, o);
        *g.entry(o.square).or_insert_with(Vector4::zeros) += j * (wi * e);
    }
    let n_c = g.len() as f64;
    let meat: Matrix4<f64> = g.values().map(|gc| gc * gc.transpose()).sum();
    let sandwich = h_inv * meat * h_inv * (n_c / (n_c - 1.0).max(1.0));
    let pos = |m: &Matrix4<f64>| -> Matrix3<f64> { m.fixed_view::<3, 3>(0, 0).into_owned() };
    let (a, b) = (pos(&textbook), pos(&sandwich));
    let cov_board = if b.trace() >= a.trace() { b } else { a };
    Ok(ShadingFit {
        pos_board: Vector3::new(p[0], p[1], p[2]),
        cov_board,
        scale: p[3].exp(),
        residual: sigma,
        inliers: w.iter().filter(|&&x| x > 0.5).count(),
        samples: obs.len(),
    })
}

/// Dilation of the silhouette before it is excluded, pixels (its edge and the contact shadow).
const SILHOUETTE_MARGIN_PX: usize = 3;

/// Which photos a shading fit used.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ShadingSource {
    /// `lightcal/`: the same lights without the object.
    Lightcal,
    /// `lights/`, the object's silhouette (and given shadow masks) excluded.
    Lights,
}

/// Board points nearer a pin's foot than this many pin heights are not used: the lit side of
/// a pin throws light back onto the board around it (rig-chair, 3 mm pins of 40 mm, albedo
/// 0.7: the white squares beside a pin 0.4-0.8 % above the direct light, which made the
/// joint fit put every light 5 % too far).
const PIN_BOUNCE_HEIGHTS: f64 = 1.0;
/// Half-width of a pin's own image that is not used, metres on the pin (3 mm pins and a
/// margin), plus [`PIN_IMAGE_PX`] pixels.
const PIN_IMAGE_M: f64 = 0.0025;
const PIN_IMAGE_PX: f64 = 2.0;

/// Whether white sample `s` is near a calibration pin: on its image, or on the board around
/// its foot.
fn near_pin(
    s: &WhiteSample,
    pins: &[crate::capture::config::PinSpec],
    images: &[super::lights::PinImage],
    width: usize,
) -> bool {
    let q = nalgebra::Vector2::new((s.pixel % width) as f64, (s.pixel / width) as f64);
    pins.iter().any(|p| (s.x_m - p.at[0]).hypot(s.y_m - p.at[1]) < PIN_BOUNCE_HEIGHTS * p.height)
        || images.iter().any(|im| im.covers(&q))
}

/// Smallest `scene` value (linear) at which the `ground / scene` ratio is trusted.
const MIN_SCENE_VALUE: f32 = 0.01;
/// Bounds of the `ground / scene` ratio: the object hides at most three quarters of the room
/// light from a board point beside it, and its bounce light adds at most a half.
const OCCLUSION_RATIO: (f32, f32) = (0.5, 4.0);

/// The dark frame as it would be without the object: `dark * ground / scene`.
///
/// `dark` is taken with the object in place, and the object hides part of the room light from
/// the board around it (its ambient-occlusion halo); `lightcal/` has no object, so its room
/// light lacks that halo. `ground` and `scene` are the same view without and with the object
/// under one room light, so their ratio is the halo's factor (exact when the room light in
/// `dark` has the same directions as in `ground`/`scene`, e.g. a diffuse room). Without it
/// the halo (the board 30-40 % darker in `dark` next to the chair, about 0.2 % of the lit
/// value) steepens the falloff and puts every light 2-4 % nearer the board centre on the
/// synthetic 512^2 capture.
fn remove_object_occlusion(dark: &mut [f32], ground: &[f32], scene: &[f32]) {
    for ((d, g), s) in dark.iter_mut().zip(ground).zip(scene) {
        if *s >= MIN_SCENE_VALUE && g.is_finite() {
            *d *= (g / s).clamp(OCCLUSION_RATIO.0, OCCLUSION_RATIO.1);
        }
    }
}

/// Shading fits of every light of a capture, in light order, and the photos used.
///
/// `lightcal/` is preferred when present: the same lights with no object, so no light
/// bounces off the object onto the board (on rig-chair that bounce lifts the white squares
/// next to the chair by up to 8 % and moves the fitted lights by 10 cm; the 3 mm pins
/// bounce next to nothing and their shadows are outliers like any other). Otherwise
/// `lights/` with the object's silhouette (`object_mask.png`, or `scene` against `ground`,
/// dilated) and, when `masks/` is given, its shadow pixels (below one half) excluded.
/// `dark.<ext>` is subtracted when present; it is taken with the object in place, so with
/// `lightcal/` the silhouette is excluded as well (rig-chair: the chair's ambient subtracted
/// from the board behind it lifts those pixels by about 0.5 %, which moved the shared scale
/// by 6 % and every light 3 % closer), the dark frame is freed of the object's halo
/// ([`remove_object_occlusion`]) when `ground` and `scene` exist, and the board around the
/// pins is left out ([`near_pin`]). The shared scale is weakly determined by the
/// falloff's shape, so each of these sub-percent brightness errors moves every light by
/// several percent (docs/calib.md has the table).
pub fn fit_capture(
    cap: &crate::capture::Capture,
    cam: &CameraModel,
    cam_from_board: &Pose,
    board: &BoardSpec,
    opts: &ShadingOptions,
) -> Result<(Vec<ShadingFit>, ShadingSource), CalibError> {
    use rayon::prelude::*;
    let cap_err = |e: crate::capture::CaptureError| CalibError::BadImage(e.to_string());
    let (w, h) = (cam.width as usize, cam.height as usize);
    let source = if !cap.lightcal.is_empty() && cap.lightcal.len() == cap.light_count() {
        ShadingSource::Lightcal
    } else if cap.groups.is_some() {
        return Err(CalibError::Underdetermined(
            "the shading fit of grouped lights needs lightcal/ (one photo per light)".into(),
        ));
    } else {
        ShadingSource::Lights
    };
    // The dark frame has the object in it (see above), so even `lightcal/` needs the silhouette.
    // The fit only loses pixels to it, so it keeps all that the silhouette takes in: with the
    // ground given back (`SilhouetteOptions::give_back_ground`), the rig-chair fixture's
    // median light error went from 1.05 to 1.52 % (`tests/calib_rig.rs`).
    let needs_silhouette = source == ShadingSource::Lights || cap.dark.is_some();
    let sil = if needs_silhouette {
        let opts = SilhouetteOptions { give_back_ground: false, ..SilhouetteOptions::default() };
        crate::capture::silhouette::silhouette_with(cap, &opts)
            .map_err(|e| CalibError::BadImage(format!("silhouette: {e}")))?
            .map(|s| dilate(&s, w, h, SILHOUETTE_MARGIN_PX))
    } else {
        None
    };
    if sil.as_ref().is_some_and(|m| m.len() != w * h) {
        return Err(CalibError::BadImage("silhouette size differs from the camera".into()));
    }
    // Only `lightcal/` has the pins in it.
    let pins: &[_] = if source == ShadingSource::Lightcal { &cap.config.lights.pins } else { &[] };
    let images = super::lights::pin_images(cam, cam_from_board, pins, PIN_IMAGE_M, PIN_IMAGE_PX);
    let keep = |s: &WhiteSample| !sil.as_ref().is_some_and(|m| m[s.pixel]) && !near_pin(s, pins, &images, w);
    let samples = white_samples_where(cam, cam_from_board, board, keep, opts)?;
    let mut dark =
        cap.dark.as_ref().map(|p| cap.load_grey(p).map(|g| g.data).map_err(cap_err)).transpose()?;
    if let (ShadingSource::Lightcal, Some(d), Some(g), Some(s)) =
        (source, dark.as_mut(), &cap.ground, &cap.scene)
    {
        let ground = cap.load_grey(g).map_err(cap_err)?.data;
        let scene = cap.load_grey(s).map_err(cap_err)?.data;
        if ground.len() == d.len() && scene.len() == d.len() {
            remove_object_occlusion(d, &ground, &scene);
        }
    }
    let images = match source {
        ShadingSource::Lightcal => &cap.lightcal,
        ShadingSource::Lights => &cap.lights,
    };
    let obs = images
        .par_iter()
        .enumerate()
        .map(|(k, im)| {
            let raw = cap.load_grey(&im.path).map_err(cap_err)?.data;
            if raw.len() != w * h {
                return Err(CalibError::BadImage(format!("light {}: size differs from the camera", im.name)));
            }
            let mut img: Vec<f32> = match &dark {
                Some(d) => raw.iter().zip(d).map(|(a, b)| a - b).collect(),
                None => raw.clone(),
            };
            if let (ShadingSource::Lights, Some(m)) = (source, cap.masks.get(k)) {
                let m =
                    crate::capture::image_io::load_linear(&m.path, crate::capture::config::Encoding::Linear)
                        .map_err(cap_err)?
                        .to_grey();
                for (v, s) in img.iter_mut().zip(&m.data) {
                    if *s < 0.5 {
                        *v = f32::NAN;
                    }
                }
            }
            observations(&samples, &img, &raw, opts)
                .map_err(|e| CalibError::Solve(format!("light {}: {e}", im.name)))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let fits = obs
        .par_iter()
        .zip(images)
        .map(|(o, im)| fit_obs(o).map_err(|e| CalibError::Solve(format!("light {}: {e}", im.name))))
        .collect::<Result<Vec<_>, _>>()?;
    let fits = if opts.shared_scale && fits.len() > 1 { fit_shared(&obs, &fits)? } else { fits };
    Ok((fits, source))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gradient_matches_finite_differences() {
        let p = Vector4::new(0.21, -0.13, 0.37, -1.2);
        let o = Obs { x: 0.05, y: 0.08, ln_i: -0.7, square: 0 };
        let (_, g) = residual_and_grad(&p, &o);
        for k in 0..4 {
            let h = 1e-6;
            let (mut a, mut b) = (p, p);
            a[k] += h;
            b[k] -= h;
            let fd = (residual(&a, &o) - residual(&b, &o)) / (2.0 * h);
            // Central differences of a smooth function at h = 1e-6: error ~1e-9.
            assert!((fd - g[k]).abs() < 1e-7, "d/dp{k}: {fd} vs {}", g[k]);
        }
    }

    #[test]
    fn recovers_light_from_exact_shading_with_a_shadow() {
        let light = Vector3::new(0.3, -0.1, 0.45);
        let scale = 0.05;
        let mut samples = Vec::new();
        let mut img = Vec::new();
        for j in 0..60 {
            for i in 0..90 {
                let (x, y) = (i as f64 * 0.002, j as f64 * 0.002);
                let r2 = (light.x - x).powi(2) + (light.y - y).powi(2) + light.z.powi(2);
                let mut v = scale * light.z / r2.powf(1.5);
                // A cast shadow over a fifth of the samples.
                if (0.05..0.09).contains(&x) {
                    v *= 0.03;
                }
                samples.push(WhiteSample {
                    pixel: img.len(),
                    x_m: x,
                    y_m: y,
                    square: (i / 10 + 9 * (j / 10)) as u32,
                });
                img.push(v as f32);
            }
        }
        let fit = fit_point_light(&samples, &img, &img, &ShadingOptions::default()).unwrap();
        // f32 storage limits the values to ~1e-7 relative; the position error measured is ~1e-6 m.
        assert!((fit.pos_board - light).norm() < 1e-4, "{:?}", fit.pos_board);
        assert!((fit.scale / scale - 1.0).abs() < 1e-3);
    }
}
