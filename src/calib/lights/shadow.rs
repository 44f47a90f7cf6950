//! Pin shadows in one light's image: the ratio image, then each pin's shadow line and tip.
//!
//! **Shadow image.** `q = (L - dark) / G`: the `lightcal/` image over a reference of the same
//! view lit without the pins' shadows (`ground.<ext>`, lit by the room; or, without it, the
//! per-pixel maximum of all `lightcal/` images). `q` is independent of the albedo, so a
//! shadow on a black square reads like one on a white square.
//!
//! **Shadow line.** A vertical pin of foot `P` (board frame, `z = 0`) and height `h` casts
//! a straight shadow that starts at `P` and points away from the light's foot
//! `F = (Lx, Ly, 0)`. The direction is found by a search over board-plane angles `phi`
//! (1 degree steps): the ratio sampled on a polar grid `P + s u(phi)` projected into the
//! image, darkness `1 - q / q_side` against the cells an arc of 9 mm to either side, averaged
//! along `s` from the foot until the line turns light. Only the pins' own images are masked
//! (radius 1.7 mm and a pixel): a short shadow beside its pin in the image stays visible.
//! A cross-section whose half-darkness edge on one side is under a pin's image (a shadow
//! behind its pin, seen from the camera: a light high on the camera's side) is located from
//! its seen edge `e` and the line's width `w` (the median of its cross-sections with both
//! edges seen, else the pins' nominal 3 mm): centre `e -/+ w / 2`, strength `peak w`; one
//! with both edges hidden is a gap. Counting the hidden part as lit biased such lines away
//! from the pin and lengthened their tips.
//! On a known non-planar ground (`[ground] kind = "mesh"` or `"depth"`) the polar grid's board
//! points `(x, y)` are sampled on the surface at its height there (the pins stand on the board
//! plane): the shadow of a vertical pin lies in the vertical plane through the light and the
//! pin on any ground, so its board-plane direction is unchanged.
//! The best angle is refined by fitting the perpendicular darkness centroid `c(s) = a s` (a
//! line through the foot): `phi += atan a`, with `sigma_phi` from the weighted least-squares
//! fit, floored at 0.15 px across the line at its far end.
//!
//! **Shadow tip.** Along the line, the strength `S(s)` (darkness integrated across it, so
//! a line one pixel wide or less reads as well as a wide one) falls to half its level near the
//! foot at `s_end`. The end is the shadow of the top disc (radius `r`, magnified by
//! `M = Lz / (Lz - h)`), a disc whose chord is half its diameter `sqrt(3)/2 r M` past its
//! centre, so the axis tip is at `s_tip = s_end - sqrt(3)/2 r M`, with `r` half the measured
//! width `S / peak` near the foot; `M` comes from the previous estimate of the light. A tip
//! whose half crossing falls in a gap hidden by a pin is not used. The lit level of the
//! strength is the median of the side samples over 3 mm of the line (one pair of them made
//! it swing with the noise); a cross-section still deep at its darkest (a shadow along a
//! square's edge, whose mixed pixels read as lit on the black side) does not end the line.

use nalgebra::Vector2;

use crate::capture::config::PinSpec;
use crate::geom::{CameraModel, Pose};

use crate::calib::corners::Plane;
use crate::calib::median;
use crate::ground::GroundSurface;

use super::sampler::{metres_per_px, Look, Sampler, Shade};

/// Start of the shadow search past the foot, metres (the pin's own base hides it there).
const SEARCH_START_M: f64 = 0.004;
/// Longest shadow searched, metres.
const SEARCH_LEN_M: f64 = 0.30;
/// Length of the coarse direction search, metres.
const COARSE_LEN_M: f64 = 0.05;
/// Coarse angle step, degrees.
const COARSE_STEP_DEG: f64 = 1.0;
/// Half-width of the perpendicular profile, metres (a 3 mm pin magnified up to ~2.5x).
const PROFILE_HALF_M: f64 = 0.006;
/// Side samples for the lit level, metres from the line.
pub(super) const SIDE_M: f64 = 0.009;
/// Minimum mean darkness along a found line for it to count as a shadow.
const MIN_DARKNESS: f64 = 0.3;
/// A priori sigma of the tip position, pixels (edge localisation under noise and blur), plus
/// [`TIP_SIGMA_RADII`] pin radii (the disc correction). Measured (tests/calib_rig.rs): tips
/// scatter by about 0.4 px on rig-chair (512 px, 8-bit noise) and on fixtures/chair (256 px).
const TIP_SIGMA_PX: f64 = 0.5;
const TIP_SIGMA_RADII: f64 = 0.1;

