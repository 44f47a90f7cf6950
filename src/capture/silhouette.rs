//! The silhouette: where the object may be seen, from `object_mask.png` or from what
//! `ground`, `scene`, `lightcal/` and `lights/` show (see [`silhouette_with`]). It needs the
//! capture alone (no calibration), so calibration (the shading fit leaves the object out) and
//! the masks both use it.

use rayon::prelude::*;

use super::config::Encoding;
use super::{image_io, Capture, CaptureError};
use crate::raster::{dilate, fill_holes, remove_regions};

/// Settings of the silhouette.
#[derive(Clone, Debug, PartialEq)]
pub struct SilhouetteOptions {
    /// Dilation of the result, pixels (it only has to be generous).
    pub grow_px: usize,
    /// `lightcal/` signal (linear, 1 = white) under which a light says nothing about a pixel;
    /// the default is the linear value of 8/255 in sRGB, a few 8-bit noise steps.
    pub min_signal: f32,
    /// Give back the ground the photos show as ground (see [`silhouette_with`]). Off where
    /// the silhouette only has to leave the object out and a larger one costs nothing (the
    /// calibration's shading fit over the board).
    pub give_back_ground: bool,
}

impl Default for SilhouetteOptions {
    fn default() -> Self {
        SilhouetteOptions {
            grow_px: 2,
            min_signal: image_io::srgb_to_linear(8.0 / 255.0),
            give_back_ground: true,
        }
    }
}

/// Where the object may be seen, with the default options. See [`silhouette_with`].
pub fn silhouette(cap: &Capture) -> Result<Option<Vec<bool>>, CaptureError> {
    silhouette_with(cap, &SilhouetteOptions::default())
}

/// Where the object may be seen (generous: it must not miss object pixels); `None` when the
/// capture cannot tell (no `object_mask.png`, no `ground` and `scene` pair).
///
/// `object_mask.png` when given. Else candidates `C` where `scene` differs from `ground` by more
/// than [`SCENE_CHANGE`] (relative): the object, and the ground darkened around it by its
/// occlusion of the ambient light. With `lightcal/` (the same view and lights without the
/// object) each candidate is tested against the shadow hypothesis: on the ground,
/// `q_i = (L_i - D) / (C_i - D)` is about 1 (lit) or about 0 (shadow) for every light. A
/// candidate is object when `q_i > 1 + BRIGHTER` for a light (a shadow never brightens),
/// when `q_i` lies in the band between shadow and lit for more than [`MIDDLE_LIGHTS`]
/// lights (a ground pixel is in a penumbra for few lights), when no light lights it as it lights
/// the ground, or where `scene` is brighter than `ground`. With `[lights] groups` a grouped
/// photo is compared with the sum of its lights' `lightcal/` photos, and a `q` at the level of
/// some of the group lit counts as lit ground ([`partly_lit`]). The result is grown by [`CLOSE_PX`]
/// within `C`, its holes are filled, then it is dilated by `grow_px`. Last, those steps give
/// back the ground they took in that the photos show as ground: a pixel outside `C` whose `q`
/// is lit or shadow for every light, never between nor brighter, and lit for at least one
/// (the ground seen through a loop of the object, the margin of the growth).
pub fn silhouette_with(cap: &Capture, opts: &SilhouetteOptions) -> Result<Option<Vec<bool>>, CaptureError> {
    silhouette_from(cap, opts, None)
}

/// Decoded `lights/` photos and dark frame, linear grey, when already at hand.
pub type Decoded<'a> = (&'a [Vec<f32>], Option<&'a [f32]>);

