//! `auvctl replay`: a controller re-run, in this process, on the estimates a pipeline run
//! recorded, to debug it without the vehicle.
//!
//! The inputs of tick k are rebuilt from `run.log`: x̂(k) as the plant received it, the
//! set-point of the run's configuration, and the applied τ(k−1) (zero at k = 0) — what the
//! estimator forwarded to every controller. The controller steps on exactly the ticks the
//! recorded process answered (`timing.csv` lists every command the plant received, late ones
//! included), so its warm starts evolve as they did. Each answer is compared bit for bit with
//! the recorded command (`run.log` holds the ones received in time).
//!
//! With another scheme, the replay is a counterfactual: that controller on the same estimates
//! and the same applied inputs at every tick, written as CSV beside what was applied.

use crate::config::{Config, ConfigError};
use crate::control::fallback::{decode_status, status_code, status_name};
use crate::control::{ControlInput, Controller, Scheme};
use crate::record::events::{controller_schemes, read_events};
use crate::record::run_log::{RunLog, read_run_log_file};
use crate::record::{FormatError, RecordError, controller_inputs_along, file_error, read_timing};
use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Why a replay could not run.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// A file of the run is missing (the message says which, and what to check).
    #[error("{0}")]
    Missing(String),
    /// A file of the run is unreadable or malformed (the message names it).
    #[error(transparent)]
    Record(#[from] RecordError),
    /// The run's configuration, or a `--set` override, is bad.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The run cannot be replayed (the message says why).
    #[error("{0}")]
    Unsupported(String),
    /// The controller id never ran in this run.
    #[error("controller {id} never ran in {dir}; its controllers: {known}")]
    UnknownController {
        /// The id asked for.
        id: u32,
        /// The run directory.
        dir: PathBuf,
        /// The ids and schemes that did run.
        known: String,
    },
}

/// A replayed command differs from the recorded one (the outcome says where); exit 3.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("the replay differs from the recording")]
pub struct Differs;

impl ReplayError {
    /// The exit code ([`crate::exit`]): every replay error is about its input.
    pub fn exit(&self) -> crate::exit::Exit {
        crate::exit::Exit::Usage
    }
}

/// What to replay.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayOptions {
    /// The recorded controller to check (or whose estimates a counterfactual uses).
    pub id: u32,
    /// Another scheme: write the counterfactual instead of checking.
    pub scheme: Option<Scheme>,
    /// `key=value` overrides on the run's configuration (to see which tick a change affects).
    pub overrides: Vec<String>,
    /// Where the counterfactual CSV goes [default: RUN_DIR/replay-<scheme>.csv].
    pub out: Option<PathBuf>,
}

/// How the replay went.
#[derive(Debug, Clone, PartialEq)]
pub enum ReplayOutcome {
    /// Every compared command equal, bit for bit.
    Identical {
        /// The controller.
        id: u32,
        /// Its scheme.
        scheme: Scheme,
        /// Ticks stepped.
        stepped: usize,
        /// Ticks compared (answered in time, so in `run.log`).
        compared: usize,
    },
    /// The first difference.
    Differs {
        /// The controller.
        id: u32,
        /// Its scheme.
        scheme: Scheme,
        /// The tick.
        tick: u64,
        /// `tau_x`, `tau_y`, `tau_n`, `iterations` or `status`.
        field: &'static str,
        /// The recorded value.
        recorded: String,
        /// The replayed value.
        replayed: String,
        /// Ticks compared equal before it.
        equal_before: usize,
    },
    /// The counterfactual was written.
    Counterfactual {
        /// The scheme run.
        scheme: Scheme,
        /// The CSV.
        path: PathBuf,
        /// Ticks.
        ticks: usize,
        /// Largest |τ_counterfactual − τ_applied| per input (N, N, N·m).
        max_abs_difference: [f64; 3],
    },
}

