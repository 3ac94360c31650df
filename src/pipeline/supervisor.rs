//! `auvctl run`: starts the three processes of one loop in a fresh domain, waits until they
//! are ready, runs K ticks, stops and reaps them, and summarizes the run directory.

use super::{PipelineError, Woke, attach, io_error, new_waitset, wait};
use crate::cli::ClockArgs;
use crate::config::Config;
use crate::control::Scheme;
use crate::ipc::services::{ESTIMATE, PLANT_STATE, qos};
use crate::ipc::{
    ControlRequest, ControlResponse, Domain, LAYOUT_VERSION, MAX_CONTROLLERS, NodeStatus, Services, Supervisor,
    SwitchEvent,
};
use crate::metrics::{LatencySummary, run_metrics};
use crate::pipeline::fleet::{Fleet, start_error};
use crate::pipeline::plant::PlantReport;
use crate::record::budget::{self, Pace, RunFiles};
use crate::record::events::{EventWriter, read_events};
use crate::record::latency::{read_interval_log, summarize};
use crate::record::{read_timing, read_trajectory};
use crate::report::summary::{ControllerLatency, PipelineSummary, RunSummary};
use crate::sim::filter_name;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use std::fs;
use std::io::BufReader;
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
    /// Extra controllers started with the loop as standbys: (scheme, id).
    pub standbys: Vec<(Scheme, u32)>,
    /// Swaps planned ahead: (first tick, controller id), in tick order.
    pub scheduled_swaps: Vec<(u64, u32)>,
    /// Outside readers (e.g. `scripts/watch_state.py`) to wait for, subscribed to both
    /// `auv/plant/state` and `auv/estimate`, before tick 0; at most [`max_outside_readers`].
    pub wait_for_readers: usize,
    /// Print the run's iceoryx2 domain (name, root) on stderr once it exists, for outside
    /// readers.
    pub announce: bool,
}

/// A child process that is killed and reaped if it is still running when dropped, so that
/// no process outlives the supervisor's run.
pub(crate) struct ChildProcess {
    name: &'static str,
    child: Child,
    log: PathBuf,
    exit: Option<ExitStatus>,
}

impl ChildProcess {
    pub(crate) fn spawn(
        name: &'static str,
        bin_dir: &Path,
        args: &[String],
        logs: &Path,
    ) -> Result<Self, PipelineError> {
        Self::spawn_logged(name, bin_dir, args, &logs.join(format!("{name}.log")))
    }

