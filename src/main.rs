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
            // One line a person can act on: the chain of causes, outermost first. Many errors
            // print their cause in their own message too, so a cause already said is skipped.
            let mut msg = String::new();
            for cause in e.chain().map(|c| c.to_string()) {
                if !msg.contains(&cause) {
                    if !msg.is_empty() {
                        msg.push_str(": ");
                    }
                    msg.push_str(&cause);
                }
            }
            eprintln!("error: {msg}");
            // 128 + SIGINT, as a shell reports a command Ctrl-C ended.
            ExitCode::from(if e.is::<cli::Interrupted>() { 130 } else { 1 })
        }
    }
}
