//! `synchmr models`: the ONNX Runtime library, every model backend with the file the config
//! selects and whether it loads against its contract, the contracts themselves, and the depth
//! networks that `synchmr models install NAME [--from FILE]` installs (synchmr::depth::registry).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use synchmr::depth::registry;
use synchmr::onnx;
use synchmr::pipeline::Config;
use synchmr::pipeline::models::backends;

#[derive(clap::Args, Debug)]
#[command(
    after_help = "Exit status 1 when a selected model or the runtime it needs does not load.\nContracts in full: docs/MODELS.md.\n\nExamples:\n  synchmr models --set refine.backend=onnx --set refine.onnx_model=denoiser.onnx\n  synchmr models install depth-anything-v2-small\n  synchmr run clip.mp4 --out out --set depth.model=depth-anything-v2-small"
)]
pub struct ModelsArgs {
    #[command(subcommand)]
    pub action: Option<ModelsAction>,
    /// TOML file with parameters (docs/CONFIG.md), as for `synchmr run`
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// models.toml naming the file behind each model stage (docs/MODELS.md)
    #[arg(long, value_name = "FILE")]
    pub models: Option<PathBuf>,
    /// Override one parameter (repeatable)
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
}

#[derive(clap::Subcommand, Debug)]
pub enum ModelsAction {
    /// Download a known depth network into the cache (or install a file fetched elsewhere), checked
    /// by its SHA-256; then `depth.model = "NAME"` selects it
    Install {
        /// A known model (`synchmr models` lists them)
        name: String,
        /// Install this file instead of downloading (it must have the model's SHA-256)
        #[arg(long, value_name = "FILE")]
        from: Option<PathBuf>,
    },
}

fn install(name: &str, from: Option<&std::path::Path>) -> anyhow::Result<ExitCode> {
    let model = registry::known(name)?;
    let path = registry::install(&model, from, &|line| eprintln!("{line}"))?;
    println!("{}", path.display());
    eprintln!(
        "use it with --set depth.model={} (or depth.model = \"{}\" in a config); its output is {} depth, pre-processed as {:?}",
        model.name,
        model.name,
        model.output.name(),
        model.preprocess
    );
    Ok(ExitCode::SUCCESS)
}

pub fn run(a: ModelsArgs) -> anyhow::Result<ExitCode> {
    if let Some(ModelsAction::Install { name, from }) = &a.action {
        return install(name, from.as_deref());
    }
    let mut docs = Vec::new();
    if let Some(p) = &a.config {
        docs.push((
            p.display().to_string(),
            std::fs::read_to_string(p).with_context(|| format!("{}: cannot read", p.display()))?,
        ));
    }
    let sets = synchmr::pipeline::config::sets_with_models(a.models.as_deref(), &a.sets)?;
    let config = Config::from_sources(&docs, &sets)?;
    let mut ok = true;
    let list = backends(&config);
    let needed = list.iter().any(|b| b.file.is_some());
    let runtime_ok = onnx::runtime().is_ok();
    match onnx::runtime() {
        Ok((_, path)) => println!("ONNX Runtime   {} (loads)", path.display()),
        Err(e) => {
            println!("ONNX Runtime   {e}");
            ok &= !needed;
        }
    }
    println!();
    for b in &list {
        println!("{} ({}, {})", b.contract.name, b.stage, b.key);
        match (&b.file, b.bundled) {
            (_, Some((label, _))) if runtime_ok => match b.check() {
                Some(Ok(())) => println!("  shipped  {label} (loads, fits the contract)"),
                Some(Err(e)) => {
                    println!("  shipped  {e}");
                    ok = false;
                }
                None => {}
            },
            (_, Some((label, _))) => println!("  shipped  {label} (needs the runtime)"),
            (Some(f), None) => match b.check() {
                Some(Ok(())) => println!("  file     {} (loads, fits the contract)", f.display()),
                Some(Err(e)) => {
                    println!("  file     {e}");
                    ok = false;
                }
                None => {}
            },
            (None, None) => println!("  file     none: {}", b.unused_because),
        }
        for line in b.contract.describe() {
            println!("  {line}");
        }
        println!();
    }
    println!(
        "Installable depth networks (synchmr models install NAME; then depth.model = \"NAME\"):"
    );
    for m in registry::registry()? {
        let state = match registry::installed(&m.name) {
            Some(p) => format!("installed at {}", p.display()),
            None => "not installed".into(),
        };
        println!(
            "  {:<30} {:>6.1} MB  {}  {} depth  {}",
            m.name,
            m.size_mb,
            m.licence,
            m.output.name(),
            state
        );
        println!("  {:<30} {}", "", m.about);
    }
    println!();
    println!(
        "Without any file: the people stage runs the shipped models above, the bodies are the body model fitted to their landmarks (bodies.backend = \"landmark-fit\"), and without depth.model the SLAM is monocular, scaled by the people (docs/MODELS.md)."
    );
    Ok(if ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}