    /// Starts `name` with stdout and stderr appended to `log`.
    pub(crate) fn spawn_logged(
        name: &'static str,
        bin_dir: &Path,
        args: &[String],
        log: &Path,
    ) -> Result<Self, PipelineError> {
        let program = bin_dir.join(name);
        let log = log.to_path_buf();
        let file = fs::OpenOptions::new().create(true).append(true).open(&log).map_err(io_error(log.clone()))?;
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

    pub(crate) fn pid(&self) -> Pid {
        Pid::from_raw(i32::try_from(self.child.id()).unwrap_or(i32::MAX))
    }

    /// The exit status if the process has exited (reaping it).
    pub(crate) fn poll(&mut self) -> Option<ExitStatus> {
        if self.exit.is_none() {
            self.exit = self.child.try_wait().ok().flatten();
        }
        self.exit
    }

    /// Waits up to `grace` for the process to exit, then sends SIGTERM, then SIGKILL.
    pub(crate) fn finish(&mut self, grace: Duration) -> ExitStatus {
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

    pub(crate) fn log_tail(&self) -> String {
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

/// What a run writes into its directory: `--force` removes these first, so that nothing of
/// an earlier run (a latency log, an injected event) is mistaken for this one's.
const RUN_FILES: [&str; 12] = [
    "trajectory.csv",
    "timing.csv",
    "run.log",
    "plant.json",
    "summary.json",
    "events.jsonl",
    "injected.jsonl",
    "config.toml",
    "latency",
    "logs",
    "config",
    "report",
];

fn prepare_directory(out: &Path, force: bool) -> Result<(), PipelineError> {
    if out.exists() && fs::read_dir(out).map_err(io_error(out))?.next().is_some() {
        if !force {
            return Err(PipelineError::NotEmpty(out.to_path_buf()));
        }
        for name in RUN_FILES {
            let path = out.join(name);
            let removed = if path.is_dir() { fs::remove_dir_all(&path) } else { fs::remove_file(&path) };
            match removed {
                Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(io_error(path)(e)),
                _ => {}
            }
        }
    }
    for dir in [out.to_path_buf(), out.join("latency"), out.join("logs"), out.join("config")] {
        fs::create_dir_all(&dir).map_err(io_error(dir))?;
    }
    Ok(())
}

/// A domain directory younger than this is never cleaned: its first node may be starting.
pub const STALE_AFTER: Duration = Duration::from_secs(2);

/// Removes the files of earlier runs' domains whose processes are all gone (a run killed
/// before it could clean up), in this user's runtime directory only, and the `global_mgmt`
/// segments of this user that no domain root claims any more (see
/// [`crate::ipc::domain::remove_orphaned_shared_memory`]). A domain with a live node, or
/// younger than [`STALE_AFTER`], is left alone: deleting a live run's files would corrupt it.
pub fn clean_stale_domains() {
    let base = crate::ipc::runtime_dir();
    for entry in fs::read_dir(&base).into_iter().flatten().flatten() {
        let young = entry
            .metadata()
            .and_then(|m| m.modified())
            .map(|t| t.elapsed().unwrap_or_default() < STALE_AFTER)
            .unwrap_or(true);
        let Ok(domain) = Domain::new(&entry.file_name().to_string_lossy()) else { continue };
        if young || domain.live_nodes() > 0 {
            continue;
        }
        if domain.remove_files().is_ok() {
            tracing::info!(domain = domain.name(), "removed the files of a dead run");
        }
    }
    // Every place a root of this user can be claims its domains: with and without
    // XDG_RUNTIME_DIR, and the shared /tmp/auvmpc of earlier versions.
    let roots =
        [base, PathBuf::from(format!("/tmp/auvmpc-{}", crate::ipc::domain::user_id())), PathBuf::from("/tmp/auvmpc")];
    for prefix in crate::ipc::domain::remove_orphaned_shared_memory(&roots, STALE_AFTER) {
        tracing::info!(prefix, "removed shared memory of a domain without a root");
    }
}

/// Removes the run's domain files when the run ends, however it ends: declared before the
/// run's processes, it is dropped after they are reaped.
struct DomainFiles(Domain);

impl Drop for DomainFiles {
    fn drop(&mut self) {
        remove_domain_files(&self.0);
    }
}

/// How long a finished run waits for outside readers to detach before leaving its files.
const READERS_DETACH: Duration = Duration::from_secs(2);

/// Removes the files of a finished run's domain, once no node is alive in it. An outside
/// reader (a monitor, scripts/watch_state.py, `iox2`) may still be attached, and deleting
/// the files under a live node corrupts it; if one stays past [`READERS_DETACH`], the files
/// are left to a later run's [`clean_stale_domains`].
fn remove_domain_files(domain: &Domain) {
    if domain.iceoryx_config().is_err() {
        return; // not a directory of ours: nothing of this run can be in it
    }
    let limit = Instant::now() + READERS_DETACH;
    while domain.live_nodes() > 0 {
        if Instant::now() > limit {
            tracing::info!(
                domain = domain.name(),
                "a reader is still attached; leaving the domain's files to a later run"
            );
            return;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    if let Err(e) = domain.remove_files() {
        tracing::warn!("could not remove the files of domain {}: {e}", domain.name());
    }
}

/// The most `--wait-for-readers` may ask for: an outside reader takes one subscriber on both
/// `auv/plant/state` and `auv/estimate`, whose QoS ([`crate::ipc::services::qos`]) caps
/// them, and the loop's own must still fit — on the state the supervisor and the estimator,
/// on the estimate the plant and up to [`MAX_CONTROLLERS`] controllers (standbys may join).
pub fn max_outside_readers() -> usize {
    let state = qos(PLANT_STATE).max_subscribers.saturating_sub(2);
    let estimate = qos(ESTIMATE).max_subscribers.saturating_sub(1 + MAX_CONTROLLERS);
    state.min(estimate)
}

fn check_readers(readers: usize) -> Result<(), PipelineError> {
    let most = max_outside_readers();
    if readers <= most {
        return Ok(());
    }
    Err(PipelineError::Usage(format!(
        "--wait-for-readers {readers}: at most {most} outside readers fit: {ESTIMATE} allows {} subscribers \
         (its QoS), of which the plant and up to {MAX_CONTROLLERS} controllers are the loop's own",
        qos(ESTIMATE).max_subscribers
    )))
}

/// Refuses a run whose files would exceed the run-directory budget or the free space
/// ([`crate::record::budget`]), before anything is written.
fn check_budget(config: &Config, options: &RunOptions, clock: &super::Clock) -> Result<(), PipelineError> {
    let pace = match clock {
        super::Clock::Realtime { period, .. } => Pace::Realtime(period.as_secs_f64()),
        super::Clock::Lockstep { .. } => Pace::Lockstep,
    };
    let files =
        RunFiles { ticks: config.scenario.ticks, controllers: 1 + options.standbys.len() as u64, pace, qp_numbers: 0 };
    let detail = || format!("{} ticks × {} B, {} controllers", files.ticks, files.bytes_per_tick(), files.controllers);
    Ok(budget::check("the run", files.bytes(), detail, &options.out)?)
}

/// Distinct ids, at most [`MAX_CONTROLLERS`], and planned swaps to known controllers at
/// ticks the run reaches, in order.
fn check_controllers(options: &RunOptions, ticks: u64) -> Result<(), PipelineError> {
    let usage = |m: String| Err(PipelineError::Usage(m));
    let mut ids = vec![options.controller_id];
    for &(scheme, id) in &options.standbys {
        if ids.contains(&id) {
            return usage(format!(
                "--standby {}:{id}: id {id} is taken; give each controller its own id",
                scheme.name()
            ));
        }
        ids.push(id);
    }
    if ids.len() > MAX_CONTROLLERS {
        return usage(format!("{} controllers; at most {MAX_CONTROLLERS} fit one loop", ids.len()));
    }
    let mut previous = 0;
    for &(tick, id) in &options.scheduled_swaps {
        if !ids.contains(&id) {
            return usage(format!(
                "--swap-at {tick}:{id}: no controller {id} (ids {ids:?}); start it with --standby SCHEME:{id}"
            ));
        }
        if tick == 0 || tick >= ticks {
            return usage(format!("--swap-at {tick}:{id}: the tick must be in 1..{ticks} (the run's ticks)"));
        }
        if tick <= previous {
            return usage(format!("--swap-at {tick}:{id}: planned swaps must be in increasing tick order"));
        }
        previous = tick;
    }
    Ok(())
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
    check_controllers(options, config.scenario.ticks)?;
    check_readers(options.wait_for_readers)?;
    check_budget(config, options, &clock)?;
    let domain = Domain::unique();
    // Refuses a runtime directory of another user before anything is written.
    domain.iceoryx_config()?;
    let out = &options.out;
    prepare_directory(out, options.force)?;
    let config_path = out.join("config.toml");
    fs::write(&config_path, toml::to_string(config).expect("the configuration serializes"))
        .map_err(io_error(config_path))?;
    clean_stale_domains();
    let domain_files = DomainFiles(domain.clone());
    let iox_path = out.join("config/iceoryx2.toml");
    fs::write(&iox_path, domain.iceoryx_toml()).map_err(io_error(iox_path))?;
    if options.announce {
        eprintln!(
            "auvctl: iceoryx2 domain {} (prefix {}, root {}); outside readers: --run {} (config/iceoryx2.toml)",
            domain.name(),
            domain.prefix(),
            domain.root_path().display(),
            out.display()
        );
    }

    let services = Services::open(&domain, "auvctl")?;
    let status_in = services.status.inbox()?;
    let commands_in = services.command.inbox()?;
    let states_in = services.plant_state.inbox()?;
    let switches_in = services.switch.inbox()?;
    let requests_in = services.control_request.inbox()?;
    let responses = services.control_response.outbox()?;
    let orders = services.supervisor.outbox()?;
    let waitset = new_waitset()?;
    let _status_guard = attach(&waitset, status_in.listener())?;
    let _switch_guard = attach(&waitset, switches_in.listener())?;
    let _request_guard = attach(&waitset, requests_in.listener())?;
    let id = options.controller_id;
    let mut order = Supervisor {
        layout_version: LAYOUT_VERSION,
        mode: Supervisor::WAIT,
        active_id: id,
        generation: 1,
        ticks: config.scenario.ticks,
        effective_tick: 0,
        reason: SwitchEvent::MANUAL,
        padding: 0,
    };
    orders.send(order)?;
    let mut events = EventLog::create(&out.join("events.jsonl"))?;

    let spawned = Instant::now();
    let mut common = common_args(&domain, out);
    if options.busy_poll {
        common.push("--busy-poll".into());
    }
    let logs = out.join("logs");
    let seed = ["--seed".to_owned(), options.seed.to_string()];
    let filter = filter_name(config.filter_choice(options.scheme));
    let planned: Vec<String> = options
        .scheduled_swaps
        .iter()
        .flat_map(|(tick, id)| ["--swap-at".to_owned(), format!("{tick}:{id}")])
        .collect();
    let mut plant = ChildProcess::spawn(
        "auv-plant",
        &options.bin_dir,
        &[&common[..], &seed, &options.clock.to_args(), &planned].concat(),
        &logs,
    )?;
    let mut estimator = ChildProcess::spawn(
        "auv-estimator",
        &options.bin_dir,
        &[&common[..], &seed, &["--filter".to_owned(), filter.to_owned()]].concat(),
        &logs,
    )?;
    let mut fleet = Fleet::new(options.bin_dir.clone(), common.clone(), logs.clone());
    let primary = (!options.noop_controller).then_some(options.scheme);
    fleet.start(id, primary).map_err(|e| start_error(id, e))?;
    events.write(0, "start_controller", id, fleet.scheme_name(id), "at start, active")?;
    for &(scheme, standby) in &options.standbys {
        fleet.start(standby, Some(scheme)).map_err(|e| start_error(standby, e))?;
        events.write(0, "start_controller", standby, scheme.name(), "at start, standby")?;
    }
    for &(tick, to) in &options.scheduled_swaps {
        events.write(0, "swap_planned", to, fleet.scheme_name(to), &format!("from tick {tick}"))?;
    }

    // Ready: every process has its ports open.
    let mut expected: Vec<(u32, u32)> = vec![(NodeStatus::PLANT, 0), (NodeStatus::ESTIMATOR, 0)];
    expected.extend(fleet.running().into_iter().map(|c| (NodeStatus::CONTROLLER, c)));
    let ready_by = Instant::now() + Duration::from_secs(30);
    while !expected.is_empty() {
        for child in [&mut plant, &mut estimator] {
            if let Some(status) = child.poll() {
                return Err(PipelineError::Process(format!(
                    "{} exited before it was ready ({status}): {}",
                    child.name,
                    child.log_tail()
                )));
            }
        }
        if let Some((gone, status)) = fleet.reap().first() {
            return Err(PipelineError::Process(format!(
                "controller {gone} exited before it was ready ({status}): {}",
                fleet.log_tail(*gone)
            )));
        }
        if Instant::now() > ready_by {
            return Err(PipelineError::Process(format!("not ready within 30 s: {expected:?} (role, id)")));
        }
        if wait(&waitset, Duration::from_millis(100))? == Woke::Terminate {
            return Err(PipelineError::Interrupted { ticks: 0, dir: out.clone() });
        }
        status_in.drain(|_, s: NodeStatus| {
            if s.layout_version == LAYOUT_VERSION && s.phase >= NodeStatus::READY {
                let key = (s.role, if s.role == NodeStatus::CONTROLLER { s.id } else { 0 });
                expected.retain(|e| *e != key);
            }
        })?;
    }

    wait_for_readers(&services, options.wait_for_readers, fleet.running().len(), &waitset, out)?;

    let started = Instant::now();
    let startup = started - spawned;
    order.mode = Supervisor::RUN;
    order.generation += 1;
    orders.send(order)?;
    let mut plant_tick = 0u64;
    let mut plant_done = false;
    let mut interrupted = false;
    let mut stop_after_switch: Option<u32> = None;
    // The last answers, for clients that resend a request before its answer reached them.
    let mut answered: std::collections::VecDeque<(u64, ControlResponse)> =
        std::collections::VecDeque::with_capacity(32);
    while !plant_done && plant.poll().is_none() {
        if wait(&waitset, Duration::from_millis(50))? == Woke::Terminate {
            interrupted = true;
            break;
        }
        status_in.drain(|_, s: NodeStatus| {
            if s.layout_version != LAYOUT_VERSION {
                return;
            }
            fleet.note_status(&s);
            plant_done |= s.role == NodeStatus::PLANT && matches!(s.phase, NodeStatus::FINISHED | NodeStatus::FAILED);
        })?;
        commands_in.drain(|h, c| {
            if c.validate(None).is_ok() {
                fleet.note_command(h.controller_id, h.generation, c.tick);
            }
        })?;
        states_in.drain(|_, s| plant_tick = plant_tick.max(s.tick))?;
        let mut switched = Vec::new();
        switches_in.drain(|_, e: SwitchEvent| {
            if e.layout_version == LAYOUT_VERSION {
                switched.push(e);
            }
        })?;
        for e in switched {
            events.write(
                e.tick,
                "switch",
                e.to,
                fleet.scheme_name(e.to),
                &format!("from {} ({})", e.from, SwitchEvent::reason_name(e.reason)),
            )?;
            if order.active_id != e.to {
                // The plant failed over by itself: follow it, so that later orders agree.
                order.active_id = e.to;
                order.generation += 1;
                order.effective_tick = 0;
                order.reason = e.reason;
                orders.send(order)?;
            }
            if stop_after_switch.is_some_and(|old| old == e.from) {
                fleet.terminate(e.from);
                events.write(
                    e.tick,
                    "stop_controller",
                    e.from,
                    fleet.scheme_name(e.from),
                    "after the forced switch",
                )?;
                stop_after_switch = None;
            }
        }
        for (gone, status) in fleet.reap() {
            events.write(plant_tick, "controller_exited", gone, fleet.scheme_name(gone), &status.to_string())?;
            if gone == order.active_id {
                match fleet.healthy_standby(gone, plant_tick) {
                    Some(to) => {
                        order.active_id = to;
                        order.generation += 1;
                        order.effective_tick = 0;
                        order.reason = SwitchEvent::FAILOVER;
                        orders.send(order)?;
                        events.write(
                            plant_tick,
                            "failover_ordered",
                            to,
                            fleet.scheme_name(to),
                            &format!("controller {gone} died"),
                        )?;
                    }
                    None => {
                        tracing::warn!(
                            controller = gone,
                            "the active controller died and no standby is ready; the plant holds τ"
                        );
                        events.write(plant_tick, "no_standby", gone, fleet.scheme_name(gone), "τ is held")?;
                    }
                }
            }
        }
        let mut requests = Vec::new();
        requests_in.drain(|_, r: ControlRequest| requests.push(r))?;
        for request in requests {
            if let Some((_, earlier)) = answered.iter().find(|(id, _)| *id == request.request_id) {
                responses.send(*earlier)?;
                continue;
            }
            let mut answer = ControlResponse { request_id: request.request_id, ..ControlResponse::default() };
            let outcome = handle_request(&request, &mut fleet, &mut order, plant_tick, &mut stop_after_switch);
            match &outcome {
                Ok(message) => answer.set_message(message),
                Err(refusal) => {
                    answer.status = 1;
                    answer.set_message(refusal);
                }
            }
            if let Ok(message) = &outcome
                && request.op != ControlRequest::LIST
            {
                events.write(
                    plant_tick,
                    request_name(request.op),
                    request.id,
                    fleet.scheme_name(request.id),
                    message,
                )?;
                if matches!(request.op, ControlRequest::SWAP | ControlRequest::STOP) {
                    orders.send(order)?;
                }
            }
            let entries = fleet.entries(order.active_id);
            answer.count = entries.len() as u32;
            answer.controllers[..entries.len()].copy_from_slice(&entries);
            answer.active_id = order.active_id;
            answer.tick = plant_tick;
            responses.send(answer)?;
            if answered.len() == 32 {
                answered.pop_front();
            }
            answered.push_back((request.request_id, answer));
        }
    }
    order.mode = Supervisor::STOP;
    order.generation += 1;
    orders.send(order)?;
    let plant_exit = plant.finish(Duration::from_secs(2));
    estimator.finish(Duration::from_secs(2));
    fleet.finish_all(Duration::from_secs(2));
    let wall = started.elapsed();
    // The supervisor's own ports go before the domain's files.
    drop((_status_guard, _switch_guard, _request_guard));
    drop(waitset);
    drop((status_in, commands_in, states_in, switches_in, requests_in, responses, orders));
    drop(services);
    drop(domain_files);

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

/// How long `--wait-for-readers` waits.
const READERS_TIMEOUT: Duration = Duration::from_secs(60);

/// Holds tick 0 until `readers` outside subscribers are on both the state and the estimate
/// topic, so that they see every tick. Our own subscribers are known: the state topic has
/// this supervisor's and the estimator's, the estimate topic the plant's and one per
/// controller.
fn wait_for_readers(
    services: &Services,
    readers: usize,
    controllers: usize,
    waitset: &iceoryx2::waitset::WaitSet<iceoryx2::prelude::ipc::Service>,
    out: &Path,
) -> Result<(), PipelineError> {
    if readers == 0 {
        return Ok(());
    }
    let (state_needed, estimate_needed) = (2 + readers, 1 + controllers + readers);
    tracing::info!(readers, "waiting for outside readers on {PLANT_STATE} and {ESTIMATE}");
    let limit = Instant::now() + READERS_TIMEOUT;
    loop {
        let (states, estimates) = (services.plant_state.subscribers(), services.estimate.subscribers());
        if states >= state_needed && estimates >= estimate_needed {
            return Ok(());
        }
        if Instant::now() > limit {
            return Err(PipelineError::Process(format!(
                "--wait-for-readers {readers}: after {} s, {} on {PLANT_STATE} and {} on {ESTIMATE}; \
                 start the readers with --run {} (they find the domain in config/iceoryx2.toml)",
                READERS_TIMEOUT.as_secs(),
                states.saturating_sub(2),
                estimates.saturating_sub(1 + controllers),
                out.display()
            )));
        }
        // Subscribing raises no event, so this is a slow poll, before the first tick only.
        if wait(waitset, Duration::from_millis(20))? == Woke::Terminate {
            return Err(PipelineError::Interrupted { ticks: 0, dir: out.to_path_buf() });
        }
    }
}

fn request_name(op: u32) -> &'static str {
    match op {
        ControlRequest::START => "start_request",
        ControlRequest::SWAP => "swap_request",
        ControlRequest::STOP => "stop_request",
        _ => "list_request",
    }
}

/// Carries out one `auvctl` request on the running loop; `Ok` holds the reply, `Err` the
/// reason for refusing (nothing changed then). A swap or forced stop changes `order`, which
/// the caller publishes.
fn handle_request(
    request: &ControlRequest,
    fleet: &mut Fleet,
    order: &mut Supervisor,
    plant_tick: u64,
    stop_after_switch: &mut Option<u32>,
) -> Result<String, String> {
    if request.layout_version != LAYOUT_VERSION {
        return Err(format!(
            "request layout {} does not match this supervisor's {LAYOUT_VERSION}",
            request.layout_version
        ));
    }
    let id = request.id;
    let running = || {
        let ids = fleet.running();
        if ids.is_empty() { "none".to_owned() } else { ids.iter().map(u32::to_string).collect::<Vec<_>>().join(", ") }
    };
    match request.op {
        ControlRequest::LIST => Ok(format!("{} controllers; active {}", fleet.running().len(), order.active_id)),
        ControlRequest::START => {
            let scheme = if request.scheme == crate::pipeline::controller::NOOP_SCHEME {
                None
            } else {
                Some(
                    Scheme::from_code(request.scheme)
                        .ok_or_else(|| format!("unknown scheme code {}", request.scheme))?,
                )
            };
            let pid = fleet.start(id, scheme)?;
            Ok(format!(
                "started controller {id} ({}, pid {pid}) as a standby; it answers from the next estimate",
                fleet.scheme_name(id)
            ))
        }
        ControlRequest::SWAP => {
            if !fleet.known(id) {
                return Err(format!("no controller {id}; running: {}", running()));
            }
            if !fleet.alive(id) {
                return Err(format!("controller {id} has exited; running: {}", running()));
            }
            if fleet.last_tick(id).is_none() {
                return Err(format!("controller {id} has not produced a valid command yet; try again in a tick"));
            }
            if order.active_id == id {
                return Err(format!("controller {id} is already the active one"));
            }
            let tick = request.at_tick.max(plant_tick + 1);
            order.active_id = id;
            order.generation += 1;
            order.effective_tick = tick;
            order.reason = SwitchEvent::MANUAL;
            Ok(format!("controller {id} becomes active from tick {tick}"))
        }
        ControlRequest::STOP => {
            if !fleet.alive(id) {
                return Err(format!("no running controller {id}; running: {}", running()));
            }
            if order.active_id != id {
                fleet.terminate(id);
                return Ok(format!("stopping standby controller {id}"));
            }
            if request.flags & ControlRequest::FORCE == 0 {
                return Err(format!(
                    "controller {id} is the active one; swap first, or pass --force to fail over and stop it"
                ));
            }
            let to = fleet
                .healthy_standby(id, plant_tick)
                .ok_or_else(|| format!("controller {id} is active and no standby is ready to take over"))?;
            order.active_id = to;
            order.generation += 1;
            order.effective_tick = plant_tick + 1;
            order.reason = SwitchEvent::FAILOVER;
            *stop_after_switch = Some(id);
            Ok(format!("failing over from {id} to {to} at tick {}, then stopping {id}", plant_tick + 1))
        }
        other => Err(format!("unknown request {other}")),
    }
}

/// `events.jsonl`, with errors that name it.
struct EventLog {
    writer: EventWriter,
    path: PathBuf,
}

impl EventLog {
    fn create(path: &Path) -> Result<Self, PipelineError> {
        Ok(Self { writer: EventWriter::create(path).map_err(io_error(path))?, path: path.to_path_buf() })
    }

    fn write(&mut self, tick: u64, event: &str, id: u32, scheme: &str, detail: &str) -> Result<(), PipelineError> {
        self.writer.write(tick, event, id, scheme, detail).map_err(io_error(self.path.clone()))
    }
}

fn read_plant_report(out: &Path) -> Option<PlantReport> {
    serde_json::from_str(&fs::read_to_string(out.join("plant.json")).ok()?).ok()
}

/// The scheme of a controller started during the run, from the supervisor's event log.
fn scheme_from_log(out: &Path, id: u32) -> String {
    read_events(&out.join("events.jsonl"))
        .unwrap_or_default()
        .into_iter()
        .find(|e| e.event == "start_request" && e.id == id)
        .map_or_else(|| "?".into(), |e| e.scheme)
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
    let timing = read_timing(timing).map_err(|e| PipelineError::Process(format!("{}: {e}", timing_path.display())))?;
    let own = timing.iter().filter(|r| r.controller == options.controller_id);
    let (compute, solve): (Vec<u64>, Vec<u64>) = own.map(|r| (r.compute_ns, r.solve_ns)).unzip();
    let reference = config.reference();
    let final_error = crate::model::state_difference(&crate::model::StateVector::from(report.final_state), &reference);
    let latency = out.join("latency");
    let id = options.controller_id;
    let mut controllers = Vec::new();
    for entry in fs::read_dir(&latency).map_err(io_error(latency.clone()))?.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let Some(number) = name.strip_prefix("controller-").and_then(|n| n.strip_suffix(".compute.hlog")) else {
            continue;
        };
        let Ok(cid) = number.parse::<u32>() else { continue };
        let scheme = if cid == id && options.noop_controller {
            "noop".to_owned()
        } else if cid == id {
            options.scheme.name().to_owned()
        } else {
            options
                .standbys
                .iter()
                .find(|(_, s)| *s == cid)
                .map_or_else(|| scheme_from_log(out, cid), |(s, _)| s.name().to_owned())
        };
        controllers.push(ControllerLatency {
            id: cid,
            scheme,
            compute_us: hdr_summary(&latency.join(format!("controller-{cid}.compute.hlog"))),
            solve_us: hdr_summary(&latency.join(format!("controller-{cid}.solve.hlog"))),
        });
    }
    controllers.sort_by_key(|c| c.id);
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
        swaps: Some(report.swaps.clone()),
        missed_ticks: Some(report.misses),
        pipeline: Some(PipelineSummary {
            clock: clock.name().to_owned(),
            period_ms: match clock {
                super::Clock::Realtime { period, .. } => Some(period.as_secs_f64() * 1e3),
                super::Clock::Lockstep { .. } => None,
            },
            startup_s: startup.as_secs_f64(),
            wall_time_s: wall.as_secs_f64(),
            rejected_commands: report.rejected,
            late_commands: report.late,
            covered_ticks: report.covered,
            loop_latency_us: hdr_summary(&latency.join("plant.loop.hlog")),
            estimator_us: hdr_summary(&latency.join("estimator.hlog")),
            controllers,
        }),
    })
}
