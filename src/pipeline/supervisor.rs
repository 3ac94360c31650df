//! `auvctl run`: starts the three processes of one loop in a fresh domain, waits until they
//! are ready, runs K ticks, stops and reaps them, and summarizes the run directory.

use super::PipelineError;
use super::child::{ChildProcess, describe_exit};
use super::fleet::{Fleet, Gone, start_error};
use super::linking::LinkOptions;
use super::requests::{Action, Request, changed, decide};
use super::run_dir::{
    DomainFiles, EventLog, hdr_summary, prepare_directory, read_estimate_diverged, read_plant_report, scheme_from_log,
};
use crate::ipc::senders::Foreign;
use crate::ipc::services::{ESTIMATE, PLANT_STATE, STATUS, SWITCH};
use crate::ipc::waiting::{attach, new_waitset, wait};
use crate::ipc::{
    Command, CommandHeader, ControlRequest, ControlResponse, Domain, Inbox, LAYOUT_VERSION, NodeStatus, Outbox,
    PlanText, PlantState, Reader, RunningTimeout, Sender, Services, Supervisor, SwitchEvent, Woke,
};
use crate::metrics::run_summary;
use crate::plan::{Clock, ControllerKind, PLAN_FILE, RunPlan};
use crate::record::budget::{self, Pace, RunFiles};
use crate::record::file_error;
use crate::record::plant_report::{PlantOutcome, PlantReport};
use crate::record::summary::{ControllerLatency, PipelineSummary, RunSummary};
use crate::record::{TrajectoryRow, read_timing, read_trajectory_file};
use iceoryx2::prelude::ipc;
use iceoryx2::waitset::WaitSet;
use std::fs;
use std::path::{Path, PathBuf};
use std::time::Duration;

pub use super::run_dir::{STALE_AFTER, clean_stale_domains};

/// How `auvctl run` runs a plan, beside the plan itself.
#[derive(Debug, Clone)]
pub struct SupervisorOptions {
    /// Where the `auv-*` binaries are.
    pub bin_dir: PathBuf,
    /// Overwrite the files of an earlier run in the run directory.
    pub force: bool,
    /// Print the run's iceoryx2 domain (name, root) on stderr once it exists, for outside
    /// readers.
    pub announce: bool,
    /// Make the loop reachable over a link (`--link-listen`): an `auv-link` process listens,
    /// and the plan is published on `auv/plan` for controllers that join from elsewhere.
    pub link: Option<LinkOptions>,
}

pub use crate::ipc::services::max_outside_readers;

/// Refuses more outside readers than fit; a link takes one more subscriber on `auv/estimate`.
fn check_readers(readers: usize, linked: bool) -> Result<(), PipelineError> {
    crate::ipc::services::outside_readers_refusal(readers, linked).map_or(Ok(()), |m| Err(PipelineError::Usage(m)))
}

/// Refuses a run whose files would exceed the run-directory budget or the free space
/// ([`crate::record::budget`]), before anything is written.
pub(super) fn check_budget(plan: &RunPlan) -> Result<(), PipelineError> {
    let pace = match plan.clock {
        Clock::Realtime { period, .. } => Pace::Realtime(period.as_secs_f64()),
        Clock::Lockstep { .. } => Pace::Lockstep,
    };
    let ticks = plan.config.scenario.ticks;
    let files = RunFiles { ticks, controllers: plan.controllers.len() as u64, pace, qp_numbers: 0 };
    let detail = || format!("{} ticks × {} B, {} controllers", files.ticks, files.bytes_per_tick(), files.controllers);
    Ok(budget::check("the run", files.bytes(), detail, &plan.run_dir)?)
}

/// The supervisor's ports on the run's domain.
pub(super) struct Ports {
    services: Services,
    status_in: Inbox<NodeStatus>,
    /// Read every wake-up, never waited for (so the loop's publishers do not notify it).
    commands_in: Reader<Command, CommandHeader>,
    states_in: Reader<PlantState>,
    switches_in: Inbox<SwitchEvent>,
    requests_in: Inbox<ControlRequest>,
    responses: Outbox<ControlResponse>,
    orders: Outbox<Supervisor>,
    /// The plan on `auv/plan` for controllers that join over the link, and when it was last
    /// sent ([`Ports::offer_plan`]).
    plan_out: Option<(Outbox<PlanText>, Box<PlanText>, std::cell::Cell<std::time::Instant>)>,
}

impl Ports {
    /// Opens the supervisor's ports; `plan` (the plan's TOML) if the loop is linked.
    pub(super) fn open(domain: &Domain, plan: Option<String>) -> Result<Self, PipelineError> {
        let services = Services::open(domain, "auvctl")?;
        services.open_all()?;
        let plan_out = match plan {
            Some(text) => {
                let sample = PlanText::new(&text).ok_or_else(|| {
                    PipelineError::Usage(format!(
                        "the plan is {} bytes, more than the {} a controller joining over the link can receive",
                        text.len(),
                        crate::ipc::PLAN_TEXT_CAPACITY
                    ))
                })?;
                let outbox = services.plan()?.outbox()?;
                outbox.send(sample)?;
                Some((outbox, Box::new(sample), std::cell::Cell::new(crate::clock::now())))
            }
            None => None,
        };
        Ok(Self {
            plan_out,
            status_in: services.status()?.inbox()?,
            commands_in: services.command()?.reader()?,
            states_in: services.plant_state()?.reader()?,
            switches_in: services.switch()?.inbox()?,
            requests_in: services.control_request()?.inbox()?,
            responses: services.control_response()?.outbox()?,
            orders: services.supervisor()?.outbox()?,
            services,
        })
    }

