//! `umbra masks CAPTURE -o OUT`: shadow masks, confidences, silhouette and overview pictures,
//! through the mask stage of `umbra run` ([`umbra::pipeline::masks_with`]).
//!
//! The rig is `--rig FILE`, or the truth's with `--truth-rig` (for testing), or
//! `OUT/calibration.json`'s, or, when OUT has none, the calibration stage's (written into OUT
//! first). A capture with no `[board]` and no rig in OUT is split by intensity alone (the
//! no-geometry split), and the command says so.
//!
//! With the rig of OUT's calibration and the default options, the masks are the ones `umbra
//! run` makes, and the command writes the stage's cache record as `run` does
//! ([`pipeline::record_stage`]), so a later `umbra run` keeps them; with `--rig`,
//! `--truth-rig` or another `--speck-px` it writes none, and `umbra run` makes its own.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;
use umbra::capture::Capture;
use umbra::masks::{score_light, score_silhouette, MaskOptions, ShadowObservations};
use umbra::pipeline;
use umbra::rig::Rig;

/// Arguments of `umbra masks`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The capture folder.
    pub capture: PathBuf,
    /// Output folder (masks/, masks.json, silhouette.png, masks_overlay.png,
    /// masks_overview.png go there; calibration.json is read from there, or written there
    /// when it is missing).
    #[arg(short, long, alias = "output")]
    pub out: PathBuf,
    /// A calibrated rig (rig.json) for the ground irradiance model, instead of
    /// OUT/calibration.json's.
    #[arg(long, conflicts_with = "truth_rig")]
    pub rig: Option<PathBuf>,
    /// Take the rig from the capture's gt/truth.json (for testing: the masks alone).
    #[arg(long)]
    pub truth_rig: bool,
    /// Regions smaller than this many pixels are flipped.
    #[arg(long, default_value_t = MaskOptions::default().speck_px)]
    pub speck_px: usize,
}

pub fn run(a: Args) -> Result<()> {
    let cap = Capture::load(&a.capture)?;
    std::fs::create_dir_all(&a.out)?;
    let (_lock, stale) = pipeline::lock::OutLock::acquire(&a.out)?;
    if let Some(w) = stale {
        eprintln!("WARNING: {w}");
    }
    // Whether the rig is OUT's calibration (the one `umbra run` thresholds against).
    let (rig, rig_from_out): (Option<Rig>, bool) = if let Some(p) = &a.rig {
        (Some(Rig::read_json(p)?), false)
    } else if a.truth_rig {
        (Some(umbra::recon::input::rig_from_truth(&cap)?), false)
    } else if cap.config.board.is_none() && !a.out.join("calibration.json").exists() {
        (None, false)
    } else {
        (Some(super::upstream::rig(&cap, &a.out)?), true)
    };
    if pipeline::no_geometry_split(&cap, rig.as_ref()) {
        super::tell!(
            "note: {}; each photo is split by its intensity alone (the no-geometry split)",
            if rig.is_some() { "the rig has no ground plane" } else { "no [board] in capture.toml" }
        );
    }
    let opts = MaskOptions { speck_px: a.speck_px, ..MaskOptions::default() };
    let t0 = Instant::now();
    let bar = super::progress("masks", None);
    let masks = pipeline::masks_with(&cap, rig.as_ref(), &opts);
    bar.finish_and_clear();
    let (set, thresholds) = masks?;
    let secs = t0.elapsed().as_secs_f64();
    // The record goes before the outputs are replaced, so an interrupted write leaves none.
    pipeline::invalidate_record(&a.out, pipeline::Stage::Masks)?;
    let outputs = pipeline::write_masks(&set, &cap, &a.out)?;
    let as_run = rig_from_out && opts == MaskOptions::default();
    let settings = pipeline::Settings::default();
    if !(as_run && pipeline::record_stage(&cap, &settings, &a.out, pipeline::Stage::Masks, outputs, secs)?) {
        super::tell!(
            "note: no cache record written for these masks ({}); a later umbra run on {} makes its own",
            if as_run {
                "OUT's calibration has no valid cache record"
            } else {
                "not the rig or options of umbra run"
            },
            a.out.display()
        );
    }
    let obs = ShadowObservations {
        confidence: set
            .confidence
            .clone()
            .unwrap_or_else(|| set.masks.iter().map(|m| vec![1.0; m.len()]).collect()),
        masks: set.masks,
        silhouette: set.silhouette,
        width: set.width,
        height: set.height,
        thresholds,
        given: set.source == "masks/",
    };
    let (ow, oh, rgb) = umbra::masks::overview(&cap, &obs)?;
    umbra::capture::image_io::write_png8(&a.out.join("masks_overview.png"), ow, oh, 3, &rgb)?;
    super::say!(
        "{} masks ({}) in {secs:.3} s, {} x {}",
        obs.masks.len(),
        if obs.given { "given" } else { "thresholded" },
        obs.width,
        obs.height
    );
    if !cap.gt.shadows.is_empty() {
        let mut worst = 1.0f64;
        for (i, s) in cap.gt.shadows.iter().enumerate() {
            let t = umbra::capture::image_io::load_linear(&s.path, umbra::capture::config::Encoding::Linear)?
                .to_grey();
            let sc = score_light(&obs.masks[i], &obs.confidence[i], &t.data, obs.width, obs.height, 1);
            worst = worst.min(sc.agreement);
            super::say!(
                "{:<12} agreement {:.4}  confident {:.4} of {:.4}  threshold {}",
                s.name,
                sc.agreement,
                sc.confident_agreement,
                sc.confident_fraction,
                obs.thresholds[i].map_or("given".into(), |t| format!("{t:.3}"))
            );
        }
        super::say!("worst light agreement {worst:.4} (pixels > 1 px from a true shadow edge)");
    }
    if let (Some(est), Some(m)) = (&obs.silhouette, &cap.gt.mask) {
        let t = umbra::capture::image_io::load_linear(m, umbra::capture::config::Encoding::Linear)?.to_grey();
        let truth: Vec<bool> = t.data.iter().map(|&v| v >= 0.5).collect();
        let s = score_silhouette(est, &truth);
        super::say!(
            "silhouette: {} px marked for {} object px; misses {:.4} %, {} extra px",
            s.marked_px,
            s.object_px,
            100.0 * s.missed_fraction,
            s.extra_px
        );
    }
    super::say!("wrote {}", a.out.display());
    Ok(())
}
