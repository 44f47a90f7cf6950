//! The whole job, capture folder to mesh and report: one function per stage, each taking
//! typed inputs and returning typed outputs, and a runner ([`run`]) that caches, times and
//! reports them.
//!
//! Stages, in order, and what they write into `OUT`:
//!
//! | stage | function | inputs | outputs |
//! |---|---|---|---|
//! | calibration | [`calibrate`] | `capture.toml`, `calib/`, `lightcal/`, (`gt/truth.json`) | `calibration.json`, `rig.json` |
//! | masks | [`masks`] | `lights/` or `masks/`, the rig, silhouette sources | `masks/<name>.png`, `silhouette.png`, `masks_overlay.png`, `masks.json` |
//! | reconstruction | [`reconstruct`] | rig, masks, [`ReconConfig`] | `sdf.bin`, `sdf_carved.bin`, `recon_log.csv` |
//! | export | [`export`] | `sdf.bin`, rig, [`ExportOptions`] | `mesh.obj`, `mesh.ply`, `mesh.glb`, `depth.exr`, `normal.exr`, `depth.png`, `normal.png`, `export.json` |
//! | evaluation | [`evaluate`] | the outputs above, `gt/` | `metrics.json` (skipped without `gt/`) |
//! | report | [`report::write_report`] | everything | `report.html` |
//!
//! **Fallbacks.** [`calibrate`] runs [`crate::calib::calibrate_rig`] (camera from `[camera]`
//! or `calib/`, board pose from `[ground] R t` or the ground image, lights given or from the
//! `lightcal/` pins). When that fails and the capture has `gt/truth.json`, the board pose and
//! lights come from the truth with a loud warning that travels into `calibration.json`, the
//! run summary and the report; without truth the failure is the stage's error. [`masks`]
//! uses `masks/` when given, else thresholds `lights/` ([`crate::capture::masks`]).
//!
//! **Caching** ([`cache`]): each stage's hash covers its input files' bytes, its settings
//! and its upstream stages' hashes; the stage is skipped when `OUT/.cache/<stage>.json`
//! holds the same hash and its outputs exist. A stage also reruns when a stage it depends
//! on ran in this run (or is forced). The record is removed before a stage runs and written
//! after its outputs, and every output is written to a temporary name and renamed, so an
//! interrupted or failed run leaves no truncated file and the next run redoes only the
//! stages that did not finish.
//!
//! **Interruption.** The runner takes a cancel flag (set by the CLI's Ctrl-C handler). It is
//! checked between stages and by the reconstruction at each checkpointable step (every
//! camera-hit refresh, 10 steps): it writes `OUT/.cache/recon_checkpoint.bin` and stops; the
//! next run with the same settings resumes from it and ends with the same result as an
//! uninterrupted run.

pub mod cache;
pub mod report;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::calib::{CalibOptions, IntrinsicsReport};
use crate::capture::config::{Encoding, Frame, GroundKind, LightKind, LightMethod};
use crate::capture::{image_io, Capture};
use crate::eval::{CalibrationFile, EvalOptions, Metrics};
use crate::export::{ExportOptions, ExportReport};
use crate::geom::{pose_from_rt, Pose};
use crate::recon::{LogRow, ReconConfig, ReconInput, ReconOutput, SdfGrid};
use crate::rig::{Bound, Ground, Light, Rig};
use cache::{CacheRecord, Fnv64};

/// The warning every stand-in stage gives.
pub const TRUTH_CALIBRATION_WARNING: &str =
    "calibration taken from ground truth: the rig calibration did not succeed on this capture";

/// Bumped when a stage's outputs change meaning, so old caches are not reused.
const CACHE_VERSION: u64 = 1;

/// The stages, in run order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Stage {
    /// Camera, ground plane, lights.
    Calibration,
    /// Shadow masks, silhouette.
    Masks,
    /// The SDF.
    Reconstruction,
    /// Meshes and maps.
    Export,
    /// Metrics against `gt/`.
    Evaluation,
    /// `report.html`.
    Report,
}

impl Stage {
    /// Every stage in run order.
    pub const ALL: [Stage; 6] = [
        Stage::Calibration,
        Stage::Masks,
        Stage::Reconstruction,
        Stage::Export,
        Stage::Evaluation,
        Stage::Report,
    ];