    /// Drops what earlier loops on this domain left in the supervisor's subscribers (statuses,
    /// commands, states, switches, unanswered requests): a loop starts from its own. Their
    /// processes have ended those loops, so nothing more of them is on the way.
    pub(super) fn forget_earlier_loops(&self) -> Result<(), PipelineError> {
        self.status_in.drain(|_, _| {})?;
        self.commands_in.take(|_, _| {})?;
        self.states_in.take(|_, _| {})?;
        self.switches_in.drain(|_, _| {})?;
        self.requests_in.drain(|_, _| {})?;
        Ok(())
    }

    /// Publishes the plan again if [`PLAN_PERIOD`] has passed: the loop's link relays a sample
    /// only to the far sides connected when it is sent (history does not cross the link), and
    /// a controller may join from another host at any time.
    fn offer_plan(&self) -> Result<(), PipelineError> {
        if let Some((outbox, sample, sent)) = &self.plan_out
            && sent.get().elapsed() >= PLAN_PERIOD
        {
            outbox.send(**sample)?;
            sent.set(crate::clock::now());
        }
        Ok(())
    }
}

/// How often a linked loop publishes its plan again.
const PLAN_PERIOD: Duration = Duration::from_secs(1);

/// The processes of one loop.
pub(super) struct Processes {
    pub(super) plant: ChildProcess,
    pub(super) estimator: ChildProcess,
    pub(super) fleet: Fleet,
    /// The loop's end of the link (`--link-listen`), until it exits.
    pub(super) link: Option<ChildProcess>,
}

impl Processes {
    /// Spawns the plant, the estimator, the active controller and the standbys; each is told
    /// only the plan file (and a controller its id).
    fn start(plan: &RunPlan, options: &SupervisorOptions, events: &mut EventLog) -> Result<Self, PipelineError> {
        let logs = plan.run_dir.join("logs");
        let plan_file = plan.run_dir.join(PLAN_FILE);
        let args = ["--plan".to_owned(), plan_file.display().to_string()];
        // The link first: a controller joining from elsewhere can come while the rest start.
        let link = options.link.as_ref().map(|l| start_link(l, plan, options, events)).transpose()?;
        let plant = ChildProcess::spawn("auv-plant", &options.bin_dir, &args, &logs)?;
        let estimator = ChildProcess::spawn("auv-estimator", &options.bin_dir, &args, &logs)?;
        let mut fleet = Fleet::new(options.bin_dir.clone(), plan_file, logs);
        for (n, c) in plan.controllers.iter().enumerate() {
            let role = if n == 0 { "at start, active" } else { "at start, standby" };
            if c.outside {
                events.write(0, "await_controller", c.id, c.kind.name(), &format!("{role}; started outside auvctl"))?;
                continue;
            }
            fleet.start(c.id, c.kind).map_err(|e| start_error(c.id, e))?;
            events.write(0, "start_controller", c.id, c.kind.name(), role)?;
        }
        for swap in &plan.swaps {
            let detail = format!("from tick {}", swap.tick);
            events.write(0, "swap_planned", swap.id, fleet.scheme_name(swap.id), &detail)?;
        }
        Ok(Self { plant, estimator, fleet, link })
    }

    /// Waits until every process has its ports open (reported `ready`), at most 30 s — or
    /// [`OUTSIDE_TIMEOUT`] if a controller started outside the supervisor is awaited (it is
    /// taken into the fleet when its heartbeat arrives).
    fn await_ready(
        &mut self,
        ports: &Ports,
        waitset: &WaitSet<ipc::Service>,
        plan: &RunPlan,
        link: Option<&LinkOptions>,
        (order, events): (&Supervisor, &mut EventLog),
    ) -> Result<(), PipelineError> {
        let out = &plan.run_dir;
        let mut expected: Vec<Sender> = vec![Sender::Plant, Sender::Estimator];
        expected.extend(self.fleet.running().into_iter().map(Sender::Controller));
        let outside: Vec<_> = plan.controllers.iter().filter(|c| c.outside).collect();
        expected.extend(outside.iter().map(|c| Sender::Controller(c.id)));
        for c in &outside {
            let how = match link {
                Some(l) => format!("on its host, {} --scheme {} --id {}", l.join_command(out), c.kind.name(), c.id),
                None => format!("e.g. scripts/py_controller.py --run {} --id {}", out.display(), c.id),
            };
            eprintln!(
                "auvctl: waiting up to {} s for controller {} ({}) to join: {how}",
                OUTSIDE_TIMEOUT.as_secs(),
                c.id,
                c.kind.name(),
            );
        }
        let wait_for = if outside.is_empty() { Duration::from_secs(30) } else { OUTSIDE_TIMEOUT };
        let mut limit = RunningTimeout::new(wait_for);
        while !expected.is_empty() {
            for child in [&mut self.plant, &mut self.estimator].into_iter().chain(self.link.as_mut()) {
                if let Some(status) = child.poll() {
                    return Err(died_early(child, status));
                }
            }
            if let Some(gone) = self.fleet.reap().first() {
                let name = format!("controller {}", gone.id);
                return Err(PipelineError::ProcessDied {
                    process: name,
                    pid: gone.pid,
                    how: format!("{} before it was ready ({})", gone.how, self.fleet.log_tail(gone.id)),
                    tick: 0,
                    log: self.fleet.log(gone.id),
                });
            }
            if limit.expired() {
                return Err(PipelineError::Process(format!(
                    "not ready within {} s: {expected:?}; see {}/logs/",
                    wait_for.as_secs(),
                    out.display()
                )));
            }
            if wait(waitset, Duration::from_millis(100))? == Woke::Terminate {
                return Err(interrupted(0, out));
            }
            ports.offer_plan()?;
            let mut statuses = Vec::new();
            let fleet = &self.fleet;
            ports.status_in.drain_from(|from, _, s: NodeStatus| {
                if genuine_status(order, fleet, from, &s) {
                    statuses.push(s);
                } else {
                    tracing::warn!("before tick 0: dropped a heartbeat of pid {from} claiming to be {}", claim(&s));
                }
            })?;
            for s in statuses {
                if let Some(Sender::Controller(id)) = s.sender()
                    && !self.fleet.note_status(id, &s)
                    && let Err(refusal) = take_in(&mut self.fleet, events, 0, &s, plan)?
                    && outside.iter().any(|c| c.id == id)
                {
                    return Err(PipelineError::Process(format!("the awaited controller {id} {refusal}")));
                }
                if let Some(sender) = s.sender().filter(|_| s.is_ready())
                    && !matches!(sender, Sender::Controller(id) if !self.fleet.alive(id))
                {
                    expected.retain(|e| *e != sender);
                }
            }
        }
        Ok(())
    }

