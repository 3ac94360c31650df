//! `auvctl exp`: every closed loop of an experiment — reading × scheme × N × Nu × seed —
//! through the process pipeline (lockstep), or in this process (`experiment.runner =
//! "in_process"`), then its report.
//!
//! An experiment directory `<out>/<name>/<UTC timestamp>/` is never overwritten;
//! `<out>/<name>/latest` points at the newest. Each loop is an ordinary run directory under
//! `runs/`. An interrupted experiment keeps its finished runs and can be resumed with
//! `--resume DIR`, which reruns only the runs without a `summary.json`.
//!
//! `--shard I/N` runs only shard I of N into `<out>/<name>/shard-<I>-of-<N>/` ([`shard`]);
//! `auvctl exp merge` makes the experiment of its shards ([`merge`]).

pub mod merge;
pub mod shard;

use crate::config::Config;
use crate::config::{ReportKind, Runner};
use crate::pipeline::PipelineError;
use crate::pipeline::supervisor::{SupervisorOptions, record_divergence, run as run_loop};
use crate::pipeline::warm::WarmLoops;
use crate::plan::{ExperimentResults, RunPlan, RunResult, RunSpec, experiment_runs};
use crate::record::budget::{self, BudgetError, Pace, RunFiles};
use crate::record::file_error;
use crate::record::lock::DirLock;
use crate::record::summary::RunSummary;
use std::fs;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
#[cfg(test)]
use std::time::Duration;
use std::time::{SystemTime, UNIX_EPOCH};

/// What `auvctl exp` was asked for.
#[derive(Debug, Clone)]
pub struct ExperimentOptions {
    /// Where `<name>/<timestamp>/` goes.
    pub out: PathBuf,
    /// Loops run at once (capped at the number of cores).
    pub jobs: usize,
    /// Continue this experiment directory instead of starting a new one.
    pub resume: Option<PathBuf>,
    /// Where the `auv-*` binaries are.
    pub bin_dir: PathBuf,
    /// Draw a progress bar on stderr.
    pub progress: bool,
    /// Run only this shard of the experiment, in its own directory.
    pub shard: Option<shard::Shard>,
    /// New processes for every loop, as `auvctl run` starts them, instead of one set per job
    /// kept from loop to loop ([`WarmLoops`]).
    pub fresh_processes: bool,
}

/// Why an experiment did not complete.
#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    /// A file could not be written or read.
    #[error(transparent)]
    File(#[from] crate::record::FileError),
    /// `--resume` named something that is not an experiment directory of this experiment.
    #[error("{0}")]
    BadResume(String),
    /// Ctrl-C or SIGTERM.
    #[error(
        "interrupted after {done} of {total} runs; the finished runs are kept in {}. Resume with: {resume}",
        dir.display()
    )]
    Interrupted {
        /// Runs finished.
        done: usize,
        /// Runs planned.
        total: usize,
        /// The experiment directory.
        dir: PathBuf,
        /// The command that continues it ([`resume_command`]).
        resume: String,
    },
    /// Some runs failed; the others are reported.
    #[error("{failed} of {total} runs failed (first: {first}); their logs are in {}", dir.display())]
    RunsFailed {
        /// Runs that failed.
        failed: usize,
        /// Runs planned.
        total: usize,
        /// The first failure.
        first: String,
        /// Its exit code: the experiment exits with it.
        exit: crate::exit::Exit,
        /// The experiment directory.
        dir: PathBuf,
    },
    /// Another `auvctl exp` holds the experiment directory (a second `--resume` of it).
    #[error(transparent)]
    Busy(#[from] crate::record::lock::LockError),
    /// Writing the report failed.
    #[error("writing the report: {0}")]
    Report(String),
    /// The experiment would write more than an experiment directory may hold, or than the
    /// disk has free.
    #[error(transparent)]
    Budget(#[from] BudgetError),
    /// A shard that cannot be run: more shards than loops, or its directory holds another.
    #[error("{0}")]
    BadShard(String),
    /// The envelope report without `[experiment.grid]`.
    #[error("{0}")]
    NoGrid(String),
}

impl ExperimentError {
    /// The exit code ([`crate::exit`]): 2 for a bad or busy `--resume` or a refused size, 130 for an
    /// interrupt, a failed run's own code, 1 otherwise.
    pub fn exit(&self) -> crate::exit::Exit {
        use crate::exit::Exit;
        match self {
            ExperimentError::BadResume(_)
            | ExperimentError::Busy(_)
            | ExperimentError::Budget(_)
            | ExperimentError::BadShard(_)
            | ExperimentError::NoGrid(_) => Exit::Usage,
            ExperimentError::Interrupted { .. } => Exit::Interrupted,
            ExperimentError::RunsFailed { exit, .. } => *exit,
            ExperimentError::File(_) | ExperimentError::Report(_) => Exit::Failed,
        }
    }
}

/// `YYYYmmdd-HHMMSS` in UTC (civil-from-days, Hinnant 2013).
fn timestamp(now: SystemTime) -> String {
    let secs = now.duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs());
    let (days, rem) = ((secs / 86_400) as i64, secs % 86_400);
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!("{year:04}{month:02}{day:02}-{:02}{:02}{:02}", rem / 3600, rem % 3600 / 60, rem % 60)
}

