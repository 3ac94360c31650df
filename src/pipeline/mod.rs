//! The closed loop as separate processes over iceoryx2 (DESIGN §1).
//!
//! ```text
//!              auv/plant/state               auv/estimate
//!   auv-plant ────────────────► auv-estimator ────────────► auv-controller (×n)
//!      ▲  ▲                                                        │
//!      │  └───────────────────────── auv/command ◄─────────────────┘
//!      └──── auv/supervisor ◄── auvctl ──► auv/status (every process → auvctl)
//! ```
//!
//! Tick k: the plant publishes x(k) and τ(k−1); the estimator measures, filters and publishes
//! x̂(k) with u(k−1); each controller publishes τ(k); the plant applies the active controller's
//! τ(k) over [kTs, (k+1)Ts) and publishes tick k+1. With `lockstep` the plant waits for the
//! active command (bounded by a timeout), so a run is deterministic and as fast as the
//! compute; with `realtime` it ticks on a fixed schedule and holds τ(k−1) when the command
//! misses its deadline.
//!
//! Each role is a plain function over the library's stages ([`crate::sim`]): the binaries in
//! `bin/` only parse arguments and call [`plant::run`], [`estimator::run`] or
//! [`controller::run`]; `auvctl run` calls [`supervisor::run`].

pub(crate) mod child;
pub mod client;
pub mod controller;
pub mod estimator;
pub mod fleet;
pub mod plant;
pub mod supervisor;

