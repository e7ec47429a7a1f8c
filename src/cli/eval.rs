//! `synchmr eval`: a reconstruction folder against its sequence's ground truth (writes
//! metrics.json), or one TUM trajectory against another (evo-compatible association and ATE).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::bail;
use synchmr::eval::metrics::compare_trajectories;
use synchmr::eval::report::{Metrics, add_trajectory, evaluate, evaluate_priors};
use synchmr::io::folders::{Reconstruction, Sequence, write_json};
use synchmr::io::tum::read_tum;

#[derive(clap::Args, Debug)]
#[command(
    after_help = "Examples:\n  synchmr eval out/ --gt seq/            metrics of a reconstruction, written to out/metrics.json\n  synchmr eval --est-traj est.txt --gt-traj gt.txt [--json]\n  synchmr eval --priors seq/             how good a sequence's priors are (simulated or imported)\n\nKeys and definitions: docs/METRICS.md"
)]
pub struct EvalArgs {
    /// Reconstruction folder to evaluate (needs --gt)
    pub result: Option<PathBuf>,
    /// Measure a sequence's priors against its ground truth (writes SEQUENCE/metrics.json)
    #[arg(long, value_name = "SEQUENCE", conflicts_with_all = ["result", "gt", "est_traj"])]
    pub priors: Option<PathBuf>,
    /// Sequence folder with ground truth
    #[arg(long, value_name = "SEQUENCE")]
    pub gt: Option<PathBuf>,
    /// Estimated trajectory (TUM format, world_from_cam)
    #[arg(long, value_name = "EST.txt", requires = "gt_traj", conflicts_with_all = ["result", "gt"])]
    pub est_traj: Option<PathBuf>,
    /// Ground-truth trajectory (TUM format, world_from_cam)
    #[arg(long, value_name = "GT.txt", requires = "est_traj")]
    pub gt_traj: Option<PathBuf>,
    /// Largest timestamp difference (s) for two poses to be associated, as evo's --t_max_diff
    #[arg(long, default_value_t = 0.01, value_name = "SECONDS")]
    pub max_diff: f64,
    /// Print the metrics as JSON instead of a table
    #[arg(long)]
    pub json: bool,
    /// Where to write metrics.json (default: RESULT/metrics.json; trajectories: not written)
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
}

pub fn run(a: EvalArgs) -> anyhow::Result<ExitCode> {
    let (metrics, out) = if let Some(seq) = &a.priors {
        let m = evaluate_priors(&Sequence::open(seq)?)?;
        (
            m,
            Some(
                a.out
                    .clone()
                    .unwrap_or_else(|| seq.join(synchmr::io::folders::METRICS_FILE)),
            ),
        )
    } else if let (Some(est), Some(gt)) = (&a.est_traj, &a.gt_traj) {
        let e = read_tum(est)?;
        let g = read_tum(gt)?;
        let r = compare_trajectories(&e, &g, a.max_diff).map_err(|why| {
            anyhow::anyhow!("comparing {} with {}: {why}", est.display(), gt.display())
        })?;
        let mut m = Metrics::default();
        add_trajectory(&mut m, &r);
        (m, a.out.clone())
    } else {
        let (Some(result), Some(gt)) = (&a.result, &a.gt) else {
            bail!(
                "give a reconstruction folder and --gt SEQUENCE, or --est-traj EST.txt --gt-traj GT.txt (see `synchmr eval --help`)"
            );
        };
        let recon = Reconstruction::open(result)?;
        let seq = Sequence::open(gt)?;
        let m = evaluate(&recon, &seq)?;
        (
            m,
            Some(
                a.out
                    .clone()
                    .unwrap_or_else(|| result.join(synchmr::io::folders::METRICS_FILE)),
            ),
        )
    };
    if let Some(path) = &out {
        write_json(path, &metrics)?;
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&metrics)?);
    } else {
        print!("{}", metrics.table());
        if let Some(path) = &out {
            println!("wrote {}", path.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}