    /// `order` with the registry of these processes: the plant, the estimator, the link and
    /// the running controllers, by the pids iceoryx2 stamps on their samples.
    fn register(&self, order: Supervisor) -> Supervisor {
        let pid = |child: &ChildProcess| crate::ipc::senders::iceoryx_pid(child.pid().as_raw() as u32);
        let order = Supervisor {
            registry: 1,
            plant_pid: pid(&self.plant),
            estimator_pid: pid(&self.estimator),
            link_pid: self.link.as_ref().map_or(0, pid),
            ..order
        };
        with_registry(order, &self.fleet)
    }

    /// Stops every process: STOP, a grace period, then SIGTERM and SIGKILL; reaps them all. A
    /// process serving loops that answers within the grace period serves on (its status is
    /// then success). Returns the plant's exit status.
    fn stop_all(&mut self) -> std::process::ExitStatus {
        // A process serving loops ends its loop and serves on.
        let plant = self.plant.end_loop(Duration::from_secs(2));
        self.estimator.end_loop(Duration::from_secs(2));
        self.fleet.finish_all(Duration::from_secs(2));
        // The link last: the STOP order and the controllers' last heartbeats cross it first.
        if let Some(link) = &mut self.link {
            link.terminate(Duration::from_secs(2));
        }
        plant
    }
}

/// Starts the loop's end of the link (`--link-listen`), records it, and says where it
/// listens; warns when it listens beyond this host without a Zenoh configuration.
fn start_link(
    link: &LinkOptions,
    plan: &RunPlan,
    options: &SupervisorOptions,
    events: &mut EventLog,
) -> Result<ChildProcess, PipelineError> {
    let log = plan.run_dir.join("logs/auv-link.log");
    let child = link.spawn(&options.bin_dir, &plan.domain, &plan.run_dir, &log)?;
    let auth = if link.insecure_no_auth { "no authentication" } else { "authenticated by link.key" };
    events.write(0, "link_listening", 0, "auv-link", &format!("pid {} at {} ({auth})", child.pid(), link.listen))?;
    if options.announce {
        eprintln!(
            "auvctl: the loop listens for linked controllers at {} (auv-link pid {}, log {}): \
             on their host, {} --scheme SCHEME --id N",
            link.listen,
            child.pid(),
            log.display(),
            link.join_command(&plan.run_dir)
        );
    }
    if !link.listen.is_local() && link.zenoh_config.is_none() {
        tracing::warn!(
            "the link listens on {} without a Zenoh configuration: its traffic crosses the network \
             unencrypted, and whoever is on the path can read it and take over a connection; use TLS \
             (--link-config; README, \"Controllers on another host\")",
            link.listen
        );
    }
    Ok(child)
}

/// Whether heartbeat `s`, sent by `from`, is from the process it names: the registered plant,
/// estimator or running controller, or — for a controller not registered yet (one that joins
/// from outside) — from the process itself: its own pid on this host, or the loop's link for
/// one that says it came over the link.
fn genuine_status(order: &Supervisor, fleet: &Fleet, from: u32, s: &NodeStatus) -> bool {
    match s.sender() {
        Some(Sender::Plant) => order.is_plant(from),
        Some(Sender::Estimator) => order.is_estimator(from),
        Some(Sender::Controller(id)) if fleet.alive(id) && order.controller_pid(id).is_some() => {
            order.is_controller(id, from)
        }
        Some(Sender::Controller(_)) if s.linked != 0 => order.link_pid != 0 && from == order.link_pid,
        Some(Sender::Controller(_)) => from == crate::ipc::senders::iceoryx_pid(s.pid),
        None => true,
    }
}

/// What heartbeat `s` claims to be, for a message.
fn claim(s: &NodeStatus) -> String {
    match s.sender() {
        Some(Sender::Plant) => "the plant".to_owned(),
        Some(Sender::Estimator) => "the estimator".to_owned(),
        Some(Sender::Controller(id)) => format!("controller {id} (pid {})", s.pid),
        None => format!("role {}", s.role),
    }
}

/// `order` with the fleet's running controllers registered (the plant, estimator and link
/// stay as they are registered in it).
fn with_registry(mut order: Supervisor, fleet: &Fleet) -> Supervisor {
    order.register_controllers(fleet.registered(order.link_pid));
    order
}

/// How long `auvctl run --await-controller` waits for the controller to join.
const OUTSIDE_TIMEOUT: Duration = Duration::from_secs(60);

