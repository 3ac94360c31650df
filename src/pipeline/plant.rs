//! The plant process: the truth simulation and the clock of the loop. It writes the run's
//! `trajectory.csv`, `timing.csv`, `run.log` and `latency/plant.loop.*`.

use super::{
    Clock, ParentWatch, PipelineError, Signals, StatusReporter, Woke, attach, io_error, new_waitset, sleep_until, wait,
};
use crate::config::Config;
use crate::control::fallback::decode_status;
use crate::control::{Fallback, SolveStatus};
use crate::ipc::{
    Command, CommandHeader, Domain, Estimate, LAYOUT_VERSION, NodeStatus, PlantState, Rejection, Services, Supervisor,
    SwitchEvent,
};
use crate::model::{InputVector, StateVector};
use crate::record::latency::LatencyRecorder;
use crate::record::run_log::{CommandLog, FORMAT_VERSION, LogHeader, MAGIC, RunLogWriter, TickLog};
use crate::record::{TimingRow, TimingWriter, TrajectoryRow, TrajectoryWriter};
use crate::sim::VehicleSimulator;
use std::fs::{self, File};
use std::io::BufWriter;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// What the plant needs to run.
#[derive(Debug, Clone)]
pub struct PlantOptions {
    /// The resolved configuration.
    pub config: Config,
    /// The run seed (drift and random-force stream).
    pub seed: u64,
    /// Lockstep or realtime.
    pub clock: Clock,
    /// Where the files go.
    pub run_dir: PathBuf,
    /// The run's iceoryx2 domain.
    pub domain: Domain,
    /// Block (default) or spin while waiting.
    pub waiting: super::Waiting,
    /// Planned swaps: from tick `.0` apply controller `.1`.
    pub planned_swaps: Vec<(u64, u32)>,
}

/// How a plant run went (also written to `plant.json` in the run directory).
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct PlantReport {
    /// Ticks simulated and recorded.
    pub ticks: u64,
    /// Ticks without a valid active command in time (τ held).
    pub misses: u64,
    /// Commands rejected (non-finite, wrong layout version, future tick).
    pub rejected: u64,
    /// Commands of the active controller that arrived after their tick's deadline.
    pub late: u64,
    /// Ticks whose active controller had no command in time and a standby's was applied.
    pub covered: u64,
    /// True if SIGINT/SIGTERM, a supervisor STOP or the parent's exit ended the run early.
    pub interrupted: bool,
    /// x after the last recorded tick (at t = ticks·Ts).
    pub final_state: [f64; 6],
    /// Every switch of the applied controller.
    pub swaps: Vec<SwapRecord>,
}

/// One switch of the applied controller (also in `plant.json` under `swaps`).
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct SwapRecord {
    /// The first tick whose command came from `to`.
    pub tick: u64,
    /// The controller applied before.
    pub from: u32,
    /// The controller applied from `tick` on.
    pub to: u32,
    /// `manual` (a supervisor order), `failover` (the active one missed or died) or
    /// `fallback` (the active one kept falling back; see [`Selection::with_fallback_failover`]).
    pub reason: String,
    /// Wall clock when the plant applied it (ns since the Unix epoch).
    pub time_ns: u64,
}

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

fn now_ns() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

struct Files {
    trajectory: TrajectoryWriter<BufWriter<File>>,
    timing: TimingWriter<BufWriter<File>>,
    log: RunLogWriter<BufWriter<File>>,
    loop_latency: LatencyRecorder,
}

impl Files {
    fn create(options: &PlantOptions) -> Result<Self, PipelineError> {
        let dir = &options.run_dir;
        fs::create_dir_all(dir.join("latency")).map_err(io_error(dir.join("latency")))?;
        let open = |name: &str| {
            let path = dir.join(name);
            File::create(&path).map(BufWriter::new).map_err(io_error(path))
        };
        let header = LogHeader {
            magic: MAGIC,
            format_version: FORMAT_VERSION,
            seed: options.seed,
            clock: options.clock.name().to_owned(),
            config_toml: toml::to_string(&options.config).unwrap_or_default(),
        };
        Ok(Self {
            trajectory: TrajectoryWriter::new(open("trajectory.csv")?).map_err(io_error(dir.join("trajectory.csv")))?,
            timing: TimingWriter::new(open("timing.csv")?).map_err(io_error(dir.join("timing.csv")))?,
            log: RunLogWriter::new(open("run.log")?, &header).map_err(io_error(dir.join("run.log")))?,
            loop_latency: LatencyRecorder::create(&dir.join("latency"), "plant.loop", Duration::from_secs(1))
                .map_err(io_error(dir.join("latency")))?,
        })
    }

    fn write_latency(&mut self, options: &PlantOptions) -> Result<(), PipelineError> {
        let dir = options.run_dir.join("latency");
        self.loop_latency.flush().map_err(io_error(dir))
    }
}

