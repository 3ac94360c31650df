//! `auvctl run`: starts the three processes of one loop in a fresh domain, waits until they
//! are ready, runs K ticks, stops and reaps them, and summarizes the run directory.

use super::{PipelineError, Woke, attach, io_error, new_waitset, wait};
use crate::cli::ClockArgs;
use crate::config::Config;
use crate::control::Scheme;
use crate::ipc::{Domain, LAYOUT_VERSION, NodeStatus, Services, Supervisor};
use crate::metrics::{LatencySummary, run_metrics};
use crate::pipeline::plant::PlantReport;
use crate::record::latency::{read_interval_log, summarize};
use crate::record::read_trajectory;
use crate::report::summary::{ControllerLatency, PipelineSummary, RunSummary};
use crate::sim::filter_name;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use std::fs;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// What `auvctl run` was asked for.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// The controller scheme.
    pub scheme: Scheme,
    /// The run seed.
    pub seed: u64,
    /// The run directory (created; must be empty unless `force`).
    pub out: PathBuf,
    /// Overwrite a non-empty run directory.
    pub force: bool,
    /// The plant's clock flags.
    pub clock: ClockArgs,
    /// Run the no-op controller (answers u(k−1) at once) to measure the transport alone.
    pub noop_controller: bool,
    /// Where the `auv-*` binaries are.
    pub bin_dir: PathBuf,
    /// The controller's id.
    pub controller_id: u32,
    /// Make every process poll instead of sleeping (transport benchmarks).
    pub busy_poll: bool,
}

/// A child process that is killed and reaped if it is still running when dropped, so that
/// no process outlives the supervisor's run.
struct ChildProcess {
    name: &'static str,
    child: Child,
    log: PathBuf,
    exit: Option<ExitStatus>,
}

impl ChildProcess {
    fn spawn(name: &'static str, bin_dir: &Path, args: &[String], logs: &Path) -> Result<Self, PipelineError> {
        let program = bin_dir.join(name);
        let log = logs.join(format!("{name}.log"));
        let file = fs::File::create(&log).map_err(io_error(log.clone()))?;
        let err = file.try_clone().map_err(io_error(log.clone()))?;
        let child = Command::new(&program)
            .args(args)
            .stdin(Stdio::null())
            .stdout(file)
            .stderr(err)
            .spawn()
            .map_err(|e| PipelineError::Process(format!("cannot start {}: {e}", program.display())))?;
        Ok(Self { name, child, log, exit: None })
    }

    fn pid(&self) -> Pid {
        Pid::from_raw(i32::try_from(self.child.id()).unwrap_or(i32::MAX))
    }

    /// The exit status if the process has exited (reaping it).
    fn poll(&mut self) -> Option<ExitStatus> {
        if self.exit.is_none() {
            self.exit = self.child.try_wait().ok().flatten();
        }
        self.exit
    }

    /// Waits up to `grace` for the process to exit, then sends SIGTERM, then SIGKILL.
    fn finish(&mut self, grace: Duration) -> ExitStatus {
        for signal in [None, Some(Signal::SIGTERM), Some(Signal::SIGKILL)] {
            if let Some(signal) = signal {
                let _ = kill(self.pid(), signal);
            }
            let until = Instant::now() + grace;
            while Instant::now() < until {
                if let Some(status) = self.poll() {
                    return status;
                }
                std::thread::sleep(Duration::from_millis(1));
            }
        }
        self.child.wait().unwrap_or_else(|_| std::process::ExitStatus::default())
    }

    fn log_tail(&self) -> String {
        let text = fs::read_to_string(&self.log).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        lines[lines.len().saturating_sub(5)..].join(" | ")
    }
}

