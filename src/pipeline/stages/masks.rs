//! The mask stage: [`masks`] (one shadow mask per light, a confidence per pixel and the
//! silhouette), its output [`MaskSet`], and [`write_masks`] / [`read_masks`] for `masks/`,
//! `silhouette.png`, `masks_overlay.png` and `masks.json`; [`masks_reads`] declares what it reads
//! (its cache key).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::capture::config::Encoding;
use crate::capture::{image_io, Capture};
use crate::masks::MaskOptions;
use crate::pipeline::cache::Reads;
use crate::pipeline::{report, stage_err, PipelineError, Stage};
use crate::rig::Rig;

/// [`MaskSet::source`] of masks thresholded from the `lights/` photos.
pub const THRESHOLDED: &str = "thresholded";

/// Output of [`masks`]: one mask per light of the fixed view.
#[derive(Clone, Debug, PartialEq)]
pub struct MaskSet {
    /// Light names, `lights/` order.
    pub names: Vec<String>,
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Per light, per pixel: 1 lit, 0 shadow.
    pub masks: Vec<Vec<f32>>,
    /// Per light, per pixel confidence in [0, 1]; `None`: all 1.
    pub confidence: Option<Vec<Vec<f32>>>,
    /// Where the object may be seen (generous); `None`: unknown.
    pub silhouette: Option<Vec<bool>>,
    /// `masks/` or `gt/shadow/`.
    pub source: String,
    /// Problems met while making the masks.
    pub warnings: Vec<String>,
}

#[derive(Serialize, Deserialize)]
struct MasksJson {
    names: Vec<String>,
    source: String,
    warnings: Vec<String>,
    silhouette: bool,
    #[serde(default)]
    confidence: bool,
}

/// The stages whose outputs the masks stage reads.
pub const MASKS_UPSTREAM: &[Stage] = &[Stage::Calibration];

/// What the mask stage reads of `cap` (as [`crate::capture::masks::threshold`] and
/// [`write_masks`] open the files; [`crate::pipeline::cache::Reads`]): `capture.toml`; the
/// calibration's outputs (the rig); `masks/*` when given, else `lights/*` and `dark.<ext>`;
/// `lights/*` in any case (the contact sheet draws them); and the silhouette's files
/// ([`silhouette_reads`]).
pub fn masks_reads(cap: &Capture) -> Reads {
    let paths = |v: &[crate::capture::NamedImage]| v.iter().map(|i| i.path.clone()).collect::<Vec<_>>();
    let mut r = Reads { upstream: MASKS_UPSTREAM, ..Reads::default() };
    r.files([cap.root.join("capture.toml")]);
    r.names.push(("lights", cap.lights.iter().map(|l| l.name.clone()).collect()));
    if cap.masks.is_empty() {
        r.files(paths(&cap.lights)).files(cap.dark.clone());
    } else {
        r.files(paths(&cap.masks));
    }
    r.files(silhouette_reads(cap)).files(paths(&cap.lights));
    r
}

/// What the silhouette ([`crate::capture::masks::silhouette`]) reads: `object_mask.png` when
/// given; else, with both `ground` and `scene`, those two, and with `lightcal/` also
/// `lightcal/*`, `lights/*` and `dark.<ext>`; else nothing.
pub fn silhouette_reads(cap: &Capture) -> Vec<std::path::PathBuf> {
    if let Some(m) = &cap.object_mask {
        return vec![m.clone()];
    }
    let (Some(g), Some(s)) = (&cap.ground, &cap.scene) else { return Vec::new() };
    let mut files = vec![g.clone(), s.clone()];
    if !cap.lightcal.is_empty() {
        files.extend(cap.lightcal.iter().chain(&cap.lights).map(|i| i.path.clone()));
        files.extend(cap.dark.clone());
    }
    files
}

