//! The pipeline runner, the spine the CLI and the GUI share: the stage graph (paper §3, the
//! stage table of docs/PIPELINE.md), keys and caching (`cache`), parameters (`config`), inputs
//! (`input`) and the background worker (`worker`). A stage that is not built yet is absent from
//! the graph. Running computes every stage's key from its version, parameters, the keys of the
//! stages it reads and the content of the input files it reads; a stage whose sealed outputs
//! match its key is reused, any other runs, so a changed λ re-runs calibrate and what follows.

pub mod cache;
pub mod config;
pub mod input;
pub mod models;
pub mod stages;
pub mod worker;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::OnceLock;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use cache::{CacheState, StageRecord};
pub use config::{Config, ConfigError, PriorSource};
pub use input::{Input, InputError};
use stages::{Ctx, StageError};

use crate::body::BodyModel;
use crate::core::Progress;
use crate::io::folders::{
    FORMAT_VERSION, FolderError, RECONSTRUCTION_FORMAT, Reconstruction, ReconstructionManifest,
    write_json,
};

/// The stages of this build, in run order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StageId {
    Decode,
    Depth,
    People,
    Bodies,
    Calibrate,
    Slam,
    Place,
    Scene,
    Refine,
}

impl StageId {
    pub const ALL: [StageId; 9] = [
        StageId::Decode,
        StageId::Depth,
        StageId::People,
        StageId::Bodies,
        StageId::Calibrate,
        StageId::Slam,
        StageId::Place,
        StageId::Scene,
        StageId::Refine,
    ];

    pub fn name(self) -> &'static str {
        match self {
            StageId::Decode => "decode",
            StageId::Depth => "depth",
            StageId::People => "people",
            StageId::Bodies => "bodies",
            StageId::Calibrate => "calibrate",
            StageId::Slam => "slam",
            StageId::Scene => "scene",
            StageId::Place => "place",
            StageId::Refine => "refine",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|x| x.name() == s)
    }

    /// The stage behind this id (its file in src/pipeline/stages/).
    pub fn stage(self) -> &'static dyn stages::Stage {
        stages::stage(self)
    }

    /// Bumped when a stage's output for the same inputs changes, so old caches are not reused.
    pub fn version(self) -> u32 {
        self.stage().version()
    }

    /// The stages whose outputs this one reads.
    pub fn deps(self) -> &'static [StageId] {
        self.stage().deps()
    }

    /// Whether `self` reads, directly or not, the output of `other`.
    pub fn depends_on(self, other: StageId) -> bool {
        self.deps()
            .iter()
            .any(|d| *d == other || d.depends_on(other))
    }

    /// This stage's parameters as they enter its key.
    fn params(self, c: &Config) -> serde_json::Value {
        self.stage().params(c)
    }
}