/// Runs the plant until K ticks are done, a STOP, a signal, or (lockstep) too many misses.
pub fn run(options: &PlantOptions) -> Result<PlantReport, PipelineError> {
    let services = Services::open(&options.domain, "plant")?;
    let state_out = services.plant_state.outbox()?;
    let commands = services.command.inbox()?;
    let estimates = services.estimate.inbox()?;
    let supervisor = services.supervisor.inbox()?;
    let mut status = StatusReporter::new(&services, NodeStatus::PLANT, 0, 0)?;
    let waitset = new_waitset()?;
    let _command_guard = attach(&waitset, commands.listener())?;
    let _supervisor_guard = attach(&waitset, supervisor.listener())?;
    let signals = Signals::register()?;
    let parent = ParentWatch::new();
    let mut report = PlantReport::default();
    status.phase(NodeStatus::READY)?;

    // Wait for the supervisor's RUN.
    let mut orders = Supervisor::default();
    loop {
        supervisor.drain(|_, s| {
            if s.layout_version == LAYOUT_VERSION {
                orders = s;
            }
        })?;
        match orders.mode {
            Supervisor::RUN => break,
            Supervisor::STOP => {
                report.interrupted = true;
                status.phase(NodeStatus::FINISHED)?;
                return Ok(report);
            }
            _ => {}
        }
        if parent.orphaned() || wait(&waitset, Duration::from_millis(200))? == Woke::Terminate {
            report.interrupted = true;
            return Ok(report);
        }
        status.heartbeat()?;
    }

    let config = &options.config;
    let ts = config.scenario.ts;
    let ticks = if orders.ticks > 0 { orders.ticks } else { config.scenario.ticks };
    let mut selection =
        Selection::new(&orders, &options.planned_swaps).with_fallback_failover(config.mpc.failover_after_fallbacks);
    let switch_out = services.switch.outbox()?;
    let mut files = Files::create(options)?;
    let mut vehicle = VehicleSimulator::new(config, options.seed);
    let mut applied_by = 0u32;
    let mut consecutive_misses = 0u64;
    let mut received: Vec<(u32, Command)> = Vec::with_capacity(16);
    let schedule_start = Instant::now();
    status.phase(NodeStatus::RUNNING)?;
    let mut outcome = Ok(());
    let dir = options.run_dir.clone();
    let record_switch = |report: &mut PlantReport,
                         tick: u64,
                         from: u32,
                         to: u32,
                         reason: u32|
     -> Result<(), PipelineError> {
        let time_ns = now_ns();
        report.swaps.push(SwapRecord { tick, from, to, reason: SwitchEvent::reason_name(reason).to_owned(), time_ns });
        tracing::info!(tick, from, to, reason = SwitchEvent::reason_name(reason), "switched controllers");
        switch_out.send(SwitchEvent { layout_version: LAYOUT_VERSION, reason, tick, from, to, time_ns })?;
        Ok(())
    };

    for k in 0..ticks {
        // Realtime: start tick k at t₀ + k·period, sleeping meanwhile (commands that arrive
        // then are drained below, as late) but following a stop order or a signal at once.
        if let Clock::Realtime { period, .. } = options.clock {
            let start = schedule_start + period.mul_f64(k as f64);
            let woke = sleep_until(services.node(), start, Duration::from_millis(50), || {
                let mut stop = parent.orphaned();
                supervisor.drain(|_, s: Supervisor| {
                    if s.layout_version == LAYOUT_VERSION {
                        stop |= s.mode == Supervisor::STOP;
                        selection.order(&s);
                    }
                })?;
                Ok(stop)
            })?;
            if woke == Woke::Terminate {
                report.interrupted = true;
                break;
            }
        }
        let state = *vehicle.state();
        let previous = *vehicle.applied();
        state_out.send(PlantState {
            layout_version: LAYOUT_VERSION,
            flags: 0,
            tick: k,
            time: k as f64 * ts,
            state: state.into(),
            applied: previous.into(),
            applied_by,
            padding: 0,
        })?;
        let published = Instant::now();
        let published_ns = now_ns();
        let deadline = published
            + match options.clock {
                Clock::Lockstep { timeout, .. } => timeout,
                Clock::Realtime { deadline, .. } => deadline,
            };

        // Collect the commands for tick k until the active one's is in hand or the deadline
        // passes; follow supervisor orders that become effective meanwhile.
        received.clear();
        let mut stop = false;
        let mut in_time_latency = None;
        loop {
            let in_time = Instant::now() <= deadline;
            let mut late_active = 0;
            let (active_now, active_since) = (selection.active(), selection.active_since());
            // The drain callback cannot return an error; the first failed write is kept.
            let mut timing_failed = None;
            let mut log_timing = |tick, id, c: &Command| {
                if let Err(e) = files.timing.write(&timing_row(tick, id, c)) {
                    timing_failed.get_or_insert(e);
                }
            };
            commands.drain(|header: CommandHeader, c: Command| match c.validate(Some(k)) {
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
                return Err(io_error(dir.join("timing.csv"))(e));
            }
            report.late += late_active;
            supervisor.drain(|_, s: Supervisor| {
                if s.layout_version == LAYOUT_VERSION {
                    stop |= s.mode == Supervisor::STOP;
                    selection.order(&s);
                }
            })?;
            if let Some((from, to, reason, since)) = selection.advance_to(k) {
                record_switch(&mut report, since, from, to, reason)?;
            }
            if received.iter().any(|(id, _)| *id == selection.active()) {
                in_time_latency = Some(u64::try_from(published.elapsed().as_nanos()).unwrap_or(u64::MAX));
                break;
            }
            if stop {
                break;
            }
            let now = Instant::now();
            if now >= deadline {
                break;
            }
            if parent.orphaned() || wait(&waitset, options.waiting.timeout(deadline - now))? == Woke::Terminate {
                stop = true;
                break;
            }
        }

        // Stopped before the tick was decided: it is not recorded, so that an interrupted
        // run's last row is a real one rather than a held τ.
        if stop && !received.iter().any(|(id, _)| *id == selection.active()) {
            report.interrupted = true;
            break;
        }

        let mut estimate = StateVector::from_element(f64::NAN);
        estimates.drain(|_, e: Estimate| {
            if e.validate(Some(k)).is_ok() {
                estimate = StateVector::from(e.estimate);
            }
        })?;

        let applied_ns = now_ns();
        let chosen = match selection.choose(k, &received) {
            Choice::Active(c) => Some((c, selection.active())),
            Choice::Covered { by, command } => {
                report.covered += 1;
                tracing::warn!(
                    tick = k,
                    active = selection.active(),
                    by,
                    "the active controller had no command in time; a standby covered"
                );
                Some((command, by))
            }
            Choice::Failover { from, to, command, since, reason } => {
                record_switch(&mut report, since, from, to, reason)?;
                Some((command, to))
            }
            Choice::Hold => None,
        };
        let (command, controller, iterations, (solve_status, fallback)) = match chosen {
            Some((c, id)) => {
                if let Some(latency) = in_time_latency.filter(|_| id == selection.active()) {
                    files.loop_latency.record(latency);
                }
                consecutive_misses = 0;
                // Validated on receipt: the code decodes.
                let status = decode_status(c.status).unwrap_or((SolveStatus::NumericalError, Fallback::None));
                (InputVector::from(c.tau), id, c.iterations, status)
            }
            None => {
                report.misses += 1;
                consecutive_misses += 1;
                tracing::warn!(
                    tick = k,
                    controller = selection.active(),
                    "no valid command in time and no standby; holding τ"
                );
                (previous, 0, 0, (SolveStatus::Held, Fallback::None))
            }
        };
        let (applied, disturbance) = vehicle.advance(&command);
        if controller != 0 {
            applied_by = controller;
        }
        let row = TrajectoryRow {
            tick: k,
            t: k as f64 * ts,
            state,
            estimate,
            command: applied,
            delta: applied - previous,
            drift: disturbance.drift_earth,
            random_force: disturbance.random_body,
            controller,
            iterations,
            status: solve_status,
            fallback,
        };
        // Lazily: the path is built only on an error, not every tick.
        files.trajectory.write(&row).map_err(|e| io_error(dir.join("trajectory.csv"))(e))?;
        let commands_log = received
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
        let latency = chosen.and(in_time_latency);
        let tick_log = TickLog::from_row(&row, chosen.is_none(), latency, commands_log, (published_ns, applied_ns));
        files.log.append(&tick_log).map_err(|e| io_error(dir.join("run.log"))(e))?;
        report.ticks = k + 1;

        files.loop_latency.roll_if_due().map_err(|e| io_error(dir.join("latency"))(e))?;
        if signals.take_dump_request() {
            files.write_latency(options)?;
        }
        let p99 = files.loop_latency.total().value_at_quantile(0.99);
        status.progress(k, report.misses, report.rejected, p99)?;
        if stop {
            report.interrupted = true;
            break;
        }
        if let Clock::Lockstep { max_misses, .. } = options.clock
            && consecutive_misses >= max_misses
        {
            outcome =
                Err(PipelineError::NoCommand { controller: selection.active(), ticks: consecutive_misses, tick: k });
            break;
        }
    }

    state_out.send(PlantState {
        layout_version: LAYOUT_VERSION,
        flags: PlantState::FINISHED,
        tick: report.ticks,
        time: report.ticks as f64 * ts,
        state: (*vehicle.state()).into(),
        applied: (*vehicle.applied()).into(),
        applied_by,
        padding: 0,
    })?;
    let p99 = files.loop_latency.total().value_at_quantile(0.99);
    files.write_latency(options)?;
    report.final_state = (*vehicle.state()).into();
    let report_path = options.run_dir.join("plant.json");
    let json = serde_json::to_string_pretty(&report).expect("the report serializes");
    fs::write(&report_path, json + "\n").map_err(io_error(report_path))?;
    status.progress(report.ticks, report.misses, report.rejected, p99)?;
    status.phase(if outcome.is_ok() { NodeStatus::FINISHED } else { NodeStatus::FAILED })?;
    outcome.map(|()| report)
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
