//! Command-line interface: one file per subcommand, each parsing its arguments and calling
//! the library.
//!
//! Conventions every subcommand follows: an output folder or file is `-o/--out` (`--output`
//! is accepted too); an option with a fixed set of values is a clap `ValueEnum`, so a wrong
//! value is a usage error (exit 2) that lists the choices; results go to stdout, notes and
//! warnings to stderr, and `-q` leaves only the errors; a command stopped by Ctrl-C at a
//! checkpoint says how to resume and exits 130.

mod bench;
mod calibrate;
mod completions;
mod eval;
mod export;
mod import;
mod info;
mod masks;
mod recon;
mod run;
mod synth;
mod upstream;

use std::io::IsTerminal;
use std::sync::atomic::{AtomicBool, Ordering};

use clap::{Parser, Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// `umbra --version`: the crate version and the git commit it was built from (`build.rs`).
const VERSION: &str = concat!(env!("CARGO_PKG_VERSION"), " (commit ", env!("UMBRA_GIT_COMMIT"), ")");

/// umbra: a 3D model from the shadows of a tabletop rig.
#[derive(Debug, Parser)]
#[command(name = "umbra", version = VERSION, about)]
pub struct Cli {
    /// More log output (-v info, -vv debug).
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    pub verbose: u8,
    /// Only errors: no progress, no summaries, no warnings.
    #[arg(short, long, global = true, conflicts_with = "verbose")]
    pub quiet: bool,
    /// Colour in the log: `auto` only when stderr is a terminal and NO_COLOR is not set.
    #[arg(long, global = true, value_enum, default_value_t = Color::Auto, value_name = "WHEN")]
    pub color: Color,
    #[command(subcommand)]
    pub command: Command,
}

/// When the log is coloured.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Color {
    /// On a terminal, unless NO_COLOR is set to anything but the empty string.
    Auto,
    /// Always, pipes included.
    Always,
    /// Never.
    Never,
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
    /// Shell completions (`umbra completions bash > ...`) or the man page (`umbra completions man`).
    Completions(completions::Args),
}

static QUIET: AtomicBool = AtomicBool::new(false);

/// True under `-q`.
pub fn quiet() -> bool {
    QUIET.load(Ordering::Relaxed)
}

/// A result line on stdout, unless `-q`.
macro_rules! say {
    ($($t:tt)*) => { if !$crate::cli::quiet() { println!($($t)*) } };
}
/// A note or warning on stderr, unless `-q`.
macro_rules! tell {
    ($($t:tt)*) => { if !$crate::cli::quiet() { eprintln!($($t)*) } };
}
pub(crate) use {say, tell};

/// Whether stderr gets colour under `color` (with `no_color`, the NO_COLOR variable's value).
pub fn use_color(color: Color, stderr_is_terminal: bool, no_color: Option<&str>) -> bool {
    match color {
        Color::Always => true,
        Color::Never => false,
        Color::Auto => stderr_is_terminal && no_color.is_none_or(str::is_empty),
    }
}

/// Sets up `tracing` on stderr; `RUST_LOG` overrides the level.
pub fn init_logging(verbose: u8, quiet: bool, color: Color) {
    QUIET.store(quiet, Ordering::Relaxed);
    let level = match (quiet, verbose) {
        (true, _) => "error",
        (false, 0) => "warn",
        (false, 1) => "info",
        _ => "debug",
    };
    let no_color = std::env::var("NO_COLOR").ok();
    let ansi = use_color(color, std::io::stderr().is_terminal(), no_color.as_deref());
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(format!("umbra={level}")));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(ansi)
        .with_target(false)
        .try_init();
}