    /// The name used on the command line, in `.cache/` and in the summary.
    pub fn name(self) -> &'static str {
        match self {
            Stage::Calibration => "calibration",
            Stage::Masks => "masks",
            Stage::Reconstruction => "reconstruction",
            Stage::Export => "export",
            Stage::Evaluation => "evaluation",
            Stage::Report => "report",
        }
    }

    /// Parses a stage name (also `recon`, `eval`).
    pub fn parse(s: &str) -> Option<Stage> {
        match s.trim().to_ascii_lowercase().as_str() {
            "calibration" | "calib" => Some(Stage::Calibration),
            "masks" => Some(Stage::Masks),
            "reconstruction" | "recon" => Some(Stage::Reconstruction),
            "export" => Some(Stage::Export),
            "evaluation" | "eval" => Some(Stage::Evaluation),
            "report" => Some(Stage::Report),
            _ => None,
        }
    }

    /// The stages whose outputs this one reads.
    pub fn deps(self) -> &'static [Stage] {
        match self {
            Stage::Calibration => &[],
            Stage::Masks => &[Stage::Calibration],
            Stage::Reconstruction => &[Stage::Calibration, Stage::Masks],
            Stage::Export => &[Stage::Calibration, Stage::Reconstruction],
            Stage::Evaluation => &[Stage::Calibration, Stage::Masks, Stage::Export],
            Stage::Report => {
                &[Stage::Calibration, Stage::Masks, Stage::Reconstruction, Stage::Export, Stage::Evaluation]
            }
        }
    }

    /// True when `self` is `other` or reads (directly or not) its outputs.
    pub fn depends_on(self, other: Stage) -> bool {
        self == other || self.deps().iter().any(|d| d.depends_on(other))
    }
}

impl std::fmt::Display for Stage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Errors of a run. Every one names the stage, and where a file is involved, the file.
#[derive(Debug, Error)]
pub enum PipelineError {
    /// A stage failed.
    #[error("stage {stage}: {}: {cause}", file.display())]
    Stage {
        /// The stage.
        stage: Stage,
        /// The file involved (the output folder when none is more precise).
        file: PathBuf,
        /// What went wrong.
        cause: String,
    },
    /// Ctrl-C.
    #[error("stage {stage}: interrupted; finished stages are kept and the next run redoes this one")]
    Cancelled {
        /// The stage that was running.
        stage: Stage,
    },
}

fn stage_err(stage: Stage, file: &Path, cause: impl std::fmt::Display) -> PipelineError {
    PipelineError::Stage { stage, file: file.to_path_buf(), cause: cause.to_string() }
}

/// Time against accuracy.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Quality {
    /// Coarse grids, few steps: a look in seconds (the tests use it).
    Draft,
    /// The README's command: under 2 minutes on 2 cores.
    #[default]
    Default,
    /// The reconstruction's own defaults and a finer mesh.
    High,
}

impl Quality {
    /// Parses `draft`, `default` or `high`.
    pub fn parse(s: &str) -> Option<Quality> {
        match s {
            "draft" => Some(Quality::Draft),
            "default" => Some(Quality::Default),
            "high" => Some(Quality::High),
            _ => None,
        }
    }

    /// The reconstruction settings of the preset (timings in `README.md`).
    pub fn recon_config(self, ground: bool) -> ReconConfig {
        let base = ReconConfig::default();
        if !ground {
            // Everything seen is learned: a coarser start (the initial surface is far from the
            // shape), a finer end (the whole view is surface), more smoothing and a sharper
            // end of each level (s to 24 / voxel instead of 8: the soft visibility of a wide
            // surface blurs its relief; sine_surface normal MAE 7.43 -> 6.34 deg, cactus
            // 14.9 -> 13.5 deg; 32 is worse on both). Measured on DeepShadow's two scenes
            // (docs/recon.md).
            let base = ReconConfig {
                levels: vec![32, 64, 128],
                steps: vec![150, 150, 150],
                w_smooth: 0.1,
                sharpness_voxels: (3.0, 24.0),
                ..base
            };
            return match self {
                Quality::Draft => ReconConfig { levels: vec![32, 64], steps: vec![40, 40], ..base },
                Quality::Default => base,
                Quality::High => ReconConfig { steps: vec![200, 200, 250], ..base },
            };
        }
        match self {
            Quality::Draft => ReconConfig { levels: vec![32, 64], steps: vec![30, 30], batch: 8192, ..base },
            Quality::Default => base,
            Quality::High => ReconConfig { steps: vec![200, 300], ..base },
        }
    }

    /// Samples along the longest axis the mesh is extracted at (`None`: the grid's own).
    pub fn export_resolution(self) -> Option<usize> {
        match self {
            Quality::Draft | Quality::Default => None,
            Quality::High => Some(160),
        }
    }

    /// Surface samples per mesh for Chamfer and F-score.
    pub fn eval_samples(self) -> usize {
        match self {
            Quality::Draft => 20_000,
            Quality::Default | Quality::High => 50_000,
        }
    }
}

/// Everything a run can be told, serialised into the stage hashes.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Settings {
    /// The preset.
    pub quality: Quality,
    /// Overrides the preset's seed of the ray sampler.
    pub seed: Option<u64>,
    /// Overrides the preset's export resolution.
    pub export_resolution: Option<usize>,
}

impl Settings {
    /// Reconstruction settings for a rig with (`ground`) or without a ground plane.
    pub fn recon(&self, ground: bool) -> ReconConfig {
        let mut c = self.quality.recon_config(ground);
        if let Some(s) = self.seed {
            c.seed = s;
        }
        c
    }

