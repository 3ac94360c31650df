//! Command-line arguments shared by `auvctl` and the process binaries (clap derive), so each
//! flag is defined — and documented in `--help` — once.

use crate::config::{ConfigError, LoadedConfig, load};
use crate::control::Scheme;
use crate::plan::{Clock, DEFAULT_LOCKSTEP_MISSES, DEFAULT_TIMEOUT};
use clap::{Args, ValueEnum};
use std::io::Write as _;
use std::path::PathBuf;
use std::time::Duration;

/// A controller scheme on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SchemeArg {
    /// Linear MPC, closed form, with a KF.
    Lmpc,
    /// Nonlinear MPC by Levenberg–Marquardt, with an EKF.
    Nmpc,
    /// MPC-RNN: QP solved by a recurrent (simplified dual) network, with an EKF.
    Rnn,
    /// MPC-QP: MPC-RNN's QP solved exactly by a dual active-set method, with an EKF.
    Qp,
}

impl From<SchemeArg> for Scheme {
    fn from(s: SchemeArg) -> Self {
        match s {
            SchemeArg::Lmpc => Scheme::Lmpc,
            SchemeArg::Nmpc => Scheme::Nmpc,
            SchemeArg::Rnn => Scheme::Rnn,
            SchemeArg::Qp => Scheme::Qp,
        }
    }
}

/// `--config` and `--set`.
#[derive(Debug, Clone, Args)]
pub struct ConfigArgs {
    /// TOML configuration file [default: the built-in experiment-1 scenario].
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Override a key, e.g. `--set mpc.horizon=11` or `--set estimator.filter=truth`;
    /// repeatable, applied in order after the file.
    #[arg(long, value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

impl ConfigArgs {
    /// Loads and validates the configuration.
    pub fn load(&self) -> Result<LoadedConfig, ConfigError> {
        load(self.config.as_deref(), &self.set)
    }
}

/// How the plant keeps time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ClockArg {
    /// Wait for each tick's active command (deterministic; as fast as the compute).
    Lockstep,
    /// Tick on a fixed wall-clock schedule; late commands are deadline misses.
    Realtime,
}

/// How the loop's processes wait for their inputs (`--wait`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum WaitArg {
    /// Sleep on the WaitSet until the input comes (no CPU while idle; a wake-up per hop).
    Block,
    /// Poll without ever sleeping (transport benchmarks only: each process burns a core).
    Spin,
    /// Sleep until shortly before each input is due, spin briefly around it, then block.
    Adaptive,
}

impl From<WaitArg> for crate::ipc::Waiting {
    fn from(w: WaitArg) -> Self {
        match w {
            WaitArg::Block => Self::Block,
            WaitArg::Spin => Self::Spin,
            WaitArg::Adaptive => Self::Adaptive,
        }
    }
}

/// The plant's clock flags.
#[derive(Debug, Clone, Args)]
pub struct ClockArgs {
    /// `lockstep` (deterministic) or `realtime`.
    #[arg(long, value_enum, default_value_t = ClockArg::Lockstep)]
    pub clock: ClockArg,
    /// Realtime only: wall time per tick in ms [default: Ts]. Shorter periods are load tests;
    /// the simulation still advances Ts per tick.
    #[arg(long, value_name = "MS")]
    pub period_ms: Option<f64>,
    /// Realtime only: τ(k) must arrive this long after tick k starts [default: half the period].
    #[arg(long, value_name = "MS")]
    pub deadline_ms: Option<f64>,
    /// Lockstep only: longest wait for one tick's command, in ms of the plant's running time (a
    /// pause of the job does not count) [default: 2000].
    #[arg(long, value_name = "MS")]
    pub timeout_ms: Option<f64>,
    /// Stop the loop (exit 3) after this many consecutive ticks without a command [default:
    /// lockstep 3; realtime the ticks of one second, at least 3]. Ticks a realtime plant
    /// loses to its own pause do not count.
    #[arg(long, value_name = "N")]
    pub max_misses: Option<u64>,
}