/// [`silhouette_with`], reusing decoded photos when given.
pub fn silhouette_from(
    cap: &Capture,
    opts: &SilhouetteOptions,
    decoded: Option<Decoded<'_>>,
) -> Result<Option<Vec<bool>>, CaptureError> {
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
        return Ok(Some(dilate(&cand, w, h, opts.grow_px)));
    }
    let cp: Vec<&std::path::Path> = cap.lightcal.iter().map(|l| l.path.as_path()).collect();
    let mut cal = cap.load_grey_all(&cp)?;
    let loaded;
    let (lights, dark_given) = match decoded {
        Some(d) => d,
        None => {
            let lp: Vec<&std::path::Path> = cap.lights.iter().map(|l| l.path.as_path()).collect();
            loaded = cap.load_grey_all(&lp)?;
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
    // With groups, each light's own lightcal/ photo, for the levels of partly lit ground.
    let mut cal_light: Vec<Vec<f32>> = Vec::new();
    if let Some(groups) = &cap.groups {
        // A grouped photo is compared with the sum of its lights' lightcal/ photos (each
        // holds the dark frame once; the sum keeps it once).
        cal_light = std::mem::take(&mut cal);
        cal = groups
            .iter()
            .map(|g| {
                let mut sum = dark.to_vec();
                for &j in g {
                    for ((s, &c), &d) in sum.iter_mut().zip(&cal_light[j]).zip(dark) {
                        *s += (c - d).max(0.0);
                    }
                }
                sum
            })
            .collect();
    }
    let photos = Photos {
        lights,
        cal: &cal,
        cal_light: &cal_light,
        dark,
        groups: cap.groups.as_deref(),
        floor: opts.min_signal,
        w,
        h,
    };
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
            let v = photos.votes(p);
            v.usable > 0 && (v.brighter || v.lit == 0 || v.middle > MIDDLE_LIGHTS)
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
    let mut out = dilate(&fill_holes(&obj, w, h), w, h, opts.grow_px);
    if opts.give_back_ground {
        // The generous steps above (closing, filled holes, growth) also take in ground that
        // the photos show as ground; such a pixel is given back, so the camera ray through it
        // carves.
        let ground: Vec<bool> = (0..npix)
            .into_par_iter()
            .with_min_len(4096)
            .map(|p| out[p] && !cand[p] && photos.votes(p).seen_ground())
            .collect();
        for (o, g) in out.iter_mut().zip(&ground) {
            *o &= !*g;
        }
    }
    Ok(Some(out))
}

/// The photos the silhouette's per-pixel tests read (linear grey, dark frame not yet
/// subtracted).
struct Photos<'a> {
    lights: &'a [Vec<f32>],
    /// `lightcal/` photo of each `lights/` photo (with groups, the sum of the group's).
    cal: &'a [Vec<f32>],
    /// With groups, each light's own `lightcal/` photo; else empty.
    cal_light: &'a [Vec<f32>],
    dark: &'a [f32],
    groups: Option<&'a [Vec<usize>]>,
    /// `lightcal/` signal under which a light says nothing ([`SilhouetteOptions::min_signal`]).
    floor: f32,
    w: usize,
    h: usize,
}

/// How the photos see one pixel, light by light, against the empty view (`q`, see
/// [`silhouette_with`]).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Votes {
    /// Lights whose `lightcal/` signal is above the floor.
    usable: usize,
    /// Lit as the empty ground (or, grouped, as ground lit by part of the group).
    lit: usize,
    /// Between shadow and lit.
    middle: usize,
    /// Brighter than the empty view under some light.
    brighter: bool,
}

impl Votes {
    /// Ground for every light the pixel can be read under: lit or in shadow, never between,
    /// never brighter, and lit at least once. On the ground-plane set (`docs/masks.md`,
    /// "Silhouette") this holds for at most 1 object pixel per capture of those
    /// that `scene` does not tell from `ground`.
    fn seen_ground(&self) -> bool {
        self.usable > 0 && self.lit > 0 && self.middle == 0 && !self.brighter
    }
}

