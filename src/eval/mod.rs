//! Evaluation: scores a result folder against a capture's ground truth (`gt/`).
//!
//! [`evaluate`] reads whatever the result folder holds and computes every metric it can:
//!
//! | result file | truth | metric |
//! |---|---|---|
//! | `depth.exr` (channel `Z`, camera z-depth, 0 = no surface) | `depth.exr`, `mask.png` | depth L1 in the mask, depth L1 after ICP, nMZE |
//! | `normal.exr` (`R G B` = camera-frame unit normal) | `normal.exr`, `mask.png` | normal MAE (degrees) |
//! | `mesh.obj` (board frame; camera frame without a board) | `mesh.obj` | Chamfer, F-score at 1 % of the bound diameter |
//! | `masks/<name>.png` (255 lit, 0 shadow) | `shadow/<name>.png` | shadow-mask agreement |
//! | `calibration.json` or `rig.json` | `truth.json` | focal %, principal point px, plane angle and offset, light position % |
//!
//! The formulas are in [`metrics`]; the alignment in [`icp`]. Where a file is missing, the metric
//! is left out of [`Metrics`] and the reason is listed in `skipped`, so `metrics.json` always says
//! what was and was not scored. Frames and units: `docs/conventions.md`.

pub mod deepshadow;
pub mod icp;
pub mod metrics;

use std::path::{Path, PathBuf};

use nalgebra::{Point3, Vector3};
use serde::Serialize;
use thiserror::Error;

use crate::calib::file::CalibrationFile;
use crate::calib::CalibError;
use crate::capture::config::{BoardSpec, Encoding, LightKind};
use crate::capture::{image_io, CaptureError, GroundTruth, GroundTruthFiles};
use crate::geom::{pose_from_rt, CameraModel};
use crate::mesh::{Mesh, MeshError};
use crate::rig::Rig;
use icp::IcpOptions;
use metrics::{Map, NormalMap};