/// One pin's shadow in one image.
#[derive(Clone, Debug)]
pub struct PinShadow {
    /// Pin index in `[[lights.pins]]`.
    pub pin: usize,
    /// Board-plane angle of the shadow direction, radians.
    pub phi: f64,
    /// Its sigma, radians.
    pub sigma_phi: f64,
    /// Distance of the axis tip's shadow from the foot, metres, when the end is seen.
    pub s_tip_m: Option<f64>,
    /// Sigma of `s_tip_m`, metres.
    pub sigma_s_m: f64,
    /// Raw end of the dark line (before the disc correction), metres.
    pub s_end_m: f64,
    /// Estimated pin radius from the shadow width, metres.
    pub radius_m: f64,
    /// Mean darkness along the line (0..1).
    pub darkness: f64,
    /// Board-frame height of the ground under the line's end (`s_end_m`), metres: 0 on the
    /// board plane, the known surface's height with `[ground] kind = "mesh"` or `"depth"`.
    pub end_z_m: f64,
    /// Slope of the ground along the line at its end, `dz / ds` (0 on the board plane).
    pub end_dz_ds: f64,
}

impl PinShadow {
    /// Board-frame height of the ground under the line at `s` metres from the foot, near its
    /// end: the height at the end carried along the slope there (the tip lies within a pin
    /// radius or two of the end, over which the smooth grounds this models are near linear).
    pub fn ground_z_at(&self, s: f64) -> f64 {
        self.end_z_m + self.end_dz_ds * (s - self.s_end_m)
    }
}

/// Shadow ratio image `(L - dark) / reference`.
pub(crate) fn ratio_image(
    light: &[f32],
    reference: &[f32],
    dark: Option<&[f32]>,
    w: usize,
    h: usize,
) -> Plane {
    let eps = 1e-4f32;
    let data = (0..w * h)
        .map(|i| {
            let l = light[i] - dark.map_or(0.0, |d| d[i]);
            l.max(0.0) / reference[i].max(eps)
        })
        .collect();
    Plane { w, h, data }
}

/// Radius of a pin's own image that is not searched, metres on the pin (the 3 mm pins and
/// a margin), plus [`PIN_MASK_PX`]. It must stay close to the real pin: a wider mask hides
/// the whole of a short shadow that falls beside its pin in the image (rig-chair light 011,
/// a 10 mm shadow 30 degrees from its pin's image).
pub(super) const PIN_MASK_M: f64 = 0.0017;
pub(super) const PIN_MASK_PX: f64 = 1.0;
/// Half-width of the window searched around a predicted direction, degrees.
const HINT_HALF_DEG: f64 = 8.0;
/// Step of the search around a predicted direction, degrees.
const HINT_STEP_DEG: f64 = 0.25;
/// Where the line strength (darkness integrated across the line) falls to half at the end
/// of a shadow, in units of the top disc's shadow radius `r M`: the chord of a disc of
/// radius `rho` is half its diameter at `rho sqrt(3) / 2` past the centre.
pub(super) const TIP_HALF_CHORD: f64 = 0.866_025_403_784_438_6;
/// Floor of the direction noise, pixels across the line at its far end (centroid noise of a
/// blurred edge under 8-bit noise; see tests/calib_rig.rs for the measured spread).
const PHI_FLOOR_PX: f64 = 0.15;
/// Darkness below which a sample past the line counts as lit (stops the walk).
const LIT_DARKNESS: f64 = 0.15;
/// Half the baseline of the ground's slope at a line's end, metres along the line (a few
/// pixels at 256 px, so the height map's pixel steps do not show; well inside a bump).
const SLOPE_HALF_M: f64 = 0.003;