impl Photos<'_> {
    fn votes(&self, p: usize) -> Votes {
        let (w, h, dark) = (self.w, self.h, self.dark);
        let mut v = Votes::default();
        for i in 0..self.lights.len() {
            let c = mean3(&self.cal[i], dark, w, h, p);
            if c < self.floor {
                continue;
            }
            v.usable += 1;
            let q = mean3(&self.lights[i], dark, w, h, p) / c;
            if q > 1.0 + BRIGHTER {
                v.brighter = true;
            } else if q > 1.0 - LIT_BAND {
                v.lit += 1;
            } else if q > SHADOW_BAND {
                match self.groups.and_then(|gs| gs.get(i)) {
                    Some(g) if partly_lit(q, g, self.cal_light, dark, w, h, p) => v.lit += 1,
                    _ => v.middle += 1,
                }
            }
        }
        v
    }
}

/// Relative change between `ground` and `scene` that makes a pixel a candidate: far above sensor
/// noise (sigma 1-3/255 in sRGB, under 2 % relative on lit white squares).
pub const SCENE_CHANGE: f32 = 0.15;
/// `q` above `1 + BRIGHTER` under some light: brighter than the empty view, so object.
pub const BRIGHTER: f32 = 0.25;
/// `q` within `LIT_BAND` of 1: lit as the empty ground.
pub const LIT_BAND: f32 = 0.15;
/// `q` within this of a level of part of a group lit ([`partly_lit`]): partly lit ground.
/// On ground that is lit by part of its group (true shadows), `|q - level|` has median
/// 0.006 / 0.009 and 90th percentile 0.048 / 0.040 on the synth chair and rig-chair grouped in
/// pairs (`docs/recon.md`, light groups); the tail is penumbra, which [`MIDDLE_LIGHTS`]
/// allows. Narrower than [`LIT_BAND`]: object pixels fall at any ratio, and on those two
/// captures a band of 0.15 took 5.0 % of the chair's object pixels for ground, 0.08 took
/// 0.4 % of rig-chair's, 0.06 none.
pub const PARTIAL_BAND: f32 = 0.06;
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

/// A grouped photo's ratio `q` at pixel `p` lies within [`PARTIAL_BAND`] of a level that ground
/// shows when some of the group's lights `g` are lit and the others shadowed,
/// `sum_{j in T} c_j / sum_{j in g} c_j` for a proper non-empty subset `T` (`c_j` light `j`'s
/// lightcal/ signal): ground in the shadow of part of the group, not a sign of the object.
fn partly_lit(
    q: f32,
    g: &[usize],
    cal_light: &[Vec<f32>],
    dark: &[f32],
    w: usize,
    h: usize,
    p: usize,
) -> bool {
    if g.len() < 2
        || g.len() > crate::capture::config::MAX_GROUP_LIGHTS
        || g.iter().any(|&j| j >= cal_light.len())
    {
        return false;
    }
    let c: Vec<f32> = g.iter().map(|&j| mean3(&cal_light[j], dark, w, h, p)).collect();
    let total: f32 = c.iter().sum();
    if total <= 0.0 {
        return false;
    }
    (1..(1u32 << g.len()) - 1).any(|set| {
        let level: f32 = c.iter().enumerate().filter(|(k, _)| set >> k & 1 == 1).map(|(_, v)| v).sum();
        (q - level / total).abs() <= PARTIAL_BAND
    })
}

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

#[cfg(test)]
mod tests {
    use super::*;

    /// Two lights at 3:1 on the ground: the partial levels are 0.75 (the bright one lit) and
    /// 0.25 (the dim one); halfway between is neither.
    #[test]
    fn partial_levels_of_a_group() {
        let (w, h) = (4, 4);
        let cal = vec![vec![0.6f32; w * h], vec![0.2f32; w * h]];
        let dark = vec![0.0f32; w * h];
        let g = [0, 1];
        let at = |q: f32| partly_lit(q, &g, &cal, &dark, w, h, 5);
        assert!(at(0.75) && at(0.25) && at(0.25 + 0.9 * PARTIAL_BAND));
        assert!(!at(0.5) && !at(0.75 + 1.1 * PARTIAL_BAND));
        // One light alone has no partial level; a light out of range is no level.
        assert!(!partly_lit(0.75, &[0], &cal, &dark, w, h, 5));
        assert!(!partly_lit(0.75, &[0, 7], &cal, &dark, w, h, 5));
    }
}
