//! The plant process: the truth simulation and the clock of the loop. It writes the run's
//! `trajectory.csv`, `timing.csv`, `run.log` and `latency/plant.loop.*`.

use super::{ParentWatch, PipelineError, Role, RoleId, StatusReporter, interruption};
use crate::control::fallback::decode_status;
use crate::control::{Fallback, SolveStatus};
use crate::ipc::senders::Trust;
use crate::ipc::services::COMMAND;
use crate::ipc::waiting::{Waiter, attach, new_waitset, sleep_until, wait};
use crate::ipc::{
    Command, CommandHeader, Estimate, Inbox, IpcError, LAYOUT_VERSION, NodeStatus, Outbox, PlantState, Reader,
    Rejection, RunningTimeout, Services, Supervisor, SwitchEvent,
};
use crate::model::Diverged;
use crate::model::{InputVector, StateVector};
use crate::plan::{Clock, RunPlan};
use crate::record::file_error;
use crate::record::latency::LatencyRecorder;
use crate::record::plant_report::{PlantOutcome, PlantReport, SwapRecord};
use crate::record::run_log::{CommandLog, FORMAT_VERSION, LogHeader, MAGIC, RunLogWriter, TickLog};
use crate::record::whole::WholeRecords;
use crate::record::{TimingRow, TimingWriter, TrajectoryRow, TrajectoryWriter};
use crate::sim::VehicleSimulator;
use iceoryx2::prelude::ipc;
use iceoryx2::waitset::WaitSet;
use std::fs::{self, File};
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Which command the plant applies at a tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Choice {
    /// The active controller's.
    Active(Command),
    /// The active one had none in time; the first (lowest-id) standby's covers this tick.
    Covered {
        /// The standby.
        by: u32,
        /// Its command.
        command: Command,
    },
    /// The active one has had none for [`FAILOVER_AFTER`] ticks running (the standby that
    /// covered them becomes active), or its commands came from its fallback chain for the
    /// configured number of ticks running (the first standby that solved takes over).
    Failover {
        /// The controller that stopped answering or kept falling back.
        from: u32,
        /// The standby taking over.
        to: u32,
        /// Its command.
        command: Command,
        /// The first tick it covered (the failover's tick).
        since: u64,
        /// [`SwitchEvent::FAILOVER`] or [`SwitchEvent::FALLBACK`].
        reason: u32,
    },
    /// Nobody answered: hold τ(k−1).
    Hold,
}

/// Consecutive ticks a standby covers for a silent active controller before it takes over
/// for good. One late tick (a scheduling stall) is covered, not a reason to switch schemes;
/// three in a row (12 % of a second at Ts = 0.2 s, or a dead process) are.
pub const FAILOVER_AFTER: u64 = 3;

/// Whose commands the plant applies: the swaps planned at start (`--swap-at`), the
/// supervisor's orders (effective from a given tick, newest generation wins) and the plant's
/// own covering and failovers.
#[derive(Debug, Clone, PartialEq)]
pub struct Selection {
    active: u32,
    generation: u32,
    pending: Option<Supervisor>,
    /// Planned (tick, id) swaps, in tick order. The plant holds them itself so that a
    /// lockstep run switches at exactly that tick however fast it runs.
    planned: std::collections::VecDeque<(u64, u32)>,
    covering: Option<(u32, u64, u64)>,
    /// The first tick the active controller's commands applied to.
    since: u64,
    /// M: consecutive fallback commands of the active controller that make a standby take over.
    fallback_limit: u64,
    /// Consecutive ticks the active controller's command came from a fallback.
    falling_back: u64,
}

impl Selection {
    /// Starts with the order that started the run and the planned (tick, id) swaps.
    pub fn new(start: &Supervisor, planned: &[(u64, u32)]) -> Self {
        let mut planned = planned.to_vec();
        planned.sort_by_key(|&(tick, _)| tick);
        Self {
            active: start.active_id,
            generation: start.generation,
            pending: None,
            planned: planned.into(),
            covering: None,
            since: 0,
            fallback_limit: u64::MAX,
            falling_back: 0,
        }
    }

    /// Fails over to a standby once the active controller's commands have come from its
    /// fallback chain for `ticks` ticks running (`mpc.failover_after_fallbacks`).
    pub fn with_fallback_failover(mut self, ticks: u64) -> Self {
        self.fallback_limit = ticks.max(1);
        self
    }

    /// The active id.
    pub fn active(&self) -> u32 {
        self.active
    }

    /// The first tick the active controller applies to: its commands for earlier ticks were
    /// a standby's, never late.
    pub fn active_since(&self) -> u64 {
        self.since
    }

    /// Takes an order into account if it is newer than the last one seen.
    pub fn order(&mut self, order: &Supervisor) {
        if order.generation > self.generation {
            self.generation = order.generation;
            // A newer order naming the current active controller cancels a pending swap.
            self.pending = (order.active_id != self.active).then_some(*order);
        }
    }