impl Drop for ChildProcess {
    fn drop(&mut self) {
        if self.poll().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

fn prepare_directory(out: &Path, force: bool) -> Result<(), PipelineError> {
    if out.exists() && !force && fs::read_dir(out).map_err(io_error(out))?.next().is_some() {
        return Err(PipelineError::NotEmpty(out.to_path_buf()));
    }
    for dir in [out.to_path_buf(), out.join("latency"), out.join("logs"), out.join("config")] {
        fs::create_dir_all(&dir).map_err(io_error(dir))?;
    }
    Ok(())
}

/// A domain directory younger than this is never cleaned: its first node may be starting.
pub const STALE_AFTER: Duration = Duration::from_secs(2);

/// Removes the files of earlier runs' domains whose processes are all gone (a run killed
/// before it could clean up). A domain with a live node, or younger than [`STALE_AFTER`], is
/// left alone: deleting a live run's files would corrupt it.
pub fn clean_stale_domains() {
    let Ok(entries) = fs::read_dir("/tmp/auvmpc") else { return };
    for entry in entries.flatten() {
        let young = entry
            .metadata()
            .and_then(|m| m.modified())
            .map(|t| t.elapsed().unwrap_or_default() < STALE_AFTER)
            .unwrap_or(true);
        let Ok(domain) = Domain::new(&entry.file_name().to_string_lossy()) else { continue };
        if young || domain_has_live_nodes(&domain) {
            continue;
        }
        if domain.remove_files().is_ok() {
            tracing::info!(domain = domain.name(), "removed the files of a dead run");
        }
    }
}

fn domain_has_live_nodes(domain: &Domain) -> bool {
    use iceoryx2::prelude::{CallbackProgression, NodeState, ipc};
    let Ok(config) = domain.iceoryx_config() else { return true };
    let mut alive = false;
    let listed = iceoryx2::node::Node::<ipc::Service>::list(&config, |state| {
        if let NodeState::Alive(_) | NodeState::Inaccessible(_) | NodeState::Undefined(_) = state {
            alive = true;
        }
        CallbackProgression::Continue
    });
    alive || listed.is_err()
}

fn common_args(domain: &Domain, out: &Path) -> Vec<String> {
    vec![
        "--domain".into(),
        domain.name().into(),
        "--run-dir".into(),
        out.display().to_string(),
        "--config".into(),
        out.join("config.toml").display().to_string(),
    ]
}

/// Runs one closed loop as three processes; returns its summary (also in `summary.json`).
pub fn run(config: &Config, options: &RunOptions) -> Result<RunSummary, PipelineError> {
    let clock = options.clock.clock(config.scenario.ts)?;
    let out = &options.out;
    prepare_directory(out, options.force)?;
    let config_path = out.join("config.toml");
    fs::write(&config_path, toml::to_string(config).expect("the configuration serializes"))
        .map_err(io_error(config_path))?;
    clean_stale_domains();
    let domain = Domain::unique();
    let iox_path = out.join("config/iceoryx2.toml");
    fs::write(&iox_path, domain.iceoryx_toml()).map_err(io_error(iox_path))?;

    let services = Services::open(&domain, "auvctl")?;
    let status_in = services.status.inbox()?;
    let orders = services.supervisor.outbox()?;
    let waitset = new_waitset()?;
    let _status_guard = attach(&waitset, status_in.listener())?;
    let id = options.controller_id;
    let mut supervisor = Supervisor {
        layout_version: LAYOUT_VERSION,
        mode: Supervisor::WAIT,
        active_id: id,
        generation: 1,
        ticks: config.scenario.ticks,
        effective_tick: 0,
    };
    orders.send(supervisor)?;

    let spawned = Instant::now();
    let mut common = common_args(&domain, out);
    if options.busy_poll {
        common.push("--busy-poll".into());
    }
    let logs = out.join("logs");
    let seed = ["--seed".to_owned(), options.seed.to_string()];
    let filter = filter_name(config.filter_choice(options.scheme));
    let mut plant = ChildProcess::spawn(
        "auv-plant",
        &options.bin_dir,
        &[&common[..], &seed, &options.clock.to_args()].concat(),
        &logs,
    )?;
    let mut estimator = ChildProcess::spawn(
        "auv-estimator",
        &options.bin_dir,
        &[&common[..], &seed, &["--filter".to_owned(), filter.to_owned()]].concat(),
        &logs,
    )?;
    let mut controller_args =
        [&common[..], &["--scheme".to_owned(), options.scheme.name().to_owned(), "--id".to_owned(), id.to_string()]]
            .concat();
    if options.noop_controller {
        controller_args.push("--noop".into());
    }
    let mut controller = ChildProcess::spawn("auv-controller", &options.bin_dir, &controller_args, &logs)?;

    // Ready: every process has its ports open.
    let mut ready = [false; 3];
    let ready_by = Instant::now() + Duration::from_secs(30);
    while ready.iter().any(|r| !r) {
        for child in [&mut plant, &mut estimator, &mut controller] {
            if let Some(status) = child.poll() {
                return Err(PipelineError::Process(format!(
                    "{} exited before it was ready ({status}): {}",
                    child.name,
                    child.log_tail()
                )));
            }
        }
        if Instant::now() > ready_by {
            return Err(PipelineError::Process("the processes did not report ready within 30 s".into()));
        }
        if wait(&waitset, Duration::from_millis(100))? == Woke::Terminate {
            return Err(PipelineError::Interrupted { ticks: 0, dir: out.clone() });
        }
        status_in.drain(|_, s: NodeStatus| {
            if s.layout_version == LAYOUT_VERSION && s.phase >= NodeStatus::READY {
                match (s.role, s.id) {
                    (NodeStatus::PLANT, _) => ready[0] = true,
                    (NodeStatus::ESTIMATOR, _) => ready[1] = true,
                    (NodeStatus::CONTROLLER, i) if i == id => ready[2] = true,
                    _ => {}
                }
            }
        })?;
    }

    let started = Instant::now();
    let startup = started - spawned;
    supervisor.mode = Supervisor::RUN;
    supervisor.generation += 1;
    orders.send(supervisor)?;
    let mut interrupted = false;
    // The plant's last status (finished or failed) arrives as an event just before it exits;
    // the exit itself is polled as a fallback for a plant that dies without one.
    let mut plant_done = false;
    while !plant_done && plant.poll().is_none() {
        if wait(&waitset, Duration::from_millis(100))? == Woke::Terminate {
            interrupted = true;
            break;
        }
        status_in.drain(|_, s: NodeStatus| {
            plant_done |= s.layout_version == LAYOUT_VERSION
                && s.role == NodeStatus::PLANT
                && matches!(s.phase, NodeStatus::FINISHED | NodeStatus::FAILED);
        })?;
    }
    supervisor.mode = Supervisor::STOP;
    supervisor.generation += 1;
    orders.send(supervisor)?;
    let plant_exit = plant.finish(Duration::from_secs(2));
    estimator.finish(Duration::from_secs(2));
    controller.finish(Duration::from_secs(2));
    let wall = started.elapsed();
    // The supervisor's own ports go before the domain's files.
    drop(_status_guard);
    drop(waitset);
    drop(status_in);
    drop(orders);
    drop(services);
    if let Err(e) = domain.remove_files() {
        tracing::warn!("could not remove the files of domain {}: {e}", domain.name());
    }

    let report = read_plant_report(out);
    if interrupted {
        return Err(PipelineError::Interrupted { ticks: report.map_or(0, |r| r.ticks), dir: out.clone() });
    }
    match plant_exit.code() {
        Some(0) => {}
        Some(3) => {
            return Err(PipelineError::Process(format!("auv-plant stopped: {}", plant.log_tail())));
        }
        _ => return Err(PipelineError::Process(format!("auv-plant failed ({plant_exit}): {}", plant.log_tail()))),
    }
    let report = report.ok_or_else(|| PipelineError::Process("auv-plant wrote no plant.json".into()))?;
    if report.interrupted {
        return Err(PipelineError::Process(format!(
            "auv-plant was stopped by a signal after {} of {} ticks; {} keeps every completed tick",
            report.ticks,
            config.scenario.ticks,
            out.display()
        )));
    }
    let summary = summarize_run(config, options, &clock, &report, startup, wall)?;
    let path = out.join("summary.json");
    let json = serde_json::to_string_pretty(&summary).expect("the summary serializes");
    fs::write(&path, json + "\n").map_err(io_error(path))?;
    Ok(summary)
}

fn read_plant_report(out: &Path) -> Option<PlantReport> {
    serde_json::from_str(&fs::read_to_string(out.join("plant.json")).ok()?).ok()
}

fn hdr_summary(path: &Path) -> LatencySummary {
    fs::read(path).ok().and_then(|bytes| read_interval_log(&bytes).ok()).map(|(h, _)| summarize(&h)).unwrap_or_default()
}

/// Builds the run's summary from its files: metrics from `trajectory.csv`, exact compute
/// times from `timing.csv`, latency percentiles from the `.hlog` files.
fn summarize_run(
    config: &Config,
    options: &RunOptions,
    clock: &super::Clock,
    report: &PlantReport,
    startup: Duration,
    wall: Duration,
) -> Result<RunSummary, PipelineError> {
    let out = &options.out;
    let trajectory_path = out.join("trajectory.csv");
    let file = fs::File::open(&trajectory_path).map_err(io_error(trajectory_path.clone()))?;
    let rows = read_trajectory(BufReader::new(file))
        .map_err(|e| PipelineError::Process(format!("{}: {e}", trajectory_path.display())))?;
    let timing_path = out.join("timing.csv");
    let timing = fs::File::open(&timing_path).map_err(io_error(timing_path.clone()))?;
    let (mut compute, mut solve) = (Vec::new(), Vec::new());
    for line in BufReader::new(timing).lines().skip(1) {
        let line = line.map_err(io_error(timing_path.clone()))?;
        let fields: Vec<u64> = line.split(',').filter_map(|f| f.parse().ok()).collect();
        if let [_, controller, compute_ns, solve_ns] = fields[..]
            && controller == u64::from(options.controller_id)
        {
            compute.push(compute_ns);
            solve.push(solve_ns);
        }
    }
    let reference = config.reference();
    let final_error = crate::model::state_difference(&crate::model::StateVector::from(report.final_state), &reference);
    let latency = out.join("latency");
    let id = options.controller_id;
    let neurons = match config.controller(options.scheme) {
        crate::control::AnyController::Rnn(rnn) => Some(rnn.neurons()),
        _ => None,
    };
    Ok(RunSummary {
        scheme: options.scheme.name().to_owned(),
        filter: filter_name(config.filter_choice(options.scheme)).to_owned(),
        seed: options.seed,
        ticks: report.ticks,
        ts: config.scenario.ts,
        horizon: config.mpc.horizon,
        control_horizon: config.mpc.control_horizon,
        neurons,
        final_error: [final_error[0].abs(), final_error[1].abs(), final_error[2].abs()],
        metrics: run_metrics(&rows, &reference, config.scenario.ts),
        compute_us: LatencySummary::from_nanoseconds(&compute),
        solve_us: LatencySummary::from_nanoseconds(&solve),
        pipeline: Some(PipelineSummary {
            clock: clock.name().to_owned(),
            period_ms: match clock {
                super::Clock::Realtime { period, .. } => Some(period.as_secs_f64() * 1e3),
                super::Clock::Lockstep { .. } => None,
            },
            startup_s: startup.as_secs_f64(),
            wall_time_s: wall.as_secs_f64(),
            missed_ticks: report.misses,
            rejected_commands: report.rejected,
            late_commands: report.late,
            loop_latency_us: hdr_summary(&latency.join("plant.loop.hlog")),
            estimator_us: hdr_summary(&latency.join("estimator.hlog")),
            controllers: vec![ControllerLatency {
                id,
                scheme: if options.noop_controller { "noop".into() } else { options.scheme.name().into() },
                compute_us: hdr_summary(&latency.join(format!("controller-{id}.compute.hlog"))),
                solve_us: hdr_summary(&latency.join(format!("controller-{id}.solve.hlog"))),
            }],
        }),
    })
}
