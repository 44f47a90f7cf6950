//! Which cues a run fits ([`Cues`]): shadows always; shading when the input has photos and,
//! with `auto`, when their shading fits the Lambertian model on the surface that the first
//! level's shadows made.

use rayon::prelude::*;

use super::hits::Hit;
use super::render::Opacity;
use super::shading::{self, FitSettings};
use super::{CueReport, Cues, ReconConfig, ReconError, ReconInput, SdfGrid};
use crate::capture::config::Encoding;
use crate::capture::image_io::{linear_to_srgb, srgb_to_linear};
use crate::rig::Light;

/// At most this many pixels are fitted to check the model (evenly spread over the image).
const CHECK_PIXELS: usize = 4000;

/// Fewer pixels than this with a usable fit (three or more lights) and `auto` does not use
/// the shading: the surface the camera sees is too small for its normals to be resolved on
/// the grid. Measured on the validation set (`docs/recon.md`): the thin stems (one or two
/// pixels wide) gave 101 such pixels, and with shading their surface was lost (normal MAE
/// 28.5 -> 34.9 deg, nMZE 0.036 -> 0.96, everything became floor); the next fewest, the
/// petals, 582 (normals 13.5 -> 11.8 deg with shading); the other scenes 889 to 3527.
const MIN_FIT_PIXELS: usize = 256;

/// The cues before any level ran: what the settings and the inputs allow.
pub(crate) fn initial(input: &ReconInput, cfg: &ReconConfig) -> Result<CueReport, ReconError> {
    if let Some(s) = &input.shading {
        let npix = (input.width * input.height) as usize;
        let lights = input.rig.lights.len();
        let photos = s.groups.as_ref().map_or(lights, Vec::len);
        if s.intensity.len() != photos || s.weight.len() != photos {
            return Err(ReconError::Input(format!(
                "{} shading photos for {photos} photos of {lights} lights",
                s.intensity.len()
            )));
        }
        if let Some(j) = s.groups.iter().flatten().flatten().find(|&&j| j >= lights) {
            return Err(ReconError::Input(format!(
                "capture.toml: [lights] groups names light {j}, and the rig has {lights} lights"
            )));
        }
        if s.intensity.iter().chain(&s.weight).any(|v| v.len() != npix) {
            return Err(ReconError::Input("a shading photo does not match the image size".into()));
        }
    }
    let past_last = cfg.shading_from_level >= cfg.levels.len();
    let report = |shading: bool, reason: String| CueReport { shading, reason, ..CueReport::default() };
    Ok(match (cfg.cues, input.shading.is_some()) {
        (Cues::Shadows, _) => report(false, "shadows only, as set (cues = shadows)".into()),
        (Cues::Shading, false) => return Err(ReconError::Input(
            "cues = shading needs the photos of lights/ in linear light; this input has only binary masks"
                .into(),
        )),
        (Cues::Auto, false) => report(false, "shadows only: the input has binary masks and no photos".into()),
        (_, true) if past_last => report(
            false,
            format!(
                "shadows only: the shading starts at level {}, past the last level",
                cfg.shading_from_level
            ),
        ),
        (Cues::Shading, true) => report(true, "shading and shadows, as set (cues = shading)".into()),
        (Cues::Auto, true) => report(true, "shading and shadows: the input has photos".into()),
    })
}

/// Measures the median relative residual of the per-pixel Lambertian fit on the surface `g`
/// (albedo eliminated per pixel, visibility rendered) and, with `auto`, turns the shading
/// off when it is above [`ReconConfig::shading_max_residual`].
pub(crate) fn check_fit(
    g: &SdfGrid,
    lin: &ReconInput,
    hit_list: &[Hit],
    lights_world: &[Light],
    cfg: &ReconConfig,
    mut cues: CueReport,
) -> CueReport {
    let Some(images) = lin.shading.as_ref() else { return cues };
    let fit = FitSettings::new(cfg, Some(images));
    let pixels = shading::shading_pixels(hit_list, images, fit.min_intensity);
    let stride = pixels.len().div_ceil(CHECK_PIXELS).max(1);
    let op = Opacity {
        sharpness: cfg.sharpness_voxels.1 / g.voxel as f32,
        anneal: 1.0,
        step: g.voxel as f32 / cfg.samples_per_voxel,
    };
    // The other encoding's view of the same intensities (dark frame ignored: a diagnostic).
    let other = |v: f32| match images.encoding {
        Encoding::Srgb => linear_to_srgb(v.max(0.0)),
        Encoding::Linear => srgb_to_linear(v.max(0.0)),
    };
    let median_residual = |map: &(dyn Fn(f32) -> f32 + Sync)| -> Vec<f32> {
        let mut r: Vec<f32> = pixels
            .par_iter()
            .step_by(stride)
            .map_init(
                || {
                    let photos = images.intensity.len();
                    (
                        vec![Vec::new(); lights_world.len()],
                        vec![0.0f32; g.values.len()],
                        vec![(0.0, 0.0); photos],
                    )
                },
                |(bufs, scratch, obs), &hi| {
                    let h = hit_list[hi as usize];
                    images.observe(h.pixel as usize, map, obs);
                    shading::pixel_fit(
                        g,
                        h.x,
                        None,
                        lights_world,
                        &images.light_scale,
                        images.groups.as_deref(),
                        obs,
                        &fit,
                        Some(&op),
                        bufs,
                        0.0,
                        scratch,
                    )
                    .map(|(loss, _)| loss.max(0.0).sqrt())
                },
            )
            .flatten()
            .collect();
        r.sort_by(f32::total_cmp);
        r
    };
    let residuals = median_residual(&|v| v);
    let too_few = if cfg.cues == Cues::Auto { MIN_FIT_PIXELS } else { 16 };
    if residuals.len() < too_few {
        if cfg.cues == Cues::Auto {
            cues.shading = false;
            cues.reason = format!(
                "shadows only: {} pixels have three or more usable lights, fewer than {too_few}: too small a surface for the shading",
                residuals.len()
            );
        }
        tracing::info!("cues: {}", cues.reason);
        return cues;
    }
    let median = residuals[residuals.len() / 2];
    cues.fit_residual = Some(median);
    let alt = median_residual(&other);
    if let Some(&m_alt) = alt.get(alt.len() / 2) {
        cues.fit_residual_other_encoding = Some(m_alt);
        let (this, that) = match images.encoding {
            Encoding::Srgb => ("srgb", "linear"),
            Encoding::Linear => ("linear", "srgb"),
        };
        tracing::info!(
            "encoding check: the shading fit leaves {:.1} % decoded as {this}, {:.1} % as {that}",
            100.0 * median,
            100.0 * m_alt
        );
        if m_alt < 0.7 * median {
            tracing::warn!(
                "the photos' shading fits far better with encoding = \"{that}\" ({:.1} % against {:.1} %): check capture.toml",
                100.0 * m_alt,
                100.0 * median
            );
        }
    }
    let fits = median <= cfg.shading_max_residual;
    if cfg.cues == Cues::Auto {
        cues.shading = fits;
        cues.reason = if fits {
            format!(
                "shading and shadows: the photos' shading fits the Lambertian model (median residual {:.1} % over {} pixels)",
                100.0 * median,
                residuals.len()
            )
        } else {
            format!(
                "shadows only: the photos' shading does not fit the Lambertian model (median residual {:.1} % > {:.1} %)",
                100.0 * median,
                100.0 * cfg.shading_max_residual
            )
        };
    }
    tracing::info!("cues: {} (fit residual {:.1} %)", cues.reason, 100.0 * median);
    cues
}