/// Mask stage: `masks/` when the capture gives them (used as they are), else the lights/
/// images thresholded against the calibrated rig's expected irradiance
/// ([`crate::masks::threshold`]), with a confidence per pixel. The silhouette comes
/// from [`crate::capture::silhouette`]. Without a rig, or with a rig without a ground
/// plane, only a capture with no `[board]` in view is thresholded (by the no-geometry split of
/// each photo); a checkerboard is refused, since its black squares would pass for shadows.
pub fn masks(cap: &Capture, rig: Option<&Rig>) -> Result<MaskSet, PipelineError> {
    masks_with(cap, rig, &MaskOptions::default()).map(|(m, _)| m)
}

/// [`masks`] with other [`MaskOptions`]; also returns each light's ratio threshold (`None`
/// for given masks).
pub fn masks_with(
    cap: &Capture,
    rig: Option<&Rig>,
    opts: &MaskOptions,
) -> Result<(MaskSet, Vec<Option<f32>>), PipelineError> {
    let st = Stage::Masks;
    if rig.is_none() && cap.masks.is_empty() && cap.config.board.is_some() {
        return Err(stage_err(
            st,
            &cap.root.join("capture.toml"),
            "a capture with a [board] is thresholded against the calibrated rig; none was given",
        ));
    }
    let board_in_view = cap.config.board.is_some() && cap.config.ground.kind.has_board();
    if cap.masks.is_empty()
        && board_in_view
        && rig.is_some_and(|r| matches!(r.ground, crate::rig::Ground::None))
    {
        return Err(stage_err(
            st,
            &cap.root.join("capture.toml"),
            "the capture's objects stand on a [board], but the rig has no ground plane: a checkerboard \
             is thresholded against the board plane, never split by intensity alone (its black \
             squares would pass for shadows)",
        ));
    }
    let obs =
        crate::masks::threshold(cap, rig, opts).map_err(|e| stage_err(st, &cap.root.join("lights"), e))?;
    let source = if cap.masks.is_empty() { THRESHOLDED } else { "masks/" };
    let set = MaskSet {
        names: cap.light_names.clone(),
        width: obs.width,
        height: obs.height,
        masks: obs.masks,
        // A given mask's soft values are the lit share of the pixel (DeepShadow's anti-aliased
        // edges), not doubt: weighting them by |2 v - 1| took the shadow edges out of the fit
        // (cactus nMZE 0.0148 -> 0.0191, sine_surface 0.0256 -> 0.0365, shadows alone).
        confidence: if cap.masks.is_empty() { Some(obs.confidence) } else { None },
        silhouette: obs.silhouette,
        source: source.into(),
        warnings: Vec::new(),
    };
    Ok((set, obs.thresholds))
}

/// True when [`masks`] splits each photo by intensity alone (no ground plane to predict the
/// lit signal): masks are thresholded, and the rig has no ground plane or, without a rig, the
/// capture has no `[board]`.
pub fn no_geometry_split(cap: &Capture, rig: Option<&Rig>) -> bool {
    cap.masks.is_empty()
        && match rig {
            Some(r) => matches!(r.ground, crate::rig::Ground::None),
            None => cap.config.board.is_none(),
        }
}

