//! One shard of an experiment: `auvctl exp --shard I/N` runs only shard I (1-based) of N.
//!
//! The cut is a pure function of the plan ([`crate::plan::experiment_runs`], by position) and
//! of each loop's estimated cost ([`loop_cost`]), so every machine, given the same
//! configuration and version, computes the same shards. The loops are dealt out by the
//! longest-processing-time rule (Graham 1969, "Bounds on multiprocessing timing anomalies"):
//! the most expensive first, each to the shard with the least work so far (ties to the lower
//! shard and the earlier loop). Any such list schedule ends with every shard's work within one
//! loop's cost of every other's (the shard that finished last was the lightest when it took
//! its last loop), which [`tests`] checks.
//!
//! A shard directory `<out>/<name>/shard-<I>-of-<N>/` is a partial experiment: the whole
//! experiment's resolved `config.toml`, its own `runs/`, report and summary of what it holds,
//! and [`SHARD_FILE`] ([`ShardManifest`]): the whole plan, which loops are this shard's, and
//! who ran them where. Re-running the same command continues it (finished loops are kept).

use crate::config::Config;
use crate::control::Scheme;
use crate::plan::RunSpec;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The manifest's file name in a shard directory.
pub const SHARD_FILE: &str = "shard.json";
/// Version of the [`ShardManifest`] format; bumped on any change.
pub const SHARD_FORMAT: u32 = 1;
/// The environment variable that gives the number of shards to `--shard env`.
pub const COUNT_VAR: &str = "AUVMPC_SHARD_COUNT";

/// Shard `index` (1-based) of `count`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    /// 1 … count.
    pub index: usize,
    /// The number of shards, ≥ 1.
    pub count: usize,
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// Why a `--shard` value does not name a shard (exit 2); the text says how to fix it.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("--shard {0}")]
pub struct ShardError(pub String);

impl Shard {
    /// The most shards an experiment may be cut into (the most loops it may have).
    pub const MAX_COUNT: usize = 10_000;

    /// `I/N` with 1 ≤ I ≤ N ≤ [`Shard::MAX_COUNT`].
    ///
    /// # Errors
    /// [`ShardError`] naming what is wrong.
    pub fn parse(text: &str) -> Result<Self, ShardError> {
        let bad = |why: &str| ShardError(format!("{text}: {why}"));
        let (i, n) = text.split_once('/').ok_or_else(|| bad("expected I/N, e.g. 2/8 (shard 2 of 8), or `env`"))?;
        let number = |s: &str, what: &str| {
            s.trim().parse::<usize>().map_err(|_| bad(&format!("{what} `{s}` is not a whole number")))
        };
        Self::new(number(i, "I")?, number(n, "N")?).map_err(|why| bad(&why))
    }

    /// Shard `index` of `count`, checked.
    ///
    /// # Errors
    /// The reason, if `index` is not in 1..=count or `count` is 0 or above the maximum.
    pub fn new(index: usize, count: usize) -> Result<Self, String> {
        if count == 0 || count > Self::MAX_COUNT {
            return Err(format!("N = {count}: the number of shards must be in 1..={}", Self::MAX_COUNT));
        }
        if index == 0 || index > count {
            return Err(format!("I = {index}: shards are numbered 1..={count} (1-based)"));
        }
        Ok(Self { index, count })
    }

