//! What a run is, resolved once: the [`RunPlan`] of one closed loop — built by `auvctl run` or
//! the experiment runner from the command line and the configuration, written to the run
//! directory as `plan.toml`, and read by every process of the loop, which is told only its
//! plan file and what identifies it (`--plan FILE`, and `--id N` for a controller) — and the
//! loops of an experiment ([`RunSpec`], [`experiment_runs`]) with their results
//! ([`RunResult`]).
//!
//! Every value in a plan is typed: the scheme and the filter are enums (no `auto` is left),
//! the clock a [`Clock`] whose durations are whole nanoseconds, the domain a checked
//! [`Domain`]. A plan file is human-readable TOML; a key it does not know or another version
//! is refused ([`PlanError`], exit 2).

use crate::config::{Config, DisturbanceModel, Filter, Reading};
use crate::control::Scheme;
use crate::ipc::{Domain, MAX_CONTROLLERS, Waiting};
use crate::record::summary::RunSummary;
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Version of the [`RunPlan`] format; bumped on any change.
pub const PLAN_VERSION: u32 = 2;
/// The plan's file name in a run directory.
pub const PLAN_FILE: &str = "plan.toml";

/// The lockstep timeout when none is given.
pub const DEFAULT_TIMEOUT: Duration = Duration::from_secs(2);
/// Lockstep's consecutive ticks without a command before the loop stops, when none is given.
pub const DEFAULT_LOCKSTEP_MISSES: u64 = 3;

/// How the plant keeps time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Clock {
    /// Wait for the active command of every tick (deterministic).
    Lockstep {
        /// Longest wait for one command, in the plant's own running time.
        #[serde(rename = "timeout_ns", with = "nanoseconds")]
        timeout: Duration,
        /// Consecutive misses after which the plant stops.
        max_misses: u64,
    },
    /// Tick on the schedule t₀ + k·period; τ(k) must arrive `deadline` after tick k starts.
    Realtime {
        /// Wall time per tick (Ts, or shorter for load tests).
        #[serde(rename = "period_ns", with = "nanoseconds")]
        period: Duration,
        /// Time from the tick's start (x(k) published) by which τ(k) must arrive.
        #[serde(rename = "deadline_ns", with = "nanoseconds")]
        deadline: Duration,
        /// Consecutive ticks without a command after which the plant stops (ticks the plant
        /// itself lost to a pause do not count).
        max_misses: u64,
    },
}

/// The shortest period, deadline or lockstep timeout: 1 µs (a tick below it is no tick on a
/// general-purpose OS).
pub const MIN_CLOCK_DURATION: Duration = Duration::from_micros(1);
/// The longest: one hour.
pub const MAX_CLOCK_DURATION: Duration = Duration::from_secs(3600);

impl Clock {
    /// The experiments' clock: lockstep with the default timeout and misses.
    pub const LOCKSTEP: Clock = Clock::Lockstep { timeout: DEFAULT_TIMEOUT, max_misses: DEFAULT_LOCKSTEP_MISSES };

    /// Refuses a clock outside the bounds `auvctl run` accepts: every duration in
    /// [[`MIN_CLOCK_DURATION`], [`MAX_CLOCK_DURATION`]], a deadline within its period, at least
    /// one miss. The one check for the command line and for a plan file alike.
    pub fn check(&self) -> Result<(), String> {
        let within = |name: &str, d: Duration| {
            if (MIN_CLOCK_DURATION..=MAX_CLOCK_DURATION).contains(&d) {
                Ok(())
            } else {
                Err(format!("{name} must be from 1 µs to one hour, got {} ns", d.as_nanos()))
            }
        };
        match *self {
            Clock::Lockstep { timeout, .. } => within("the lockstep timeout", timeout)?,
            Clock::Realtime { period, deadline, .. } => {
                within("the period", period)?;
                within("the deadline", deadline)?;
                if deadline > period {
                    return Err(format!(
                        "the deadline ({} ns) must not exceed the period ({} ns)",
                        deadline.as_nanos(),
                        period.as_nanos()
                    ));
                }
            }
        }
        if self.max_misses() == 0 {
            return Err("max_misses must be ≥ 1".into());
        }
        Ok(())
    }

