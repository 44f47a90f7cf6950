//! The earlier stages' outputs a stage command needs: read from `OUT` when they are there,
//! else computed by the same stage function `umbra run` calls and written into `OUT`, so the
//! commands `calibrate`, `masks`, `recon` run one after another on the same `OUT` make what
//! `umbra run` makes.

use std::path::Path;

use anyhow::Result;
use umbra::capture::Capture;
use umbra::pipeline::{self, MaskSet};
use umbra::rig::Rig;

/// The rig of `OUT/calibration.json` and `OUT/rig.json` when `OUT/calibration.json` exists,
/// else of the calibration stage ([`pipeline::calibrate`]), whose outputs are written into
/// `out` first. The stage's warnings are printed on stderr.
pub fn rig(cap: &Capture, out: &Path) -> Result<Rig> {
    if out.join("calibration.json").exists() {
        let c = pipeline::read_calibration(out)?;
        super::tell!("calibration: from {}", out.join("calibration.json").display());
        return Ok(c.rig);
    }
    super::tell!("calibration: no {}; running the calibration stage", out.join("calibration.json").display());
    let c = pipeline::calibrate(cap)?;
    std::fs::create_dir_all(out)?;
    pipeline::write_calibration(&c, out)?;
    for w in &c.warnings {
        super::tell!("WARNING: {}", pipeline::render_warning(w, &cap.root));
    }
    super::tell!("calibration: wrote {} and rig.json", out.join("calibration.json").display());
    Ok(c.rig)
}

/// The masks of `OUT/masks.json` when it exists, else of the mask stage
/// ([`pipeline::masks`] against `rig`), written into `out` and read back (what is on disk is
/// what the reconstruction reads, as in `umbra run`).
pub fn masks(cap: &Capture, rig: &Rig, out: &Path) -> Result<MaskSet> {
    if out.join("masks.json").exists() {
        super::tell!("masks: from {}", out.join("masks.json").display());
        return Ok(pipeline::read_masks(out)?);
    }
    super::tell!("masks: no {}; running the mask stage", out.join("masks.json").display());
    let m = pipeline::masks(cap, Some(rig))?;
    std::fs::create_dir_all(out)?;
    pipeline::write_masks(&m, cap, out)?;
    Ok(pipeline::read_masks(out)?)
}