    /// Export settings.
    pub fn export(&self) -> ExportOptions {
        ExportOptions {
            resolution: self.export_resolution.or(self.quality.export_resolution()),
            ..ExportOptions::default()
        }
    }

    /// Evaluation settings for a capture.
    pub fn eval(&self, cap: &Capture) -> EvalOptions {
        EvalOptions {
            board: cap.config.board.clone(),
            mesh_samples: self.quality.eval_samples(),
            ..EvalOptions::default()
        }
    }
}

// ---------------------------------------------------------------------------------------
// Calibration

/// Where each part of the rig came from.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CalibSources {
    /// `[camera]`, `calib/` or `gt/truth.json`.
    pub camera: String,
    /// `[ground] R t`, `gt/truth.json` or `none`.
    pub ground: String,
    /// `[lights] positions`, `[lights] directions` or `gt/truth.json`.
    pub lights: String,
}

/// Output of [`calibrate`].
#[derive(Clone, Debug, PartialEq)]
pub struct Calibration {
    /// The rig every later stage uses.
    pub rig: Rig,
    /// The intrinsics calibration when the camera came from `calib/`.
    pub intrinsics: Option<IntrinsicsReport>,
    /// Where each part came from.
    pub sources: CalibSources,
    /// Stand-ins used and other problems.
    pub warnings: Vec<String>,
}

/// `calibration.json`: the facts `eval` reads (camera, ground, lights) and the rest.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct CalibrationJson {
    #[serde(flatten)]
    facts: CalibrationFile,
    sources: CalibSources,
    warnings: Vec<String>,
    #[serde(default)]
    intrinsics: Option<IntrinsicsReport>,
}