/// A clock flag that makes no sense.
#[derive(Debug, thiserror::Error)]
#[error("--{flag}: {message}")]
pub struct ClockError {
    flag: &'static str,
    message: String,
}

/// A duration flag in ms, within the bounds every clock is checked against
/// ([`crate::plan::Clock::check`], plan files too).
fn positive_ms(flag: &'static str, ms: f64) -> Result<Duration, ClockError> {
    use crate::plan::{MAX_CLOCK_DURATION, MIN_CLOCK_DURATION};
    if (MIN_CLOCK_DURATION.as_secs_f64() * 1e3..=MAX_CLOCK_DURATION.as_secs_f64() * 1e3).contains(&ms) {
        // Whole nanoseconds, so that the clock a child parses is this one exactly.
        Ok(Duration::from_nanos((ms * 1e6).round() as u64))
    } else {
        Err(ClockError {
            flag,
            message: format!("must be a number of milliseconds from 0.001 to 3600000 (one hour), got {ms}"),
        })
    }
}

fn not_with(flag: &'static str, clock: &str) -> ClockError {
    ClockError { flag, message: format!("does not apply to --clock {clock}; leave it out") }
}

impl ClockArgs {
    /// The clock for sampling interval `ts` (s). Flags of the other clock are refused.
    pub fn clock(&self, ts: f64) -> Result<Clock, ClockError> {
        let max_misses = |default: u64| match self.max_misses {
            Some(0) => Err(ClockError { flag: "max-misses", message: "must be ≥ 1".into() }),
            Some(n) => Ok(n),
            None => Ok(default),
        };
        match self.clock {
            ClockArg::Lockstep => {
                if self.period_ms.is_some() {
                    return Err(not_with("period-ms", "lockstep"));
                }
                if self.deadline_ms.is_some() {
                    return Err(not_with("deadline-ms", "lockstep"));
                }
                let timeout = match self.timeout_ms {
                    Some(ms) => positive_ms("timeout-ms", ms)?,
                    None => DEFAULT_TIMEOUT,
                };
                Ok(Clock::Lockstep { timeout, max_misses: max_misses(DEFAULT_LOCKSTEP_MISSES)? })
            }
            ClockArg::Realtime => {
                if self.timeout_ms.is_some() {
                    return Err(not_with("timeout-ms", "realtime"));
                }
                let period = positive_ms("period-ms", self.period_ms.unwrap_or(ts * 1e3))?;
                let deadline = match self.deadline_ms {
                    Some(ms) => positive_ms("deadline-ms", ms)?,
                    None => period / 2,
                };
                if deadline > period {
                    return Err(ClockError {
                        flag: "deadline-ms",
                        message: format!("must not exceed the period ({} ms)", period.as_secs_f64() * 1e3),
                    });
                }
                // One second of ticks: a pause of the job shorter than that is ridden out.
                let one_second = Duration::from_secs(1).as_nanos().div_ceil(period.as_nanos().max(1));
                let default = u64::try_from(one_second).unwrap_or(u64::MAX).max(3);
                Ok(Clock::Realtime { period, deadline, max_misses: max_misses(default)? })
            }
        }
    }
}

/// The flags every pipeline process takes: its run plan (written by `auvctl run` into the run
/// directory; see [`crate::plan`]), or `--serve` for one loop after another.
#[derive(Debug, Clone, Args)]
pub struct PlanArgs {
    /// The run plan: `plan.toml` in the run directory.
    #[arg(long, value_name = "FILE", required_unless_present = "serve", conflicts_with = "serve")]
    pub plan: Option<PathBuf>,
    /// Serve loops one after another (how `auvctl exp` keeps a loop's processes across its loops):
    /// read the path of each loop's plan.toml from stdin, one per line, log into that run's
    /// logs/, and answer `done` on stdout after each; exit 0 at the end of the input. Every plan
    /// must be of the first one's iceoryx2 domain (the node stays open).
    #[arg(long)]
    pub serve: bool,
}

