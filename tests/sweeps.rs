//! Sweeps beyond one machine: `auvctl exp --shard`, `auvctl exp merge` and the launchers
//! (scripts/sweep_parallel.sh with GNU parallel, scripts/sweep_slurm.sh). A merge of shards
//! must be the unsharded experiment: the same run directories, the same numbers.
#![allow(clippy::disallowed_methods)] // the shared process helpers time their waits with the clock itself

#[path = "support/figures.rs"]
mod figures;
#[path = "support/processes.rs"]
mod processes;

use processes::{Leftovers, bin, run_auvctl};
use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn repo(relative: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(relative).to_string_lossy().into_owned()
}

fn ok(out: &Output) -> String {
    assert!(out.status.success(), "exit {:?}: {}", out.status.code(), String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn latest(root: &Path, name: &str) -> PathBuf {
    fs::canonicalize(root.join(name).join("latest")).unwrap()
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))).unwrap()
}

/// `auvctl exp` of `config` with `extra`, plus `more` (e.g. `--shard 1/3`).
fn exp(config: &[&str], out: &Path, more: &[&str]) -> Output {
    let mut args = vec!["exp", "--quiet", "--out", out.to_str().unwrap()];
    args.extend_from_slice(config);
    args.extend_from_slice(more);
    run_auvctl(&args)
}

fn merge(shards: &[PathBuf], out: &Path) -> Output {
    let mut args = vec!["exp".to_owned(), "merge".to_owned()];
    args.extend(shards.iter().map(|s| s.to_string_lossy().into_owned()));
    args.extend(["--out".to_owned(), out.to_string_lossy().into_owned()]);
    Command::new(bin("auvctl")).args(&args).output().unwrap()
}

fn shard_dirs(root: &Path, name: &str, count: usize) -> Vec<PathBuf> {
    (1..=count)
        .map(|i| {
            let width = count.to_string().len();
            root.join(name).join(format!("shard-{i:0width$}-of-{count}"))
        })
        .collect()
}

