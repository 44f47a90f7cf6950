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
use umbra::pipeline::{self, MaskSet, Settings, Stage, Upstream};
use umbra::rig::Rig;

/// The rig of `OUT/calibration.json` and `OUT/rig.json` when `OUT/calibration.json` exists,
/// else of the calibration stage ([`pipeline::calibrate`]), whose outputs and cache record
/// are written into `out` first. The stage's warnings are printed on stderr.
pub fn rig(cap: &Capture, out: &Path) -> Result<Rig> {
    let file = out.join("calibration.json");
    if file.exists() {
        match pipeline::upstream_state(cap, out, Stage::Calibration)? {
            state @ (Upstream::Current | Upstream::Unrecorded) => {
                let note =
                    if state == Upstream::Unrecorded { " (no cache record: used as it is)" } else { "" };
                super::tell!("calibration: from {}{note}", file.display());
                return Ok(pipeline::read_calibration_in(out, Some(&cap.root))?.rig);
            }
            Upstream::Stale => super::tell!(
                "calibration: {} was made from other inputs than {} has now; running the calibration stage",
                file.display(),
                cap.root.display()
            ),
        }
    } else {
        super::tell!("calibration: no {}; running the calibration stage", file.display());
    }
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
    let file = out.join("masks.json");
    if file.exists() {
        match pipeline::upstream_state(cap, out, Stage::Masks)? {
            Upstream::Current => {
                super::tell!("masks: from {}", file.display());
                return Ok(pipeline::read_masks(out)?);
            }
            // Masks made outside the presets are kept, unless the calibration they were
            // made against has been replaced since.
            Upstream::Unrecorded if !newer(&out.join("calibration.json"), &file) => {
                super::tell!("masks: from {} (no cache record: used as they are)", file.display());
                return Ok(pipeline::read_masks(out)?);
            }
            Upstream::Unrecorded => super::tell!(
                "masks: {} is older than the calibration beside it; running the mask stage",
                file.display()
            ),
            Upstream::Stale => super::tell!(
                "masks: {} was made from other inputs than {} has now; running the mask stage",
                file.display(),
                cap.root.display()
            ),
        }
    } else {
        super::tell!("masks: no {}; running the mask stage", file.display());
    }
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

/// True when `a` was modified after `b` (false when either time is unknown).
fn newer(a: &Path, b: &Path) -> bool {
    let mtime = |p: &Path| std::fs::metadata(p).and_then(|m| m.modified()).ok();
    matches!((mtime(a), mtime(b)), (Some(ta), Some(tb)) if ta > tb)
}