    /// The shard a batch system's task is, from its environment (`lookup` is
    /// `std::env::var` but in tests):
    ///
    /// - Slurm job arrays: `SLURM_ARRAY_TASK_ID` is the shard number I itself, so the array
    ///   must be `--array=1-N` (`%K` to cap the tasks at once is fine); N is
    ///   [`COUNT_VAR`] if set, else `SLURM_ARRAY_TASK_COUNT`. Set `AUVMPC_SHARD_COUNT` when
    ///   resubmitting some tasks only (`--array=4,7`): Slurm then counts only those.
    /// - Kubernetes Indexed Jobs: `JOB_COMPLETION_INDEX` is 0-based, so I = index + 1; N is
    ///   [`COUNT_VAR`] (Kubernetes does not export `completions`), which must be set.
    ///
    /// # Errors
    /// [`ShardError`] if neither is there, both are, or a value is not a shard.
    pub fn from_env(lookup: impl Fn(&str) -> Option<String>) -> Result<Self, ShardError> {
        let bad = |why: String| ShardError(format!("env: {why}"));
        let number = |var: &str| -> Result<Option<usize>, ShardError> {
            lookup(var)
                .map(|v| v.trim().parse::<usize>().map_err(|_| bad(format!("{var}={v} is not a whole number"))))
                .transpose()
        };
        let count_var = number(COUNT_VAR)?;
        let (slurm, k8s) = (number("SLURM_ARRAY_TASK_ID")?, number("JOB_COMPLETION_INDEX")?);
        let (index, count) = match (slurm, k8s) {
            (Some(_), Some(_)) => {
                return Err(bad("both SLURM_ARRAY_TASK_ID and JOB_COMPLETION_INDEX are set; give --shard I/N".into()));
            }
            (Some(id), None) => {
                let count = match count_var {
                    Some(n) => n,
                    None => number("SLURM_ARRAY_TASK_COUNT")?.ok_or_else(|| {
                        bad(format!("SLURM_ARRAY_TASK_ID is set but neither {COUNT_VAR} nor SLURM_ARRAY_TASK_COUNT"))
                    })?,
                };
                if id == 0 {
                    return Err(bad(format!(
                        "SLURM_ARRAY_TASK_ID=0: the task id is the 1-based shard number; submit with --array=1-{count}"
                    )));
                }
                (id, count)
            }
            (None, Some(i)) => {
                let count = count_var
                    .ok_or_else(|| bad(format!("JOB_COMPLETION_INDEX is set; set {COUNT_VAR} to the completions")))?;
                (i.saturating_add(1), count)
            }
            (None, None) => {
                return Err(bad(format!(
                    "no SLURM_ARRAY_TASK_ID (Slurm job array) or JOB_COMPLETION_INDEX (Kubernetes Indexed Job) \
                     is set; give --shard I/N, or run inside such a task ({COUNT_VAR} gives N)"
                )));
            }
        };
        Self::new(index, count).map_err(|why| bad(format!("{why} (from the environment)")))
    }

    /// The directory name, `shard-<I>-of-<N>` with I padded to N's width (so they sort).
    pub fn dir_name(&self) -> String {
        let width = self.count.to_string().len();
        format!("shard-{:0width$}-of-{}", self.index, self.count)
    }
}

/// Per-tick cost of the transport and the per-tick files of a lockstep loop (three blocking
/// hops, ~35–40 µs of wake-up each, and the plant's writes), in µs.
const TICK_US: u64 = 300;
/// Starting and stopping a loop's three processes, in µs.
const STARTUP_US: u64 = 15_000;

/// A scheme's compute per tick at N = 9, Nu = 1 in µs, rounded up from the loops' means on
/// experiment 1 (`auvctl exp --config config/exp1.toml --set experiment.seeds=2`: linear MPC
/// 2, MPC-QP 9, MPC-RNN 9–123, NMPC 22–33 µs): only the ratios matter.
fn compute_us_n9(scheme: Scheme) -> u64 {
    match scheme {
        Scheme::Lmpc => 2,
        Scheme::Qp => 10,
        Scheme::Rnn => 40,
        Scheme::Nmpc => 40,
    }
}

/// The estimated cost of a loop in µs of one core: start-up plus its ticks, each the transport
/// plus the scheme's compute, which grows with N·Nu (the condensed problem's
/// N·Nu-entry blocks; 5.5–6.7× from N9/Nu1 to N11/Nu5 in the README's benchmarks, where
/// N·Nu grows 6.1×). Machine-independent by construction: a model, not a measurement.
pub fn loop_cost(spec: &RunSpec, experiment: &Config) -> u64 {
    let config = spec.config(experiment);
    let work = (config.mpc.horizon as u64).saturating_mul(config.mpc.control_horizon as u64);
    let compute = compute_us_n9(spec.scheme).saturating_mul(work).div_ceil(9);
    STARTUP_US.saturating_add(config.scenario.ticks.saturating_mul(TICK_US.saturating_add(compute)))
}