/// Calibration stage: intrinsics, ground plane and lights (see the module doc for the
/// stand-ins used until the rig calibration lands).
pub fn calibrate(cap: &Capture) -> Result<Calibration, PipelineError> {
    let st = Stage::Calibration;
    let toml = cap.root.join("capture.toml");
    let mut warnings = Vec::new();
    let mut sources = CalibSources::default();
    let truth = cap.ground_truth().map_err(|e| stage_err(st, cap.gt.truth.as_deref().unwrap_or(&toml), e))?;
    let truth_path = cap.gt.truth.clone().unwrap_or_else(|| cap.root.join("gt/truth.json"));
    let mut used_truth = false;

    // The rig calibration proper (board pose from ground.<ext>, lights from lightcal/ pins)
    // whenever the capture does not give both; ground truth is only a fallback when it fails.
    let gives_pose = cap.config.ground.r.is_some() || cap.config.board.is_none();
    let gives_lights = cap.config.lights.method == LightMethod::Given;
    if !(gives_pose && gives_lights) {
        match crate::calib::calibrate_rig(cap, &crate::calib::RigOptions::default()) {
            Ok(rc) => {
                let sources = CalibSources {
                    camera: if rc.intrinsics.is_some() { "calib/".into() } else { "[camera]".into() },
                    ground: match rc.ground_source {
                        Some(crate::calib::rig::GroundSource::Given) => "[ground] R t".into(),
                        Some(crate::calib::rig::GroundSource::GroundImage) => {
                            "board corners in ground image".into()
                        }
                        Some(crate::calib::rig::GroundSource::LightsImages) => {
                            "board corners in lights/".into()
                        }
                        None => "none".into(),
                    },
                    lights: format!("{:?}", cap.config.lights.method).to_lowercase(),
                };
                return Ok(Calibration {
                    rig: rc.rig,
                    intrinsics: rc.intrinsics,
                    sources,
                    warnings: rc.notes,
                });
            }
            Err(e) if truth.is_some() => {
                let msg = format!("rig calibration failed ({e}); falling back to gt/truth.json");
                tracing::warn!("{msg}");
                warnings.push(msg);
            }
            Err(e) => return Err(stage_err(st, &cap.root, e)),
        }
    }

    let mut intrinsics = None;
    let camera = if let Some(c) = cap.given_camera() {
        sources.camera = "[camera]".into();
        c
    } else if !cap.calib.is_empty() {
        let board = cap.config.board.as_ref().ok_or_else(|| {
            stage_err(st, &toml, "calib/ photos need a [board] to calibrate the camera from")
        })?;
        let images = {
            use rayon::prelude::*;
            cap.calib
                .par_iter()
                .map(|i| {
                    let name =
                        i.path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
                    cap.load_grey(&i.path).map(|im| (name, im)).map_err(|e| stage_err(st, &i.path, e))
                })
                .collect::<Result<Vec<_>, _>>()?
        };
        let report = crate::calib::calibrate(&images, board, &CalibOptions::default())
            .map_err(|e| stage_err(st, &cap.root.join("calib"), e))?;
        sources.camera = "calib/".into();
        let cam = report.camera.clone();
        intrinsics = Some(report);
        cam
    } else if let Some(gt) = &truth {
        sources.camera = "gt/truth.json".into();
        used_truth = true;
        gt.camera()
    } else {
        return Err(stage_err(
            st,
            &toml,
            "no camera: give [camera] in capture.toml or checkerboard photos in calib/",
        ));
    };

    let has_board = cap.config.board.is_some();
    let given_pose = match (&cap.config.ground.r, &cap.config.ground.t) {
        (Some(r), Some(t)) => Some(pose_from_rt(r, t)),
        _ => None,
    };
    let cam_from_world: Pose = if !has_board {
        sources.ground = "none (no board: world = camera frame)".into();
        Pose::identity()
    } else if let Some(p) = given_pose {
        sources.ground = "[ground] R t".into();
        p
    } else if let Some(p) = truth.as_ref().and_then(|g| g.cam_from_board()) {
        sources.ground = "gt/truth.json".into();
        used_truth = true;
        p
    } else {
        return Err(stage_err(
            st,
            &toml,
            "no board pose: give [ground] R and t, or a ground.<ext> with the board fully visible",
        ));
    };
    let ground = if has_board && cap.config.ground.kind == GroundKind::Board {
        let n = cam_from_world.rotation * nalgebra::Vector3::z();
        Ground::Plane { n_cam: [n.x, n.y, n.z], d: -n.dot(&cam_from_world.translation.vector) }
    } else {
        Ground::None
    };

    let ls = &cap.config.lights;
    let to_cam_point = |p: &[f64; 3]| match ls.frame {
        Frame::Camera => *p,
        Frame::Board => {
            let q = cam_from_world * nalgebra::Point3::from(*p);
            [q.x, q.y, q.z]
        }
    };
    let to_cam_dir = |d: &[f64; 3]| match ls.frame {
        Frame::Camera => *d,
        Frame::Board => {
            let q = cam_from_world.rotation * nalgebra::Vector3::from(*d);
            [q.x, q.y, q.z]
        }
    };
    let lights: Vec<Light> = match (ls.method, &ls.positions, &ls.directions) {
        (LightMethod::Given, Some(p), _) if ls.kind == LightKind::Point => {
            sources.lights = "[lights] positions".into();
            p.iter().map(|p| Light::Point { pos_cam: to_cam_point(p) }).collect()
        }
        (LightMethod::Given, _, Some(d)) if ls.kind == LightKind::Directional => {
            sources.lights = "[lights] directions".into();
            d.iter().map(|d| Light::Directional { dir_cam: to_cam_dir(d) }).collect()
        }
        _ => match &truth {
            Some(gt) => {
                sources.lights = "gt/truth.json".into();
                used_truth = true;
                gt.lights_camera
                    .iter()
                    .map(|p| match gt.light_kind {
                        LightKind::Point => Light::Point { pos_cam: *p },
                        LightKind::Directional => Light::Directional { dir_cam: *p },
                    })
                    .collect()
            }
            None => {
                return Err(stage_err(
                    st,
                    &toml,
                    format!(
                        "no light positions: light calibration (method {:?}) found none; give [lights] method = \"given\" with positions or directions",
                        ls.method
                    ),
                ))
            }
        },
    };
    if lights.len() != cap.lights.len() {
        return Err(stage_err(
            st,
            if sources.lights == "gt/truth.json" { &truth_path } else { &toml },
            format!("{} lights for {} images in lights/", lights.len(), cap.lights.len()),
        ));
    }
    let bound = cap.config.object.as_ref().map(|o| Bound { center: o.center, radius: o.radius }).or(truth
        .as_ref()
        .and_then(|g| g.object_bound.as_ref())
        .map(|b| Bound { center: b.center, radius: b.radius }));
    if used_truth {
        tracing::warn!("{TRUTH_CALIBRATION_WARNING}");
        warnings.push(format!("{TRUTH_CALIBRATION_WARNING} ({})", truth_path.display()));
    }
    if let Some(r) = &intrinsics {
        warnings.extend(r.warnings.iter().map(|w| format!("intrinsics: {w}")));
    }
    Ok(Calibration {
        rig: Rig { camera, cam_from_world, has_board, ground, lights, bound },
        intrinsics,
        sources,
        warnings,
    })
}

/// Writes `calibration.json` and `rig.json`; returns their names.
pub fn write_calibration(c: &Calibration, out: &Path) -> Result<Vec<String>, PipelineError> {
    let st = Stage::Calibration;
    let path = out.join("calibration.json");
    let json = CalibrationJson {
        facts: CalibrationFile::from_rig(&c.rig),
        sources: c.sources.clone(),
        warnings: c.warnings.clone(),
        intrinsics: c.intrinsics.clone(),
    };
    let text = serde_json::to_string_pretty(&json).map_err(|e| stage_err(st, &path, e))?;
    image_io::write_atomic(&path, text.as_bytes()).map_err(|e| stage_err(st, &path, e))?;
    let rig = out.join("rig.json");
    c.rig.write_json(&rig).map_err(|e| stage_err(st, &rig, e))?;
    Ok(vec!["calibration.json".into(), "rig.json".into()])
}

