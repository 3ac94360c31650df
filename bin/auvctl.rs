//! `auvctl`: run and inspect auvmpc closed loops.

use anyhow::Context;
use auvmpc::config::{ConfigError, load};
use auvmpc::control::Scheme;
use auvmpc::sim::{SimError, SimOptions, run_to_directory};
use clap::{Args, Parser, Subcommand, ValueEnum};
use std::path::PathBuf;
use std::process::ExitCode;

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "warn".into()))
        .with_writer(std::io::stderr)
        .init();
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("auvctl: {error:#}");
            ExitCode::from(exit_code(&error))
        }
    }
}

/// 2 for input the user can fix (configuration, arguments, output directory), 1 otherwise.
fn exit_code(error: &anyhow::Error) -> u8 {
    let bad_input = error.chain().any(|cause| {
        cause.downcast_ref::<ConfigError>().is_some()
            || matches!(cause.downcast_ref::<SimError>(), Some(SimError::NoQp(_) | SimError::NotEmpty(_)))
    });
    if bad_input { 2 } else { 1 }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Sim(args) => {
            let loaded = load(args.config.config.as_deref(), &args.config.set)?;
            let options = SimOptions { dump_qp: args.dump_qp, force: args.force, controller_id: args.id };
            let summary = run_to_directory(&loaded.config, args.scheme.into(), args.seed, &args.out, &options)
                .with_context(|| format!("simulating {} into {}", args.scheme.name(), args.out.display()))?;
            println!("{summary}");
            println!("  wrote {}/{{trajectory.csv, timing.csv, config.toml, summary.json}}", args.out.display());
            Ok(())
        }
        Command::Config(ConfigCommand::Show(args)) => {
            let loaded = load(args.config.as_deref(), &args.set)?;
            print!("{}", toml::to_string(&loaded.config).context("serializing the configuration")?);
            Ok(())
        }
    }
}

/// Run and inspect auvmpc closed loops: linear MPC (KF), Levenberg–Marquardt NMPC (EKF) and
/// MPC-RNN (EKF) on a 3-DOF underwater vehicle.
///
/// Configuration: every command takes `--config FILE` (TOML; the built-in default is the
/// chapter's experiment 1, as in config/exp1.toml) and `--set key.path=value` overrides.
/// Errors in either name the file, line and key and exit with code 2.
#[derive(Debug, Parser)]
#[command(name = "auvctl", version, about, long_about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run one closed loop in this process (no IPC) and write its run directory.
    ///
    /// Writes DIR/trajectory.csv (one row per tick, no clock readings: the same seed gives
    /// the same bytes), DIR/timing.csv (compute and solver ns per tick), DIR/config.toml
    /// (the resolved configuration) and DIR/summary.json, and prints a summary.
    Sim(SimArgs),
    /// Print the resolved configuration as TOML.
    #[command(subcommand)]
    Config(ConfigCommand),
}

#[derive(Debug, Subcommand)]
enum ConfigCommand {
    /// Load, override and validate a configuration, then print every key with its value.
    Show(ConfigArgs),
}

#[derive(Debug, Args)]
struct ConfigArgs {
    /// TOML configuration file [default: the built-in experiment-1 scenario].
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Override a key, e.g. `--set mpc.horizon=11` or `--set estimator.filter=truth`;
    /// repeatable, applied in order after the file.
    #[arg(long, value_name = "KEY=VALUE")]
    set: Vec<String>,
}

#[derive(Debug, Args)]
struct SimArgs {
    /// Controller scheme.
    #[arg(long, value_enum)]
    scheme: SchemeArg,
    /// Run seed: the disturbance and sensor-noise streams derive from it.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output directory (created; must be empty unless --force).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    #[command(flatten)]
    config: ConfigArgs,
    /// Also write MPC-RNN's QP of every tick (W, c, E, l, h, solution, iterations, status)
    /// as JSON lines to FILE (rnn only).
    #[arg(long, value_name = "FILE.jsonl")]
    dump_qp: Option<PathBuf>,
    /// Controller id recorded in the trajectory's `controller` column.
    #[arg(long, default_value_t = 1)]
    id: u32,
    /// Overwrite the files of a non-empty output directory.
    #[arg(long)]
    force: bool,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum SchemeArg {
    /// Linear MPC, closed form, with a KF.
    Lmpc,
    /// Nonlinear MPC by Levenberg–Marquardt, with an EKF.
    Nmpc,
    /// MPC-RNN: QP solved by a recurrent (simplified dual) network, with an EKF.
    Rnn,
}

impl SchemeArg {
    fn name(self) -> &'static str {
        Scheme::from(self).name()
    }
}

impl From<SchemeArg> for Scheme {
    fn from(s: SchemeArg) -> Self {
        match s {
            SchemeArg::Lmpc => Scheme::Lmpc,
            SchemeArg::Nmpc => Scheme::Nmpc,
            SchemeArg::Rnn => Scheme::Rnn,
        }
    }
}
