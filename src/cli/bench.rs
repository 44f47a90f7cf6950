//! `umbra bench [CAPTURES...]`: the whole pipeline on each capture, timed, its memory and its
//! error at each checkpoint measured ([`umbra::bench`]); writes `bench/results.csv`,
//! `bench/report.md` and a plot per scene.
//!
//! `umbra bench recon [CAPTURES...]`: reconstruction error against wall time. Each capture is
//! reconstructed with its true calibration and masks (the reconstruction alone is measured);
//! at every checkpoint (50 steps) the current grid is exported and scored against `gt/`.
//! Evaluation time is kept off the clock. Writes `bench/recon.csv` and prints a table.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;
use umbra::bench::{score_grid, BenchOptions};
use umbra::capture::Capture;
use umbra::eval::EvalOptions;
use umbra::export::{self, ExportOptions};
use umbra::pipeline::{Quality, Settings};
use umbra::recon::checkpoint::Checkpoint;
use umbra::recon::input::{self, MaskSource};
use umbra::recon::{reconstruct_with, Control, Cues, Outcome, ReconConfig, SdfGrid};

/// What `umbra bench` runs when given no capture.
const DEFAULT_CAPTURES: [&str; 4] =
    ["fixtures/chair", "fixtures/knot", "fixtures/deepshadow/cactus", "fixtures/deepshadow/sine_surface"];

/// Arguments of `umbra bench`.
#[derive(Debug, clap::Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct Args {
    #[command(subcommand)]
    pub what: Option<What>,
    #[command(flatten)]
    pub run: RunArgs,
}

/// `umbra bench [CAPTURES...]`.
#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// Capture folders, or DeepShadow scene folders (imported into OUT/captures/ first).
    /// Default: fixtures/chair, fixtures/knot and the two DeepShadow scenes in fixtures/.
    pub captures: Vec<PathBuf>,
    /// Output folder: results.csv, report.md, <scene>_error.svg and each run's outputs.
    #[arg(short, long, alias = "output", default_value = "bench")]
    pub out: PathBuf,
    /// Reconstruction steps between scored checkpoints.
    #[arg(long, default_value_t = 50)]
    pub every: usize,
    /// Quality preset of the runs.
    #[arg(long, value_enum, default_value_t = super::QualityArg::Default)]
    pub quality: super::QualityArg,
    /// Seed of the reconstruction's ray sampler (default: the preset's).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Cues of the runs, one row per capture and cue, so the gain in error and its cost in
    /// time are on one table.
    #[arg(long, value_enum, value_delimiter = ',', default_values_t = [Cues::Shadows, Cues::Auto])]
    pub cues: Vec<Cues>,
}

/// What to benchmark.
#[derive(Debug, clap::Subcommand)]
pub enum What {
    /// Reconstruction error against time on captures with ground truth.
    Recon {
        /// Capture folders (default: fixtures/chair).
        captures: Vec<PathBuf>,
        /// Output folder for the CSV.
        #[arg(short, long, alias = "output", default_value = "bench")]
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
    let scratch = std::env::temp_dir().join(format!("umbra-bench-{}", std::process::id()));
    let opts = ExportOptions { formats: vec![export::MeshFormat::Obj], ..ExportOptions::default() };
    let eo = EvalOptions { board: cap.config.board.clone(), mesh_samples: 20_000, ..EvalOptions::default() };
    let s = score_grid(grid, rig, &cap.gt, &opts, &eo, &scratch)?;
    let pct = |v: Option<f64>| v.map_or(f64::NAN, |v| v / diameter * 100.0);
    Ok((
        pct(s.depth_l1_m),
        s.normal_mae_deg.unwrap_or(f64::NAN),
        pct(s.chamfer_m),
        s.fscore.unwrap_or(f64::NAN),
    ))
}

fn run_bench(a: RunArgs) -> Result<()> {
    let quality: Quality = a.quality.into();
    let mut captures = a.captures;
    if captures.is_empty() {
        captures = DEFAULT_CAPTURES.iter().map(PathBuf::from).collect();
    }
    let opts = BenchOptions {
        settings: Settings { quality, seed: a.seed, export_resolution: None, ..Settings::default() },
        out: a.out,
        every: a.every,
        cues: a.cues,
    };
    let bar = super::progress("bench", None);
    bar.set_message(format!("{} captures x {} cues", captures.len(), opts.cues.len()));
    let results = umbra::bench::run(&captures, &opts);
    bar.finish_and_clear();
    let results = results?;
    super::say!("{:<16} {:<15} {:>8} {:>9}  error", "scene", "stage", "wall s", "peak MiB");
    for r in &results {
        for s in &r.stages {
            super::say!(
                "{:<16} {:<15} {:>8} {:>9}  {}",
                r.name,
                format!("{} {}", s.stage, if s.status == "ran" { "" } else { &s.status }),
                s.seconds.map_or("-".into(), |v| format!("{v:.2}")),
                s.peak_rss_mib.map_or("-".into(), |v| format!("{v:.0}")),
                s.error.as_deref().unwrap_or("")
            );
        }
        if let Some(f) = r.checkpoints.iter().find(|c| c.label == "final") {
            let e = &f.scores;
            let show = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.6}"));
            super::say!(
                "{:<16} final at {:.1} s: depth L1 ICP {} m, nMZE {}, normal MAE {} deg, Chamfer {} m, F {}",
                r.name,
                f.seconds,
                show(e.depth_l1_icp_m),
                show(e.nmze),
                show(e.normal_mae_deg),
                show(e.chamfer_m),
                show(e.fscore)
            );
        }
    }
    super::say!(
        "wrote {} and {}",
        opts.out.join("results.csv").display(),
        opts.out.join("report.md").display()
    );
    Ok(())
}

pub fn run(a: Args) -> Result<()> {
    let Some(What::Recon { mut captures, out, every }) = a.what else {
        return run_bench(a.run);
    };
    if captures.is_empty() {
        captures.push(PathBuf::from("fixtures/chair"));
    }
    let mut rows: Vec<Row> = Vec::new();
    let bar = super::progress("bench recon", Some(captures.len() as u64));
    for path in &captures {
        bar.set_message(path.display().to_string());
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
        bar.inc(1);
    }
    bar.finish_and_clear();
    std::fs::create_dir_all(&out)?;
    let mut csv =
        String::from("scene,step,seconds,depth_l1_pct_diameter,normal_mae_deg,chamfer_pct_diameter,fscore\n");
    super::say!(
        "{:<24} {:>6} {:>8} {:>10} {:>10} {:>10} {:>7}",
        "scene",
        "step",
        "seconds",
        "depth L1 %",
        "normal deg",
        "Chamfer %",
        "F"
    );
    for r in &rows {
        csv += &format!(
            "{},{},{:.2},{:.4},{:.3},{:.4},{:.4}\n",
            r.scene, r.step, r.seconds, r.depth_l1_pct, r.normal_mae_deg, r.chamfer_pct, r.fscore
        );
        super::say!(
            "{:<24} {:>6} {:>8.1} {:>10.3} {:>10.2} {:>10.3} {:>7.3}",
            r.scene,
            r.step,
            r.seconds,
            r.depth_l1_pct,
            r.normal_mae_deg,
            r.chamfer_pct,
            r.fscore
        );
    }
    umbra::io::write_atomic(&out.join("recon.csv"), csv.as_bytes())?;
    super::say!("wrote {}", out.join("recon.csv").display());
    Ok(())
}