/// Reads what [`write_calibration`] wrote.
pub fn read_calibration(out: &Path) -> Result<Calibration, PipelineError> {
    let st = Stage::Calibration;
    let rig_path = out.join("rig.json");
    let rig = Rig::read_json(&rig_path).map_err(|e| stage_err(st, &rig_path, e))?;
    let path = out.join("calibration.json");
    let text = std::fs::read_to_string(&path).map_err(|e| stage_err(st, &path, e))?;
    let json: CalibrationJson = serde_json::from_str(&text).map_err(|e| stage_err(st, &path, e))?;
    Ok(Calibration { rig, intrinsics: json.intrinsics, sources: json.sources, warnings: json.warnings })
}

// ---------------------------------------------------------------------------------------
// Masks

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
    /// Stand-ins used.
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

/// Mask stage: `masks/` when the capture gives them (used as they are), else the lights/
/// images thresholded against the calibrated rig's expected irradiance
/// ([`crate::capture::masks::threshold`]), with a confidence per pixel. The silhouette comes
/// from [`crate::capture::masks::silhouette`].
pub fn masks(cap: &Capture, rig: Option<&Rig>) -> Result<MaskSet, PipelineError> {
    let st = Stage::Masks;
    let obs = crate::capture::masks::threshold(cap, rig, &crate::capture::masks::MaskOptions::default())
        .map_err(|e| stage_err(st, &cap.root.join("lights"), e))?;
    let source = if cap.masks.is_empty() { "thresholded" } else { "masks/" };
    Ok(MaskSet {
        names: cap.lights.iter().map(|l| l.name.clone()).collect(),
        width: obs.width,
        height: obs.height,
        masks: obs.masks,
        confidence: Some(obs.confidence),
        silhouette: obs.silhouette,
        source: source.into(),
        warnings: Vec::new(),
    })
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
    image_io::write_atomic(&p, text.as_bytes()).map_err(|e| stage_err(st, &p, e))?;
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

// ---------------------------------------------------------------------------------------
// Reconstruction

/// Reconstruction stage. When `cancel` is set it stops at the next checkpointable step,
/// writes the checkpoint to `checkpoint` and returns [`PipelineError::Cancelled`]; a later
/// call with the same inputs and settings resumes from that file and ends with the same
/// result as an uninterrupted run. A checkpoint is also written every
/// [`Progress::checkpoint_every`] steps (50 unless the progress says otherwise) and handed to
/// [`Progress::recon_checkpoint`].
pub fn reconstruct(
    rig: &Rig,
    masks: &MaskSet,
    cfg: &ReconConfig,
    cancel: &AtomicBool,
    checkpoint: &Path,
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
    };
    // A checkpoint from other settings or inputs is ignored (it fails the config check or the
    // grid check) rather than trusted.
    let resume = std::fs::read(checkpoint)
        .ok()
        .and_then(|b| Checkpoint::from_bytes(&b).ok())
        .filter(|ck| ck.config == *cfg);
    let every = progress.checkpoint_every();
    // Both callbacks report to `progress`, never at the same time.
    let progress = std::cell::RefCell::new(progress);
    let mut save = |ck: &Checkpoint| {
        if let Err(e) = image_io::write_atomic(checkpoint, &ck.to_bytes()) {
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
    };
    let outcome = match crate::recon::reconstruct_with(&input, cfg, control, &mut progress) {
        Err(crate::recon::ReconError::Resume(_)) if resume.is_some() => {
            let _ = std::fs::remove_file(checkpoint);
            let control = crate::recon::Control {
                cancel: Some(cancel),
                checkpoint_every: every,
                on_checkpoint: Some(&mut save),
                ..Default::default()
            };
            crate::recon::reconstruct_with(&input, cfg, control, &mut progress)
        }
        r => r,
    }
    .map_err(|e| stage_err(st, Path::new("sdf.bin"), e))?;
    match outcome {
        crate::recon::Outcome::Done(out) => {
            let _ = std::fs::remove_file(checkpoint);
            Ok(*out)
        }
        crate::recon::Outcome::Cancelled(_) => Err(PipelineError::Cancelled { stage: st }),
    }
}

/// Writes `sdf.bin`, `sdf_carved.bin` and `recon_log.csv`; returns their names.
pub fn write_reconstruction(r: &ReconOutput, out: &Path) -> Result<Vec<String>, PipelineError> {
    let st = Stage::Reconstruction;
    for (name, g) in [("sdf.bin", &r.grid), ("sdf_carved.bin", &r.carved)] {
        let p = out.join(name);
        g.write(&p).map_err(|e| stage_err(st, &p, e))?;
    }
    let mut csv = String::from("level,step,seconds,shadow,eikonal,smooth,agreement\n");
    for r in &r.log {
        csv += &format!(
            "{},{},{:.3},{},{},{},{}\n",
            r.level, r.step, r.seconds, r.shadow, r.eikonal, r.smooth, r.agreement
        );
    }
    let p = out.join("recon_log.csv");
    image_io::write_atomic(&p, csv.as_bytes()).map_err(|e| stage_err(st, &p, e))?;
    Ok(vec!["sdf.bin".into(), "sdf_carved.bin".into(), "recon_log.csv".into()])
}

// ---------------------------------------------------------------------------------------
// Export and evaluation

/// Export stage: meshes and maps into `out` (through [`crate::export::write_all`]), plus
/// `export.json` with the mesh statistics.
pub fn export(
    grid: &SdfGrid,
    rig: &Rig,
    opts: &ExportOptions,
    out: &Path,
) -> Result<ExportReport, PipelineError> {
    let st = Stage::Export;
    let r =
        crate::export::write_all(grid, rig, out, opts).map_err(|e| stage_err(st, &out.join("sdf.bin"), e))?;
    let p = out.join("export.json");
    let json = serde_json::json!({
        "vertices": r.vertices, "triangles": r.triangles, "volume_m3": r.volume_m3,
        "dims": r.dims, "voxel_m": r.voxel, "bounds": [r.bounds.0, r.bounds.1],
        "mesh_seconds": r.mesh_seconds, "maps_seconds": r.maps_seconds,
    });
    image_io::write_atomic(&p, json.to_string().as_bytes()).map_err(|e| stage_err(st, &p, e))?;
    Ok(r)
}

/// Evaluation stage: scores `out` against the capture's `gt/`, writes `metrics.json`.
pub fn evaluate(cap: &Capture, opts: &EvalOptions, out: &Path) -> Result<Metrics, PipelineError> {
    let st = Stage::Evaluation;
    let m = crate::eval::evaluate(out, &cap.gt, opts).map_err(|e| stage_err(st, &cap.root.join("gt"), e))?;
    let p = out.join("metrics.json");
    m.write_json(&p).map_err(|e| stage_err(st, &p, e))?;
    Ok(m)
}

// ---------------------------------------------------------------------------------------
// The runner

/// What happened to a stage.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    /// Outputs in OUT were valid.
    Cached,
    /// Ran now.
    Ran,
    /// Not needed for this capture (evaluation without `gt/`).
    Skipped,
}