/// One step along a candidate line: the perpendicular darkness profile at `s`.
struct ProfileSample {
    s: f64,
    /// Darkness integrated across the line, metres (unclamped, so noise averages out).
    strength: f64,
    /// Darkness-weighted perpendicular centroid, metres (None when too faint).
    centroid: Option<f64>,
    /// Largest darkness across the line.
    peak: f64,
    /// When one half-darkness edge of the line is hidden by a pin: the other's offset,
    /// metres, and the side it is on (-1 left, +1 right).
    one_edge: Option<(f64, f64)>,
}

/// Finds the shadow of pin `k` in the ratio image; `None` when no shadow line is seen.
/// `hint`: a predicted board-plane direction (radians) to search around instead of all
/// directions, e.g. from the other pins of the same light. `ground`: the known surface the
/// shadow falls on (the pins stand on the board plane); `None`, the board plane. A vertical
/// pin's shadow lies in the vertical plane through the light and the pin, on any ground, so
/// its board-plane direction is that of the flat board and only the sampled points (and the
/// tip's height, [`PinShadow::end_z_m`]) follow the surface.
pub(crate) fn find_pin_shadow(
    cam: &CameraModel,
    cam_from_board: &Pose,
    q: &Plane,
    all_pins: &[PinSpec],
    k: usize,
    hint: Option<f64>,
    ground: Option<&GroundSurface>,
    shade: Option<Shade>,
) -> Option<PinShadow> {
    let pin = all_pins.get(k)?;
    let p = Vector2::new(pin.at[0], pin.at[1]);
    let mpp = metres_per_px(cam, cam_from_board, p)?;
    let sm = Sampler::new(cam, cam_from_board, q, all_pins, ground, shade);
    let ds = mpp.max(1e-4);
    let n_s = ((SEARCH_LEN_M - SEARCH_START_M) / ds) as usize;
    let dir = |phi: f64| Vector2::new(phi.cos(), phi.sin());
    // The direction is plain within the first few centimetres of the line; the coarse walk
    // steps 1.5 px (the line is long along s, thin across).
    let ds_coarse = 1.5 * ds;
    let n_coarse = (COARSE_LEN_M / ds_coarse) as usize;
    // Coarse: mean positive darkness over the first stretch; a shadow is dark from the foot on.
    let score = |phi: f64| -> f64 {
        let u = dir(phi);
        let v = Vector2::new(-u.y, u.x);
        let mut sum = 0.0;
        let mut n = 0usize;
        for i in 0..n_coarse {
            let s = SEARCH_START_M + i as f64 * ds_coarse;
            let c = p + u * s;
            let m = match sm.look(c) {
                Look::Outside => break,
                Look::Hidden => continue,
                Look::Seen(m) => m,
            };
            let Some(lit) = sm.lit(c, v) else { continue };
            let d = (1.0 - m / lit).clamp(-1.0, 1.0);
            if d < LIT_DARKNESS && n > 3 && sum / (n as f64) > 0.5 && i > 4 {
                break;
            }
            sum += d.max(0.0);
            n += 1;
        }
        if n < 3 {
            0.0
        } else {
            sum * (n as f64).sqrt() / n as f64
        }
    };
    let mut best = (0.0, f64::MIN);
    match hint {
        None => {
            // All directions: the ratio is sampled once on a polar grid (angle x distance),
            // and the lit level of a cell is the mean of the cells an arc of SIDE_M to either
            // side, instead of two more samples per cell (a third of the work).
            let steps = (360.0 / COARSE_STEP_DEG) as usize;
            let step_rad = COARSE_STEP_DEG.to_radians();
            let mut grid = vec![f64::NAN; steps * n_coarse];
            // First cell outside the image along each direction.
            let mut lim = vec![n_coarse; steps];
            for a in 0..steps {
                let u = dir(a as f64 * step_rad);
                for i in 0..n_coarse {
                    match sm.look(p + u * (SEARCH_START_M + i as f64 * ds_coarse)) {
                        Look::Outside => {
                            lim[a] = i;
                            break;
                        }
                        Look::Hidden => {}
                        Look::Seen(m) => grid[a * n_coarse + i] = m,
                    }
                }
            }
            let side_bins: Vec<usize> = (0..n_coarse)
                .map(|i| {
                    let s = SEARCH_START_M + i as f64 * ds_coarse;
                    ((SIDE_M / s / step_rad).round() as usize).clamp(1, steps / 6)
                })
                .collect();
            for a in 0..steps {
                let (mut sum, mut n) = (0.0, 0usize);
                for i in 0..lim[a] {
                    let m = grid[a * n_coarse + i];
                    if m.is_nan() {
                        continue;
                    }
                    let k = side_bins[i];
                    let l1 = grid[((a + k) % steps) * n_coarse + i];
                    let l2 = grid[((a + steps - k) % steps) * n_coarse + i];
                    let lit = match (l1.is_nan(), l2.is_nan()) {
                        (false, false) => 0.5 * (l1 + l2),
                        (false, true) => l1,
                        (true, false) => l2,
                        (true, true) => continue,
                    };
                    if lit <= 1e-6 {
                        continue;
                    }
                    let d = (1.0 - m / lit).clamp(-1.0, 1.0);
                    if d < LIT_DARKNESS && n > 3 && sum / (n as f64) > 0.5 && i > 4 {
                        break;
                    }
                    sum += d.max(0.0);
                    n += 1;
                }
                let sc = if n < 3 { 0.0 } else { sum / (n as f64).sqrt() };
                if sc > best.1 {
                    best = (a as f64 * step_rad, sc);
                }
            }
        }
        Some(h) => {
            let n = (HINT_HALF_DEG / HINT_STEP_DEG) as i32;
            for i in -n..=n {
                let phi = h + (i as f64 * HINT_STEP_DEG).to_radians();
                let sc = score(phi);
                if sc > best.1 {
                    best = (phi, sc);
                }
            }
        }
    }
    if best.1 <= 0.0 {
        return None;
    }
    let mut phi = best.0;
    // Refine: darkness centroid across the line, fitted as c(s) = a s.
    let n_o = ((PROFILE_HALF_M / mpp).ceil() as i32).max(2);
    let step_o = PROFILE_HALF_M / n_o as f64;
    let mut sigma_phi = f64::INFINITY;
    let mut profile: Vec<ProfileSample> = Vec::new();
    let mut ds_vals = vec![0.0f64; (2 * n_o + 1) as usize];
    for _ in 0..3 {
        let u = dir(phi);
        let v = Vector2::new(-u.y, u.x);
        profile.clear();
        let mut n_dark = 0usize;
        let mut run_lit = 0usize;
        // Past the end of the line by this much (samples) the walk stops.
        let stop_after = ((0.004 / ds).ceil() as usize).max(10);
        let mut lits = LitAlong::new(&sm, p, u, v, n_s, ds);
        for i in 0..n_s {
            let s = SEARCH_START_M + i as f64 * ds;
            let c = p + u * s;
            // A hidden centre is no gap yet: the line's seen edge beside the pin may still
            // locate it (a short shadow right behind its pin).
            let centre_hidden = match sm.look(c) {
                Look::Outside => break,
                Look::Hidden => true,
                Look::Seen(_) => false,
            };
            let Some((lit, lit_smooth)) = lits.at(i) else { continue };
            let (mut strength, mut wsum, mut csum, mut peak) = (0.0, 0.0, 0.0, 0.0f64);
            let mut outside = false;
            for (jj, j) in (-n_o..=n_o).enumerate() {
                let o = j as f64 * step_o;
                let d = match sm.look(c + v * o) {
                    Look::Outside => {
                        outside = true;
                        break;
                    }
                    Look::Hidden => f64::NAN,
                    Look::Seen(m) => {
                        strength += (1.0 - m / lit_smooth).clamp(-1.0, 1.0) * step_o;
                        (1.0 - m / lit).clamp(-1.0, 1.0)
                    }
                };
                ds_vals[jj] = d;
                if !d.is_nan() {
                    peak = peak.max(d);
                }
            }
            if outside {
                break;
            }
            // A dark cross-section whose half-darkness edge on one side is under a pin's
            // image (a shadow behind its pin, seen from the camera) is located by its seen
            // edge and the line's width (below); with both edges hidden it is left out, a
            // gap like a hidden centre.
            let last = ds_vals.len() - 1;
            let mut one_edge = None;
            if centre_hidden && peak <= 0.3 {
                continue;
            }
            if peak > 0.3 && ds_vals.iter().any(|d| d.is_nan()) {
                let jmax = (0..=last)
                    .filter(|&j| !ds_vals[j].is_nan())
                    .max_by(|&a, &b| ds_vals[a].total_cmp(&ds_vals[b]));
                let Some(jmax) = jmax else { continue };
                let half = 0.5 * peak;
                let crossing = |step: isize| -> Option<f64> {
                    let mut j = jmax as isize;
                    loop {
                        let jn = j + step;
                        if jn < 0 || jn as usize > last {
                            return None;
                        }
                        let (dj, dn) = (ds_vals[j as usize], ds_vals[jn as usize]);
                        if dn.is_nan() {
                            return None;
                        }
                        if dn < half {
                            let t = (dj - half) / (dj - dn);
                            return Some((j as f64 + t * step as f64 - n_o as f64) * step_o);
                        }
                        j = jn;
                    }
                };
                match (crossing(-1), crossing(1)) {
                    (Some(_), Some(_)) => {}
                    (Some(e), None) => one_edge = Some((e, -1.0)),
                    (None, Some(e)) => one_edge = Some((e, 1.0)),
                    (None, None) => continue,
                }
            }
            for d in ds_vals.iter_mut() {
                if d.is_nan() {
                    *d = 0.0;
                }
            }
            // Centroid of the darkness above a fifth of the peak: noise far from the line
            // does not pull it.
            let floor = 0.2 * peak;
            for (jj, d) in ds_vals.iter().enumerate() {
                let w = (d - floor).max(0.0);
                wsum += w;
                csum += w * (jj as f64 - n_o as f64) * step_o;
            }
            let centroid = (peak > 0.3 && wsum > 0.0 && one_edge.is_none()).then(|| csum / wsum);
            profile.push(ProfileSample { s, strength, centroid, peak, one_edge });
            if peak > 0.4 {
                n_dark += 1;
                run_lit = 0;
            } else if peak < 2.0 * LIT_DARKNESS {
                run_lit += 1;
            }
            if n_dark >= 3 && run_lit > stop_after {
                break;
            }
        }
        locate_one_edged(&mut profile);
        let end = shadow_end(&profile, ds);
        let samples: Vec<(f64, f64, f64)> = profile
            .iter()
            .filter(|x| x.s <= end.0)
            .filter_map(|x| x.centroid.map(|c| (x.s, c, x.peak)))
            .collect();
        if samples.len() < 3 {
            return None;
        }
        let (mut sw, mut sws2, mut swsc) = (0.0, 0.0, 0.0);
        for &(s, c, w) in &samples {
            sw += w;
            sws2 += w * s * s;
            swsc += w * s * c;
        }
        let a = swsc / sws2;
        let n = samples.len() as f64;
        let chi: f64 = samples.iter().map(|&(s, c, w)| w * (c - a * s).powi(2)).sum::<f64>() / sw;
        // Samples are about one pixel apart, so roughly independent.
        let var_a = chi / (sws2 / sw) / (n - 1.0).max(1.0);
        phi += a.atan();
        let s_far = samples.iter().map(|x| x.0).fold(0.0, f64::max).max(ds);
        sigma_phi = var_a.sqrt().max(PHI_FLOOR_PX * mpp / s_far);
        // Converged when the far end of the line moves by under a fiftieth of a pixel.
        if (a * s_far).abs() < 0.02 * mpp {
            break;
        }
    }
    let (s_end, seen_end) = shadow_end(&profile, ds);
    let in_line: Vec<&ProfileSample> = profile.iter().filter(|x| x.s <= s_end).collect();
    if in_line.len() < 3 {
        return None;
    }
    let darkness = in_line.iter().map(|x| x.peak).sum::<f64>() / in_line.len() as f64;
    if darkness < MIN_DARKNESS {
        return None;
    }
    // Width = strength / depth near the foot, where the shadow is that of the pin's base
    // (magnification about one).
    let mut widths: Vec<f64> = in_line
        .iter()
        .take((in_line.len() / 2).max(1))
        .filter(|x| x.peak > 0.3)
        .map(|x| x.strength / x.peak)
        .collect();
    widths.sort_by(f64::total_cmp);
    let radius_m = widths.get(widths.len() / 2).copied().unwrap_or(0.0).max(0.0) * 0.5;
    let tip_mpp = metres_per_px(cam, cam_from_board, p + dir(phi) * s_end).unwrap_or(mpp);
    // The ground's height and slope at the end (0 and 0 on the board plane); an end with no
    // known ground under it is no tip.
    let u = dir(phi);
    let end_z = sm.height(p + u * s_end);
    let (end_z_m, end_dz_ds) = match (ground, end_z) {
        (None, _) | (Some(_), None) => (0.0, 0.0),
        (Some(_), Some(z)) => {
            let at = |s: f64| sm.height(p + u * s).map(|z| (s, z));
            let slope = match (at(s_end - SLOPE_HALF_M), at(s_end + SLOPE_HALF_M)) {
                (Some((s0, z0)), Some((s1, z1))) => (z1 - z0) / (s1 - s0),
                (Some((s0, z0)), None) => (z - z0) / (s_end - s0),
                (None, Some((s1, z1))) => (z1 - z) / (s1 - s_end),
                (None, None) => 0.0,
            };
            (z, slope)
        }
    };
    Some(PinShadow {
        pin: k,
        phi,
        sigma_phi,
        // A tip on ground as high as the pin's top (a tall bump, a short pin) has no light
        // ray through the top to meet the ground: no tip.
        s_tip_m: (seen_end && end_z.is_some_and(|z| z < pin.height))
            .then_some(s_end - TIP_HALF_CHORD * radius_m),
        sigma_s_m: TIP_SIGMA_PX * tip_mpp + TIP_SIGMA_RADII * radius_m,
        s_end_m: s_end,
        radius_m,
        darkness,
        end_z_m,
        end_dz_ds,
    })
}