    /// `lockstep` or `realtime`.
    pub fn name(&self) -> &'static str {
        match self {
            Clock::Lockstep { .. } => "lockstep",
            Clock::Realtime { .. } => "realtime",
        }
    }

    /// Consecutive ticks without a command after which the plant stops the loop.
    pub fn max_misses(&self) -> u64 {
        match *self {
            Clock::Lockstep { max_misses, .. } | Clock::Realtime { max_misses, .. } => max_misses,
        }
    }
}

/// How the processes wait when `--wait` is not given, by clock, as measured on this 2-core VM
/// (README, *Performance: The pipeline*): in lockstep only one stage works at a time and
/// spinning around each input cuts the tick cost ~2×; on the realtime clock, with other work on
/// the machine, a spinner's yields hand its core to that work for a whole time slice and short
/// periods miss more deadlines than with blocking, so realtime blocks unless asked.
pub fn default_waiting(clock: &Clock) -> Waiting {
    match clock {
        Clock::Lockstep { .. } => Waiting::Adaptive,
        Clock::Realtime { .. } => Waiting::Block,
    }
}

/// A duration as a whole number of nanoseconds in the file.
mod nanoseconds {
    use serde::{Deserialize, Deserializer, Serializer};
    use std::time::Duration;

    pub fn serialize<S: Serializer>(d: &Duration, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_u64(u64::try_from(d.as_nanos()).map_err(serde::ser::Error::custom)?)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Duration, D::Error> {
        Ok(Duration::from_nanos(u64::deserialize(d)?))
    }
}

/// What a controller process runs: a scheme, the no-op controller of transport benchmarks
/// (it answers u(k−1) at once), or a controller of one's own written outside auvmpc (it joins
/// a loop from outside, e.g. `scripts/py_controller.py --scheme custom`; `auv-controller`
/// cannot run it). In files: the scheme's name, `noop` or `custom`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ControllerKind {
    /// An MPC scheme.
    Scheme(Scheme),
    /// The no-op controller.
    Noop,
    /// A controller of one's own, joined from outside.
    Custom,
}

impl ControllerKind {
    /// The code of `Command::scheme` (the scheme's, 255 for the no-op controller).
    pub const NOOP_CODE: u32 = 255;
    /// The code of a controller of one's own.
    pub const CUSTOM_CODE: u32 = 254;

    /// `lmpc`, `nmpc`, `rnn`, …, or `noop`.
    pub fn name(self) -> &'static str {
        match self {
            ControllerKind::Scheme(s) => s.name(),
            ControllerKind::Noop => "noop",
            ControllerKind::Custom => "custom",
        }
    }

    /// The wire code.
    pub fn code(self) -> u32 {
        match self {
            ControllerKind::Scheme(s) => s.code(),
            ControllerKind::Noop => Self::NOOP_CODE,
            ControllerKind::Custom => Self::CUSTOM_CODE,
        }
    }

    /// The kind of wire code `code`, if it is one.
    pub fn from_code(code: u32) -> Option<Self> {
        match code {
            Self::NOOP_CODE => Some(ControllerKind::Noop),
            Self::CUSTOM_CODE => Some(ControllerKind::Custom),
            _ => Scheme::from_code(code).map(Self::Scheme),
        }
    }

    /// The kind named `name`, if it is one.
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "noop" => Some(ControllerKind::Noop),
            "custom" => Some(ControllerKind::Custom),
            _ => Scheme::from_name(name).map(Self::Scheme),
        }
    }

    /// The scheme, unless this is the no-op or a custom controller.
    pub fn scheme(self) -> Option<Scheme> {
        match self {
            ControllerKind::Scheme(s) => Some(s),
            ControllerKind::Noop | ControllerKind::Custom => None,
        }
    }
}

impl Serialize for ControllerKind {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl<'de> Deserialize<'de> for ControllerKind {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let name = String::deserialize(d)?;
        Self::from_name(&name).ok_or_else(|| {
            let known: Vec<&str> = Scheme::ALL.iter().map(|s| s.name()).chain(["noop", "custom"]).collect();
            serde::de::Error::custom(format!("unknown controller `{name}`, expected one of {}", known.join(", ")))
        })
    }
}