/// A progress line on stderr: a bar when `len` is given, else a spinner with the elapsed
/// time. Hidden under `-q` and when stderr is not a terminal (no control codes in logs).
pub fn progress(prefix: &str, len: Option<u64>) -> ProgressBar {
    let b = match len {
        Some(n) => {
            let b = ProgressBar::new(n);
            b.set_style(
                ProgressStyle::with_template("{prefix:>14} {bar:30} {pos}/{len} {msg} eta {eta}")
                    .unwrap_or_else(|_| ProgressStyle::default_bar()),
            );
            b
        }
        None => {
            let b = ProgressBar::new_spinner();
            b.set_style(
                ProgressStyle::with_template("{prefix:>14} {spinner} {elapsed} {msg}")
                    .unwrap_or_else(|_| ProgressStyle::default_spinner()),
            );
            b.enable_steady_tick(std::time::Duration::from_millis(120));
            b
        }
    };
    if quiet() || !std::io::stderr().is_terminal() {
        b.set_draw_target(ProgressDrawTarget::hidden());
    }
    b.set_prefix(prefix.to_string());
    b
}

/// A run stopped by Ctrl-C at a checkpoint; `main` prints it and exits 130.
#[derive(Debug, thiserror::Error)]
#[error("interrupted: {0}")]
pub struct Interrupted(pub String);

/// The quality presets on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum QualityArg {
    /// Coarse grids, few steps: a look in seconds.
    Draft,
    /// The README's command.
    Default,
    /// Finer grids and mesh.
    High,
}

impl From<QualityArg> for umbra::pipeline::Quality {
    fn from(q: QualityArg) -> Self {
        match q {
            QualityArg::Draft => Self::Draft,
            QualityArg::Default => Self::Default,
            QualityArg::High => Self::High,
        }
    }
}

/// Runs one subcommand.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Info(a) => info::run(a),
        Command::Bench(a) => bench::run(a),
        Command::Recon(a) => recon::run(a),
        Command::Calibrate(a) => calibrate::run(a),
        Command::Synth(a) => synth::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Import(a) => import::run(a),
        Command::Export(a) => export::run(a),
        Command::Run(a) => run::run(a, cli.quiet),
        Command::Masks(a) => masks::run(a),
        Command::Completions(a) => completions::run(a),
    }
}

/// An error as one line a person can act on: its chain of causes, outermost first. Many
/// errors end their own message with their cause's (`"{path}: {source}"`), so a cause that
/// the line already ends with is not said again; one that only appears inside it is.
pub fn error_line<'a>(chain: impl IntoIterator<Item = &'a (dyn std::error::Error + 'static)>) -> String {
    let mut line = String::new();
    for cause in chain.into_iter().map(|c| c.to_string()) {
        if line.ends_with(&cause) {
            continue;
        }
        if !line.is_empty() {
            line.push_str(": ");
        }
        line.push_str(&cause);
    }
    line
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A cause its parent already ends with is said once; one that only appears inside an
    /// earlier message is kept.
    #[test]
    fn error_line_says_each_cause_once() {
        #[derive(Debug, thiserror::Error)]
        #[error("{text}")]
        struct E {
            text: String,
            #[source]
            source: Option<Box<E>>,
        }
        let chain = |texts: &[&str]| {
            texts
                .iter()
                .rev()
                .fold(None, |source: Option<Box<E>>, t| Some(Box::new(E { text: t.to_string(), source })))
        };
        let line = |texts: &[&str]| {
            let e = anyhow::Error::new(*chain(texts).unwrap());
            error_line(e.chain())
        };
        let io = "No such file or directory (os error 2)";
        let rig = format!("OUT/rig.json: {io}");
        assert_eq!(
            line(&[&format!("stage calibration: {rig}"), &rig, io]),
            format!("stage calibration: {rig}")
        );
        // "bad" appears inside the path but is its own cause.
        assert_eq!(line(&["reading bad/capture.toml", "bad"]), "reading bad/capture.toml: bad");
        assert_eq!(line(&["a", "b"]), "a: b");
    }

    #[test]
    fn colour_only_on_a_terminal_without_no_color() {
        assert!(use_color(Color::Auto, true, None));
        assert!(use_color(Color::Auto, true, Some("")));
        assert!(!use_color(Color::Auto, true, Some("1")));
        assert!(!use_color(Color::Auto, false, None));
        assert!(use_color(Color::Always, false, Some("1")));
        assert!(!use_color(Color::Never, true, None));
    }

    #[test]
    fn the_command_line_is_consistent() {
        use clap::CommandFactory;
        Cli::command().debug_assert();
    }
}
