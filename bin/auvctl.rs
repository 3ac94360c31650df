//! `auvctl`: run and inspect auvmpc closed loops.
#![forbid(unsafe_code)]
// Input a user gets wrong and I/O end in a named error, never a panic (clippy.toml lets
// tests unwrap); an `expect` left states an invariant the code itself keeps.
#![deny(clippy::unwrap_used, clippy::expect_used)]

use anyhow::Context;
use auvmpc::cli::{ClockArgs, ConfigArgs, SchemeArg, SwapAt, UsageError, WaitArg, exit_of, init_logging};
use auvmpc::control::Scheme;
use auvmpc::experiment::shard::Shard;
use auvmpc::experiment::{ExperimentOptions, shell_word};
use auvmpc::ipc::Waiting;
use auvmpc::ipc::{ControlRequest, ControlResponse};
use auvmpc::pipeline::PipelineError;
use auvmpc::pipeline::client::{domain_of_run, format_controllers, wait_until_answering};
use auvmpc::pipeline::linking::{DEFAULT_ENDPOINT, Endpoint, JoinRequest, LinkOptions, join};
use auvmpc::pipeline::supervisor::{SupervisorOptions, run as run_pipeline};
use auvmpc::plan::{ControllerKind, RunPlan, RunRequest, default_waiting};
use auvmpc::record::export::{ExportFormat, export_run};
use auvmpc::replay::{ReplayOptions, ReplayOutcome, replay};
use auvmpc::report::experiment::{main_table, write_report};
use auvmpc::report::run::write_run_report;
use auvmpc::sim::{SimOptions, run_to_directory};
use clap::{Args, Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

fn main() -> ExitCode {
    init_logging("warn");
    let cli = Cli::parse();
    let result = auvmpc::signals::install().context("installing the signal handlers").and_then(|()| run(cli));
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            let exit = exit_of(error.as_ref());
            // Not eprintln!, which panics when stderr cannot be written (a file on a full disk).
            let message = auvmpc::exit::error_chain(error.as_ref());
            let _ = std::io::Write::write_all(
                &mut std::io::stderr(),
                format!("auvctl: {message} (exit {})\n", exit.code()).as_bytes(),
            );
            exit.into()
        }
    }
}

/// Sends a control request to the loop named by `target`; a refusal is an error (exit 2).
fn control(target: &Target, request: ControlRequest) -> anyhow::Result<ControlResponse> {
    let domain = target.domain()?;
    Ok(auvmpc::pipeline::client::request(&domain, request, std::time::Duration::from_secs(5))?)
}

impl Target {
    fn domain(&self) -> anyhow::Result<auvmpc::ipc::Domain> {
        Ok(match (&self.run, &self.domain) {
            (Some(dir), _) => domain_of_run(dir)?,
            (None, Some(name)) => auvmpc::ipc::Domain::new(name).map_err(PipelineError::from)?,
            (None, None) => return Err(UsageError("name the loop with --run DIR or --domain NAME".into()).into()),
        })
    }
}

/// `auvctl monitor`: the interactive screen on a terminal, text snapshots otherwise.
fn monitor(args: &MonitorArgs) -> anyhow::Result<()> {
    use auvmpc::monitor::feed::Ended;
    use auvmpc::monitor::terminal::{interactive, plain};
    use std::io::{IsTerminal, Write};
    let domain = args.target.domain()?;
    let size = (args.width, args.height);
    let ended = if args.plain || !std::io::stdout().is_terminal() {
        plain(&domain, std::time::Duration::from_secs_f64(args.interval), size, &mut std::io::stdout().lock())?
    } else {
        let (ended, last) = interactive(&domain, size)?;
        if let Some(text) = last {
            println!("{text}");
        }
        ended
    };
    let how = match ended {
        Ended::Finished => "the loop finished",
        Ended::Gone => "the loop stopped without finishing",
        Ended::Detached | Ended::Interrupted => "detached; the loop goes on",
    };
    // stdout may be a pipe its reader closed (`| head`): that is a way to detach, not an error.
    let _ = writeln!(std::io::stdout(), "{how}");
    Ok(())
}

