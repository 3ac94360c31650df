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
pub(crate) mod fleet;
#[cfg(feature = "link")]
pub mod link;
#[cfg(feature = "link")]
pub mod link_access;
pub mod link_key;
#[cfg(feature = "link")]
pub mod link_refusals;
pub mod linking;
pub mod plant;
pub(crate) mod requests;
pub(crate) mod run_dir;
pub mod serve;
pub mod supervisor;
pub mod warm;

use crate::config::ConfigError;
use crate::ipc::{Cadence, IpcError, NodeStatus, Outbox, Services};
use crate::plan::{ControllerKind, RunPlan};
use crate::record::file_error;
use crate::record::latency::LatencyRecorder;
use std::path::{Path, PathBuf};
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
    #[error(transparent)]
    File(#[from] crate::record::FileError),
    /// A file the run wrote is not in its format.
    #[error(transparent)]
    Record(#[from] crate::record::RecordError),
    /// The plant got no valid command for `--max-misses` consecutive ticks.
    #[error(
        "the loop stopped: {}{}",
        crate::record::plant_report::no_command_text(*controller, *ticks, *tick, *estimator_silent),
        cause.as_deref().map(|c| format!("; {c}")).unwrap_or_default()
    )]
    NoCommand {
        /// The active controller.
        controller: u32,
        /// Consecutive misses.
        ticks: u64,
        /// The tick it stopped at.
        tick: u64,
        /// No estimate came for those ticks either: the estimator stopped first.
        estimator_silent: bool,
        /// What the supervisor saw happen to the controller, if anything.
        cause: Option<String>,
    },
    /// The vehicle's state became non-finite.
    #[error(transparent)]
    Diverged(#[from] crate::model::Diverged),
    /// The filter's estimate became non-finite.
    #[error(transparent)]
    EstimateDiverged(#[from] crate::estimate::EstimateDiverged),
    /// A process of the loop died (or exited) before the loop was done.
    #[error("{process} (pid {pid}) {how} at tick {tick}; the loop cannot go on without it ({})", log_note(log))]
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
    /// The run directory is not free: another run holds it, or it holds files and `--force`
    /// was not given.
    #[error(transparent)]
    Busy(#[from] crate::record::lock::LockError),
    /// Something else went wrong with a process (it did not become ready in time, …).
    #[error("{0}")]
    Process(String),
    /// The run plan could not be made, read or written.
    #[error(transparent)]
    Plan(#[from] crate::plan::PlanError),
    /// Writing tick `tick`'s records failed (a full disk says so: `disk full writing …`).
    #[error("{error} at tick {tick}")]
    Write {
        /// The tick whose records were being written.
        tick: u64,
        /// The file and why (not a `source`: the message is whole as it is).
        error: crate::record::FileError,
    },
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

/// Where a dead process's log is, for [`PipelineError::ProcessDied`]: a process started outside
/// auvctl keeps its own.
fn log_note(log: &Path) -> String {
    if log.as_os_str().is_empty() {
        "its log is its own: it was started outside auvctl".to_owned()
    } else {
        format!("its log: {}", log.display())
    }
}

impl PipelineError {
    /// The exit code for this error (the table is [`crate::exit::Exit`]).
    pub fn exit(&self) -> crate::exit::Exit {
        use crate::exit::Exit;
        match self {
            PipelineError::Config(_)
            | PipelineError::Usage(_)
            | PipelineError::Budget(_)
            | PipelineError::Ipc(IpcError::BadDomain(_) | IpcError::RuntimeDir { .. }) => Exit::Usage,
            PipelineError::Busy(e) => e.exit(),
            PipelineError::NoCommand { .. } => Exit::NoCommand,
            PipelineError::Diverged(_) | PipelineError::EstimateDiverged(_) | PipelineError::ProcessDied { .. } => {
                Exit::Died
            }
            PipelineError::Interrupted { .. } => Exit::Interrupted,
            PipelineError::Plan(e) => e.exit(),
            PipelineError::Ipc(_)
            | PipelineError::File(_)
            | PipelineError::Write { .. }
            | PipelineError::Record(_)
            | PipelineError::Process(_) => Exit::Failed,
        }
    }
}

impl PipelineError {
    /// This error, placed at `tick` if it is a file's (the tick whose records failed).
    pub(crate) fn at_tick(self, tick: u64) -> Self {
        match self {
            PipelineError::File(error) => PipelineError::Write { tick, error },
            other => other,
        }
    }
}

/// Which process of a loop this is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RoleId {
    /// `auv-plant`.
    Plant,
    /// `auv-estimator`.
    Estimator,
    /// `auv-controller --id N`.
    Controller {
        /// Its id.
        id: u32,
        /// What it runs.
        kind: ControllerKind,
    },
}

impl RoleId {
    /// Its iceoryx2 node name (also its latency files' prefix).
    pub fn node_name(self) -> String {
        match self {
            RoleId::Plant => "plant".into(),
            RoleId::Estimator => "estimator".into(),
            RoleId::Controller { id, .. } => controller_node_name(id),
        }
    }

    /// (role, id, scheme) of its [`NodeStatus`].
    fn status_fields(self) -> (u32, u32, u32) {
        match self {
            RoleId::Plant => (NodeStatus::PLANT, 0, 0),
            RoleId::Estimator => (NodeStatus::ESTIMATOR, 0, 0),
            RoleId::Controller { id, kind } => (NodeStatus::CONTROLLER, id, kind.code()),
        }
    }
}

/// The log file of controller `id` in a run's `logs/`.
pub fn controller_log_name(id: u32) -> String {
    format!("auv-controller-{id}.log")
}

/// The node name of controller `id` (also its latency files' prefix).
pub fn controller_node_name(id: u32) -> String {
    format!("controller-{id}")
}

/// What every process of a loop starts with: its node in the run's domain (topics open on
/// first use), its heartbeat, and a watch on its parent. The role's loop then takes its ports
/// from `services`, attaches them to its WaitSet, and reports `ready`. The node may outlive
/// the loop: a process serving an experiment's loops ([`serve`]) keeps it for the next.
pub(crate) struct Role<'s> {
    pub(crate) services: &'s Services,
    pub(crate) status: StatusReporter,
    pub(crate) parent: ParentWatch,
    latency_dir: PathBuf,
}

impl<'s> Role<'s> {
    /// `role` of `plan` on `services` (its node in `plan`'s domain); creates the run's
    /// `latency/` directory.
    pub(crate) fn new(plan: &RunPlan, role: RoleId, services: &'s Services) -> Result<Self, PipelineError> {
        if matches!(plan.clock, crate::plan::Clock::Realtime { .. }) {
            crate::ipc::waiting::precise_timers();
        }
        let (code, id, scheme) = role.status_fields();
        let status = StatusReporter::new(services, code, id, scheme)?;
        let latency_dir = plan.run_dir.join("latency");
        std::fs::create_dir_all(&latency_dir).map_err(file_error(latency_dir.clone()))?;
        Ok(Self { services, status, parent: ParentWatch::new(), latency_dir })
    }

    /// A latency recorder `latency/<tag>.{hlog,hgrm}` that closes an interval every second.
    pub(crate) fn recorder(&self, tag: &str) -> Result<LatencyRecorder, PipelineError> {
        Ok(LatencyRecorder::create(&self.latency_dir, tag, Duration::from_secs(1))
            .map_err(file_error(self.latency_dir.clone()))?)
    }

    /// An error naming the latency directory (for a failed write of a recorder).
    pub(crate) fn latency_error(&self) -> impl FnOnce(std::io::Error) -> PipelineError + '_ {
        |e| file_error(self.latency_dir.clone())(e).into()
    }
}

/// Notices when the process that started this one is gone (it was reparented), so that no
/// pipeline process outlives its supervisor.
#[derive(Debug, Clone, Copy)]
pub struct ParentWatch {
    parent: u32,
}

/// The parent this process had when it first asked ([`ParentWatch::new`]; a process main
/// asks as it starts, [`crate::cli::init_process`]).
static FIRST_PARENT: std::sync::OnceLock<u32> = std::sync::OnceLock::new();

impl ParentWatch {
    /// Remembers the parent the process started with: the first call's, for every later one.
    /// A loop's own watch (made when the loop starts) must not take the parent of that moment:
    /// a serving process can start a loop whose plan auvctl wrote just before it was killed,
    /// and would then watch its new parent (init), never noticing it was orphaned.
    pub fn new() -> Self {
        Self { parent: *FIRST_PARENT.get_or_init(std::os::unix::process::parent_id) }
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

/// When a stage's next input is due. On the realtime clock the plant publishes x(k) on its
/// schedule and every stage follows within microseconds, so the next input is due a period
/// after the earliest arrival on the tick grid ([`Cadence`]); in lockstep it is due at once,
/// the next input being the loop's answer to this stage's output.
pub(crate) struct NextInput(Option<Cadence>);

impl NextInput {
    pub(crate) fn new(clock: &crate::plan::Clock) -> Self {
        match *clock {
            crate::plan::Clock::Realtime { period, .. } => Self(Some(Cadence::new(period))),
            crate::plan::Clock::Lockstep { .. } => Self(None),
        }
    }

    /// The input of `tick` came at `at` and was answered: when the next one is due.
    pub(crate) fn after(&mut self, tick: u64, at: Instant) -> Instant {
        match &mut self.0 {
            Some(cadence) => {
                cadence.observe(tick, at);
                cadence.next_due().unwrap_or(at)
            }
            None => crate::clock::now(),
        }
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
            host: crate::ipc::host_bytes(&crate::process::host_name()),
            ..NodeStatus::default()
        };
        Ok(Self { outbox: services.status()?.outbox()?, status, last: crate::clock::now() })
    }

    /// Says from now on that this process reached the loop's domain over a link.
    pub fn mark_linked(&mut self) {
        self.status.linked = 1;
    }

    /// Publishes `phase` now.
    pub fn phase(&mut self, phase: u32) -> Result<(), IpcError> {
        self.status.phase = phase;
        self.send()
    }

    /// Updates the counters and publishes if a second has passed; `p99_ns` is asked only then
    /// (a quantile of a histogram is not free, and a tick can take microseconds).
    pub fn progress(
        &mut self,
        tick: u64,
        misses: u64,
        rejected: u64,
        p99_ns: impl FnOnce() -> u64,
    ) -> Result<(), IpcError> {
        self.status.tick = tick;
        self.status.misses = misses;
        self.status.rejected = rejected;
        if self.due() {
            self.status.p99_ns = p99_ns();
            self.send()
        } else {
            Ok(())
        }
    }

    /// Sets the p99 the next status carries (before the last one, [`Self::phase`]).
    pub fn set_p99(&mut self, p99_ns: u64) {
        self.status.p99_ns = p99_ns;
    }

    fn due(&self) -> bool {
        self.last.elapsed() >= Duration::from_secs(1)
    }

    /// Publishes the last status again if a second has passed. Besides telling the
    /// supervisor the process is alive, each send hands the history to late subscribers.
    ///
    /// Only for waits outside the loop (before the start): a loop calls [`Self::progress`]
    /// every round instead, which is the heartbeat too. Both beside each other, the heartbeat
    /// takes every due second first and the status never carries a p99.
    pub fn heartbeat(&mut self) -> Result<(), IpcError> {
        if self.due() { self.send() } else { Ok(()) }
    }

    fn send(&mut self) -> Result<(), IpcError> {
        self.last = crate::clock::now();
        self.outbox.send(self.status)
    }
}