/// Replays controller `options.id` of the run in `dir`.
pub fn replay(dir: &Path, options: &ReplayOptions) -> Result<ReplayOutcome, ReplayError> {
    let config_path = dir.join("config.toml");
    if !config_path.exists() {
        return Err(ReplayError::Missing(format!(
            "{}: missing: is this the run directory of an `auvctl run`?",
            config_path.display()
        )));
    }
    let config = crate::config::load(Some(&config_path), &options.overrides)?.config;
    if config.estimator.disturbance == crate::config::DisturbanceModel::Input {
        return Err(ReplayError::Unsupported(format!(
            "{}: estimator.disturbance = \"input\": the controllers predicted with the disturbance estimate d̂, which run.log does not record, so a replay could not reproduce them",
            config_path.display()
        )));
    }
    let log_path = dir.join("run.log");
    let log = read_run_log_file(&log_path)?;
    let rows = log
        .ticks
        .iter()
        .map(|t| t.row())
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| RecordError::Format(FormatError { file: Some(log_path.clone()), ..e }))?;
    let inputs = controller_inputs_along(&rows, &config.reference_path());

    if let Some(scheme) = options.scheme {
        return counterfactual(dir, &config, &log, &inputs, scheme, options);
    }
    let events_path = dir.join("events.jsonl");
    let events = read_events(&events_path)?;
    let known: BTreeMap<u32, Scheme> = controller_schemes(&events)
        .into_iter()
        .filter_map(|(id, name)| Some((id, Scheme::from_name(&name)?)))
        .collect();
    let Some(&scheme) = known.get(&options.id) else {
        let list: Vec<String> = known.iter().map(|(id, s)| format!("{id} {s}")).collect();
        return Err(ReplayError::UnknownController {
            id: options.id,
            dir: dir.to_path_buf(),
            known: if list.is_empty() { "none recorded".into() } else { list.join(", ") },
        });
    };
    let timing_path = dir.join("timing.csv");
    let timing = std::fs::File::open(&timing_path)
        .map_err(|e| RecordError::from(file_error(&timing_path)(e)))
        .and_then(|f| read_timing(f).map_err(|e| e.in_file(&timing_path)))?;
    let answered: BTreeSet<u64> = timing.iter().filter(|r| r.controller == options.id).map(|r| r.tick).collect();

    let mut controller = config.controller(scheme);
    let (mut stepped, mut compared) = (0, 0);
    for input in inputs.iter().filter(|i| answered.contains(&i.tick)) {
        let out = controller.step(input);
        // As the controller process does once its command is out.
        controller.prepare();
        stepped += 1;
        let Some(recorded) =
            log.ticks.get(input.tick as usize).and_then(|t| t.commands.iter().find(|c| c.controller == options.id))
        else {
            continue; // answered late: not in run.log, but stepped to keep the warm start
        };
        let differs = |field, recorded: String, replayed: String| ReplayOutcome::Differs {
            id: options.id,
            scheme,
            tick: input.tick,
            field,
            recorded,
            replayed,
            equal_before: compared,
        };
        for (i, field) in ["tau_x", "tau_y", "tau_n"].into_iter().enumerate() {
            if recorded.tau[i].to_bits() != out.command[i].to_bits() {
                return Ok(differs(field, format!("{:?}", recorded.tau[i]), format!("{:?}", out.command[i])));
            }
        }
        if recorded.iterations != out.iterations {
            return Ok(differs("iterations", recorded.iterations.to_string(), out.iterations.to_string()));
        }
        if recorded.status != status_code(out.status, out.fallback) {
            let name = |code| decode_status(code).map_or("unknown".into(), |(s, f)| status_name(s, f));
            return Ok(differs("status", name(recorded.status), status_name(out.status, out.fallback)));
        }
        compared += 1;
    }
    Ok(ReplayOutcome::Identical { id: options.id, scheme, stepped, compared })
}

/// The counterfactual CSV header.
pub const COUNTERFACTUAL_HEADER: &str =
    "tick,t,tau_x,tau_y,tau_n,applied_tau_x,applied_tau_y,applied_tau_n,applied_by,iterations,status";

fn counterfactual(
    dir: &Path,
    config: &Config,
    log: &RunLog,
    inputs: &[ControlInput],
    scheme: Scheme,
    options: &ReplayOptions,
) -> Result<ReplayOutcome, ReplayError> {
    let path = options.out.clone().unwrap_or_else(|| dir.join(format!("replay-{scheme}.csv")));
    let mut controller = config.controller(scheme);
    let mut csv = format!("{COUNTERFACTUAL_HEADER}\n");
    let mut max_abs_difference = [0.0f64; 3];
    for (input, tick) in inputs.iter().zip(&log.ticks) {
        let out = controller.step(input);
        controller.prepare();
        let c = out.command;
        let a = tick.command;
        for (i, m) in max_abs_difference.iter_mut().enumerate() {
            *m = m.max((c[i] - a[i]).abs());
        }
        let _ = writeln!(
            csv,
            "{},{:?},{:?},{:?},{:?},{:?},{:?},{:?},{},{},{}",
            tick.tick,
            tick.t,
            c[0],
            c[1],
            c[2],
            a[0],
            a[1],
            a[2],
            tick.controller,
            out.iterations,
            status_name(out.status, out.fallback)
        );
    }
    std::fs::write(&path, csv).map_err(|e| RecordError::from(file_error(&path)(e)))?;
    Ok(ReplayOutcome::Counterfactual { scheme, path, ticks: inputs.len(), max_abs_difference })
}

impl std::fmt::Display for ReplayOutcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ReplayOutcome::Identical { id, scheme, stepped, compared } => write!(
                f,
                "controller {id} ({scheme}): bit-identical — {compared} recorded commands compared \
                 (τ, iterations, status), {stepped} ticks stepped"
            ),
            ReplayOutcome::Differs { id, scheme, tick, field, recorded, replayed, equal_before } => write!(
                f,
                "controller {id} ({scheme}): first difference at tick {tick}, {field}: recorded {recorded}, \
                 replayed {replayed} ({equal_before} commands equal before it)"
            ),
            ReplayOutcome::Counterfactual { scheme, path, ticks, max_abs_difference: d } => write!(
                f,
                "{scheme} on the recorded inputs, {ticks} ticks: {}\n  largest |τ − τ applied|: \
                 X {:.3} N, Y {:.3} N, N {:.3} N·m",
                path.display(),
                d[0],
                d[1],
                d[2]
            ),
        }
    }
}