/// A controller started with the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerPlan {
    /// Its id (≥ 1), unique in the loop.
    pub id: u32,
    /// What it runs.
    pub kind: ControllerKind,
    /// Started outside the supervisor (`auvctl run --await-controller`, e.g.
    /// `scripts/py_controller.py`): the supervisor waits for it to join instead of starting it.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub outside: bool,
}

/// A swap planned ahead: from tick `tick` apply controller `id`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlannedSwap {
    /// The first tick the controller applies to (≥ 1, below the run's ticks).
    pub tick: u64,
    /// The controller (one of the plan's).
    pub id: u32,
}

/// One closed loop, resolved: what every process of it needs, and nothing to work out again.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunPlan {
    /// [`PLAN_VERSION`].
    pub version: u32,
    /// The scheme the run is named by (its summary's `scheme`) and its filter is paired with;
    /// the active controller's, but for the no-op controller of transport benchmarks.
    pub scheme: Scheme,
    /// The run seed: the disturbance and sensor-noise streams derive from it.
    pub seed: u64,
    /// Where every process writes its files.
    pub run_dir: PathBuf,
    /// The estimator (the chapter's pairing already resolved).
    pub filter: Filter,
    /// How every process waits (`--wait`).
    pub waiting: Waiting,
    /// Outside readers to wait for before tick 0 (`--wait-for-readers`).
    pub wait_for_readers: usize,
    /// The plant's clock.
    pub clock: Clock,
    /// The run's iceoryx2 domain.
    pub domain: Domain,
    /// The pid (as iceoryx2 stamps it, [`crate::ipc::senders`]) whose `auv/supervisor`
    /// samples the loop's processes obey: the process that made the plan (auvctl, the
    /// supervisor), or on the host of a controller joined over a link, that host's link
    /// (which relays the loop's orders there). Every other sender's orders are dropped.
    pub orders_from: u32,
    /// The controllers started with the loop; the first is the active one.
    pub controllers: Vec<ControllerPlan>,
    /// Swaps planned ahead, in increasing tick order.
    pub swaps: Vec<PlannedSwap>,
    /// The configuration, resolved (`estimator.filter` is [`RunPlan::filter`]).
    pub config: Config,
}

/// What a run is asked for, as the command line (or the experiment runner) gives it.
#[derive(Debug, Clone, PartialEq)]
pub struct RunRequest {
    /// The active controller's scheme.
    pub scheme: Scheme,
    /// Run the no-op controller as the active one instead (transport benchmarks).
    pub noop: bool,
    /// The active controller's id.
    pub id: u32,
    /// The run seed.
    pub seed: u64,
    /// The run directory.
    pub out: PathBuf,
    /// The plant's clock.
    pub clock: Clock,
    /// How the processes wait.
    pub waiting: Waiting,
    /// Standbys started with the loop: (scheme, id).
    pub standbys: Vec<(Scheme, u32)>,
    /// Planned swaps: (first tick, id).
    pub swaps: Vec<(u64, u32)>,
    /// Outside readers to wait for before tick 0.
    pub wait_for_readers: usize,
}

/// Why a plan could not be made or read.
#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    /// Options that contradict each other (what, and how to fix it).
    #[error("{0}")]
    Usage(String),
    /// The plan file could not be read.
    #[error("{}: cannot read the run plan: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The plan file is not a plan of this version (a syntax error, an unknown key, a wrong
    /// type, another version).
    #[error("{}: not a run plan of this auvmpc (format version {PLAN_VERSION}): {message}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The plan file could not be written.
    #[error("{}: cannot write the run plan: {source}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
}

impl PlanError {
    /// The exit code ([`crate::exit`]): every plan error is about its input, but a write.
    pub fn exit(&self) -> crate::exit::Exit {
        match self {
            PlanError::Write { .. } => crate::exit::Exit::Failed,
            _ => crate::exit::Exit::Usage,
        }
    }
}