    /// Makes a pending order effective at tick k; returns (from, to, reason, first tick) if
    /// the active controller changed. The first tick is earlier than k when the new
    /// controller has been covering for the old one since then.
    pub fn advance_to(&mut self, tick: u64) -> Option<(u32, u32, u32, u64)> {
        let (to, reason) = if let Some(order) = self.pending.filter(|o| o.effective_tick <= tick) {
            self.pending = None;
            (order.active_id, order.reason)
        } else {
            let mut to = None;
            while let Some(&(_, id)) = self.planned.front().filter(|&&(at, _)| at <= tick) {
                self.planned.pop_front();
                to = Some(id);
            }
            (to.filter(|&id| id != self.active)?, SwitchEvent::MANUAL)
        };
        let from = std::mem::replace(&mut self.active, to);
        self.falling_back = 0;
        let since = match self.covering.take() {
            Some((by, first, _)) if by == to => first,
            _ => tick,
        };
        self.since = since;
        Some((from, to, reason, since))
    }

    /// The command for tick `tick` among the valid `received` (controller id, command) pairs.
    pub fn choose(&mut self, tick: u64, received: &[(u32, Command)]) -> Choice {
        let fell_back = |c: &Command| decode_status(c.status).is_none_or(|(_, f)| f != Fallback::None);
        if let Some((_, c)) = received.iter().find(|(id, _)| *id == self.active) {
            self.covering = None;
            self.falling_back = if fell_back(c) { self.falling_back + 1 } else { 0 };
            if self.falling_back >= self.fallback_limit
                && let Some(&(to, command)) =
                    received.iter().filter(|(id, c)| *id != self.active && !fell_back(c)).min_by_key(|(id, _)| *id)
            {
                let from = std::mem::replace(&mut self.active, to);
                self.falling_back = 0;
                self.since = tick;
                return Choice::Failover { from, to, command, since: tick, reason: SwitchEvent::FALLBACK };
            }
            return Choice::Active(*c);
        }
        let Some(&(by, command)) = received.iter().filter(|(id, _)| *id != self.active).min_by_key(|(id, _)| *id)
        else {
            self.covering = None;
            return Choice::Hold;
        };
        let (first, count) = match self.covering {
            Some((same, first, count)) if same == by => (first, count + 1),
            _ => (tick, 1),
        };
        if count >= FAILOVER_AFTER {
            self.covering = None;
            self.falling_back = 0;
            let from = std::mem::replace(&mut self.active, by);
            self.since = first;
            return Choice::Failover { from, to: by, command, since: first, reason: SwitchEvent::FAILOVER };
        }
        self.covering = Some((by, first, count));
        Choice::Covered { by, command }
    }
}

/// The `timing.csv` row of a command (every valid command, applied or not, late or not).
fn timing_row(tick: u64, controller: u32, c: &Command) -> TimingRow {
    TimingRow { tick, controller, compute_ns: c.compute_ns, solve_ns: c.solve_ns }
}

fn elapsed_ns(since: Instant) -> u64 {
    u64::try_from(since.elapsed().as_nanos()).unwrap_or(u64::MAX)
}

/// Returns early from a tick step with the stop it came to.
macro_rules! proceed {
    ($step:expr) => {
        if let ControlFlow::Break(stop) = $step? {
            return Ok(ControlFlow::Break(stop));
        }
    };
}

/// What a step of the loop returns: go on, or the reason to stop; `Err` for a failure.
type Step = Result<ControlFlow<Stop>, PipelineError>;

/// Why the plant's loop stopped before its last tick.
#[derive(Debug, Clone, PartialEq)]
enum Stop {
    /// A stopping signal, the supervisor's STOP, or the parent's exit (the text says which).
    Asked(String),
    /// `max_misses` consecutive ticks without a command.
    NoCommand {
        /// The active controller.
        controller: u32,
        /// Consecutive misses.
        ticks: u64,
        /// The tick it stopped at.
        tick: u64,
        /// No estimate came for those ticks either: the estimator stopped first.
        estimator_silent: bool,
    },
    /// x(k) became non-finite.
    Diverged(Diverged),
}

/// The files the plant writes, with errors that name them.
struct Files {
    dir: PathBuf,
    // Whole records: a failed write (a full disk) leaves no half row for a reader.
    trajectory: TrajectoryWriter<WholeRecords>,
    timing: TimingWriter<WholeRecords>,
    log: RunLogWriter<WholeRecords>,
    loop_latency: LatencyRecorder,
}

impl Files {
    fn create(options: &RunPlan) -> Result<Self, PipelineError> {
        let dir = &options.run_dir;
        fs::create_dir_all(dir.join("latency")).map_err(file_error(dir.join("latency")))?;
        let open = |name: &str| {
            let path = dir.join(name);
            File::create(&path).and_then(WholeRecords::new).map_err(file_error(path))
        };
        let header = LogHeader {
            magic: MAGIC,
            format_version: FORMAT_VERSION,
            seed: options.seed,
            clock: options.clock.name().to_owned(),
            config_toml: toml::to_string(&options.config).unwrap_or_default(),
        };
        Ok(Self {
            dir: dir.clone(),
            trajectory: TrajectoryWriter::new(open("trajectory.csv")?)
                .map_err(file_error(dir.join("trajectory.csv")))?,
            timing: TimingWriter::new(open("timing.csv")?).map_err(file_error(dir.join("timing.csv")))?,
            log: RunLogWriter::new(open("run.log")?, &header).map_err(file_error(dir.join("run.log")))?,
            loop_latency: LatencyRecorder::create(&dir.join("latency"), "plant.loop", Duration::from_secs(1))
                .map_err(file_error(dir.join("latency")))?,
        })
    }

