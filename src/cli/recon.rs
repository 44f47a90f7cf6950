//! `umbra recon <capture> -o OUT`.

use std::path::PathBuf;

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use umbra::capture::Capture;
use umbra::recon::checkpoint::Checkpoint;
use umbra::recon::input::{self, MaskSource};
use umbra::recon::{reconstruct_with, Control, Cues, Outcome, ReconConfig};

/// Arguments of `umbra recon`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The capture folder.
    pub capture: PathBuf,
    /// Output folder.
    #[arg(short, long)]
    pub out: PathBuf,
    /// Use ground-truth masks (gt/shadow) and silhouette (gt/mask) instead of masks/.
    #[arg(long)]
    pub gt_masks: bool,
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

pub fn run(a: Args, quiet: bool) -> Result<()> {
    let cap = Capture::load(&a.capture)?;
    let source = if a.gt_masks { MaskSource::Truth } else { MaskSource::Given };
    let mut inp = input::from_capture(&cap, source)?;
    if a.cues != Cues::Shadows {
        inp.shading = input::shading_images(&cap)?;
    }
    let ground = matches!(inp.rig.ground, umbra::rig::Ground::Plane { .. });
    let mut cfg =
        ReconConfig { seed: a.seed, cues: a.cues, ..umbra::pipeline::Quality::Default.recon_config(ground) };
    if let Some(l) = a.levels {
        cfg.levels = l;
    }
    if let Some(s) = a.steps {
        cfg.steps = s;
    }
    let cfg = apply_overrides(&cfg, &a.set)?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let ckpt_path = a.out.join("checkpoint.bin");
    let resume = if a.resume {
        let bytes = std::fs::read(&ckpt_path).with_context(|| format!("reading {}", ckpt_path.display()))?;
        Some(Checkpoint::from_bytes(&bytes).map_err(|e| anyhow::anyhow!("{}: {e}", ckpt_path.display()))?)
    } else {
        None
    };
    let total: usize = cfg.steps.iter().sum();
    let bar = if quiet { ProgressBar::hidden() } else { ProgressBar::new(total as u64) };
    bar.set_style(
        ProgressStyle::with_template("recon {bar:30} {pos}/{len} {msg} eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    if let Some(ck) = &resume {
        bar.set_position(ck.global_step as u64);
    }
    let mut save = |ck: &Checkpoint| {
        if let Err(e) = umbra::capture::image_io::write_atomic(&ckpt_path, &ck.to_bytes()) {
            tracing::warn!("could not write {}: {e}", ckpt_path.display());
        }
    };
    let control = Control {
        resume,
        checkpoint_every: a.checkpoint_every,
        on_checkpoint: Some(&mut save),
        ..Control::default()
    };
    let outcome = reconstruct_with(&inp, &cfg, control, |_, _, row| {
        bar.set_message(format!("L{} loss {:.4} agree {:.3}", row.level, row.shadow, row.agreement));
        bar.inc(1);
    })?;
    bar.finish_and_clear();
    let out = match outcome {
        Outcome::Done(out) => out,
        Outcome::Cancelled(_) => {
            anyhow::bail!("interrupted; resume with `umbra recon ... --resume` from {}", ckpt_path.display())
        }
    };
    out.grid.write(&a.out.join("sdf.bin"))?;
    out.carved.write(&a.out.join("sdf_carved.bin"))?;
    inp.rig.write_json(&a.out.join("rig.json"))?;
    let field = umbra::export::marching::Field::new(&out.grid, umbra::export::clip_for(&inp.rig));
    let maps = umbra::export::maps::render_maps(&field, &inp.rig);
    umbra::export::maps::write_maps(&maps, &a.out)?;
    let csv = umbra::recon::log_csv(&out.log);
    umbra::capture::image_io::write_atomic(&a.out.join("recon_log.csv"), csv.as_bytes())?;
    let _ = std::fs::remove_file(&ckpt_path);
    eprintln!("recon: {}", out.cues.reason);
    if let Some(last) = out.log.last() {
        eprintln!(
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
