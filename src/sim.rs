//! The closed loop in one process, over the same stages the pipeline runs as separate
//! processes: [`VehicleSimulator`] (the plant process), [`EstimationStage`] (the
//! estimator process) and a controller. `auvctl sim` runs it; the pipeline must reproduce its
//! `trajectory.csv` bit for bit.
//!
//! Tick k: the plant holds x(k) → the sensor draws y(k) and the filter forms x̂(k) (after
//! predicting with τ(k−1)) → the controller computes τ(k) from x̂(k) and u(k−1) = τ(k−1) →
//! the plant applies sat(τ(k)), b(k) and w(k) over [kTs, (k+1)Ts).

use crate::clock::Stopwatch;
use crate::config::{Config, Filter};
use crate::control::{AnyController, ControlInput, ControlOutput, Controller, Fallback, Scheme, SolveStatus};
use crate::estimate::{EstimateDiverged, Estimator, Sensor, check_estimate};
use crate::metrics::run_summary;
use crate::model::{Disturbance, DisturbanceSample, Diverged, InputVector, Plant, PlantForces, StateVector};
use crate::record::budget::{self, BudgetError, Pace, RunFiles};
use crate::record::file_error;
use crate::record::latency::LatencySummary;
use crate::record::summary::RunSummary;
use crate::record::{NmpcDumpWriter, QpDumpWriter, TimingWriter, TrajectoryWriter, nmpc_record, qp_record};
use crate::record::{TimingRow, TrajectoryRow};
use crate::rng::{Stream, stream};
use std::fs::{self, File};
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// The truth: the vehicle, its disturbances and its state.
#[derive(Debug, Clone)]
pub struct VehicleSimulator {
    plant: Plant,
    disturbance: Disturbance,
    state: StateVector,
    /// x(k−1), for the message when x(k) is not finite.
    previous: StateVector,
    ts: f64,
    tick: u64,
    applied: InputVector,
    /// r_max (rad/s, `mpc.yaw_rate_max`), against which the plant judges its own yaw rate.
    yaw_rate_max: f64,
}

impl VehicleSimulator {
    /// The vehicle at x(0) with the run's disturbance stream.
    pub fn new(config: &Config, seed: u64) -> Self {
        #[expect(clippy::expect_used, reason = "a validated configuration's plant.mass is positive definite")]
        let plant = Plant::new(config.plant_parameters()).expect("validated: plant.mass is positive definite");
        let disturbance = Disturbance::new(
            config.disturbance_parameters(),
            config.scenario.ts,
            stream(seed, Stream::PlantDisturbance),
        );
        Self {
            plant,
            disturbance,
            state: config.initial_state(),
            previous: config.initial_state(),
            ts: config.scenario.ts,
            tick: 0,
            applied: InputVector::zeros(),
            yaw_rate_max: config.mpc.yaw_rate_max,
        }
    }

    /// x(k).
    pub fn state(&self) -> &StateVector {
        &self.state
    }

    /// k.
    pub fn tick(&self) -> u64 {
        self.tick
    }

    /// τ(k−1), the input applied over the last interval (zero before the first).
    pub fn applied(&self) -> &InputVector {
        &self.applied
    }

    /// Checks that x(k) is finite: a plant whose state overflowed is no longer a simulation of
    /// anything, and every number after it would be NaN.
    pub fn check_state(&self) -> Result<(), Diverged> {
        if self.state.iter().all(|v| v.is_finite()) {
            Ok(())
        } else {
            Err(Diverged { tick: self.tick, state: self.state.into(), previous: self.previous.into() })
        }
    }

    /// Saturates τ(k), draws b(k), w(k), and integrates to x(k+1). Returns the interval as it
    /// happened, from which the tick's row is made ([`PlantStep::row`]).
    pub fn advance(&mut self, command: &InputVector) -> PlantStep {
        let applied = self.plant.saturate(command);
        let disturbance = self.disturbance.next_interval();
        let forces =
            PlantForces { thrust: applied, drift_earth: disturbance.drift_earth, random_body: disturbance.random_body };
        let step = PlantStep {
            tick: self.tick,
            t: self.tick as f64 * self.ts,
            state: self.state,
            previous: self.applied,
            applied,
            disturbance,
            yaw_excess: crate::record::trajectory::yaw_excess(self.state[crate::model::state::R], self.yaw_rate_max),
        };
        self.previous = self.state;
        self.state = self.plant.step(&self.state, &forces, self.ts);
        self.applied = applied;
        self.tick += 1;
        step
    }
}

