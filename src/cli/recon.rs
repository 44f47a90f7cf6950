//! `umbra recon CAPTURE -o OUT`: the SDF, through the reconstruction stage of `umbra run`
//! ([`umbra::pipeline::reconstruct`]).
//!
//! The rig is `OUT/calibration.json`'s (else the calibration stage's, written into OUT
//! first; `--truth-rig`: the truth's, for testing) and the masks `OUT/masks.json`'s (else the
//! mask stage's, written into OUT first; `--gt-masks`: the truth's, for testing). Writes
//! `sdf.bin`, `sdf_carved.bin`, `recon_log.csv`, `recon.json`, the depth and normal maps,
//! and `rig.json` when the rig is the truth's. `OUT/checkpoint.bin` is written every
//! `--checkpoint-every` steps and on Ctrl-C, read with `--resume`, and removed at the end.
//!
//! When the rig and masks are OUT's and the settings are those of a preset of `umbra run`
//! ([`pipeline::Settings::matching_recon`]), the SDF is the one `umbra run` makes, and the
//! command writes the stage's cache record as `run` does ([`pipeline::record_stage`]), so a
//! later `umbra run` keeps it. It removes the export stage's record in any case: the depth and
//! normal maps it writes are the export's files.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use indicatif::ProgressBar;
use umbra::capture::Capture;
use umbra::pipeline::{self, MaskSet, PipelineError, Progress, Resume, Settings, Stage};
use umbra::recon::{Cues, LogRow, ReconConfig};
use umbra::rig::Rig;

/// Arguments of `umbra recon`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The capture folder.
    pub capture: PathBuf,
    /// Output folder.
    #[arg(short, long, alias = "output")]
    pub out: PathBuf,
    /// Use ground-truth masks (gt/shadow) and silhouette (gt/mask) instead of OUT's masks
    /// (for testing: the reconstruction alone).
    #[arg(long)]
    pub gt_masks: bool,
    /// Take the rig from the capture's gt/truth.json instead of OUT/calibration.json's (for
    /// testing: the reconstruction alone); it is written to OUT/rig.json.
    #[arg(long)]
    pub truth_rig: bool,
    /// Grid resolutions, coarse to fine (samples along the longest axis).
    #[arg(long, value_delimiter = ',')]
    pub levels: Option<Vec<usize>>,
    /// Steps per level.
    #[arg(long, value_delimiter = ',')]
    pub steps: Option<Vec<usize>>,
    /// Seed of the ray sampler.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Write OUT/checkpoint.bin about every this many steps (0: never).
    #[arg(long, default_value_t = 50)]
    pub checkpoint_every: usize,
    /// Resume from OUT/checkpoint.bin.
    #[arg(long)]
    pub resume: bool,
    /// Cues to fit: `auto` uses the photos' shading with the shadows when it fits the
    /// Lambertian model, `shadows` the binary shadows alone, `shading` both whatever the fit.
    #[arg(long, value_enum, default_value_t = Cues::Auto)]
    pub cues: Cues,
    /// Override one reconstruction setting, `key=value` (JSON value; keys as in
    /// `umbra::recon::ReconConfig`, e.g. `w_smooth=0.05`); repeatable
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

/// `cfg` with `key=value` overrides applied through its JSON form, so every setting is
/// reachable without a flag of its own and unknown keys are refused by name.
pub fn apply_overrides(cfg: &ReconConfig, sets: &[String]) -> Result<ReconConfig> {
    let mut v = serde_json::to_value(cfg)?;
    for kv in sets {
        let (k, val) = kv.split_once('=').with_context(|| format!("--set {kv}: expected KEY=VALUE"))?;
        let obj = v.as_object_mut().context("settings are not an object")?;
        if !obj.contains_key(k) {
            let keys: Vec<&String> = obj.keys().collect();
            anyhow::bail!("--set {kv}: no setting `{k}` (known: {keys:?})");
        }
        let parsed: serde_json::Value =
            serde_json::from_str(val).with_context(|| format!("--set {kv}: `{val}` is not a JSON value"))?;
        obj.insert(k.to_string(), parsed);
    }
    serde_json::from_value(v).context("--set: a value has the wrong type")
}

/// The truth's masks and silhouette as a [`MaskSet`] (`--gt-masks`).
fn truth_mask_set(cap: &Capture) -> Result<MaskSet> {
    let umbra::recon::input::TruthMasks { masks, silhouette } = umbra::recon::input::truth_masks(cap)?;
    Ok(MaskSet {
        names: cap.gt.shadows.iter().map(|s| s.name.clone()).collect(),
        width: cap.image_size.0,
        height: cap.image_size.1,
        masks,
        confidence: None,
        silhouette,
        source: "gt/shadow/".into(),
        warnings: Vec::new(),
    })
}

/// A progress bar of the reconstruction steps; checkpoints as `--checkpoint-every` says.
struct Bar {
    bar: ProgressBar,
    checkpoint_every: usize,
}

