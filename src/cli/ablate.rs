//! `synchmr ablate`: the paper's Table 3 on a sequence with ground truth. Runs the pipeline once
//! up to calibration, then the SLAM stage in each of the five modes (only SLAM re-runs: the
//! runner's cache keeps the rest), and prints ATE-Sim(3), ATE-SE(3) (no scale correction: metric
//! scale), scale error and the keyframe depth's δ1/REL/RMSE per mode. Writes `ablation.json` and
//! each mode's trajectory as `DIR/modes/<mode>.tum`.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use anyhow::{Context, bail};
use synchmr::eval::metrics::{DepthAccumulator, compare_trajectories};
use synchmr::io::folders::{Reconstruction, write_json};
use synchmr::pipeline::{Config, Event, Pipeline};
use synchmr::slam::SlamMode;

#[derive(clap::Args, Debug)]
#[command(
    after_help = "Modes: rgb, rgb-mask, rgb-depth (the raw depth prior), rgb-depth-mask, rgb-calibrated-mask (the default: the paper's human-aware metric SLAM).\nDepth columns compare the keyframes' BA depth (1/8 grid, people left out) with the true depth after the trajectory's Sim(3) scale.\n\nExample:\n  synchmr synth --scenario selfie --out seq && synchmr ablate seq --out ablation/"
)]
pub struct AblateArgs {
    /// A sequence folder with ground truth
    pub sequence: PathBuf,
    /// Reconstruction folder (reused across modes)
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Override one parameter for every mode, e.g. --set slam.depth_weight=20 (repeatable)
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// Print the table as JSON
    #[arg(long)]
    pub json: bool,
}

#[derive(serde::Serialize)]
struct Row {
    mode: &'static str,
    ate_sim3_mm: f64,
    ate_se3_mm: f64,
    ate_sim3_pct_of_path: f64,
    ate_se3_pct_of_path: f64,
    scale_error: f64,
    depth_delta1: Option<f64>,
    depth_rel: Option<f64>,
    depth_rmse_m: Option<f64>,
    keyframes: u64,
    slam_seconds: f64,
}

pub fn run(a: AblateArgs) -> anyhow::Result<ExitCode> {
    let mut rows = Vec::new();
    let mut path_length = 0.0;
    for mode in SlamMode::ALL {
        let (row, length) = run_mode(&a, mode)?;
        rows.push(row);
        path_length = length;
    }
    let doc = serde_json::json!({ "sequence": a.sequence.display().to_string(), "gt_path_length_m": path_length, "modes": rows });
    write_json(&a.out.join("ablation.json"), &doc)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&doc)?);
    } else {
        print_table(&a, path_length, &rows);
    }
    Ok(ExitCode::SUCCESS)
}

/// Runs the pipeline with the SLAM in `mode` and measures it; returns its row and the true
/// camera path's length.
fn run_mode(a: &AblateArgs, mode: SlamMode) -> anyhow::Result<(Row, f64)> {
    let mut sets = a.sets.clone();
    sets.push(format!("slam.mode={}", mode.name()));
    let config = Config::from_sources(&[], &sets)?;
    let pipeline = Pipeline::new(&a.sequence, &a.out, config)?;
    let Some(seq) = pipeline
        .input
        .sequence()
        .filter(|s| s.manifest.ground_truth)
        .cloned()
    else {
        bail!(
            "{}: ablate needs a sequence folder with ground truth (`synchmr synth`)",
            a.sequence.display()
        );
    };
    eprintln!("mode {} ...", mode.name());
    let report = pipeline.run(
        None,
        Arc::new(|_: Event| {}),
        Arc::new(AtomicBool::new(false)),
    )?;
    let slam = report.stages.iter().find(|s| s.stage.name() == "slam");
    let recon = Reconstruction::open(&a.out)?;
    let est = recon
        .cameras()?
        .context("the slam stage wrote no cameras")?;
    let gt = seq.gt_cameras()?;
    let r = compare_trajectories(&est, &gt, 0.01)
        .map_err(|e| anyhow::anyhow!("{}: {e}", recon.cameras_path().display()))?;
    let modes = a.out.join("modes");
    std::fs::create_dir_all(&modes)
        .with_context(|| format!("{}: cannot create", modes.display()))?;
    std::fs::copy(
        recon.cameras_path(),
        modes.join(format!("{}.tum", mode.name())),
    )
    .with_context(|| format!("{}: cannot write", modes.display()))?;
    let depth = keyframe_depth(&recon, &seq, r.scale)?;
    let row = Row {
        mode: mode.name(),
        ate_sim3_mm: r.ate_sim3.stats.rmse * 1e3,
        ate_se3_mm: r.ate_se3.stats.rmse * 1e3,
        ate_sim3_pct_of_path: 100.0 * r.ate_sim3.stats.rmse / r.gt_path_length_m.max(1e-12),
        ate_se3_pct_of_path: 100.0 * r.ate_se3.stats.rmse / r.gt_path_length_m.max(1e-12),
        scale_error: (r.scale - 1.0).abs(),
        depth_delta1: depth.map(|d| d.delta1),
        depth_rel: depth.map(|d| d.rel),
        depth_rmse_m: depth.map(|d| d.rmse_m),
        keyframes: slam
            .and_then(|s| s.summary.get("keyframes"))
            .and_then(|v| v.as_u64())
            .unwrap_or(0),
        slam_seconds: slam.map_or(0.0, |s| s.seconds),
    };
    Ok((row, r.gt_path_length_m))
}

