//! The evaluation stage: [`evaluate`] scores the outputs against the capture's `gt/` and
//! writes `metrics.json`, with the carved hull ([`score_hull`]) and the reconstruction's
//! error against time ([`error_vs_time`], from its snapshots) beside the result;
//! [`eval_reads`] declares what it reads (its cache key).

use std::path::Path;

use crate::capture::Capture;
use crate::capture::GroundTruthFiles;
use crate::eval::{ErrorPoint, EvalOptions, Metrics};
use crate::export::ExportOptions;
use crate::pipeline::cache::Reads;
use crate::pipeline::{stage_err, PipelineError, Settings, Stage};

/// The stages whose outputs the evaluation stage reads.
pub const EVAL_UPSTREAM: &[Stage] = &[Stage::Calibration, Stage::Masks, Stage::Reconstruction, Stage::Export];

/// What the evaluation stage reads: the outputs of calibration, masks, reconstruction (its
/// snapshots and `sdf_carved.bin`) and export, every file of `gt/`, and the evaluation
/// settings (`[board]` and the sample count).
pub fn eval_reads(cap: &Capture, settings: &Settings) -> Reads {
    let mut r = Reads { upstream: EVAL_UPSTREAM, ..Reads::default() };
    r.files(gt_files(cap));
    r.setting("eval", format!("{:?}", settings.eval(cap)));
    r
}

/// Every file of the capture's `gt/`.
pub(crate) fn gt_files(cap: &Capture) -> Vec<std::path::PathBuf> {
    let gt = &cap.gt;
    let mut files: Vec<_> =
        [&gt.truth, &gt.depth, &gt.normal, &gt.mask, &gt.mesh].into_iter().flatten().cloned().collect();
    files.extend(gt.shadows.iter().map(|i| i.path.clone()));
    files
}

/// Evaluation stage: scores `out` against the capture's `gt/`, the carved hull beside it
/// when `out` holds one (`sdf_carved.bin`, exported with `export` into a scratch folder that
/// is removed after) and the error against time when it holds snapshots
/// ([`error_vs_time`]), writes `metrics.json`.
pub fn evaluate(
    cap: &Capture,
    opts: &EvalOptions,
    export: &ExportOptions,
    out: &Path,
) -> Result<Metrics, PipelineError> {
    let st = Stage::Evaluation;
    let mut m =
        crate::eval::evaluate(out, &cap.gt, opts).map_err(|e| stage_err(st, &cap.root.join("gt"), e))?;
    let carved = out.join("sdf_carved.bin");
    if carved.is_file() {
        m.hull = Some(Box::new(score_hull(&cap.gt, opts, export, out)?));
    }
    m.error_vs_time = error_vs_time(&cap.gt, export, out, &m)?;
    let p = out.join("metrics.json");
    m.write_json(&p).map_err(|e| stage_err(st, &p, e))?;
    Ok(m)
}

/// The carved hull of `out` (`sdf_carved.bin`, with `rig.json`) scored against `gt` by
/// [`score_grid`] in a scratch folder beside it: depth, normals and mesh (its masks and
/// calibration are the reconstruction's own, so those are not repeated). `umbra eval` calls
/// it as the evaluation stage does.
pub fn score_hull(
    gt: &GroundTruthFiles,
    opts: &EvalOptions,
    export: &ExportOptions,
    out: &Path,
) -> Result<Metrics, PipelineError> {
    let st = Stage::Evaluation;
    let carved = out.join("sdf_carved.bin");
    let grid = crate::recon::SdfGrid::read(&carved).map_err(|e| stage_err(st, &carved, e))?;
    let rig_path = out.join("rig.json");
    let rig = crate::rig::Rig::read_json(&rig_path)
        .map_err(|e| PipelineError::Rig { stage: st, source: Box::new(e) })?;
    // The carved hull never met the shading term: its normals are a shadows-only field's.
    let export = export.clone().fitted(false);
    let mut m = score_grid(&grid, &rig, gt, &export, opts, &out.join(".hull-eval"))?;
    m.shadow = None;
    m.calibration = None;
    m.skipped.clear();
    Ok(m)
}

