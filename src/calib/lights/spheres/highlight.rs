//! The lamp's highlight on a mirror sphere: bright blobs inside the outline and their
//! sub-pixel centroids.
//!
//! Inside [`DISC_SHARE`] of the outline's radius (a real ball's rim shows grazing reflections
//! of the whole room), with `b` the median and `p` the peak of the disc:
//! - no highlight when `p < MIN_CONTRAST b` or `p < MIN_PEAK` (an error naming the photo);
//! - the blobs are the pixels above the half level `t = b + (min(p, SATURATED) - b) / 2`;
//!   each position is the centroid, over the blob and its ring of 8-neighbours, weighted by
//!   `min(v, SATURATED) - b`: a clipped core weighs as a flat top, and its sloping edge,
//!   bloom included (symmetric about the core), places it to a fraction of a pixel, where
//!   the clipped pixels alone quantise it to 0.2 px; the ring holds most of the light of a
//!   lamp imaged a pixel or two across, which the blob alone would quantise to whole pixels;
//! - a blob is `saturated` when its peak is clipped.
//!
//! A blob's strength is its summed brightness above `b`; candidates come strongest first.
//! The sigma of a position is the standard error of the centroid, `sqrt(var / n)` (`var` the
//! mean of the two axes' pixel variances, `n` pixels), floored at [`SIGMA_FLOOR_PX`].

use super::outline::Outline;
use crate::raster::components8;

/// One bright blob on a sphere.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Highlight {
    /// Centroid, pixels (pixel centres at integers).
    pub pos_px: [f64; 2],
    /// Sigma of the centroid per axis, pixels.
    pub sigma_px: f64,
    /// Pixels in the blob.
    pub pixels: usize,
    /// Summed brightness above the disc's median.
    pub strength: f64,
    /// The blob is clipped.
    pub saturated: bool,
}

/// Share of the outline's radius searched.
pub const DISC_SHARE: f64 = 0.97;
/// Linear value at or above which a pixel counts as clipped (98 % of the encoding's maximum,
/// as the shading cue's saturation test).
pub const SATURATED: f32 = 0.98;
/// Least ratio of the peak to the disc's median for a highlight: a lamp's reflection is
/// brighter than the room's by orders of magnitude (uw-spheres: the peak is clipped, the
/// median under 0.05).
pub const MIN_CONTRAST: f32 = 4.0;
/// Least peak for a highlight (linear).
pub const MIN_PEAK: f32 = 0.05;
/// Floor of a centroid's sigma, pixels: below this the lamp's own shape, not the pixel noise,
/// sets the error.
pub const SIGMA_FLOOR_PX: f64 = 0.05;
/// Share of the strongest blob's strength at which a second blob counts as equally strong.
pub const EQUAL_STRENGTH: f64 = 0.8;

/// Why a photo has no usable highlight on a sphere.
#[derive(Clone, Debug, PartialEq)]
pub struct NoHighlight {
    /// Brightest value inside the outline.
    pub peak: f32,
    /// Median inside the outline.
    pub background: f32,
}

impl std::fmt::Display for NoHighlight {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "no highlight on the sphere: its brightest pixel ({:.3}) is not {MIN_CONTRAST} times its median ({:.3}) \
             and at least {MIN_PEAK}",
            self.peak, self.background
        )
    }
}