/// A new experiment directory that did not exist before (a suffix is added within a second).
fn new_directory(root: &Path) -> Result<PathBuf, ExperimentError> {
    fs::create_dir_all(root).map_err(file_error(root))?;
    let stamp = timestamp(crate::clock::wall());
    for attempt in 0..100 {
        let name = if attempt == 0 { stamp.clone() } else { format!("{stamp}-{attempt}") };
        let dir = root.join(name);
        match fs::create_dir(&dir) {
            Ok(()) => return Ok(dir),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(file_error(dir)(e).into()),
        }
    }
    Err(ExperimentError::Report(format!("{}: no free directory name", root.display())))
}

/// Points `<root>/latest` at `dir` (replacing the link atomically).
fn point_latest(root: &Path, dir: &Path) -> Result<(), ExperimentError> {
    let target = dir.file_name().map(PathBuf::from).unwrap_or_else(|| dir.to_path_buf());
    let tmp = root.join(".latest.tmp");
    let _ = fs::remove_file(&tmp);
    std::os::unix::fs::symlink(&target, &tmp).map_err(file_error(tmp.clone()))?;
    Ok(fs::rename(&tmp, root.join("latest")).map_err(file_error(root.join("latest")))?)
}

fn read_summary(dir: &Path) -> Option<RunSummary> {
    serde_json::from_str(&fs::read_to_string(dir.join("summary.json")).ok()?).ok()
}

/// The cores of this machine.
pub fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, std::num::NonZero::get)
}

/// The experiment's finished runs, and the lock of its directory: hold it until the report
/// is written.
#[derive(Debug)]
pub struct ExperimentRuns {
    /// What the report is made of.
    pub results: ExperimentResults,
    /// The experiment directory's lock, held until this value is dropped.
    pub lock: DirLock,
    /// The shard's manifest, when a shard was run.
    pub shard: Option<shard::ShardManifest>,
}

/// The report's own files: the figures grow with the ticks (~0.9 KB per tick measured on
/// experiment 1 at 100 and 1000 ticks), the rest is small.
const REPORT_BYTES_PER_TICK: u64 = 1 << 10;
const REPORT_BYTES: u64 = 1 << 20;
/// The merged latency logs: one interval per run and file.
const MERGED_BYTES_PER_RUN: u64 = 2 << 10;

/// Refuses an experiment whose runs and report together would exceed the budget of a run
/// directory or the free space of `out`, before anything is written.
fn check_budget(config: &Config, planned: &[RunSpec], out: &Path) -> Result<(), BudgetError> {
    let mut total = REPORT_BYTES.saturating_add(config.scenario.ticks.saturating_mul(REPORT_BYTES_PER_TICK));
    for spec in planned {
        let run =
            RunFiles { ticks: spec.config(config).scenario.ticks, controllers: 1, pace: Pace::Lockstep, qp_numbers: 0 };
        total = total.saturating_add(run.bytes()).saturating_add(MERGED_BYTES_PER_RUN);
    }
    let detail = || format!("{} runs of {} ticks", planned.len(), config.scenario.ticks);
    budget::check("the experiment", total, detail, out)
}