/// Everything that can go wrong while evaluating.
#[derive(Debug, Error)]
pub enum EvalError {
    /// A capture or image file could not be read.
    #[error(transparent)]
    Capture(#[from] CaptureError),
    /// A mesh could not be read.
    #[error(transparent)]
    Mesh(#[from] MeshError),
    /// Two maps that must have one size do not.
    #[error("{what}: the result is {}x{} but the truth is {}x{}", est.0, est.1, gt.0, gt.1)]
    SizeMismatch {
        /// Which maps.
        what: String,
        /// Result size.
        est: (u32, u32),
        /// Truth size.
        gt: (u32, u32),
    },
    /// A file that parses but holds something unusable.
    #[error("{}: {msg}", path.display())]
    BadFile {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        msg: String,
    },
    /// An I/O error on a file.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A `calibration.json` that cannot be read.
    #[error(transparent)]
    Calibration(#[from] CalibError),
    /// Inputs that cannot be scored together.
    #[error("{0}")]
    Invalid(String),
    /// `rig.json` cannot be read.
    #[error(transparent)]
    Rig(#[from] crate::rig::RigFileError),
}

/// Settings of [`evaluate`].
#[derive(Clone, Debug, PartialEq)]
pub struct EvalOptions {
    /// The capture's board, for the board centre that light errors are relative to.
    pub board: Option<BoardSpec>,
    /// Shadow agreement also reported without pixels this close (px) to a true shadow edge.
    pub shadow_edge_px: u32,
    /// F-score threshold as a fraction of the bound diameter.
    pub fscore_fraction: f64,
    /// Samples per mesh for Chamfer and F-score.
    pub mesh_samples: usize,
    /// Seed of the mesh sampling.
    pub seed: u64,
    /// ICP settings.
    pub icp: IcpOptions,
}

impl Default for EvalOptions {
    fn default() -> Self {
        EvalOptions {
            board: None,
            shadow_edge_px: 1,
            fscore_fraction: 0.01,
            mesh_samples: 50_000,
            seed: 0,
            icp: IcpOptions::default(),
        }
    }
}

/// Depth metrics.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DepthMetrics {
    /// Plain L1 in the object mask.
    pub l1: metrics::DepthL1,
    /// L1 after ICP (needs the true camera).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub l1_icp: Option<metrics::DepthL1Icp>,
    /// Min-max normalised depth error, over [`DepthMetrics::nmze_over`].
    pub nmze: f64,
    /// The pixels nMZE is taken over.
    pub nmze_over: NmzeRegion,
    /// False surface: pixels with an estimated depth outside the true object mask, as a share
    /// of the mask's pixels. Only where the estimate's depth map holds the object alone (a
    /// known ground, [`NmzeRegion::ObjectMask`]): there a depth outside the mask is a surface
    /// that is not there, such as a skin grown on the board.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub false_area: Option<f64>,
}

/// The pixels nMZE is taken over.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum NmzeRegion {
    /// Every pixel (ShadowNeuS's definition), when the estimate covers the view: scenes
    /// without a ground plane, where everything seen is learned.
    AllPixels,
    /// The true object mask, when the estimate's depth map holds the object alone (a known
    /// ground is analytic and not rendered into `depth.exr`) and the truth's holds the ground
    /// too: over all pixels the ground would count as missing and nMZE would say nothing about
    /// the object (fixtures/chair: 0.93).
    ObjectMask,
}

/// Share of the true depth's pixels outside the object mask that the estimate must cover for
/// nMZE to be taken over all pixels.
const COVERS_VIEW: f64 = 0.05;

/// Whether `est` has depth (almost) only inside `mask` while `gt` has it outside too.
fn estimate_is_object_only(est: &Map, gt: &Map, mask: &[bool]) -> bool {
    let (mut gt_out, mut both_out) = (0usize, 0usize);
    for ((e, g), m) in est.data.iter().zip(&gt.data).zip(mask) {
        if !*m && metrics::depth_valid(*g) {
            gt_out += 1;
            both_out += usize::from(metrics::depth_valid(*e));
        }
    }
    gt_out > 0 && (both_out as f64) < COVERS_VIEW * gt_out as f64
}

/// Pixels of `est` with a depth outside `mask`, over the pixels of `mask`.
fn false_area(est: &Map, mask: &[bool]) -> f64 {
    let outside = est.data.iter().zip(mask).filter(|(e, m)| !**m && metrics::depth_valid(**e)).count();
    let inside = mask.iter().filter(|m| **m).count();
    outside as f64 / inside.max(1) as f64
}

/// `map` with the pixels outside `mask` set to no depth.
fn masked(map: &Map, mask: &[bool]) -> Map {
    let data = map.data.iter().zip(mask).map(|(v, m)| if *m { *v } else { 0.0 }).collect();
    Map { width: map.width, height: map.height, data }
}

/// Shadow-mask agreement over all lights scored.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ShadowMetrics {
    /// Mean agreement over the lights, all pixels.
    pub agreement: f64,
    /// Mean agreement without pixels within `edge_px` of a true shadow edge.
    pub agreement_off_edges: f64,
    /// The edge band excluded, px.
    pub edge_px: u32,
    /// Per light (name, agreement, agreement off edges).
    pub per_light: Vec<(String, f64, f64)>,
}

/// Calibration errors against `truth.json`.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct CalibrationMetrics {
    /// |fx_est - fx| / fx and the same for fy, mean, percent.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub focal_pct: Option<f64>,
    /// Distance between the principal points, px.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub principal_point_px: Option<f64>,
    /// Angle between the board-plane normals (camera frame), degrees.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub plane_normal_deg: Option<f64>,
    /// Difference of the plane's distances from the camera centre, millimetres.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub plane_offset_mm: Option<f64>,
    /// Per point light: |L_est - L| as a percentage of |L - reference| (see `light_reference`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub light_position_pct: Option<Vec<f64>>,
    /// Per directional light: angle between the directions, degrees.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub light_direction_deg: Option<Vec<f64>>,
    /// What the light distance is measured from: "board centre", "object bound centre",
    /// "depth centroid" or "camera centre".
    #[serde(skip_serializing_if = "Option::is_none")]
    pub light_reference: Option<String>,
}

