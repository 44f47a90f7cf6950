//! Building a [`ReconInput`] from a capture folder.
//!
//! The rig comes from `gt/truth.json` ([`rig_from_truth`]) and the masks from `masks/` or, with
//! ground truth, `gt/shadow/`: the reconstruction on its own, for tests. `umbra recon` and
//! `umbra run` build theirs from the earlier stages' outputs instead (`pipeline::reconstruct`).

use super::shading::ShadingImages;
use super::{ReconError, ReconInput};
use crate::capture::config::Encoding;
use crate::capture::{image_io, Capture, NamedImage};
use crate::rig::Rig;

/// Where the masks come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MaskSource {
    /// `masks/` of the capture.
    Given,
    /// `gt/shadow/` and the silhouette `gt/mask.png` (to evaluate the reconstruction alone).
    Truth,
}

fn load_masks(files: &[NamedImage]) -> Result<Vec<Vec<f32>>, ReconError> {
    use rayon::prelude::*;
    files
        .par_iter()
        .map(|f| {
            image_io::load_linear(&f.path, Encoding::Linear)
                .map(|img| img.to_grey().data)
                .map_err(|e| ReconError::Input(e.to_string()))
        })
        .collect()
}

/// The rig from ground truth (`gt/truth.json`), with the capture's bound
/// ([`crate::calib::build_rig`] with [`crate::calib::RigFrom::Truth`]).
pub fn rig_from_truth(cap: &Capture) -> Result<Rig, ReconError> {
    crate::calib::build_rig(cap, crate::calib::RigFrom::Truth, &crate::calib::RigOptions::default())
        .map(|c| c.rig)
        .map_err(|e| ReconError::Input(e.to_string()))
}

/// The silhouette of the object: `object_mask.png`, else where `scene` differs from
/// `ground`, else unknown. Dilated by `grow_px`, since it only has to be generous.
///
/// The difference also marks ground darkened by the object's occlusion of ambient light, so
/// this outline is fat under and around the object (on rig-chair 26.6k pixels for a 16.9k
/// pixel object): carving stays conservative but weaker there.
pub fn silhouette(cap: &Capture, grow_px: usize) -> Result<Option<Vec<bool>>, ReconError> {
    silhouette_from(cap, cap.object_mask.as_deref(), grow_px)
}

fn silhouette_from(
    cap: &Capture,
    mask: Option<&std::path::Path>,
    grow_px: usize,
) -> Result<Option<Vec<bool>>, ReconError> {
    let (w, h) = (cap.image_size.0 as usize, cap.image_size.1 as usize);
    let err = |e: crate::capture::CaptureError| ReconError::Input(e.to_string());
    let base: Vec<bool> = if let Some(p) = mask {
        let m = image_io::load_linear(p, Encoding::Linear).map_err(err)?.to_grey();
        m.data.iter().map(|&v| v > 0.5).collect()
    } else if let (Some(g), Some(s)) = (&cap.ground, &cap.scene) {
        let g = cap.load_grey(g).map_err(err)?;
        let s = cap.load_grey(s).map_err(err)?;
        // Relative change: the object replaces board texture, shadows of ambient light darken
        // around it; both belong to a generous outline. 0.15 is far above sensor noise
        // (sigma 1-3/255 in sRGB, under 2 % relative on lit white squares).
        g.data.iter().zip(&s.data).map(|(&a, &b)| (a - b).abs() > 0.15 * a.max(b).max(0.02)).collect()
    } else {
        return Ok(None);
    };
    let out = crate::raster::dilate(&base, w, h, grow_px);
    Ok(Some(out))
}

/// A reconstruction input from a capture: rig from truth, masks from `source`.
pub fn from_capture(cap: &Capture, source: MaskSource) -> Result<ReconInput, ReconError> {
    let rig = rig_from_truth(cap)?;
    let (masks, silhouette) = match source {
        MaskSource::Given if !cap.masks.is_empty() => (load_masks(&cap.masks)?, silhouette(cap, 2)?),
        MaskSource::Given => {
            return Err(ReconError::Input(format!(
                "{}: no masks/ folder (run `umbra masks` or use ground-truth masks)",
                cap.root.display()
            )))
        }
        MaskSource::Truth => {
            let t = truth_masks(cap)?;
            (t.masks, t.silhouette)
        }
    };
    Ok(ReconInput {
        rig,
        width: cap.image_size.0,
        height: cap.image_size.1,
        masks,
        confidence: None,
        silhouette,
        shading: None,
    })
}

/// The ground-truth masks and silhouette of a capture ([`truth_masks`]).
#[derive(Clone, Debug, PartialEq)]
pub struct TruthMasks {
    /// Per light (`lights/` order), per pixel: 1 lit, 0 shadow.
    pub masks: Vec<Vec<f32>>,
    /// Where the object may be seen; `None`: unknown.
    pub silhouette: Option<Vec<bool>>,
}