/// Exports `grid` (OBJ and maps, else as `export`) into `scratch` (emptied first and removed
/// after) and scores it against `gt`: the error of a grid as `umbra export` + `umbra eval`
/// would give it.
pub fn score_grid(
    grid: &crate::recon::SdfGrid,
    rig: &crate::rig::Rig,
    gt: &GroundTruthFiles,
    export: &ExportOptions,
    opts: &EvalOptions,
    scratch: &Path,
) -> Result<Metrics, PipelineError> {
    let st = Stage::Evaluation;
    let _ = std::fs::remove_dir_all(scratch);
    std::fs::create_dir_all(scratch).map_err(|e| stage_err(st, scratch, e))?;
    let export = ExportOptions { formats: vec![crate::export::MeshFormat::Obj], ..export.clone() };
    let scored = crate::export::write_all(grid, rig, scratch, &export)
        .map_err(|e| stage_err(st, scratch, e))
        .and_then(|_| crate::eval::evaluate(scratch, gt, opts).map_err(|e| stage_err(st, scratch, e)));
    let _ = std::fs::remove_dir_all(scratch);
    scored
}

/// The reconstruction's error against its clock, when `out` holds its snapshots
/// (`recon_snapshots/index.json`; empty otherwise): the carved hull at 0 s and the result at
/// the run's end, both as `metrics` scored them ([`Metrics::hull`] and the result's own
/// depth L1 and normal MAE), and between them each snapshot by [`score_snapshot`]. Only
/// the scores of the depth and normal maps: the mesh's Chamfer distance would take an
/// export and 50 000 samples per point.
pub fn error_vs_time(
    gt: &GroundTruthFiles,
    export: &ExportOptions,
    out: &Path,
    metrics: &Metrics,
) -> Result<Vec<ErrorPoint>, PipelineError> {
    use crate::recon::snapshot::{read_index, SNAPSHOT_DIR, SNAPSHOT_INDEX};
    let st = Stage::Evaluation;
    let dir = out.join(SNAPSHOT_DIR);
    if !dir.join(SNAPSHOT_INDEX).is_file() {
        return Ok(Vec::new());
    }
    let index = read_index(&dir).map_err(|e| stage_err(st, &dir.join(SNAPSHOT_INDEX), e))?;
    let rig_path = out.join("rig.json");
    let rig = crate::rig::Rig::read_json(&rig_path)
        .map_err(|e| PipelineError::Rig { stage: st, source: Box::new(e) })?;
    let truth = TrueMaps::read(gt)?;
    let mut points = Vec::with_capacity(index.snapshots.len() + 2);
    if let Some(h) = &metrics.hull {
        points.push(ErrorPoint::from_metrics("hull", 0, 0.0, h));
    }
    for s in &index.snapshots {
        let p = dir.join(&s.file);
        let grid = crate::recon::SdfGrid::read(&p).map_err(|e| stage_err(st, &p, e))?;
        let (depth, normal) =
            score_snapshot(&grid, &rig, export, &truth).map_err(|e| stage_err(st, &p, e))?;
        points.push(ErrorPoint::new(
            "snapshot",
            Some(s.level),
            s.step,
            s.seconds,
            depth.as_ref(),
            normal.as_ref(),
        ));
    }
    if let Some(end) = index.end {
        points.push(ErrorPoint::from_metrics("final", end.step, end.seconds, metrics));
    }
    Ok(points)
}

/// The true maps the snapshots are scored against (those `gt/` has).
pub struct TrueMaps {
    depth: Option<crate::eval::metrics::Map>,
    normal: Option<crate::eval::metrics::NormalMap>,
    mask: Option<Vec<bool>>,
}

impl TrueMaps {
    /// Reads `gt/depth.exr`, `gt/normal.exr` and `gt/mask.png`, those there are.
    pub fn read(gt: &GroundTruthFiles) -> Result<Self, PipelineError> {
        let st = Stage::Evaluation;
        fn err(st: Stage, p: &Path) -> impl FnOnce(crate::eval::EvalError) -> PipelineError + '_ {
            move |e| stage_err(st, p, e)
        }
        let depth =
            gt.depth.as_deref().map(|p| crate::eval::read_depth(p).map_err(err(st, p))).transpose()?;
        let normal =
            gt.normal.as_deref().map(|p| crate::eval::read_normals(p).map_err(err(st, p))).transpose()?;
        let mask = gt.mask.as_deref().map(|p| crate::eval::read_mask(p).map_err(err(st, p))).transpose()?;
        Ok(TrueMaps { depth, normal, mask: mask.map(|m| m.to_mask(0.5)) })
    }
}