/// `metrics.json`.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Metrics {
    /// Depth metrics.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub depth: Option<DepthMetrics>,
    /// Normal MAE.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub normal: Option<metrics::NormalMae>,
    /// Chamfer and F-score.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mesh: Option<metrics::MeshMetrics>,
    /// Shadow-mask agreement.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub shadow: Option<ShadowMetrics>,
    /// Calibration errors.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub calibration: Option<CalibrationMetrics>,
    /// Metrics not computed, and why.
    pub skipped: Vec<String>,
    /// The carved hull (the reconstruction's start, `sdf_carved.bin`) exported and scored the
    /// same way, for comparison; written by the pipeline's evaluation stage.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hull: Option<Box<Metrics>>,
    /// The reconstruction's error against its clock: the hull at 0 s, its snapshots, the
    /// result at the end; written by the pipeline's evaluation stage when `OUT` holds the
    /// reconstruction's snapshots.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub error_vs_time: Vec<ErrorPoint>,
}

/// One point of `metrics.json` `error_vs_time`: the errors `umbra eval` takes from the depth
/// and normal maps (no mesh), of one grid of the reconstruction.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ErrorPoint {
    /// `hull` (the carved start, `sdf_carved.bin`), `snapshot` or `final` (`sdf.bin`).
    pub label: String,
    /// Level of a snapshot's grid.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub level: Option<usize>,
    /// Reconstruction steps done.
    pub step: usize,
    /// Seconds of the reconstruction's clock (that of `recon_log.csv`).
    pub secs: f64,
    /// Normal MAE inside the true mask, degrees.
    pub normal_deg: Option<f64>,
    /// Depth L1 inside the true mask, millimetres.
    pub depth_l1_mm: Option<f64>,
    /// Pixels of the true mask with a true depth where the grid shows no surface, percent.
    pub missing_pct: Option<f64>,
}

impl ErrorPoint {
    /// The point of a grid whose depth and normal scores are `depth` and `normal`.
    pub fn new(
        label: &str,
        level: Option<usize>,
        step: usize,
        secs: f64,
        depth: Option<&metrics::DepthL1>,
        normal: Option<&metrics::NormalMae>,
    ) -> Self {
        ErrorPoint {
            label: label.into(),
            level,
            step,
            secs,
            normal_deg: normal.and_then(|n| n.mae_deg),
            depth_l1_mm: depth.and_then(|d| d.l1_m).map(|m| m * 1e3),
            missing_pct: depth.map(|d| d.missing_fraction * 100.0),
        }
    }

    /// The point of a scored result (`metrics.json`, or its `hull`).
    pub fn from_metrics(label: &str, step: usize, secs: f64, m: &Metrics) -> Self {
        Self::new(label, None, step, secs, m.depth.as_ref().map(|d| &d.l1), m.normal.as_ref())
    }
}

impl Metrics {
    /// Writes `metrics.json` atomically.
    pub fn write_json(&self, path: &Path) -> Result<(), EvalError> {
        let text = serde_json::to_string_pretty(self).map_err(|e| EvalError::Invalid(e.to_string()))?;
        crate::io::write_atomic(path, text.as_bytes())
            .map_err(|source| EvalError::Io { path: path.into(), source })
    }
}

/// Reads a single-channel EXR (`Y`, `Z`, or the first channel) as a [`Map`].
pub fn read_depth(path: &Path) -> Result<Map, EvalError> {
    let img = image_io::load_exr(path)?;
    let img = if img.channels == 1 {
        img
    } else {
        // An RGB depth (as DeepShadow writes) has three equal channels: take the first.
        let data = img.data.chunks(img.channels as usize).map(|c| c[0]).collect();
        image_io::ImageF32 { channels: 1, data, ..img }
    };
    Ok(Map { width: img.width, height: img.height, data: img.data })
}