/// One stage in the summary.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct StageSummary {
    /// The stage.
    pub stage: Stage,
    /// Cached, ran or skipped.
    pub status: Status,
    /// Seconds this run spent on it (hashing and checking included).
    pub seconds: f64,
    /// Seconds it took when its outputs were made (the same as `seconds` when it ran).
    pub made_seconds: f64,
    /// Output files, relative to OUT.
    pub outputs: Vec<String>,
}

/// The run summary (`--json`).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RunSummary {
    /// The capture folder.
    pub capture: PathBuf,
    /// The output folder.
    pub out: PathBuf,
    /// The settings.
    pub settings: Settings,
    /// Stages in order.
    pub stages: Vec<StageSummary>,
    /// Stand-ins used and other warnings.
    pub warnings: Vec<String>,
    /// `metrics.json` when evaluated.
    pub metrics: Option<serde_json::Value>,
    /// Wall time of the run, seconds.
    pub seconds: f64,
}

/// Progress reporting of the runner; the CLI implements it with indicatif.
pub trait Progress {
    /// A stage starts running (not called for cached stages).
    fn stage_start(&mut self, _stage: Stage) {}
    /// A reconstruction step finished.
    fn recon_step(&mut self, _step: usize, _total: usize, _row: &LogRow) {}
    /// A stage is done.
    fn stage_done(&mut self, _summary: &StageSummary) {}
    /// Reconstruction steps between checkpoints (rounded up by the reconstruction to its
    /// camera-hit refresh interval); each is written for resuming and handed to
    /// [`Progress::recon_checkpoint`].
    fn checkpoint_every(&self) -> usize {
        50
    }
    /// A reconstruction checkpoint was taken (after it was written for resuming); `umbra
    /// bench` scores it. Its time counts in the stage's wall time.
    fn recon_checkpoint(&mut self, _ck: &crate::recon::checkpoint::Checkpoint) {}
}

/// No progress output.
pub struct Silent;
impl Progress for Silent {}

/// Options of [`run`].
pub struct RunOptions<'a> {
    /// The settings.
    pub settings: Settings,
    /// Rerun this stage and the ones that depend on it.
    pub force: Option<Stage>,
    /// Set to stop (Ctrl-C).
    pub cancel: &'a AtomicBool,
}

