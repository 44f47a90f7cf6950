//! Object labels at grazing light made unsure, from the surface being fitted (one light per
//! photo, masks thresholded from the photos, a known ground). The masks stage labels an object
//! pixel with a normal it fits to that pixel's photos, and marks a light unsure where that
//! normal meets it under [`COS_FLOOR`]: there the lit surface is dark and a shadow is hard to
//! tell from it. Where the fitted normal is wrong, near-terminator pixels come out as sure
//! shadows (on the knots, most of the lit-as-shadow labels on the object; docs/recon.md,
//! "Grazing light on the surface"). Once the shading term runs, the surface's own normal (taken
//! as the shading term takes it) gives the same test a second opinion: a light within
//! [`COS_FLOOR`] of tangent at the pixel's visible point, on either side (that normal is itself
//! some degrees off), caps that label's confidence at [`UNSURE`]. Labels are never flipped, and
//! confidence only goes down; it is redone at every re-hit of the surface and depends only on
//! the grid.

use rayon::prelude::*;

use super::hits::{world_ground, Hit};
use super::shading::{self, NormalKind, ShadingImages};
use super::{ReconInput, SdfGrid};
use crate::masks::expected::COS_FLOOR;
use crate::masks::UNSURE;
use crate::rig::Light;

/// The masks and confidences of `base` with the object labels of `hit_list` whose light
/// meets the surface `g` at `|cos| <` [`COS_FLOOR`] capped at [`UNSURE`] confidence; `None`
/// with grouped photos (see [`super::groups`]), without a known ground (the masks there come
/// from an intensity split with no normal test), or when the masks were given rather than
/// thresholded from the photos. Only `masks` and `confidence` of the result are meant to be
/// read.
pub(crate) fn unsure_at_grazing(
    g: &SdfGrid,
    base: &ReconInput,
    images: &ShadingImages,
    hit_list: &[Hit],
    lights_world: &[Light],
    normal: NormalKind,
) -> Option<ReconInput> {
    if images.groups.is_some() || !images.masks_from_photos || !world_ground(&base.rig) {
        return None;
    }
    let updates: Vec<(usize, Vec<usize>)> = shading::object_normals(g, hit_list, normal)
        .filter_map(|(p, x, n)| {
            let grazing: Vec<usize> = lights_world
                .iter()
                .enumerate()
                .filter(|(_, l)| {
                    let cos = n.dot(&l.toward(&x).0);
                    cos.abs() < COS_FLOOR
                })
                .map(|(j, _)| j)
                .collect();
            (!grazing.is_empty()).then_some((p, grazing))
        })
        .collect();
    let mut confidence = base.confidence_or_sure();
    for (p, lights) in updates {
        for j in lights {
            confidence[j][p] = confidence[j][p].min(UNSURE);
        }
    }
    Some(base.with_labels(base.masks.clone(), confidence))
}

#[cfg(test)]
mod tests {
    use nalgebra::Vector3;

    use super::*;
    use crate::capture::config::Encoding;
    use crate::geom::{CameraModel, Pose};
    use crate::rig::{Ground, Rig};

    /// On the plane z = 0 (normal +z): lights at cosines 0.97, 0.10, -0.10 and -0.90 from the
    /// visible point. The two within 0.25 of tangent become unsure; the others, the pixel
    /// without a hit and every label keep what they had.
    #[test]
    fn grazing_lights_on_the_surface_are_unsure() {
        let g = SdfGrid::from_fn([-1.0, -1.0, -1.0], 0.125, [16, 16, 16], 4.0, "board", |p| p[2] as f32);
        let x = [0.013, -0.021, 0.0];
        let at = |dir: [f64; 3]| Light::Point { position: [x[0] + dir[0], x[1] + dir[1], x[2] + dir[2]] };
        let lights = vec![
            at([0.25, 0.0, 0.97]),
            at([0.995, 0.0, 0.10]),
            at([0.0, 0.995, -0.10]),
            at([0.44, 0.0, -0.9]),
        ];
        let cos: Vec<f64> = lights.iter().map(|l| l.toward(&Vector3::from(x)).0.z).collect();
        assert!((cos[1] - 0.10).abs() < 0.01 && (cos[2] + 0.10).abs() < 0.01, "{cos:?}");
        let rig = Rig {
            camera: CameraModel::pinhole(2, 1, 2.0, 2.0, 0.5, 0.0),
            cam_from_world: Pose::identity(),
            lights: lights.clone(),
            has_board: true,
            ground: Ground::Plane { n_cam: [0.0, 0.0, -1.0], d: 2.0 },
            bound: None,
        };
        let base = ReconInput {
            rig,
            width: 2,
            height: 1,
            masks: vec![vec![1.0, 0.0], vec![0.0, 1.0], vec![0.0, 0.0], vec![0.0, 1.0]],
            confidence: Some(vec![vec![0.9; 2], vec![0.8; 2], vec![0.2; 2], vec![1.0; 2]]),
            silhouette: None,
            shading: None,
        };
        let images = ShadingImages {
            intensity: vec![vec![0.5; 2]; 4],
            weight: vec![vec![1.0; 2]; 4],
            light_scale: vec![1.0; 4],
            noise: 0.0,
            encoding: Encoding::Linear,
            groups: None,
            masks_from_photos: true,
        };
        let hits = [Hit { pixel: 0, x, on_object: true, edge: None }];
        let got = unsure_at_grazing(&g, &base, &images, &hits, &lights, NormalKind::default())
            .expect("thresholded");
        assert_eq!(got.masks, base.masks);
        let conf = got.confidence.as_ref().unwrap();
        // Light 2 was already under UNSURE: it stays at its own value.
        assert_eq!([0, 1, 2, 3].map(|j| conf[j][0]), [0.9, UNSURE, 0.2, 1.0]);
        assert_eq!([0, 1, 2, 3].map(|j| conf[j][1]), [0.9, 0.8, 0.2, 1.0]);
        // A ground hit is not the object's: unchanged.
        let ground = [Hit { on_object: false, ..hits[0] }];
        let got = unsure_at_grazing(&g, &base, &images, &ground, &lights, NormalKind::default()).unwrap();
        assert_eq!(got.confidence, base.confidence);
        let mut no_ground = base.clone();
        no_ground.rig.ground = Ground::None;
        assert!(unsure_at_grazing(&g, &no_ground, &images, &hits, &lights, NormalKind::default()).is_none());
        let given = ShadingImages { masks_from_photos: false, ..images.clone() };
        assert!(unsure_at_grazing(&g, &base, &given, &hits, &lights, NormalKind::default()).is_none());
        let grouped = ShadingImages { groups: Some(vec![vec![0, 1], vec![2, 3]]), ..images };
        assert!(unsure_at_grazing(&g, &base, &grouped, &hits, &lights, NormalKind::default()).is_none());
    }
}
