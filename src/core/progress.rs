//! Progress reporting and cancellation for long stages. A stage calls `step` as it goes and
//! `check` between units of work; the pipeline's worker turns the reports into events for the CLI
//! and the GUI, and sets the cancel flag, which makes `check` return `Cancelled` so the stage
//! stops within one unit of work (a frame, an iteration) and nothing half-done is kept.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// The stage was cancelled by the user.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("cancelled")]
pub struct Cancelled;

type Sink = dyn Fn(f64, &str) + Send + Sync;

/// A handle a stage reports through; cheap to clone.
#[derive(Clone)]
pub struct Progress {
    sink: Option<Arc<Sink>>,
    cancel: Arc<AtomicBool>,
}

impl Progress {
    /// Reports nowhere and is never cancelled.
    pub fn none() -> Self {
        Self {
            sink: None,
            cancel: Arc::new(AtomicBool::new(false)),
        }
    }

    /// Reports `(fraction in [0, 1], message)` to `sink`; cancelled when `cancel` is set.
    pub fn new(sink: impl Fn(f64, &str) + Send + Sync + 'static, cancel: Arc<AtomicBool>) -> Self {
        Self {
            sink: Some(Arc::new(sink)),
            cancel,
        }
    }

    pub fn step(&self, fraction: f64, message: &str) {
        if let Some(s) = &self.sink {
            s(fraction.clamp(0.0, 1.0), message);
        }
    }

    pub fn is_cancelled(&self) -> bool {
        self.cancel.load(Ordering::Relaxed)
    }

    /// `Err(Cancelled)` once cancellation was requested.
    pub fn check(&self) -> Result<(), Cancelled> {
        if self.is_cancelled() {
            Err(Cancelled)
        } else {
            Ok(())
        }
    }
}
