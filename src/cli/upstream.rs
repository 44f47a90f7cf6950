//! The earlier stages' outputs a stage command needs: read from `OUT` when they are there,
//! else computed by the same stage function `umbra run` calls and written into `OUT`, so the
//! commands `calibrate`, `masks`, `recon` run one after another on the same `OUT` make what
//! `umbra run` makes. What they compute they also record in `OUT/.cache/` as `umbra run`
//! does ([`pipeline::record_calibration`], [`pipeline::record_stage`]), so a later `umbra
//! run` keeps it.

use std::path::Path;
use std::time::Instant;

use anyhow::Result;
use umbra::capture::Capture;
use umbra::pipeline::{self, MaskSet, Settings, Stage};
use umbra::rig::Rig;

/// The rig of `OUT/calibration.json` and `OUT/rig.json` when `OUT/calibration.json` exists,
/// else of the calibration stage ([`pipeline::calibrate`]), whose outputs and cache record
/// are written into `out` first. The stage's warnings are printed on stderr.
pub fn rig(cap: &Capture, out: &Path) -> Result<Rig> {
    if out.join("calibration.json").exists() {
        let c = pipeline::read_calibration(out)?;
        super::tell!("calibration: from {}", out.join("calibration.json").display());
        return Ok(c.rig);
    }
    super::tell!("calibration: no {}; running the calibration stage", out.join("calibration.json").display());
    let t0 = Instant::now();
    let c = pipeline::calibrate(cap)?;
    std::fs::create_dir_all(out)?;
    pipeline::invalidate_record(out, Stage::Calibration)?;
    let outputs = pipeline::write_calibration(&c, out)?;
    let combine = umbra::calib::RigOptions::default().combine_shading;
    pipeline::record_calibration(cap, combine, out, outputs, t0.elapsed().as_secs_f64())?;
    for w in &c.warnings {
        super::tell!("WARNING: {}", pipeline::render_warning(w, &cap.root));
    }
    super::tell!("calibration: wrote {} and rig.json", out.join("calibration.json").display());
    Ok(c.rig)
}

/// The masks of `OUT/masks.json` when it exists, else of the mask stage
/// ([`pipeline::masks`] against `rig`), written into `out` and read back (what is on disk is
/// what the reconstruction reads, as in `umbra run`). `rig_from_out` says that `rig` is OUT's
/// calibration ([`rig`]); only then is the stage's cache record written.
pub fn masks(cap: &Capture, rig: &Rig, out: &Path, rig_from_out: bool) -> Result<MaskSet> {
    if out.join("masks.json").exists() {
        super::tell!("masks: from {}", out.join("masks.json").display());
        return Ok(pipeline::read_masks(out)?);
    }
    super::tell!("masks: no {}; running the mask stage", out.join("masks.json").display());
    let t0 = Instant::now();
    let m = pipeline::masks(cap, Some(rig))?;
    std::fs::create_dir_all(out)?;
    pipeline::invalidate_record(out, Stage::Masks)?;
    let outputs = pipeline::write_masks(&m, cap, out)?;
    if rig_from_out {
        let secs = t0.elapsed().as_secs_f64();
        pipeline::record_stage(cap, &Settings::default(), out, Stage::Masks, outputs, secs)?;
    }
    Ok(pipeline::read_masks(out)?)
}