/// Runs (or resumes) the experiment's loops. The report is written by
/// [`crate::report::experiment::write_report`].
pub fn run(config: &Config, options: &ExperimentOptions) -> Result<ExperimentRuns, ExperimentError> {
    // Not in `validate`: a cell's own configuration (which has no grid) is validated too.
    if config.experiment.report == ReportKind::Envelope && config.experiment.grid.is_none() {
        return Err(ExperimentError::NoGrid(
            "experiment.report = \"envelope\" needs its axes: give [experiment.grid] (see config/envelope.toml)".into(),
        ));
    }
    if options.fresh_processes && config.experiment.runner == Runner::InProcess {
        tracing::warn!("--fresh-processes has no effect: experiment.runner = \"in_process\" starts no processes");
    }
    let planned = match options.shard {
        Some(s) => shard_plan(config, s)?,
        None => experiment_runs(config),
    };
    check_budget(config, &planned, &options.out)?;
    let (dir, mut manifest) = match options.shard {
        Some(s) => {
            let (dir, manifest) = open_shard(config, options, s)?;
            (dir, Some(manifest))
        }
        None => (open_directory(config, options)?, None),
    };
    // Held until the report is written: a second `--resume` of this directory is refused.
    let lock = DirLock::acquire(&dir)?;
    if manifest.is_some() {
        // Read again under the lock: an invocation that ended meanwhile has recorded itself.
        manifest = Some(shard::ShardManifest::read(&dir).map_err(ExperimentError::BadShard)?);
    }
    let runs_dir = dir.join("runs");
    fs::create_dir_all(&runs_dir).map_err(file_error(runs_dir.clone()))?;
    let todo = unfinished(config, &planned, &runs_dir)?;
    let jobs = options.jobs.clamp(1, cores());
    let bar = progress_bar(options.progress, &config.experiment.name, planned.len(), planned.len() - todo.len());

    let started = crate::clock::now();
    let (stopped, failures) = run_loops(config, options, &todo, &runs_dir, jobs, &bar);
    bar.finish_and_clear();
    let wall = started.elapsed();

    let results: Vec<RunResult> = planned
        .iter()
        .filter_map(|spec| {
            let run_dir = runs_dir.join(spec.dir_name(config));
            read_summary(&run_dir).map(|summary| RunResult { spec: *spec, dir: run_dir, summary, host: None })
        })
        .collect();
    let mut results = results;
    if let Some(manifest) = &mut manifest {
        record_invocation(config, manifest, &dir, &todo, &results, wall, jobs)?;
        let hosts = manifest.hosts();
        for r in &mut results {
            r.host = hosts.get(shard::run_name(&r.spec, config).as_str()).map(|h| (*h).to_owned());
        }
    }
    if stopped {
        let resume = resume_command(&dir, options.shard.map(|s| (s, options.out.as_path())));
        return Err(ExperimentError::Interrupted { done: results.len(), total: planned.len(), dir, resume });
    }
    if let Some((spec, message, exit)) = failures.first() {
        return Err(ExperimentError::RunsFailed {
            failed: failures.len(),
            total: planned.len(),
            first: format!("{}: {message}", spec.dir_name(config)),
            exit: *exit,
            dir,
        });
    }
    let results = ExperimentResults { dir, results, wall, jobs, shards: Vec::new() };
    Ok(ExperimentRuns { results, lock, shard: manifest })
}

