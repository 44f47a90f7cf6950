//! Object masks of grouped photos (`[lights] groups`) decoded again from the surface being
//! fitted. The masks stage splits a grouped photo into one mask per light with a free-normal
//! Lambertian fit per pixel, which on the object is often wrong (docs/recon.md, light
//! groups). Once the shading term runs, the current surface gives each object pixel its
//! normal, taken from the grid as the shading term takes it (`ReconConfig::shading_normal`),
//! so each light's unshadowed irradiance `u_j = E_j max(0, n . l_j) / d_j^2` is
//! known and only the albedo `rho` is left: photo `k`, lit by the lights `S_k`, shows
//! `I_k = rho (sum_{j in T_k} u_j + s sum_{j in S_k \ T_k} u_j)` for the subset `T_k` of its
//! lights that reach the point, the shadowed ones giving the share `s` ([`SHADOWED_SHARE`])
//! that comes back from around the point.
//! Starting from the second largest ratio of a photo to its all-lit level (a shadow only
//! darkens), every `T_k` is decoded as the nearest level and `rho` refitted by least squares
//! on the photos with something lit, for three rounds of decoding.
//! A light is then lit or shadowed as `T_k` says; where the nearest levels with it lit and
//! with it dark lie within [`AMBIGUOUS_LEVEL`] of the photo's all-lit level, the label is
//! kept as the masks stage gave it, at confidence at most [`UNSURE`].
//!
//! The shading images and masks are those of the level's view, the decode is redone at every
//! re-hit of the surface, and it depends only on the grid, so a resumed run decodes as an
//! uninterrupted one.

use rayon::prelude::*;

use super::hits::Hit;
use super::shading::{self, NormalKind, ShadingImages, MIN_COS};
use super::{ReconInput, SdfGrid};
use crate::masks::UNSURE;
use crate::rig::Light;

/// Levels closer than this (relative to the photo's all-lit level) do not decide a light:
/// the masks stage's own threshold.
const AMBIGUOUS_LEVEL: f64 = crate::masks::groups::AMBIGUOUS_LEVEL as f64;
/// One light's decoded state at a pixel: (light, mask, confidence).
type Label = (usize, f32, f32);

/// Rounds of decoding the subsets (with an albedo refit between them).
const ROUNDS: usize = 3;

/// What a light that does not reach the point is taken still to give it, as a share of its
/// unshadowed irradiance: a shadowed point is not black but lit by what the lit board and the
/// object around it send back (on rig-chair a shadowed point shows a median 46 % of its lit
/// level). A photo's level for the lit subset `T` of its lights `S` is then
/// `rho (sum_{T} u_j + SHADOWED_SHARE sum_{S \ T} u_j)`. Chosen on the three grouped captures
/// of docs/recon.md ("light groups") over 0, 0.15, 0.3 and 0.45, three seeds each.
const SHADOWED_SHARE: f64 = 0.3;

/// The masks and confidences of `base` with the object pixels of `hit_list` decoded from the
/// surface `g`, its normals taken as `normal` says; `None` without grouped photos, or when
/// the masks were given rather than thresholded from the photos. Only `masks` and
/// `confidence` of the result are meant to be read (it holds no photos and no silhouette).
pub(crate) fn redecode(
    g: &SdfGrid,
    base: &ReconInput,
    images: &ShadingImages,
    hit_list: &[Hit],
    lights_world: &[Light],
    normal: NormalKind,
) -> Option<ReconInput> {
    let groups = images.groups.as_ref().filter(|_| images.masks_from_photos)?;
    let updates: Vec<(usize, Vec<Label>)> = shading::object_normals(g, hit_list, normal)
        .filter_map(|(p, x, n)| {
            let u: Vec<f64> = lights_world
                .iter()
                .enumerate()
                .map(|(j, l)| {
                    let (dir, dist) = l.toward(&x);
                    let cos = n.dot(&dir);
                    let e = images.light_scale.get(j).copied().unwrap_or(1.0) as f64;
                    let falloff = if dist.is_finite() { e / (dist * dist) } else { e };
                    if cos >= MIN_COS as f64 {
                        falloff * cos
                    } else {
                        0.0
                    }
                })
                .collect();
            let labels = decode_pixel(groups, &u, |k| {
                let (i, w) = (images.intensity[k][p], images.weight[k][p]);
                (w > 0.0 && i.is_finite()).then_some(i as f64)
            })?;
            Some((p, labels))
        })
        .collect();
    let mut masks = base.masks.clone();
    let mut confidence = base.confidence_or_sure();
    for (p, labels) in updates {
        for (j, m, c) in labels {
            if c >= 1.0 {
                masks[j][p] = m;
                confidence[j][p] = 1.0;
            } else {
                confidence[j][p] = confidence[j][p].min(c);
            }
        }
    }
    Some(base.with_labels(masks, confidence))
}