impl RunPlan {
    /// The plan of `request` with `config` (validated already), in a fresh domain.
    ///
    /// # Errors
    /// [`PlanError::Usage`] if the controllers' ids clash, are too many, or a planned swap
    /// names an unknown controller or a tick the run does not reach.
    pub fn new(config: &Config, request: &RunRequest) -> Result<Self, PlanError> {
        let mut controllers = vec![ControllerPlan {
            id: request.id,
            kind: if request.noop { ControllerKind::Noop } else { ControllerKind::Scheme(request.scheme) },
            outside: false,
        }];
        controllers.extend(request.standbys.iter().map(|&(s, id)| ControllerPlan {
            id,
            kind: ControllerKind::Scheme(s),
            outside: false,
        }));
        let swaps = request.swaps.iter().map(|&(tick, id)| PlannedSwap { tick, id }).collect();
        let plan = Self {
            version: PLAN_VERSION,
            scheme: request.scheme,
            seed: request.seed,
            run_dir: request.out.clone(),
            filter: config.filter_choice(request.scheme),
            waiting: request.waiting,
            wait_for_readers: request.wait_for_readers,
            clock: request.clock,
            domain: Domain::unique(),
            orders_from: crate::ipc::senders::own_pid(),
            controllers,
            swaps,
            config: config.resolved_for(request.scheme),
        };
        plan.check()?;
        Ok(plan)
    }