/// The highlight candidates of one sphere in a linear grey photo, strongest first.
pub fn find_highlights(img: &[f32], w: usize, h: usize, o: &Outline) -> Result<Vec<Highlight>, NoHighlight> {
    let [cx, cy] = o.centre_px;
    let r = o.radius_px * DISC_SHARE;
    let in_disc = |i: usize| {
        let (x, y) = ((i % w) as f64 - cx, (i / w) as f64 - cy);
        x * x + y * y <= r * r
    };
    let (x0, x1) = (((cx - r).floor().max(0.0)) as usize, ((cx + r).ceil() as usize).min(w - 1));
    let (y0, y1) = (((cy - r).floor().max(0.0)) as usize, ((cy + r).ceil() as usize).min(h - 1));
    let mut vals: Vec<f32> = (y0..=y1)
        .flat_map(|y| (x0..=x1).map(move |x| y * w + x))
        .filter(|&i| in_disc(i))
        .map(|i| img[i])
        .collect();
    if vals.is_empty() {
        return Err(NoHighlight { peak: 0.0, background: 0.0 });
    }
    let peak = vals.iter().copied().fold(f32::MIN, f32::max);
    let mid = vals.len() / 2;
    let background = *vals.select_nth_unstable_by(mid, f32::total_cmp).1;
    if peak < MIN_CONTRAST * background || peak < MIN_PEAK {
        return Err(NoHighlight { peak, background });
    }
    let top = peak.min(SATURATED);
    let t = background + 0.5 * (top - background);
    let inside = |i: usize| {
        let (x, y) = (i % w, i / w);
        x >= x0 && x <= x1 && y >= y0 && y <= y1 && in_disc(i) && img[i] >= t
    };
    let bw = x1 - x0 + 1;
    let mut out: Vec<Highlight> = components8(w, h, inside)
        .into_iter()
        .map(|comp| {
            let saturated = comp.iter().any(|&i| img[i] >= SATURATED);
            // The blob and its ring of 8-neighbours inside the disc: a lamp a few pixels
            // across leaves most of its light in partly covered pixels below the half level.
            let mut member = vec![false; bw * (y1 - y0 + 1)];
            let mut pixels = Vec::with_capacity(comp.len() * 3);
            for &i in &comp {
                let (x, y) = (i % w, i / w);
                for ny in y.saturating_sub(1)..=(y + 1).min(y1) {
                    for nx in x.saturating_sub(1)..=(x + 1).min(x1) {
                        let j = ny * w + nx;
                        if nx < x0 || ny < y0 || !in_disc(j) {
                            continue;
                        }
                        let m = &mut member[(ny - y0) * bw + (nx - x0)];
                        if !*m {
                            *m = true;
                            pixels.push(j);
                        }
                    }
                }
            }
            let weight = |v: f32| (v.min(SATURATED) - background).max(0.0) as f64;
            let (mut sw, mut su, mut sv, mut suu, mut svv) = (0.0, 0.0, 0.0, 0.0, 0.0);
            for &i in &pixels {
                let (u, v) = ((i % w) as f64, (i / w) as f64);
                let wt = weight(img[i]);
                sw += wt;
                su += wt * u;
                sv += wt * v;
                suu += wt * u * u;
                svv += wt * v * v;
            }
            let strength: f64 = comp.iter().map(|&i| (img[i] - background) as f64).sum();
            let (mu, mv) = (su / sw, sv / sw);
            let var = 0.5 * ((suu / sw - mu * mu).max(0.0) + (svv / sw - mv * mv).max(0.0));
            Highlight {
                pos_px: [mu, mv],
                sigma_px: (var / comp.len() as f64).sqrt().max(SIGMA_FLOOR_PX),
                pixels: comp.len(),
                strength,
                saturated,
            }
        })
        .collect();
    out.sort_by(|a, b| b.strength.total_cmp(&a.strength));
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A Gaussian blob of peak `a` and sigma `s` at `c`, clipped at 1, on a dim sphere.
    fn blob(img: &mut [f32], w: usize, c: [f64; 2], a: f64, s: f64) {
        for (i, v) in img.iter_mut().enumerate() {
            let (dx, dy) = ((i % w) as f64 - c[0], (i / w) as f64 - c[1]);
            *v = (*v as f64 + a * (-(dx * dx + dy * dy) / (2.0 * s * s)).exp()).min(1.0) as f32;
        }
    }

    #[test]
    fn a_clipped_blooming_highlight_is_found_at_its_centre() {
        let (w, h) = (100, 100);
        let mut img = vec![0.02f32; w * h];
        // Peak 5: clipped over a radius of about 3.6 px, bloom beyond.
        blob(&mut img, w, [41.37, 55.81], 5.0, 2.0);
        let hs = find_highlights(&img, w, h, &Outline::given([50.0, 50.0], 40.0)).unwrap();
        assert_eq!(hs.len(), 1);
        // Measured error 0.02 px (the clipped core alone: 0.19 px, its pixels quantise it).
        assert!((hs[0].pos_px[0] - 41.37).abs() < 0.1 && (hs[0].pos_px[1] - 55.81).abs() < 0.1, "{hs:?}");
        assert!(hs[0].saturated);
    }

    #[test]
    fn no_highlight_and_two_equal_ones_are_told() {
        let (w, h) = (100, 100);
        let o = Outline::given([50.0, 50.0], 40.0);
        let img = vec![0.03f32; w * h];
        let e = find_highlights(&img, w, h, &o).unwrap_err();
        assert!(e.to_string().contains("no highlight"));
        let mut img = vec![0.02f32; w * h];
        blob(&mut img, w, [35.0, 50.0], 0.6, 1.5);
        blob(&mut img, w, [65.0, 50.0], 0.58, 1.5);
        let hs = find_highlights(&img, w, h, &o).unwrap();
        assert_eq!(hs.len(), 2);
        assert!(hs[1].strength >= EQUAL_STRENGTH * hs[0].strength, "{hs:?}");
        assert!((hs[0].pos_px[0] - 35.0).abs() < 0.05, "{hs:?}");
    }
}