impl Progress for Bar {
    fn recon_step(&mut self, step: usize, total: usize, row: &LogRow) {
        self.bar.set_length(total as u64);
        self.bar.set_position(step as u64 + 1);
        self.bar.set_message(format!("L{} loss {:.4} agree {:.3}", row.level, row.shadow, row.agreement));
    }
    fn checkpoint_every(&self) -> usize {
        self.checkpoint_every
    }
}

pub fn run(a: Args) -> Result<()> {
    let cap = Capture::load(&a.capture)?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let (_lock, stale) = umbra::pipeline::lock::OutLock::acquire(&a.out)?;
    if let Some(w) = stale {
        eprintln!("WARNING: {w}");
    }
    let rig: Rig = if a.truth_rig {
        umbra::recon::input::rig_from_truth(&cap)?
    } else {
        super::upstream::rig(&cap, &a.out)?
    };
    let masks = if a.gt_masks {
        truth_mask_set(&cap)?
    } else {
        super::upstream::masks(&cap, &rig, &a.out, !a.truth_rig)?
    };
    let shading = if a.cues == Cues::Shadows { None } else { umbra::recon::input::shading_images(&cap)? };
    let ground = rig.ground.is_known();
    let mut cfg =
        ReconConfig { seed: a.seed, cues: a.cues, ..umbra::pipeline::Quality::Default.recon_config(ground) };
    if let Some(l) = a.levels {
        cfg.levels = l;
    }
    if let Some(s) = a.steps {
        cfg.steps = s;
    }
    let cfg = apply_overrides(&cfg, &a.set)?;
    let ckpt_path = a.out.join("checkpoint.bin");
    let total: usize = cfg.steps.iter().sum();
    let bar = super::progress("recon", Some(total as u64));
    let mut progress = Bar { bar, checkpoint_every: a.checkpoint_every };
    super::run::install_sigint();
    let resume = if a.resume { Resume::Required } else { Resume::Never };
    // The records go before the outputs are replaced, so an interrupted run leaves none.
    pipeline::invalidate_record(&a.out, Stage::Reconstruction)?;
    pipeline::invalidate_record(&a.out, Stage::Export)?;
    let t0 = std::time::Instant::now();
    let out = match pipeline::reconstruct(
        &rig,
        &masks,
        shading,
        &cfg,
        &super::run::CANCEL,
        &ckpt_path,
        resume,
        &mut progress,
    ) {
        Ok(out) => out,
        Err(PipelineError::Cancelled { .. }) => {
            progress.bar.abandon();
            return Err(super::Interrupted(format!(
                "checkpoint written to {}; resume with the same command and --resume: umbra recon {} -o {} --resume",
                ckpt_path.display(),
                a.capture.display(),
                a.out.display()
            ))
            .into());
        }
        Err(e) => {
            progress.bar.abandon();
            return Err(e.into());
        }
    };
    progress.bar.finish_and_clear();
    let outputs = pipeline::write_reconstruction(&out, &a.out)?;
    let as_run = (!a.truth_rig && !a.gt_masks).then(|| Settings::matching_recon(&cfg, ground)).flatten();
    let recorded = match &as_run {
        Some(settings) => pipeline::record_stage(
            &cap,
            settings,
            &a.out,
            Stage::Reconstruction,
            outputs,
            t0.elapsed().as_secs_f64(),
        )?,
        None => false,
    };
    if !recorded {
        super::tell!(
            "note: no cache record written for this SDF ({}); a later umbra run on {} makes its own",
            if as_run.is_some() {
                "OUT's calibration or masks have no valid cache record"
            } else {
                "not the rig, masks or settings of an umbra run preset"
            },
            a.out.display()
        );
    }
    if a.truth_rig {
        write_truth_rig(&rig, &a.out)?;
    }
    let field = umbra::export::marching::Field::new(&out.grid, umbra::export::clip_for(&rig));
    let step_m = umbra::export::maps::normal_step_voxels(out.cues.shading) * out.grid.voxel;
    let film_m = umbra::export::maps::film_height_m(out.grid.voxel);
    let mut maps = umbra::export::maps::render_maps(&field, &rig, step_m, film_m);
    maps.confidence = Some(out.confidence.values.clone());
    umbra::export::maps::write_maps(&maps, &a.out)?;
    super::tell!("recon: {}", out.cues.reason);
    if let Some(last) = out.log.last() {
        super::tell!(
            "recon: {} steps in {:.1} s, final shadow loss {:.4}, batch agreement {:.3}; wrote {}",
            out.log.len(),
            last.seconds,
            last.shadow,
            last.agreement,
            a.out.display()
        );
    }
    Ok(())
}

/// `OUT/rig.json` for `umbra export`, with a warning when it replaces a calibrated rig.
fn write_truth_rig(rig: &Rig, out: &Path) -> Result<()> {
    if out.join("calibration.json").exists() {
        super::tell!(
            "WARNING: --truth-rig: {} now holds the truth's rig, not the one of calibration.json",
            out.join("rig.json").display()
        );
    }
    // rig.json is the calibration stage's output: its record no longer holds.
    pipeline::invalidate_record(out, Stage::Calibration)?;
    rig.write_json(&out.join("rig.json"))?;
    Ok(())
}