/// The depth and normal maps that `export` would render of `grid` (its resolution and
/// ground clip; in memory, the values `depth.exr` and `normal.exr` would hold, as f32 EXR is
/// lossless), scored as [`crate::eval::evaluate`] scores those files: depth L1 (with the
/// missing share) and normal MAE inside the true mask.
pub fn score_snapshot(
    grid: &crate::recon::SdfGrid,
    rig: &crate::rig::Rig,
    export: &ExportOptions,
    truth: &TrueMaps,
) -> Result<(Option<crate::eval::metrics::DepthL1>, Option<crate::eval::metrics::NormalMae>), String> {
    use crate::eval::metrics::{depth_l1, normal_mae, Map, NormalMap};
    use crate::export::marching::{Clip, Field};
    let normal_step_m = export.normal_step_voxels * grid.voxel;
    let film_m = crate::export::maps::film_height_m(grid.voxel);
    let resampled;
    let grid = match export.resolution {
        Some(n) => {
            resampled = crate::export::resample(grid, n).map_err(|e| e.to_string())?;
            &resampled
        }
        None => grid,
    };
    let clip = if export.clip_ground { crate::export::clip_for(rig) } else { Clip::None };
    let maps = crate::export::maps::render_maps(&Field::new(grid, clip), rig, normal_step_m, film_m);
    let (w, h) = (maps.width, maps.height);
    let mask = truth.mask.as_deref();
    let depth = truth
        .depth
        .as_ref()
        .map(|gd| depth_l1(&Map { width: w, height: h, data: maps.depth_m }, gd, mask))
        .transpose()
        .map_err(|e| e.to_string())?;
    let normal = truth
        .normal
        .as_ref()
        .map(|gn| normal_mae(&NormalMap { width: w, height: h, data: maps.normal_cam }, gn, mask))
        .transpose()
        .map_err(|e| e.to_string())?;
    Ok((depth, normal))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::metrics::{DepthL1, NormalMae};
    use crate::eval::DepthMetrics;

    fn scored(l1_m: f64, missing: f64, mae_deg: f64) -> Metrics {
        Metrics {
            depth: Some(DepthMetrics {
                l1: DepthL1 { l1_m: Some(l1_m), pixels: 100, missing_fraction: missing },
                l1_icp: None,
                nmze: 0.0,
                nmze_over: crate::eval::NmzeRegion::ObjectMask,
                false_area: None,
            }),
            normal: Some(NormalMae { mae_deg: Some(mae_deg), median_deg: None, pixels: 100 }),
            ..Metrics::default()
        }
    }

    /// The series as metrics.json holds it: in step order, the hull first and the result
    /// last, millimetres and percent.
    #[test]
    fn error_vs_time_in_metrics_json() {
        let mut m = scored(0.001, 0.02, 8.0);
        let hull = scored(0.004, 0.0, 30.0);
        let snap = ErrorPoint::new(
            "snapshot",
            Some(0),
            50,
            12.5,
            m.depth.as_ref().map(|d| &d.l1),
            Some(&NormalMae { mae_deg: Some(12.0), median_deg: None, pixels: 9 }),
        );
        m.error_vs_time = vec![
            ErrorPoint::from_metrics("hull", 0, 0.0, &hull),
            snap,
            ErrorPoint::from_metrics("final", 300, 30.0, &m),
        ];
        m.hull = Some(Box::new(hull));
        let tmp = tempfile::tempdir().unwrap();
        let p = tmp.path().join("metrics.json");
        m.write_json(&p).unwrap();
        let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
        let s = v["error_vs_time"].as_array().expect("error_vs_time in metrics.json");
        let col = |k: &str| s.iter().map(|p| p[k].clone()).collect::<Vec<_>>();
        assert_eq!(col("label"), ["hull", "snapshot", "final"]);
        assert_eq!(col("step"), [0, 50, 300]);
        assert_eq!(col("secs"), [0.0, 12.5, 30.0]);
        assert_eq!(col("normal_deg"), [30.0, 12.0, 8.0]);
        // 4 mm and 1 mm, 0 % and 2 % (to the last bit: f64 products).
        let mm: Vec<f64> = s.iter().map(|p| p["depth_l1_mm"].as_f64().unwrap()).collect();
        assert!((mm[0] - 4.0).abs() < 1e-12 && (mm[2] - 1.0).abs() < 1e-12, "{mm:?}");
        let pct: Vec<f64> = s.iter().map(|p| p["missing_pct"].as_f64().unwrap()).collect();
        assert!(pct[0] == 0.0 && (pct[2] - 2.0).abs() < 1e-12, "{pct:?}");
        assert_eq!(s[1]["level"], 0);
        assert!(s[0].get("level").is_none(), "the hull has no level");
        // Without snapshots the key is left out.
        let plain = scored(0.001, 0.0, 8.0);
        let v = serde_json::to_value(&plain).unwrap();
        assert!(v.get("error_vs_time").is_none());
    }
}