/// Reads an `R G B` normal EXR.
pub fn read_normals(path: &Path) -> Result<NormalMap, EvalError> {
    let img = image_io::load_exr(path)?;
    if img.channels != 3 {
        return Err(EvalError::BadFile {
            path: path.into(),
            msg: "a normal map needs channels R, G and B".into(),
        });
    }
    let data = img.data.chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
    Ok(NormalMap { width: img.width, height: img.height, data })
}

/// Reads an 8/16-bit mask or shadow PNG as values in [0, 1] (no sRGB decoding: masks are
/// fractions, not light).
pub fn read_mask(path: &Path) -> Result<Map, EvalError> {
    let img = image_io::load_linear(path, Encoding::Linear)?.to_grey();
    Ok(Map { width: img.width, height: img.height, data: img.data })
}

/// The ground-truth files in a `gt/` folder on its own (without the capture around it; the
/// shadow masks are then taken as they are named, not checked against `lights/`).
pub fn gt_files_in(gt_dir: &Path) -> Result<GroundTruthFiles, EvalError> {
    if !gt_dir.is_dir() {
        return Err(EvalError::BadFile { path: gt_dir.into(), msg: "not a folder".into() });
    }
    let existing = |name: &str| Some(gt_dir.join(name)).filter(|p| p.is_file());
    Ok(GroundTruthFiles {
        truth: existing("truth.json"),
        depth: existing("depth.exr"),
        normal: existing("normal.exr"),
        mask: existing("mask.png"),
        mesh: existing("mesh.obj"),
        shadows: crate::capture::list_images(&gt_dir.join("shadow"))?.unwrap_or_default(),
    })
}