    /// An error naming `name` in the run directory (the path is built only on a failure).
    fn error(dir: &Path, name: &str) -> impl FnOnce(std::io::Error) -> PipelineError {
        let path = dir.join(name);
        move |e| file_error(path)(e).into()
    }

    fn write_tick(&mut self, row: &TrajectoryRow, log: &TickLog) -> Result<(), PipelineError> {
        self.trajectory.write(row).map_err(|e| Self::error(&self.dir, "trajectory.csv")(e))?;
        self.log.append(log).map_err(|e| Self::error(&self.dir, "run.log")(e))
    }

    /// Closes the latency interval if due, and writes the `.hgrm` too if `dump`.
    fn roll_latency(&mut self, dump: bool) -> Result<(), PipelineError> {
        let result = if dump { self.loop_latency.flush() } else { self.loop_latency.roll_if_due() };
        result.map_err(|e| Self::error(&self.dir, "latency")(e))
    }
}

/// The plant's ports: opened once per process and kept from loop to loop by a process serving
/// loops (creating a port costs ~0.3–0.6 ms: it connects to every port of its peers).
pub struct Ports {
    state_out: Outbox<PlantState>,
    switch_out: Outbox<SwitchEvent>,
    commands: Inbox<Command, CommandHeader>,
    /// Read after each tick's command, never waited for.
    estimates: Reader<Estimate>,
    supervisor: Inbox<Supervisor>,
}

impl Ports {
    /// Opens them on `services`.
    pub fn open(services: &Services) -> Result<Self, PipelineError> {
        Ok(Self {
            state_out: services.plant_state()?.outbox()?,
            switch_out: services.switch()?.outbox()?,
            commands: services.command()?.inbox()?,
            estimates: services.estimate()?.reader()?,
            supervisor: services.supervisor()?.inbox()?,
        })
    }

    /// Drops what an earlier loop left in the inputs (its last orders and commands): every
    /// process of that loop had ended it before this one began, so nothing more of it comes.
    /// Their orders' registry is taken into `trust`, not their STOP (it is that loop's).
    fn forget_earlier_loops(&self, trust: &mut Trust) -> Result<(), IpcError> {
        self.commands.drain(|_, _| {})?;
        self.estimates.take(|_, _| {})?;
        self.supervisor.drain_from(|from, _, s| {
            trust.order(from, &s);
        })
    }

    /// Takes the supervisor's orders (only its: `trust`) into `selection`; true if one of
    /// them is STOP. A switch to a controller the order does not register is refused.
    fn follow_orders(&self, selection: &mut Selection, trust: &mut Trust) -> Result<bool, IpcError> {
        let mut stop = false;
        self.supervisor.take_from(|from, _, s: Supervisor| {
            if !trust.order(from, &s) || s.layout_version != LAYOUT_VERSION {
                return;
            }
            stop |= s.mode == Supervisor::STOP;
            if admissible(&s) {
                selection.order(&s);
            }
        })?;
        Ok(stop)
    }

    /// Publishes x(k) with τ(k−1) and who sent it.
    fn publish(&self, vehicle: &VehicleSimulator, ts: f64, applied_by: u32, flags: u32) -> Result<(), IpcError> {
        let tick = vehicle.tick();
        self.state_out.send(PlantState {
            layout_version: LAYOUT_VERSION,
            flags,
            tick,
            time: tick as f64 * ts,
            state: (*vehicle.state()).into(),
            applied: (*vehicle.applied()).into(),
            applied_by,
            padding: 0,
        })
    }
}

/// Whether order `s`, a RUN, names an active controller it registers (or registers nobody: a
/// loop driven by hand); a switch to an id the loop does not have is refused, and logged. A
/// WAIT or STOP makes nobody active.
fn admissible(s: &Supervisor) -> bool {
    let registered = s.mode != Supervisor::RUN || s.registry == 0 || s.controller_pid(s.active_id).is_some();
    if !registered {
        tracing::warn!(
            "refused the order to make controller {} active: the order registers no such controller",
            s.active_id
        );
    }
    registered
}

/// Waits for the supervisor's RUN order and returns it; `Err` with the reason if told to stop
/// first.
fn await_start(
    ports: &Ports,
    waitset: &WaitSet<ipc::Service>,
    (status, trust): (&mut StatusReporter, &mut Trust),
    parent: &ParentWatch,
) -> Result<Result<Supervisor, String>, PipelineError> {
    let mut orders = Supervisor::default();
    loop {
        ports.supervisor.drain_from(|from, _, s| {
            // A RUN must name a registered controller.
            if trust.order(from, &s) && s.layout_version == LAYOUT_VERSION && admissible(&s) {
                orders = s;
            }
        })?;
        match orders.mode {
            Supervisor::RUN => return Ok(Ok(orders)),
            Supervisor::STOP => return Ok(Err("the supervisor's STOP before the start".into())),
            _ => {}
        }
        if let Some(why) = interruption(wait(waitset, Duration::from_millis(200))?, parent) {
            return Ok(Err(why));
        }
        status.heartbeat()?;
    }
}