/// The directory of this executable, where the `auv-*` binaries are installed beside it.
/// `file` if it names a readable file; a usage error (exit 2) naming `flag` if not.
fn readable_file(file: Option<&std::path::Path>, flag: &str) -> anyhow::Result<Option<PathBuf>> {
    match file {
        Some(path) if std::fs::File::open(path).is_err() || !path.is_file() => {
            Err(UsageError(format!("{flag} {}: not a readable file", path.display())).into())
        }
        other => Ok(other.map(PathBuf::from)),
    }
}

fn bin_dir() -> anyhow::Result<PathBuf> {
    std::env::current_exe()
        .context("locating auvctl")?
        .parent()
        .map(PathBuf::from)
        .context("locating the auv-* binaries")
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Sim(args) => {
            let loaded = args.common.config.load()?;
            let options = SimOptions {
                dump_qp: args.dump_qp,
                dump_nmpc: args.dump_nmpc,
                force: args.common.force,
                controller_id: args.id,
            };
            let scheme: Scheme = args.common.scheme.into();
            let summary = run_to_directory(&loaded.config, scheme, args.common.seed, &args.common.out, &options)
                .with_context(|| format!("simulating {scheme} into {}", args.common.out.display()))?;
            println!("{summary}");
            println!("  wrote {}/{{trajectory.csv, timing.csv, config.toml, summary.json}}", args.common.out.display());
            Ok(())
        }
        Command::Run(args) => {
            let loaded = args.common.config.load()?;
            let scheme: Scheme = args.common.scheme.into();
            let clock = args.clock.clock(loaded.config.scenario.ts)?;
            let request = RunRequest {
                scheme,
                noop: args.noop_controller,
                id: args.remote_controller.unwrap_or(args.id),
                seed: args.common.seed,
                out: args.common.out.clone(),
                clock,
                waiting: args.wait.map_or_else(|| default_waiting(&clock), Waiting::from),
                standbys: args.standby.iter().map(|s| (s.scheme.into(), s.id)).collect(),
                swaps: args.swap_at.iter().map(|s| (s.tick, s.id)).collect(),
                wait_for_readers: args.wait_for_readers,
            };
            let plan = RunPlan::new(&loaded.config, &request)?;
            let outside = args.await_controller || args.remote_controller.is_some();
            let plan = if outside { plan.with_outside_active() } else { plan };
            let zenoh_config = readable_file(args.link_config.as_deref(), "--link-config")?;
            let insecure_no_auth = args.link_insecure_no_auth;
            let link = args.link_listen.map(|listen| LinkOptions { listen, zenoh_config, insecure_no_auth });
            let options = SupervisorOptions { bin_dir: bin_dir()?, force: args.common.force, announce: true, link };
            let summary = run_pipeline(&plan, &options)
                .with_context(|| format!("running {scheme} through the pipeline into {}", args.common.out.display()))?;
            println!("{summary}");
            println!(
                "  wrote {}/ (trajectory.csv, timing.csv, run.log, latency/, summary.json, logs/, plan.toml)",
                args.common.out.display()
            );
            Ok(())
        }
        Command::Exp(ExpArgs { merge: Some(ExpCommand::Merge(args)), .. }) => merge(&args),
        Command::Exp(args) => {
            let shard = match args.shard.as_deref() {
                None => None,
                Some("env") => {
                    let shard = Shard::from_env(|name| std::env::var(name).ok())?;
                    eprintln!("auvctl: shard {shard} (from the environment)");
                    Some(shard)
                }
                Some(text) => Some(Shard::parse(text)?),
            };
            let loaded = args.config.load()?;
            let cores = auvmpc::experiment::cores();
            let jobs = usize::try_from(args.jobs).unwrap_or(usize::MAX);
            if jobs > cores {
                eprintln!("auvctl: note: --jobs {} capped at the {cores} cores of this machine", args.jobs);
            }
            let options = ExperimentOptions {
                out: args.out.clone(),
                jobs,
                resume: args.resume.clone(),
                bin_dir: bin_dir()?,
                progress: !args.quiet,
                shard,
                fresh_processes: args.fresh_processes,
            };
            let runs = auvmpc::experiment::run(&loaded.config, &options)?;
            let results = &runs.results;
            let summary =
                write_report(&loaded.config, results).map_err(|e| anyhow::anyhow!("writing the report: {e}"))?;
            let mut text = main_table(&summary);
            text += &format!(
                "{} loops in {:.1} s; report: {}\n",
                results.results.len(),
                results.wall.as_secs_f64(),
                results.dir.join("report.md").display()
            );
            if let Some(manifest) = &runs.shard {
                auvmpc::experiment::shard::mark_report(&results.dir, manifest)?;
                let siblings = results.dir.parent().unwrap_or(&results.dir);
                text += &format!(
                    "shard {}: {} of the experiment's {} loops; when all {} are done: auvctl exp merge {}/shard-*-of-{} --out {}\n",
                    manifest.shard,
                    manifest.loops.len(),
                    manifest.plan.len(),
                    manifest.shard.count,
                    shell_word(&siblings.to_string_lossy()),
                    manifest.shard.count,
                    shell_word(&args.out.to_string_lossy())
                );
            }
            say(&text);
            Ok(())
        }
        Command::Controllers(target) => {
            let answer = control(&target, ControlRequest { op: ControlRequest::LIST, ..ControlRequest::default() })?;
            print!("{}", format_controllers(&answer));
            Ok(())
        }
        Command::StartController(args) => {
            let request = ControlRequest {
                op: ControlRequest::START,
                id: args.id,
                scheme: Scheme::from(args.scheme).code(),
                ..ControlRequest::default()
            };
            println!("{}", control(&args.target, request)?.message());
            if args.wait {
                wait_until_answering(&args.target.domain()?, args.id, std::time::Duration::from_secs(30))?;
                println!("controller {} answers", args.id);
            }
            Ok(())
        }
        Command::Swap(args) => {
            let request = ControlRequest {
                op: ControlRequest::SWAP,
                id: args.to,
                at_tick: args.at_tick.unwrap_or(0),
                ..ControlRequest::default()
            };
            control(&args.target, request).map(|a| println!("{}", a.message()))
        }
        Command::StopController(args) => {
            let request = ControlRequest {
                op: ControlRequest::STOP,
                id: args.id,
                flags: if args.force { ControlRequest::FORCE } else { 0 },
                ..ControlRequest::default()
            };
            control(&args.target, request).map(|a| println!("{}", a.message()))
        }
        Command::Report(args) => {
            auvmpc::record::lock::ensure_finished(&args.dir)?;
            let report =
                write_run_report(&args.dir).map_err(|e| anyhow::anyhow!("reporting on {}: {e}", args.dir.display()))?;
            println!(
                "{} ticks, {} missed, {} switches; report: {}",
                report.ticks,
                report.missed_ticks,
                report.switches.len(),
                args.dir.join("report/report.md").display()
            );
            Ok(())
        }
        Command::Monitor(args) => monitor(&args),
        Command::Replay(args) => {
            auvmpc::record::lock::ensure_finished(&args.dir)?;
            let options = ReplayOptions {
                id: args.id,
                scheme: args.scheme.map(Scheme::from),
                overrides: args.set,
                out: args.out,
            };
            let outcome = replay(&args.dir, &options)?;
            println!("{outcome}");
            match outcome {
                ReplayOutcome::Differs { .. } => Err(auvmpc::replay::Differs.into()),
                _ => Ok(()),
            }
        }
        Command::Export(args) => {
            auvmpc::record::lock::ensure_finished(&args.dir)?;
            let exported = export_run(&args.dir, args.format.into(), args.out.as_deref())?;
            let names: Vec<String> = exported.files.iter().map(|f| f.display().to_string()).collect();
            println!("exported {} ticks: {}", exported.ticks, names.join(", "));
            if exported.truncated_bytes > 0 {
                println!(
                    "  ({} bytes at the end of run.log are a partial record, as a crash leaves; skipped)",
                    exported.truncated_bytes
                );
            }
            Ok(())
        }
        Command::Config(ConfigCommand::Show(args)) => {
            let loaded = args.load()?;
            print!("{}", toml::to_string(&loaded.config).context("serializing the configuration")?);
            Ok(())
        }
        Command::Join(args) => {
            let request = JoinRequest {
                out: args.out.clone().unwrap_or_else(|| PathBuf::from(format!("runs/join-{}", args.id))),
                endpoint: args.endpoint.clone(),
                zenoh_config: readable_file(args.link_config.as_deref(), "--link-config")?,
                key: args.link_key.clone(),
                kind: ControllerKind::Scheme(args.scheme.into()),
                id: args.id,
                force: args.force,
                bin_dir: bin_dir()?,
            };
            let report =
                join(&request).with_context(|| format!("controller {} over the link to {}", args.id, args.endpoint))?;
            println!("controller {} answered up to tick {} and {}", report.id, report.last_tick, report.how);
            println!("  wrote {}/ (plan.toml, latency/, logs/)", request.out.display());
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
    /// Run one closed loop as separate processes over iceoryx2 and write its run directory.
    ///
    /// Starts auv-plant, auv-estimator and auv-controller in a fresh iceoryx2 domain, waits
    /// until they are ready, runs K ticks, stops and reaps them. DIR gets the same
    /// trajectory.csv and timing.csv as `auvctl sim` (with --clock lockstep, byte-identical
    /// for the same seed), run.log (postcard, one record per tick), latency/*.hgrm and
    /// *.hlog (HDR histograms), logs/ (each process's stderr), config.toml, plant.json and
    /// summary.json.
    Run(RunArgs),
    /// Run every closed loop of an experiment and write its report.
    ///
    /// Runs reading × cell × disturbance model × scheme × N × Nu × seed as listed in the
    /// configuration's [experiment] table, each as three processes over iceoryx2 (lockstep;
    /// or in this process with experiment.runner = "in_process", as config/envelope.toml
    /// does), into a new directory OUT/<name>/<UTC timestamp>/ (OUT/<name>/latest points at
    /// the newest), then writes report.md (config/exp1.toml, exp2.toml: the chapter's tables
    /// with our numbers beside; config/exp3.toml: success rates and errors per scenario cell;
    /// config/envelope.toml: where each scheme works per N, Nu, distance, limit and current),
    /// summary.json, figures/*.svg and merged latency histograms there, and prints the main
    /// table. Ctrl-C stops the running loops and keeps the finished ones; --resume DIR reruns
    /// only what is missing. --shard I/N runs one shard of the loops (for a cluster), `auvctl
    /// exp merge` makes the experiment of its shards.
    Exp(ExpArgs),
    /// List the controllers of a running loop: id, scheme, role, pid, last tick, p99 compute.
    Controllers(Target),
    /// Start another controller process on a running loop, as a standby.
    ///
    /// It computes every tick from the latest estimate and the applied input (so a later
    /// swap to it is bumpless); its commands are not applied until `auvctl swap --to ID`.
    StartController(StartArgs),
    /// Make another controller the active one, from the next tick (or --at-tick).
    ///
    /// Refused, with the reason, if the controller is unknown, has exited, or has not yet
    /// produced a valid command.
    Swap(SwapArgs),
    /// Stop a controller process of a running loop.
    ///
    /// Refused for the active controller unless --force, which first fails over to the
    /// first ready standby.
    StopController(StopArgs),
    /// Write the report of a finished `auvctl run`: timeline, switches, latency.
    ///
    /// Reads DIR's trajectory.csv, run.log, plant.json, events.jsonl (and injected.jsonl, if
    /// a scenario wrote one) and latency/*.hlog, and writes DIR/report/report.md (the
    /// timeline of controllers starting, stopping and switching; Δu at each switch; missed
    /// ticks; swap latency, request → first applied command of the new controller; failover
    /// latency, death → first standby command applied; per-controller latency percentiles),
    /// report.json (the same numbers), trajectory.svg (coloured by the applied controller,
    /// switches marked) and latency.svg (per-controller percentile plot).
    Report(ReportArgs),
    /// Watch a running loop live: tick and time, x vs x̂ vs x_ref, the applied τ, the
    /// controllers (role, last tick, p50/p99/max compute latency), misses and switches.
    ///
    /// Read-only: it only subscribes (and can attach, detach or be killed at any time without
    /// touching the loop). On a terminal it draws a screen (q, Esc or Ctrl-C detach);
    /// otherwise, or with --plain, it prints a text snapshot every --interval seconds. It
    /// ends when the loop finishes.
    Monitor(MonitorArgs),
    /// Re-run a recorded controller on the run's recorded estimates and compare its commands.
    ///
    /// Rebuilds each tick's controller input from DIR/run.log (the estimate the plant
    /// received, the applied τ(k−1)) and DIR/config.toml, steps controller --id on the ticks
    /// it answered (timing.csv), and compares every command it had in time bit for bit
    /// (τ, iterations, status). Prints "bit-identical" or the first difference (tick, field,
    /// recorded and replayed values) and exits 3 then. --set changes the configuration first
    /// (to see which tick a change affects). With --scheme, runs that scheme on the same
    /// inputs instead and writes a counterfactual CSV (its τ beside the applied τ).
    Replay(ReplayArgs),
    /// Write the postcard run log (DIR/run.log) as CSV or JSON.
    ///
    /// csv: OUT/ticks.csv (trajectory.csv's columns, then missed, loop_latency_ns,
    /// published_ns, applied_ns), OUT/commands.csv (every command received in time, active
    /// and standbys) and OUT/header.json; json: OUT/run.json. OUT defaults to DIR/export.
    Export(ExportArgs),
    /// Print the resolved configuration as TOML.
    #[command(subcommand)]
    Config(ConfigCommand),
    /// Run a controller on this host for a loop on another, linked over Zenoh.
    ///
    /// Makes an iceoryx2 domain of this host's own, starts auv-link connected to ENDPOINT
    /// (where the loop's `auvctl run --link-listen ENDPOINT` listens) with the loop's key
    /// (--link-key: a copy of the run's link.key), receives the loop's
    /// plan over the link (so the controller runs exactly the loop's configuration), and
    /// starts auv-controller --id ID --scheme SCHEME in it. The loop takes it in as it takes a
    /// local controller (`auvctl controllers` shows it as link:<this host>): a standby, or the
    /// active one with `--remote-controller ID`; it can be swapped to and from, and the loop
    /// fails over from it when it, the link or this host goes silent for 3 s (the plant
    /// already at the first tick it misses). OUT gets plan.toml, latency/controller-<id>.*
    /// (its HDR histograms) and logs/. Ends with the loop (exit 0 on its STOP), when the link
    /// is lost (exit 4), or on Ctrl-C (130). Needs the `link` cargo feature.
    Join(JoinArgs),
}

#[derive(Debug, Args)]
struct JoinArgs {
    /// The loop's link, e.g. tcp/192.168.1.10:7447 (what its --link-listen printed).
    #[arg(value_name = "ENDPOINT", value_parser = Endpoint::parse)]
    endpoint: Endpoint,
    /// The controller's scheme.
    #[arg(long, value_enum)]
    scheme: SchemeArg,
    /// Its id in the loop (≥ 1; the loop refuses an id that runs already).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    id: u32,
    /// Where its plan, latency files and logs go [default: runs/join-<ID>].
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Overwrite the files of an earlier join in OUT.
    #[arg(long)]
    force: bool,
    /// A Zenoh configuration file (JSON5) for this side's link: TLS (README, "Controllers on
    /// another host").
    #[arg(long, value_name = "FILE")]
    link_config: Option<PathBuf>,
    /// The loop's key: a copy of the `link.key` its `auvctl run --link-listen` wrote in its run
    /// directory (mode 0600, this user's; a file others may read is refused). This side's link
    /// proves it to the loop's, which admits no peer without it.
    #[arg(long, value_name = "FILE", required_unless_present = "link_insecure_no_auth")]
    link_key: Option<PathBuf>,
    /// Join a loop that listens with --link-insecure-no-auth: no key.
    #[arg(long, conflicts_with = "link_key")]
    link_insecure_no_auth: bool,
}

#[derive(Debug, Args)]
struct ReportArgs {
    /// The run directory.
    #[arg(value_name = "DIR")]
    dir: PathBuf,
}

#[derive(Debug, Args)]
struct MonitorArgs {
    #[command(flatten)]
    target: Target,
    /// Print text snapshots instead of the interactive screen (the default when stdout is
    /// not a terminal).
    #[arg(long)]
    plain: bool,
    /// Seconds between --plain snapshots.
    #[arg(long, default_value_t = 1.0, value_parser = positive_seconds)]
    interval: f64,
    /// Width of a text snapshot (characters).
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u16).range(60..=500))]
    width: u16,
    /// Height of a text snapshot (lines).
    #[arg(long, default_value_t = 24, value_parser = clap::value_parser!(u16).range(16..=200))]
    height: u16,
}