    /// Distinct ids, at most [`MAX_CONTROLLERS`], and planned swaps to known controllers at
    /// ticks the run reaches, in order.
    fn check(&self) -> Result<(), PlanError> {
        let usage = |m: String| Err(PlanError::Usage(m));
        if self.orders_from == 0 {
            return usage("orders_from = 0: the plan names no process whose orders the loop obeys".into());
        }
        self.clock.check().map_err(|m| PlanError::Usage(format!("the clock: {m}")))?;
        if let Some(refusal) = crate::ipc::services::outside_readers_refusal(self.wait_for_readers, false) {
            return usage(refusal);
        }
        let mut ids: Vec<u32> = Vec::new();
        for c in &self.controllers {
            if c.id == 0 {
                return usage("controller ids start at 1".into());
            }
            if ids.contains(&c.id) {
                return usage(format!(
                    "--standby {}:{}: id {} is taken; give each controller its own id",
                    c.kind.name(),
                    c.id,
                    c.id
                ));
            }
            ids.push(c.id);
        }
        // The estimator is stored resolved for the processes; it must be what the
        // configuration resolves to, which the summary reports.
        let resolved = self.config.filter_choice(self.scheme);
        if self.filter != resolved {
            return usage(format!(
                "filter = \"{}\", but the configuration resolves estimator.filter to \"{}\" for {}; make them agree",
                self.filter.name(),
                resolved.name(),
                self.scheme
            ));
        }
        if ids.len() > MAX_CONTROLLERS {
            return usage(format!("{} controllers; at most {MAX_CONTROLLERS} fit one loop", ids.len()));
        }
        let ticks = self.config.scenario.ticks;
        let mut previous = 0;
        for &PlannedSwap { tick, id } in &self.swaps {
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

    /// The plan with its active controller started outside the supervisor: the loop waits,
    /// before tick 0, for a controller with that id and scheme to join (its heartbeat on
    /// `auv/status`), and applies its commands from tick 0.
    pub fn with_outside_active(mut self) -> Self {
        self.controllers[0].outside = true;
        self
    }

    /// The active controller at tick 0.
    pub fn active(&self) -> ControllerPlan {
        self.controllers[0]
    }

    /// The controller with `id`, if the plan starts one.
    pub fn controller(&self, id: u32) -> Option<ControllerPlan> {
        self.controllers.iter().copied().find(|c| c.id == id)
    }

    /// The plan as TOML.
    pub fn to_toml(&self) -> String {
        let header = format!(
            "# auvmpc run plan (format version {PLAN_VERSION}): every process of this loop reads it.\n\
             # Durations in nanoseconds; `config` is the resolved configuration.\n"
        );
        header + &crate::record::to_toml(self)
    }

    /// Writes the plan to `path`.
    pub fn write(&self, path: &Path) -> Result<(), PlanError> {
        std::fs::write(path, self.to_toml()).map_err(|source| PlanError::Write { path: path.to_path_buf(), source })
    }

    /// Reads a plan file; refuses one of another version, with an unknown key, or whose
    /// values do not make a plan.
    ///
    /// A plan file is checked as the command line is ([`Self::check`], the configuration's
    /// validation), read as a configuration file is (a regular file of at most
    /// [`crate::config::MAX_INPUT_BYTES`]), and its `run_dir` must be the directory it is in:
    /// a process writes nowhere else, and creates no directory tree.
    pub fn read(path: &Path) -> Result<Self, PlanError> {
        let text = crate::config::read_input_file(path)
            .map_err(|source| PlanError::Read { path: path.to_path_buf(), source })?;
        let plan = Self::from_toml(&text, path)?;
        let invalid = |message: String| PlanError::Invalid { path: path.to_path_buf(), message };
        let home = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
        let same = match (std::fs::canonicalize(home), std::fs::canonicalize(&plan.run_dir)) {
            (Ok(a), Ok(b)) => a == b,
            _ => false,
        };
        if !same {
            return Err(invalid(format!(
                "its run_dir = \"{}\" is not the directory the plan is in ({}): a process writes into its plan's directory only",
                plan.run_dir.display(),
                home.display()
            )));
        }
        Ok(plan)
    }

    /// A plan from its TOML, read from `path` (a file, or where it came from, for messages);
    /// refused as [`RunPlan::read`] refuses a file.
    pub fn from_toml(text: &str, path: &Path) -> Result<Self, PlanError> {
        let invalid = |message: String| PlanError::Invalid { path: path.to_path_buf(), message };
        // The version first, so that another version is named as such rather than as its
        // first unknown key.
        let version = toml::from_str::<toml::Table>(text)
            .map_err(|e| invalid(e.message().to_owned()))?
            .get("version")
            .and_then(toml::Value::as_integer);
        if version != Some(i64::from(PLAN_VERSION)) {
            let found = version.map_or_else(|| "none".to_owned(), |v| v.to_string());
            return Err(invalid(format!("its `version` is {found}")));
        }
        let plan: Self = toml::from_str(text).map_err(|e| invalid(e.to_string().trim().replace('\n', " ")))?;
        plan.check().map_err(|e| invalid(e.to_string()))?;
        crate::config::validate::validate(&plan.config)
            .map_err(|p| invalid(format!("config.{}: {}", p.key, p.message)))?;
        // A plan holds its weights resolved: under `bryson` they must be Bryson's.
        let weights = crate::config::tuning::Explicit { state_weight: true, input_rate_weight: true };
        crate::config::tuning::resolve_tuning(&mut plan.config.clone(), weights)
            .map_err(|p| invalid(format!("config.{}: {}", p.key, p.message)))?;
        Ok(plan)
    }
}

/// One closed loop of an experiment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct RunSpec {
    /// The reading: which settings of the configuration the loop runs with.
    pub reading: Reading,
    /// The scheme.
    pub scheme: Scheme,
    /// N.
    pub horizon: usize,
    /// Nu.
    pub control_horizon: usize,
    /// The seed.
    pub seed: u64,
    /// The scenario cell: an index into `experiment.cells` (0 when it has none).
    pub cell: usize,
    /// The estimator's disturbance model.
    pub disturbance: DisturbanceModel,
}

impl RunSpec {
    /// The run's directory name in `experiment`, e.g. `chapter-rnn-N9-Nu1-s007`, with the
    /// cell's name and the disturbance model after the reading when the experiment sweeps
    /// them (`ours-far3-input-nmpc-N9-Nu1-s007`).
    pub fn dir_name(&self, experiment: &Config) -> String {
        let x = &experiment.experiment;
        let mut name = self.reading.name().to_owned();
        if let Some(cell) = crate::config::experiment_cell(experiment, self.cell) {
            name = format!("{name}-{}", cell.name);
        }
        if !x.disturbance_models.is_empty() {
            name = format!("{name}-{}", self.disturbance);
        }
        format!("{name}-{}-N{}-Nu{}-s{:03}", self.scheme, self.horizon, self.control_horizon, self.seed)
    }

    /// The experiment's configuration under this run's reading and cell, with its horizons and
    /// disturbance model.
    ///
    /// # Panics
    /// If a cell of `experiment` does not apply: [`crate::config::validate::validate`] refuses
    /// such a configuration, so a loaded one always applies.
    pub fn config(&self, experiment: &Config) -> Config {
        let mut c = experiment.for_reading(self.reading);
        if let Some(cell) = crate::config::experiment_cell(experiment, self.cell) {
            c = crate::config::overrides::with_cell(&c, &cell).unwrap_or_else(|e| panic!("an unvalidated cell: {e}"));
        }
        c.experiment.cells.clear();
        c.experiment.grid = None;
        c.mpc.horizon = self.horizon;
        c.mpc.control_horizon = self.control_horizon;
        c.estimator.disturbance = self.disturbance;
        c
    }

