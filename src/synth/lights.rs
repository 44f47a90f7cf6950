//! The light ring: where each `lights/` lamp stands (rig-chair's elevations, distances and
//! azimuths, jittered by seed) and how many pin shadows each leaves usable for `lightcal/`.

use super::*;

/// A placed light, before it becomes a [`LightSource`].
#[derive(Clone, Debug)]
pub(super) struct PlacedLight {
    pub(super) pos: V3,
    pub(super) distance: f64,
    pub(super) elevation_deg: f64,
    pub(super) azimuth_deg: f64,
    pub(super) rotated_deg: f64,
    pub(super) usable_pins: usize,
}

impl PlacedLight {
    pub(super) fn source(&self, o: &SynthOptions, centre: &V3) -> LightSource {
        if o.directional {
            LightSource::Directional {
                dir: (self.pos - centre).normalize(),
                irradiance: LIGHT_INTENSITY / (self.distance * self.distance),
                angular_radius: (o.light_radius / self.distance).atan(),
            }
        } else {
            LightSource::Point { pos: self.pos, intensity: LIGHT_INTENSITY, radius: o.light_radius }
        }
    }
}

/// A step coprime with `n` near 7/16 of it, so consecutive lights jump across the elevation
/// range (rig-chair's order for 16 lights: 0, 7, 14, 5, ...).
fn elevation_step(n: usize) -> usize {
    let gcd = |mut a: usize, mut b: usize| {
        while b != 0 {
            (a, b) = (b, a % b);
        }
        a
    };
    let base = (n as f64 * 7.0 / 16.0).round() as usize;
    (0..n).flat_map(|k| [base + k, base.saturating_sub(k)]).find(|&p| p > 0 && gcd(p, n) == 1).unwrap_or(1)
}

/// The light ring around the object centre (board frame); a light whose pin tip shadows
/// mostly miss the paper is turned in azimuth until at least two land on it.
pub(super) fn place_lights(
    o: &SynthOptions,
    centre: &V3,
    board: &BoardLayout,
    view: &View,
    pins: &[PinTruth],
) -> Vec<PlacedLight> {
    let n = o.lights;
    let step = elevation_step(n);
    (0..n)
        .map(|i| {
            let mut rng = render::Rng::new(o.seed, STREAM_LIGHT_JITTER, i as u64);
            let frac = if n > 1 { ((i * step) % n) as f64 / (n - 1) as f64 } else { 0.5 };
            let [e0, e1] = o.light_elevation_deg;
            let [d0, d1] = o.light_distance_m;
            let el = e0 + (e1 - e0) * frac;
            let az0 = LIGHT_AZIMUTH_OFFSET_DEG
                + 360.0 * i as f64 / n as f64
                + LIGHT_AZIMUTH_JITTER_DEG * (2.0 * rng.uniform() - 1.0);
            let dist =
                (d0 + (d1 - d0) * frac + LIGHT_DISTANCE_JITTER_M * (2.0 * rng.uniform() - 1.0)).clamp(d0, d1);
            let at = |rot: f64| {
                let pos = centre + spherical(el, az0 + rot) * dist;
                let l = PlacedLight {
                    pos,
                    distance: dist,
                    elevation_deg: el,
                    azimuth_deg: wrap_deg(az0 + rot),
                    rotated_deg: rot,
                    usable_pins: 0,
                };
                let usable = usable_pin_shadows(&l.source(o, centre), board, view, pins);
                PlacedLight { usable_pins: usable, ..l }
            };
            let need = MIN_USABLE_PIN_SHADOWS.min(pins.len());
            [0.0, -10.0, 10.0, -20.0, 20.0, -30.0, 30.0, -40.0, 40.0]
                .iter()
                .map(|&r| at(r))
                .find(|l| l.usable_pins >= need)
                .unwrap_or_else(|| at(0.0))
        })
        .collect()
}

fn wrap_deg(a: f64) -> f64 {
    (a + 180.0).rem_euclid(360.0) - 180.0
}

/// Pins whose tip shadow falls on the paper and inside the image.
fn usable_pin_shadows(light: &LightSource, board: &BoardLayout, view: &View, pins: &[PinTruth]) -> usize {
    let [x0, x1, y0, y1] = board.paper_rect();
    pins.iter()
        .filter(|p| {
            let tip = V3::new(p.at[0], p.at[1], p.height);
            let (l, _) = light.toward(&tip);
            if l.z <= 0.0 {
                return false;
            }
            let s = tip - l * (tip.z / l.z);
            let on_paper = s.x > x0 && s.x < x1 && s.y > y0 && s.y < y1;
            on_paper && projects_inside(view, &s, 2.0)
        })
        .count()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn elevation_order_matches_rig_chair_for_16() {
        assert_eq!(elevation_step(16), 7);
        for n in 1..40 {
            let s = elevation_step(n);
            let mut seen: Vec<usize> = (0..n).map(|i| (i * s) % n).collect();
            seen.sort();
            assert_eq!(seen, (0..n).collect::<Vec<_>>(), "n = {n}");
        }
    }
}
