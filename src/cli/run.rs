//! `synchmr run`: the pipeline on an input, with a progress bar per stage and a final report
//! (per-stage wall time, frames per second, peak memory, and the metrics of `synchmr eval` when
//! the input has ground truth).

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};

use anyhow::Context;
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use synchmr::eval::report::evaluate;
use synchmr::io::folders::{Reconstruction, write_json};
use synchmr::pipeline::{Config, Event, Pipeline, StageId};

#[derive(clap::Args, Debug)]
#[command(
    after_help = "Stages of this build: decode, depth, people, bodies (priors from the input, or computed from the frames: --priors models, the default for a video or images), calibrate, slam, place, scene, refine.\nParameters and their defaults: docs/CONFIG.md.\n\nExamples:\n  synchmr run video.mp4 --out out/                         # people, bodies and a monocular SLAM from the pixels\n  synchmr run video.mp4 --out out/ --models models.toml    # with a depth network: calibrated depth (docs/MODELS.md)\n  synchmr run seq/ --out out/\n  synchmr run seq/ --out out/ --set calibrate.lambda=3      # re-runs calibrate and the stages after it\n  synchmr run seq/ --out out/ --set slam.mode=rgb-mask      # monocular SLAM, scale from the people\n  synchmr run seq/ --out out/ --from calibrate               # force calibrate and what follows\n  synchmr run video.mp4 --out out/ --to people             # only decode and people (tracks, masks)"
)]
pub struct RunArgs {
    /// A video, a folder of images, or a sequence folder
    pub input: PathBuf,
    /// The reconstruction folder to write (reused as a cache when it exists)
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Run this stage and every later one even if cached
    #[arg(long, value_name = "STAGE")]
    pub from: Option<String>,
    /// Stop after this stage (run only it and the stages it reads), e.g. --to people
    #[arg(long, value_name = "STAGE")]
    pub to: Option<String>,
    /// TOML file with parameters (docs/CONFIG.md)
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// models.toml naming the file behind each model stage (docs/MODELS.md)
    #[arg(long, value_name = "FILE")]
    pub models: Option<PathBuf>,
    /// Override one parameter, e.g. --set calibrate.lambda=3 (repeatable)
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// Where priors come from: auto, simulated, import or models
    #[arg(long, value_name = "SOURCE")]
    pub priors: Option<String>,
    /// Print the report as JSON
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: RunArgs) -> anyhow::Result<ExitCode> {
    let mut docs = Vec::new();
    if let Some(p) = &a.config {
        docs.push((
            p.display().to_string(),
            std::fs::read_to_string(p).with_context(|| format!("{}: cannot read", p.display()))?,
        ));
    }
    let mut sets = synchmr::pipeline::config::sets_with_models(a.models.as_deref(), &a.sets)?;
    if let Some(p) = &a.priors {
        sets.push(format!("priors.source={p}"));
    }
    let config = Config::from_sources(&docs, &sets)?;
    let stage = |flag: &str, name: &Option<String>| -> anyhow::Result<Option<StageId>> {
        name.as_deref()
            .map(|f| {
                StageId::parse(f).with_context(|| {
                    format!(
                        "{flag} {f:?}: no such stage in this build (stages: {})",
                        StageId::ALL.map(|s| s.name()).join(", ")
                    )
                })
            })
            .transpose()
    };
    let (from, to) = (stage("--from", &a.from)?, stage("--to", &a.to)?);
    let pipeline = Pipeline::new(&a.input, &a.out, config)?;

    let multi = MultiProgress::new();
    let events = progress_bars(&multi);
    let report = pipeline.run_until(from, to, events, Arc::new(AtomicBool::new(false)))?;
    drop(multi);

    let metrics = write_metrics(&pipeline, &a.out)?;
    print_calibration_note(&report);
    print_slam_notes(&report);
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(
                &serde_json::json!({ "report": report, "metrics": metrics })
            )?
        );
        return Ok(ExitCode::SUCCESS);
    }
    print_report(&report);
    if let Some(m) = metrics {
        println!(
            "\nagainst the ground truth (written to {}):",
            a.out.join(synchmr::io::folders::METRICS_FILE).display()
        );
        print!("{}", m.table());
    }
    Ok(ExitCode::SUCCESS)
}

/// A progress bar per stage, driven by the run's events.
fn progress_bars(multi: &MultiProgress) -> Arc<dyn Fn(Event) + Send + Sync> {
    let style = ProgressStyle::with_template("{prefix:>10} [{bar:30}] {percent:>3}% {msg}")
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> ");
    let bars: Arc<Mutex<Vec<(StageId, ProgressBar)>>> = Arc::default();
    let (m2, b2) = (multi.clone(), bars);
    Arc::new(move |e: Event| {
        let Ok(mut bars) = b2.lock() else { return };
        let bar_of = |bars: &mut Vec<(StageId, ProgressBar)>, s: StageId| -> ProgressBar {
            if let Some((_, b)) = bars.iter().find(|(x, _)| *x == s) {
                return b.clone();
            }
            let b = m2.add(ProgressBar::new(1000));
            b.set_style(style.clone());
            b.set_prefix(s.name());
            bars.push((s, b.clone()));
            b
        };
        match e {
            Event::Started { stage } => bar_of(&mut bars, stage).set_message("running"),
            Event::Progress {
                stage,
                fraction,
                message,
            } => {
                let b = bar_of(&mut bars, stage);
                b.set_position((fraction * 1000.0) as u64);
                b.set_message(message);
            }
            Event::Finished {
                stage,
                seconds,
                cached,
            } => {
                let b = bar_of(&mut bars, stage);
                b.set_position(1000);
                b.finish_with_message(if cached {
                    "cached".to_owned()
                } else {
                    format!("{seconds:.2} s")
                });
            }
            Event::Failed { stage, error } => {
                bar_of(&mut bars, stage).abandon_with_message(format!("failed: {error}"))
            }
            Event::Cancelled { stage } => {
                bar_of(&mut bars, stage).abandon_with_message("cancelled")
            }
        }
    })
}