/// When tick k's command must be in hand.
enum TickDeadline {
    /// Lockstep: a timeout that a pause of the plant does not use up.
    Running(RunningTimeout),
    /// Realtime: the slot's start plus the deadline.
    At(Instant),
}

impl TickDeadline {
    fn remaining(&mut self) -> Duration {
        match self {
            TickDeadline::Running(t) => t.remaining(),
            TickDeadline::At(at) => at.saturating_duration_since(crate::clock::now()),
        }
    }
}

/// Tick k as decided: what is applied and what is recorded beside it.
struct Decided {
    estimate: StateVector,
    command: InputVector,
    controller: u32,
    iterations: u32,
    status: SolveStatus,
    fallback: Fallback,
    missed: bool,
    lost: bool,
    latency: Option<u64>,
    published_ns: u64,
    applied_ns: u64,
}

/// The closed loop as the plant runs it, tick by tick: wait for the slot (realtime), publish
/// x(k), collect the commands, choose one, apply it, record the tick.
struct PlantLoop<'a> {
    options: &'a RunPlan,
    ports: &'a Ports,
    /// Waits for the commands: due as soon as x(k) is published.
    waiter: Waiter<'a>,
    role: Role<'a>,
    selection: Selection,
    vehicle: VehicleSimulator,
    files: Files,
    report: PlantReport,
    /// The controller whose command was applied last (0 before any).
    applied_by: u32,
    /// Ticks in a row whose state was published but for which no command came.
    consecutive_misses: u64,
    /// Ticks in a row whose state was published but whose estimate did not come by the time
    /// the tick was decided: when the commands stop too, the estimator is the first stage
    /// that stopped, and the stop names it rather than the controller.
    consecutive_without_estimate: u64,
    /// Tick k's valid commands that came in time: (controller id, command).
    received: Vec<(u32, Command)>,
    /// Whose orders and commands count.
    trust: Trust,
}

