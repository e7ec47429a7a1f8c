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
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