fn positive_seconds(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v >= 0.01 => Ok(v),
        _ => Err(format!("`{s}` is not a number of seconds ≥ 0.01")),
    }
}

#[derive(Debug, Args)]
struct ReplayArgs {
    /// The run directory (of `auvctl run`).
    #[arg(value_name = "RUN_DIR")]
    dir: PathBuf,
    /// The recorded controller to replay.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
    id: u32,
    /// Run this scheme on the recorded inputs instead and write the counterfactual CSV.
    #[arg(long, value_enum)]
    scheme: Option<SchemeArg>,
    /// Override a key of the run's configuration: KEY=VALUE (repeatable).
    #[arg(long, value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Where the counterfactual CSV goes [default: RUN_DIR/replay-SCHEME.csv].
    #[arg(long, value_name = "FILE", requires = "scheme")]
    out: Option<PathBuf>,
}

#[derive(Debug, Args)]
struct ExportArgs {
    /// The run directory (of `auvctl run`).
    #[arg(value_name = "RUN_DIR")]
    dir: PathBuf,
    /// Output format.
    #[arg(long, value_enum)]
    format: FormatArg,
    /// Output directory [default: RUN_DIR/export].
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum FormatArg {
    Csv,
    Json,
}

impl From<FormatArg> for ExportFormat {
    fn from(f: FormatArg) -> Self {
        match f {
            FormatArg::Csv => ExportFormat::Csv,
            FormatArg::Json => ExportFormat::Json,
        }
    }
}

#[derive(Debug, Subcommand)]
enum ConfigCommand {
    /// Load, override and validate a configuration, then print every key with its value.
    Show(ConfigArgs),
}

/// What `sim` and `run` share: one closed loop into a run directory.
#[derive(Debug, Args)]
struct LoopArgs {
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
    /// Overwrite the files of a non-empty output directory.
    #[arg(long)]
    force: bool,
}

#[derive(Debug, Args)]
struct SimArgs {
    #[command(flatten)]
    common: LoopArgs,
    /// Also write MPC-RNN's QP of every tick (W, c, E, l, h, solution, iterations, status)
    /// as JSON lines to FILE (rnn only).
    #[arg(long, value_name = "FILE.jsonl")]
    dump_qp: Option<PathBuf>,
    /// Also write NMPC's problem of every tick (Ts, horizons, weights, model, x̂, references,
    /// u(k−1), limits, warm start, solution, merit Φ, status) as JSON lines to FILE (nmpc only;
    /// scripts/nmpc_reference.py re-solves them with IPOPT).
    #[arg(long, value_name = "FILE.jsonl")]
    dump_nmpc: Option<PathBuf>,
    /// Controller id recorded in the trajectory's `controller` column.
    #[arg(long, default_value_t = 1)]
    id: u32,
}

#[derive(Debug, Args)]
struct RunArgs {
    #[command(flatten)]
    common: LoopArgs,
    #[command(flatten)]
    clock: ClockArgs,
    /// Controller id.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
    id: u32,
    /// Use the no-op controller (answers u(k−1) at once) to measure the transport alone.
    #[arg(long)]
    noop_controller: bool,
    /// How every process of the loop waits for its inputs: `block` sleeps on the WaitSet (a
    /// ~40 µs wake-up per hop on a VM), `spin` polls without sleeping (benchmarks only: a core
    /// per process), `adaptive` sleeps until shortly before each input is due, spins for at
    /// most a few hundred µs around it, then blocks [default: adaptive with the lockstep clock,
    /// block with realtime]. See the README's "The pipeline".
    #[arg(long, value_enum)]
    wait: Option<WaitArg>,
    /// Also start a standby controller with the loop: SCHEME:ID (repeatable).
    #[arg(long, value_name = "SCHEME:ID")]
    standby: Vec<StandbySpec>,
    /// Plan a swap: from tick TICK apply controller ID (repeatable, in tick order).
    #[arg(long, value_name = "TICK:ID")]
    swap_at: Vec<SwapAt>,
    /// Hold tick 0 until N outside readers (e.g. scripts/watch_state.py --run DIR) are
    /// subscribed to auv/plant/state and auv/estimate, so they see every tick (waits ≤ 60 s).
    /// At most 3: the topics' QoS allows 16 subscribers, and the loop keeps room for its own
    /// (the plant and up to 12 controllers on auv/estimate).
    #[arg(long, value_name = "N", default_value_t = 0)]
    wait_for_readers: usize,
    /// Do not start the active controller (--id, --scheme): wait up to 60 s, before tick 0,
    /// for a controller with that id and scheme started outside auvctl to join (e.g.
    /// `scripts/py_controller.py --run DIR --id ID`), and apply its commands from tick 0.
    #[arg(long, conflicts_with = "noop_controller")]
    await_controller: bool,
    /// Make the loop reachable over Zenoh at ENDPOINT, for controllers on other hosts
    /// (`auvctl join ENDPOINT --link-key FILE` there) [default ENDPOINT: tcp/127.0.0.1:7447,
    /// this host only].
    ///
    /// The run writes a key, OUT/link.key (256 random bits, mode 0600); the link admits only
    /// peers that prove it, and lets them publish only a controller's topics (its commands and
    /// status), never the supervisor's, the plant's or the estimator's; a refused peer is logged
    /// with its address in OUT/logs/auv-link.log. The link does not encrypt: across a network,
    /// listen on the one interface needed and give --link-config with TLS. Needs the `link`
    /// cargo feature (cargo build --release --features link).
    #[arg(long, value_name = "ENDPOINT", num_args = 0..=1, default_missing_value = DEFAULT_ENDPOINT, value_parser = Endpoint::parse)]
    link_listen: Option<Endpoint>,
    /// A Zenoh configuration file (JSON5) for the loop's link: TLS (README, "Controllers on
    /// another host"). The link's key and access control replace the file's
    /// `transport.auth.usrpwd` and `access_control`, unless --link-insecure-no-auth.
    #[arg(long, value_name = "FILE", requires = "link_listen")]
    link_config: Option<PathBuf>,
    /// INSECURE: no key and no access control of ours — the link admits every peer that
    /// reaches ENDPOINT (any user of this host, on loopback too), which then reads the
    /// estimates and the plan and can send commands, supervisor orders and a STOP. Only with a
    /// --link-config that authenticates peers itself (TLS client certificates and its own
    /// access_control), or on a machine that is yours alone.
    #[arg(long, requires = "link_listen")]
    link_insecure_no_auth: bool,
    /// Start no local controller for the active role: wait up to 60 s, before tick 0, for
    /// controller ID (running --scheme) to join over the link (`auvctl join ENDPOINT --link-key
    /// OUT/link.key --id ID --scheme SCHEME` on its host), and apply its commands from tick 0.
    #[arg(long, value_name = "ID", requires = "link_listen", conflicts_with_all = ["await_controller", "noop_controller", "id"], value_parser = clap::value_parser!(u32).range(1..))]
    remote_controller: Option<u32>,
}

#[derive(Debug, Args)]
#[command(args_conflicts_with_subcommands = true)]
struct ExpArgs {
    #[command(subcommand)]
    merge: Option<ExpCommand>,
    #[command(flatten)]
    config: ConfigArgs,
    /// Root of the experiment directories (a resumed experiment stays where it is, so the
    /// interrupted command with `--resume DIR` added works as it is).
    #[arg(long, value_name = "DIR", default_value = "runs")]
    out: PathBuf,
    /// Closed loops run at once (each is three processes); capped at the number of cores.
    /// One keeps the latency measurements free of the others' load.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    jobs: u64,
    /// Finish an interrupted experiment directory (rerunning only runs without a summary).
    #[arg(long, value_name = "DIR")]
    resume: Option<PathBuf>,
    /// Run only shard I of N (1-based) of the experiment's loops, into
    /// OUT/<name>/shard-<I>-of-<N>/; the same command again continues it.
    ///
    /// The cut is deterministic (the same on every machine for the same configuration and
    /// version) and balances the loops' estimated work (NMPC and longer loops weigh more).
    /// `env` reads a batch system's task: Slurm's SLURM_ARRAY_TASK_ID as I (submit with
    /// --array=1-N) with N from AUVMPC_SHARD_COUNT or SLURM_ARRAY_TASK_COUNT, or Kubernetes'
    /// 0-based JOB_COMPLETION_INDEX as I − 1 with N from AUVMPC_SHARD_COUNT. Merge the shards
    /// with `auvctl exp merge`.
    #[arg(long, value_name = "I/N|env", conflicts_with = "resume")]
    shard: Option<String>,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
    /// Start new plant, estimator and controller processes for every loop, as `auvctl run`
    /// does. By default each job keeps its three processes from loop to loop (they serve one
    /// loop after another in the job's own iceoryx2 domain), which makes a loop of experiment 1
    /// ~3× cheaper here (12 against 41 ms); the loops' results are the same either way.
    #[arg(long)]
    fresh_processes: bool,
}

#[derive(Debug, Subcommand)]
enum ExpCommand {
    /// Merge the shard directories of one experiment into its experiment directory.
    ///
    /// Checks that the shards come from the same experiment (the same resolved configuration
    /// and auvmpc version) and hold every loop exactly once, finished — otherwise it says what
    /// differs, is missing or is duplicated, writes nothing and exits 2 — then writes
    /// OUT/<name>/<UTC timestamp>/ (OUT/<name>/latest points at it) as `auvctl exp` does: the
    /// configuration, every run directory under runs/ (hard links, or copies across file
    /// systems), report.md, summary.json, figures/ and the merged latency histograms, each
    /// run's host on its `#run` line.
    Merge(MergeArgs),
}

#[derive(Debug, Args)]
struct MergeArgs {
    /// The shard directories (OUT/<name>/shard-<I>-of-<N>/ of `auvctl exp --shard`).
    #[arg(value_name = "SHARD_DIR", required = true)]
    shards: Vec<PathBuf>,
    /// Root of the experiment directories.
    #[arg(long, value_name = "DIR", default_value = "runs")]
    out: PathBuf,
}

/// `auvctl exp merge`: the experiment of its shards, and its report.
fn merge(args: &MergeArgs) -> anyhow::Result<()> {
    let (config, runs) = auvmpc::experiment::merge::merge(&args.shards, &args.out)?;
    let results = &runs.results;
    let summary = write_report(&config, results).map_err(|e| anyhow::anyhow!("writing the report: {e}"))?;
    say(&format!(
        "{}{} loops from {} shards; report: {}\n",
        main_table(&summary),
        results.results.len(),
        results.shards.len(),
        results.dir.join("report.md").display()
    ));
    Ok(())
}

/// Prints `text` on stdout. A reader that closed it (`| head -1`) is no failure: the work is
/// done and written by then.
fn say(text: &str) {
    use std::io::Write;
    let _ = std::io::stdout().lock().write_all(text.as_bytes());
}

/// Which running loop.
#[derive(Debug, Args)]
struct Target {
    /// The loop's run directory (as given to `auvctl run --out`).
    #[arg(long, value_name = "DIR", conflicts_with = "domain")]
    run: Option<PathBuf>,
    /// The loop's iceoryx2 domain name.
    #[arg(long, value_name = "NAME")]
    domain: Option<String>,
}

#[derive(Debug, Args)]
struct StartArgs {
    #[command(flatten)]
    target: Target,
    /// Controller scheme.
    #[arg(long, value_enum)]
    scheme: SchemeArg,
    /// Its id (≥ 1), unique on the loop.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    id: u32,
    /// Return only once it has answered as a standby (at most 30 s), so that a swap to it
    /// or a failover onto it can follow at once.
    #[arg(long)]
    wait: bool,
}

#[derive(Debug, Args)]
struct SwapArgs {
    #[command(flatten)]
    target: Target,
    /// The controller to make active.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    to: u32,
    /// The first tick to apply it (default: the next tick).
    #[arg(long, value_name = "K")]
    at_tick: Option<u64>,
}

#[derive(Debug, Args)]
struct StopArgs {
    #[command(flatten)]
    target: Target,
    /// The controller to stop.
    #[arg(value_parser = clap::value_parser!(u32).range(1..))]
    id: u32,
    /// Also stop the active controller, after failing over to a standby.
    #[arg(long)]
    force: bool,
}

/// `SCHEME:ID`, e.g. `rnn:2`.
#[derive(Debug, Clone)]
struct StandbySpec {
    scheme: SchemeArg,
    id: u32,
}

impl std::str::FromStr for StandbySpec {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        use clap::ValueEnum;
        let (scheme, id) = s.split_once(':').ok_or("expected SCHEME:ID, e.g. rnn:2")?;
        let scheme = SchemeArg::from_str(scheme, true)
            .map_err(|_| format!("unknown scheme `{scheme}` (lmpc, nmpc, rnn, qp)"))?;
        let id = id.parse::<u32>().ok().filter(|&i| i >= 1).ok_or("the id must be an integer ≥ 1")?;
        Ok(Self { scheme, id })
    }
}