/// A process main: logging and signals ([`init_process`]), then `body` on each plan — the one
/// of `--plan` on a node `node` opened in its domain with the role's ports (`open`), or with
/// `--serve` every plan read from stdin on one node and one set of ports
/// ([`crate::pipeline::serve`], logging into `logs/<log_name>`) — and the exit ([`exit_with`]).
pub fn process_main<P>(
    program: &str,
    args: &PlanArgs,
    (node, log_name): (&str, &str),
    open: impl Fn(&crate::ipc::Services) -> Result<P, crate::pipeline::PipelineError>,
    mut body: impl FnMut(&crate::plan::RunPlan, &crate::ipc::Services, &P) -> Result<(), crate::pipeline::PipelineError>,
) -> std::process::ExitCode {
    let result = init_process().and_then(|()| match &args.plan {
        Some(path) if !args.serve => {
            let plan = crate::plan::RunPlan::read(path)?;
            crate::record::reserve::hold(&crate::pipeline::run_dir::reserve_path(&plan.run_dir, log_name));
            let services = crate::ipc::Services::open(&plan.domain, node)?;
            body(&plan, &services, &open(&services)?)
        }
        _ => crate::pipeline::serve::serve(node, log_name, open, body),
    });
    exit_with(program, result)
}

/// Logs to stderr through `tracing`, filtered by `RUST_LOG` (default: `default_level`), with
/// colours only when stderr is a terminal (a process of a loop writes into `logs/*.log`).
pub fn init_logging(default_level: &str) {
    init_logging_with(default_level, None);
}

/// A layer of a process's own beside its log ([`init_logging_with`]), with its own filter.
pub type ExtraLayer = Box<dyn tracing_subscriber::Layer<tracing_subscriber::Registry> + Send + Sync>;

/// [`init_logging`], and `extra` seeing the events its own filter lets through, whatever
/// `RUST_LOG` says (the log's filter is the log's only).
pub fn init_logging_with(default_level: &str, extra: Option<ExtraLayer>) {
    use std::io::IsTerminal;
    use tracing_subscriber::prelude::*;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| default_level.into());
    let log = tracing_subscriber::fmt::layer().with_ansi(std::io::stderr().is_terminal()).with_writer(std::io::stderr);
    tracing_subscriber::registry().with(extra).with(log.with_filter(filter)).init();
}

/// Starts a process of a loop: logging at `info` (its stderr is its log file, and it logs
/// why it exits) and the signal handlers of [`crate::signals`].
pub fn init_process() -> Result<(), crate::pipeline::PipelineError> {
    init_process_with(None)
}

/// [`init_process`] with a layer of the process's own ([`init_logging_with`]).
pub fn init_process_with(extra: Option<ExtraLayer>) -> Result<(), crate::pipeline::PipelineError> {
    init_logging_with("info", extra);
    // The parent (auvctl) as the process starts: every loop's watch compares with it.
    let _ = crate::pipeline::ParentWatch::new();
    crate::signals::install()
        .map_err(|e| crate::pipeline::PipelineError::File(crate::record::file_error("the signal handlers")(e)))
}

/// Ends a process main: logs and prints the error chain as one line prefixed by `program`
/// and exits with its code ([`crate::exit`]).
pub fn exit_with(program: &str, result: Result<(), crate::pipeline::PipelineError>) -> std::process::ExitCode {
    // The reserve goes first: on a full disk it is the room the last line needs.
    crate::record::reserve::release();
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(error) => {
            let exit = exit_of(&error);
            // Not eprintln!: it panics when stderr cannot be written (a log on a full disk), and
            // the exit code must stay the error's.
            let _ =
                writeln!(std::io::stderr(), "{program}: {} (exit {})", crate::exit::error_chain(&error), exit.code());
            exit.into()
        }
    }
}