/// The command that continues the experiment (or shard) in `dir` where it stopped: from the
/// resolved configuration the directory holds (`dir/config.toml`, which the experiment was
/// checked against: whatever `--config` and `--set` made it), so it works however the first
/// command was spelled. A shard continues by running its command again (`--shard I/N --out
/// OUT`), an experiment by `--resume DIR`.
pub fn resume_command(dir: &Path, shard: Option<(shard::Shard, &Path)>) -> String {
    let config = shell_word(&dir.join("config.toml").to_string_lossy());
    match shard {
        Some((s, out)) => {
            format!("auvctl exp --config {config} --shard {s} --out {}", shell_word(&out.to_string_lossy()))
        }
        None => format!("auvctl exp --config {config} --resume {}", shell_word(&dir.to_string_lossy())),
    }
}

/// `word` as one word of a POSIX shell command line: as it is if it holds nothing the shell
/// reads specially, single-quoted otherwise.
pub fn shell_word(word: &str) -> String {
    let plain = |c: char| c.is_ascii_alphanumeric() || "_-./:=@%+,".contains(c);
    if !word.is_empty() && word.chars().all(plain) {
        word.to_owned()
    } else {
        format!("'{}'", word.replace('\'', "'\\''"))
    }
}

/// The loops of `shard`; more shards than loops is refused (a shard must hold a loop).
fn shard_plan(config: &Config, s: shard::Shard) -> Result<Vec<RunSpec>, ExperimentError> {
    let all = experiment_runs(config);
    if s.count > all.len() {
        return Err(ExperimentError::BadShard(format!(
            "--shard {s}: the experiment has {} loops, fewer than {} shards; cut it into at most {} shards",
            all.len(),
            s.count,
            all.len()
        )));
    }
    Ok(shard::shard_runs(&all, config, s))
}

/// The shard's directory: new (with the whole experiment's configuration and the shard's
/// manifest), or, if it exists, the same shard of the same experiment to continue.
fn open_shard(
    config: &Config,
    options: &ExperimentOptions,
    s: shard::Shard,
) -> Result<(PathBuf, shard::ShardManifest), ExperimentError> {
    let dir = shard::shard_directory(&options.out, config, s);
    let fresh = shard::ShardManifest::new(config, &experiment_runs(config), s);
    if !dir.join(shard::SHARD_FILE).exists() {
        // Runs without a manifest could be of any configuration: never continue them.
        if dir.exists() && !crate::record::lock::is_empty_but_lock(&dir).map_err(file_error(dir.clone()))? {
            return Err(ExperimentError::BadShard(format!(
                "{}: not empty but without {}, so not a shard of this auvctl; give another --out, or remove it",
                dir.display(),
                shard::SHARD_FILE
            )));
        }
        fs::create_dir_all(&dir).map_err(file_error(dir.clone()))?;
        let path = dir.join("config.toml");
        fs::write(&path, crate::record::to_toml(config)).map_err(file_error(path))?;
        fresh.write(&dir)?;
        return Ok((dir, fresh));
    }
    let refuse = |why: String| {
        ExperimentError::BadShard(format!(
            "{}: {why}; give another --out, or remove the directory to start the shard over",
            dir.display()
        ))
    };
    let stored = shard::ShardManifest::read(&dir).map_err(&refuse)?;
    let stored_config = crate::config::read_input_file(&dir.join("config.toml"))
        .ok()
        .and_then(|text| toml::from_str::<Config>(&text).ok());
    match &stored_config {
        Some(stored) if stored == config => {}
        Some(stored) => {
            return Err(refuse(format!(
                "it holds shard {s} of another configuration of `{}` ({})",
                config.experiment.name,
                shard::config_difference(stored, config)
            )));
        }
        None => return Err(refuse("its config.toml is missing or unreadable".to_owned())),
    }
    if (&stored.version, &stored.plan, &stored.loops) != (&fresh.version, &fresh.plan, &fresh.loops) {
        return Err(refuse(format!(
            "it was planned by auvmpc {} with another cut of the loops (this is {})",
            stored.version, fresh.version
        )));
    }
    Ok((dir, stored))
}

