//! `auvctl run`: starts the three processes of one loop in a fresh domain, waits until they
//! are ready, runs K ticks, stops and reaps them, and summarizes the run directory.

use super::child::{ChildProcess, describe_exit};
use super::{Clock, PipelineError, io_error};
use crate::config::Config;
use crate::control::Scheme;
use crate::ipc::services::{ESTIMATE, PLANT_STATE, qos};
use crate::ipc::waiting::{attach, new_waitset, wait};
use crate::ipc::{
    Command, CommandHeader, ControlRequest, ControlResponse, Domain, Inbox, LAYOUT_VERSION, MAX_CONTROLLERS,
    NodeStatus, Outbox, PlantState, RunningTimeout, Services, Supervisor, SwitchEvent, Woke,
};
use crate::metrics::{LatencySummary, run_metrics};
use crate::pipeline::fleet::{Fleet, start_error};
use crate::pipeline::plant::{PlantOutcome, PlantReport};
use crate::record::budget::{self, Pace, RunFiles};
use crate::record::events::{EventWriter, read_events};
use crate::record::latency::{read_interval_log, summarize};
use crate::record::lock::{DirLock, LOCK_FILE, is_empty_but_lock};
use crate::record::{read_timing, read_trajectory};
use crate::report::summary::{ControllerLatency, PipelineSummary, RunSummary};
use crate::sim::filter_name;
use iceoryx2::prelude::ipc;
use iceoryx2::waitset::WaitSet;
use std::fs;
use std::io::BufReader;
use std::path::{Path, PathBuf};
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
    /// The plant's clock.
    pub clock: Clock,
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

