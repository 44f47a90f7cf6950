//! What the masks stage writes (`masks/<name>.png`, confidences, `silhouette.png`, the
//! overview image) and how a mask or a silhouette scores against the truth.

use rayon::prelude::*;

use super::{MaskError, ShadowObservations};
use crate::capture::{image_io, Capture, CaptureError};
use crate::raster::{dilate, near_edge};

/// Agreement of one estimated mask with the truth, away from true shadow edges.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct LightScore {
    /// Fraction of the counted pixels where estimate and truth agree.
    pub agreement: f64,
    /// Same, over the counted pixels with confidence >= 0.5.
    pub confident_agreement: f64,
    /// Fraction of the counted pixels with confidence >= 0.5.
    pub confident_fraction: f64,
    /// Pixels counted (farther than `edge_px` from a true shadow edge).
    pub pixels: usize,
}

/// Scores `mask` (1 lit) and `confidence` against `truth` (1 lit), skipping pixels within
/// `edge_px` (Chebyshev) of a true shadow edge, as `eval::metrics::shadow_agreement` does.
pub fn score_light(
    mask: &[f32],
    confidence: &[f32],
    truth: &[f32],
    w: u32,
    h: u32,
    edge_px: u32,
) -> LightScore {
    let lit_true: Vec<bool> = truth.iter().map(|&v| v >= 0.5).collect();
    let skip = near_edge(&lit_true, w, h, edge_px);
    let (mut n, mut same, mut nc, mut same_c) = (0usize, 0usize, 0usize, 0usize);
    for p in 0..lit_true.len() {
        if skip[p] {
            continue;
        }
        let ok = (mask[p] >= 0.5) == lit_true[p];
        n += 1;
        same += usize::from(ok);
        if confidence[p] >= 0.5 {
            nc += 1;
            same_c += usize::from(ok);
        }
    }
    let frac = |a: usize, b: usize| if b > 0 { a as f64 / b as f64 } else { 0.0 };
    LightScore {
        agreement: frac(same, n),
        confident_agreement: frac(same_c, nc),
        confident_fraction: frac(nc, n),
        pixels: n,
    }
}

/// Object pixels a silhouette misses and pixels it adds, against a true object mask.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct SilhouetteScore {
    /// True object pixels.
    pub object_px: usize,
    /// Pixels marked.
    pub marked_px: usize,
    /// Object pixels not marked, as a fraction of the object pixels.
    pub missed_fraction: f64,
    /// Marked pixels that are not object.
    pub extra_px: usize,
}

/// Compares a silhouette with the true object mask.
pub fn score_silhouette(est: &[bool], truth: &[bool]) -> SilhouetteScore {
    let object_px = truth.iter().filter(|&&t| t).count();
    let missed = est.iter().zip(truth).filter(|(&e, &t)| t && !e).count();
    let extra_px = est.iter().zip(truth).filter(|(&e, &t)| e && !t).count();
    SilhouetteScore {
        object_px,
        marked_px: est.iter().filter(|&&e| e).count(),
        missed_fraction: if object_px > 0 { missed as f64 / object_px as f64 } else { 0.0 },
        extra_px,
    }
}

/// Writes `out/masks/<name>.png` (255 lit, 0 shadow), `out/masks/<name>_confidence.png`,
/// `out/silhouette.png` (when known) and `out/masks_overview.png`.
pub fn write_outputs(
    cap: &Capture,
    obs: &ShadowObservations,
    out: &std::path::Path,
) -> Result<(), MaskError> {
    let dir = out.join("masks");
    let io = |path: &std::path::Path| {
        let path = path.to_path_buf();
        move |source| MaskError::Capture(CaptureError::Io { path, source })
    };
    std::fs::create_dir_all(&dir).map_err(io(&dir))?;
    let (w, h) = (obs.width, obs.height);
    let to_u8 = |v: f32| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
    cap.light_names.par_iter().enumerate().try_for_each(|(i, name)| {
        let p = dir.join(format!("{name}.png"));
        let m: Vec<u8> = obs.masks[i].iter().map(|&v| to_u8(v)).collect();
        image_io::write_png8(&p, w, h, 1, &m).map_err(io(&p))?;
        let p = dir.join(format!("{name}_confidence.png"));
        let c: Vec<u8> = obs.confidence[i].iter().map(|&v| to_u8(v)).collect();
        image_io::write_png8(&p, w, h, 1, &c).map_err(io(&p))
    })?;
    if let Some(s) = &obs.silhouette {
        let p = out.join("silhouette.png");
        let m: Vec<u8> = s.iter().map(|&v| if v { 255 } else { 0 }).collect();
        image_io::write_png8(&p, w, h, 1, &m).map_err(io(&p))?;
    }
    let p = out.join("masks_overview.png");
    let (ow, oh, rgb) = overview(cap, obs)?;
    image_io::write_png8(&p, ow, oh, 3, &rgb).map_err(io(&p))
}

