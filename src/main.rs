//! The `umbra` binary: parses arguments and wires the library's stages. No logic lives here.

mod cli;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let args = cli::Cli::parse();
    cli::init_logging(args.verbose, args.quiet, args.color);
    match cli::run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let msg = cli::error_line(e.chain());
            eprintln!("error: {msg}");
            // 128 + SIGINT, as a shell reports a command Ctrl-C ended.
            ExitCode::from(if e.is::<cli::Interrupted>() { 130 } else { 1 })
        }
    }
}