/// Writes `masks/<name>.png` (8 bit, 255 lit), `silhouette.png`, `masks.json` and the
/// contact sheet `masks_overlay.png` (every photo with its shadow tinted); returns the names.
pub fn write_masks(m: &MaskSet, cap: &Capture, out: &Path) -> Result<Vec<String>, PipelineError> {
    use rayon::prelude::*;
    let st = Stage::Masks;
    let dir = out.join("masks");
    std::fs::create_dir_all(&dir).map_err(|e| stage_err(st, &dir, e))?;
    let (w, h) = (m.width, m.height);
    let mut names: Vec<String> = m
        .names
        .par_iter()
        .zip(&m.masks)
        .map(|(n, mask)| {
            let p = dir.join(format!("{n}.png"));
            let bytes: Vec<u8> = mask.iter().map(|&v| (v.clamp(0.0, 1.0) * 255.0).round() as u8).collect();
            image_io::write_png8(&p, w, h, 1, &bytes).map_err(|e| stage_err(st, &p, e))?;
            Ok(format!("masks/{n}.png"))
        })
        .collect::<Result<_, PipelineError>>()?;
    if let Some(conf) = &m.confidence {
        let more: Vec<String> = m
            .names
            .par_iter()
            .zip(conf)
            .map(|(n, c)| {
                let p = dir.join(format!("{n}_confidence.png"));
                let bytes: Vec<u8> = c.iter().map(|&v| (v.clamp(0.0, 1.0) * 255.0).round() as u8).collect();
                image_io::write_png8(&p, w, h, 1, &bytes).map_err(|e| stage_err(st, &p, e))?;
                Ok(format!("masks/{n}_confidence.png"))
            })
            .collect::<Result<_, PipelineError>>()?;
        names.extend(more);
    }
    if let Some(s) = &m.silhouette {
        let p = out.join("silhouette.png");
        let bytes: Vec<u8> = s.iter().map(|&b| if b { 255 } else { 0 }).collect();
        image_io::write_png8(&p, w, h, 1, &bytes).map_err(|e| stage_err(st, &p, e))?;
        names.push("silhouette.png".into());
    }
    let sheet = report::overlay_sheet(cap, m).map_err(|(f, e)| stage_err(st, &f, e))?;
    let p = out.join("masks_overlay.png");
    image_io::write_png8(&p, sheet.0, sheet.1, 3, &sheet.2).map_err(|e| stage_err(st, &p, e))?;
    names.push("masks_overlay.png".into());
    let p = out.join("masks.json");
    let json = MasksJson {
        names: m.names.clone(),
        source: m.source.clone(),
        warnings: m.warnings.clone(),
        silhouette: m.silhouette.is_some(),
        confidence: m.confidence.is_some(),
    };
    let text = serde_json::to_string_pretty(&json).map_err(|e| stage_err(st, &p, e))?;
    crate::io::write_atomic(&p, text.as_bytes()).map_err(|e| stage_err(st, &p, e))?;
    names.push("masks.json".into());
    Ok(names)
}

/// Reads what [`write_masks`] wrote.
pub fn read_masks(out: &Path) -> Result<MaskSet, PipelineError> {
    use rayon::prelude::*;
    let st = Stage::Masks;
    let p = out.join("masks.json");
    let text = std::fs::read_to_string(&p).map_err(|e| stage_err(st, &p, e))?;
    let json: MasksJson = serde_json::from_str(&text).map_err(|e| stage_err(st, &p, e))?;
    let imgs: Vec<image_io::ImageF32> = json
        .names
        .par_iter()
        .map(|n| {
            let p = out.join("masks").join(format!("{n}.png"));
            image_io::load_linear(&p, Encoding::Linear).map(|m| m.to_grey()).map_err(|e| stage_err(st, &p, e))
        })
        .collect::<Result<_, _>>()?;
    let (width, height) = imgs.first().map_or((0, 0), |i| (i.width, i.height));
    let silhouette = if json.silhouette {
        let p = out.join("silhouette.png");
        let s = image_io::load_linear(&p, Encoding::Linear).map_err(|e| stage_err(st, &p, e))?.to_grey();
        Some(s.data.iter().map(|&v| v > 0.5).collect())
    } else {
        None
    };
    let confidence = if json.confidence {
        let c: Vec<Vec<f32>> = json
            .names
            .par_iter()
            .map(|n| {
                let p = out.join("masks").join(format!("{n}_confidence.png"));
                image_io::load_linear(&p, Encoding::Linear)
                    .map(|m| m.to_grey().data)
                    .map_err(|e| stage_err(st, &p, e))
            })
            .collect::<Result<_, _>>()?;
        Some(c)
    } else {
        None
    };
    Ok(MaskSet {
        names: json.names,
        width,
        height,
        masks: imgs.into_iter().map(|i| i.data).collect(),
        confidence,
        silhouette,
        source: json.source,
        warnings: json.warnings,
    })
}