/// Lit level beside the line at each step `i` (distance `SEARCH_START_M + i ds`): the mean
/// of its two side samples, for the darkness across the line (its centroid and edges); and
/// the median of the side samples of the steps within [`LIT_SMOOTH_M`], for the strength
/// (the irradiance varies slowly along the line). With one pair of side samples the
/// strength of the whole cross-section swung with their noise: on black squares under noise
/// of 3/255 it fell below half its level in the middle of a shadow, and tips came 15-29
/// sigma short.
struct LitAlong<'s, 'a> {
    sm: &'s Sampler<'a>,
    p: Vector2<f64>,
    u: Vector2<f64>,
    v: Vector2<f64>,
    n_s: usize,
    ds: f64,
    half: usize,
    /// Side samples seen at each step so far; stops at the first step outside the image.
    sides: Vec<Vec<f64>>,
    ended: bool,
    window: Vec<f64>,
}

impl<'s, 'a> LitAlong<'s, 'a> {
    fn new(
        sm: &'s Sampler<'a>,
        p: Vector2<f64>,
        u: Vector2<f64>,
        v: Vector2<f64>,
        n_s: usize,
        ds: f64,
    ) -> Self {
        let half = ((LIT_SMOOTH_M / ds).ceil() as usize).max(1);
        LitAlong { sm, p, u, v, n_s, ds, half, sides: Vec::new(), ended: false, window: Vec::new() }
    }
    /// Side samples are taken only as far as the walk goes (it usually stops within a few
    /// centimetres of [`SEARCH_LEN_M`]).
    fn extend_to(&mut self, i: usize) {
        while !self.ended && self.sides.len() <= i.min(self.n_s.saturating_sub(1)) {
            let c = self.p + self.u * (SEARCH_START_M + self.sides.len() as f64 * self.ds);
            if matches!(self.sm.look(c), Look::Outside) {
                self.ended = true;
                break;
            }
            let (a, b) = (self.sm.seen(c + self.v * SIDE_M), self.sm.seen(c - self.v * SIDE_M));
            self.sides.push([a, b].into_iter().flatten().collect());
        }
    }
    /// The mean of step `i`'s side samples and the median of those within the window.
    fn at(&mut self, i: usize) -> Option<(f64, f64)> {
        self.extend_to(i + self.half);
        let here = self.sides.get(i)?;
        if here.is_empty() {
            return None;
        }
        let l = here.iter().sum::<f64>() / here.len() as f64;
        self.window.clear();
        for side in &self.sides[i.saturating_sub(self.half)..(i + self.half + 1).min(self.sides.len())] {
            self.window.extend_from_slice(side);
        }
        let ls = median(&mut self.window);
        (l > 1e-6 && ls > 1e-6).then_some((l, ls))
    }
}