/// All masks in a grid over their images: lit pixels as the photo, shadow tinted blue, unsure
/// pixels (confidence < 0.5) yellow, the silhouette outline red.
pub fn overview(cap: &Capture, obs: &ShadowObservations) -> Result<(u32, u32, Vec<u8>), MaskError> {
    const MAX_TILE: usize = 320;
    const GAP: usize = 4;
    let (w, h) = (obs.width as usize, obs.height as usize);
    let n = obs.masks.len();
    let step = w.max(h).div_ceil(MAX_TILE).max(1);
    let (tw, th) = (w.div_ceil(step), h.div_ceil(step));
    let cols = (n as f64).sqrt().ceil().max(1.0) as usize;
    let rows = n.div_ceil(cols).max(1);
    let (ow, oh) = (cols * (tw + GAP) + GAP, rows * (th + GAP) + GAP);
    let mut rgb = vec![40u8; ow * oh * 3];
    // Each mask over its light's photo: with groups the first photo the light is lit in.
    let paths: Vec<&std::path::Path> = match &cap.groups {
        None => cap.lights.iter().map(|l| l.path.as_path()).collect(),
        Some(groups) => (0..n)
            .map(|j| {
                let g = groups.iter().position(|g| g.contains(&j)).unwrap_or(0);
                cap.lights[g.min(cap.lights.len() - 1)].path.as_path()
            })
            .collect(),
    };
    let imgs = cap.load_grey_all(&paths)?;
    let edge = obs.silhouette.as_ref().map(|s| {
        let grown = dilate(s, w, h, 1);
        (0..w * h).map(|p| grown[p] && !s[p]).collect::<Vec<bool>>()
    });
    for (i, img) in imgs.iter().enumerate() {
        let (ox, oy) = (GAP + (i % cols) * (tw + GAP), GAP + (i / cols) * (th + GAP));
        // Brightness normalised per image so dim lights stay visible.
        let mut sorted: Vec<f32> = img.iter().step_by(7).copied().collect();
        sorted.sort_by(f32::total_cmp);
        let top = sorted.get(sorted.len() * 99 / 100).copied().unwrap_or(1.0).max(1e-6);
        for ty in 0..th {
            for tx in 0..tw {
                let p = (ty * step).min(h - 1) * w + (tx * step).min(w - 1);
                let g = image_io::linear_to_srgb(img[p] / top) * 255.0;
                let lit = obs.masks[i][p] >= 0.5;
                let c = [g, g, g];
                let mut c = if lit { c } else { [0.45 * g, 0.55 * g, 0.5 * g + 110.0] };
                if obs.confidence[i][p] < 0.5 {
                    c = [0.5 * c[0] + 120.0, 0.5 * c[1] + 110.0, 0.5 * c[2]];
                }
                if edge.as_ref().is_some_and(|e| e[p]) {
                    c = [255.0, 30.0, 30.0];
                }
                let o = ((oy + ty) * ow + ox + tx) * 3;
                for k in 0..3 {
                    rgb[o + k] = c[k].clamp(0.0, 255.0) as u8;
                }
            }
        }
    }
    Ok((ow as u32, oh as u32, rgb))
}