impl PlantLoop<'_> {
    /// Runs ticks 0 … `ticks` − 1.
    fn run(&mut self, ticks: u64) -> Step {
        let schedule_start = crate::clock::now();
        for k in 0..ticks {
            let deadline = match self.options.clock {
                Clock::Lockstep { timeout, .. } => TickDeadline::Running(RunningTimeout::new(timeout)),
                Clock::Realtime { period, deadline, .. } => {
                    let slot = schedule_start + period.mul_f64(k as f64);
                    proceed!(self.sleep_until(slot));
                    if crate::clock::now() >= slot + deadline {
                        // The plant itself was paused (SIGSTOP, Ctrl-Z) or starved past this
                        // tick's deadline: the tick is lost and τ is held over it; nobody is
                        // asked for a command that could no longer be applied in time.
                        proceed!(self.record_lost());
                        continue;
                    }
                    TickDeadline::At(slot + deadline)
                }
            };
            proceed!(self.tick(k, deadline));
        }
        Ok(ControlFlow::Continue(()))
    }

    /// Realtime: sleeps until `slot`, following orders meanwhile.
    fn sleep_until(&mut self, slot: Instant) -> Step {
        let (ports, selection, parent, trust) = (self.ports, &mut self.selection, &self.role.parent, &mut self.trust);
        let mut asked = None;
        let woke = sleep_until(self.role.services.node(), slot, Duration::from_millis(50), || {
            if parent.orphaned() {
                asked = Some("its parent (auvctl) is gone".to_owned());
            } else if ports.follow_orders(selection, trust)? {
                asked = Some("the supervisor's STOP".to_owned());
            }
            Ok(asked.is_some())
        })?;
        Ok(match asked.or_else(|| interruption(woke, parent)) {
            Some(why) => ControlFlow::Break(Stop::Asked(why)),
            None => ControlFlow::Continue(()),
        })
    }

    /// Publishes x(k), collects the commands, applies one and records the tick.
    fn tick(&mut self, k: u64, deadline: TickDeadline) -> Step {
        self.ports.publish(&self.vehicle, self.options.config.scenario.ts, self.applied_by, 0)?;
        let published = crate::clock::now();
        let published_ns = crate::clock::wall_ns();
        let mut deadline = deadline;
        let (latency, stop) = self.collect(k, &mut deadline, published)?;
        let active_in_hand = latency.is_some();
        if let Some(why) = &stop
            && !active_in_hand
        {
            // Stopped before the tick was decided: it is not recorded, so that an interrupted
            // run's last row is a real one rather than a held τ.
            return Ok(ControlFlow::Break(Stop::Asked(why.clone())));
        }
        let estimate = self.latest_estimate(k, !self.received.is_empty(), &mut deadline)?;
        if estimate.iter().all(|v| v.is_finite()) {
            self.consecutive_without_estimate = 0;
        } else {
            self.consecutive_without_estimate += 1;
        }
        let applied_ns = crate::clock::wall_ns();
        let previous = *self.vehicle.applied();
        let decided = match self.choose(k)? {
            Some((c, id)) => {
                if let Some(latency) = latency.filter(|_| id == self.selection.active()) {
                    self.files.loop_latency.record(latency);
                }
                self.consecutive_misses = 0;
                // Validated on receipt: the code decodes.
                let (status, fallback) =
                    decode_status(c.status).unwrap_or((SolveStatus::NumericalError, Fallback::None));
                Decided {
                    estimate,
                    command: InputVector::from(c.tau),
                    controller: id,
                    iterations: c.iterations,
                    status,
                    fallback,
                    missed: false,
                    lost: false,
                    latency,
                    published_ns,
                    applied_ns,
                }
            }
            None => {
                self.consecutive_misses += 1;
                tracing::warn!(
                    tick = k,
                    controller = self.selection.active(),
                    "no valid command in time and no standby; holding τ"
                );
                Decided::held(estimate, previous, false, published_ns, applied_ns)
            }
        };
        proceed!(self.apply_and_record(decided));
        if let Some(why) = stop {
            return Ok(ControlFlow::Break(Stop::Asked(why)));
        }
        if self.consecutive_misses >= self.options.clock.max_misses() {
            return Ok(ControlFlow::Break(Stop::NoCommand {
                controller: self.selection.active(),
                ticks: self.consecutive_misses,
                tick: k,
                estimator_silent: self.consecutive_without_estimate >= self.consecutive_misses,
            }));
        }
        Ok(ControlFlow::Continue(()))
    }

    /// Collects the commands for tick k into `received` until the active one's is in hand or
    /// the deadline passes, following supervisor orders that become effective meanwhile.
    /// Returns the loop latency (state published → active command received) if it came, and
    /// a reason to stop if one arrived.
    fn collect(
        &mut self,
        k: u64,
        deadline: &mut TickDeadline,
        published: Instant,
    ) -> Result<(Option<u64>, Option<String>), PipelineError> {
        self.received.clear();
        self.waiter.expect(published);
        let mut stop = None;
        loop {
            let in_time = !deadline.remaining().is_zero();
            self.drain_commands(k, in_time)?;
            if self.ports.follow_orders(&mut self.selection, &mut self.trust)? {
                stop = Some("the supervisor's STOP".to_owned());
            }
            if let Some((from, to, reason, since)) = self.selection.advance_to(k) {
                self.record_switch(since, from, to, reason)?;
            }
            if self.received.iter().any(|(id, _)| *id == self.selection.active()) {
                self.waiter.arrived();
                return Ok((Some(elapsed_ns(published)), stop));
            }
            let left = deadline.remaining();
            if stop.is_some() || left.is_zero() {
                return Ok((None, stop));
            }
            let woke = self.waiter.wait(left, &[&self.ports.commands, &self.ports.supervisor])?;
            if let Some(why) = interruption(woke, &self.role.parent) {
                return Ok((None, Some(why)));
            }
        }
    }

    /// Takes the buffered commands: tick k's valid ones that came in time into `received`,
    /// the others counted as late or rejected; every valid one goes to `timing.csv`.
    fn drain_commands(&mut self, k: u64, in_time: bool) -> Result<(), PipelineError> {
        let (active_now, active_since) = (self.selection.active(), self.selection.active_since());
        let Self { ports, files, report, received, trust, .. } = self;
        let mut late_active = 0;
        // The drain callback cannot return an error; the first failed write is kept.
        let mut timing_failed = None;
        let mut log_timing = |tick, id, c: &Command| {
            if let Err(e) = files.timing.write(&timing_row(tick, id, c)) {
                timing_failed.get_or_insert(e);
            }
        };
        ports.commands.take_from(|from, header: CommandHeader, c: Command| match c.validate(Some(k)) {
            // Only the registered controller's own (a second publisher's are counted).
            _ if !trust.controller(header.controller_id, from, COMMAND) => {}
            Ok(()) => {
                log_timing(k, header.controller_id, &c);
                if in_time {
                    received.push((header.controller_id, c));
                } else if header.controller_id == active_now {
                    late_active += 1;
                }
            }
            Err(Rejection::UnexpectedTick { got, .. }) if got < k => {
                // A standby slower than the active one is normal; only the active's count.
                late_active += u64::from(header.controller_id == active_now && got >= active_since);
                log_timing(got, header.controller_id, &c);
            }
            Err(_) => report.rejected += 1,
        })?;
        if let Some(e) = timing_failed {
            return Err(Files::error(&files.dir, "timing.csv")(e).at_tick(k));
        }
        report.late += late_active;
        Ok(())
    }

    /// The estimator's x̂(k) as the controllers saw it (NaN if it never came). With a command
    /// for tick k in hand (`answered`) x̂(k) was published, but a controller that polls can
    /// answer before the estimator's send has reached this subscriber too (a send delivers to
    /// one subscriber after another, and notifies only at the end): then it is polled for until
    /// the tick's deadline.
    fn latest_estimate(
        &self,
        k: u64,
        answered: bool,
        deadline: &mut TickDeadline,
    ) -> Result<StateVector, PipelineError> {
        let mut estimate = None;
        loop {
            self.ports.estimates.take(|_, e: Estimate| {
                if e.validate(Some(k)).is_ok() {
                    estimate = Some(StateVector::from(e.estimate));
                }
            })?;
            if estimate.is_some() || !answered || deadline.remaining().is_zero() {
                return Ok(estimate.unwrap_or_else(|| StateVector::from_element(f64::NAN)));
            }
            std::thread::yield_now();
        }
    }

    /// The command the plant applies at tick k, and who sent it; `None`: hold τ(k−1).
    fn choose(&mut self, k: u64) -> Result<Option<(Command, u32)>, PipelineError> {
        Ok(match self.selection.choose(k, &self.received) {
            Choice::Active(c) => Some((c, self.selection.active())),
            Choice::Covered { by, command } => {
                self.report.covered += 1;
                tracing::warn!(
                    tick = k,
                    active = self.selection.active(),
                    by,
                    "the active controller had no command in time; a standby covered"
                );
                Some((command, by))
            }
            Choice::Failover { from, to, command, since, reason } => {
                self.record_switch(since, from, to, reason)?;
                Some((command, to))
            }
            Choice::Hold => None,
        })
    }

    fn record_switch(&mut self, tick: u64, from: u32, to: u32, reason: u32) -> Result<(), PipelineError> {
        let time_ns = crate::clock::wall_ns();
        let name = SwitchEvent::reason_name(reason);
        self.report.swaps.push(SwapRecord { tick, from, to, reason: name.to_owned(), time_ns });
        tracing::info!(tick, from, to, reason = name, "switched controllers");
        self.ports.switch_out.send(SwitchEvent { layout_version: LAYOUT_VERSION, reason, tick, from, to, time_ns })?;
        Ok(())
    }

    /// Realtime: the tick's slot and deadline passed before the plant could publish x(k).
    fn record_lost(&mut self) -> Step {
        tracing::warn!(
            tick = self.vehicle.tick(),
            "the plant was late past this tick's deadline (paused or starved); τ held over it"
        );
        let now = crate::clock::wall_ns();
        let held = Decided::held(StateVector::from_element(f64::NAN), *self.vehicle.applied(), true, now, now);
        self.apply_and_record(held)
    }

    /// Applies the decided τ(k) over [kTs, (k+1)Ts), records row k and the tick's log, and
    /// stops if x(k+1) is not finite.
    fn apply_and_record(&mut self, d: Decided) -> Step {
        let k = self.vehicle.tick();
        let row = self.vehicle.advance(&d.command).row(d.estimate, d.controller, d.iterations, d.status, d.fallback);
        if d.controller != 0 {
            self.applied_by = d.controller;
        }
        if d.missed {
            self.report.misses += 1;
            self.report.lost += u64::from(d.lost);
        }
        let commands = self
            .received
            .iter()
            .map(|(id, c)| CommandLog {
                controller: *id,
                tau: c.tau,
                compute_ns: c.compute_ns,
                solve_ns: c.solve_ns,
                iterations: c.iterations,
                status: c.status,
            })
            .collect();
        let log = TickLog::from_row(&row, d.missed, d.lost, d.latency, commands, (d.published_ns, d.applied_ns));
        self.files.write_tick(&row, &log).map_err(|e| e.at_tick(k))?;
        self.report.ticks = k + 1;
        self.files.roll_latency(crate::signals::take_dump_request())?;
        let latency = self.files.loop_latency.total();
        self.role.status.progress(k, self.report.misses, self.report.rejected, || latency.value_at_quantile(0.99))?;
        Ok(match self.vehicle.check_state() {
            Ok(()) => ControlFlow::Continue(()),
            Err(diverged) => ControlFlow::Break(Stop::Diverged(diverged)),
        })
    }

    /// After the last tick (or a stop): the "finished" sample, the latency files and
    /// `plant.json`.
    fn finish(&mut self, outcome: PlantOutcome) -> Result<(), PipelineError> {
        self.ports.publish(&self.vehicle, self.options.config.scenario.ts, self.applied_by, PlantState::FINISHED)?;
        self.files.roll_latency(true)?;
        self.report.final_state = (*self.vehicle.state()).into();
        self.report = with_foreign(std::mem::take(&mut self.report), &self.trust);
        self.report.interrupted = matches!(outcome, PlantOutcome::Stopped { .. });
        self.report.outcome = outcome;
        write_report(&self.options.run_dir, &self.report)?;
        let p99 = self.files.loop_latency.total().value_at_quantile(0.99);
        self.role.status.set_p99(p99);
        self.role.status.progress(self.report.ticks, self.report.misses, self.report.rejected, || p99)?;
        Ok(())
    }
}