/// Half-length of the stretch of the line over which the lit level is taken, metres.
const LIT_SMOOTH_M: f64 = 0.0015;

/// Cross-sections with one edge hidden by a pin: the shadow of a pin is a band of known
/// width about the line, so the centre is half the width in from the seen edge and the
/// strength is the depth times the width; counting the hidden part as lit pulled the
/// centroid away from the pin (synthetic 512^2 capture, light 011: 9.5 sigma) and cut the
/// strength near the foot (its tip 5.7 sigma long), and mirroring the seen half about the
/// line makes the centroid follow whatever line it is given. The width is the median of the
/// cross-sections with both edges seen (the magnification along a short hidden stretch is
/// small); with fewer than [`MIN_TWO_EDGED`] of them (a short shadow behind its pin all
/// along) it is the nominal diameter of the pins, [`NOMINAL_PIN_DIAMETER_M`].
fn locate_one_edged(profile: &mut Vec<ProfileSample>) {
    if profile.iter().all(|x| x.one_edge.is_none()) {
        return;
    }
    let two_edged = |x: &&ProfileSample| x.one_edge.is_none() && x.centroid.is_some() && x.peak > 0.3;
    let mut widths: Vec<f64> = profile.iter().filter(two_edged).map(|x| x.strength / x.peak).collect();
    let w = if widths.len() < MIN_TWO_EDGED { NOMINAL_PIN_DIAMETER_M } else { median(&mut widths) };
    // The seen peak of a cross-section cut near its seen edge is the edge's shoulder, not
    // the depth of the band, and its half crossing lies outside the band's edge: such a
    // cross-section (peak below ONE_EDGE_MIN_DEPTH of the line's depth) is left out.
    let mut depths: Vec<f64> = profile.iter().filter(two_edged).map(|x| x.peak).collect();
    if depths.len() < MIN_TWO_EDGED {
        depths = profile.iter().filter(|x| x.one_edge.is_some()).map(|x| x.peak).collect();
    }
    let depth = median(&mut depths);
    profile.retain(|x| x.one_edge.is_none() || x.peak >= ONE_EDGE_MIN_DEPTH * depth);
    for x in profile.iter_mut() {
        if let Some((e, side)) = x.one_edge {
            x.centroid = Some(e - side * 0.5 * w);
            x.strength = x.peak * w;
        }
    }
}

