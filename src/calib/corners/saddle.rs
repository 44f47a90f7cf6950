//! Corner candidates (steps 1 and 2 of [`super`]): local maxima of the saddle response
//! `max(0, -det H)` that pass the ring test, with their edge directions and polarity.

use super::*;

/// One saddle that passed the ring test.
#[derive(Clone, Debug)]
pub(super) struct Candidate {
    pub(super) pos: Vector2<f64>,
    pub(super) strength: f32,
    /// The two edge directions, angles in [0, pi).
    pub(super) edges: [f64; 2],
    /// Axis of the bright sectors, angle in [0, pi).
    pub(super) bright_axis: f64,
}

/// Samples on the ring of the ring test.
pub(super) const RING_SAMPLES: usize = 32;
/// Local-maximum radius of the saddle response, in units of `sigma`.
pub(super) const NMS_RADIUS_SIGMAS: f64 = 2.0;
/// Candidates weaker than this fraction of the strongest response are not tested.
pub(super) const RESPONSE_FLOOR: f32 = 0.005;
/// Largest asymmetry `mean |I(theta) - I(theta + pi)|` allowed, as a fraction of the ring's
/// contrast; chessboard corners measure below 0.1, T- and L-junctions above 0.4.
pub(super) const MAX_ASYMMETRY: f32 = 0.3;

pub(super) fn angle_mod_pi(a: f64) -> f64 {
    a.rem_euclid(std::f64::consts::PI)
}

/// Difference of two undirected angles, in [0, pi/2].
pub(super) fn axis_diff(a: f64, b: f64) -> f64 {
    let d = angle_mod_pi(a - b);
    d.min(std::f64::consts::PI - d)
}

pub(super) fn ring_test(img: &Plane, x: f64, y: f64, radius: f64) -> Option<([f64; 2], f64, f32)> {
    let n = RING_SAMPLES;
    let step = 2.0 * std::f64::consts::PI / n as f64;
    let mut v = [0f32; RING_SAMPLES];
    for (k, vk) in v.iter_mut().enumerate() {
        let t = k as f64 * step;
        *vk = img.sample(x + radius * t.cos(), y + radius * t.sin());
    }
    let (mut lo, mut hi) = (f32::MAX, f32::MIN);
    for &s in &v {
        lo = lo.min(s);
        hi = hi.max(s);
    }
    let contrast = hi - lo;
    if contrast <= 1e-4 {
        return None;
    }
    let asym: f32 = (0..n / 2).map(|k| (v[k] - v[k + n / 2]).abs()).sum::<f32>() / (n / 2) as f32;
    if asym > MAX_ASYMMETRY * contrast {
        return None;
    }
    let mid = 0.5 * (lo + hi);
    let mut crossings = Vec::with_capacity(4);
    for k in 0..n {
        let (a, b) = (v[k], v[(k + 1) % n]);
        if (a > mid) != (b > mid) {
            let f = ((mid - a) / (b - a)) as f64;
            crossings.push((k as f64 + f) * step);
        }
    }
    if crossings.len() != 4 {
        return None;
    }
    // Opposite crossings belong to the same edge line: average their undirected angles.
    let mut edges = [0.0; 2];
    for e in 0..2 {
        let a = angle_mod_pi(crossings[e]);
        let b = angle_mod_pi(crossings[e + 2]);
        if axis_diff(a, b) > EDGE_TOL_RAD {
            return None;
        }
        let mut d = b - a;
        if d > std::f64::consts::FRAC_PI_2 {
            d -= std::f64::consts::PI;
        } else if d < -std::f64::consts::FRAC_PI_2 {
            d += std::f64::consts::PI;
        }
        edges[e] = angle_mod_pi(a + 0.5 * d);
    }
    if axis_diff(edges[0], edges[1]) < 0.3 {
        return None;
    }
    // Bright axis: the bisector of the sector between crossings 0 and 1 if it is bright.
    let bis = 0.5 * (crossings[0] + crossings[1]);
    let k = ((bis / step).round() as usize) % n;
    let bright = v[k] > mid;
    let axis = if bright { bis } else { bis + std::f64::consts::FRAC_PI_2 };
    Some((edges, angle_mod_pi(axis), contrast))
}

pub(super) fn find_candidates(grey: &Plane, light: &Plane, sigma: f64) -> Vec<Candidate> {
    let b = gaussian_blur(grey, sigma);
    let (w, h) = (b.w, b.h);
    let mut s = vec![0f32; w * h];
    let mut smax = 0f32;
    for y in 1..h.saturating_sub(1) {
        for x in 1..w - 1 {
            let c = b.at(x, y);
            let ixx = b.at(x + 1, y) - 2.0 * c + b.at(x - 1, y);
            let iyy = b.at(x, y + 1) - 2.0 * c + b.at(x, y - 1);
            let ixy =
                0.25 * (b.at(x + 1, y + 1) - b.at(x + 1, y - 1) - b.at(x - 1, y + 1) + b.at(x - 1, y - 1));
            let r = ixy * ixy - ixx * iyy;
            if r > 0.0 {
                s[y * w + x] = r;
                smax = smax.max(r);
            }
        }
    }
    let floor = smax * RESPONSE_FLOOR;
    let nr = (NMS_RADIUS_SIGMAS * sigma).ceil().max(2.0) as usize;
    let ring_r = (3.0 * sigma).max(3.0);
    let margin = (ring_r.ceil() as usize + 1).max(nr);
    let mut out = Vec::new();
    for y in margin..h.saturating_sub(margin) {
        for x in margin..w.saturating_sub(margin) {
            let v = s[y * w + x];
            if v <= floor {
                continue;
            }
            // Cheap 3 x 3 test first: most pixels above the floor fail it.
            if s[y * w + x - 1] > v
                || s[y * w + x + 1] > v
                || s[(y - 1) * w + x] > v
                || s[(y + 1) * w + x] > v
            {
                continue;
            }
            let mut is_max = true;
            'nms: for yy in y - nr..=y + nr {
                for xx in x - nr..=x + nr {
                    let o = s[yy * w + xx];
                    // Ties broken by index so a plateau keeps exactly one maximum.
                    if o > v || (o == v && (yy * w + xx) < (y * w + x)) {
                        is_max = false;
                        break 'nms;
                    }
                }
            }
            if !is_max {
                continue;
            }
            // Sub-pixel peak of the response by a parabola in each axis.
            let px = {
                let (l, r) = (s[y * w + x - 1], s[y * w + x + 1]);
                let d = l - 2.0 * v + r;
                if d < 0.0 {
                    (0.5 * (l - r) / d) as f64
                } else {
                    0.0
                }
            };
            let py = {
                let (u, dn) = (s[(y - 1) * w + x], s[(y + 1) * w + x]);
                let d = u - 2.0 * v + dn;
                if d < 0.0 {
                    (0.5 * (u - dn) / d) as f64
                } else {
                    0.0
                }
            };
            let (fx, fy) = (x as f64 + px.clamp(-0.5, 0.5), y as f64 + py.clamp(-0.5, 0.5));
            if let Some((edges, bright_axis, _)) = ring_test(light, fx, fy, ring_r) {
                out.push(Candidate { pos: Vector2::new(fx, fy), strength: v, edges, bright_axis });
            }
        }
    }
    out.sort_by(|a, b| b.strength.total_cmp(&a.strength));
    out
}
