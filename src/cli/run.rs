//! `umbra run CAPTURE -o OUT`: every stage, cached, with progress and a report.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::Result;
use indicatif::{ProgressBar, ProgressStyle};
use umbra::pipeline::{
    self, PipelineError, Progress, Quality, RunOptions, Settings, Stage, StageSummary, Status,
};
use umbra::recon::LogRow;

use super::{tell, Interrupted};

/// Arguments of `umbra run`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The capture folder.
    pub capture: PathBuf,
    /// Output folder (outputs and the cache in OUT/.cache).
    #[arg(short, long, alias = "output")]
    pub out: PathBuf,
    /// Preset (README lists time and error of each).
    #[arg(long, value_enum, default_value_t = super::QualityArg::Default)]
    pub quality: super::QualityArg,
    /// Rerun these stages and the stages after them that use their outputs, cached or not.
    #[arg(long, value_enum, value_name = "STAGE", num_args = 1.., value_delimiter = ',')]
    pub rerun: Vec<StageArg>,
    /// Seed of the reconstruction's ray sampler (default: the preset's).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Mesh extraction resolution, samples along the longest axis (default: the preset's).
    #[arg(long, value_name = "N")]
    pub resolution: Option<usize>,
    /// Cues to fit: `auto` uses the photos' shading with the shadows when it fits the
    /// Lambertian model, `shadows` the binary shadows alone, `shading` both whatever the fit.
    #[arg(long, value_enum, default_value_t = umbra::recon::Cues::Auto)]
    pub cues: umbra::recon::Cues,
    /// Print a machine-readable summary on stdout.
    #[arg(long)]
    pub json: bool,
}

/// The stages on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum StageArg {
    /// Camera, board plane, lights.
    #[value(alias = "calib")]
    Calibration,
    /// Shadow masks.
    Masks,
    /// The SDF.
    #[value(alias = "recon")]
    Reconstruction,
    /// Meshes and maps.
    Export,
    /// Metrics against gt/.
    #[value(alias = "eval")]
    Evaluation,
    /// report.html.
    Report,
}

impl From<StageArg> for Stage {
    fn from(s: StageArg) -> Self {
        match s {
            StageArg::Calibration => Stage::Calibration,
            StageArg::Masks => Stage::Masks,
            StageArg::Reconstruction => Stage::Reconstruction,
            StageArg::Export => Stage::Export,
            StageArg::Evaluation => Stage::Evaluation,
            StageArg::Report => Stage::Report,
        }
    }
}

/// Set by SIGINT; the runner (and `umbra recon`) polls it.
pub(super) static CANCEL: AtomicBool = AtomicBool::new(false);

extern "C" fn on_sigint(_: libc::c_int) {
    // A second Ctrl-C leaves at once; atomic writes keep the outputs whole.
    if CANCEL.swap(true, Ordering::SeqCst) {
        unsafe { libc::_exit(130) };
    }
}

pub(super) fn install_sigint() {
    // SAFETY: the handler only touches an atomic and calls _exit, both async-signal-safe.
    unsafe {
        libc::signal(libc::SIGINT, on_sigint as extern "C" fn(libc::c_int) as libc::sighandler_t);
        libc::signal(libc::SIGTERM, on_sigint as extern "C" fn(libc::c_int) as libc::sighandler_t);
    }
}

/// indicatif progress on stderr: a bar for the reconstruction, a line per stage.
struct Bars {
    quiet: bool,
    bar: Option<ProgressBar>,
}

impl Progress for Bars {
    fn stage_start(&mut self, stage: Stage) {
        if self.quiet {
            return;
        }
        let bar = if stage == Stage::Reconstruction {
            let b = ProgressBar::new(0);
            b.set_style(
                ProgressStyle::with_template("{prefix:>14} {bar:30} {pos}/{len} {msg} eta {eta}")
                    .unwrap_or_else(|_| ProgressStyle::default_bar()),
            );
            b
        } else {
            let b = ProgressBar::new_spinner();
            b.set_style(
                ProgressStyle::with_template("{prefix:>14} {spinner} {elapsed}")
                    .unwrap_or_else(|_| ProgressStyle::default_spinner()),
            );
            b.enable_steady_tick(std::time::Duration::from_millis(120));
            b
        };
        if !std::io::stderr().is_terminal() {
            bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
        }
        bar.set_prefix(stage.name());
        self.bar = Some(bar);
    }

    fn recon_step(&mut self, step: usize, total: usize, row: &LogRow) {
        if let Some(b) = &self.bar {
            b.set_length(total as u64);
            b.set_position(step as u64 + 1);
            b.set_message(format!("L{} loss {:.4} agree {:.3}", row.level, row.shadow, row.agreement));
        }
    }

    fn stage_done(&mut self, s: &StageSummary) {
        if let Some(b) = self.bar.take() {
            b.finish_and_clear();
        }
        if !self.quiet {
            let status = match s.status {
                Status::Cached => "cached",
                Status::Ran => "ran",
                Status::Skipped => "skipped",
            };
            eprintln!("{:>14} {status:<8} {:>7.2} s", s.stage.name(), s.seconds);
        }
    }
}

pub fn run(a: Args, quiet: bool) -> Result<()> {
    let quality: Quality = a.quality.into();
    // Every stage reads (directly or not) the outputs of every stage before it, so rerunning
    // the earliest one named reruns all the others named too.
    let force =
        a.rerun.iter().map(|&s| Stage::from(s)).min_by_key(|s| Stage::ALL.iter().position(|x| x == s));
    install_sigint();
    let settings = Settings { quality, seed: a.seed, export_resolution: a.resolution, cues: a.cues };
    let opts = RunOptions { settings, force, cancel: &CANCEL };
    let mut bars = Bars { quiet, bar: None };
    let summary = match pipeline::run(&a.capture, &a.out, &opts, &mut bars) {
        Ok(s) => s,
        Err(e) => {
            if let Some(b) = bars.bar.take() {
                b.abandon();
            }
            if let PipelineError::Cancelled { stage } = e {
                return Err(Interrupted(format!(
                    "stopped in {stage}; finished stages are kept; resume with the same command: umbra run {} -o {}",
                    a.capture.display(),
                    a.out.display()
                ))
                .into());
            }
            return Err(e.into());
        }
    };
    for w in &summary.warnings {
        tell!("WARNING: {w}");
    }
    tell!("done in {:.2} s; report: {}", summary.seconds, a.out.join("report.html").display());
    if a.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    }
    Ok(())
}