/// See [`locate_one_edged`].
const ONE_EDGE_MIN_DEPTH: f64 = 0.75;

/// Cross-sections with both edges seen needed to give the width of a line.
const MIN_TWO_EDGED: usize = 3;
/// Diameter of the pins the search is made for (see [`PIN_MASK_M`]), metres.
const NOMINAL_PIN_DIAMETER_M: f64 = 0.003;

/// End of the dark line along a strength profile: the first half-level crossing after
/// which it stays light, linearly interpolated. The flag says whether the end was seen
/// (false when the line runs out of the image or search range, or when the crossing falls
/// in a gap hidden by a pin, where it cannot be located).
fn shadow_end(profile: &[ProfileSample], ds: f64) -> (f64, bool) {
    if profile.len() < 4 {
        return (profile.last().map_or(0.0, |x| x.s), false);
    }
    let first = &profile[..(profile.len() / 4).clamp(3, 12)];
    let mut lv: Vec<f64> = first.iter().map(|x| x.strength).collect();
    lv.sort_by(f64::total_cmp);
    let level = 0.5 * lv[lv.len() / 2];
    if level <= 0.0 {
        return (profile[0].s, false);
    }
    // Walk while dark (allowing gaps of three samples of noise). A cross-section still
    // deep at its darkest does not end the walk either: where a shadow runs along a square's
    // edge, the mixed pixels read as lit on the black side (their reference is mostly
    // white), and at a corner of the squares the strength dips below half for a few pixels
    // in the middle of the line (synthetic 512^2, seed 3, light 013: a tip 17.6 sigma short).
    let mut last_dark = 0usize;
    let mut last_deep = 0usize;
    for (i, x) in profile.iter().enumerate() {
        if x.strength >= level {
            last_dark = i;
            last_deep = i;
        } else if x.peak >= DEEP_PEAK {
            last_deep = i;
        } else if i > last_deep + 3 {
            break;
        }
    }
    if last_dark + 1 >= profile.len() {
        return (profile[last_dark].s, false);
    }
    let (a, b) = (&profile[last_dark], &profile[last_dark + 1]);
    let t = if (a.strength - b.strength).abs() > 1e-12 {
        ((a.strength - level) / (a.strength - b.strength)).clamp(0.0, 1.0)
    } else {
        0.5
    };
    let gap = b.s - a.s > 2.5 * ds;
    (a.s + t * (b.s - a.s), !gap)
}

