//! `auvctl exp merge SHARD_DIR...`: the experiment of its shards, as if run in one piece.
//!
//! Every check comes before anything is written ([`MergeError::Refused`], exit 2): each
//! directory is a finished shard ([`super::shard::SHARD_FILE`], not live), all come from the same
//! experiment (the same resolved configuration, auvmpc version and plan, and this auvctl's),
//! and together they hold every loop of the plan exactly once, finished. Then a new experiment
//! directory `<out>/<name>/<timestamp>/` gets the configuration, every loop's run directory
//! under `runs/` (hard links where the file system allows, copies otherwise) and, from the
//! caller, the report — the same code as an unsharded run's, on the same runs in plan order, so
//! every number derived from the runs' files is the same.

use super::shard::{ShardManifest, config_difference, run_name};
use super::{ExperimentRuns, new_directory, point_latest, read_summary};
use crate::config::Config;
use crate::plan::{ExperimentResults, RunResult, RunSpec, ShardOrigin, experiment_runs};
use crate::record::lock::{DirLock, LOCK_FILE, LockError};
use crate::record::{FileError, file_error};
use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

/// Why shards were not merged.
#[derive(Debug, thiserror::Error)]
pub enum MergeError {
    /// The shards are not one experiment's, or do not cover it exactly once: nothing was
    /// written.
    #[error("{0}")]
    Refused(String),
    /// The new experiment directory is in use.
    #[error(transparent)]
    Busy(#[from] LockError),
    /// A file could not be read or written.
    #[error(transparent)]
    File(#[from] FileError),
}

impl MergeError {
    /// The exit code ([`crate::exit`]): 2 for a refusal, 1 for a file that failed.
    pub fn exit(&self) -> crate::exit::Exit {
        match self {
            MergeError::Refused(_) | MergeError::Busy(_) => crate::exit::Exit::Usage,
            MergeError::File(_) => crate::exit::Exit::Failed,
        }
    }
}

/// A shard directory as read, checked to be one.
struct Given {
    dir: PathBuf,
    manifest: ShardManifest,
    config: Config,
    /// Its loops that have a summary.
    finished: Vec<String>,
    /// Its loops that have none.
    unfinished: Vec<String>,
}

impl Given {
    fn label(&self) -> String {
        format!("shard {} ({})", self.manifest.shard, self.dir.display())
    }
}

/// Reads a shard directory; refuses one that is not a shard or is live.
fn read_shard(dir: &Path) -> Result<Given, MergeError> {
    let refuse = |why: String| MergeError::Refused(why);
    crate::record::lock::ensure_finished(dir).map_err(|e| refuse(e.to_string()))?;
    let manifest = ShardManifest::read(dir).map_err(refuse)?;
    let path = dir.join("config.toml");
    let text = crate::config::read_input_file(&path).map_err(|e| refuse(format!("{}: {e}", path.display())))?;
    let config: Config = toml::from_str(&text).map_err(|e| refuse(format!("{}: {}", path.display(), e.message())))?;
    crate::config::validate::validate(&config)
        .map_err(|p| refuse(format!("{}: {}: {}", path.display(), p.key, p.message)))?;
    let (finished, unfinished) =
        manifest.loops.iter().cloned().partition(|run| read_summary(&dir.join("runs").join(run)).is_some());
    Ok(Given { dir: dir.to_path_buf(), manifest, config, finished, unfinished })
}

/// Refuses shards that are not all from one experiment, or not from this auvctl's plan of it.
fn check_same_experiment(given: &[Given], plan: &[String]) -> Result<(), MergeError> {
    let first = &given[0];
    let this = env!("CARGO_PKG_VERSION");
    for g in given {
        if g.manifest.version != this {
            return Err(MergeError::Refused(format!(
                "{} was run by auvmpc {}, this auvctl is {this}: merge it with the auvctl that ran it",
                g.label(),
                g.manifest.version
            )));
        }
        if g.config != first.config {
            let what = config_difference(&first.config, &g.config);
            return Err(MergeError::Refused(format!(
                "{} is from another experiment than {}: {what}; merge only shards of one configuration",
                g.label(),
                first.label()
            )));
        }
        if g.manifest.plan != plan {
            return Err(MergeError::Refused(format!(
                "{} was planned differently ({} loops) from this auvctl's plan of its configuration ({} loops): \
                 it was run by another build of auvmpc {this}; merge it with that build",
                g.label(),
                g.manifest.plan.len(),
                plan.len()
            )));
        }
    }
    Ok(())
}

/// At most five names, then how many more.
fn some(names: &[&str]) -> String {
    let mut text = names.iter().take(5).copied().collect::<Vec<_>>().join(", ");
    if names.len() > 5 {
        text += &format!(", … and {} more", names.len() - 5);
    }
    text
}

/// Refuses shards that do not hold every planned loop exactly once, finished; the message
/// lists what is missing (by the shard that should hold it) and what is duplicated.
fn check_cover(given: &[Given], planned: &[RunSpec], config: &Config) -> Result<(), MergeError> {
    let mut problems = Vec::new();
    // The same directory twice.
    let mut by_path: BTreeMap<PathBuf, Vec<&Given>> = BTreeMap::new();
    for g in given {
        by_path.entry(fs::canonicalize(&g.dir).unwrap_or_else(|_| g.dir.clone())).or_default().push(g);
    }
    for (path, gs) in &by_path {
        if gs.len() > 1 {
            problems.push(format!("{} is given {} times", path.display(), gs.len()));
        }
    }
    // Who holds each loop, finished; and each shard's unfinished loops.
    let mut holders: BTreeMap<&str, Vec<usize>> = BTreeMap::new();
    for (i, g) in given.iter().enumerate() {
        for run in &g.finished {
            holders.entry(run.as_str()).or_default().push(i);
        }
        let unfinished: Vec<&str> = g.unfinished.iter().map(String::as_str).collect();
        if !unfinished.is_empty() {
            // The shard directory is OUT/<name>/shard-I-of-N: its command continues it there
            // (absolute: the directory may have been named relative to anywhere).
            let dir = fs::canonicalize(&g.dir).unwrap_or_else(|_| g.dir.clone());
            let out = dir.parent().and_then(Path::parent).unwrap_or(Path::new("."));
            problems.push(format!(
                "{} is unfinished: {} of its {} loops have no summary.json ({}); finish it with: {}",
                g.label(),
                unfinished.len(),
                g.manifest.loops.len(),
                some(&unfinished),
                super::resume_command(&dir, Some((g.manifest.shard, out)))
            ));
        }
    }
    // Loops no shard holds, by the shard that would (when all were cut the same way).
    let listed: std::collections::HashSet<&str> =
        given.iter().flat_map(|g| g.manifest.loops.iter().map(String::as_str)).collect();
    let names: Vec<String> = planned.iter().map(|s| run_name(s, config)).collect();
    let absent: Vec<usize> = (0..planned.len())
        .filter(|&i| !listed.contains(names[i].as_str()) && !holders.contains_key(names[i].as_str()))
        .collect();
    let counts: std::collections::BTreeSet<usize> = given.iter().map(|g| g.manifest.shard.count).collect();
    let mut by_shard: BTreeMap<Option<usize>, Vec<&str>> = BTreeMap::new();
    if !absent.is_empty() {
        let shard_of = match counts.iter().copied().collect::<Vec<_>>().as_slice() {
            [count] => {
                let costs: Vec<u64> = planned.iter().map(|s| super::shard::loop_cost(s, config)).collect();
                Some((*count, super::shard::partition(&costs, *count)))
            }
            _ => None,
        };
        for &i in &absent {
            by_shard.entry(shard_of.as_ref().map(|(_, of)| of[i] + 1)).or_default().push(&names[i]);
        }
        for (index, runs) in &by_shard {
            match (index, &shard_of) {
                (Some(index), Some((count, _))) => problems.push(format!(
                    "shard {index}/{count} is missing: {} of the experiment's {} loops ({})",
                    runs.len(),
                    planned.len(),
                    some(runs)
                )),
                _ => problems.push(format!("{} loops are in no shard given ({})", runs.len(), some(runs))),
            }
        }
    }
    // Loops held twice, grouped by the shards that hold them.
    let mut twice: BTreeMap<Vec<usize>, Vec<&str>> = BTreeMap::new();
    for (run, hs) in &holders {
        if hs.len() > 1 {
            twice.entry(hs.clone()).or_default().push(run);
        }
    }
    for (hs, runs) in &twice {
        let who: Vec<String> = hs.iter().map(|&i| given[i].label()).collect();
        problems.push(format!(
            "{} loops are in more than one shard, {} ({})",
            runs.len(),
            who.join(" and "),
            some(runs)
        ));
    }
    if problems.is_empty() {
        return Ok(());
    }
    Err(MergeError::Refused(format!(
        "the shards do not hold every loop of `{}` exactly once; nothing was written:\n  - {}",
        config.experiment.name,
        problems.join("\n  - ")
    )))
}

/// Hard-links (or, across file systems, copies) the files of `from` into `to`, but the lock.
fn link_tree(from: &Path, to: &Path) -> Result<(), FileError> {
    fs::create_dir_all(to).map_err(file_error(to))?;
    for entry in fs::read_dir(from).map_err(file_error(from))? {
        let entry = entry.map_err(file_error(from))?;
        let (source, target) = (entry.path(), to.join(entry.file_name()));
        if entry.file_name() == LOCK_FILE {
            continue;
        }
        if source.is_dir() {
            link_tree(&source, &target)?;
        } else if fs::hard_link(&source, &target).is_err() {
            fs::copy(&source, &target).map_err(file_error(&target))?;
        }
    }
    Ok(())
}

/// Where each shard ran, for the report's timing section.
fn origin(g: &Given) -> ShardOrigin {
    let mut hosts: Vec<String> = Vec::new();
    for inv in g.manifest.invocations.iter().filter(|i| !i.ran.is_empty()) {
        if !hosts.contains(&inv.host) {
            hosts.push(inv.host.clone());
        }
    }
    if hosts.is_empty() {
        hosts.push("an unrecorded host".to_owned());
    }
    ShardOrigin {
        shard: g.manifest.shard.to_string(),
        hosts,
        loops: g.manifest.loops.len(),
        wall_s: g.manifest.invocations.iter().map(|i| i.wall_s).sum(),
        jobs: g.manifest.invocations.iter().map(|i| i.jobs).max().unwrap_or(1),
    }
}

/// Checks `shards` and makes their experiment directory under `out`; returns the experiment's
/// configuration and runs, for [`crate::report::experiment::write_report`].
///
/// # Errors
/// [`MergeError::Refused`] (nothing written) if the shards are not one experiment's or do not
/// cover it exactly once; a file error otherwise (the new directory is removed).
pub fn merge(shards: &[PathBuf], out: &Path) -> Result<(Config, ExperimentRuns), MergeError> {
    if shards.is_empty() {
        return Err(MergeError::Refused("no shard directories given".into()));
    }
    let given = shards.iter().map(|d| read_shard(d)).collect::<Result<Vec<_>, _>>()?;
    let config = given[0].config.clone();
    let planned = experiment_runs(&config);
    let plan: Vec<String> = planned.iter().map(|s| run_name(s, &config)).collect();
    check_same_experiment(&given, &plan)?;
    check_cover(&given, &planned, &config)?;

    let root = out.join(&config.experiment.name);
    let dir = new_directory(&root).map_err(|e| match e {
        super::ExperimentError::File(f) => MergeError::File(f),
        other => MergeError::Refused(other.to_string()),
    })?;
    let written = write_runs(&dir, &config, &given, &planned);
    match written {
        Ok(lock_and_results) => {
            point_latest(&root, &dir).map_err(|e| match e {
                super::ExperimentError::File(f) => MergeError::File(f),
                other => MergeError::Refused(other.to_string()),
            })?;
            Ok((config, lock_and_results))
        }
        Err(e) => {
            // Our own new directory, never a live run's: nothing half-made is left.
            let _ = fs::remove_dir_all(&dir);
            Err(e)
        }
    }
}

/// The new directory's configuration and runs, in plan order.
fn write_runs(dir: &Path, config: &Config, given: &[Given], planned: &[RunSpec]) -> Result<ExperimentRuns, MergeError> {
    let lock = DirLock::acquire(dir)?;
    let path = dir.join("config.toml");
    fs::write(&path, crate::record::to_toml(config)).map_err(file_error(&path))?;
    let mut source: BTreeMap<&str, (&Path, Option<&str>)> = BTreeMap::new();
    let hosts: Vec<BTreeMap<&str, &str>> = given.iter().map(|g| g.manifest.hosts()).collect();
    for (g, hosts) in given.iter().zip(&hosts) {
        for run in &g.finished {
            source.insert(run.as_str(), (g.dir.as_path(), hosts.get(run.as_str()).copied()));
        }
    }
    let runs_dir = dir.join("runs");
    let mut results = Vec::with_capacity(planned.len());
    for spec in planned {
        let name = run_name(spec, config);
        let (shard_dir, host) = source[name.as_str()];
        let run_dir = runs_dir.join(&name);
        link_tree(&shard_dir.join("runs").join(&name), &run_dir)?;
        let summary = read_summary(&run_dir).ok_or_else(|| {
            MergeError::Refused(format!("{}: its summary.json went away during the merge", run_dir.display()))
        })?;
        results.push(RunResult { spec: *spec, dir: run_dir, summary, host: host.map(str::to_owned) });
    }
    let shards: Vec<ShardOrigin> = given.iter().map(origin).collect();
    let wall = std::time::Duration::try_from_secs_f64(shards.iter().map(|s| s.wall_s).sum::<f64>())
        .unwrap_or(std::time::Duration::ZERO);
    let jobs = shards.iter().map(|s| s.jobs).max().unwrap_or(1);
    let results = ExperimentResults { dir: dir.to_path_buf(), results, wall, jobs, shards };
    Ok(ExperimentRuns { results, lock, shard: None })
}