/// The ground-truth masks (`gt/shadow/`) and silhouette (`gt/mask.png` dilated by 1 px, else
/// [`silhouette`]), to test the reconstruction alone.
pub fn truth_masks(cap: &Capture) -> Result<TruthMasks, ReconError> {
    if cap.gt.shadows.is_empty() {
        return Err(ReconError::Input(format!("{}: no gt/shadow/ masks", cap.root.display())));
    }
    let masks = load_masks(&cap.gt.shadows)?;
    let silhouette = match cap.gt.mask.as_deref() {
        Some(m) => silhouette_from(cap, Some(m), 1)?,
        None => silhouette(cap, 2)?,
    };
    Ok(TruthMasks { masks, silhouette })
}

/// The `lights/` photos in linear light for the shading cue: decoded by the capture's
/// `encoding`, grey, with `dark` subtracted when the capture has one; a pixel where any
/// channel is at 98 % or more of the encoding's maximum gets weight 0 (saturated). The noise
/// is the robust spread of neighbouring pixels' differences in the dark frame (or, without
/// one, in the darkest tenth of the first photo). With light groups (`[lights] groups`) each
/// photo is predicted as the sum of its lights. `None` when `lights/` holds no photos.
pub fn shading_images(cap: &Capture) -> Result<Option<ShadingImages>, ReconError> {
    use rayon::prelude::*;
    if cap.lights.is_empty() {
        return Ok(None);
    }
    let err = |e: crate::capture::CaptureError| ReconError::Input(e.to_string());
    let saturated = match cap.config.encoding {
        Encoding::Srgb => image_io::srgb_to_linear(0.98),
        Encoding::Linear => 0.98,
    };
    let dark = cap.dark.as_ref().map(|p| cap.load_grey(p)).transpose().map_err(err)?;
    let (w, h) = cap.image_size;
    if let Some(d) = &dark {
        if (d.width, d.height) != (w, h) {
            return Err(ReconError::Input(format!(
                "{}: {}x{}, the capture's photos are {w}x{h}",
                cap.dark.as_ref().map_or_else(String::new, |p| p.display().to_string()),
                d.width,
                d.height
            )));
        }
    }
    let photos: Vec<(Vec<f32>, Vec<f32>)> = cap
        .lights
        .par_iter()
        .map(|f| {
            let img = cap.load_image(&f.path).map_err(err)?;
            if (img.width, img.height) != (w, h) {
                return Err(ReconError::Input(format!(
                    "{}: {}x{}, the capture's photos are {w}x{h}",
                    f.path.display(),
                    img.width,
                    img.height
                )));
            }
            let ch = img.channels as usize;
            let weight: Vec<f32> = img
                .data
                .chunks(ch)
                .map(|px| if px.iter().any(|&v| v >= saturated) { 0.0 } else { 1.0 })
                .collect();
            let mut grey = img.to_grey().data;
            if let Some(d) = &dark {
                grey.iter_mut().zip(&d.data).for_each(|(v, dv)| *v -= dv);
            }
            Ok((grey, weight))
        })
        .collect::<Result<_, _>>()?;
    let noise = match &dark {
        Some(d) => neighbour_noise(&d.data, w as usize),
        None => {
            let first = &photos[0].0;
            let mut sorted = first.clone();
            sorted.sort_by(f32::total_cmp);
            let cut = sorted[sorted.len() / 10];
            let low: Vec<f32> = first.iter().map(|&v| if v <= cut { v } else { f32::NAN }).collect();
            neighbour_noise(&low, w as usize)
        }
    };
    let (intensity, weight) = photos.into_iter().unzip();
    Ok(Some(ShadingImages {
        intensity,
        weight,
        light_scale: vec![1.0; cap.light_count()],
        groups: cap.groups.clone(),
        masks_from_photos: false,
        noise,
        encoding: cap.config.encoding,
    }))
}

/// Noise of an image from its horizontal neighbours: 1.4826 MAD / sqrt(2) of their
/// differences (NaN pixels left out), at least a quarter of an 8-bit step.
fn neighbour_noise(data: &[f32], w: usize) -> f32 {
    let mut d: Vec<f32> = data
        .chunks(w)
        .flat_map(|row| row.windows(2).map(|p| (p[1] - p[0]).abs()))
        .filter(|v| v.is_finite())
        .collect();
    let floor = 0.25 / 255.0;
    if d.is_empty() {
        return floor;
    }
    let mid = d.len() / 2;
    let (_, m, _) = d.select_nth_unstable_by(mid, f32::total_cmp);
    (1.4826 * *m / std::f32::consts::SQRT_2).max(floor)
}
