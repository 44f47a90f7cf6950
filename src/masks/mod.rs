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
//! The silhouette ([`crate::capture::silhouette::silhouette_with`]: where the object may be seen)
//! uses what the capture holds; see its documentation.
//!
//! The work is split by what it knows: [`expected`] predicts each pixel's lit intensity from
//! the rig, [`threshold`] splits the ratio images (Otsu, hysteresis, specks), and [`output`]
//! writes and scores the masks. The silhouette comes from the capture alone
//! ([`crate::capture::silhouette`]); the raster operations from [`crate::raster`].

pub mod expected;
pub mod groups;
pub mod output;
pub mod threshold;

use rayon::prelude::*;
use thiserror::Error;

use crate::capture::config::Encoding;
use crate::capture::{image_io, Capture, CaptureError};
use crate::rig::{Ground, Rig};

pub use expected::{GRAZING_MAX_RATIO, UPPER_STAT_AGREE};
pub use output::{overview, score_light, score_silhouette, write_outputs, LightScore, SilhouetteScore};
pub use threshold::{floor_split, CONFIDENCE_SPAN, FLOOR_FRACTION, FLOOR_LOG_EPS, FLOOR_SPECK_DIV, UNSURE};

use crate::capture::silhouette::{silhouette_from, SilhouetteOptions};
use expected::expected_signal;
use threshold::{class_means, label_image};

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

impl MaskOptions {
    /// The silhouette's settings within these.
    pub fn silhouette(&self) -> SilhouetteOptions {
        SilhouetteOptions {
            grow_px: self.silhouette_grow_px,
            min_signal: self.min_signal,
            ..SilhouetteOptions::default()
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

/// Shadow masks for every light of `cap`: given ones, or thresholded from `lights/`.
pub fn threshold(
    cap: &Capture,
    rig: Option<&Rig>,
    opts: &MaskOptions,
) -> Result<ShadowObservations, MaskError> {
    let (width, height) = cap.image_size;
    let npix = (width * height) as usize;
    let n = cap.light_count();
    if let Some(r) = rig {
        if r.lights.len() != n {
            return Err(MaskError::Invalid(format!(
                "the rig has {} lights but {} has {n} lights",
                r.lights.len(),
                cap.root.display()
            )));
        }
    }
    if !cap.masks.is_empty() {
        let sil = silhouette_from(cap, &opts.silhouette(), None)?;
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
    let mut raw = cap.load_grey_all(&paths)?;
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
    let sil = silhouette_from(cap, &opts.silhouette(), Some((&raw, dark.as_deref())))?;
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
    if let Some(groups) = &cap.groups {
        if no_geometry || rig.is_none() {
            return Err(MaskError::Invalid(format!(
                "{}: grouped photos ([lights] groups) are split into lights by the rig's expected \
                 irradiance, which needs the lights and a ground plane; give masks/ instead",
                cap.root.join("capture.toml").display()
            )));
        }
        let (expected, ambient) = expected_signal(&intensity, cap, rig, sil.as_deref(), Some(groups))?;
        let per_light = groups::label_grouped(&intensity, &raw, &expected, &ambient, groups, n, w, h, opts);
        return Ok(collect_labels(per_light, sil, width, height));
    }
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
    let (expected, ambient) = expected_signal(&intensity, cap, rig, sil.as_deref(), None)?;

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