    /// The plan of this loop: lockstep, one controller (id 1), into `out`.
    pub fn plan(&self, experiment: &Config, out: &Path) -> Result<RunPlan, PlanError> {
        let request = RunRequest {
            scheme: self.scheme,
            noop: false,
            id: 1,
            seed: self.seed,
            out: out.to_path_buf(),
            clock: Clock::LOCKSTEP,
            waiting: default_waiting(&Clock::LOCKSTEP),
            standbys: Vec::new(),
            swaps: Vec::new(),
            wait_for_readers: 0,
        };
        RunPlan::new(&self.config(experiment), &request)
    }
}

/// Every loop of the experiment in `config` — reading × cell × disturbance model × Nu × N ×
/// scheme × seed — in the order they are run (reading by reading, cell by cell, seeds inside).
pub fn experiment_runs(config: &Config) -> Vec<RunSpec> {
    let x = &config.experiment;
    let or = |listed: &[usize], default: usize| if listed.is_empty() { vec![default] } else { listed.to_vec() };
    let horizons = or(&x.horizons, config.mpc.horizon);
    let controls = or(&x.control_horizons, config.mpc.control_horizon);
    // A cell that sets `estimator.disturbance` itself runs with it when no models are listed;
    // so does a reading (the chapter's have none).
    let cells = crate::config::experiment_cells(config);
    let models = |reading: Reading| -> Vec<Vec<DisturbanceModel>> {
        let base = config.for_reading(reading);
        match cells.as_slice() {
            [] => vec![x.models_or(base.estimator.disturbance)],
            cells => cells
                .iter()
                .map(|cell| {
                    let own = crate::config::overrides::with_cell(&base, cell)
                        .map_or(base.estimator.disturbance, |c| c.estimator.disturbance);
                    x.models_or(own)
                })
                .collect(),
        }
    };
    let mut runs = Vec::new();
    for &reading in &x.readings {
        for (cell, models) in models(reading).iter().enumerate() {
            for &disturbance in models {
                for &control_horizon in &controls {
                    // The envelope sweeps Nu past its smallest N: a move more than the
                    // horizon is no loop ([`crate::config::validate`] refuses it elsewhere).
                    for &horizon in horizons.iter().filter(|&&n| control_horizon <= n) {
                        for &scheme in &x.schemes {
                            for seed in x.first_seed..x.first_seed + x.seeds {
                                let spec =
                                    RunSpec { reading, scheme, horizon, control_horizon, seed, cell, disturbance };
                                runs.push(spec);
                            }
                        }
                    }
                }
            }
        }
    }
    runs
}

/// A finished loop of an experiment.
#[derive(Debug, Clone)]
pub struct RunResult {
    /// What it was.
    pub spec: RunSpec,
    /// Its run directory.
    pub dir: PathBuf,
    /// Its summary.
    pub summary: RunSummary,
    /// The machine it ran on, when the experiment was sharded (`auvctl exp --shard`).
    pub host: Option<String>,
}

/// Where one shard of a merged experiment ran (`auvctl exp merge`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ShardOrigin {
    /// `I/N`.
    pub shard: String,
    /// The machines its invocations ran on, in order.
    pub hosts: Vec<String>,
    /// Its loops.
    pub loops: usize,
    /// Wall time of its invocations' loops, summed (s).
    pub wall_s: f64,
    /// Loops it ran at once (the most of any invocation).
    pub jobs: usize,
}

/// The finished loops of an experiment and how long they took: what its report is made of.
#[derive(Debug, Clone)]
pub struct ExperimentResults {
    /// The experiment directory.
    pub dir: PathBuf,
    /// Every finished run, in plan order.
    pub results: Vec<RunResult>,
    /// Wall time of the invocation's runs.
    pub wall: Duration,
    /// Loops run at once.
    pub jobs: usize,
    /// The shards it was merged from (none for an experiment run in one piece).
    pub shards: Vec<ShardOrigin>,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn request() -> RunRequest {
        RunRequest {
            scheme: Scheme::Nmpc,
            noop: false,
            id: 1,
            seed: 7,
            out: PathBuf::from("/tmp/run"),
            clock: Clock::Realtime {
                period: Duration::from_millis(200),
                deadline: Duration::from_nanos(100_000_001),
                max_misses: 5,
            },
            waiting: Waiting::Block,
            standbys: vec![(Scheme::Lmpc, 2)],
            swaps: vec![(50, 2)],
            wait_for_readers: 1,
        }
    }