/// The shard (0-based) of each loop of `costs` among `count` shards: longest first, each to
/// the least-loaded shard (ties: the lower shard; equal costs keep plan order).
pub fn partition(costs: &[u64], count: usize) -> Vec<usize> {
    let mut order: Vec<usize> = (0..costs.len()).collect();
    order.sort_by(|&a, &b| costs[b].cmp(&costs[a]).then(a.cmp(&b)));
    let mut load = vec![0u64; count.max(1)];
    let mut shard_of = vec![0; costs.len()];
    for i in order {
        let lightest = (0..load.len()).min_by_key(|&s| (load[s], s)).unwrap_or(0);
        load[lightest] = load[lightest].saturating_add(costs[i]);
        shard_of[i] = lightest;
    }
    shard_of
}

/// The loops of `shard` among `planned` (the experiment's plan), in plan order.
pub fn shard_runs(planned: &[RunSpec], experiment: &Config, shard: Shard) -> Vec<RunSpec> {
    let costs: Vec<u64> = planned.iter().map(|spec| loop_cost(spec, experiment)).collect();
    let shard_of = partition(&costs, shard.count);
    planned.iter().zip(shard_of).filter(|&(_, s)| s + 1 == shard.index).map(|(spec, _)| *spec).collect()
}

/// A loop's run directory name in `experiment`, the key shards and merges know loops by (the
/// one place that follows [`RunSpec::dir_name`]).
pub fn run_name(spec: &RunSpec, experiment: &Config) -> String {
    spec.dir_name(experiment)
}

/// This machine's name (`/proc/sys/kernel/hostname`, else `$HOSTNAME`), for the record of
/// where a shard ran.
pub fn host() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .map(|h| h.trim().to_owned())
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "unknown-host".to_owned())
}

/// One invocation of `auvctl exp --shard` on the shard: where, and what it ran.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Invocation {
    /// The machine.
    pub host: String,
    /// Wall time of its loops (s).
    pub wall_s: f64,
    /// Loops run at once.
    pub jobs: usize,
    /// The loops it finished (run directory names).
    pub ran: Vec<String>,
}

/// `shard.json`: what a shard directory is and holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShardManifest {
    /// [`SHARD_FORMAT`].
    pub format: u32,
    /// The auvmpc version that planned and ran it; a merge needs every shard's to be its own.
    pub version: String,
    /// The experiment's name.
    pub experiment: String,
    /// Which shard.
    pub shard: Shard,
    /// Every loop of the whole experiment (run directory names), in plan order.
    pub plan: Vec<String>,
    /// This shard's loops, in plan order.
    pub loops: Vec<String>,
    /// Every invocation so far, in order.
    pub invocations: Vec<Invocation>,
}

impl ShardManifest {
    /// The manifest of a new shard of `planned`.
    pub fn new(experiment: &Config, planned: &[RunSpec], shard: Shard) -> Self {
        Self {
            format: SHARD_FORMAT,
            version: env!("CARGO_PKG_VERSION").to_owned(),
            experiment: experiment.experiment.name.clone(),
            shard,
            plan: planned.iter().map(|s| run_name(s, experiment)).collect(),
            loops: shard_runs(planned, experiment, shard).iter().map(|s| run_name(s, experiment)).collect(),
            invocations: Vec::new(),
        }
    }

    /// The manifest in `dir`.
    ///
    /// # Errors
    /// The reason, naming the file, if it is missing or not a manifest of this format.
    pub fn read(dir: &Path) -> Result<Self, String> {
        let path = dir.join(SHARD_FILE);
        let text = std::fs::read_to_string(&path)
            .map_err(|e| format!("{}: not a shard directory of `auvctl exp --shard` ({e})", path.display()))?;
        let format = serde_json::from_str::<serde_json::Value>(&text)
            .map_err(|e| format!("{}: {e}", path.display()))?
            .get("format")
            .and_then(serde_json::Value::as_u64);
        if format != Some(u64::from(SHARD_FORMAT)) {
            return Err(format!(
                "{}: shard format {} is not this auvctl's ({SHARD_FORMAT}); merge it with the auvctl that ran it",
                path.display(),
                format.map_or_else(|| "none".to_owned(), |f| f.to_string())
            ));
        }
        let manifest: Self = serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
        Shard::new(manifest.shard.index, manifest.shard.count)
            .map_err(|why| format!("{}: `shard`: {why}", path.display()))?;
        Ok(manifest)
    }