/// Scores the result folder `out_dir` against the ground truth `gt`.
pub fn evaluate(out_dir: &Path, gt: &GroundTruthFiles, opts: &EvalOptions) -> Result<Metrics, EvalError> {
    let mut m = Metrics::default();
    let truth = gt.truth.as_deref().map(GroundTruth::read).transpose()?;
    let camera = truth.as_ref().map(GroundTruth::camera);
    let gt_mask = gt.mask.as_deref().map(read_mask).transpose()?.map(|m| m.to_mask(0.5));
    let gt_depth = gt.depth.as_deref().map(read_depth).transpose()?;

    let est_depth = out_dir.join("depth.exr");
    match (&gt_depth, est_depth.is_file()) {
        (Some(gd), true) => {
            let ed = read_depth(&est_depth)?;
            let mask = gt_mask.as_deref();
            let l1 = metrics::depth_l1(&ed, gd, mask)?;
            let l1_icp = match &camera {
                Some(c) => Some(metrics::depth_l1_icp(c, &ed, gd, mask, &opts.icp)?),
                None => {
                    m.skipped.push("depth L1 after ICP: no gt/truth.json (camera)".into());
                    None
                }
            };
            let object_only = mask.is_some_and(|mk| estimate_is_object_only(&ed, gd, mk));
            let nmze = match (object_only, mask) {
                (true, Some(mk)) => metrics::nmze(&masked(&ed, mk), &masked(gd, mk))?,
                _ => metrics::nmze(&ed, gd)?,
            };
            let nmze_over = if object_only { NmzeRegion::ObjectMask } else { NmzeRegion::AllPixels };
            let false_area = match (object_only, mask) {
                (true, Some(mk)) => Some(false_area(&ed, mk)),
                _ => None,
            };
            m.depth = Some(DepthMetrics { l1, l1_icp, nmze, nmze_over, false_area });
        }
        (None, _) => m.skipped.push("depth: no gt/depth.exr".into()),
        (_, false) => m.skipped.push(format!("depth: no {}", est_depth.display())),
    }

    let est_normal = out_dir.join("normal.exr");
    match (&gt.normal, est_normal.is_file()) {
        (Some(gn), true) => {
            let (en, gn) = (read_normals(&est_normal)?, read_normals(gn)?);
            m.normal = Some(metrics::normal_mae(&en, &gn, gt_mask.as_deref())?);
        }
        (None, _) => m.skipped.push("normal: no gt/normal.exr".into()),
        (_, false) => m.skipped.push(format!("normal: no {}", est_normal.display())),
    }

    let est_mesh = out_dir.join("mesh.obj");
    match (&gt.mesh, est_mesh.is_file()) {
        (Some(gm), true) => {
            let (em, gm) = (Mesh::read_obj(&est_mesh)?, Mesh::read_obj(gm)?);
            let diameter = match truth.as_ref().and_then(|t| t.object_bound.as_ref()) {
                Some(b) => 2.0 * b.radius,
                None => {
                    gm.bounds().map(|(lo, hi)| (Vector3::from(hi) - Vector3::from(lo)).norm()).unwrap_or(0.0)
                }
            };
            let tau = opts.fscore_fraction * diameter;
            m.mesh = Some(metrics::mesh_metrics(&em, &gm, tau, opts.mesh_samples, opts.seed)?);
        }
        (None, _) => m.skipped.push("mesh: no gt/mesh.obj".into()),
        (_, false) => m.skipped.push(format!("mesh: no {}", est_mesh.display())),
    }

    let masks_dir = out_dir.join("masks");
    if gt.shadows.is_empty() {
        m.skipped.push("shadow: no gt/shadow/".into());
    } else {
        let mut per_light = Vec::new();
        for s in &gt.shadows {
            let p = masks_dir.join(format!("{}.png", s.name));
            if !p.is_file() {
                continue;
            }
            let (e, g) = (read_mask(&p)?, read_mask(&s.path)?);
            let all = metrics::shadow_agreement(&e, &g, None)?;
            let off = metrics::shadow_agreement(&e, &g, Some(opts.shadow_edge_px))?;
            per_light.push((s.name.clone(), all.agreement, off.agreement));
        }
        if per_light.is_empty() {
            m.skipped.push(format!("shadow: no masks in {} named as gt/shadow/", masks_dir.display()));
        } else {
            let n = per_light.len() as f64;
            m.shadow = Some(ShadowMetrics {
                agreement: per_light.iter().map(|x| x.1).sum::<f64>() / n,
                agreement_off_edges: per_light.iter().map(|x| x.2).sum::<f64>() / n,
                edge_px: opts.shadow_edge_px,
                per_light,
            });
        }
    }

    let calib_path = out_dir.join("calibration.json");
    let rig_path = out_dir.join("rig.json");
    let est_calib = if calib_path.is_file() {
        Some(CalibrationFile::read(&calib_path)?)
    } else if rig_path.is_file() {
        let rig = Rig::read_json(&rig_path)?;
        Some(CalibrationFile::from_rig(&rig))
    } else {
        None
    };
    match (&truth, est_calib) {
        (Some(t), Some(c)) => {
            let depth_centroid = match (&gt_depth, &camera) {
                (Some(d), Some(cam)) => centroid(cam, d, gt_mask.as_deref()),
                _ => None,
            };
            m.calibration = Some(calibration_errors(&c, t, opts.board.as_ref(), depth_centroid));
        }
        (None, _) => m.skipped.push("calibration: no gt/truth.json".into()),
        (_, None) => m.skipped.push(format!("calibration: no {} or rig.json", calib_path.display())),
    }
    Ok(m)
}

fn centroid(camera: &CameraModel, depth: &Map, mask: Option<&[bool]>) -> Option<Vector3<f64>> {
    let pts = metrics::depth_to_points(camera, depth, mask);
    (!pts.is_empty()).then(|| pts.iter().fold(Vector3::zeros(), |a, p| a + p.1.coords) / pts.len() as f64)
}

