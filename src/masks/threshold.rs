//! Splitting one ratio image into shadow and lit: Otsu's threshold, hysteresis, speck removal,
//! the per-pixel confidence, and the geometry-free split of a photo by its own intensity.

use super::MaskOptions;
use crate::raster::{otsu, remove_specks};

/// Distance from the threshold, as a fraction of the distance to the class mean, at which a
/// pixel is fully confident.
pub const CONFIDENCE_SPAN: f32 = 0.5;
/// Confidence given to pixels that are unsure by nature (saturated, relabelled).
pub const UNSURE: f32 = 0.3;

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
pub(crate) fn class_means(ratio: &[f32], t: f32) -> (f32, f32, f32) {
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

/// Thresholds one ratio image; returns (mask, confidence, threshold).
pub(crate) fn label_image(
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
