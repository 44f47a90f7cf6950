//! Command-line interface: one file per subcommand, each parsing its arguments and calling
//! the library.

mod bench;
mod calibrate;
mod eval;
mod export;
mod import;
mod info;
mod masks;
mod recon;
mod run;
mod synth;
mod upstream;

use clap::{Parser, Subcommand};

/// umbra: a 3D model from the shadows of a tabletop rig.
#[derive(Debug, Parser)]
#[command(name = "umbra", version, about)]
pub struct Cli {
    /// More log output (-v info, -vv debug).
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    pub verbose: u8,
    /// Only errors.
    #[arg(short, long, global = true)]
    pub quiet: bool,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Show what a capture folder holds and every problem found in it.
    Info(info::Args),
    /// Reconstruct the object's SDF from the shadow masks.
    Recon(recon::Args),
    /// Camera calibration from checkerboard photos (`calibrate intrinsics ...`).
    Calibrate(calibrate::Args),
    /// Render a synthetic capture folder with exact ground truth.
    Synth(synth::Args),
    /// Score a result folder against a capture's ground truth; writes OUT/metrics.json.
    Eval(eval::Args),
    /// Turn a public dataset scene into a capture folder.
    Import(import::Args),
    /// Mesh (OBJ, PLY, glTF) and depth/normal maps from a reconstruction folder.
    Export(export::Args),
    /// Everything, capture folder to mesh and report.html, cached per stage.
    Run(run::Args),
    /// Benchmarks: the whole pipeline timed and scored per capture (`bench recon`: recon alone).
    Bench(bench::Args),
    /// Shadow masks, confidences and the silhouette from the lights/ photos.
    Masks(masks::Args),
}

/// Sets up `tracing` on stderr; `RUST_LOG` overrides the level.
pub fn init_logging(verbose: u8, quiet: bool) {
    let level = match (quiet, verbose) {
        (true, _) => "error",
        (false, 0) => "warn",
        (false, 1) => "info",
        _ => "debug",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(format!("umbra={level}")));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .try_init();
}

/// Runs one subcommand.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Info(a) => info::run(a),
        Command::Bench(a) => bench::run(a),
        Command::Recon(a) => recon::run(a, cli.quiet),
        Command::Calibrate(a) => calibrate::run(a),
        Command::Synth(a) => synth::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Import(a) => import::run(a),
        Command::Export(a) => export::run(a),
        Command::Run(a) => run::run(a, cli.quiet),
        Command::Masks(a) => masks::run(a),
    }
}