/// The per-stage hashes of a capture under `settings`.
pub fn stage_hashes(cap: &Capture, settings: &Settings) -> Result<Vec<(Stage, u64)>, PipelineError> {
    let hash_files = |stage: Stage, h: &mut Fnv64, files: &[PathBuf]| -> Result<(), PipelineError> {
        for f in files {
            h.file(f).map_err(|e| stage_err(stage, f, e))?;
        }
        Ok(())
    };
    let base = || {
        let mut h = Fnv64::default();
        h.u64(CACHE_VERSION);
        h
    };
    let toml = cap.root.join("capture.toml");
    let paths = |v: &[crate::capture::NamedImage]| v.iter().map(|i| i.path.clone()).collect::<Vec<_>>();

    let mut h = base();
    h.text("calibration");
    let mut files = vec![toml.clone()];
    files.extend(paths(&cap.calib));
    files.extend(paths(&cap.lightcal));
    files.extend(cap.gt.truth.iter().cloned());
    hash_files(Stage::Calibration, &mut h, &files)?;
    let h_cal = h.finish();

    let mut h = base();
    h.text("masks");
    let mut files = vec![toml.clone()];
    files.extend(paths(&cap.lights));
    files.extend(paths(&cap.masks));
    if cap.masks.is_empty() {
        files.extend(paths(&cap.gt.shadows));
        files.extend(cap.gt.mask.iter().cloned());
    }
    files.extend([&cap.ground, &cap.scene, &cap.object_mask].into_iter().flatten().cloned());
    hash_files(Stage::Masks, &mut h, &files)?;
    let h_masks = h.finish();

    let json = |v: &dyn ErasedSer| v.text();
    let h_recon = base()
        .text("recon")
        .u64(h_cal)
        .u64(h_masks)
        .text(&json(&settings.recon(cap.config.ground.kind == GroundKind::Board)))
        .finish();
    let h_export =
        base().text("export").u64(h_cal).u64(h_recon).text(&format!("{:?}", settings.export())).finish();
    let mut h = base();
    h.text("evaluation").u64(h_cal).u64(h_masks).u64(h_export).u64(settings.quality.eval_samples() as u64);
    let mut gt = vec![];
    gt.extend(
        [&cap.gt.truth, &cap.gt.depth, &cap.gt.normal, &cap.gt.mask, &cap.gt.mesh]
            .into_iter()
            .flatten()
            .cloned(),
    );
    gt.extend(paths(&cap.gt.shadows));
    hash_files(Stage::Evaluation, &mut h, &gt)?;
    let h_eval = h.finish();
    let h_report = base()
        .text("report")
        .u64(h_cal)
        .u64(h_masks)
        .u64(h_recon)
        .u64(h_export)
        .u64(h_eval)
        .text(&json(settings))
        .finish();
    Ok(vec![
        (Stage::Calibration, h_cal),
        (Stage::Masks, h_masks),
        (Stage::Reconstruction, h_recon),
        (Stage::Export, h_export),
        (Stage::Evaluation, h_eval),
        (Stage::Report, h_report),
    ])
}

/// Serialised settings for the hashes (a serialisation failure hashes as empty text, which
/// only costs a rerun).
trait ErasedSer {
    fn text(&self) -> String;
}
impl<T: Serialize> ErasedSer for T {
    fn text(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }
}

/// Data handed from stage to stage within a run, loaded from OUT when a stage was cached.
#[derive(Default)]
struct Ctx {
    calibration: Option<Calibration>,
    masks: Option<MaskSet>,
    grid: Option<SdfGrid>,
}

impl Ctx {
    fn calibration(&mut self, out: &Path) -> Result<&Calibration, PipelineError> {
        if self.calibration.is_none() {
            self.calibration = Some(read_calibration(out)?);
        }
        self.calibration.as_ref().ok_or_else(|| stage_err(Stage::Calibration, out, "not loaded"))
    }
    fn masks(&mut self, out: &Path) -> Result<&MaskSet, PipelineError> {
        if self.masks.is_none() {
            self.masks = Some(read_masks(out)?);
        }
        self.masks.as_ref().ok_or_else(|| stage_err(Stage::Masks, out, "not loaded"))
    }
    fn grid(&mut self, out: &Path) -> Result<&SdfGrid, PipelineError> {
        if self.grid.is_none() {
            let p = out.join("sdf.bin");
            self.grid = Some(SdfGrid::read(&p).map_err(|e| stage_err(Stage::Reconstruction, &p, e))?);
        }
        self.grid.as_ref().ok_or_else(|| stage_err(Stage::Reconstruction, out, "not loaded"))
    }
}

