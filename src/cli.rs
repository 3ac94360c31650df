//! Command-line arguments shared by `auvctl` and the process binaries (clap derive), so each
//! flag is defined — and documented in `--help` — once.

use crate::config::{ConfigError, LoadedConfig, load};
use crate::control::Scheme;
use crate::ipc::Domain;
use crate::pipeline::Clock;
use clap::{Args, ValueEnum};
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

/// The plant's clock flags.
#[derive(Debug, Clone, Args)]
pub struct ClockArgs {
    /// `lockstep` (deterministic) or `realtime`.
    #[arg(long, value_enum, default_value_t = ClockArg::Lockstep)]
    pub clock: ClockArg,
    /// Realtime: wall time per tick in ms [default: Ts]. Shorter periods are load tests; the
    /// simulation still advances Ts per tick.
    #[arg(long, value_name = "MS")]
    pub period_ms: Option<f64>,
    /// Realtime: τ(k) must arrive this long after x(k) is published [default: half the period].
    #[arg(long, value_name = "MS")]
    pub deadline_ms: Option<f64>,
    /// Lockstep: longest wait for one tick's command.
    #[arg(long, value_name = "MS", default_value_t = 2000.0)]
    pub timeout_ms: f64,
    /// Lockstep: stop after this many consecutive ticks without a command.
    #[arg(long, value_name = "N", default_value_t = 3)]
    pub max_misses: u64,
}

/// A clock flag that makes no sense.
#[derive(Debug, thiserror::Error)]
#[error("--{flag}: {message}")]
pub struct ClockError {
    flag: &'static str,
    message: String,
}

fn positive_ms(flag: &'static str, ms: f64) -> Result<Duration, ClockError> {
    if ms.is_finite() && ms > 0.0 && ms < 3.6e6 {
        Ok(Duration::from_secs_f64(ms / 1e3))
    } else {
        Err(ClockError { flag, message: format!("must be a positive number of milliseconds below one hour, got {ms}") })
    }
}

impl ClockArgs {
    /// The clock for sampling interval `ts` (s).
    pub fn clock(&self, ts: f64) -> Result<Clock, ClockError> {
        match self.clock {
            ClockArg::Lockstep => {
                if self.max_misses == 0 {
                    return Err(ClockError { flag: "max-misses", message: "must be ≥ 1".into() });
                }
                Ok(Clock::Lockstep {
                    timeout: positive_ms("timeout-ms", self.timeout_ms)?,
                    max_misses: self.max_misses,
                })
            }
            ClockArg::Realtime => {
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
                Ok(Clock::Realtime { period, deadline })
            }
        }
    }

    /// The flags that reproduce this clock on a child's command line.
    pub fn to_args(&self) -> Vec<String> {
        let mut args = vec![
            "--clock".to_owned(),
            self.clock.to_possible_value().map(|v| v.get_name().to_owned()).unwrap_or_default(),
        ];
        if let Some(p) = self.period_ms {
            args.extend(["--period-ms".to_owned(), p.to_string()]);
        }
        if let Some(d) = self.deadline_ms {
            args.extend(["--deadline-ms".to_owned(), d.to_string()]);
        }
        args.extend([
            "--timeout-ms".to_owned(),
            self.timeout_ms.to_string(),
            "--max-misses".to_owned(),
            self.max_misses.to_string(),
        ]);
        args
    }
}

/// Flags every pipeline process takes (set by `auvctl run`; given by hand to run a process
/// alone).
#[derive(Debug, Clone, Args)]
pub struct ProcessArgs {
    /// The run's iceoryx2 domain (1–16 of a-z, 0-9, -): all processes of one loop use the same.
    #[arg(long, value_name = "NAME")]
    pub domain: String,
    /// The run directory, where this process writes its files.
    #[arg(long, value_name = "DIR")]
    pub run_dir: PathBuf,
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Poll for samples instead of sleeping on the WaitSet (transport benchmarks only: the
    /// process then burns a core).
    #[arg(long)]
    pub busy_poll: bool,
}

impl ProcessArgs {
    /// The domain.
    pub fn domain(&self) -> Result<Domain, crate::ipc::IpcError> {
        Domain::new(&self.domain)
    }

    /// How the process waits.
    pub fn waiting(&self) -> crate::pipeline::Waiting {
        if self.busy_poll { crate::pipeline::Waiting::Spin } else { crate::pipeline::Waiting::Block }
    }
}

/// Logs to stderr through `tracing`, filtered by `RUST_LOG` (default: warnings).
pub fn init_logging() {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "warn".into()))
        .with_writer(std::io::stderr)
        .init();
}

/// Runs a process main: prints the error chain as one line prefixed by `program` and maps it
/// to the exit code [`crate::pipeline::PipelineError::exit_code`] gives (2 for bad input).
pub fn exit_with(program: &str, result: Result<(), crate::pipeline::PipelineError>) -> std::process::ExitCode {
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(error) => {
            let mut message = error.to_string();
            let mut source = std::error::Error::source(&error);
            while let Some(cause) = source {
                message.push_str(": ");
                message.push_str(&cause.to_string());
                source = cause.source();
            }
            eprintln!("{program}: {message}");
            std::process::ExitCode::from(error.exit_code())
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