    /// Writes it to `dir` (through a temporary file, so a crash leaves the old one whole).
    ///
    /// # Errors
    /// The file that could not be written.
    pub fn write(&self, dir: &Path) -> Result<(), crate::record::FileError> {
        let path = dir.join(SHARD_FILE);
        let tmp = dir.join(format!(".{SHARD_FILE}.tmp"));
        let json = crate::record::to_json_pretty(self) + "\n";
        std::fs::write(&tmp, json).map_err(crate::record::file_error(tmp.clone()))?;
        std::fs::rename(&tmp, &path).map_err(crate::record::file_error(path))
    }

    /// The host that finished each loop, by run directory name (the last invocation that ran
    /// it; a loop finished by an invocation that was killed before it could record has none).
    pub fn hosts(&self) -> std::collections::BTreeMap<&str, &str> {
        let mut hosts = std::collections::BTreeMap::new();
        for inv in &self.invocations {
            for run in &inv.ran {
                hosts.insert(run.as_str(), inv.host.as_str());
            }
        }
        hosts
    }
}

/// Puts a note at the top of a shard's `report.md`: what part of the experiment it is.
///
/// # Errors
/// The report file, if it cannot be read or written.
pub fn mark_report(dir: &Path, manifest: &ShardManifest) -> Result<(), crate::record::FileError> {
    let path = dir.join("report.md");
    let report = std::fs::read_to_string(&path).map_err(crate::record::file_error(&path))?;
    let note = format!(
        "> **Shard {} of experiment `{}`**: {} of its {} loops (listed in `{SHARD_FILE}`); every number below is \
         over these loops only. `auvctl exp merge` of all {} shards writes the experiment's report.\n\n",
        manifest.shard,
        manifest.experiment,
        manifest.loops.len(),
        manifest.plan.len(),
        manifest.shard.count
    );
    std::fs::write(&path, note + &report).map_err(crate::record::file_error(path))
}

/// The first key where two configurations differ, with both values, e.g.
/// `experiment.seeds = 3 there, 2 here`.
fn first_difference(a: &toml::Value, b: &toml::Value, key: &str) -> Option<String> {
    use toml::Value;
    match (a, b) {
        (Value::Table(x), Value::Table(y)) => {
            let keys: std::collections::BTreeSet<&String> = x.keys().chain(y.keys()).collect();
            keys.into_iter().find_map(|k| {
                let sub = if key.is_empty() { k.clone() } else { format!("{key}.{k}") };
                match (x.get(k), y.get(k)) {
                    (Some(p), Some(q)) => first_difference(p, q, &sub),
                    (p, q) => Some(format!("`{sub}` is {} there, {} here", shown(p), shown(q))),
                }
            })
        }
        _ if a == b => None,
        _ => Some(format!("`{key}` is {a} there, {b} here")),
    }
}

fn shown(v: Option<&toml::Value>) -> String {
    v.map_or_else(|| "absent".to_owned(), ToString::to_string)
}

/// Where configuration `b` differs from `a`, in words (the first differing key).
pub fn config_difference(a: &Config, b: &Config) -> String {
    match (toml::Value::try_from(a), toml::Value::try_from(b)) {
        (Ok(a), Ok(b)) => first_difference(&a, &b, ""),
        _ => None,
    }
    .unwrap_or_else(|| "the configurations differ".to_owned())
}

