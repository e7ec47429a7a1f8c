//! Argument parsing (clap) and dispatch: no subcommand (or `view`) opens the desktop app; every
//! other subcommand is a headless part of what the app does.

mod ablate;
mod eval;
mod export;
mod models;
mod run;
mod synth;
mod view;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[derive(Parser, Debug)]
#[command(name = "synchmr", version, about = "Metric, world-frame reconstruction of cameras, scenes and people from monocular video (SynCHMR, CVPR 2024).", long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Option<Command>,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Reconstruct a sequence folder or an image folder (the stages of this build)
    Run(run::RunArgs),
    /// Run the SLAM stage in the paper's five input modes on a sequence with ground truth (Table 3)
    Ablate(ablate::AblateArgs),
    /// Write a synthetic sequence with ground truth and simulated priors
    Synth(synth::SynthArgs),
    /// Compare a reconstruction folder, or a TUM trajectory, with ground truth
    Eval(eval::EvalArgs),
    /// Export a reconstruction (or a sequence's ground truth) as glTF, USD, PLY, TUM or NPZ
    Export(export::ExportArgs),
    /// List the ONNX model backends, the files the config selects, whether they load, and their contracts
    Models(models::ModelsArgs),
    /// Open the desktop app on an input (video, image folder, sequence folder) or a reconstruction folder
    View(view::ViewArgs),
}

pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        None => view::run(view::ViewArgs::default()),
        Some(Command::Eval(a)) => eval::run(a),
        Some(Command::Run(a)) => run::run(a),
        Some(Command::Ablate(a)) => ablate::run(a),
        Some(Command::Synth(a)) => synth::run(a),
        Some(Command::Export(a)) => export::run(a),
        Some(Command::Models(a)) => models::run(a),
        Some(Command::View(a)) => view::run(a),
    }
}
