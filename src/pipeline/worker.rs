//! The background worker: the pipeline runs on its own thread, takes commands (run from a stage,
//! cancel, shut down) and sends events (stage started, progress, finished, failed, cancelled, the
//! run's result) over channels, so that neither the GUI nor the CLI ever blocks on a stage. Cancel
//! sets a flag that the running stage checks between units of work (a frame, an iteration): it
//! stops within about a second and everything finished before it stays valid.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::thread::JoinHandle;

use super::{Config, Event, Pipeline, RunReport, StageId};

pub enum Command {
    /// Run `input` into `out` with `config`, forcing `from` and what follows.
    Run {
        input: PathBuf,
        out: PathBuf,
        config: Box<Config>,
        from: Option<StageId>,
    },
    Shutdown,
}

pub enum Message {
    Event(Event),
    /// The run ended: its report, or why it did not complete.
    Done(Result<RunReport, String>),
}

pub struct Worker {
    commands: Sender<Command>,
    pub messages: Receiver<Message>,
    cancel: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Worker {
    pub fn spawn() -> Self {
        let (commands, rx) = channel::<Command>();
        let (tx, messages) = channel::<Message>();
        let cancel = Arc::new(AtomicBool::new(false));
        let flag = cancel.clone();
        let thread = std::thread::Builder::new()
            .name("synchmr-pipeline".into())
            .spawn(move || {
                while let Ok(cmd) = rx.recv() {
                    match cmd {
                        Command::Shutdown => break,
                        Command::Run {
                            input,
                            out,
                            config,
                            from,
                        } => {
                            flag.store(false, Ordering::SeqCst);
                            let tx_events = std::sync::Mutex::new(tx.clone());
                            let events = Arc::new(move |e| {
                                if let Ok(t) = tx_events.lock() {
                                    let _ = t.send(Message::Event(e));
                                }
                            });
                            let result = Pipeline::new(&input, &out, *config)
                                .and_then(|p| p.run(from, events, flag.clone()));
                            let _ = tx.send(Message::Done(result.map_err(|e| e.to_string())));
                        }
                    }
                }
            })
            .ok();
        Self {
            commands,
            messages,
            cancel,
            thread,
        }
    }

    pub fn run(&self, input: PathBuf, out: PathBuf, config: Config, from: Option<StageId>) {
        let _ = self.commands.send(Command::Run {
            input,
            out,
            config: Box::new(config),
            from,
        });
    }

    /// Asks the running stage to stop; takes effect at its next check.
    pub fn cancel(&self) {
        self.cancel.store(true, Ordering::SeqCst);
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        self.cancel();
        let _ = self.commands.send(Command::Shutdown);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
