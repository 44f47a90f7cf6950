//! `umbra eval OUT --gt CAPTURE/gt`: scores a result folder, writes `OUT/metrics.json`.

use std::path::PathBuf;

use anyhow::{Context, Result};
use umbra::capture::Capture;
use umbra::eval::{evaluate, gt_files_in, EvalOptions};

/// Arguments of `umbra eval`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The result folder (depth.exr, normal.exr, mesh.obj, masks/, calibration.json or rig.json).
    pub out: PathBuf,
    /// The ground truth: a capture's gt/ folder.
    #[arg(long)]
    pub gt: PathBuf,
    /// Also score shadow masks without pixels this close (px) to a true shadow edge.
    #[arg(long, default_value_t = 1)]
    pub edge_px: u32,
    /// Samples per mesh for Chamfer distance and F-score.
    #[arg(long, default_value_t = 50_000)]
    pub samples: usize,
}

pub fn run(a: Args) -> Result<()> {
    let mut opts =
        EvalOptions { shadow_edge_px: a.edge_px, mesh_samples: a.samples, ..EvalOptions::default() };
    // With the capture around gt/, its board gives the reference point of the light errors and
    // its loader checks the shadow names against lights/.
    let capture_root = a.gt.parent().filter(|p| p.join("capture.toml").is_file());
    let gt = match capture_root {
        Some(root) if a.gt.file_name().is_some_and(|n| n == "gt") => {
            let cap = Capture::load(root)?;
            opts.board = cap.config.board.clone();
            cap.gt
        }
        _ => gt_files_in(&a.gt)?,
    };
    let mut metrics = evaluate(&a.out, &gt, &opts)?;
    // The carved start beside the result, as the evaluation stage of `umbra run` scores it
    // (exported with the default export settings).
    if a.out.join("sdf_carved.bin").is_file() && a.out.join("rig.json").is_file() {
        let export = umbra::pipeline::Settings::default().export();
        metrics.hull = Some(Box::new(umbra::pipeline::score_hull(&gt, &opts, &export, &a.out)?));
    }
    // And the error against time, when OUT holds the reconstruction's snapshots.
    if a.out.join("rig.json").is_file() {
        let export = umbra::pipeline::export_for(umbra::pipeline::Settings::default().export(), &a.out)?;
        metrics.error_vs_time = umbra::pipeline::error_vs_time(&gt, &export, &a.out, &metrics)?;
    }
    let path = a.out.join("metrics.json");
    metrics.write_json(&path).with_context(|| format!("writing {}", path.display()))?;
    let json = serde_json::to_value(&metrics)?;
    let get = |p: &str| json.pointer(p).and_then(serde_json::Value::as_f64);
    let show = |name: &str, v: Option<f64>, unit: &str| {
        if let Some(v) = v {
            super::say!("{name:<22}{v:.6}{unit}");
        }
    };
    show("depth L1", get("/depth/l1/l1_m"), " m");
    show("depth L1 after ICP", get("/depth/l1_icp/l1_m"), " m");
    let over = json.pointer("/depth/nmze_over").and_then(serde_json::Value::as_str);
    show("nMZE", get("/depth/nmze"), if over == Some("object_mask") { " (object mask)" } else { "" });
    show("normal MAE", get("/normal/mae_deg"), " deg");
    show("  carved hull", get("/hull/normal/mae_deg"), " deg");
    show("Chamfer", get("/mesh/chamfer_m"), " m");
    show("F-score", get("/mesh/fscore"), "");
    show("shadow agreement", get("/shadow/agreement"), "");
    show("focal error", get("/calibration/focal_pct"), " %");
    show("principal point error", get("/calibration/principal_point_px"), " px");
    show("plane normal error", get("/calibration/plane_normal_deg"), " deg");
    show("plane offset error", get("/calibration/plane_offset_mm"), " mm");
    for s in &metrics.skipped {
        super::say!("skipped               {s}");
    }
    super::say!("wrote {}", path.display());
    Ok(())
}
