//! The reconstruction stage: [`reconstruct`] (the SDF from the rig and the masks, with
//! cancelling, checkpoints and resuming as [`Resume`] says, and a snapshot of the grid every
//! [`SNAPSHOT_EVERY_STEPS`] steps and at each level's end) and [`write_reconstruction`] for
//! `sdf.bin`, `sdf_carved.bin`, `recon_log.csv`, `recon.json` and `recon_snapshots/`;
//! [`recon_reads`] declares what it reads (its cache key).

use std::path::Path;
use std::sync::atomic::AtomicBool;

use crate::capture::Capture;
use crate::export::ExportOptions;
use crate::pipeline::cache::Reads;
use crate::pipeline::stages::masks::THRESHOLDED;
use crate::pipeline::{stage_err, MaskSet, PipelineError, Progress, Settings, Stage};
use crate::recon::shading::ShadingImages;
use crate::recon::{LogRow, ReconConfig, ReconInput, ReconOutput};
use crate::rig::Rig;

/// The stages whose outputs the reconstruction stage reads.
pub const RECON_UPSTREAM: &[Stage] = &[Stage::Calibration, Stage::Masks];

/// What the reconstruction stage reads (the runner's call of [`reconstruct`];
/// [`crate::pipeline::cache::Reads`]): the calibration's and the masks' outputs; the
/// preset's reconstruction settings (with and without a ground plane: the rig says which
/// applies); and, when the shading may be fitted (cues other than `shadows`), the `lights/`
/// photos, `dark.<ext>` and the capture's `encoding`
/// ([`crate::recon::input::shading_images`]).
pub fn recon_reads(cap: &Capture, settings: &Settings) -> Reads {
    let mut r = Reads { upstream: RECON_UPSTREAM, ..Reads::default() };
    for ground in [true, false] {
        r.setting("recon", serde_json::to_string(&settings.recon(ground)).unwrap_or_default());
    }
    if settings.cues != crate::recon::Cues::Shadows {
        r.files(cap.lights.iter().map(|i| i.path.clone())).files(cap.dark.clone());
        r.setting("encoding", format!("{:?}", cap.config.encoding));
    }
    r
}

/// Steps between the snapshots of the grid that the evaluation stage scores against time
/// (`recon_snapshots/`; rounded up to the camera-hit refresh). fixtures/chair at the default
/// preset: 5 snapshots (steps 50 to 250), 1.8 MB.
pub const SNAPSHOT_EVERY_STEPS: usize = 50;

/// What [`reconstruct`] does with the checkpoint file it is given.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Resume {
    /// Resume from it when it is there, readable and from the same settings and inputs; else
    /// start over (`umbra run`).
    #[default]
    IfValid,
    /// Resume from it; a missing or unreadable file, or one from other settings or inputs, is
    /// an error (`umbra recon --resume`).
    Required,
    /// Start over whatever the file holds (`umbra recon`); it is overwritten by the new
    /// checkpoints.
    Never,
}

/// Reconstruction stage. Checkpoints are written to `checkpoint` about every
/// [`Progress::checkpoint_every`] steps (50 unless the progress says otherwise; 0: never) and
/// handed to [`Progress::recon_checkpoint`]; `resume` says whether the run starts from that
/// file. When `cancel` is set it stops at the next checkpointable step, writes the checkpoint
/// and returns [`PipelineError::Cancelled`]; a later call that resumes from that file ends
/// with the same result as an uninterrupted run. The file is removed when the run finishes.
pub fn reconstruct(
    rig: &Rig,
    masks: &MaskSet,
    shading: Option<ShadingImages>,
    cfg: &ReconConfig,
    cancel: &AtomicBool,
    checkpoint: &Path,
    resume: Resume,
    progress: &mut dyn Progress,
) -> Result<ReconOutput, PipelineError> {
    use crate::recon::checkpoint::Checkpoint;
    let st = Stage::Reconstruction;
    let input = ReconInput {
        rig: rig.clone(),
        width: masks.width,
        height: masks.height,
        masks: masks.masks.clone(),
        confidence: masks.confidence.clone(),
        silhouette: masks.silhouette.clone(),
        // Masks thresholded from grouped photos are decoded again on the object as the
        // surface is fitted; given ones are kept.
        shading: shading.map(|s| ShadingImages { masks_from_photos: masks.source == THRESHOLDED, ..s }),
    };
    let mode = resume;
    let resume = match mode {
        // A checkpoint from other settings or inputs is ignored (it fails the config check or
        // the grid check) rather than trusted.
        Resume::IfValid => std::fs::read(checkpoint)
            .ok()
            .and_then(|b| Checkpoint::from_bytes(&b).ok())
            .filter(|ck| ck.config == *cfg),
        Resume::Required => {
            let bytes = std::fs::read(checkpoint).map_err(|e| stage_err(st, checkpoint, e))?;
            Some(Checkpoint::from_bytes(&bytes).map_err(|e| stage_err(st, checkpoint, e))?)
        }
        Resume::Never => None,
    };
    let every = progress.checkpoint_every();
    // Both callbacks report to `progress`, never at the same time.
    let progress = std::cell::RefCell::new(progress);
    let mut save = |ck: &Checkpoint| {
        if let Err(e) = crate::io::write_atomic(checkpoint, &ck.to_bytes()) {
            tracing::warn!("could not write {}: {e}", checkpoint.display());
        }
        progress.borrow_mut().recon_checkpoint(ck);
    };
    let mut progress = |s: usize, n: usize, row: &LogRow| progress.borrow_mut().recon_step(s, n, row);
    let control = crate::recon::Control {
        cancel: Some(cancel),
        resume: resume.clone(),
        checkpoint_every: every,
        on_checkpoint: Some(&mut save),
        snapshot_every: SNAPSHOT_EVERY_STEPS,
    };
    let outcome = match crate::recon::reconstruct_with(&input, cfg, control, &mut progress) {
        Err(crate::recon::ReconError::Resume(_)) if resume.is_some() && mode == Resume::IfValid => {
            let _ = std::fs::remove_file(checkpoint);
            let control = crate::recon::Control {
                cancel: Some(cancel),
                checkpoint_every: every,
                on_checkpoint: Some(&mut save),
                snapshot_every: SNAPSHOT_EVERY_STEPS,
                ..Default::default()
            };
            crate::recon::reconstruct_with(&input, cfg, control, &mut progress)
        }
        r => r,
    }
    .map_err(|e| match e {
        crate::recon::ReconError::Resume(_) => stage_err(st, checkpoint, e),
        e => stage_err(st, Path::new("sdf.bin"), e),
    })?;
    match outcome {
        crate::recon::Outcome::Done(out) => {
            let _ = std::fs::remove_file(checkpoint);
            Ok(*out)
        }
        crate::recon::Outcome::Cancelled(_) => Err(PipelineError::Cancelled { stage: st }),
    }
}