/// Makes `out` ready for a run: empty (but for its lock), or emptied of an earlier run's
/// files with `force`. The caller holds the lock, so no live run's files are touched.
fn prepare_directory(out: &Path, force: bool) -> Result<(), PipelineError> {
    debug_assert!(!RUN_FILES.contains(&LOCK_FILE));
    if !is_empty_but_lock(out).map_err(io_error(out))? {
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

/// The supervisor's ports on the run's domain.
struct Ports {
    services: Services,
    status_in: Inbox<NodeStatus>,
    commands_in: Inbox<Command, CommandHeader>,
    states_in: Inbox<PlantState>,
    switches_in: Inbox<SwitchEvent>,
    requests_in: Inbox<ControlRequest>,
    responses: Outbox<ControlResponse>,
    orders: Outbox<Supervisor>,
}

impl Ports {
    fn open(domain: &Domain) -> Result<Self, PipelineError> {
        let services = Services::open(domain, "auvctl")?;
        Ok(Self {
            status_in: services.status.inbox()?,
            commands_in: services.command.inbox()?,
            states_in: services.plant_state.inbox()?,
            switches_in: services.switch.inbox()?,
            requests_in: services.control_request.inbox()?,
            responses: services.control_response.outbox()?,
            orders: services.supervisor.outbox()?,
            services,
        })
    }
}

/// The processes of one loop.
struct Processes {
    plant: ChildProcess,
    estimator: ChildProcess,
    fleet: Fleet,
}

impl Processes {
    /// Spawns the plant, the estimator, the active controller and the standbys.
    fn start(
        config: &Config,
        options: &RunOptions,
        domain: &Domain,
        events: &mut EventLog,
    ) -> Result<Self, PipelineError> {
        let out = &options.out;
        let mut common = common_args(domain, out);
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
        let plant = ChildProcess::spawn(
            "auv-plant",
            &options.bin_dir,
            &[&common[..], &seed, &options.clock.to_args(), &planned].concat(),
            &logs,
        )?;
        let estimator = ChildProcess::spawn(
            "auv-estimator",
            &options.bin_dir,
            &[&common[..], &seed, &["--filter".to_owned(), filter.to_owned()]].concat(),
            &logs,
        )?;
        let mut fleet = Fleet::new(options.bin_dir.clone(), common.clone(), logs.clone());
        let id = options.controller_id;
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
        Ok(Self { plant, estimator, fleet })
    }

    /// Waits until every process has its ports open (reported `ready`), at most 30 s.
    fn await_ready(&mut self, ports: &Ports, waitset: &WaitSet<ipc::Service>, out: &Path) -> Result<(), PipelineError> {
        let mut expected: Vec<(u32, u32)> = vec![(NodeStatus::PLANT, 0), (NodeStatus::ESTIMATOR, 0)];
        expected.extend(self.fleet.running().into_iter().map(|c| (NodeStatus::CONTROLLER, c)));
        let mut limit = RunningTimeout::new(Duration::from_secs(30));
        while !expected.is_empty() {
            for child in [&mut self.plant, &mut self.estimator] {
                if let Some(status) = child.poll() {
                    return Err(died_early(child.name(), child.pid().as_raw() as u32, status, &child.log_tail()));
                }
            }
            if let Some((gone, pid, status)) = self.fleet.reap().first() {
                let name = format!("auv-controller {gone}");
                return Err(died_early(&name, *pid, *status, &self.fleet.log_tail(*gone)));
            }
            if limit.expired() {
                return Err(PipelineError::Process(format!(
                    "not ready within 30 s: {expected:?} (role, id); see {}/logs/",
                    out.display()
                )));
            }
            if wait(waitset, Duration::from_millis(100))? == Woke::Terminate {
                return Err(interrupted(0, out));
            }
            ports.status_in.drain(|_, s: NodeStatus| {
                if s.layout_version == LAYOUT_VERSION && s.phase >= NodeStatus::READY {
                    let key = (s.role, if s.role == NodeStatus::CONTROLLER { s.id } else { 0 });
                    expected.retain(|e| *e != key);
                }
            })?;
        }
        Ok(())
    }

    /// Stops every process: STOP, a grace period, then SIGTERM and SIGKILL; reaps them all.
    /// Returns the plant's exit status.
    fn stop_all(&mut self) -> std::process::ExitStatus {
        let plant = self.plant.finish(Duration::from_secs(2));
        self.estimator.finish(Duration::from_secs(2));
        self.fleet.finish_all(Duration::from_secs(2));
        plant
    }
}

fn died_early(name: &str, pid: u32, status: std::process::ExitStatus, tail: &str) -> PipelineError {
    PipelineError::ProcessDied {
        process: name.to_owned(),
        pid,
        how: format!("{} before it was ready ({tail})", describe_exit(status)),
        tick: 0,
        log: PathBuf::new(),
    }
}

fn interrupted(ticks: u64, out: &Path) -> PipelineError {
    PipelineError::Interrupted {
        by: crate::signals::termination().unwrap_or("a stopping signal").to_owned(),
        ticks,
        dir: out.to_path_buf(),
    }
}

/// How the supervision of a running loop ended.
enum Ended {
    /// The plant finished or stopped (its `plant.json` says how).
    Plant,
    /// A stopping signal reached `auvctl`.
    Interrupted,
    /// A process the loop cannot do without died.
    Died(PipelineError),
}

/// What the supervisor tracks while the loop runs.
struct Supervision {
    order: Supervisor,
    plant_tick: u64,
    plant_finished: bool,
    stop_after_switch: Option<u32>,
    /// The last answers, for clients that resend a request before its answer reached them.
    answered: std::collections::VecDeque<(u64, ControlResponse)>,
    events: EventLog,
    /// The last death of an active controller that nobody took over from.
    unreplaced: Option<String>,
    /// The estimator's exit has been seen (it ends after the plant's last state).
    estimator_exited: bool,
}

impl Supervision {
    /// Watches the loop until the plant is done, a signal arrives or a process it needs dies.
    fn supervise(
        &mut self,
        ports: &Ports,
        waitset: &WaitSet<ipc::Service>,
        procs: &mut Processes,
    ) -> Result<Ended, PipelineError> {
        loop {
            if wait(waitset, Duration::from_millis(50))? == Woke::Terminate {
                return Ok(Ended::Interrupted);
            }
            self.read_samples(ports, &mut procs.fleet)?;
            self.follow_switches(ports, &mut procs.fleet)?;
            if let Some(ended) = self.notice_deaths(ports, procs)? {
                return Ok(ended);
            }
            self.answer_requests(ports, &mut procs.fleet)?;
        }
    }

    fn read_samples(&mut self, ports: &Ports, fleet: &mut Fleet) -> Result<(), PipelineError> {
        let mut finished = false;
        ports.status_in.drain(|_, s: NodeStatus| {
            if s.layout_version != LAYOUT_VERSION {
                return;
            }
            fleet.note_status(&s);
            finished |= s.role == NodeStatus::PLANT && matches!(s.phase, NodeStatus::FINISHED | NodeStatus::FAILED);
        })?;
        ports.commands_in.drain(|h, c| {
            if c.validate(None).is_ok() {
                fleet.note_command(h.controller_id, h.generation, c.tick);
            }
        })?;
        let mut tick = self.plant_tick;
        ports.states_in.drain(|_, s| {
            tick = tick.max(s.tick);
            finished |= s.layout_version == LAYOUT_VERSION && s.flags & PlantState::FINISHED != 0;
        })?;
        self.plant_tick = tick;
        self.plant_finished |= finished;
        Ok(())
    }

    /// Records the plant's switches; follows a failover the plant made by itself.
    fn follow_switches(&mut self, ports: &Ports, fleet: &mut Fleet) -> Result<(), PipelineError> {
        let mut switched = Vec::new();
        ports.switches_in.drain(|_, e: SwitchEvent| {
            if e.layout_version == LAYOUT_VERSION {
                switched.push(e);
            }
        })?;
        for e in switched {
            let detail = format!("from {} ({})", e.from, SwitchEvent::reason_name(e.reason));
            self.events.write(e.tick, "switch", e.to, fleet.scheme_name(e.to), &detail)?;
            if self.order.active_id != e.to {
                // The plant failed over by itself: follow it, so that later orders agree.
                self.order.active_id = e.to;
                self.order.generation += 1;
                self.order.effective_tick = 0;
                self.order.reason = e.reason;
                ports.orders.send(self.order)?;
            }
            if self.stop_after_switch.is_some_and(|old| old == e.from) {
                fleet.terminate(e.from);
                self.events.write(
                    e.tick,
                    "stop_controller",
                    e.from,
                    fleet.scheme_name(e.from),
                    "after the forced switch",
                )?;
                self.stop_after_switch = None;
            }
        }
        Ok(())
    }

    /// Reaps every process that exited (no zombie lingers) and decides what its exit means:
    /// the plant's (or its last state) ends the supervision; the estimator's, before the plant
    /// finished, stops the loop; an active controller's fails over to a standby if one is
    /// ready.
    fn notice_deaths(&mut self, ports: &Ports, procs: &mut Processes) -> Result<Option<Ended>, PipelineError> {
        if self.plant_finished || procs.plant.poll().is_some() {
            return Ok(Some(Ended::Plant));
        }
        if !self.estimator_exited
            && let Some(status) = procs.estimator.poll()
        {
            self.estimator_exited = true;
            // Its normal end follows the plant's last state; anything else leaves the loop
            // without estimates.
            self.read_samples(ports, &mut procs.fleet)?;
            let how = procs.estimator.describe_end(status);
            let pid = procs.estimator.pid().as_raw() as u32;
            self.events.write(self.plant_tick, "process_exited", 0, "auv-estimator", &format!("pid {pid} {how}"))?;
            if !self.plant_finished {
                return Ok(Some(Ended::Died(PipelineError::ProcessDied {
                    process: "auv-estimator".into(),
                    pid,
                    how,
                    tick: self.plant_tick,
                    log: procs.estimator.log().to_path_buf(),
                })));
            }
        }
        for (gone, pid, status) in procs.fleet.reap() {
            self.controller_exited(ports, &mut procs.fleet, gone, pid, status)?;
        }
        Ok(None)
    }

    fn controller_exited(
        &mut self,
        ports: &Ports,
        fleet: &mut Fleet,
        gone: u32,
        pid: u32,
        status: std::process::ExitStatus,
    ) -> Result<(), PipelineError> {
        let scheme = fleet.scheme_name(gone);
        let how = format!("controller {gone} ({scheme}, pid {pid}) {}", describe_exit(status));
        self.events.write(self.plant_tick, "controller_exited", gone, scheme, &describe_exit(status))?;
        if gone != self.order.active_id {
            if self.stop_after_switch != Some(gone) && !status.success() {
                tracing::warn!(tick = self.plant_tick, "standby {how}");
            } else {
                tracing::info!(tick = self.plant_tick, "{how}");
            }
            return Ok(());
        }
        match fleet.healthy_standby(gone, self.plant_tick) {
            Some(to) => {
                tracing::warn!(tick = self.plant_tick, "the active {how}; failing over to controller {to}");
                self.order.active_id = to;
                self.order.generation += 1;
                self.order.effective_tick = 0;
                self.order.reason = SwitchEvent::FAILOVER;
                ports.orders.send(self.order)?;
                let detail = format!("controller {gone} died");
                self.events.write(self.plant_tick, "failover_ordered", to, fleet.scheme_name(to), &detail)?;
            }
            None => {
                tracing::warn!(tick = self.plant_tick, "the active {how} and no standby is ready; the plant holds τ");
                self.events.write(self.plant_tick, "no_standby", gone, scheme, "τ is held")?;
                self.unreplaced =
                    Some(format!("the active {how} at tick {} and no standby was ready", self.plant_tick));
            }
        }
        Ok(())
    }

    fn answer_requests(&mut self, ports: &Ports, fleet: &mut Fleet) -> Result<(), PipelineError> {
        let mut requests = Vec::new();
        ports.requests_in.drain(|_, r: ControlRequest| requests.push(r))?;
        for request in requests {
            if let Some((_, earlier)) = self.answered.iter().find(|(id, _)| *id == request.request_id) {
                ports.responses.send(*earlier)?;
                continue;
            }
            let mut answer = ControlResponse { request_id: request.request_id, ..ControlResponse::default() };
            let outcome =
                handle_request(&request, fleet, &mut self.order, self.plant_tick, &mut self.stop_after_switch);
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
                let scheme = fleet.scheme_name(request.id);
                self.events.write(self.plant_tick, request_name(request.op), request.id, scheme, message)?;
                if matches!(request.op, ControlRequest::SWAP | ControlRequest::STOP) {
                    ports.orders.send(self.order)?;
                }
            }
            let entries = fleet.entries(self.order.active_id);
            answer.count = entries.len() as u32;
            answer.controllers[..entries.len()].copy_from_slice(&entries);
            answer.active_id = self.order.active_id;
            answer.tick = self.plant_tick;
            ports.responses.send(answer)?;
            if self.answered.len() == 32 {
                self.answered.pop_front();
            }
            self.answered.push_back((request.request_id, answer));
        }
        Ok(())
    }
}

/// Runs one closed loop as three processes; returns its summary (also in `summary.json`).
///
/// The output directory is locked for the whole run ([`DirLock`]): a second run on it is
/// refused before anything is touched. Every way the loop can end has its error (and so its
/// exit code, [`crate::exit`]): a stopping signal, a process that died, no command for
/// `max_misses` ticks, a diverged plant state.
pub fn run(config: &Config, options: &RunOptions) -> Result<RunSummary, PipelineError> {
    check_controllers(options, config.scenario.ticks)?;
    check_readers(options.wait_for_readers)?;
    check_budget(config, options, &options.clock)?;
    let domain = Domain::unique();
    // Refuses a runtime directory of another user before anything is written.
    domain.iceoryx_config()?;
    let out = &options.out;
    let _lock = DirLock::acquire(out)?;
    prepare_directory(out, options.force)?;
    let config_path = out.join("config.toml");
    fs::write(&config_path, toml::to_string(config).expect("the configuration serializes"))
        .map_err(io_error(config_path))?;
    clean_stale_domains();
    // Removes the domain's files however the run ends (declared before the ports: dropped after).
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

    let ports = Ports::open(&domain)?;
    let waitset = new_waitset()?;
    let _status_guard = attach(&waitset, ports.status_in.listener())?;
    let _switch_guard = attach(&waitset, ports.switches_in.listener())?;
    let _request_guard = attach(&waitset, ports.requests_in.listener())?;
    let mut order = Supervisor {
        layout_version: LAYOUT_VERSION,
        mode: Supervisor::WAIT,
        active_id: options.controller_id,
        generation: 1,
        ticks: config.scenario.ticks,
        effective_tick: 0,
        reason: SwitchEvent::MANUAL,
        padding: 0,
    };
    ports.orders.send(order)?;
    let mut events = EventLog::create(&out.join("events.jsonl"))?;

    let spawned = Instant::now();
    let mut procs = Processes::start(config, options, &domain, &mut events)?;
    procs.await_ready(&ports, &waitset, out)?;
    wait_for_readers(&ports.services, options.wait_for_readers, procs.fleet.running().len(), &waitset, out)?;

    let started = Instant::now();
    let startup = started - spawned;
    order.mode = Supervisor::RUN;
    order.generation += 1;
    ports.orders.send(order)?;
    let mut supervision = Supervision {
        order,
        plant_tick: 0,
        plant_finished: false,
        stop_after_switch: None,
        answered: std::collections::VecDeque::with_capacity(32),
        events,
        unreplaced: None,
        estimator_exited: false,
    };
    let ended = supervision.supervise(&ports, &waitset, &mut procs)?;
    let mut order = supervision.order;
    order.mode = Supervisor::STOP;
    order.generation += 1;
    ports.orders.send(order)?;
    let plant_exit = procs.stop_all();
    let wall = started.elapsed();
    // The supervisor's own ports go before the domain's files.
    drop((_status_guard, _switch_guard, _request_guard));
    drop(waitset);
    drop(ports);
    drop(domain_files);

    let report = read_plant_report(out);
    let ticks = report.as_ref().map_or(0, |r| r.ticks);
    match ended {
        Ended::Interrupted => return Err(interrupted(ticks, out)),
        Ended::Died(error) => return Err(error),
        Ended::Plant => {}
    }
    let report = match report {
        Some(report) => report,
        None => {
            return Err(PipelineError::ProcessDied {
                process: "auv-plant".into(),
                pid: procs.plant.pid().as_raw() as u32,
                how: procs.plant.describe_end(plant_exit),
                tick: supervision.plant_tick,
                log: procs.plant.log().to_path_buf(),
            });
        }
    };
    match &report.outcome {
        PlantOutcome::Finished => {}
        PlantOutcome::Stopped { by } => {
            return Err(PipelineError::Interrupted {
                by: format!("{by} (to auv-plant)"),
                ticks: report.ticks,
                dir: out.clone(),
            });
        }
        PlantOutcome::NoCommand { controller, ticks, tick } => {
            return Err(PipelineError::NoCommand {
                controller: *controller,
                ticks: *ticks,
                tick: *tick,
                cause: supervision.unreplaced.clone(),
            });
        }
        PlantOutcome::Diverged(d) => return Err(PipelineError::Diverged(*d)),
    }
    let summary = summarize_run(config, options, &report, startup, wall)?;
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
            return Err(interrupted(0, out));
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
    report: &PlantReport,
    startup: Duration,
    wall: Duration,
) -> Result<RunSummary, PipelineError> {
    let out = &options.out;
    let clock = &options.clock;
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
            lost_ticks: report.lost,
            loop_latency_us: hdr_summary(&latency.join("plant.loop.hlog")),
            estimator_us: hdr_summary(&latency.join("estimator.hlog")),
            controllers,
        }),
    })
}