fn print_table(a: &AblateArgs, path_length: f64, rows: &[Row]) {
    println!(
        "{} (camera path {:.2} m)",
        a.sequence.display(),
        path_length
    );
    println!(
        "| mode | ATE-Sim(3) mm | % path | ATE-SE(3) mm | % path | scale err | δ1 | REL | RMSE m | keyframes | SLAM s |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    let opt = |v: Option<f64>, p: usize| v.map_or("-".to_owned(), |v| format!("{v:.p$}"));
    for r in rows {
        println!(
            "| {} | {:.1} | {:.2} | {:.1} | {:.2} | {:.3} | {} | {} | {} | {} | {:.1} |",
            r.mode,
            r.ate_sim3_mm,
            r.ate_sim3_pct_of_path,
            r.ate_se3_mm,
            r.ate_se3_pct_of_path,
            r.scale_error,
            opt(r.depth_delta1, 3),
            opt(r.depth_rel, 3),
            opt(r.depth_rmse_m, 3),
            r.keyframes,
            r.slam_seconds
        );
    }
    println!("written to {}", a.out.join("ablation.json").display());
}

/// The keyframes' BA depth (scaled by the trajectory's Sim(3) scale) against the true depth of
/// each grid cell (its median), static cells only.
fn keyframe_depth(
    recon: &Reconstruction,
    seq: &synchmr::io::folders::Sequence,
    scale: f64,
) -> anyhow::Result<Option<synchmr::eval::metrics::DepthStats>> {
    let kfs = synchmr::slam::read_keyframes(
        &synchmr::io::folders::slam_keyframes_path(&recon.root),
        seq.frame_count(),
    )?;
    let (inv, stride) = (&kfs.inv_depth, kfs.stride);
    let (gh, gw) = (inv.shape()[1], inv.shape()[2]);
    let mut acc = DepthAccumulator::default();
    for (k, &f) in kfs.frames.iter().enumerate() {
        let gt = seq.gt_depth(f)?;
        let people = seq.gt_masks(f)?.union();
        let mut pred = Vec::with_capacity(gw * gh);
        let mut truth = Vec::with_capacity(gw * gh);
        for gy in 0..gh {
            for gx in 0..gw {
                let mut cell = Vec::new();
                let mut person = false;
                for y in gy as u32 * stride..(gy as u32 + 1) * stride {
                    for x in gx as u32 * stride..(gx as u32 + 1) * stride {
                        person |= people.get(x, y).copied().unwrap_or(false);
                        if let Some(&d) = gt.get(x, y).filter(|d| d.is_finite()) {
                            cell.push(d);
                        }
                    }
                }
                cell.sort_by(f32::total_cmp);
                let d = inv[[k, gy, gx]];
                truth.push(if person || cell.is_empty() {
                    f32::NAN
                } else {
                    cell[cell.len() / 2]
                });
                pred.push(if d > 0.0 {
                    (scale / d) as f32
                } else {
                    f32::NAN
                });
            }
        }
        let g = |v: Vec<f32>| synchmr::core::Grid::from_vec(gw as u32, gh as u32, v);
        if let (Some(p), Some(t)) = (g(pred), g(truth)) {
            acc.add(&p, &t, None);
        }
    }
    Ok(acc.finish())
}