/// Adds this invocation to the shard's manifest: where it ran, and which loops it finished.
fn record_invocation(
    config: &Config,
    manifest: &mut shard::ShardManifest,
    dir: &Path,
    todo: &[RunSpec],
    results: &[RunResult],
    wall: std::time::Duration,
    jobs: usize,
) -> Result<(), ExperimentError> {
    let finished: std::collections::HashSet<RunSpec> = results.iter().map(|r| r.spec).collect();
    let ran: Vec<String> =
        todo.iter().filter(|spec| finished.contains(spec)).map(|s| shard::run_name(s, config)).collect();
    manifest.invocations.push(shard::Invocation { host: shard::host(), wall_s: wall.as_secs_f64(), jobs, ran });
    Ok(manifest.write(dir)?)
}

/// The experiment directory: a new one (with the configuration and the `latest` link), or
/// the one `--resume` names if it was run with this configuration.
fn open_directory(config: &Config, options: &ExperimentOptions) -> Result<PathBuf, ExperimentError> {
    let Some(dir) = &options.resume else {
        let root = options.out.join(&config.experiment.name);
        let dir = new_directory(&root)?;
        let path = dir.join("config.toml");
        fs::write(&path, crate::record::to_toml(config)).map_err(file_error(path))?;
        point_latest(&root, &dir)?;
        return Ok(dir);
    };
    let stored = crate::config::read_input_file(&dir.join("config.toml")).map_err(|_| {
        ExperimentError::BadResume(format!("{}: not an experiment directory (no config.toml)", dir.display()))
    })?;
    let stored: Config = toml::from_str(&stored)
        .map_err(|e| ExperimentError::BadResume(format!("{}/config.toml: {}", dir.display(), e.message())))?;
    if &stored != config {
        return Err(ExperimentError::BadResume(format!(
            "{} was run with another configuration; resume it with its own {}/config.toml",
            dir.display(),
            dir.display()
        )));
    }
    Ok(dir.clone())
}

/// The planned runs without a summary; an unfinished run of an interrupted invocation is
/// removed, to be redone.
fn unfinished(config: &Config, planned: &[RunSpec], runs_dir: &Path) -> Result<Vec<RunSpec>, ExperimentError> {
    let mut todo = Vec::new();
    for spec in planned {
        let run_dir = runs_dir.join(spec.dir_name(config));
        if read_summary(&run_dir).is_none() {
            if run_dir.exists() {
                fs::remove_dir_all(&run_dir).map_err(file_error(run_dir.clone()))?;
            }
            todo.push(*spec);
        }
    }
    Ok(todo)
}