/// One interval [kTs, (k+1)Ts) of the plant, as [`VehicleSimulator::advance`] ran it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantStep {
    /// k.
    pub tick: u64,
    /// t = k·Ts (s).
    pub t: f64,
    /// x(k), at the start of the interval.
    pub state: StateVector,
    /// τ(k−1), the input applied over the interval before.
    pub previous: InputVector,
    /// τ(k), saturated, applied over this one.
    pub applied: InputVector,
    /// b(k) and w(k), acting over it.
    pub disturbance: DisturbanceSample,
    /// The plant's yaw-rate excess at x(k), max(0, |r(k)| − r_max) (rad/s).
    pub yaw_excess: f64,
}

impl PlantStep {
    /// Row k of `trajectory.csv`: this interval with the estimate x̂(k) the controller used and
    /// who computed τ(k). The one place a row is made, so `auvctl sim` and the pipeline write
    /// the same bytes.
    pub fn row(
        &self,
        estimate: StateVector,
        controller: u32,
        iterations: u32,
        status: SolveStatus,
        fallback: Fallback,
    ) -> TrajectoryRow {
        TrajectoryRow {
            tick: self.tick,
            t: self.t,
            state: self.state,
            estimate,
            command: self.applied,
            delta: self.applied - self.previous,
            drift: self.disturbance.drift_earth,
            random_force: self.disturbance.random_body,
            controller,
            iterations,
            status,
            fallback,
            yaw_excess: self.yaw_excess,
        }
    }
}

/// The sensor and the filter.
#[derive(Debug, Clone)]
pub struct EstimationStage {
    sensor: Sensor,
    estimator: Estimator,
    started: bool,
}

impl EstimationStage {
    /// The stage for `filter` (already resolved from `auto`) with the run's sensor stream.
    pub fn new(config: &Config, filter: Filter, seed: u64) -> Self {
        Self {
            sensor: Sensor::new(config.sensor.noise_std, stream(seed, Stream::SensorNoise)),
            estimator: config.estimator(filter),
            started: false,
        }
    }

    /// d̂(k), the filter's input-disturbance estimate after the last [`Self::estimate`] (zero
    /// unless `estimator.disturbance = "input"`).
    pub fn disturbance(&self) -> InputVector {
        self.estimator.disturbance()
    }

    /// x̂(k) from the true x(k) (measured here) and τ(k−1). Check it with [`check_estimate`].
    pub fn estimate(&mut self, truth: &StateVector, applied_previous: &InputVector) -> StateVector {
        let y = self.sensor.measure(truth);
        let previous = self.started.then_some(applied_previous);
        self.started = true;
        self.estimator.step(truth, &y, previous)
    }

    /// Accounts for a tick whose plant state never arrived (realtime overload): the filter
    /// coasts through that interval with `applied` as its input. Draws no random numbers.
    pub fn skip_tick(&mut self, applied: &InputVector) {
        if self.started {
            self.estimator.coast(applied);
        }
    }
}

/// What one tick produced.
#[derive(Debug, Clone, Copy)]
pub struct TickRecord {
    /// The trajectory row.
    pub row: TrajectoryRow,
    /// The timing row.
    pub timing: TimingRow,
    /// The controller's full output.
    pub output: ControlOutput,
    /// The active controller's preparation for the next tick (ns), run after this tick's
    /// command was applied; `None` if it has none ([`Controller::prepare`]).
    pub prepare_ns: Option<u64>,
}

/// A closed loop: one vehicle, one estimator, and one or more controllers that all compute
/// every tick (the standbys in shadow) while a schedule says whose command is applied — the
/// in-process twin of a pipeline run with standbys and swaps.
#[derive(Debug, Clone)]
pub struct ClosedLoop {
    vehicle: VehicleSimulator,
    estimation: EstimationStage,
    controllers: Vec<(u32, AnyController)>,
    schedule: Vec<(u64, u32)>,
    reference: crate::control::ReferencePath,
    ticks: u64,
}