/// The heartbeat `s` of a controller the fleet does not know: a controller started outside
/// the supervisor. Takes it in (event `controller_joined`, detail `<language>, pid <pid>, …`)
/// unless it is done, its id is taken, its scheme is unknown or not the one the plan awaits
/// for that id; a refusal is logged and recorded once per process (`join_refused`), and
/// returned.
fn take_in(
    fleet: &mut Fleet,
    events: &mut EventLog,
    tick: u64,
    s: &NodeStatus,
    plan: &RunPlan,
) -> Result<Result<(), String>, PipelineError> {
    if s.is_done() || !fleet.first_sight(s) {
        return Ok(Ok(()));
    }
    // A linked controller is an `auv-controller` that `auvctl join` started on its own host.
    let linked = (s.linked != 0).then(|| crate::ipc::host_text(&s.host));
    let language = if linked.is_some() { "rust".to_owned() } else { crate::process::language(s.pid) };
    let whence = linked.as_ref().map_or_else(
        || format!("pid {}, started outside auvctl", s.pid),
        |host| format!("pid {} on {host}, joined over the link", s.pid),
    );
    let kind = ControllerKind::from_code(s.scheme);
    let awaited = plan.controller(s.id).filter(|c| c.outside).map(|c| c.kind);
    let joined = match (kind, awaited) {
        (None, _) => Err(format!("sent the unknown scheme code {}", s.scheme)),
        (Some(k), Some(a)) if k != a => Err(format!("runs {} but the run awaits {} for it", k.name(), a.name())),
        (Some(k), _) => fleet.join(s.id, k, s.pid, linked.as_deref()).map(|()| k),
    };
    let name = kind.map_or("?", ControllerKind::name);
    match joined {
        Ok(k) => {
            let detail = format!("{language}, {whence}");
            tracing::info!(tick, "controller {} ({}, {detail}) joined as a standby", s.id, k.name());
            events.write(tick, "controller_joined", s.id, k.name(), &detail)?;
            Ok(Ok(()))
        }
        Err(refusal) => {
            let refusal = format!("({whence}, {language}) {refusal}");
            tracing::warn!(
                tick,
                "not taking in controller {} {refusal}; it is not registered, so the plant drops its commands: stop it",
                s.id
            );
            events.write(tick, "join_refused", s.id, name, &refusal)?;
            Ok(Err(refusal))
        }
    }
}