/// Darkest point of a cross-section at which the line is taken as going on (see
/// [`shadow_end`]); the end of a tip's shadow falls from about 0.9 to below 0.3 within
/// a pixel or two.
const DEEP_PEAK: f64 = 0.6;

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(
        s: f64,
        peak: f64,
        width: f64,
        centroid: Option<f64>,
        one_edge: Option<(f64, f64)>,
    ) -> ProfileSample {
        ProfileSample { s, strength: peak * width, centroid, peak, one_edge }
    }

    #[test]
    fn a_cross_section_with_one_edge_hidden_is_centred_from_the_other() {
        // A 2.4 mm band centred 0.1 mm right of the line, 0.9 deep; behind the pin its left
        // edge is hidden and the seen part's strength is short.
        let (w, c) = (0.0024, 0.0001);
        let mut profile: Vec<ProfileSample> =
            (0..5).map(|i| sample(0.005 + 0.001 * i as f64, 0.9, w, Some(c), None)).collect();
        profile.push(sample(0.010, 0.9, 0.001, None, Some((c + 0.5 * w, 1.0))));
        profile.push(sample(0.011, 0.88, 0.001, None, Some((c - 0.5 * w, -1.0))));
        // Only the edge's shoulder seen: left out.
        profile.push(sample(0.012, 0.4, 0.001, None, Some((c + 0.5 * w, 1.0))));
        locate_one_edged(&mut profile);
        assert_eq!(profile.len(), 7);
        for x in &profile[5..] {
            assert!((x.centroid.unwrap() - c).abs() < 1e-12, "{:?}", x.centroid);
            assert!((x.strength - x.peak * w).abs() < 1e-12);
        }
        // Without cross-sections of both edges, the nominal diameter.
        let mut profile = vec![sample(0.010, 0.9, 0.001, None, Some((0.0015, 1.0)))];
        locate_one_edged(&mut profile);
        assert!((profile[0].centroid.unwrap() - (0.0015 - 0.5 * NOMINAL_PIN_DIAMETER_M)).abs() < 1e-12);
    }
}