impl Decided {
    /// τ(k−1) held: no command (or no tick) to apply.
    fn held(estimate: StateVector, previous: InputVector, lost: bool, published_ns: u64, applied_ns: u64) -> Self {
        Self {
            estimate,
            command: previous,
            controller: 0,
            iterations: 0,
            status: SolveStatus::Held,
            fallback: Fallback::None,
            missed: true,
            lost,
            latency: None,
            published_ns,
            applied_ns,
        }
    }
}

/// The plan's swaps as (first tick, id) pairs.
/// `report` with what `trust` dropped.
fn with_foreign(report: PlantReport, trust: &Trust) -> PlantReport {
    PlantReport {
        foreign_samples: trust.foreign.count,
        foreign_senders: trust.foreign.senders().to_vec(),
        unregistered_commands: trust.unregistered,
        ..report
    }
}

fn planned_swaps(plan: &RunPlan) -> Vec<(u64, u32)> {
    plan.swaps.iter().map(|s| (s.tick, s.id)).collect()
}

fn write_report(dir: &Path, report: &PlantReport) -> Result<(), PipelineError> {
    fs::create_dir_all(dir).map_err(file_error(dir))?;
    let path = dir.join("plant.json");
    let json = serde_json::to_string_pretty(report).map_err(|e| PipelineError::Process(format!("plant.json: {e}")))?;
    Ok(fs::write(&path, json + "\n").map_err(file_error(path))?)
}

