//! `umbra bench recon [CAPTURES...]`: reconstruction error against wall time.
//!
//! Each capture is reconstructed with its true calibration and masks (the reconstruction
//! alone is measured); at every checkpoint (50 steps) the current grid is exported and scored
//! against `gt/`. Evaluation time is kept off the clock. Writes `bench/recon.csv` and prints
//! a table.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use umbra::capture::Capture;
use umbra::eval::{self, EvalOptions};
use umbra::export::{self, ExportOptions};
use umbra::recon::checkpoint::Checkpoint;
use umbra::recon::input::{self, MaskSource};
use umbra::recon::{reconstruct_with, Control, Outcome, ReconConfig, SdfGrid};

/// Arguments of `umbra bench`.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub what: What,
}

/// What to benchmark.
#[derive(Debug, clap::Subcommand)]
pub enum What {
    /// Reconstruction error against time on captures with ground truth.
    Recon {
        /// Capture folders (default: fixtures/chair).
        captures: Vec<PathBuf>,
        /// Output folder for the CSV.
        #[arg(short, long, default_value = "bench")]
        out: PathBuf,
        /// Steps between measurements.
        #[arg(long, default_value_t = 50)]
        every: usize,
    },
}

struct Row {
    scene: String,
    step: usize,
    seconds: f64,
    depth_l1_pct: f64,
    normal_mae_deg: f64,
    chamfer_pct: f64,
    fscore: f64,
}

fn score(
    cap: &Capture,
    grid: &SdfGrid,
    rig: &umbra::rig::Rig,
    diameter: f64,
) -> Result<(f64, f64, f64, f64)> {
    let dir = tempfile_dir()?;
    let opts = ExportOptions { formats: vec![export::MeshFormat::Obj], ..ExportOptions::default() };
    export::write_all(grid, rig, &dir, &opts)?;
    let eo = EvalOptions { board: cap.config.board.clone(), mesh_samples: 20_000, ..EvalOptions::default() };
    let m = eval::evaluate(&dir, &cap.gt, &eo)?;
    let _ = std::fs::remove_dir_all(&dir);
    let d = m.depth.as_ref().and_then(|d| d.l1.l1_m).map_or(f64::NAN, |v| v / diameter * 100.0);
    let n = m.normal.as_ref().and_then(|n| n.mae_deg).unwrap_or(f64::NAN);
    let (c, f) = m.mesh.as_ref().map_or((f64::NAN, f64::NAN), |m| (m.chamfer_m / diameter * 100.0, m.fscore));
    Ok((d, n, c, f))
}

fn tempfile_dir() -> Result<PathBuf> {
    let dir = std::env::temp_dir().join(format!(
        "umbra-bench-{}-{}",
        std::process::id(),
        Instant::now().elapsed().as_nanos()
    ));
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    Ok(dir)
}

pub fn run(a: Args) -> Result<()> {
    let What::Recon { mut captures, out, every } = a.what;
    if captures.is_empty() {
        captures.push(PathBuf::from("fixtures/chair"));
    }
    let mut rows: Vec<Row> = Vec::new();
    for path in &captures {
        let cap = Capture::load(path)?;
        let scene =
            path.file_name().map_or_else(|| path.display().to_string(), |n| n.to_string_lossy().into_owned());
        let inp = input::from_capture(&cap, MaskSource::Truth)?;
        let diameter = 2.0 * inp.rig.bound.map_or(f64::NAN, |b| b.radius);
        let cfg = ReconConfig::default();
        let mut eval_seconds = 0.0;
        let mut err: Option<anyhow::Error> = None;
        let mut on_ck = |ck: &Checkpoint| {
            let t = Instant::now();
            match score(&cap, &ck.grid, &inp.rig, diameter) {
                Ok((d, n, c, f)) => rows.push(Row {
                    scene: scene.clone(),
                    step: ck.global_step,
                    seconds: ck.seconds - eval_seconds,
                    depth_l1_pct: d,
                    normal_mae_deg: n,
                    chamfer_pct: c,
                    fscore: f,
                }),
                Err(e) => err = Some(e),
            }
            eval_seconds += t.elapsed().as_secs_f64();
        };
        let control =
            Control { checkpoint_every: every, on_checkpoint: Some(&mut on_ck), ..Control::default() };
        let outcome = reconstruct_with(&inp, &cfg, control, |_, _, _| {})?;
        if let Some(e) = err {
            return Err(e);
        }
        if let Outcome::Done(o) = outcome {
            let seconds = o.log.last().map_or(0.0, |r| r.seconds) - eval_seconds;
            for (grid, step, label) in [(&o.carved, 0usize, "carved"), (&o.grid, o.log.len(), "final")] {
                let (d, n, c, f) = score(&cap, grid, &inp.rig, diameter)?;
                let secs = if label == "carved" { 0.0 } else { seconds };
                rows.push(Row {
                    scene: format!("{scene} ({label})"),
                    step,
                    seconds: secs,
                    depth_l1_pct: d,
                    normal_mae_deg: n,
                    chamfer_pct: c,
                    fscore: f,
                });
            }
        }
    }
    std::fs::create_dir_all(&out)?;
    let mut csv =
        String::from("scene,step,seconds,depth_l1_pct_diameter,normal_mae_deg,chamfer_pct_diameter,fscore\n");
    println!(
        "{:<24} {:>6} {:>8} {:>10} {:>10} {:>10} {:>7}",
        "scene", "step", "seconds", "depth L1 %", "normal deg", "Chamfer %", "F"
    );
    for r in &rows {
        csv += &format!(
            "{},{},{:.2},{:.4},{:.3},{:.4},{:.4}\n",
            r.scene, r.step, r.seconds, r.depth_l1_pct, r.normal_mae_deg, r.chamfer_pct, r.fscore
        );
        println!(
            "{:<24} {:>6} {:>8.1} {:>10.3} {:>10.2} {:>10.3} {:>7.3}",
            r.scene, r.step, r.seconds, r.depth_l1_pct, r.normal_mae_deg, r.chamfer_pct, r.fscore
        );
    }
    umbra::capture::image_io::write_atomic(&out.join("recon.csv"), csv.as_bytes())?;
    println!("wrote {}", out.join("recon.csv").display());
    Ok(())
}