/// The directory of `shard` of the experiment in `config` under `out`.
pub fn shard_directory(out: &Path, config: &Config, shard: Shard) -> PathBuf {
    out.join(&config.experiment.name).join(shard.dir_name())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::experiment_runs;

    fn env(vars: &[(&str, &str)]) -> impl Fn(&str) -> Option<String> {
        let vars: Vec<(String, String)> = vars.iter().map(|(k, v)| ((*k).to_owned(), (*v).to_owned())).collect();
        move |name| vars.iter().find(|(k, _)| k == name).map(|(_, v)| v.clone())
    }

    #[test]
    fn shards_parse_and_refuse_what_is_not_one() {
        assert_eq!(Shard::parse("2/8"), Ok(Shard { index: 2, count: 8 }));
        assert_eq!(Shard::parse("1/1"), Ok(Shard { index: 1, count: 1 }));
        for (bad, words) in [
            ("0/3", "1-based"),
            ("4/3", "numbered 1..=3"),
            ("1/0", "must be in 1..="),
            ("3", "expected I/N"),
            ("a/3", "`a` is not a whole number"),
            ("1/-2", "`-2` is not a whole number"),
            ("1/10001", "must be in 1..=10000"),
        ] {
            let e = Shard::parse(bad).unwrap_err().to_string();
            assert!(e.starts_with(&format!("--shard {bad}")) && e.contains(words), "{bad}: {e}");
        }
    }

    #[test]
    fn the_environment_of_slurm_and_kubernetes_names_the_shard() {
        let slurm = env(&[("SLURM_ARRAY_TASK_ID", "3"), ("SLURM_ARRAY_TASK_COUNT", "8")]);
        assert_eq!(Shard::from_env(slurm), Ok(Shard { index: 3, count: 8 }));
        // A resubmission of some tasks only: Slurm counts 2, the variable says 8.
        let resubmitted = env(&[("SLURM_ARRAY_TASK_ID", "7"), ("SLURM_ARRAY_TASK_COUNT", "2"), (COUNT_VAR, "8")]);
        assert_eq!(Shard::from_env(resubmitted), Ok(Shard { index: 7, count: 8 }));
        let k8s = env(&[("JOB_COMPLETION_INDEX", "0"), (COUNT_VAR, "4")]);
        assert_eq!(Shard::from_env(k8s), Ok(Shard { index: 1, count: 4 }));
        for (vars, words) in [
            (vec![], "no SLURM_ARRAY_TASK_ID"),
            (vec![("SLURM_ARRAY_TASK_ID", "0"), ("SLURM_ARRAY_TASK_COUNT", "4")], "--array=1-4"),
            (vec![("SLURM_ARRAY_TASK_ID", "9"), ("SLURM_ARRAY_TASK_COUNT", "8")], "numbered 1..=8"),
            (vec![("SLURM_ARRAY_TASK_ID", "1")], "neither AUVMPC_SHARD_COUNT"),
            (vec![("JOB_COMPLETION_INDEX", "2")], "set AUVMPC_SHARD_COUNT"),
            (vec![("JOB_COMPLETION_INDEX", "4"), (COUNT_VAR, "4")], "numbered 1..=4"),
            (vec![("JOB_COMPLETION_INDEX", "x"), (COUNT_VAR, "4")], "JOB_COMPLETION_INDEX=x"),
            (vec![("JOB_COMPLETION_INDEX", "1"), ("SLURM_ARRAY_TASK_ID", "1"), (COUNT_VAR, "4")], "both"),
        ] {
            let e = Shard::from_env(env(&vars)).unwrap_err().to_string();
            assert!(e.starts_with("--shard env: ") && e.contains(words), "{vars:?}: {e}");
        }
    }

    #[test]
    fn the_first_difference_of_two_configurations_is_named() {
        let mut other = Config::default();
        other.experiment.seeds = 3;
        assert_eq!(config_difference(&Config::default(), &other), "`experiment.seeds` is 20 there, 3 here");
        let a = toml::Value::try_from(Config::default()).unwrap();
        assert_eq!(first_difference(&a, &a, ""), None);
    }

    #[test]
    fn shard_directories_sort_in_shard_order() {
        let names: Vec<String> = (1..=12).map(|i| Shard { index: i, count: 12 }.dir_name()).collect();
        assert_eq!(names[0], "shard-01-of-12");
        let mut sorted = names.clone();
        sorted.sort();
        assert_eq!(sorted, names);
    }

    /// Costs of a plan, its shards' loads, and the largest single cost.
    fn loads(costs: &[u64], count: usize) -> (Vec<u64>, u64) {
        let mut load = vec![0; count];
        for (i, s) in partition(costs, count).into_iter().enumerate() {
            load[s] += costs[i];
        }
        (load, costs.iter().copied().max().unwrap_or(0))
    }

    #[test]
    fn the_partition_covers_every_loop_once_and_balances_within_one_loop() {
        let exp2 = crate::config::load(Some(Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/config/exp2.toml"))), &[])
            .unwrap()
            .config;
        for config in [Config::default(), exp2] {
            let planned = experiment_runs(&config);
            let costs: Vec<u64> = planned.iter().map(|s| loop_cost(s, &config)).collect();
            for count in [1, 2, 3, 7, 16, planned.len()] {
                let mut seen = Vec::new();
                for index in 1..=count {
                    seen.extend(shard_runs(&planned, &config, Shard { index, count }));
                }
                seen.sort();
                let mut all = planned.clone();
                all.sort();
                assert_eq!(seen, all, "{count} shards: every loop exactly once");
                let (load, largest) = loads(&costs, count);
                let (max, min) = (load.iter().max().unwrap(), load.iter().min().unwrap());
                assert!(max - min <= largest, "{count} shards: loads {load:?}, largest loop {largest}");
            }
            // The same plan gives the same cut, every time.
            assert_eq!(partition(&costs, 3), partition(&costs, 3));
        }
    }

    #[test]
    fn nmpc_and_longer_loops_cost_more_and_are_spread() {
        let config = Config::default();
        let spec = |scheme| RunSpec { scheme, ..experiment_runs(&config)[0] };
        let (nmpc, lmpc) = (loop_cost(&spec(Scheme::Nmpc), &config), loop_cost(&spec(Scheme::Lmpc), &config));
        assert!(nmpc > lmpc, "NMPC {nmpc} vs linear MPC {lmpc}");
        let mut longer = config.clone();
        longer.scenario.ticks *= 10;
        assert!(loop_cost(&spec(Scheme::Lmpc), &longer) > 5 * lmpc);
        let mut wider = spec(Scheme::Nmpc);
        wider.horizon = 11;
        wider.control_horizon = 5;
        assert!(loop_cost(&wider, &config) > nmpc);
        // Two heavy loops and four light ones in two shards: one heavy each.
        assert_eq!(partition(&[1, 1, 10, 1, 10, 1], 2), vec![0, 1, 0, 0, 1, 1]);
    }

    #[test]
    fn a_manifest_is_written_and_read_back_and_another_format_refused() {
        let config = Config::default();
        let planned = experiment_runs(&config);
        let mut manifest = ShardManifest::new(&config, &planned, Shard { index: 2, count: 3 });
        manifest.invocations.push(Invocation {
            host: "node7".into(),
            wall_s: 1.5,
            jobs: 2,
            ran: manifest.loops[..2].to_vec(),
        });
        let dir = tempfile::tempdir().unwrap();
        manifest.write(dir.path()).unwrap();
        let back = ShardManifest::read(dir.path()).unwrap();
        assert_eq!(back, manifest);
        assert_eq!(back.hosts().get(manifest.loops[1].as_str()), Some(&"node7"));
        let good = std::fs::read_to_string(dir.path().join(SHARD_FILE)).unwrap();
        std::fs::write(dir.path().join(SHARD_FILE), good.replace("\"count\": 3", "\"count\": 0")).unwrap();
        assert!(ShardManifest::read(dir.path()).unwrap_err().contains("`shard`: N = 0"));
        let text = good.replace("\"format\": 1", "\"format\": 9");
        std::fs::write(dir.path().join(SHARD_FILE), text).unwrap();
        assert!(ShardManifest::read(dir.path()).unwrap_err().contains("shard format 9"));
        assert!(ShardManifest::read(&dir.path().join("none")).unwrap_err().contains("not a shard directory"));
    }
}