/// What the SLAM's summary says the user should know: a path without scale, a scale moved to the
/// people's floor, frames where tracking was thin.
/// Says where the people's floor could not take part in the calibration although it ran.
fn print_calibration_note(report: &synchmr::pipeline::RunReport) {
    let Some(cal) = report.stages.iter().find(|s| s.stage == StageId::Calibrate) else {
        return;
    };
    if cal.summary["floor"]["applied"] == false {
        eprintln!(
            "note: calibrating the depth on the people's floor as well reversed its depth order, so the depth is calibrated on the people alone (calibration.json `floor`, docs/CONFIG.md `calibrate.floor_weight`)"
        );
    }
}

fn print_slam_notes(report: &synchmr::pipeline::RunReport) {
    let Some(slam) = report.stages.iter().find(|s| s.stage == StageId::Slam) else {
        return;
    };
    if slam.summary["metric"] == false
        && slam.summary["scale_from_people"].is_null()
        && slam.summary["scale_from_floor"].is_null()
    {
        eprintln!(
            "note: the camera path and the scene are up to scale: no depth measurement, and neither the people's floor nor their motion gave a scale (docs/SLAM.md)"
        );
    }
    if let (Some(ratio), Some(applied)) = (
        slam.summary["floor_gauge"]["ratio"].as_f64(),
        slam.summary["floor_gauge"]["applied"].as_f64(),
    ) && (applied - 1.0).abs() > 0.05
    {
        eprintln!(
            "note: the floor in the depth lay {:.0} % {} than the people's floor; the camera path and the scene's depths were scaled by {applied:.3} towards it (slam.json `floor_gauge`, docs/SLAM.md; `--set slam.floor_gauge=false` keeps the depth's scale)",
            100.0 * (1.0 / ratio - 1.0).abs(),
            if ratio > 1.0 { "nearer" } else { "farther" }
        );
    }
    let Some(frames) = report
        .stages
        .iter()
        .find(|s| s.stage == StageId::Decode)
        .and_then(|d| d.summary["frames"].as_u64())
    else {
        return;
    };
    let help = if slam.summary["metric"] == false {
        "; a depth network helps: `synchmr models install depth-anything-v2-small` (docs/MODELS.md)"
    } else {
        ""
    };
    let count = |key: &str| slam.summary[key].as_u64().unwrap_or(0);
    let (lost, low) = (count("lost_frames"), count("low_confidence_frames"));
    if lost * 10 > frames {
        eprintln!(
            "note: the SLAM lost the scene on {lost} of {frames} frames (a tenth of the view or less matched; slam.json `lost_frames`, the app's timeline): the camera path is unreliable there{help}"
        );
    } else if low * 4 > frames {
        eprintln!(
            "note: the SLAM matched less than a third of the scene in view on {low} of {frames} frames (slam.json `confidence`, the app's timeline): the camera path rests on less there{help}"
        );
    }
}

/// The run's report as a table: per stage whether it ran, time, frames/s, memory, disk, summary.
fn print_report(report: &synchmr::pipeline::RunReport) {
    println!(
        "{:<10} {:>7} {:>9} {:>10} {:>9} {:>9}  summary",
        "stage", "ran", "seconds", "frames/s", "peak MiB", "disk MiB"
    );
    let mib = |v: Option<f64>| v.map_or("-".to_owned(), |m| format!("{m:.0}"));
    for s in &report.stages {
        let fps = s.frames_per_s.map_or("-".to_owned(), |f| format!("{f:.1}"));
        println!(
            "{:<10} {:>7} {:>9.2} {:>10} {:>9} {:>9}  {}",
            s.stage.name(),
            if s.ran { "yes" } else { "cached" },
            s.seconds,
            fps,
            mib(s.peak_rss_mb),
            mib(s.disk_mb),
            s.summary
        );
    }
    println!(
        "total {:.2} s, peak memory {}, priors: {}",
        report.seconds,
        report
            .peak_rss_mb
            .map_or("n/a".into(), |m| format!("{m:.0} MiB")),
        report.priors
    );
}

/// The metrics against the sequence's ground truth, when it has one, written to `metrics.json`.
fn write_metrics(
    pipeline: &Pipeline,
    out: &std::path::Path,
) -> anyhow::Result<Option<synchmr::eval::report::Metrics>> {
    let mut metrics = None;
    if let Some(seq) = pipeline
        .input
        .sequence()
        .filter(|s| s.manifest.ground_truth)
    {
        let recon = Reconstruction::open(out)?;
        // The reconstruction stands without its metrics: an undefined one (a camera that never
        // moves has no Sim(3) alignment) is reported, not a failed run.
        match evaluate(&recon, seq) {
            Ok(m) => {
                write_json(&out.join(synchmr::io::folders::METRICS_FILE), &m)?;
                metrics = Some(m);
            }
            Err(e) => eprintln!("note: no metrics against the ground truth: {e}"),
        }
    }
    Ok(metrics)
}
