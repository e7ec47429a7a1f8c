//! `synchmr synth`: writes a synthetic sequence folder with ground truth and simulated priors.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, bail};
use indicatif::{ProgressBar, ProgressStyle};
use synchmr::synth::{Scenario, SimPriorsConfig, SynthOptions, generate};

#[derive(clap::Args, Debug)]
#[command(
    after_help = "Scenarios: orbit (handheld motion), pan (rotation-dominant: depth ambiguity), selfie (a person filling the frame, moving with the camera: dynamic ambiguity), crowd (3+ people crossing), long (600 frames), static (a tripod: depth not observable from motion).\nThe simulated priors' knobs and defaults: docs/SYNTH.md.\n\nExample:\n  synchmr synth --scenario orbit --seed 1 --out demo/orbit"
)]
pub struct SynthArgs {
    /// orbit, pan, selfie, crowd or long
    #[arg(long, default_value = "orbit")]
    pub scenario: String,
    /// Random seed: the same arguments give byte-identical files
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Number of frames (default: 120, or 600 for `long`)
    #[arg(long)]
    pub frames: Option<usize>,
    /// Image size, WIDTHxHEIGHT
    #[arg(long, default_value = "512x384")]
    pub size: String,
    /// Number of people (default: 2; 1 for `selfie`, 4 for `crowd`)
    #[arg(long)]
    pub people: Option<usize>,
    /// Frame rate of the sequence
    #[arg(long, default_value_t = 30.0)]
    pub fps: f64,
    /// Priors that are exact (depth exactly affine in the truth, bodies and masks exact)
    #[arg(long, conflicts_with = "priors_config")]
    pub exact_priors: bool,
    /// JSON file overriding the simulated priors' knobs (docs/SYNTH.md; the defaults make real
    /// networks' errors, assets/priors/affine.json the first milestone's that the methods undo)
    #[arg(long, value_name = "FILE")]
    pub priors_config: Option<PathBuf>,
    /// Output sequence folder
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
}

fn parse_size(s: &str) -> anyhow::Result<(u32, u32)> {
    let Some((w, h)) = s.split_once(['x', 'X']) else {
        bail!("--size {s:?} must look like 512x384")
    };
    Ok((
        w.trim()
            .parse()
            .with_context(|| format!("--size {s:?}: bad width"))?,
        h.trim()
            .parse()
            .with_context(|| format!("--size {s:?}: bad height"))?,
    ))
}

pub fn run(a: SynthArgs) -> anyhow::Result<ExitCode> {
    let Some(scenario) = Scenario::parse(&a.scenario) else {
        bail!(
            "unknown scenario {:?}: choose one of {}",
            a.scenario,
            Scenario::ALL.map(Scenario::name).join(", ")
        );
    };
    let mut o = SynthOptions::new(scenario, a.seed);
    (o.width, o.height) = parse_size(&a.size)?;
    o.frames = a.frames.unwrap_or(o.frames);
    o.people = a.people.unwrap_or(o.people);
    o.fps = a.fps;
    if a.exact_priors {
        o.priors = SimPriorsConfig::exact();
    } else if let Some(p) = &a.priors_config {
        let text =
            std::fs::read_to_string(p).with_context(|| format!("{}: cannot read", p.display()))?;
        o.priors = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a valid priors config", p.display()))?;
    }
    let bar = ProgressBar::new(o.frames as u64);
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} frames {per_sec} eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar.set_prefix(format!("synth {}", scenario.name()));
    let summary = generate(o, &a.out, &|done, _| bar.set_position(done as u64))?;
    bar.finish_and_clear();
    println!(
        "wrote {}: {} frames, {} people, room {:.1} x {:.1} x {:.1} m, camera path {:.2} m, depth prior D* = {:.3} D + {:.3} m, {:.1} s ({:.1} frames/s)",
        a.out.display(),
        summary.frames,
        summary.people,
        summary.room_m[0],
        summary.room_m[2],
        summary.room_m[1],
        summary.camera_path_m,
        summary.depth_scale,
        summary.depth_offset_m,
        summary.seconds,
        summary.frames as f64 / summary.seconds
    );
    Ok(ExitCode::SUCCESS)
}
