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

pub mod client;
pub mod controller;
pub mod estimator;
pub mod fleet;
pub mod plant;
pub mod supervisor;

use crate::config::ConfigError;
use crate::ipc::{IpcError, NodeStatus, Outbox, Services};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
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
    /// The lockstep plant got no valid command for too many consecutive ticks.
    #[error("no command from controller {controller} for {ticks} consecutive ticks (last at tick {tick}); stopping")]
    NoCommand {
        /// The active controller.
        controller: u32,
        /// Consecutive misses.
        ticks: u64,
        /// The tick it stopped at.
        tick: u64,
    },
    /// A process did not become ready, or died.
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
    /// SIGINT/SIGTERM stopped the run.
    #[error("interrupted at tick {ticks}: the run directory {} keeps every completed tick; rerun the same command with a new --out to start over", dir.display())]
    Interrupted {
        /// Ticks completed.
        ticks: u64,
        /// The run directory.
        dir: PathBuf,
    },
}

impl PipelineError {
    /// The process exit code for this error: 2 for input the user can fix, 3 for a lockstep
    /// run stopped for lack of commands, 130 for an interrupt, 1 otherwise.
    pub fn exit_code(&self) -> u8 {
        match self {
            PipelineError::Config(_)
            | PipelineError::NotEmpty(_)
            | PipelineError::Clock(_)
            | PipelineError::Usage(_)
            | PipelineError::Budget(_) => 2,
            PipelineError::Ipc(IpcError::BadDomain(_) | IpcError::RuntimeDir { .. }) => 2,
            PipelineError::NoCommand { .. } => 3,
            PipelineError::Interrupted { .. } => 130,
            _ => 1,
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
        /// Time from publishing x(k) by which τ(k) must arrive.
        deadline: Duration,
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
}

/// Flags set by signals, checked by the loops between waits.
#[derive(Debug, Clone)]
pub struct Signals {
    dump: Arc<AtomicBool>,
}

impl Signals {
    /// Registers SIGUSR1 (write latency files now). SIGINT and SIGTERM are iceoryx2's: its
    /// WaitSet returns them as termination requests, and the loops then flush and exit 0.
    pub fn register() -> Result<Self, PipelineError> {
        let dump = Arc::new(AtomicBool::new(false));
        signal_hook::flag::register(signal_hook::consts::SIGUSR1, Arc::clone(&dump))
            .map_err(|source| PipelineError::Io { path: "SIGUSR1 handler".into(), source })?;
        Ok(Self { dump })
    }

    /// True once after each SIGUSR1.
    pub fn take_dump_request(&self) -> bool {
        self.dump.swap(false, Ordering::Relaxed)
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

/// How a process waits for its next sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Waiting {
    /// Sleep on the WaitSet until a listener fires (the default; no CPU while idle).
    #[default]
    Block,
    /// Poll without sleeping (transport benchmarks only: each process burns a core).
    Spin,
}

impl Waiting {
    /// The timeout to give the WaitSet: `timeout` when blocking, zero when spinning.
    pub(crate) fn timeout(self, timeout: Duration) -> Duration {
        match self {
            Waiting::Block => timeout,
            Waiting::Spin => Duration::ZERO,
        }
    }
}

/// What a bounded wait on a WaitSet ended with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Woke {
    /// An attachment fired, or the timeout passed.
    Events,
    /// SIGINT or SIGTERM: flush and exit.
    Terminate,
}

/// Blocks on `waitset` for at most `timeout` (no busy polling); the caller drains its inboxes.
pub(crate) fn wait(
    waitset: &iceoryx2::waitset::WaitSet<iceoryx2::prelude::ipc::Service>,
    timeout: Duration,
) -> Result<Woke, IpcError> {
    use iceoryx2::prelude::CallbackProgression;
    use iceoryx2::waitset::WaitSetRunResult;
    match waitset.wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, timeout) {
        Ok(WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt) => Ok(Woke::Terminate),
        Ok(_) => Ok(Woke::Events),
        Err(e) => Err(IpcError::runtime("waiting on the WaitSet".into(), e)),
    }
}

/// Sleeps until `until` in slices of at most `slice`, calling `between` after each; returns
/// [`Woke::Terminate`] as soon as SIGINT/SIGTERM arrive or `between` returns true. A plain
/// sleep, not the WaitSet: its timeouts have epoll's 1 ms granularity, too coarse for
/// millisecond periods.
pub(crate) fn sleep_until(
    node: &iceoryx2::node::Node<iceoryx2::prelude::ipc::Service>,
    until: std::time::Instant,
    slice: Duration,
    mut between: impl FnMut() -> Result<bool, IpcError>,
) -> Result<Woke, IpcError> {
    use iceoryx2::node::NodeWaitFailure;
    loop {
        let now = std::time::Instant::now();
        if now >= until {
            return Ok(Woke::Events);
        }
        match node.wait((until - now).min(slice)) {
            Ok(()) => {}
            Err(NodeWaitFailure::TerminationRequest) => return Ok(Woke::Terminate),
            // Any signal cuts the sleep short (SIGUSR1 too); a zero wait tells whether it
            // was a termination request.
            Err(NodeWaitFailure::Interrupt) => {
                if node.wait(Duration::ZERO).is_err() {
                    return Ok(Woke::Terminate);
                }
            }
        }
        if between()? {
            return Ok(Woke::Terminate);
        }
    }
}

/// A WaitSet that hands SIGINT/SIGTERM back as [`Woke::Terminate`].
pub(crate) fn new_waitset() -> Result<iceoryx2::waitset::WaitSet<iceoryx2::prelude::ipc::Service>, IpcError> {
    iceoryx2::prelude::WaitSetBuilder::new()
        .signal_handling_mode(iceoryx2::prelude::SignalHandlingMode::HandleTerminationRequests)
        .create::<iceoryx2::prelude::ipc::Service>()
        .map_err(|e| IpcError::setup("WaitSet".into(), e))
}

pub(crate) fn attach<'w, 'a>(
    waitset: &'w iceoryx2::waitset::WaitSet<iceoryx2::prelude::ipc::Service>,
    listener: &'a iceoryx2::port::listener::Listener<iceoryx2::prelude::ipc::Service>,
) -> Result<iceoryx2::waitset::WaitSetGuard<'w, 'a, iceoryx2::prelude::ipc::Service>, IpcError> {
    waitset.attach_notification(listener).map_err(|e| IpcError::setup("attaching a listener".into(), e))
}