/// One pixel's decode: `u[j]` the unshadowed irradiance of light `j` (0 where it does not
/// face the point), `obs(k)` photo `k`'s intensity (`None`: unusable). Returns (light, mask,
/// confidence) for the lights that face the point in a usable photo: confidence 1 where the
/// decode decides, [`UNSURE`] where it cannot (the mask then stays as it was). `None` when
/// fewer than two photos have something lit.
fn decode_pixel(groups: &[Vec<usize>], u: &[f64], obs: impl Fn(usize) -> Option<f64>) -> Option<Vec<Label>> {
    let k_max = crate::capture::config::MAX_GROUP_LIGHTS;
    // Per photo: its intensity, its facing lights (at most k_max), and its level for each
    // subset `t` of them lit (bit `m` of `t`: light `f[m]`): the direct irradiance of `t`
    // plus the share the shadowed ones give. Every facing light has `u > 0`, so `t` is
    // directly lit exactly when it is not empty.
    let photos: Vec<(f64, Vec<usize>, Vec<f64>)> = groups
        .iter()
        .enumerate()
        .filter_map(|(k, grp)| {
            let i = obs(k)?;
            let facing: Vec<usize> =
                grp.iter().copied().filter(|&j| u.get(j).is_some_and(|&v| v > 0.0)).take(k_max).collect();
            if facing.is_empty() {
                return None;
            }
            let direct = |t: u32| -> f64 {
                (0..facing.len()).filter(|&m| t & (1 << m) != 0).map(|m| u[facing[m]]).sum()
            };
            let all = direct((1u32 << facing.len()) - 1);
            let levels = (0..1u32 << facing.len())
                .map(|t| {
                    let lit = direct(t);
                    lit + SHADOWED_SHARE * (all - lit)
                })
                .collect();
            Some((i, facing, levels))
        })
        .collect();
    // A shadow only darkens, so each photo's ratio to its all-lit level is at most rho: the
    // start is the second largest ratio (the largest may be a highlight).
    let mut ratios: Vec<f64> = photos.iter().map(|(i, _, lv)| i / lv[lv.len() - 1]).collect();
    ratios.sort_by(|a, b| b.total_cmp(a));
    let mut rho = match ratios.len() {
        0 | 1 => return None,
        2 => ratios[0],
        _ => ratios[1],
    };
    let mut sets: Vec<usize> = vec![0; photos.len()];
    for round in 0..ROUNDS {
        for ((i, _, lv), t) in photos.iter().zip(sets.iter_mut()) {
            *t = (0..lv.len())
                .min_by(|&a, &b| (i - rho * lv[a]).abs().total_cmp(&(i - rho * lv[b]).abs()))
                .unwrap_or(0);
        }
        if round + 1 == ROUNDS {
            break;
        }
        let (mut num, mut den, mut lit) = (0.0f64, 0.0f64, 0usize);
        for ((i, _, lv), &t) in photos.iter().zip(&sets) {
            // A photo decoded as all dark would carry the albedo only through the share,
            // which is the least certain part of the model: it is left out of the refit.
            if t != 0 {
                let s = lv[t];
                num += i * s;
                den += s * s;
                lit += 1;
            }
        }
        if lit < 2 || den <= 0.0 {
            return None;
        }
        rho = num / den;
    }
    if !rho.is_finite() || rho <= 0.0 {
        return None;
    }
    // (light, mask, decided) of every photo that holds the light.
    let mut votes: Vec<(usize, f32, bool)> = Vec::new();
    for ((i, f, lv), &t) in photos.iter().zip(&sets) {
        let all = rho * lv[lv.len() - 1];
        for (m, &j) in f.iter().enumerate() {
            // The nearest level with light j lit, and with it dark.
            let nearest = |on: bool| {
                (0..lv.len())
                    .filter(|&s| (s & (1 << m) != 0) == on)
                    .map(|s| rho * lv[s])
                    .min_by(|a, b| (i - a).abs().total_cmp(&(i - b).abs()))
                    .unwrap_or(0.0)
            };
            let sure = (nearest(true) - nearest(false)).abs() >= AMBIGUOUS_LEVEL * all;
            let lit = if t & (1 << m) != 0 { 1.0 } else { 0.0 };
            votes.push((j, lit, sure));
        }
    }
    // A light in several photos is decided only where every photo that decides it agrees.
    let mut out: Vec<Label> = Vec::new();
    for &(j, lit, _) in &votes {
        if out.iter().any(|l| l.0 == j) {
            continue;
        }
        let mut decided = votes.iter().filter(|v| v.0 == j && v.2).map(|v| v.1);
        out.push(match decided.next() {
            Some(first) if decided.all(|v| v == first) => (j, first, 1.0),
            _ => (j, lit, UNSURE),
        });
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use nalgebra::Vector3;

    use super::*;

    /// What a photo shows at albedo `rho` with `lit` the irradiance of its lit lights and
    /// `shadowed` that of its shadowed ones, as the decode models it.
    fn seen(rho: f64, lit: f64, shadowed: f64) -> f64 {
        rho * (lit + SHADOWED_SHARE * shadowed)
    }

    /// Photos of two lights and of one: the albedo and every light's state come back from
    /// intensities rendered with some lights shadowed.
    #[test]
    fn decodes_shadowed_lights_of_each_photo() {
        let groups = vec![vec![0, 1], vec![2, 3], vec![4], vec![5, 6]];
        let u = [0.5, 0.2, 0.4, 0.15, 0.3, 0.25, 0.15];
        let rho = 0.8;
        // Lights 1 and 2 shadowed.
        let obs = [seen(rho, 0.5, 0.2), seen(rho, 0.15, 0.4), rho * 0.3, rho * 0.4];
        let got = decode_pixel(&groups, &u, |k| Some(obs[k])).unwrap();
        let state: Vec<(usize, f32)> = got.iter().filter(|l| l.2 >= 1.0).map(|l| (l.0, l.1)).collect();
        assert_eq!(state, vec![(0, 1.0), (1, 0.0), (2, 0.0), (3, 1.0), (4, 1.0), (5, 1.0), (6, 1.0)]);
        // A weaker lit light beside a shadowed one: the share narrows its lit and dark levels
        // to 0.7 x 0.1 = 0.07 apart, under 15 % of the photo's all-lit 0.5, so it stays unsure.
        let u_weak = [0.5, 0.2, 0.4, 0.1, 0.3, 0.25, 0.15];
        let obs = [seen(rho, 0.5, 0.2), seen(rho, 0.1, 0.4), rho * 0.3, rho * 0.4];
        let got = decode_pixel(&groups, &u_weak, |k| Some(obs[k])).unwrap();
        assert!(got.iter().any(|l| l.0 == 3 && l.2 < 1.0), "{got:?}");
    }

    /// A light in two photos: decided where both decide it alike, unsure where they differ.
    #[test]
    fn a_light_in_two_photos_needs_both_to_agree() {
        let groups = vec![vec![0, 1], vec![1, 2], vec![3], vec![4]];
        let u = [0.5, 0.2, 0.4, 0.3, 0.35];
        let rho = 1.0;
        let label = |obs: [f64; 4], j: usize| {
            let got = decode_pixel(&groups, &u, |k| Some(obs[k])).unwrap();
            let l = got.iter().find(|l| l.0 == j).copied().unwrap();
            assert_eq!(got.iter().filter(|l| l.0 == j).count(), 1);
            l
        };
        // Light 1 lit in both photos.
        assert_eq!(label([rho * 0.7, rho * 0.6, rho * 0.3, rho * 0.35], 1), (1, 1.0, 1.0));
        // Photo 0 says light 1 is lit (0.7), photo 1 that it is dark (light 2 alone).
        assert!(label([rho * 0.7, seen(rho, 0.4, 0.2), rho * 0.3, rho * 0.35], 1).2 < 1.0);
    }

    /// Two equally bright lights, one of them lit: either could be, so neither is decided.
    #[test]
    fn equal_lights_half_lit_stay_unsure() {
        let groups = vec![vec![0, 1], vec![2], vec![3]];
        let u = [0.3, 0.3, 0.5, 0.4];
        let obs = [seen(1.0, 0.3, 0.3), 0.5, 0.4];
        let got = decode_pixel(&groups, &u, |k| Some(obs[k])).unwrap();
        assert!(got.iter().filter(|l| l.0 < 2).all(|l| l.2 < 1.0), "{got:?}");
        assert!(got.iter().filter(|l| l.0 >= 2).all(|l| l.2 >= 1.0 && l.1 == 1.0), "{got:?}");
    }

    /// Lights that do not face the point are left to the masks stage; too few lit photos
    /// decide nothing.
    #[test]
    fn facing_away_and_unlit_pixels() {
        let groups = vec![vec![0, 1], vec![2], vec![3]];
        let u = [0.3, 0.0, 0.5, 0.4];
        let got = decode_pixel(&groups, &u, |k| Some([0.3, 0.5, 0.4][k])).unwrap();
        assert!(got.iter().all(|l| l.0 != 1));
        assert!(decode_pixel(&groups, &u, |k| Some([0.3, 0.0, 0.0][k]).filter(|_| k == 0)).is_none());
    }

    /// On a plane seen from above, with light 1 shadowed (about half as bright there as light
    /// 0, so the two are told apart): the object pixel's masks are decoded from the plane's
    /// normal, and only for masks thresholded from grouped photos.
    #[test]
    fn redecodes_only_thresholded_grouped_masks() {
        use crate::capture::config::Encoding;
        use crate::geom::{CameraModel, Pose};
        use crate::rig::{Ground, Rig};
        let g = SdfGrid::from_fn([-1.0, -1.0, -1.0], 0.125, [16, 16, 16], 4.0, "board", |p| p[2] as f32);
        let lights = vec![
            Light::Point { position: [0.5, 0.2, 2.0] },
            Light::Point { position: [-1.5, 0.8, 1.0] },
            Light::Point { position: [0.3, -1.2, 1.8] },
            Light::Point { position: [-0.6, -0.7, 2.2] },
        ];
        let x = [0.013, -0.021, 0.0];
        let u: Vec<f32> = lights
            .iter()
            .map(|l| {
                let (d, r) = l.toward(&Vector3::from(x));
                (d.z / (r * r)) as f32
            })
            .collect();
        let rig = Rig {
            camera: CameraModel::pinhole(2, 1, 2.0, 2.0, 0.5, 0.0),
            cam_from_world: Pose::identity(),
            lights: lights.clone(),
            has_board: false,
            ground: Ground::None,
            bound: None,
        };
        let base = ReconInput {
            rig,
            width: 2,
            height: 1,
            masks: vec![vec![0.5; 2]; 4],
            confidence: None,
            silhouette: None,
            shading: None,
        };
        // Photos [0, 1], [2], [3] at albedo 0.6, light 1 shadowed.
        let photo = |v: f32| vec![0.6 * v, 0.0];
        let shadowed = SHADOWED_SHARE as f32 * u[1];
        let images = ShadingImages {
            intensity: vec![photo(u[0] + shadowed), photo(u[2]), photo(u[3])],
            weight: vec![vec![1.0; 2]; 3],
            light_scale: vec![1.0; 4],
            noise: 0.0,
            encoding: Encoding::Linear,
            groups: Some(vec![vec![0, 1], vec![2], vec![3]]),
            masks_from_photos: true,
        };
        let hits = [Hit { pixel: 0, x, on_object: true, edge: None }];
        let got = redecode(&g, &base, &images, &hits, &lights, NormalKind::default())
            .expect("grouped, thresholded");
        let conf = got.confidence.as_ref().unwrap();
        assert_eq!([0, 1, 2, 3].map(|j| got.masks[j][0]), [1.0, 0.0, 1.0, 1.0]);
        assert_eq!([0, 1, 2, 3].map(|j| conf[j][0]), [1.0; 4]);
        // The other pixel had no hit: as given.
        assert_eq!([0, 1, 2, 3].map(|j| (got.masks[j][1], conf[j][1])), [(0.5, 1.0); 4]);
        let given = ShadingImages { masks_from_photos: false, ..images.clone() };
        assert!(redecode(&g, &base, &given, &hits, &lights, NormalKind::default()).is_none());
        let single = ShadingImages { groups: None, ..images };
        assert!(redecode(&g, &base, &single, &hits, &lights, NormalKind::default()).is_none());
    }
}