/// Runs the plant until K ticks are done, a stop, or a failure of the loop (no command for
/// `max_misses` ticks, a diverged state). Every tick it ran is on disk either way.
pub fn run(plan: &RunPlan) -> Result<PlantReport, PipelineError> {
    let services = Services::open(&plan.domain, &RoleId::Plant.node_name())?;
    run_on(plan, &services, &Ports::open(&services)?)
}

/// [`run`] on a node already open in the plan's domain, with its ports (a process serving
/// several loops keeps both).
pub fn run_on(plan: &RunPlan, services: &Services, ports: &Ports) -> Result<PlantReport, PipelineError> {
    let mut role = Role::new(plan, RoleId::Plant, services)?;
    let mut trust = Trust::new(plan.orders_from);
    ports.forget_earlier_loops(&mut trust)?;
    let waitset = new_waitset()?;
    let _command_guard = attach(&waitset, ports.commands.listener())?;
    let _supervisor_guard = attach(&waitset, ports.supervisor.listener())?;
    role.status.phase(NodeStatus::READY)?;
    let orders = match await_start(ports, &waitset, (&mut role.status, &mut trust), &role.parent)? {
        Ok(orders) => orders,
        Err(why) => {
            tracing::info!("exiting before the first tick: {why}");
            role.status.phase(NodeStatus::FINISHED)?;
            let report = PlantReport {
                interrupted: true,
                outcome: PlantOutcome::Stopped { by: why },
                ..with_foreign(PlantReport::default(), &trust)
            };
            write_report(&plan.run_dir, &report)?;
            return Ok(report);
        }
    };
    let ticks = if orders.ticks > 0 { orders.ticks } else { plan.config.scenario.ticks };
    let mut plant = PlantLoop {
        options: plan,
        ports,
        waiter: Waiter::new(&waitset, plan.waiting),
        role,
        selection: Selection::new(&orders, &planned_swaps(plan))
            .with_fallback_failover(plan.config.mpc.failover_after_fallbacks),
        vehicle: VehicleSimulator::new(&plan.config, plan.seed),
        files: Files::create(plan)?,
        report: PlantReport::default(),
        applied_by: 0,
        consecutive_misses: 0,
        consecutive_without_estimate: 0,
        received: Vec::with_capacity(16),
        trust,
    };
    plant.role.status.phase(NodeStatus::RUNNING)?;
    let stopped = plant.run(ticks)?;
    let (outcome, result) = match stopped {
        ControlFlow::Continue(()) => (PlantOutcome::Finished, Ok(())),
        ControlFlow::Break(Stop::Asked(why)) => (PlantOutcome::Stopped { by: why }, Ok(())),
        ControlFlow::Break(Stop::NoCommand { controller, ticks, tick, estimator_silent }) => (
            PlantOutcome::NoCommand { controller, ticks, tick, estimator_silent },
            Err(PipelineError::NoCommand { controller, ticks, tick, estimator_silent, cause: None }),
        ),
        ControlFlow::Break(Stop::Diverged(d)) => (PlantOutcome::Diverged(d), Err(PipelineError::Diverged(d))),
    };
    tracing::info!(
        spin_fallbacks = plant.waiter.fallbacks(),
        "exiting after {} ticks: {}",
        plant.report.ticks,
        outcome.describe()
    );
    plant.finish(outcome)?;
    plant.role.status.phase(if result.is_ok() { NodeStatus::FINISHED } else { NodeStatus::FAILED })?;
    result.map(|()| plant.report.clone())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn command(tick: u64) -> Command {
        Command { layout_version: LAYOUT_VERSION, tick, ..Command::default() }
    }

    fn order(active: u32, generation: u32, effective: u64) -> Supervisor {
        Supervisor { active_id: active, generation, effective_tick: effective, ..Supervisor::default() }
    }

    #[test]
    fn orders_apply_from_their_tick_and_newer_ones_win() {
        let mut s = Selection::new(&order(1, 1, 0), &[]);
        s.order(&order(2, 3, 10));
        s.order(&order(3, 2, 0)); // older: ignored
        assert_eq!(s.advance_to(9), None);
        assert_eq!(s.advance_to(10), Some((1, 2, 0, 10)));
        s.order(&order(3, 4, 20));
        s.order(&order(2, 5, 0)); // names the active one: cancels the pending swap
        assert_eq!(s.advance_to(30), None);
        assert_eq!(s.active(), 2);
    }

    #[test]
    fn a_silent_active_is_covered_then_replaced() {
        let mut s = Selection::new(&order(1, 1, 0), &[]);
        assert!(matches!(s.choose(0, &[(1, command(0)), (2, command(0))]), Choice::Active(_)));
        assert!(matches!(s.choose(1, &[(3, command(1)), (2, command(1))]), Choice::Covered { by: 2, .. }));
        assert!(matches!(s.choose(2, &[(1, command(2))]), Choice::Active(_)), "the active is back: no switch");
        assert!(matches!(s.choose(3, &[(2, command(3))]), Choice::Covered { by: 2, .. }));
        assert!(matches!(s.choose(4, &[(2, command(4))]), Choice::Covered { by: 2, .. }));
        assert!(matches!(
            s.choose(5, &[(2, command(5))]),
            Choice::Failover { from: 1, to: 2, since: 3, reason: SwitchEvent::FAILOVER, .. }
        ));
        assert_eq!((s.active(), s.active_since()), (2, 3));
        assert!(matches!(s.choose(6, &[]), Choice::Hold));
    }

    #[test]
    fn planned_swaps_apply_at_their_tick_in_tick_order() {
        let mut s = Selection::new(&order(1, 1, 0), &[(20, 3), (10, 2)]);
        assert_eq!(s.advance_to(9), None);
        assert_eq!(s.advance_to(10), Some((1, 2, SwitchEvent::MANUAL, 10)));
        assert_eq!(s.advance_to(19), None);
        assert_eq!(s.advance_to(25), Some((2, 3, SwitchEvent::MANUAL, 25)), "a late call still applies it");
        assert_eq!(s.advance_to(100), None, "each applies once");
        let mut s = Selection::new(&order(1, 1, 0), &[(5, 1)]);
        assert_eq!(s.advance_to(5), None, "a swap to the active controller changes nothing");
    }

    fn fallback_command(tick: u64, fallback: Fallback) -> Command {
        let status = crate::control::fallback::status_code(SolveStatus::MaxIterations, fallback);
        Command { status, ..command(tick) }
    }

    #[test]
    fn a_controller_that_keeps_falling_back_is_replaced_by_a_standby_that_solves() {
        let mut s = Selection::new(&order(1, 1, 0), &[]).with_fallback_failover(3);
        let both = |k, f1, f2| [(1, fallback_command(k, f1)), (2, fallback_command(k, f2))];
        // Two fallbacks, a solved tick: the count restarts.
        for k in 0..2 {
            assert!(matches!(s.choose(k, &both(k, Fallback::Brake, Fallback::None)), Choice::Active(_)));
        }
        assert!(matches!(s.choose(2, &[(1, command(2)), (2, command(2))]), Choice::Active(_)));
        for k in 3..5 {
            assert!(matches!(s.choose(k, &both(k, Fallback::Qp, Fallback::None)), Choice::Active(_)));
        }
        // The third in a row, but the standby fell back too: nobody better to switch to.
        assert!(matches!(s.choose(5, &both(5, Fallback::ShiftedPlan, Fallback::Brake)), Choice::Active(_)));
        // Still falling back, and now the standby solved: it takes over from this tick.
        match s.choose(6, &both(6, Fallback::Brake, Fallback::None)) {
            Choice::Failover { from: 1, to: 2, since: 6, reason, .. } => assert_eq!(reason, SwitchEvent::FALLBACK),
            other => panic!("{other:?}"),
        }
        assert_eq!((s.active(), s.active_since()), (2, 6));
        // The new active starts with a clean count.
        assert!(matches!(s.choose(7, &both(7, Fallback::None, Fallback::Brake)), Choice::Active(_)));
    }

    #[test]
    fn without_the_option_or_a_standby_fallbacks_never_switch() {
        let mut plain = Selection::new(&order(1, 1, 0), &[]);
        let mut alone = Selection::new(&order(1, 1, 0), &[]).with_fallback_failover(1);
        for k in 0..20 {
            let falling = fallback_command(k, Fallback::Brake);
            assert!(matches!(plain.choose(k, &[(1, falling), (2, command(k))]), Choice::Active(_)));
            assert!(matches!(alone.choose(k, &[(1, falling)]), Choice::Active(_)));
        }
    }

    #[test]
    fn an_ordered_failover_dates_from_the_first_covered_tick() {
        let mut s = Selection::new(&order(1, 1, 0), &[]);
        assert!(matches!(s.choose(7, &[(2, command(7))]), Choice::Covered { by: 2, .. }));
        s.order(&order(2, 2, 0));
        assert_eq!(s.advance_to(8), Some((1, 2, 0, 7)));
    }
}