/// The cues that the reconstruction in `out` fitted, from its `recon.json`; `None` when there
/// is none (an SDF from elsewhere: its maps are exported as a shadows-only field's). A
/// `recon.json` that cannot be read or parsed is an error, not a silent change of the maps.
pub fn recorded_cues(out: &Path) -> Result<Option<crate::recon::CueReport>, PipelineError> {
    #[derive(serde::Deserialize)]
    struct ReconJson {
        cues: crate::recon::CueReport,
    }
    let p = out.join("recon.json");
    let st = Stage::Reconstruction;
    let text = match std::fs::read_to_string(&p) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(stage_err(st, &p, e)),
    };
    let r: ReconJson = serde_json::from_str(&text).map_err(|e| stage_err(st, &p, e))?;
    Ok(Some(r.cues))
}

/// The export settings for the reconstruction in `out`: `export`, with the normals' step
/// of the cues it fitted ([`recorded_cues`]).
pub fn export_for(export: ExportOptions, out: &Path) -> Result<ExportOptions, PipelineError> {
    let shading = recorded_cues(out)?.is_some_and(|c| c.shading);
    Ok(export.fitted(shading))
}

/// Writes `sdf.bin`, `sdf_carved.bin`, `recon_log.csv`, `recon.json` (which cues were
/// fitted, and why), `confidence.png` (which pixels the shadows hold) and the snapshots
/// (`recon_snapshots/`, [`crate::recon::snapshot`]); returns their names.
pub fn write_reconstruction(r: &ReconOutput, out: &Path) -> Result<Vec<String>, PipelineError> {
    let st = Stage::Reconstruction;
    for (name, g) in [("sdf.bin", &r.grid), ("sdf_carved.bin", &r.carved)] {
        let p = out.join(name);
        g.write(&p).map_err(|e| stage_err(st, &p, e))?;
    }
    let p = out.join(crate::recon::confidence::CONFIDENCE_PNG);
    r.confidence.write_png(&p).map_err(|e| stage_err(st, &p, e))?;
    let csv = crate::recon::log_csv(&r.log);
    let p = out.join("recon_log.csv");
    crate::io::write_atomic(&p, csv.as_bytes()).map_err(|e| stage_err(st, &p, e))?;
    let p = out.join("recon.json");
    let text = serde_json::to_string_pretty(&serde_json::json!({ "cues": r.cues }))
        .map_err(|e| stage_err(st, &p, e))?;
    crate::io::write_atomic(&p, text.as_bytes()).map_err(|e| stage_err(st, &p, e))?;
    let mut files: Vec<String> = vec![
        "sdf.bin".into(),
        "sdf_carved.bin".into(),
        "recon_log.csv".into(),
        "recon.json".into(),
        crate::recon::confidence::CONFIDENCE_PNG.into(),
    ];
    use crate::recon::snapshot::{write_snapshots, SNAPSHOT_DIR};
    let dir = out.join(SNAPSHOT_DIR);
    let snaps = write_snapshots(&r.snapshots, &r.log, &dir).map_err(|e| stage_err(st, &dir, e))?;
    files.extend(snaps.into_iter().map(|f| format!("{SNAPSHOT_DIR}/{f}")));
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn export_takes_the_normal_step_of_the_recorded_cues() {
        use crate::export::maps::{NORMAL_STEP_SHADING, NORMAL_STEP_SHADOWS};
        let dir = tempfile::tempdir().unwrap();
        let step = || export_for(ExportOptions::default(), dir.path()).unwrap().normal_step_voxels;
        // No recon.json (an SDF from elsewhere): the shadows-only step.
        assert_eq!(step(), NORMAL_STEP_SHADOWS);
        // A damaged one is an error that names it.
        std::fs::write(dir.path().join("recon.json"), "{ not json").unwrap();
        let err = export_for(ExportOptions::default(), dir.path()).unwrap_err().to_string();
        assert!(err.contains("recon.json"), "{err}");
        for shading in [true, false] {
            let cues = crate::recon::CueReport { shading, ..Default::default() };
            let text = serde_json::json!({ "cues": cues }).to_string();
            std::fs::write(dir.path().join("recon.json"), text).unwrap();
            assert_eq!(recorded_cues(dir.path()).unwrap().map(|c| c.shading), Some(shading));
            assert_eq!(step(), if shading { NORMAL_STEP_SHADING } else { NORMAL_STEP_SHADOWS });
        }
    }
}