use crate::config::ConfigError;
use crate::ipc::{IpcError, NodeStatus, Outbox, Services};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Why a pipeline process stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// The transport failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// The configuration was bad.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// A file could not be written or read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The plant got no valid command for `--max-misses` consecutive ticks.
    #[error(
        "the loop stopped: no command from controller {controller} for {ticks} consecutive ticks (last at tick {tick}){}",
        cause.as_deref().map(|c| format!("; {c}")).unwrap_or_default()
    )]
    NoCommand {
        /// The active controller.
        controller: u32,
        /// Consecutive misses.
        ticks: u64,
        /// The tick it stopped at.
        tick: u64,
        /// What the supervisor saw happen to the controller, if anything.
        cause: Option<String>,
    },
    /// The vehicle's state became non-finite.
    #[error(transparent)]
    Diverged(#[from] crate::sim::Diverged),
    /// The filter's estimate became non-finite.
    #[error(transparent)]
    EstimateDiverged(#[from] crate::sim::EstimateDiverged),
    /// A process of the loop died (or exited) before the loop was done.
    #[error("{process} (pid {pid}) {how} at tick {tick}; the loop cannot go on without it (its log: {})", log.display())]
    ProcessDied {
        /// `auv-plant`, `auv-estimator`, …
        process: String,
        /// Its process id.
        pid: u32,
        /// `was killed by SIGKILL`, `exited with code 1`, …
        how: String,
        /// The plant's latest tick when it was noticed.
        tick: u64,
        /// Its log file.
        log: PathBuf,
    },
    /// Another run holds the run directory.
    #[error(transparent)]
    Busy(#[from] crate::record::lock::LockError),
    /// Something else went wrong with a process (it did not become ready in time, …).
    #[error("{0}")]
    Process(String),
    /// The output directory holds files.
    #[error("{0}: the output directory is not empty; choose a new one or pass --force")]
    NotEmpty(PathBuf),
    /// A command-line value that makes no sense.
    #[error(transparent)]
    Clock(#[from] crate::cli::ClockError),
    /// Run options that contradict each other (what, and how to fix it).
    #[error("{0}")]
    Usage(String),
    /// The run would write more than a run directory may hold, or than the disk has free.
    #[error(transparent)]
    Budget(#[from] crate::record::budget::BudgetError),
    /// A stopping signal (SIGINT, SIGTERM, SIGHUP) stopped the run.
    #[error("interrupted by {by} at tick {ticks}: the run directory {} keeps every completed tick; rerun the same command with a new --out to start over", dir.display())]
    Interrupted {
        /// The signal.
        by: String,
        /// Ticks completed.
        ticks: u64,
        /// The run directory.
        dir: PathBuf,
    },
}

impl PipelineError {
    /// The exit code for this error (the table is [`crate::exit::Exit`]).
    pub fn exit(&self) -> crate::exit::Exit {
        use crate::exit::Exit;
        match self {
            PipelineError::Config(_)
            | PipelineError::NotEmpty(_)
            | PipelineError::Clock(_)
            | PipelineError::Usage(_)
            | PipelineError::Busy(_)
            | PipelineError::Budget(_)
            | PipelineError::Ipc(IpcError::BadDomain(_) | IpcError::RuntimeDir { .. }) => Exit::Usage,
            PipelineError::NoCommand { .. } => Exit::NoCommand,
            PipelineError::Diverged(_) | PipelineError::EstimateDiverged(_) | PipelineError::ProcessDied { .. } => {
                Exit::Died
            }
            PipelineError::Interrupted { .. } => Exit::Interrupted,
            PipelineError::Ipc(_) | PipelineError::Io { .. } | PipelineError::Process(_) => Exit::Failed,
        }
    }
}

pub(crate) fn io_error(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> PipelineError {
    let path = path.into();
    move |source| PipelineError::Io { path, source }
}

/// How the plant keeps time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Clock {
    /// Wait for the active command of every tick (deterministic).
    Lockstep {
        /// Longest wait for one command.
        timeout: Duration,
        /// Consecutive misses after which the plant stops.
        max_misses: u64,
    },
    /// Tick on the schedule t₀ + k·period; τ(k) must arrive `deadline` after tick k starts.
    Realtime {
        /// Wall time per tick (Ts, or shorter for load tests).
        period: Duration,
        /// Time from the tick's start (x(k) published) by which τ(k) must arrive.
        deadline: Duration,
        /// Consecutive ticks without a command after which the plant stops (ticks the plant
        /// itself lost to a pause do not count).
        max_misses: u64,
    },
}

impl Clock {
    /// `lockstep` or `realtime`.
    pub fn name(&self) -> &'static str {
        match self {
            Clock::Lockstep { .. } => "lockstep",
            Clock::Realtime { .. } => "realtime",
        }
    }

    /// The process arguments that give a plant this clock (`auv-plant --clock …`); the
    /// durations in whole nanoseconds, so the child's clock equals this one exactly.
    pub fn to_args(&self) -> Vec<String> {
        let ms = |d: Duration| format!("{}", d.as_nanos() as f64 / 1e6);
        match *self {
            Clock::Lockstep { timeout, max_misses } => vec![
                "--clock".into(),
                "lockstep".into(),
                "--timeout-ms".into(),
                ms(timeout),
                "--max-misses".into(),
                max_misses.to_string(),
            ],
            Clock::Realtime { period, deadline, max_misses } => vec![
                "--clock".into(),
                "realtime".into(),
                "--period-ms".into(),
                ms(period),
                "--deadline-ms".into(),
                ms(deadline),
                "--max-misses".into(),
                max_misses.to_string(),
            ],
        }
    }

    /// Consecutive ticks without a command after which the plant stops the loop.
    pub fn max_misses(&self) -> u64 {
        match *self {
            Clock::Lockstep { max_misses, .. } | Clock::Realtime { max_misses, .. } => max_misses,
        }
    }
}

/// Notices when the process that started this one is gone (it was reparented), so that no
/// pipeline process outlives its supervisor.
#[derive(Debug, Clone, Copy)]
pub struct ParentWatch {
    parent: u32,
}

impl ParentWatch {
    /// Remembers the current parent.
    pub fn new() -> Self {
        Self { parent: std::os::unix::process::parent_id() }
    }

    /// True if the parent has exited.
    pub fn orphaned(&self) -> bool {
        std::os::unix::process::parent_id() != self.parent
    }
}

impl Default for ParentWatch {
    fn default() -> Self {
        Self::new()
    }
}

/// Why a process of the loop should stop after a wait that ended with `woke`, if it should: its
/// parent (auvctl) is gone, or a stopping signal came.
pub(crate) fn interruption(woke: crate::ipc::Woke, parent: &ParentWatch) -> Option<String> {
    if parent.orphaned() {
        Some("its parent (auvctl) is gone".into())
    } else if woke == crate::ipc::Woke::Terminate {
        Some(crate::signals::termination().unwrap_or("a stopping signal").to_owned())
    } else {
        None
    }
}

/// Publishes this process's [`NodeStatus`] on changes and at least once per second.
pub struct StatusReporter {
    outbox: Outbox<NodeStatus>,
    status: NodeStatus,
    last: Instant,
}

impl StatusReporter {
    /// A reporter for `role` / `id` / `scheme`.
    pub fn new(services: &Services, role: u32, id: u32, scheme: u32) -> Result<Self, IpcError> {
        let status = NodeStatus {
            layout_version: crate::ipc::LAYOUT_VERSION,
            role,
            id,
            phase: 0,
            pid: std::process::id(),
            scheme,
            ..NodeStatus::default()
        };
        Ok(Self { outbox: services.status.outbox()?, status, last: Instant::now() })
    }

    /// Publishes `phase` now.
    pub fn phase(&mut self, phase: u32) -> Result<(), IpcError> {
        self.status.phase = phase;
        self.send()
    }

    /// Updates the counters and publishes if a second has passed.
    pub fn progress(&mut self, tick: u64, misses: u64, rejected: u64, p99_ns: u64) -> Result<(), IpcError> {
        self.status.tick = tick;
        self.status.misses = misses;
        self.status.rejected = rejected;
        self.status.p99_ns = p99_ns;
        self.heartbeat()
    }

    /// Publishes the last status again if a second has passed. Besides telling the
    /// supervisor the process is alive, each send hands the history to late subscribers.
    pub fn heartbeat(&mut self) -> Result<(), IpcError> {
        if self.last.elapsed() >= Duration::from_secs(1) { self.send() } else { Ok(()) }
    }

    fn send(&mut self) -> Result<(), IpcError> {
        self.last = Instant::now();
        self.outbox.send(self.status)
    }
}