    #[test]
    fn a_plan_written_and_read_back_is_equal_and_resolved() {
        let plan = RunPlan::new(&Config::default(), &request()).unwrap();
        assert_eq!(plan.filter, Filter::Ekf);
        assert_eq!(plan.config.estimator.filter, crate::config::FilterChoice::Ekf, "no `auto` left");
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(PLAN_FILE);
        // A plan names the directory it is in; one written elsewhere is refused.
        plan.write(&path).unwrap();
        let refused = RunPlan::read(&path).unwrap_err().to_string();
        assert!(refused.contains("is not the directory the plan is in"), "{refused}");
        let plan = RunPlan { run_dir: dir.path().to_path_buf(), ..plan };
        plan.write(&path).unwrap();
        assert_eq!(RunPlan::read(&path).unwrap(), plan);
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.contains("deadline_ns = 100000001"), "exact durations:\n{text}");
        // Without `--wait`: spin around each input in lockstep, block on the realtime clock.
        assert_eq!(default_waiting(&Clock::LOCKSTEP), Waiting::Adaptive);
        assert_eq!(default_waiting(&request().clock), Waiting::Block);
        for waiting in [Waiting::Block, Waiting::Spin, Waiting::Adaptive] {
            let out = dir.path().to_path_buf();
            let plan = RunPlan::new(&Config::default(), &RunRequest { waiting, out, ..request() }).unwrap();
            plan.write(&path).unwrap();
            assert_eq!(RunPlan::read(&path).unwrap().waiting, waiting);
            let text = std::fs::read_to_string(&path).unwrap();
            assert!(text.contains(&format!("waiting = \"{}\"", waiting.name())), "{text}");
        }
    }

    #[test]
    fn a_plan_with_an_unknown_key_or_another_version_is_refused() {
        let plan = RunPlan::new(&Config::default(), &request()).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(PLAN_FILE);
        for (from, to, words) in [
            (&*format!("version = {PLAN_VERSION}"), "version = 99", "its `version` is 99"),
            ("seed = 7", "seed = 7\nseeed = 8", "unknown field `seeed`"),
            ("kind = \"lmpc\"", "kind = \"pid\"", "unknown controller `pid`"),
            ("max_misses = 5", "max_misses = 5\njitter_ns = 3", "unknown field `jitter_ns`"),
            ("waiting = \"block\"", "waiting = \"busy_poll\"", "unknown variant `busy_poll`"),
        ] {
            let text = plan.to_toml().replacen(from, to, 1);
            std::fs::write(&path, text).unwrap();
            let e = RunPlan::read(&path).unwrap_err();
            assert!(e.to_string().contains(words), "{from} → {to}: {e}");
            assert_eq!(e.exit(), crate::exit::Exit::Usage);
        }
    }

    #[test]
    fn controllers_and_swaps_are_checked() {
        let mut clash = request();
        clash.standbys = vec![(Scheme::Lmpc, 1)];
        assert!(RunPlan::new(&Config::default(), &clash).unwrap_err().to_string().contains("id 1 is taken"));
        let mut late = request();
        late.swaps = vec![(100, 2)];
        assert!(RunPlan::new(&Config::default(), &late).unwrap_err().to_string().contains("1..100"));
    }

    #[test]
    fn the_experiment_plans_have_the_chapters_sizes() {
        // The chapter's three schemes and MPC-QP under three readings, 20 seeds each.
        assert_eq!(experiment_runs(&Config::default()).len(), 3 * 80);
        let path = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/config/exp2.toml"));
        let exp2 = crate::config::load(Some(path), &[]).unwrap();
        let runs = experiment_runs(&exp2.config);
        assert_eq!(runs.len(), 4 * 3 * 4 * 20);
        assert!(runs.iter().all(|r| r.control_horizon <= r.horizon));
    }
}