/// Calibration errors of `est` against `truth` (fields absent on either side are skipped).
///
/// The light error is relative to the light's distance from a reference point of the scene,
/// in this order of preference: the centre of the board's inner-corner grid (needs `board` and
/// the true pose), the object bound's centre, `depth_centroid` (camera frame), the camera centre.
pub fn calibration_errors(
    est: &CalibrationFile,
    truth: &GroundTruth,
    board: Option<&BoardSpec>,
    depth_centroid: Option<Vector3<f64>>,
) -> CalibrationMetrics {
    let mut out = CalibrationMetrics::default();
    let tc = truth.camera();
    if let Some(c) = &est.camera {
        if let (Some(fx), Some(fy)) = (c.fx, c.fy) {
            out.focal_pct = Some(50.0 * ((fx - tc.fx).abs() / tc.fx + (fy - tc.fy).abs() / tc.fy));
        }
        if let (Some(cx), Some(cy)) = (c.cx, c.cy) {
            out.principal_point_px = Some(((cx - tc.cx).powi(2) + (cy - tc.cy).powi(2)).sqrt());
        }
    }
    let cam_from_board = truth.cam_from_board();
    if let (Some(g), Some(tp)) = (&est.ground, &cam_from_board) {
        if let (Some(r), Some(t)) = (&g.r, &g.t) {
            let ep = pose_from_rt(r, t);
            // Board plane in the camera frame: normal n = R e_z, distance from the camera n . t.
            let (ne, nt) = (ep.rotation * Vector3::z(), tp.rotation * Vector3::z());
            out.plane_normal_deg = Some(ne.dot(&nt).clamp(-1.0, 1.0).acos().to_degrees());
            let (de, dt) = (ne.dot(&ep.translation.vector), nt.dot(&tp.translation.vector));
            out.plane_offset_mm = Some((de - dt).abs() * 1000.0);
        }
    }
    if let Some(lights) = &est.lights {
        let reference = match (board, &cam_from_board, &truth.object_bound) {
            (Some(b), Some(p), _) => {
                let c = Point3::new(
                    0.5 * (b.inner_corners[0] as f64 - 1.0) * b.square,
                    0.5 * (b.inner_corners[1] as f64 - 1.0) * b.square,
                    0.0,
                );
                Some(((p * c).coords, "board centre"))
            }
            (_, p, Some(ob)) => {
                let c = Point3::from(Vector3::from(ob.center));
                Some((p.map_or(c, |p| p * c).coords, "object bound centre"))
            }
            _ => depth_centroid.map(|c| (c, "depth centroid")),
        };
        let (ref_cam, ref_name) = reference.unwrap_or((Vector3::zeros(), "camera centre"));
        match truth.light_kind {
            LightKind::Point => {
                let errs: Vec<f64> = lights
                    .iter()
                    .zip(&truth.lights_camera)
                    .filter_map(|(l, t)| {
                        let (e, t) = (Vector3::from(l.position_camera?), Vector3::from(*t));
                        Some(100.0 * (e - t).norm() / (t - ref_cam).norm().max(1e-12))
                    })
                    .collect();
                if !errs.is_empty() {
                    out.light_position_pct = Some(errs);
                    out.light_reference = Some(ref_name.into());
                }
            }
            LightKind::Directional => {
                let errs: Vec<f64> = lights
                    .iter()
                    .zip(&truth.lights_camera)
                    .filter_map(|(l, t)| {
                        let (e, t) = (Vector3::from(l.direction_camera?), Vector3::from(*t));
                        Some((e.normalize().dot(&t.normalize())).clamp(-1.0, 1.0).acos().to_degrees())
                    })
                    .collect();
                if !errs.is_empty() {
                    out.light_direction_deg = Some(errs);
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calib::file::{CalibCamera, CalibGround, CalibLight};

    fn truth() -> GroundTruth {
        GroundTruth {
            k: [[500.0, 0.0, 100.0], [0.0, 500.0, 80.0], [0.0, 0.0, 1.0]],
            dist: [0.0; 5],
            width: 200,
            height: 160,
            r: Some([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]),
            t: Some([-0.1, 0.05, 0.5]),
            lights_camera: vec![[0.3, -0.4, 0.1], [-0.2, -0.3, 0.2]],
            lights_board: None,
            light_kind: LightKind::Point,
            pins: vec![],
            object_bound: None,
            calib_poses: None,
        }
    }

    #[test]
    fn calibration_errors_known_values() {
        let t = truth();
        // Board pose tilted by 2 degrees about x, plane moved 3 mm along its normal.
        let tilt = nalgebra::Rotation3::from_axis_angle(&Vector3::x_axis(), 2f64.to_radians());
        let r_true = nalgebra::Matrix3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0);
        let r_est = tilt.matrix() * r_true;
        let mut r = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                r[i][j] = r_est[(i, j)];
            }
        }
        let n_est = r_est * Vector3::z();
        let t_true = Vector3::new(-0.1, 0.05, 0.5);
        let d_true = (r_true * Vector3::z()).dot(&t_true);
        // Choose t_est with n_est . t_est = d_true + 0.003.
        let t_est = t_true + n_est * (d_true + 0.003 - n_est.dot(&t_true));
        let board = BoardSpec { inner_corners: [9, 6], square: 0.02 };
        let centre_cam = Vector3::new(-0.1 + 0.08, 0.05 - 0.05, 0.5);
        let l0 = Vector3::from(t.lights_camera[0]);
        let dist0 = (l0 - centre_cam).norm();
        let est = CalibrationFile {
            camera: Some(CalibCamera {
                fx: Some(505.0),
                fy: Some(495.0),
                cx: Some(103.0),
                cy: Some(84.0),
                dist: None,
            }),
            ground: Some(CalibGround { r: Some(r), t: Some([t_est.x, t_est.y, t_est.z]) }),
            lights: Some(vec![
                CalibLight {
                    position_camera: Some([l0.x + 0.05 * dist0, l0.y, l0.z]),
                    ..CalibLight::default()
                },
                CalibLight::default(),
            ]),
        };
        let m = calibration_errors(&est, &t, Some(&board), None);
        assert!((m.focal_pct.unwrap() - 1.0).abs() < 1e-12);
        assert!((m.principal_point_px.unwrap() - 5.0).abs() < 1e-12);
        assert!((m.plane_normal_deg.unwrap() - 2.0).abs() < 1e-9);
        assert!((m.plane_offset_mm.unwrap() - 3.0).abs() < 1e-9);
        let lp = m.light_position_pct.unwrap();
        assert_eq!(lp.len(), 1);
        assert!((lp[0] - 5.0).abs() < 1e-9, "{lp:?}");
        assert_eq!(m.light_reference.as_deref(), Some("board centre"));
    }

    #[test]
    fn nmze_region_follows_what_the_estimate_covers() {
        // 4 x 1: object in pixels 0-1, board (truth only) in 2-3.
        let map = |d: [f32; 4]| Map { width: 4, height: 1, data: d.to_vec() };
        let gt = map([1.0, 1.5, 2.0, 2.5]);
        let mask = [true, true, false, false];
        assert!(estimate_is_object_only(&map([1.0, 1.5, 0.0, 0.0]), &gt, &mask));
        assert!(!estimate_is_object_only(&map([1.0, 1.5, 2.0, 2.4]), &gt, &mask));
        // Inside the mask the object-only estimate is exact.
        let e = masked(&map([1.0, 1.5, 0.0, 0.0]), &mask);
        assert_eq!(metrics::nmze(&e, &masked(&gt, &mask)).unwrap(), 0.0);
        // Over all pixels the missing board counts as error 1 in half the pixels, and the
        // object's normalisation is stretched by the board's depths: (0 + 2/3 + 1 + 1) / 4.
        assert!((metrics::nmze(&e, &gt).unwrap() - (2.0 / 3.0 + 2.0) / 4.0).abs() < 1e-12);
    }
}
