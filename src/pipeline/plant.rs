//! The plant process: the truth simulation and the clock of the loop. It writes the run's
//! `trajectory.csv`, `timing.csv`, `run.log` and `latency/plant.loop.*`.

use super::{Clock, ParentWatch, PipelineError, Signals, StatusReporter, Woke, attach, io_error, new_waitset, wait};
use crate::config::Config;
use crate::control::SolveStatus;
use crate::ipc::{
    Command, CommandHeader, Domain, Estimate, LAYOUT_VERSION, NodeStatus, PlantState, Rejection, Services, Supervisor,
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
}

/// How a plant run went (also written to `plant.json` in the run directory).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct PlantReport {
    /// Ticks simulated and recorded.
    pub ticks: u64,
    /// Ticks without a valid active command in time (τ held).
    pub misses: u64,
    /// Commands rejected (non-finite, wrong layout version, future tick).
    pub rejected: u64,
    /// Commands that arrived for an earlier tick.
    pub late: u64,
    /// True if SIGINT/SIGTERM, a supervisor STOP or the parent's exit ended the run early.
    pub interrupted: bool,
    /// x after the last recorded tick (at t = ticks·Ts).
    pub final_state: [f64; 6],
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
            loop_latency: LatencyRecorder::new("plant.loop", Duration::from_secs(1)),
        })
    }

    fn write_latency(&mut self, options: &PlantOptions) -> Result<(), PipelineError> {
        let dir = options.run_dir.join("latency");
        self.loop_latency.write_files(&dir).map_err(io_error(dir))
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
    let mut active_id = orders.active_id;
    let mut files = Files::create(options)?;
    let mut vehicle = VehicleSimulator::new(config, options.seed);
    let mut applied_by = 0u32;
    let mut consecutive_misses = 0u64;
    let mut received: Vec<CommandLog> = Vec::with_capacity(16);
    let schedule_start = Instant::now();
    status.phase(NodeStatus::RUNNING)?;
    let mut outcome = Ok(());

    for k in 0..ticks {
        // Realtime: start tick k at t₀ + k·period. The idle part is a plain sleep: the
        // WaitSet's timeouts have epoll's 1 ms granularity, too coarse for millisecond
        // periods; commands that arrive meanwhile are drained below, as late.
        if let Clock::Realtime { period, .. } = options.clock {
            let start = schedule_start + period.mul_f64(k as f64);
            let now = Instant::now();
            if start > now {
                std::thread::sleep(start - now);
            }
            commands.drain(|_, c| report.late += u64::from(c.tick < k))?;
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
        let deadline = published
            + match options.clock {
                Clock::Lockstep { timeout, .. } => timeout,
                Clock::Realtime { deadline, .. } => deadline,
            };

        // Collect commands for tick k until the active one arrives or the deadline passes. A
        // command only counts if it is in hand by the deadline.
        received.clear();
        let mut active: Option<(Command, u64)> = None;
        let mut stop = false;
        loop {
            let in_time = Instant::now() <= deadline;
            commands.drain(|header: CommandHeader, c: Command| match c.validate(Some(k)) {
                Ok(()) => {
                    received.push(CommandLog {
                        controller: header.controller_id,
                        tau: c.tau,
                        compute_ns: c.compute_ns,
                        solve_ns: c.solve_ns,
                        iterations: c.iterations,
                        status: c.status,
                    });
                    if header.controller_id == active_id && active.is_none() {
                        if in_time {
                            active = Some((c, u64::try_from(published.elapsed().as_nanos()).unwrap_or(u64::MAX)));
                        } else {
                            report.late += 1;
                        }
                    }
                }
                Err(Rejection::UnexpectedTick { got, .. }) if got < k => report.late += 1,
                Err(_) => report.rejected += 1,
            })?;
            supervisor.drain(|_, s| {
                if s.layout_version == LAYOUT_VERSION {
                    if s.mode == Supervisor::STOP {
                        stop = true;
                    }
                    if s.effective_tick <= k {
                        active_id = s.active_id;
                    }
                }
            })?;
            if active.is_some() || stop {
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

        let mut estimate = StateVector::from_element(f64::NAN);
        estimates.drain(|_, e: Estimate| {
            if e.validate(Some(k)).is_ok() {
                estimate = StateVector::from(e.estimate);
            }
        })?;

        let (command, controller, iterations, solve_status) = match active {
            Some((c, latency)) => {
                files.loop_latency.record(latency);
                consecutive_misses = 0;
                let status = SolveStatus::from_code(c.status).unwrap_or(SolveStatus::NumericalError);
                (InputVector::from(c.tau), active_id, c.iterations, status)
            }
            None => {
                report.misses += 1;
                consecutive_misses += 1;
                (previous, 0, 0, SolveStatus::Held)
            }
        };
        let (applied, disturbance) = vehicle.advance(&command);
        applied_by = controller;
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
        };
        let dir = &options.run_dir;
        files.trajectory.write(&row).map_err(io_error(dir.join("trajectory.csv")))?;
        for c in &received {
            let timing =
                TimingRow { tick: k, controller: c.controller, compute_ns: c.compute_ns, solve_ns: c.solve_ns };
            files.timing.write(&timing).map_err(io_error(dir.join("timing.csv")))?;
        }
        let latency = active.map(|(_, ns)| ns);
        let tick_log = TickLog::from_row(&row, active.is_none(), latency, std::mem::take(&mut received));
        files.log.append(&tick_log).map_err(io_error(dir.join("run.log")))?;
        received = tick_log.commands;
        report.ticks = k + 1;

        files.loop_latency.roll_if_due();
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
            outcome = Err(PipelineError::NoCommand { controller: active_id, ticks: consecutive_misses, tick: k });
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
    files.write_latency(options)?;
    report.final_state = (*vehicle.state()).into();
    let report_path = options.run_dir.join("plant.json");
    let json = serde_json::to_string_pretty(&report).expect("the report serializes");
    fs::write(&report_path, json + "\n").map_err(io_error(report_path))?;
    status.progress(report.ticks, report.misses, report.rejected, 0)?;
    status.phase(if outcome.is_ok() { NodeStatus::FINISHED } else { NodeStatus::FAILED })?;
    outcome.map(|()| report)
}