fn died_early(child: &ChildProcess, status: std::process::ExitStatus) -> PipelineError {
    PipelineError::ProcessDied {
        process: child.name().to_owned(),
        pid: child.pid().as_raw() as u32,
        how: format!("{} before it was ready ({})", describe_exit(status), child.log_tail()),
        tick: 0,
        log: child.log().to_path_buf(),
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
    /// The link's exit has been seen.
    link_exited: bool,
    /// Samples dropped as not from the process registered for their role.
    foreign: Foreign,
    /// Subscribers of the orders when the order was last offered ([`Supervision::offer_order`]).
    order_subscribers: usize,
    /// When the order was last offered.
    order_sent: std::time::Instant,
}

impl Supervision {
    fn new(order: Supervisor, events: EventLog) -> Self {
        Self {
            order,
            plant_tick: 0,
            plant_finished: false,
            stop_after_switch: None,
            answered: std::collections::VecDeque::with_capacity(32),
            events,
            unreplaced: None,
            estimator_exited: false,
            link_exited: false,
            foreign: Foreign::default(),
            order_subscribers: 0,
            order_sent: crate::clock::now(),
        }
    }

    /// Counts a sample on `topic` from `from` that is not the registered sender's, and names
    /// each such sender once, in the log and as an event `foreign_sample`.
    fn foreign_sample(&mut self, from: u32, topic: &str, claim: &str) -> Result<(), PipelineError> {
        if self.foreign.note(from) {
            let detail = format!("pid {from} on {topic}, claiming to be {claim}: not obeyed");
            tracing::warn!(tick = self.plant_tick, "dropped a sample of another process: {detail}");
            self.events.write(self.plant_tick, "foreign_sample", 0, "foreign", &detail)?;
        }
        Ok(())
    }

    /// Watches the loop until the plant is done, a signal arrives or a process it needs dies.
    fn supervise(
        &mut self,
        ports: &Ports,
        waitset: &WaitSet<ipc::Service>,
        procs: &mut Processes,
        plan: &RunPlan,
    ) -> Result<Ended, PipelineError> {
        loop {
            if wait(waitset, Duration::from_millis(50))? == Woke::Terminate {
                return Ok(Ended::Interrupted);
            }
            ports.offer_plan()?;
            self.offer_order(ports)?;
            self.read_samples(ports, &mut procs.fleet, plan)?;
            self.follow_switches(ports, &mut procs.fleet)?;
            if let Some(ended) = self.notice_deaths(ports, procs, plan)? {
                return Ok(ended);
            }
            self.answer_requests(ports, &mut procs.fleet)?;
        }
    }

    /// Sends the order in force again when a process subscribed to the orders since it was
    /// last sent, and at least every [`PLAN_PERIOD`]: a new subscriber (a standby starting) is
    /// given the latest order as history only when the publisher next sends, and without its
    /// registry it takes no estimate. The plant ignores an order it has seen (same generation).
    fn offer_order(&mut self, ports: &Ports) -> Result<(), PipelineError> {
        let subscribers = ports.services.supervisor()?.subscribers();
        if subscribers != self.order_subscribers || self.order_sent.elapsed() >= PLAN_PERIOD {
            ports.orders.send(self.order)?;
            self.order_sent = crate::clock::now();
            self.order_subscribers = subscribers;
        }
        Ok(())
    }

    fn read_samples(&mut self, ports: &Ports, fleet: &mut Fleet, plan: &RunPlan) -> Result<(), PipelineError> {
        let mut finished = false;
        let mut newcomers = Vec::new();
        let mut foreign = Vec::new();
        let order = self.order;
        ports.status_in.drain_from(|from, _, s: NodeStatus| {
            if !genuine_status(&order, fleet, from, &s) {
                foreign.push((from, STATUS, claim(&s)));
                return;
            }
            match s.sender() {
                Some(Sender::Plant) => finished |= s.is_done(),
                Some(Sender::Controller(id)) if !fleet.note_status(id, &s) => newcomers.push(s),
                _ => {}
            }
        })?;
        let mut joined = false;
        for s in newcomers {
            // A refusal is logged and recorded; the loop goes on without that process.
            joined |= take_in(fleet, &mut self.events, self.plant_tick, &s, plan)?.is_ok() && fleet.alive(s.id);
        }
        if joined {
            // Registered: its commands count from now on.
            self.order = with_registry(self.order, fleet);
            ports.orders.send(self.order)?;
        }
        ports.commands_in.take_from(|from, h, c| {
            if c.validate(None).is_ok() && order.is_controller(h.controller_id, from) {
                fleet.note_command(h.controller_id, h.generation, c.tick);
            }
        })?;
        let mut tick = self.plant_tick;
        ports.states_in.take_from(|from, _, s| {
            if !order.is_plant(from) {
                foreign.push((from, PLANT_STATE, "the plant".to_owned()));
                return;
            }
            tick = tick.max(s.tick);
            finished |= s.layout_version == LAYOUT_VERSION && s.flags & PlantState::FINISHED != 0;
        })?;
        self.plant_tick = tick;
        self.plant_finished |= finished;
        for (from, topic, claim) in foreign {
            self.foreign_sample(from, topic, &claim)?;
        }
        Ok(())
    }

    /// Records the plant's switches; follows a failover the plant made by itself.
    fn follow_switches(&mut self, ports: &Ports, fleet: &mut Fleet) -> Result<(), PipelineError> {
        let (mut switched, mut foreign) = (Vec::new(), Vec::new());
        let order = self.order;
        ports.switches_in.drain_from(|from, _, e: SwitchEvent| {
            if !order.is_plant(from) {
                foreign.push(from);
            } else if e.layout_version == LAYOUT_VERSION {
                switched.push(e);
            }
        })?;
        for from in foreign {
            self.foreign_sample(from, SWITCH, "the plant")?;
        }
        for e in switched {
            let detail = format!("from {} ({})", e.from, SwitchEvent::reason_name(e.reason));
            self.events.write(e.tick, "switch", e.to, fleet.scheme_name(e.to), &detail)?;
            if self.order.active_id != e.to {
                // The plant failed over by itself: follow it, so that later orders agree.
                self.order = with_registry(changed(&self.order, e.to, 0, e.reason), fleet);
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
    fn notice_deaths(
        &mut self,
        ports: &Ports,
        procs: &mut Processes,
        plan: &RunPlan,
    ) -> Result<Option<Ended>, PipelineError> {
        if self.plant_finished || procs.plant.poll().is_some() {
            return Ok(Some(Ended::Plant));
        }
        if !self.estimator_exited
            && let Some(status) = procs.estimator.poll()
        {
            self.estimator_exited = true;
            // Its normal end follows the plant's last state; anything else leaves the loop
            // without estimates.
            self.read_samples(ports, &mut procs.fleet, plan)?;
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
        for gone in procs.fleet.reap() {
            self.controller_exited(ports, &mut procs.fleet, &gone)?;
        }
        if let Some(link) = procs.link.as_mut().filter(|_| !self.link_exited)
            && let Some(status) = link.poll()
        {
            // Not the loop's end: a controller linked from elsewhere goes silent and is
            // replaced as any dead controller is; the local ones go on.
            self.link_exited = true;
            let how = link.describe_end(status);
            tracing::warn!(
                tick = self.plant_tick,
                "the link (auv-link, pid {}) {how}; linked controllers will go silent",
                link.pid()
            );
            self.events.write(
                self.plant_tick,
                "process_exited",
                0,
                "auv-link",
                &format!("pid {} {how}", link.pid()),
            )?;
        }
        Ok(None)
    }

    fn controller_exited(&mut self, ports: &Ports, fleet: &mut Fleet, gone: &Gone) -> Result<(), PipelineError> {
        let Gone { id: gone, pid, how: ref ended, success } = *gone;
        let scheme = fleet.scheme_name(gone);
        let how = format!("controller {gone} ({scheme}, pid {pid}) {ended}");
        self.events.write(self.plant_tick, "controller_exited", gone, scheme, ended)?;
        if gone != self.order.active_id {
            if self.stop_after_switch != Some(gone) && !success {
                tracing::warn!(tick = self.plant_tick, "standby {how}");
            } else {
                tracing::info!(tick = self.plant_tick, "{how}");
            }
            return Ok(());
        }
        match fleet.healthy_standby(gone, self.plant_tick) {
            Some(to) => {
                tracing::warn!(tick = self.plant_tick, "the active {how}; failing over to controller {to}");
                self.order = with_registry(changed(&self.order, to, 0, SwitchEvent::FAILOVER), fleet);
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
            let outcome = Request::decode(&request).and_then(|r| self.carry_out(&r, ports, fleet).map(|m| (r, m)));
            match outcome {
                Ok((decoded, message)) => {
                    answer.set_message(&message);
                    if decoded != Request::List {
                        let scheme = fleet.scheme_name(decoded.id());
                        self.events.write(self.plant_tick, decoded.event_name(), decoded.id(), scheme, &message)?;
                    }
                }
                Err(refusal) => {
                    answer.status = 1;
                    answer.set_message(&refusal);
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

    /// Decides `request` and does what it takes; `Ok` holds the reply, `Err` the reason for
    /// refusing (nothing changed then).
    fn carry_out(&mut self, request: &Request, ports: &Ports, fleet: &mut Fleet) -> Result<String, String> {
        let send = |order: Supervisor| ports.orders.send(order).map_err(|e| format!("cannot publish the order: {e}"));
        match decide(request, fleet, &self.order, self.plant_tick)? {
            Action::List { reply } => Ok(reply),
            Action::Start { id, kind } => {
                let pid = fleet.start(id, kind)?;
                // Registered before it can send: its commands count from its first.
                self.order = with_registry(self.order, fleet);
                send(self.order)?;
                Ok(format!(
                    "started controller {id} ({}, pid {pid}) as a standby; it answers from the next estimate",
                    kind.name()
                ))
            }
            Action::Order { order, reply } => {
                let order = with_registry(order, fleet);
                send(order)?;
                self.order = order;
                Ok(reply)
            }
            Action::StopStandby { id } => {
                fleet.terminate(id);
                Ok(format!("stopping standby controller {id}"))
            }
            Action::FailoverThenStop { order, stop, reply } => {
                let order = with_registry(order, fleet);
                send(order)?;
                self.order = order;
                self.stop_after_switch = Some(stop);
                Ok(reply)
            }
        }
    }
}

/// Runs the closed loop of `plan` as separate processes; returns its summary (also in
/// `summary.json`).
///
/// The run directory is locked for the whole run ([`crate::record::lock::DirLock`]): a second run on it is
/// refused before anything is touched. Every way the loop can end has its error (and so its
/// exit code, [`crate::exit`]): a stopping signal, a process that died, no command for
/// `max_misses` ticks, a diverged plant state.
pub fn run(plan: &RunPlan, options: &SupervisorOptions) -> Result<RunSummary, PipelineError> {
    check_readers(plan.wait_for_readers, options.link.is_some())?;
    check_budget(plan)?;
    // Refuses a runtime directory of another user before anything is written.
    plan.domain.iceoryx_config()?;
    if let Some(link) = &options.link {
        super::linking::check_link_built(&options.bin_dir)?;
        link.check_plan_fits(plan)?;
    }
    let _lock = prepare_directory(&plan.run_dir, options.force)?;
    // Room for the events that say how the run ended, should the disk fill meanwhile; given
    // back however the run ends.
    crate::record::reserve::hold(&super::run_dir::reserve_path(&plan.run_dir, "auvctl"));
    let _reserve = ReleaseOnDrop;
    write_run_files(plan, options)?;
    super::run_dir::clean_stale_domains();
    // Removes the domain's files however the run ends (declared before the ports: dropped after).
    let domain_files = DomainFiles(plan.domain.clone());

    let ports = Ports::open(&plan.domain, options.link.as_ref().map(|_| plan.to_toml()))?;
    let (order, mut events) = open_loop(plan, &ports)?;
    let spawned = crate::clock::now();
    let mut procs = Processes::start(plan, options, &mut events)?;
    let looped = drive(plan, options.link.as_ref(), &ports, &mut procs, (order, events, spawned))?;
    // The supervisor's own ports go before the domain's files.
    drop(ports);
    drop(domain_files);
    finish_run(plan, looped, &procs)
}

/// Gives this process's reserve back when dropped ([`crate::record::reserve`]).
struct ReleaseOnDrop;

impl Drop for ReleaseOnDrop {
    fn drop(&mut self) {
        crate::record::reserve::release();
    }
}

/// A loop driven to its end ([`drive`]): how it ended, what the supervisor saw, the plant's
/// exit, and (start-up, ticking) times.
pub(super) struct Looped {
    ended: Ended,
    supervision: Supervision,
    plant_exit: std::process::ExitStatus,
    timing: (Duration, Duration),
}

/// Holds the loop (the WAIT order, which a process that subscribes later finds as the topic's
/// history) and opens its event log.
pub(super) fn open_loop(plan: &RunPlan, ports: &Ports) -> Result<(Supervisor, EventLog), PipelineError> {
    let order = Supervisor {
        layout_version: LAYOUT_VERSION,
        mode: Supervisor::WAIT,
        active_id: plan.active().id,
        generation: 1,
        ticks: plan.config.scenario.ticks,
        effective_tick: 0,
        reason: SwitchEvent::MANUAL,
        // Registered from the start: until the processes are (at RUN), nobody's samples count.
        registry: 1,
        ..Supervisor::default()
    };
    ports.orders.send(order)?;
    Ok((order, EventLog::create(&plan.run_dir.join("events.jsonl"))?))
}

/// Drives started processes through one loop: until they are ready, RUN, the supervision, STOP,
/// and the end of every process (or of its loop, for one that serves loops).
pub(super) fn drive(
    plan: &RunPlan,
    link: Option<&LinkOptions>,
    ports: &Ports,
    procs: &mut Processes,
    (order, mut events, spawned): (Supervisor, EventLog, std::time::Instant),
) -> Result<Looped, PipelineError> {
    let waitset = new_waitset()?;
    let _status_guard = attach(&waitset, ports.status_in.listener())?;
    let _switch_guard = attach(&waitset, ports.switches_in.listener())?;
    let _request_guard = attach(&waitset, ports.requests_in.listener())?;
    // The processes registered before they are waited for: their heartbeats are checked
    // against it, and the plant holds it from its first order.
    let order = procs.register(order);
    ports.orders.send(order)?;
    procs.await_ready(ports, &waitset, plan, link, (&order, &mut events))?;
    // Subscribers of the loop's own on auv/estimate: the local controllers and the link.
    let own = procs.fleet.running().len() - procs.fleet.linked() + usize::from(procs.link.is_some());
    wait_for_readers(&ports.services, plan.wait_for_readers, own, &waitset, &plan.run_dir)?;
    let started = crate::clock::now();
    let order = procs.register(Supervisor { mode: Supervisor::RUN, generation: order.generation + 1, ..order });
    ports.orders.send(order)?;
    let mut supervision = Supervision::new(order, events);
    let ended = supervision.supervise(ports, &waitset, procs, plan)?;
    let order = supervision.order;
    ports.orders.send(Supervisor { mode: Supervisor::STOP, generation: order.generation + 1, ..order })?;
    let plant_exit = procs.stop_all();
    Ok(Looped { ended, supervision, plant_exit, timing: (started - spawned, started.elapsed()) })
}

/// Concludes a loop from its files: its error, or its summary (written to `summary.json`).
pub(super) fn finish_run(plan: &RunPlan, looped: Looped, procs: &Processes) -> Result<RunSummary, PipelineError> {
    write_missing_distributions(&plan.run_dir);
    let Looped { ended, mut supervision, plant_exit, timing } = looped;
    let concluded = conclude(plan, ended, &supervision, procs, plant_exit);
    // How the loop ended, as the last event (on a full disk the reserve makes room for it);
    // a failure to record it does not hide the loop's own outcome.
    let detail = match &concluded {
        Ok(_) => "finished".to_owned(),
        Err(e) => crate::exit::error_chain(e),
    };
    if let Ok(report) = &concluded
        && report.foreign_samples > 0
    {
        let detail = format!(
            "the plant dropped {} samples of other processes than the loop's (pids {:?})",
            report.foreign_samples, report.foreign_senders
        );
        supervision.events.write(supervision.plant_tick, "foreign_sample", 0, "foreign", &detail)?;
    }
    let exit = concluded.as_ref().err().map_or(crate::exit::Exit::Finished, PipelineError::exit);
    let noted =
        supervision.events.write(supervision.plant_tick, "loop_ended", u32::from(exit.code()), "auvctl", &detail);
    let report = concluded?;
    noted?;
    let summary = summarize_run(plan, &report, timing, supervision.foreign.count)?;
    let path = plan.run_dir.join("summary.json");
    let json = crate::record::to_json_pretty(&summary);
    fs::write(&path, json + "\n").map_err(file_error(path))?;
    Ok(summary)
}

/// The `.hgrm` of every latency log that has none (a controller in another language writes
/// only its `.hlog`): every process of the loop has ended by now. An unreadable log is an
/// outside process's, not the run's failure: warned about, and left as it is.
fn write_missing_distributions(run_dir: &Path) {
    let latency = run_dir.join("latency");
    match crate::record::latency::write_missing_distributions(&latency) {
        Ok((_, unreadable)) => {
            for why in unreadable {
                tracing::warn!("no .hgrm for a latency log that does not decode: {why}");
            }
        }
        Err(e) => tracing::warn!("writing the .hgrm of {}: {e}", latency.display()),
    }
}

/// Writes what the processes read (the plan, the configuration, the domain's iceoryx2
/// settings) and announces the domain.
pub(super) fn write_run_files(plan: &RunPlan, options: &SupervisorOptions) -> Result<(), PipelineError> {
    let out = &plan.run_dir;
    let config_path = out.join("config.toml");
    fs::write(&config_path, crate::record::to_toml(&plan.config)).map_err(file_error(config_path))?;
    plan.write(&out.join(PLAN_FILE))?;
    let iox_path = out.join("config/iceoryx2.toml");
    // Whole or not at all: readers poll for this file and parse it as soon as it exists.
    crate::record::whole::write_whole(&iox_path, plan.domain.iceoryx_toml().as_bytes())
        .map_err(file_error(iox_path))?;
    if options.announce {
        let domain = &plan.domain;
        eprintln!(
            "auvctl: iceoryx2 domain {} (prefix {}, root {}); outside readers: --run {} (config/iceoryx2.toml)",
            domain.name(),
            domain.prefix(),
            domain.root_path().display(),
            out.display()
        );
    }
    Ok(())
}

/// A process's death, named: the estimator's exit after its estimate became non-finite is
/// [`PipelineError::EstimateDiverged`] (it leaves a record saying so), any other stays as it is.
fn named_death(error: PipelineError, out: &Path) -> PipelineError {
    match &error {
        PipelineError::ProcessDied { process, .. } if process == "auv-estimator" => {
            read_estimate_diverged(out).map_or(error, PipelineError::EstimateDiverged)
        }
        _ => error,
    }
}

/// How the run ended, as an error for every end but a finished one; the plant's report then.
fn conclude(
    plan: &RunPlan,
    ended: Ended,
    supervision: &Supervision,
    procs: &Processes,
    plant_exit: std::process::ExitStatus,
) -> Result<PlantReport, PipelineError> {
    let out = &plan.run_dir;
    let report = read_plant_report(out);
    match ended {
        Ended::Interrupted => return Err(interrupted(report.as_ref().map_or(0, |r| r.ticks), out)),
        Ended::Died(error) => return Err(named_death(error, out)),
        Ended::Plant => {}
    }
    let Some(report) = report else {
        return Err(PipelineError::ProcessDied {
            process: "auv-plant".into(),
            pid: procs.plant.pid().as_raw() as u32,
            how: procs.plant.describe_end(plant_exit),
            tick: supervision.plant_tick,
            log: procs.plant.log().to_path_buf(),
        });
    };
    match &report.outcome {
        PlantOutcome::Finished => Ok(report),
        PlantOutcome::Stopped { by } => Err(PipelineError::Interrupted {
            by: format!("{by} (to auv-plant)"),
            ticks: report.ticks,
            dir: out.clone(),
        }),
        PlantOutcome::NoCommand { controller, ticks, tick, estimator_silent } => Err(PipelineError::NoCommand {
            controller: *controller,
            ticks: *ticks,
            tick: *tick,
            estimator_silent: *estimator_silent,
            cause: supervision.unreplaced.clone(),
        }),
        PlantOutcome::Diverged(d) => Err(PipelineError::Diverged(*d)),
    }
}

/// The rows of `trajectory.csv`, and the active controller's exact compute and solver times
/// (ns) from `timing.csv`: what a run's summary is computed from.
type RecordedTicks = (Vec<TrajectoryRow>, Vec<u64>, Vec<u64>);

/// Reads [`RecordedTicks`] from the run directory.
fn recorded_ticks(plan: &RunPlan) -> Result<RecordedTicks, PipelineError> {
    let out = &plan.run_dir;
    let rows = read_trajectory_file(&out.join("trajectory.csv"))?;
    let timing_path = out.join("timing.csv");
    let timing = fs::File::open(&timing_path).map_err(file_error(timing_path.clone()))?;
    let timing = read_timing(timing).map_err(|e| e.in_file(&timing_path))?;
    let active = plan.active().id;
    let own = timing.iter().filter(|r| r.controller == active);
    let (compute, solve) = own.map(|r| (r.compute_ns, r.solve_ns)).unzip();
    Ok((rows, compute, solve))
}

/// The summary of a loop that diverged (`error` is [`PipelineError::Diverged`] or
/// [`PipelineError::EstimateDiverged`]), written to its `summary.json`: the metrics of the
/// ticks on disk before it, the final error that of the state after them (the plant's report),
/// and the reason in `diverged`. For experiments that count a divergence as an outcome rather
/// than an error.
pub fn record_divergence(plan: &RunPlan, error: &PipelineError) -> Result<RunSummary, PipelineError> {
    let out = &plan.run_dir;
    let (rows, compute, solve) = recorded_ticks(plan)?;
    // x(K) after the last recorded row: the plant's, which it reports when it is stopped.
    let last = read_plant_report(out)
        .map(|report| report.final_state.into())
        .unwrap_or_else(|| rows.last().map_or_else(|| plan.config.initial_state(), |r| r.state));
    let mut summary = run_summary(&plan.config, plan.scheme, plan.seed, &rows, &last, (&compute, &solve));
    summary.diverged = Some(crate::exit::error_chain(error));
    if let Some(outcome) = &mut summary.outcome {
        (outcome.diverged, outcome.success) = (true, false);
    }
    let path = out.join("summary.json");
    let json = crate::record::to_json_pretty(&summary);
    fs::write(&path, json + "\n").map_err(file_error(path))?;
    Ok(summary)
}

/// How long `--wait-for-readers` waits.
const READERS_TIMEOUT: Duration = Duration::from_secs(60);

/// Holds tick 0 until `readers` outside subscribers are on both the state and the estimate
/// topic, so that they see every tick. Our own subscribers are known: the state topic has
/// this supervisor's and the estimator's, the estimate topic the plant's and `controllers`
/// more (one per controller on this host, and the link's if there is one).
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
    let limit = crate::clock::now() + READERS_TIMEOUT;
    loop {
        let (states, estimates) = (services.plant_state()?.subscribers(), services.estimate()?.subscribers());
        if states >= state_needed && estimates >= estimate_needed {
            return Ok(());
        }
        if crate::clock::now() > limit {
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

/// Builds the run's summary from its files: metrics from `trajectory.csv`, exact compute
/// times from `timing.csv`, latency percentiles from the `.hlog` files.
fn summarize_run(
    plan: &RunPlan,
    report: &PlantReport,
    (startup, wall): (Duration, Duration),
    supervisor_foreign: u64,
) -> Result<RunSummary, PipelineError> {
    let out = &plan.run_dir;
    let (rows, compute, solve) = recorded_ticks(plan)?;
    let latency = out.join("latency");
    let mut controllers = Vec::new();
    for entry in fs::read_dir(&latency).map_err(file_error(latency.clone()))?.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let Some(number) = name.strip_prefix("controller-").and_then(|n| n.strip_suffix(".compute.hlog")) else {
            continue;
        };
        let Ok(id) = number.parse::<u32>() else { continue };
        let scheme = plan.controller(id).map_or_else(|| scheme_from_log(out, id), |c| c.kind.name().to_owned());
        controllers.push(ControllerLatency {
            id,
            scheme,
            compute_us: hdr_summary(&latency.join(format!("controller-{id}.compute.hlog"))),
            solve_us: hdr_summary(&latency.join(format!("controller-{id}.solve.hlog"))),
            prepare_us: Some(latency.join(format!("controller-{id}.prepare.hlog")))
                .filter(|p| p.exists())
                .map(|p| hdr_summary(&p)),
        });
    }
    controllers.sort_by_key(|c| c.id);
    let mut summary =
        run_summary(&plan.config, plan.scheme, plan.seed, &rows, &report.final_state.into(), (&compute, &solve));
    summary.ticks = report.ticks;
    summary.swaps = Some(report.swaps.clone());
    summary.missed_ticks = Some(report.misses);
    summary.pipeline = Some(PipelineSummary {
        clock: plan.clock.name().to_owned(),
        period_ms: match plan.clock {
            Clock::Realtime { period, .. } => Some(period.as_secs_f64() * 1e3),
            Clock::Lockstep { .. } => None,
        },
        startup_s: startup.as_secs_f64(),
        wall_time_s: wall.as_secs_f64(),
        rejected_commands: report.rejected,
        late_commands: report.late,
        covered_ticks: report.covered,
        lost_ticks: report.lost,
        foreign_samples: report.foreign_samples + supervisor_foreign,
        loop_latency_us: hdr_summary(&latency.join("plant.loop.hlog")),
        estimator_us: hdr_summary(&latency.join("estimator.hlog")),
        controllers,
    });
    Ok(summary)
}