/// The run directory names under `dir/runs`.
fn runs(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = fs::read_dir(dir.join("runs"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

/// summary.json without what the machine measures: `timing`, and `runtime_us` when asked.
fn numbers(summary: &serde_json::Value, drop_runtime: bool) -> serde_json::Value {
    fn strip(v: &serde_json::Value, drop_runtime: bool) -> serde_json::Value {
        match v {
            serde_json::Value::Object(m) => serde_json::Value::Object(
                m.iter()
                    .filter(|(k, _)| *k != "timing" && !(drop_runtime && *k == "runtime_us"))
                    .map(|(k, v)| (k.clone(), strip(v, drop_runtime)))
                    .collect(),
            ),
            serde_json::Value::Array(a) => serde_json::Value::Array(a.iter().map(|v| strip(v, drop_runtime)).collect()),
            other => other.clone(),
        }
    }
    strip(summary, drop_runtime)
}

/// report.md without its timing lines: the "Where the time went" section, and the hosts the
/// latency was measured on.
fn without_timing(report: &str) -> String {
    let mut out = Vec::new();
    let mut timing = false;
    for line in report.lines() {
        if line.starts_with("## ") {
            timing = line == "## Where the time went";
        }
        if !timing {
            out.push(line.split("; measured on ").next().unwrap_or(line).trim_end_matches(".*").to_owned());
        }
    }
    out.join("\n")
}

/// Reduced experiment 1: every reading and scheme at the chapter's 100 ticks, 3 seeds (36
/// loops instead of 240, to keep the suite fast; the cut and the merge do not depend on the
/// size).
const EXP1: [&str; 4] = ["--config", "config/exp1.toml", "--set", "experiment.seeds=3"];

#[test]
fn exp1_in_three_shards_merges_to_the_unsharded_experiment() {
    let tmp = Leftovers::guard();
    let config = [EXP1[0], &repo(EXP1[1]), EXP1[2], EXP1[3]];
    let single_root = tmp.path().join("single");
    ok(&exp(&config, &single_root, &[]));
    let single = latest(&single_root, "exp1");
    let shards_root = tmp.path().join("shards");
    let mut hint = String::new();
    for i in 1..=3 {
        hint = ok(&exp(&config, &shards_root, &["--shard", &format!("{i}/3")]));
        assert!(
            hint.contains(&format!(
                "shard {i}/3: 12 of the experiment's 36 loops; when all 3 are done: auvctl exp merge "
            )),
            "{hint}"
        );
    }
    let shards = shard_dirs(&shards_root, "exp1", 3);

    // Each shard is a partial experiment: the whole configuration, its own loops and report.
    let mut held = Vec::new();
    for (i, dir) in shards.iter().enumerate() {
        let manifest = json(&dir.join("shard.json"));
        assert_eq!(manifest["shard"]["index"], i + 1);
        assert_eq!(manifest["plan"].as_array().unwrap().len(), 36, "the whole plan");
        let loops: Vec<String> =
            manifest["loops"].as_array().unwrap().iter().map(|v| v.as_str().unwrap().to_owned()).collect();
        let mut sorted = loops.clone();
        sorted.sort();
        assert_eq!(runs(dir), sorted, "shard {}: its runs are its loops", i + 1);
        assert_eq!(fs::read(dir.join("config.toml")).unwrap(), fs::read(single.join("config.toml")).unwrap());
        let report = fs::read_to_string(dir.join("report.md")).unwrap();
        assert!(report.starts_with(&format!("> **Shard {}/3 of experiment `exp1`**", i + 1)), "{report:.200}");
        let summary = json(&dir.join("summary.json"));
        let seeds: u64 = summary["readings"]
            .as_object()
            .unwrap()
            .values()
            .flat_map(|r| r["schemes"].as_object().unwrap().values().map(|s| s["seeds"].as_u64().unwrap()))
            .sum();
        assert_eq!(seeds, loops.len() as u64, "shard {}: its summary is of its loops", i + 1);
        held.extend(loops);
    }
    // Balanced: 36 loops, 9 of each scheme; no shard gets all the NMPC loops.
    for dir in &shards {
        let nmpc = runs(dir).iter().filter(|r| r.contains("-nmpc-")).count();
        assert!((2..=4).contains(&nmpc), "{}: {nmpc} NMPC loops of 9", dir.display());
    }
    held.sort();
    assert_eq!(held, runs(&single), "the shards hold every loop exactly once");
    assert_eq!(figures::check_figures(&single.join("figures")), 16, "3 readings × 5 figures and the yaw-rate peaks");

    // The merge the last shard's hint names, run as printed (its glob by the shell), from
    // another working directory: it merges into the shards' root.
    let (command, merged) = processes::run_hint(&hint, "when all 3 are done: ");
    let stdout = ok(&merged);
    assert!(stdout.contains("36 loops from 3 shards"), "{command}: {stdout}");
    let merged = latest(&shards_root, "exp1");
    assert_eq!(runs(&merged), runs(&single));
    for run in runs(&single) {
        let (a, b) = (single.join("runs").join(&run), merged.join("runs").join(&run));
        assert!(
            fs::read(a.join("trajectory.csv")).unwrap() == fs::read(b.join("trajectory.csv")).unwrap(),
            "{run}: trajectory.csv differs"
        );
    }
    for file in
        ["config.toml", "report.md", "summary.json", "figures/ours/latency.svg", "latency/ours-nmpc.compute.hlog"]
    {
        assert!(merged.join(file).is_file(), "{file}");
    }
    // Every metric the runs determine is identical, to the last bit (the JSON text).
    let (s, m) = (json(&single.join("summary.json")), json(&merged.join("summary.json")));
    assert_eq!(numbers(&s, true).to_string(), numbers(&m, true).to_string());
    let shards_timing = m["timing"]["shards"].as_array().unwrap();
    assert_eq!(shards_timing.len(), 3);
    assert!(shards_timing.iter().all(|t| !t["hosts"][0].as_str().unwrap().is_empty()));
    // Every run's latency is labelled with the host it ran on.
    let hlog = fs::read_to_string(merged.join("latency/ours-nmpc.compute.hlog")).unwrap();
    let labelled = hlog.lines().filter(|l| l.starts_with("#run ours-nmpc-") && l.contains(" host ")).count();
    assert_eq!(labelled, 3, "{hlog:.400}");

    // The latency is each machine's own: with the unsharded run's latency files in the
    // shards, the report must be the same but for its timing lines, and summary.json but for
    // `timing`.
    for dir in &shards {
        for run in runs(dir) {
            let latency = dir.join("runs").join(&run).join("latency");
            fs::remove_dir_all(&latency).unwrap();
            fs::create_dir(&latency).unwrap();
            for entry in fs::read_dir(single.join("runs").join(&run).join("latency")).unwrap() {
                let entry = entry.unwrap();
                fs::copy(entry.path(), latency.join(entry.file_name())).unwrap();
            }
        }
    }
    let again_root = tmp.path().join("again");
    ok(&merge(&shards, &again_root));
    let again = latest(&again_root, "exp1");
    assert_eq!(numbers(&s, false).to_string(), numbers(&json(&again.join("summary.json")), false).to_string());
    let (a, b) =
        (fs::read_to_string(single.join("report.md")).unwrap(), fs::read_to_string(again.join("report.md")).unwrap());
    assert_eq!(without_timing(&a), without_timing(&b));
    assert!(b.contains("Merged from 3 shards") && b.contains("- shard 2/3 on "), "the timing section names the shards");
}

/// A 4-loop experiment: reading `ours`, one seed, 20 ticks.
fn tiny(first_seed: u64) -> Vec<String> {
    [
        "--config",
        &repo("config/exp1.toml"),
        "--set",
        "experiment.seeds=1",
        "--set",
        "scenario.ticks=20",
        "--set",
        "experiment.readings=[\"ours\"]",
        "--set",
        &format!("experiment.first_seed={first_seed}"),
    ]
    .iter()
    .map(|s| (*s).to_owned())
    .collect()
}

fn refused(shards: &[PathBuf], out: &Path, words: &[&str]) {
    let result = merge(shards, out);
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert_eq!(result.status.code(), Some(2), "{stderr}");
    for w in words {
        assert!(stderr.contains(w), "expected `{w}` in: {stderr}");
    }
    assert!(!out.exists(), "nothing written: {}", out.display());
}

#[test]
fn merging_a_missing_duplicated_unfinished_or_foreign_shard_is_refused_and_writes_nothing() {
    let tmp = Leftovers::guard();
    let root = tmp.path().join("shards");
    let config = tiny(1);
    let config: Vec<&str> = config.iter().map(String::as_str).collect();
    for i in 1..=2 {
        ok(&exp(&config, &root, &["--shard", &format!("{i}/2")]));
    }
    let [one, two] = <[PathBuf; 2]>::try_from(shard_dirs(&root, "exp1", 2)).unwrap();
    let out = tmp.path().join("merged");

    refused(
        std::slice::from_ref(&one),
        &out,
        &["shard 2/2 is missing: 2 of the experiment's 4 loops", "nothing was written"],
    );
    refused(&[one.clone(), two.clone(), one.clone()], &out, &["is given 2 times", "more than one shard"]);
    let copy = tmp.path().join("copy-of-2");
    fs::create_dir(&copy).unwrap();
    ok(&Command::new("cp").args(["-r", &format!("{}/.", two.display()), copy.to_str().unwrap()]).output().unwrap());
    refused(&[one.clone(), two.clone(), copy.clone()], &out, &["2 loops are in more than one shard, shard 2/2"]);
    // A configuration edited by hand into one that does not validate.
    let edited = fs::read_to_string(copy.join("config.toml")).unwrap();
    assert!(edited.contains("\nseeds = 1\n"));
    fs::write(copy.join("config.toml"), edited.replace("\nseeds = 1\n", "\nseeds = 0\n")).unwrap();
    refused(&[one.clone(), copy], &out, &["config.toml: experiment.seeds"]);

    let other_root = tmp.path().join("other");
    let other = tiny(5);
    let other: Vec<&str> = other.iter().map(String::as_str).collect();
    ok(&exp(&other, &other_root, &["--shard", "2/2"]));
    let foreign = shard_dirs(&other_root, "exp1", 2).remove(1);
    refused(
        &[one.clone(), foreign],
        &out,
        &["is from another experiment", "`experiment.first_seed` is 1 there, 5 here"],
    );

    refused(&[one.clone(), tmp.path().to_path_buf()], &out, &["not a shard directory"]);

    // An unfinished shard: one of its loops lost its summary (as after a kill).
    let loop_name = runs(&two)[0].clone();
    let summary = two.join("runs").join(&loop_name).join("summary.json");
    let kept = fs::read(&summary).unwrap();
    fs::remove_file(&summary).unwrap();
    refused(&[one.clone(), two.clone()], &out, &["shard 2/2", "is unfinished: 1 of its 2 loops", &loop_name]);
    fs::write(&summary, kept).unwrap();
    ok(&merge(&[two, one], &out));
    assert_eq!(runs(&latest(&out, "exp1")).len(), 4);
}

#[test]
fn a_shard_run_again_reruns_only_its_unfinished_loops_and_refuses_another_configuration() {
    let tmp = Leftovers::guard();
    let root = tmp.path().join("shards");
    let config = tiny(1);
    let config: Vec<&str> = config.iter().map(String::as_str).collect();
    ok(&exp(&config, &root, &["--shard", "1/2"]));
    let dir = shard_dirs(&root, "exp1", 2).remove(0);
    let names = runs(&dir);
    let kept = fs::read(dir.join("runs").join(&names[1]).join("trajectory.csv")).unwrap();
    // A loop cut short: its directory without a summary.
    fs::remove_file(dir.join("runs").join(&names[0]).join("summary.json")).unwrap();
    ok(&exp(&config, &root, &["--shard", "1/2"]));
    let manifest = json(&dir.join("shard.json"));
    let invocations = manifest["invocations"].as_array().unwrap();
    assert_eq!(invocations.len(), 2);
    assert_eq!(invocations[1]["ran"], serde_json::json!([names[0]]), "only the unfinished loop ran again");
    assert_eq!(fs::read(dir.join("runs").join(&names[1]).join("trajectory.csv")).unwrap(), kept);
    assert!(dir.join("runs").join(&names[0]).join("summary.json").is_file());

    let mut changed = config.clone();
    changed.extend(["--set", "scenario.ticks=21"]);
    let result = exp(&changed, &root, &["--shard", "1/2"]);
    assert_eq!(result.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert!(
        stderr.contains("another configuration") && stderr.contains("`scenario.ticks` is 20 there, 21 here"),
        "{stderr}"
    );
    let result = exp(&config, &root, &["--shard", "5/4"]);
    assert_eq!(result.status.code(), Some(2));
    let result = exp(&config, &root, &["--shard", "5/5"]);
    assert_eq!(result.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&result.stderr).contains("the experiment has 4 loops, fewer than 5 shards"));
    // A directory in the shard's place that is not a shard is not continued.
    let stranger = root.join("exp1").join("shard-1-of-3");
    fs::create_dir_all(stranger.join("runs")).unwrap();
    let result = exp(&config, &root, &["--shard", "1/3"]);
    assert_eq!(result.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&result.stderr).contains("not empty but without shard.json"));
    // `--shard env` as a Kubernetes Indexed Job's second pod: shard 2 of 2.
    let mut args = vec!["exp", "--quiet", "--out", root.to_str().unwrap(), "--shard", "env"];
    args.extend_from_slice(&config);
    let k8s = Command::new(bin("auvctl"))
        .args(&args)
        .env_remove("SLURM_ARRAY_TASK_ID")
        .env("JOB_COMPLETION_INDEX", "1")
        .env("AUVMPC_SHARD_COUNT", "2")
        .output()
        .unwrap();
    ok(&k8s);
    assert!(String::from_utf8_lossy(&k8s.stderr).contains("shard 2/2 (from the environment)"));
    ok(&merge(&shard_dirs(&root, "exp1", 2), &tmp.path().join("merged")));
}

/// The launchers, with this build of auvctl.
fn script(name: &str) -> Command {
    let mut command = Command::new("bash");
    command.arg(repo(&format!("scripts/{name}"))).env("AUVCTL", bin("auvctl"));
    command
}

#[test]
fn sweep_parallel_runs_the_shards_on_two_local_slots_and_merges_them() {
    let tmp = Leftovers::guard();
    let out = tmp.path().join("runs");
    let config = tiny(1);
    let sets: Vec<&str> = config[2..].iter().map(String::as_str).collect();
    let result = script("sweep_parallel.sh")
        .args(["--config", &repo("config/exp1.toml"), "--shards", "3", "--slots", "2", "--out", out.to_str().unwrap()])
        .args(&sets)
        .output()
        .unwrap();
    let stdout = ok(&result);
    assert!(stdout.contains("4 loops from 3 shards"), "{stdout}");
    let merged = latest(&out, "exp1");
    let single_root = tmp.path().join("single");
    let config: Vec<&str> = config.iter().map(String::as_str).collect();
    ok(&exp(&config, &single_root, &[]));
    let single = latest(&single_root, "exp1");
    assert_eq!(
        numbers(&json(&single.join("summary.json")), true).to_string(),
        numbers(&json(&merged.join("summary.json")), true).to_string()
    );
    for run in runs(&single) {
        let file = |d: &Path| fs::read(d.join("runs").join(&run).join("trajectory.csv")).unwrap();
        assert!(file(&single) == file(&merged), "{run}");
    }

    // A `parallel` that is not GNU parallel (moreutils' has the same name) is named as such.
    let fake = tmp.path().join("fake-bin");
    fs::create_dir(&fake).unwrap();
    fs::write(fake.join("parallel"), "#!/bin/sh\necho 'parallel from moreutils'\n").unwrap();
    ok(&Command::new("chmod").args(["+x", fake.join("parallel").to_str().unwrap()]).output().unwrap());
    let path = format!("{}:{}", fake.display(), std::env::var("PATH").unwrap_or_default());
    let result = script("sweep_parallel.sh")
        .args([
            "--config",
            &repo("config/exp1.toml"),
            "--shards",
            "3",
            "--out",
            tmp.path().join("no").to_str().unwrap(),
        ])
        .env("PATH", path)
        .output()
        .unwrap();
    assert_eq!(result.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&result.stderr).contains("GNU parallel is not installed"));
    assert!(!tmp.path().join("no").exists());
}

#[test]
fn sweep_slurm_dry_run_prints_the_array_and_the_dependent_merge_and_its_scripts_work() {
    let tmp = Leftovers::guard();
    let out = tmp.path().join("cluster");
    let config = tiny(1);
    let sets: Vec<&str> = config[2..].iter().map(String::as_str).collect();
    let result = script("sweep_slurm.sh")
        .args(["--config", &repo("config/exp1.toml"), "--shards", "3", "--max-running", "2", "--dry-run"])
        .args(["--out", out.to_str().unwrap(), "--sbatch", "--partition=short --time=00:10:00"])
        .args(&sets)
        .output()
        .unwrap();
    let text = ok(&result);
    assert!(!out.exists(), "a dry run writes nothing");
    let dir = out.join("exp1");
    let (shards_part, rest) = text.split_once(&format!("# {}/slurm/merge.sbatch\n", dir.display())).unwrap();
    let (merge_part, submit) = rest.split_once("# submitted with").unwrap();
    let shards_script = shards_part.split_once('\n').unwrap().1;
    for line in ["#SBATCH --array=1-3%2", "export AUVMPC_SHARD_COUNT=3", "--shard env"] {
        assert!(shards_script.contains(line), "`{line}` in:\n{shards_script}");
    }
    assert!(merge_part.contains("exp merge") && merge_part.contains("/exp1/shard-*-of-3 --out"), "{merge_part}");
    let submits: Vec<&str> = submit.lines().filter(|l| l.starts_with("sbatch ")).collect();
    assert_eq!(submits.len(), 2, "{submit}");
    assert!(submits[0].contains("--partition=short") && submits[0].ends_with("shards.sbatch "), "{submit}");
    assert!(
        submits[1].contains("--dependency=afterok:ARRAY_JOB_ID") && submits[1].ends_with("merge.sbatch "),
        "{submit}"
    );

    // The batch scripts themselves, run as Slurm would run them (#SBATCH lines are comments to
    // bash), tasks 3, 1, 2, then the merge.
    fs::create_dir_all(&dir).unwrap();
    let (shards_file, merge_file) = (tmp.path().join("shards.sbatch"), tmp.path().join("merge.sbatch"));
    fs::write(&shards_file, shards_script).unwrap();
    fs::write(&merge_file, merge_part).unwrap();
    for task in ["3", "1", "2"] {
        let run = Command::new("bash")
            .arg(&shards_file)
            .env("SLURM_ARRAY_TASK_ID", task)
            .env("SLURM_ARRAY_TASK_COUNT", "2") // as Slurm counts a resubmission of two tasks
            .env_remove("JOB_COMPLETION_INDEX")
            .output()
            .unwrap();
        ok(&run);
        assert!(String::from_utf8_lossy(&run.stderr).contains(&format!("shard {task}/3")));
    }
    let merged = Command::new("bash").arg(&merge_file).output().unwrap();
    assert!(ok(&merged).contains("4 loops from 3 shards"));
    assert!(latest(&out, "exp1").join("report.md").is_file());
}

#[test]
fn an_interrupted_shard_keeps_its_loops_and_the_same_command_finishes_it() {
    let tmp = Leftovers::guard();
    let root = tmp.path().join("shards");
    let args = [
        "exp",
        "--quiet",
        "--out",
        root.to_str().unwrap(),
        "--config",
        &repo("config/exp1.toml"),
        "--set",
        "experiment.seeds=8",
        "--set",
        "scenario.ticks=200",
        "--set",
        "experiment.readings=[\"ours\"]",
        "--shard",
        "1/2",
    ];
    let mut shard = processes::spawn_auvctl(&args);
    let dir = shard_dirs(&root, "exp1", 2).remove(0);
    let finished = |dir: &Path| {
        fs::read_dir(dir.join("runs"))
            .map(|d| d.flatten().filter(|e| e.path().join("summary.json").exists()).count())
            .unwrap_or(0)
    };
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    while finished(&dir) < 3 {
        assert!(std::time::Instant::now() < deadline, "no runs finished: {}", shard.stderr());
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    // Stopped first, so that it cannot finish its loops before the interrupt lands, however
    // loaded the machine (only auvctl writes a summary.json).
    shard.signal(nix::sys::signal::Signal::SIGSTOP);
    assert!(finished(&dir) < 16, "all 16 loops finished before the shard could be stopped");
    shard.signal(nix::sys::signal::Signal::SIGINT);
    shard.signal(nix::sys::signal::Signal::SIGCONT);
    let status = shard.wait_timeout(std::time::Duration::from_secs(30));
    assert_eq!(status.code(), Some(130), "{}", shard.stderr());
    let stderr = shard.stderr();
    assert!(stderr.contains("interrupted after") && stderr.contains("--shard 1/2 --out"), "{stderr}");
    let done = finished(&dir);
    assert!((3..16).contains(&done), "{done} of 16 finished");
    let manifest = json(&dir.join("shard.json"));
    assert_eq!(
        manifest["invocations"][0]["ran"].as_array().unwrap().len(),
        done,
        "the interrupted invocation recorded"
    );
    // A merge now is refused, and names the command that finishes the shard; run from
    // elsewhere (the shard named relative to the temporary directory), the command still works.
    let merge = Command::new(bin("auvctl"))
        .args(["exp", "merge", "shards/exp1/shard-1-of-2", "--out", "merged"])
        .current_dir(tmp.path())
        .output()
        .unwrap();
    assert_eq!(merge.status.code(), Some(2), "{}", String::from_utf8_lossy(&merge.stderr));
    let refusal = String::from_utf8_lossy(&merge.stderr).into_owned();
    assert!(refusal.contains("is unfinished"), "{refusal}");
    // Its hint, run as printed, continues the shard where it stopped; the interruption's hint
    // then finds nothing left to run, in the same directory.
    let (hint, result) = processes::run_hint(&refusal, "finish it with: ");
    assert!(result.status.success(), "{hint}: {}", String::from_utf8_lossy(&result.stderr));
    let manifest = json(&dir.join("shard.json"));
    assert_eq!(manifest["invocations"][1]["ran"].as_array().unwrap().len(), 16 - done, "{hint}: only the rest ran");
    let (hint, result) = processes::run_hint(&stderr, "Resume with: ");
    assert!(result.status.success(), "{hint}: {}", String::from_utf8_lossy(&result.stderr));
    let manifest = json(&dir.join("shard.json"));
    assert_eq!(manifest["invocations"][2]["ran"].as_array().unwrap().len(), 0, "{hint}: nothing left to run");
    assert_eq!(finished(&dir), 16);
}

/// report.md without what the machine measures: the sections "Where the time went" and
/// "Compute per tick (measured)".
fn without_measured(report: &str) -> String {
    let mut out = Vec::new();
    let mut measured = false;
    for line in report.lines() {
        if line.starts_with("## ") {
            measured = line == "## Where the time went" || line == "## Compute per tick (measured)";
        }
        if !measured {
            out.push(line);
        }
    }
    out.join("\n")
}

/// The envelope's summary.json without what the machine measures (`timing`, and each cell's
/// compute percentiles).
fn envelope_numbers(summary: &serde_json::Value) -> String {
    let mut s = summary.clone();
    s.as_object_mut().unwrap().remove("timing");
    for cell in s["envelope"].as_array_mut().unwrap() {
        let cell = cell.as_object_mut().unwrap();
        cell.remove("compute_p50_us");
        cell.remove("compute_p99_us");
    }
    s.to_string()
}

/// `scripts/run_all.sh envelope --quick` (in process, as CI runs it), then the same preset in
/// two shards merged: the same run directories with the same bytes, the same report but for
/// its measured compute, and every run's `outcome` recomputed from its trajectory.csv and
/// config.toml by scripts/outcome.py (Python, none of our code) equal to the bit.
#[test]
fn the_quick_envelope_merged_from_shards_is_the_unsharded_one_and_its_outcomes_recompute() {
    let tmp = Leftovers::guard();
    let single_root = tmp.path().join("single");
    let run = |more: &[&str]| {
        let mut command = script("run_all.sh");
        command.args(["envelope", "--quick", "--quiet", "--out"]).arg(&single_root).args(more);
        command.output().unwrap()
    };
    let printed = ok(&run(&[]));
    assert!(printed.contains("| reading | scheme | runs | arrived |"), "{printed}");
    let single = latest(&single_root, "envelope");
    let names = runs(&single);
    // 2 readings × 4 schemes × 4 (N, Nu) × 8 cells × 3 seeds.
    assert_eq!(names.len(), 768);

    let shards_root = tmp.path().join("shards");
    for i in 1..=2 {
        let mut command = script("run_all.sh");
        command.args(["envelope", "--quick", "--quiet", "--shard", &format!("{i}/2"), "--out"]).arg(&shards_root);
        ok(&command.output().unwrap());
    }
    ok(&merge(&shard_dirs(&shards_root, "envelope", 2), &tmp.path().join("merged")));
    let merged = latest(&tmp.path().join("merged"), "envelope");
    assert_eq!(runs(&merged), names);
    for name in &names {
        for file in ["trajectory.csv", "config.toml"] {
            let (a, b) = (single.join("runs").join(name).join(file), merged.join("runs").join(name).join(file));
            assert!(fs::read(&a).unwrap() == fs::read(&b).unwrap(), "{name}/{file} differs");
        }
    }
    let (s, m) = (json(&single.join("summary.json")), json(&merged.join("summary.json")));
    assert_eq!(envelope_numbers(&s), envelope_numbers(&m));
    let (a, b) =
        (fs::read_to_string(single.join("report.md")).unwrap(), fs::read_to_string(merged.join("report.md")).unwrap());
    assert_eq!(without_measured(&a), without_measured(&b));
    for section in ["## Summary", "## The frontier", "## Success rate per (N, Nu)", "## Cost, settling"] {
        assert!(a.contains(section), "{section}");
    }
    // A heat map per reading and scheme, each rendered and labelled.
    assert_eq!(figures::check_figures(&single.join("figures")), 8);

    // The outcomes, from the files alone. Every kind is among them: arrived, not, diverged.
    let dirs: Vec<PathBuf> = names.iter().map(|n| single.join("runs").join(n)).collect();
    let python = Command::new("python3").arg(repo("scripts/outcome.py")).args(&dirs).output().unwrap();
    let lines = ok(&python);
    let mut kinds = std::collections::BTreeSet::new();
    for (dir, line) in dirs.iter().zip(lines.lines()) {
        let recomputed: serde_json::Value = serde_json::from_str(line).unwrap();
        let summary = json(&dir.join("summary.json"));
        let recorded = &summary["outcome"];
        assert_eq!(&recomputed, recorded, "{}", dir.display());
        // The final error is of x(K), recorded as `final_state` (trajectory.csv ends at K − 1).
        let config: toml::Value = toml::from_str(&fs::read_to_string(dir.join("config.toml")).unwrap()).unwrap();
        let goal: Vec<f64> =
            config["scenario"]["setpoint_position"].as_array().unwrap().iter().map(|v| v.as_float().unwrap()).collect();
        let x: Vec<f64> = summary["final_state"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        let heading = (x[2] - goal[2]).rem_euclid(std::f64::consts::TAU);
        let heading = if heading > std::f64::consts::PI { heading - std::f64::consts::TAU } else { heading };
        let expected = [(x[0] - goal[0]).abs(), (x[1] - goal[1]).abs(), heading.abs()];
        let final_error: Vec<f64> =
            summary["final_error"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        assert_eq!(final_error, expected, "{}: final_error from final_state", dir.display());
        kinds.insert((recorded["success"].as_bool().unwrap(), recorded["diverged"].as_bool().unwrap()));
    }
    assert_eq!(lines.lines().count(), dirs.len());
    assert_eq!(kinds.len(), 3, "arrived, missed and diverged runs: {kinds:?}");
}