#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    #[error(transparent)]
    Input(#[from] InputError),
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Folder(#[from] FolderError),
    #[error("stage {stage}: {source}")]
    Stage {
        stage: &'static str,
        source: StageError,
    },
    #[error("cancelled during {0}; the stages finished before it are kept")]
    Cancelled(&'static str),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// What happens in a run, for the CLI's bars and the GUI's stage panel.
#[derive(Clone, Debug, PartialEq)]
pub enum Event {
    Started {
        stage: StageId,
    },
    Progress {
        stage: StageId,
        fraction: f64,
        message: String,
    },
    Finished {
        stage: StageId,
        seconds: f64,
        cached: bool,
    },
    Failed {
        stage: StageId,
        error: String,
    },
    Cancelled {
        stage: StageId,
    },
}

/// A stage's state without running anything.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum StageStatus {
    Done,
    /// Outputs exist for other parameters or inputs, or were corrupted.
    Stale,
    Missing,
}

#[derive(Clone, Debug, Serialize)]
pub struct StageReport {
    pub stage: StageId,
    pub ran: bool,
    pub seconds: f64,
    pub frames_per_s: Option<f64>,
    /// Peak resident memory while the stage ran (Linux), MiB; `None` when cached.
    pub peak_rss_mb: Option<f64>,
    /// What the stage's folder holds on disk, MiB.
    pub disk_mb: Option<f64>,
    pub summary: serde_json::Value,
}

#[derive(Clone, Debug, Serialize)]
pub struct RunReport {
    pub stages: Vec<StageReport>,
    pub seconds: f64,
    pub peak_rss_mb: Option<f64>,
    pub priors: String,
}

/// Starts a new peak for `peak_rss_mb` (Linux: `clear_refs` 5 resets `VmHWM` to the current
/// resident size), so that each stage's peak is its own.
fn reset_peak_rss() {
    // Elsewhere, or where /proc is read-only, the peaks are the process's so far.
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

/// Bytes in the files under `dir`, MiB.
fn disk_mb(dir: &Path) -> Option<f64> {
    fn walk(d: &Path) -> u64 {
        std::fs::read_dir(d)
            .map(|r| {
                r.filter_map(Result::ok)
                    .map(|e| match e.file_type() {
                        Ok(t) if t.is_dir() => walk(&e.path()),
                        _ => e.metadata().map_or(0, |m| m.len()),
                    })
                    .sum()
            })
            .unwrap_or(0)
    }
    dir.is_dir().then(|| walk(dir) as f64 / (1024.0 * 1024.0))
}

/// Peak resident memory of this process (Linux `VmHWM`), MiB.
pub fn peak_rss_mb() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

pub const CONFIG_FILE: &str = "config.toml";

/// A reconstruction: its input, its folder and its parameters.
pub struct Pipeline {
    pub input: Input,
    pub out: PathBuf,
    pub config: Config,
}

impl Pipeline {
    pub fn new(input: &Path, out: &Path, config: Config) -> Result<Self, PipelineError> {
        Ok(Self {
            input: Input::open(input)?,
            out: out.to_owned(),
            config,
        })
    }

    /// Opens an existing reconstruction folder with the parameters it was last run with.
    pub fn open(out: &Path) -> Result<Self, PipelineError> {
        let (input, config) = Self::recorded(out)?;
        Ok(Self {
            input: Input::open(&input)?,
            out: out.to_owned(),
            config,
        })
    }

    /// The input path and the parameters a reconstruction folder was run with, without opening
    /// the input (which may have moved since: the folder still shows what it holds).
    pub fn recorded(out: &Path) -> Result<(PathBuf, Config), PipelineError> {
        let recon = Reconstruction::open(out)?;
        let cfg_path = out.join(CONFIG_FILE);
        let text = std::fs::read_to_string(&cfg_path).map_err(|source| PipelineError::Io {
            path: cfg_path.clone(),
            source,
        })?;
        let config = Config::from_sources(&[(cfg_path.display().to_string(), text)], &[])?;
        Ok((PathBuf::from(&recon.manifest.input), config))
    }

    /// The body model of this run: `bodies.body_model` if set, else the sequence's, else the
    /// bundled one (`bundled` or a file's path).
    fn body_model_source(&self) -> String {
        if !self.config.bodies.body_model.is_empty() {
            return self.config.bodies.body_model.clone();
        }
        self.input.sequence().map_or("bundled".to_owned(), |s| {
            if s.manifest.body_model == "bundled" {
                "bundled".to_owned()
            } else {
                s.root.join(&s.manifest.body_model).display().to_string()
            }
        })
    }

    fn stage_dir(&self, s: StageId) -> PathBuf {
        crate::io::folders::stage_dir(&self.out, s.name())
    }

    /// Every stage's key, in order (keys of inputs come first).
    pub fn keys(&self) -> Result<BTreeMap<StageId, String>, PipelineError> {
        let mut keys = BTreeMap::new();
        let frames = match &self.input {
            Input::Sequence(s) => stages::count(s.frame_count(), self.config.decode.max_frames),
            Input::Images { files, .. } => {
                stages::count(files.len(), self.config.decode.max_frames)
            }
            Input::Video(_) => 0,
        };
        for s in StageId::ALL {
            let sources = s.stage().sources(&self.input, &self.config, frames);
            let mut hashes = Vec::with_capacity(sources.len());
            for p in &sources {
                // A missing source file gets no hash: the stage itself reports it when it runs.
                hashes.push(
                    cache::hash_file(p)
                        .map(|(n, h)| format!("{n}:{h}"))
                        .unwrap_or_else(|_| "missing".into()),
                );
            }
            let deps: BTreeMap<&str, &String> =
                s.deps().iter().map(|d| (d.name(), &keys[d])).collect();
            let desc = serde_json::json!({ "stage": s.name(), "version": s.version(), "params": s.params(&self.config), "deps": deps, "sources": hashes });
            keys.insert(s, cache::key_of(&desc));
        }
        Ok(keys)
    }

    /// The state of every stage, without running anything.
    pub fn status(&self) -> Result<Vec<(StageId, StageStatus)>, PipelineError> {
        let keys = self.keys()?;
        Ok(StageId::ALL
            .iter()
            .map(|&s| {
                let st = match cache::check(&self.stage_dir(s), &keys[&s]) {
                    CacheState::Valid(_) => StageStatus::Done,
                    CacheState::Missing => StageStatus::Missing,
                    CacheState::Stale | CacheState::Corrupt { .. } => StageStatus::Stale,
                };
                (s, st)
            })
            .collect())
    }

    /// Runs what is needed. `from` forces that stage and every later one to run again.
    pub fn run(
        &self,
        from: Option<StageId>,
        events: Arc<dyn Fn(Event) + Send + Sync>,
        cancel: Arc<AtomicBool>,
    ) -> Result<RunReport, PipelineError> {
        self.run_until(from, None, events, cancel)
    }

    /// As `run`, but only `until` and the stages it reads (all of them: None).
    pub fn run_until(
        &self,
        from: Option<StageId>,
        until: Option<StageId>,
        events: Arc<dyn Fn(Event) + Send + Sync>,
        cancel: Arc<AtomicBool>,
    ) -> Result<RunReport, PipelineError> {
        let start = Instant::now();
        std::fs::create_dir_all(&self.out).map_err(|source| PipelineError::Io {
            path: self.out.clone(),
            source,
        })?;
        // Checked again by the prior stages, which fail with the reason; decode runs regardless.
        let label = stages::prior_label(&self.input, self.config.priors.source).unwrap_or("none");
        // The manifest and the parameters first, so the folder can be opened whatever happens next.
        let cfg_path = self.out.join(CONFIG_FILE);
        crate::io::atomic::write_bytes(&cfg_path, self.config.to_toml().as_bytes()).map_err(
            |source| PipelineError::Io {
                path: cfg_path,
                source,
            },
        )?;
        let run = StageRunner {
            pipeline: self,
            keys: self.keys()?,
            model: OnceLock::new(),
            model_source: self.body_model_source(),
            events,
            cancel,
            label,
        };
        let mut reports = Vec::new();
        let mut forced = false;
        let mut run_peak = 0.0f64;
        // The decoded frame count, for frames/s; known once decode is done or cached.
        let mut frames: Option<f64> = None;
        let wanted = |s: StageId| until.is_none_or(|u| u == s || u.depends_on(s));
        for s in StageId::ALL.into_iter().filter(|s| wanted(*s)) {
            forced |= from == Some(s);
            let dir = self.stage_dir(s);
            if let (false, CacheState::Valid(rec)) = (forced, cache::check(&dir, &run.keys[&s])) {
                (run.events)(Event::Finished {
                    stage: s,
                    seconds: 0.0,
                    cached: true,
                });
                reports.push(StageReport {
                    stage: s,
                    ran: false,
                    seconds: rec.seconds,
                    frames_per_s: None,
                    peak_rss_mb: None,
                    disk_mb: disk_mb(&dir),
                    summary: rec.summary,
                });
                continue;
            }
            // The run's peak is kept across the resets.
            run_peak = run_peak.max(peak_rss_mb().unwrap_or(0.0));
            reports.push(run.run_stage(s, &dir, &mut frames)?);
        }
        let report = RunReport {
            stages: reports,
            seconds: start.elapsed().as_secs_f64(),
            peak_rss_mb: peak_rss_mb().map(|p| p.max(run_peak)),
            priors: label.into(),
        };
        write_json(&self.out.join(crate::io::folders::REPORT_FILE), &report)?;
        Ok(report)
    }

    fn write_manifest(&self, priors: &str) -> Result<(), PipelineError> {
        let info = stages::read_decode_info(&self.out).map_err(|source| PipelineError::Stage {
            stage: "decode",
            source,
        })?;
        let input = std::fs::canonicalize(self.input.path())
            .unwrap_or_else(|_| self.input.path().to_owned());
        let body_model = self.body_model_source();
        Reconstruction::create(
            &self.out,
            ReconstructionManifest {
                format: RECONSTRUCTION_FORMAT.into(),
                version: FORMAT_VERSION,
                input: input.display().to_string(),
                fps: info.fps,
                frame_count: info.frames,
                intrinsics: info.intrinsics,
                body_model,
                priors: priors.into(),
            },
        )?;
        Ok(())
    }
}

/// What the stages of one run share: the keys, the body model (loaded by the first stage that
/// poses bodies), the event sink and the cancel flag.
struct StageRunner<'p> {
    pipeline: &'p Pipeline,
    keys: BTreeMap<StageId, String>,
    model: OnceLock<BodyModel>,
    model_source: String,
    events: Arc<dyn Fn(Event) + Send + Sync>,
    cancel: Arc<AtomicBool>,
    /// The priors' label, for the manifest decode writes.
    label: &'static str,
}

impl StageRunner<'_> {
    /// Runs stage `s` into `dir` (emptied first), seals its outputs and reports it; `frames` is
    /// the decoded frame count, read once decode has run.
    fn run_stage(
        &self,
        s: StageId,
        dir: &Path,
        frames: &mut Option<f64>,
    ) -> Result<StageReport, PipelineError> {
        let p = self.pipeline;
        (self.events)(Event::Started { stage: s });
        cache::invalidate(dir).map_err(|source| PipelineError::Io {
            path: dir.to_owned(),
            source,
        })?;
        reset_peak_rss();
        let t0 = Instant::now();
        let summary = self.execute(s, dir)?;
        let seconds = t0.elapsed().as_secs_f64();
        let stage_peak = peak_rss_mb();
        let record = StageRecord {
            stage: s.name().into(),
            version: s.version(),
            key: self.keys[&s].clone(),
            params: s.params(&p.config),
            inputs: s
                .deps()
                .iter()
                .map(|d| (d.name().to_owned(), self.keys[d].clone()))
                .collect(),
            files: vec![],
            seconds,
            summary: summary.clone(),
        };
        cache::seal(dir, record).map_err(|source| PipelineError::Io {
            path: dir.to_owned(),
            source,
        })?;
        if s == StageId::Decode {
            p.write_manifest(self.label)?;
        }
        if frames.is_none() {
            *frames = stages::read_decode_info(&p.out)
                .ok()
                .map(|i| i.frames as f64);
        }
        (self.events)(Event::Finished {
            stage: s,
            seconds,
            cached: false,
        });
        Ok(StageReport {
            stage: s,
            ran: true,
            seconds,
            frames_per_s: frames.map(|n| n / seconds.max(1e-9)),
            peak_rss_mb: stage_peak,
            disk_mb: disk_mb(dir),
            summary,
        })
    }

    /// The stage's own work, with its progress sent as events; a failure or a cancel is sent too.
    fn execute(&self, s: StageId, dir: &Path) -> Result<serde_json::Value, PipelineError> {
        let p = self.pipeline;
        let sink = self.events.clone();
        let progress = Progress::new(
            move |f, m| {
                sink(Event::Progress {
                    stage: s,
                    fraction: f,
                    message: m.to_owned(),
                })
            },
            self.cancel.clone(),
        );
        let ctx = Ctx {
            root: &p.out,
            dir: dir.to_owned(),
            input: &p.input,
            config: &p.config,
            progress: &progress,
            body_model: &self.model,
            body_model_source: &self.model_source,
        };
        match s.stage().run(&ctx) {
            Ok(v) => Ok(v),
            Err(StageError::Cancelled) => {
                (self.events)(Event::Cancelled { stage: s });
                Err(PipelineError::Cancelled(s.name()))
            }
            Err(e) => {
                (self.events)(Event::Failed {
                    stage: s,
                    error: e.to_string(),
                });
                Err(PipelineError::Stage {
                    stage: s.name(),
                    source: e,
                })
            }
        }
    }
}