impl ClosedLoop {
    /// The loop of `scheme` with the run's `seed`; its controller reports as `controller_id`.
    pub fn new(config: &Config, scheme: Scheme, seed: u64, controller_id: u32) -> Self {
        Self::with_controllers(config, seed, &[(controller_id, scheme)], &[(0, controller_id)])
    }

    /// A loop whose estimator is the first controller's pairing; `schedule` lists
    /// (first tick, active id) in increasing tick order, starting at tick 0.
    ///
    /// # Panics
    /// If the schedule is empty, does not start at 0, or names an id without a controller.
    pub fn with_controllers(
        config: &Config,
        seed: u64,
        controllers: &[(u32, Scheme)],
        schedule: &[(u64, u32)],
    ) -> Self {
        assert!(schedule.first().is_some_and(|&(tick, _)| tick == 0), "the schedule starts at tick 0");
        assert!(schedule.iter().all(|(_, id)| controllers.iter().any(|(c, _)| c == id)), "every scheduled id runs");
        Self {
            vehicle: VehicleSimulator::new(config, seed),
            estimation: EstimationStage::new(config, config.filter_choice(controllers[0].1), seed),
            controllers: controllers.iter().map(|&(id, scheme)| (id, config.controller(scheme))).collect(),
            schedule: schedule.to_vec(),
            reference: config.reference_path(),
            ticks: config.scenario.ticks,
        }
    }

    /// True once K ticks have run.
    pub fn finished(&self) -> bool {
        self.vehicle.tick() >= self.ticks
    }

    /// The first controller.
    pub fn controller(&self) -> &AnyController {
        &self.controllers[0].1
    }

    /// The controller with `id`.
    pub fn controller_with_id(&self, id: u32) -> Option<&AnyController> {
        self.controllers.iter().find(|(c, _)| *c == id).map(|(_, c)| c)
    }

    /// The vehicle.
    pub fn vehicle(&self) -> &VehicleSimulator {
        &self.vehicle
    }

    fn active_at(&self, tick: u64) -> u32 {
        self.schedule.iter().rev().find(|(from, _)| *from <= tick).map_or(self.schedule[0].1, |&(_, id)| id)
    }

    /// Runs tick k: every controller computes from x̂(k) and the applied u(k−1); the
    /// scheduled one's command is applied. The record's timing and output are the applied
    /// controller's.
    pub fn step(&mut self) -> TickRecord {
        let tick = self.vehicle.tick();
        let state = *self.vehicle.state();
        let previous = *self.vehicle.applied();
        let estimate = self.estimation.estimate(&state, &previous);
        let disturbance = self.estimation.disturbance();
        let input = ControlInput {
            tick,
            estimate,
            reference: self.reference.at(tick),
            applied_previous: previous,
            disturbance,
        };
        let active = self.active_at(tick);
        let mut chosen = None;
        for (id, controller) in &mut self.controllers {
            let clock = Stopwatch::start();
            let output = controller.step(&input);
            let compute_ns = clock.elapsed_ns();
            if *id == active {
                chosen = Some((output, compute_ns));
            }
        }
        #[expect(clippy::expect_used, reason = "the loop steps its active controller every tick")]
        let (output, compute_ns) = chosen.expect("the active controller runs");
        let row = self.vehicle.advance(&output.command).row(
            estimate,
            active,
            output.iterations,
            output.status,
            output.fallback,
        );
        let timing = TimingRow { tick, controller: active, compute_ns, solve_ns: output.solve_ns };
        // The next tick's preparation, after the command is out (as the pipeline does it).
        let mut prepare_ns = None;
        for (id, controller) in &mut self.controllers {
            let clock = Stopwatch::start();
            let prepared = controller.prepare();
            let ns = clock.elapsed_ns();
            if *id == active && prepared {
                prepare_ns = Some(ns);
            }
        }
        TickRecord { row, timing, output, prepare_ns }
    }
}

/// Options of [`run_to_directory`].
#[derive(Debug, Clone, Default)]
pub struct SimOptions {
    /// Write MPC-RNN's QP of every tick as JSON lines to this file.
    pub dump_qp: Option<PathBuf>,
    /// Write NMPC's problem of every tick as JSON lines to this file
    /// ([`crate::record::nmpc_dump`]).
    pub dump_nmpc: Option<PathBuf>,
    /// Overwrite a non-empty output directory.
    pub force: bool,
    /// Id recorded in the `controller` column.
    pub controller_id: u32,
}

