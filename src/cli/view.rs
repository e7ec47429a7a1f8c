//! `synchmr view [INPUT]` (and `synchmr` alone): opens the desktop app, optionally on an input
//! or a reconstruction folder; `--screenshot` saves the window once the reconstruction is shown
//! and quits (the README's screenshots are made this way under Xvfb).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

#[derive(clap::Args, Debug, Default)]
#[command(
    after_help = "Examples:\n  synchmr                                   # the start screen: open a video, a folder, a reconstruction, or run the demo\n  synchmr view seq/ --out out/ --run        # open a sequence and run the pipeline\n  synchmr view out/                         # open a reconstruction folder (its input and parameters come with it)\n  xvfb-run -s '-screen 0 1600x1000x24' synchmr view out/ --screenshot shot.png\n\nViewport: drag (left or middle) orbits, shift+drag or right drag pans, wheel zooms, F or double-click focuses the selected track.\nTimeline: space plays/pauses, ← → step, Home/End jump."
)]
pub struct ViewArgs {
    /// A video, an image folder, a sequence folder, or a reconstruction folder
    pub input: Option<PathBuf>,
    /// The reconstruction folder for an input (default: INPUT.synchmr beside it)
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Run the pipeline as soon as the window opens
    #[arg(long)]
    pub run: bool,
    /// Frame to show first
    #[arg(long)]
    pub frame: Option<usize>,
    /// Save a PNG of the window once the reconstruction is shown, then quit
    #[arg(long)]
    pub screenshot: Option<PathBuf>,
}

pub fn run(a: ViewArgs) -> anyhow::Result<ExitCode> {
    if let Some(i) = &a.input {
        anyhow::ensure!(i.exists(), "{}: no such file or folder", i.display());
    }
    let options = synchmr::app::AppOptions {
        input: a.input,
        out: a.out,
        run: a.run,
        screenshot: a.screenshot,
        frame: a.frame,
    };
    synchmr::app::run_native(options)
        .map_err(anyhow::Error::msg)
        .context("the desktop app")?;
    Ok(ExitCode::SUCCESS)
}