#[expect(clippy::expect_used, reason = "the bar's template is a constant that parses")]
fn progress_bar(shown: bool, name: &str, total: usize, done: usize) -> indicatif::ProgressBar {
    if !shown {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(total as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{msg:>12} [{bar:40}] {pos}/{len} runs, ETA {eta}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar.set_message(name.to_owned());
    bar.set_position(done as u64);
    bar
}

/// A loop that failed: what it was, why, and its exit code.
type Failure = (RunSpec, String, crate::exit::Exit);

/// Runs `todo` on `jobs` threads, each loop through the pipeline; stops taking new loops once
/// one is interrupted. Returns whether it was, and the loops that failed.
fn run_loops(
    config: &Config,
    options: &ExperimentOptions,
    todo: &[RunSpec],
    runs_dir: &Path,
    jobs: usize,
    bar: &indicatif::ProgressBar,
) -> (bool, Vec<Failure>) {
    let next = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    let failures: Mutex<Vec<Failure>> = Mutex::new(Vec::new());
    let supervisor = SupervisorOptions { bin_dir: options.bin_dir.clone(), force: false, announce: false, link: None };
    std::thread::scope(|scope| {
        for _ in 0..jobs {
            scope.spawn(|| {
                // This worker's processes, kept from loop to loop (None: not started yet).
                let mut warm = None;
                while !stop.load(Ordering::Relaxed) {
                    // A signal that came as a loop ended (it then finishes normally) stops the
                    // experiment before the next one.
                    if crate::signals::termination().is_some() {
                        stop.store(true, Ordering::Relaxed);
                        break;
                    }
                    let Some(spec) = todo.get(next.fetch_add(1, Ordering::Relaxed)) else { break };
                    let result = spec
                        .plan(config, &runs_dir.join(spec.dir_name(config)))
                        .map_err(PipelineError::from)
                        .and_then(|plan| {
                            let run = match config.experiment.runner {
                                Runner::InProcess => run_in_process(&plan),
                                Runner::Pipeline if options.fresh_processes => run_loop(&plan, &supervisor),
                                Runner::Pipeline => run_warm(&mut warm, &plan, &supervisor),
                            };
                            run.or_else(|e| divergence_as_outcome(config, &plan, e))
                        });
                    match result {
                        Ok(_) => bar.inc(1),
                        Err(PipelineError::Interrupted { .. }) => stop.store(true, Ordering::Relaxed),
                        Err(e) => {
                            bar.inc(1);
                            let failure = (*spec, crate::exit::error_chain(&e), e.exit());
                            failures.lock().unwrap_or_else(std::sync::PoisonError::into_inner).push(failure);
                        }
                    }
                }
            });
        }
    });
    (stop.load(Ordering::Relaxed), failures.into_inner().unwrap_or_else(std::sync::PoisonError::into_inner))
}

/// Runs `plan` on the worker's kept processes ([`WarmLoops`]), starting them with its first loop.
fn run_warm(
    warm: &mut Option<WarmLoops>,
    plan: &RunPlan,
    supervisor: &SupervisorOptions,
) -> Result<RunSummary, PipelineError> {
    let loops = match warm {
        Some(loops) => loops,
        None => warm.insert(WarmLoops::new(&supervisor.bin_dir)?),
    };
    loops.run(plan, supervisor)
}

/// Runs `plan`'s loop in this process (`auvctl sim`'s loop: the same `trajectory.csv` bit for
/// bit, [`crate::sim`]), into its run directory.
fn run_in_process(plan: &RunPlan) -> Result<RunSummary, PipelineError> {
    use crate::sim::SimError;
    let options = crate::sim::SimOptions { controller_id: plan.active().id, ..crate::sim::SimOptions::default() };
    crate::sim::run_to_directory(&plan.config, plan.scheme, plan.seed, &plan.run_dir, &options).map_err(|e| match e {
        SimError::Diverged(d) => PipelineError::Diverged(d),
        SimError::EstimateDiverged(d) => PipelineError::EstimateDiverged(d),
        SimError::Interrupted { by, ticks, dir } => PipelineError::Interrupted { by, ticks, dir },
        SimError::File(f) => PipelineError::File(f),
        SimError::Busy(b) => PipelineError::Busy(b),
        SimError::Budget(b) => PipelineError::Budget(b),
        other @ (SimError::NoQp(_) | SimError::NoNmpc(_)) => PipelineError::Usage(other.to_string()),
    })
}

/// A stress experiment measures whether its loops survive: there a loop whose state or estimate
/// became non-finite is a result (its `summary.json` says so, [`record_divergence`]), not a
/// failure of the experiment. Every other error, and a divergence elsewhere, stays an error.
fn divergence_as_outcome(config: &Config, plan: &RunPlan, error: PipelineError) -> Result<RunSummary, PipelineError> {
    let diverged = matches!(error, PipelineError::Diverged(_) | PipelineError::EstimateDiverged(_));
    if !diverged || !matches!(config.experiment.report, ReportKind::Stress | ReportKind::Envelope) {
        return Err(error);
    }
    tracing::info!(run = %plan.run_dir.display(), "recorded as diverged: {error}");
    record_divergence(plan, &error)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timestamps_are_civil_utc() {
        // 2026-12-13 08:48:55 UTC
        assert_eq!(timestamp(UNIX_EPOCH + Duration::from_secs(1_797_151_735)), "20261213-084855");
        assert_eq!(timestamp(UNIX_EPOCH), "19700101-000000");
        assert_eq!(timestamp(UNIX_EPOCH + Duration::from_secs(951_782_400)), "20000229-000000");
    }
}
