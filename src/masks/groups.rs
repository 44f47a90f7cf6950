//! Shadow masks from photos lit by several lights at once (`[lights] groups`): one mask per
//! light, decoded from the levels of each photo's ratio image.
//!
//! Photo `g` is lit by the lights `S_g`. With `e_j(p)` the intensity pixel `p` would show under
//! light `j` alone ([`super::expected::expected_signal`] with the groups: the fit runs on the
//! photos, the prediction is per light) and `a(p)` the ambient offset,
//!
//! ```text
//! r_g(p)  = (I_g(p) - a(p)) / sum_{j in S_g} e_j(p)      the photo's lit fraction
//! L(T)    = sum_{j in T} e_j / sum_{j in S_g} e_j         its level when the lights T are lit
//! T*      = argmin_T |r_g - L(T)|, T a subset of S_g     the nearest level
//! q_j(p)  = (I_g - a - sum_{k in T*, k != j} e_k) / e_j   light j's ratio, the others decoded
//! ```
//!
//! and `q_j` is thresholded as a one-light ratio image ([`super::threshold::label_image`]:
//! Otsu, hysteresis, specks, confidence). Where the nearest level with `j` lit and the nearest
//! with `j` dark lie within [`AMBIGUOUS_LEVEL`] of each other (two lights of the group about
//! equally bright there, one of them lit: `r = 1/2` either way) light `j`'s label cannot be
//! decided, and the pixel is marked unsure (confidence at most [`super::UNSURE`]). A light
//! in several groups is decoded from the first photo that holds it.

use rayon::prelude::*;

use super::threshold::label_image;
use super::{MaskOptions, GRAZING_MAX_RATIO};

/// Levels closer than this (as a fraction of the group's expected intensity) are not told
/// apart: about three times the spread of the ratio of lit ground pixels on rig-chair (2-4 %
/// once the albedo fit is applied), so noise alone does not decide between them.
pub const AMBIGUOUS_LEVEL: f32 = 0.15;

/// Per light: (mask, confidence, threshold) from grouped photos.
///
/// `intensity` and `raw` are per photo (dark frame subtracted, and as decoded); `expected` is
/// pixel-major per light (`npix * lights`, negative where the light grazes the fitted
/// surface), `ambient` per pixel.
#[allow(clippy::too_many_arguments)]
pub(crate) fn label_grouped(
    intensity: &[Vec<f32>],
    raw: &[Vec<f32>],
    expected: &[f32],
    ambient: &[f32],
    groups: &[Vec<usize>],
    lights: usize,
    w: usize,
    h: usize,
    opts: &MaskOptions,
) -> Vec<(Vec<f32>, Vec<f32>, f32)> {
    let npix = w * h;
    (0..lights)
        .into_par_iter()
        .map(|j| {
            let Some(g) = groups.iter().position(|grp| grp.contains(&j)) else {
                return (vec![1.0; npix], vec![0.0; npix], 0.5);
            };
            let grp = &groups[g];
            let mut ratio = vec![0f32; npix];
            let mut signal = vec![0f32; npix];
            let mut facing = vec![true; npix];
            let mut unsure = vec![false; npix];
            let mut e = vec![0f32; grp.len()];
            let me = grp.iter().position(|&k| k == j).unwrap_or(0);
            for p in 0..npix {
                let mut grazing = false;
                for (ek, &k) in e.iter_mut().zip(grp) {
                    let v = expected[p * lights + k];
                    grazing |= k == j && v < 0.0;
                    *ek = v.abs();
                }
                let s = e[me];
                signal[p] = s;
                facing[p] = s > 0.0;
                unsure[p] = grazing;
                if s <= 0.0 {
                    continue;
                }
                let total: f32 = e.iter().sum();
                let v = intensity[g][p] - ambient[p];
                let r = v / total;
                let (others, ambiguous) = decode_others(&e, me, r, total);
                ratio[p] = (v - others) / s;
                unsure[p] |= ambiguous;
                if grazing && ratio[p] > GRAZING_MAX_RATIO {
                    ratio[p] = 0.0;
                }
            }
            let saturated: Vec<bool> =
                raw[g].iter().zip(&unsure).map(|(&v, &u)| u || v >= opts.saturation).collect();
            label_image(&ratio, &signal, &saturated, &facing, w, h, opts, None)
        })
        .collect()
}

/// For the group's expected intensities `e` (light `me` the one decoded) and the photo's lit
/// fraction `r`: the summed intensity of the other lights lit at the nearest level, and
/// whether light `me`'s state is ambiguous (the nearest levels with it lit and dark within
/// [`AMBIGUOUS_LEVEL`]).
fn decode_others(e: &[f32], me: usize, r: f32, total: f32) -> (f32, bool) {
    let k = e.len().min(crate::capture::config::MAX_GROUP_LIGHTS);
    let (mut best, mut best_d) = (0u32, f32::INFINITY);
    // The nearest level with `me` lit and with it dark: (distance, level).
    let (mut on, mut off) = ((f32::INFINITY, 0f32), (f32::INFINITY, 0f32));
    for t in 0u32..(1 << k) {
        let level: f32 = (0..k).filter(|&i| t & (1 << i) != 0).map(|i| e[i]).sum::<f32>() / total;
        let d = (r - level).abs();
        if d < best_d {
            best_d = d;
            best = t;
        }
        let side = if t & (1 << me) != 0 { &mut on } else { &mut off };
        if d < side.0 {
            *side = (d, level);
        }
    }
    let others: f32 = (0..k).filter(|&i| i != me && best & (1 << i) != 0).map(|i| e[i]).sum();
    (others, (on.1 - off.1).abs() < AMBIGUOUS_LEVEL)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decodes_the_nearest_level() {
        // Two lights, 3:1: levels 0, 0.25, 0.75, 1.
        let e = [3.0, 1.0];
        // Only the dim one lit (r = 0.25): for the bright light the other contributes 1.
        assert_eq!(decode_others(&e, 0, 0.25, 4.0), (1.0, false));
        // Both lit: for the dim light the bright one contributes 3.
        assert_eq!(decode_others(&e, 1, 1.0, 4.0), (3.0, false));
        // None lit.
        assert_eq!(decode_others(&e, 0, 0.02, 4.0), (0.0, false));
    }

    #[test]
    fn equal_lights_half_lit_is_ambiguous() {
        // Equal lights, one of them lit: r = 1/2 for either, so neither can be decided.
        let e = [1.0, 1.0];
        assert!(decode_others(&e, 0, 0.5, 2.0).1);
        assert!(decode_others(&e, 1, 0.5, 2.0).1);
        // Both lit or none: decided.
        assert!(!decode_others(&e, 0, 1.0, 2.0).1);
        assert!(!decode_others(&e, 0, 0.0, 2.0).1);
    }
}
