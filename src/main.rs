//! The `synchmr` command line. With no subcommand it opens the desktop app; every GUI action is
//! also a subcommand here, for batches and CI. Library errors are reported once, here.

mod cli;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let args = cli::Cli::parse();
    match cli::run(args) {
        Ok(code) => code,
        Err(e) => {
            // The library's messages already end with their cause ("FILE: what"); a cause is
            // added only where a context above it does not say it yet.
            let mut message = e.to_string();
            for cause in e.chain().skip(1) {
                let c = cause.to_string();
                if !message.contains(&c) {
                    message = format!("{message}: {c}");
                }
            }
            eprintln!("error: {message}");
            ExitCode::FAILURE
        }
    }
}