/// `TICK:ID`, e.g. `50:2`: from tick TICK apply controller ID.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SwapAt {
    /// The first tick the controller applies to.
    pub tick: u64,
    /// The controller id (≥ 1).
    pub id: u32,
}

impl std::str::FromStr for SwapAt {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let (tick, id) = s.split_once(':').ok_or("expected TICK:ID, e.g. 50:2")?;
        let tick = tick.parse::<u64>().map_err(|_| format!("TICK must be a tick number, got `{tick}`"))?;
        let id =
            id.parse::<u32>().ok().filter(|&i| i >= 1).ok_or(format!("the id must be an integer ≥ 1, got `{id}`"))?;
        Ok(Self { tick, id })
    }
}

/// Command-line arguments that do not go together (exit 2); the text says how to fix them.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct UsageError(pub String);

/// The code of the first error in `error`'s chain that has one; [`Exit::Failed`](crate::exit::Exit::Failed) otherwise.
pub fn exit_of(error: &(dyn std::error::Error + 'static)) -> crate::exit::Exit {
    let mut cause = Some(error);
    while let Some(e) = cause {
        if let Some(exit) = own_code(e) {
            return exit;
        }
        cause = e.source();
    }
    crate::exit::Exit::Failed
}

fn own_code(e: &(dyn std::error::Error + 'static)) -> Option<crate::exit::Exit> {
    use crate::config::ConfigError;
    use crate::estimate::EstimateDiverged;
    use crate::exit::Exit;
    use crate::experiment::ExperimentError;
    use crate::model::Diverged;
    use crate::pipeline::PipelineError;
    use crate::pipeline::client::ClientError;
    use crate::record::export::ExportError;
    use crate::record::lock::LockError;
    use crate::replay::ReplayError;
    use crate::sim::SimError;
    if e.is::<ConfigError>() || e.is::<UsageError>() || e.is::<ClockError>() {
        return Some(Exit::Usage);
    }
    if let Some(e) = e.downcast_ref::<LockError>() {
        return Some(e.exit());
    }
    if e.is::<crate::replay::Differs>() {
        return Some(Exit::Differs);
    }
    if e.is::<Diverged>() || e.is::<EstimateDiverged>() {
        return Some(Exit::Died);
    }
    if let Some(e) = e.downcast_ref::<PipelineError>() {
        return Some(e.exit());
    }
    if let Some(e) = e.downcast_ref::<SimError>() {
        return Some(e.exit());
    }
    if let Some(e) = e.downcast_ref::<ExperimentError>() {
        return Some(e.exit());
    }
    if let Some(e) = e.downcast_ref::<crate::experiment::merge::MergeError>() {
        return Some(e.exit());
    }
    if e.is::<crate::experiment::shard::ShardError>() {
        return Some(Exit::Usage);
    }
    if let Some(e) = e.downcast_ref::<ClientError>() {
        return Some(e.exit());
    }
    if let Some(e) = e.downcast_ref::<ReplayError>() {
        return Some(e.exit());
    }
    if let Some(e) = e.downcast_ref::<crate::plan::PlanError>() {
        return Some(e.exit());
    }
    // A domain named wrongly, or in a directory the user may not use (another user's).
    if let Some(crate::monitor::feed::MonitorError::Ipc(
        crate::ipc::IpcError::BadDomain(_) | crate::ipc::IpcError::RuntimeDir { .. },
    )) = e.downcast_ref::<crate::monitor::feed::MonitorError>()
    {
        return Some(Exit::Usage);
    }
    if e.is::<crate::record::budget::BudgetError>() {
        return Some(Exit::Usage);
    }
    if let Some(ExportError::RunLog(_)) = e.downcast_ref::<ExportError>() {
        return Some(Exit::Usage);
    }
    None
}