/// Runs every stage of `capture_dir` into `out`; see the module doc.
pub fn run(
    capture_dir: &Path,
    out: &Path,
    opts: &RunOptions,
    progress: &mut dyn Progress,
) -> Result<RunSummary, PipelineError> {
    let t_run = Instant::now();
    let cap = Capture::load(capture_dir).map_err(|e| stage_err(Stage::Calibration, capture_dir, e))?;
    std::fs::create_dir_all(out).map_err(|e| stage_err(Stage::Calibration, out, e))?;
    let hashes = stage_hashes(&cap, &opts.settings)?;
    let mut ctx = Ctx::default();
    let mut ran: Vec<Stage> = Vec::new();
    let mut stages = Vec::new();
    let mut warnings = Vec::new();
    let has_gt = cap.gt.any();
    for (stage, hash) in hashes {
        if opts.cancel.load(Ordering::Relaxed) {
            return Err(PipelineError::Cancelled { stage });
        }
        let t0 = Instant::now();
        let name = stage.name();
        if stage == Stage::Evaluation && !has_gt {
            let s = StageSummary {
                stage,
                status: Status::Skipped,
                seconds: 0.0,
                made_seconds: 0.0,
                outputs: vec![],
            };
            progress.stage_done(&s);
            stages.push(s);
            continue;
        }
        let forced = opts.force.is_some_and(|f| stage.depends_on(f));
        let upstream_ran = stage.deps().iter().any(|d| ran.contains(d));
        let cached = (!forced && !upstream_ran).then(|| cache::valid_record(out, name, hash)).flatten();
        if let Some(rec) = cached {
            let s = StageSummary {
                stage,
                status: Status::Cached,
                seconds: t0.elapsed().as_secs_f64(),
                made_seconds: rec.seconds,
                outputs: rec.outputs,
            };
            progress.stage_done(&s);
            stages.push(s);
            continue;
        }
        cache::invalidate(out, name).map_err(|e| stage_err(stage, &cache::record_path(out, name), e))?;
        progress.stage_start(stage);
        let outputs = match stage {
            Stage::Calibration => {
                let c = calibrate(&cap)?;
                let o = write_calibration(&c, out)?;
                ctx.calibration = Some(c);
                o
            }
            Stage::Masks => {
                let rig = ctx.calibration(out)?.rig.clone();
                let m = masks(&cap, Some(&rig))?;
                let o = write_masks(&m, &cap, out)?;
                // What the reconstruction reads is what is on disk (8-bit), cached or not.
                ctx.masks = Some(read_masks(out)?);
                o
            }
            Stage::Reconstruction => {
                let rig = ctx.calibration(out)?.rig.clone();
                let m = ctx.masks(out)?;
                let ckpt = out.join(".cache").join("recon_checkpoint.bin");
                let ground = matches!(rig.ground, crate::rig::Ground::Plane { .. });
                let r = reconstruct(&rig, m, &opts.settings.recon(ground), opts.cancel, &ckpt, progress)?;
                let o = write_reconstruction(&r, out)?;
                ctx.grid = Some(r.grid);
                o
            }
            Stage::Export => {
                let rig = ctx.calibration(out)?.rig.clone();
                let r = export(ctx.grid(out)?, &rig, &opts.settings.export(), out)?;
                let mut o: Vec<String> = r
                    .files
                    .iter()
                    .filter_map(|f| f.file_name().map(|n| n.to_string_lossy().into_owned()))
                    .collect();
                o.push("export.json".into());
                o
            }
            Stage::Evaluation => {
                evaluate(&cap, &opts.settings.eval(&cap), out)?;
                vec!["metrics.json".into()]
            }
            Stage::Report => {
                let mut partial = stages.clone();
                partial.push(StageSummary {
                    stage,
                    status: Status::Ran,
                    seconds: 0.0,
                    made_seconds: 0.0,
                    outputs: vec!["report.html".into()],
                });
                let cal = ctx.calibration(out)?.clone();
                report::write_report(&cap, out, &cal, &partial, &opts.settings)
                    .map_err(|(f, e)| stage_err(stage, &f, e))?;
                vec!["report.html".into()]
            }
        };
        let seconds = t0.elapsed().as_secs_f64();
        let rec = CacheRecord { hash: format!("{hash:016x}"), outputs: outputs.clone(), seconds };
        cache::store(out, name, &rec).map_err(|e| stage_err(stage, &cache::record_path(out, name), e))?;
        ran.push(stage);
        let s = StageSummary { stage, status: Status::Ran, seconds, made_seconds: seconds, outputs };
        progress.stage_done(&s);
        stages.push(s);
    }
    // Warnings are read back from the stage files, so a cached run reports them too.
    for (file, key) in [("calibration.json", "warnings"), ("masks.json", "warnings")] {
        if let Some(v) = read_json(&out.join(file)).and_then(|j| j.get(key).cloned()) {
            warnings.extend(v.as_array().into_iter().flatten().filter_map(|w| w.as_str().map(String::from)));
        }
    }
    Ok(RunSummary {
        capture: capture_dir.to_path_buf(),
        out: out.to_path_buf(),
        settings: opts.settings.clone(),
        stages,
        warnings,
        metrics: read_json(&out.join("metrics.json")).filter(|_| has_gt),
        seconds: t_run.elapsed().as_secs_f64(),
    })
}

fn read_json(path: &Path) -> Option<serde_json::Value> {
    serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()
}