/// Why a run could not complete.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// `--dump-qp` was given for a scheme without a QP.
    #[error("--dump-qp needs the rnn or qp scheme (only MPC-RNN and MPC-QP solve a QP), got {0}")]
    NoQp(Scheme),
    /// `--dump-nmpc` was given for another scheme than NMPC.
    #[error("--dump-nmpc needs the nmpc scheme (it records NMPC's nonlinear problem), got {0}")]
    NoNmpc(Scheme),
    /// The run would write more than a run directory may hold, or than the disk has free.
    #[error(transparent)]
    Budget(#[from] BudgetError),
    /// A file could not be written.
    #[error(transparent)]
    File(#[from] crate::record::FileError),
    /// The output directory is not free: another run holds it, or it holds files and `force`
    /// was not given.
    #[error(transparent)]
    Busy(#[from] crate::record::lock::LockError),
    /// The vehicle's state became non-finite; every tick before it is on disk.
    #[error(transparent)]
    Diverged(#[from] Diverged),
    /// The filter's estimate became non-finite; every tick before it is on disk.
    #[error(transparent)]
    EstimateDiverged(#[from] EstimateDiverged),
    /// A stopping signal (SIGINT, SIGTERM, SIGHUP) ended the run early.
    #[error("interrupted by {by} after {ticks} ticks; {} keeps every completed tick", dir.display())]
    Interrupted {
        /// The signal.
        by: String,
        /// Ticks completed.
        ticks: u64,
        /// The run directory.
        dir: PathBuf,
    },
}

impl SimError {
    /// The exit code ([`crate::exit`]).
    pub fn exit(&self) -> crate::exit::Exit {
        use crate::exit::Exit;
        match self {
            SimError::Busy(e) => e.exit(),
            SimError::NoQp(_) | SimError::NoNmpc(_) | SimError::Budget(_) => Exit::Usage,
            SimError::Diverged(_) | SimError::EstimateDiverged(_) => Exit::Died,
            SimError::Interrupted { .. } => Exit::Interrupted,
            SimError::File(_) => Exit::Failed,
        }
    }
}

/// Refuses a run whose files (with its `--dump-qp` or `--dump-nmpc` file) would exceed the run-directory
/// budget or the free space, before anything is written.
fn check_budget(config: &Config, options: &SimOptions, out: &Path) -> Result<(), BudgetError> {
    let qp_numbers = match options.dump_qp {
        Some(_) => {
            let (variables, rows) =
                config.rnn_settings().layout.slack_dimensions(config.mpc.horizon, config.mpc.control_horizon);
            budget::qp_numbers(variables, rows)
        }
        None => 0,
    };
    let nmpc_numbers = match options.dump_nmpc {
        Some(_) => budget::nmpc_numbers(config.mpc.horizon, config.mpc.control_horizon),
        None => 0,
    };
    let files = RunFiles {
        ticks: config.scenario.ticks,
        controllers: 1,
        pace: Pace::InProcess,
        qp_numbers: qp_numbers + nmpc_numbers,
    };
    let detail = || format!("{} ticks × {} B", files.ticks, files.bytes_per_tick());
    budget::check("the run", files.bytes(), detail, out)
}

/// Runs the closed loop of `scheme` for the configured K ticks and writes `config.toml`,
/// `trajectory.csv`, `timing.csv` and `summary.json` into `out` (rows are flushed as they
/// are produced, so an interrupted run keeps every completed tick). `out` is locked for the
/// run ([`crate::record::lock`]). A stopping signal ([`crate::signals`], if installed) or a
/// diverged plant state ends the loop early with an error; `summary.json` is written only
/// for a complete run.
pub fn run_to_directory(
    config: &Config,
    scheme: Scheme,
    seed: u64,
    out: &Path,
    options: &SimOptions,
) -> Result<RunSummary, SimError> {
    if options.dump_qp.is_some() && !matches!(scheme, Scheme::Rnn | Scheme::Qp) {
        return Err(SimError::NoQp(scheme));
    }
    if options.dump_nmpc.is_some() && scheme != Scheme::Nmpc {
        return Err(SimError::NoNmpc(scheme));
    }
    // The budget first: a refused run writes nothing, not even the directory and its lock.
    check_budget(config, options, out)?;
    let _lock = crate::record::lock::DirLock::claim(out, options.force)?;
    let config_path = out.join("config.toml");
    let resolved = crate::record::to_toml(config);
    fs::write(&config_path, resolved).map_err(file_error(&config_path))?;

    let create = |name: &str| {
        let path = out.join(name);
        File::create(&path).map(BufWriter::new).map_err(|e| SimError::from(file_error(&path)(e)))
    };
    let trajectory_path = out.join("trajectory.csv");
    let timing_path = out.join("timing.csv");
    let mut trajectory = TrajectoryWriter::new(create("trajectory.csv")?).map_err(file_error(&trajectory_path))?;
    let mut timing = TimingWriter::new(create("timing.csv")?).map_err(file_error(&timing_path))?;
    let dump_file = |path: &Path| -> Result<BufWriter<File>, SimError> {
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            fs::create_dir_all(parent).map_err(file_error(parent))?;
        }
        Ok(BufWriter::new(File::create(path).map_err(file_error(path))?))
    };
    let mut dump = match &options.dump_qp {
        Some(path) => Some(QpDumpWriter::new(dump_file(path)?)),
        None => None,
    };
    let mut nmpc_dump = match &options.dump_nmpc {
        Some(path) => Some(NmpcDumpWriter::new(dump_file(path)?)),
        None => None,
    };

    let mut closed_loop = ClosedLoop::new(config, scheme, seed, options.controller_id);
    let mut rows = Vec::with_capacity(config.scenario.ticks as usize);
    let mut compute = Vec::with_capacity(rows.capacity());
    let mut solve = Vec::with_capacity(rows.capacity());
    let mut prepare = Vec::with_capacity(rows.capacity());
    while !closed_loop.finished() {
        if let Some(by) = crate::signals::termination() {
            return Err(SimError::Interrupted {
                by: by.to_owned(),
                ticks: closed_loop.vehicle().tick(),
                dir: out.to_path_buf(),
            });
        }
        let record = closed_loop.step();
        check_estimate(record.row.tick, &record.row.estimate, &record.row.state)?;
        trajectory.write(&record.row).map_err(file_error(&trajectory_path))?;
        timing.write(&record.timing).map_err(file_error(&timing_path))?;
        if let (Some(writer), Some(rnn)) = (dump.as_mut(), closed_loop.controller().qp_controller()) {
            let value =
                qp_record(record.row.tick, rnn.qp(), rnn.solution(), record.output.iterations, record.output.status);
            let path = options.dump_qp.as_deref().unwrap_or(out);
            writer.write(&value).map_err(file_error(path))?;
        }
        if let (Some(writer), Some(nmpc)) = (nmpc_dump.as_mut(), closed_loop.controller().nmpc_controller()) {
            let output = &record.output;
            let value = nmpc_record(record.row.tick, nmpc, output.status, output.iterations, &output.command);
            let path = options.dump_nmpc.as_deref().unwrap_or(out);
            writer.write(&value).map_err(file_error(path))?;
        }
        compute.push(record.timing.compute_ns);
        solve.push(record.timing.solve_ns);
        prepare.extend(record.prepare_ns);
        rows.push(record.row);
        closed_loop.vehicle().check_state()?;
    }
    let mut summary = run_summary(config, scheme, seed, &rows, closed_loop.vehicle().state(), (&compute, &solve));
    summary.prepare_us = (!prepare.is_empty()).then(|| LatencySummary::from_nanoseconds(&prepare));
    if let crate::control::AnyController::Nmpc(nmpc) = closed_loop.controller() {
        summary.safeguard_restarts = nmpc.has_safeguard().then(|| nmpc.restarts());
        summary.rejected_feedbacks = nmpc.prepares().then(|| nmpc.rejected_feedbacks());
    }
    let summary_path = out.join("summary.json");
    let json = crate::record::to_json_pretty(&summary);
    fs::write(&summary_path, json + "\n").map_err(file_error(&summary_path))?;
    Ok(summary)
}
