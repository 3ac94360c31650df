//! Every refusal (exit 2) of every `auvctl` subcommand, and of the process binaries, leaves
//! the file system as it was: each is decided before the first write. The cases are the exit-2
//! paths of the code, enumerated (clap's, the configuration's, each subcommand's own checks, the
//! output directory's: not empty, held by another run); each runs in a scratch directory that
//! holds every fixture it needs, as its working directory (so a default output such as `runs/`
//! would show too), and the whole tree — every path, its kind, its permission bits and its bytes
//! — is compared before and after.

use crate::util::{run_auvctl, temp_dir};
use std::collections::BTreeMap;
use std::fs;
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::Command;

/// Every entry under `root`: relative path → kind, mode and content.
fn snapshot(root: &Path) -> BTreeMap<PathBuf, (char, u32, Vec<u8>)> {
    let mut entries = BTreeMap::new();
    let mut todo = vec![root.to_path_buf()];
    while let Some(dir) = todo.pop() {
        for entry in fs::read_dir(&dir).unwrap().flatten() {
            let path = entry.path();
            let meta = fs::symlink_metadata(&path).unwrap();
            let mode = meta.permissions().mode();
            let relative = path.strip_prefix(root).unwrap().to_path_buf();
            let (kind, bytes) = if meta.file_type().is_symlink() {
                ('l', fs::read_link(&path).unwrap().into_os_string().into_encoded_bytes())
            } else if meta.is_dir() {
                todo.push(path.clone());
                ('d', Vec::new())
            } else if !meta.is_file() {
                // A FIFO fixture: reading it would block.
                ('p', Vec::new())
            } else {
                ('f', fs::read(&path).unwrap())
            };
            entries.insert(relative, (kind, mode, bytes));
        }
    }
    entries
}

/// The fixtures every case may name, in `root`.
struct Fixtures {
    /// A `bins/` directory with auvctl and the loop's binaries but no auv-link: a build
    /// without the `link` feature.
    no_link: PathBuf,
    /// Held by this test (the lock of another run) for as long as the value lives.
    _held: [auvmpc::record::lock::DirLock; 2],
}

fn ok(args: &[&str], cwd: &Path) {
    let out = crate::util::auvctl().args(args).current_dir(cwd).output().unwrap();
    assert!(out.status.success(), "{args:?}: {}", String::from_utf8_lossy(&out.stderr));
}

fn fixtures(root: &Path) -> Fixtures {
    // A finished run, and one a run holds.
    ok(&["run", "--scheme", "lmpc", "--set", "scenario.ticks=5", "--out", "full"], root);
    ok(&["sim", "--scheme", "lmpc", "--set", "scenario.ticks=5", "--out", "held"], root);
    // A directory with a file of the user's.
    fs::create_dir(root.join("keep")).unwrap();
    fs::write(root.join("keep/notes.txt"), "mine\n").unwrap();
    fs::write(root.join("bad.toml"), "[mpc]\nhorizn = 9\n").unwrap();
    // A one-loop experiment, and a two-loop one cut in two shards, of which shard 1 ran.
    let tiny = [
        "--set",
        "experiment.schemes=[\"lmpc\"]",
        "--set",
        "experiment.readings=[\"ours\"]",
        "--set",
        "scenario.ticks=5",
        "--quiet",
    ];
    ok(&[&["exp", "--set", "experiment.seeds=1", "--out", "exps"][..], &tiny].concat(), root);
    ok(&[&["exp", "--set", "experiment.seeds=2", "--out", "shards", "--shard", "1/2"][..], &tiny].concat(), root);
    let experiment = fs::read_dir(root.join("exps/exp1")).unwrap().flatten().find(|e| e.file_name() != "latest");
    let experiment = experiment.unwrap().path();
    fs::rename(&experiment, root.join("exps/exp1/one")).unwrap();
    let _ = fs::remove_file(root.join("exps/exp1/latest"));
    std::os::unix::fs::symlink("one", root.join("exps/exp1/latest")).unwrap();
    ok(&[&["exp", "--set", "experiment.seeds=1", "--out", "busy"][..], &tiny].concat(), root);
    let busy = fs::read_dir(root.join("busy/exp1")).unwrap().flatten().find(|e| e.file_name() != "latest");
    let busy = busy.unwrap().path();
    fs::rename(&busy, root.join("busy/exp1/one")).unwrap();
    let _ = fs::remove_file(root.join("busy/exp1/latest"));
    // Input files that must be refused before they are read: a FIFO without a writer, one
    // over the size limit; a lock file planted as a link to a file of the user's.
    nix::unistd::mkfifo(&root.join("fifo.toml"), nix::sys::stat::Mode::S_IRWXU).unwrap();
    fs::write(root.join("huge.toml"), vec![b'#'; (auvmpc::config::MAX_INPUT_BYTES + 1) as usize]).unwrap();
    fs::create_dir(root.join("linked")).unwrap();
    std::os::unix::fs::symlink("../keep/notes.txt", root.join("linked/.auvmpc.lock")).unwrap();
    // Link keys `auvctl join --link-key` refuses: one others may read, one of the wrong size,
    // a link to a key.
    use std::os::unix::fs::PermissionsExt;
    fs::write(root.join("open.key"), format!("controller:{}\n", "0".repeat(64))).unwrap();
    fs::set_permissions(root.join("open.key"), fs::Permissions::from_mode(0o644)).unwrap();
    fs::write(root.join("short.key"), "controller:abc\n").unwrap();
    fs::set_permissions(root.join("short.key"), fs::Permissions::from_mode(0o600)).unwrap();
    std::os::unix::fs::symlink("short.key", root.join("linked.key")).unwrap();
    // Plans a process must refuse as the command line refuses their values: each a copy of
    // the finished run's plan in a directory of its own, with one line changed.
    let plan = fs::read_to_string(root.join("full/plan.toml")).unwrap();
    for (name, from, to) in [
        ("elsewhere", "run_dir = \"full\"", "run_dir = \"keep\""),
        ("timeout", "timeout_ns = 2000000000", "timeout_ns = 0"),
        ("misses", "max_misses = 3", "max_misses = 0"),
        ("readers", "wait_for_readers = 0", "wait_for_readers = 99"),
        ("nan-mass", "mass_scale = 1.0", "mass_scale = nan"),
    ] {
        assert!(plan.contains(from), "{from} in the plan:\n{plan}");
        let dir = root.join("plans").join(name);
        fs::create_dir_all(&dir).unwrap();
        let run_dir = format!("run_dir = \"plans/{name}\"");
        let text = plan.replace("run_dir = \"full\"", &run_dir).replace(from, to);
        let text = if name == "elsewhere" { plan.replace(from, to) } else { text };
        fs::write(dir.join("plan.toml"), text).unwrap();
    }
    // The binaries without auv-link.
    let no_link = root.join("bins");
    fs::create_dir(&no_link).unwrap();
    let built = PathBuf::from(env!("CARGO_BIN_EXE_auvctl")).parent().unwrap().to_path_buf();
    for name in ["auvctl", "auv-plant", "auv-estimator", "auv-controller"] {
        fs::copy(built.join(name), no_link.join(name)).unwrap();
    }
    let held = [
        auvmpc::record::lock::DirLock::acquire(&root.join("held")).unwrap(),
        auvmpc::record::lock::DirLock::acquire(&root.join("busy/exp1/one")).unwrap(),
    ];
    Fixtures { no_link: no_link.join("auvctl"), _held: held }
}

/// A refusal: the program (`auvctl` unless named), its arguments, the words its one-line
/// message must hold.
struct Case {
    program: Option<&'static str>,
    args: &'static [&'static str],
    words: &'static str,
}

const fn auvctl(args: &'static [&'static str], words: &'static str) -> Case {
    Case { program: None, args, words }
}

/// Every exit-2 path, by subcommand.
const CASES: &[Case] = &[
    // clap: what the command line cannot parse.
    auvctl(&["bogus"], "unrecognized subcommand"),
    auvctl(&["sim", "--scheme", "pid", "--out", "o"], "invalid value 'pid'"),
    auvctl(&["sim", "--out", "o"], "--scheme"),
    auvctl(&["run", "--scheme", "lmpc", "--clock", "sometimes", "--out", "o"], "invalid value 'sometimes'"),
    auvctl(&["run", "--scheme", "lmpc", "--standby", "lmpc", "--out", "o"], "SCHEME:ID"),
    auvctl(&["exp", "--jobs", "0", "--out", "o"], "--jobs"),
    auvctl(&["exp", "--shard", "1/2", "--resume", "exps/exp1/one"], "cannot be used with"),
    auvctl(&["join", "nowhere", "--scheme", "lmpc", "--id", "2", "--out", "o"], "nowhere"),
    auvctl(&["swap", "--run", "full"], "--to"),
    // The configuration, in every command that loads one.
    auvctl(&["sim", "--scheme", "lmpc", "--config", "bad.toml", "--out", "o"], "mpc.horizn"),
    auvctl(&["sim", "--scheme", "lmpc", "--config", "keep", "--out", "o"], "keep: cannot read the configuration"),
    auvctl(&["sim", "--scheme", "lmpc", "--config", "missing.toml", "--out", "o"], "missing.toml"),
    auvctl(&["run", "--scheme", "lmpc", "--set", "mpc.horizon=0", "--out", "o"], "mpc.horizon"),
    auvctl(&["exp", "--set", "experiment.seeds=0", "--out", "o"], "experiment.seeds"),
    auvctl(&["config", "show", "--set", "mpc.horizn=9"], "mpc.horizn"),
    // Input that must be refused before any numerical work or any blocking read.
    auvctl(&["sim", "--scheme", "lmpc", "--set", "plant.mass_scale=nan", "--out", "o"], "plant.mass_scale"),
    auvctl(&["sim", "--scheme", "lmpc", "--set", "plant.damping_scale=inf", "--out", "o"], "plant.damping_scale"),
    auvctl(
        &["sim", "--scheme", "lmpc", "--set", "plant.mass=[[nan,0,0],[0,33.8,1],[0,1,2.76]]", "--out", "o"],
        "plant.mass",
    ),
    auvctl(&["sim", "--scheme", "lmpc", "--set", "model.mass=[1e308,33.8,2.76]", "--out", "o"], "model.mass"),
    auvctl(&["sim", "--scheme", "lmpc", "--set", "model.damping=[2,7,1e300]", "--out", "o"], "model.damping"),
    auvctl(&["sim", "--scheme", "lmpc", "--config", "/dev/zero", "--out", "o"], "is a device"),
    auvctl(&["sim", "--scheme", "lmpc", "--config", "fifo.toml", "--out", "o"], "is a FIFO"),
    auvctl(&["run", "--scheme", "lmpc", "--config", "huge.toml", "--out", "o"], "more than the 1048576"),
    auvctl(&["exp", "--config", "fifo.toml", "--out", "o"], "is a FIFO"),
    auvctl(&["sim", "--scheme", "lmpc", "--out", "linked"], "is a symbolic link"),
    auvctl(&["run", "--scheme", "lmpc", "--out", "linked", "--force"], "is a symbolic link"),
    // Plan files, checked as the command line is.
    Case { program: Some("auv-plant"), args: &["--plan", "fifo.toml"], words: "is a FIFO" },
    Case { program: Some("auv-plant"), args: &["--plan", "plans/elsewhere/plan.toml"], words: "is not the directory" },
    Case { program: Some("auv-estimator"), args: &["--plan", "plans/timeout/plan.toml"], words: "timeout" },
    Case { program: Some("auv-plant"), args: &["--plan", "plans/misses/plan.toml"], words: "max_misses" },
    Case { program: Some("auv-controller"), args: &["--plan", "plans/readers/plan.toml", "--id", "1"], words: "99" },
    Case { program: Some("auv-plant"), args: &["--plan", "plans/nan-mass/plan.toml"], words: "mass_scale" },
    // auvctl sim.
    auvctl(&["sim", "--scheme", "lmpc", "--dump-qp", "q.jsonl", "--out", "o"], "--dump-qp"),
    auvctl(&["sim", "--scheme", "rnn", "--dump-nmpc", "n.jsonl", "--out", "o"], "--dump-nmpc needs the nmpc scheme"),
    auvctl(&["sim", "--scheme", "lmpc", "--out", "keep"], "not empty"),
    auvctl(&["sim", "--scheme", "lmpc", "--out", "full"], "not empty"),
    auvctl(&["sim", "--scheme", "lmpc", "--out", "held", "--force"], "in use by another run"),
    // auvctl run.
    auvctl(&["run", "--scheme", "lmpc", "--out", "keep"], "not empty"),
    auvctl(&["run", "--scheme", "lmpc", "--out", "held", "--force"], "in use by another run"),
    auvctl(&["run", "--scheme", "lmpc", "--wait-for-readers", "99", "--out", "o"], "--wait-for-readers 99"),
    auvctl(
        &[
            "run",
            "--scheme",
            "lmpc",
            "--clock",
            "realtime",
            "--set",
            "scenario.ticks=10000000",
            "--standby",
            "rnn:2",
            "--standby",
            "nmpc:3",
            "--standby",
            "lmpc:4",
            "--out",
            "o",
        ],
        "beyond the 16.0 GiB",
    ),
    auvctl(&["run", "--scheme", "lmpc", "--standby", "nmpc:1", "--out", "o"], "id 1 is taken"),
    auvctl(&["run", "--scheme", "lmpc", "--clock", "realtime", "--period-ms", "0", "--out", "o"], "--period-ms"),
    auvctl(
        &[
            "run",
            "--scheme",
            "lmpc",
            "--link-listen",
            "tcp/127.0.0.1:9",
            "--link-config",
            "missing.json5",
            "--out",
            "o",
        ],
        "missing.json5",
    ),
    // auvctl run --link-listen on a build without the link (the `bins/` copy).
    Case {
        program: Some("no-link"),
        args: &["run", "--scheme", "lmpc", "--link-listen", "tcp/127.0.0.1:9", "--out", "o"],
        words: "auv-link is not built",
    },
    // auvctl exp.
    auvctl(&["exp", "--resume", "keep"], "not an experiment directory"),
    auvctl(&["exp", "--resume", "exps/exp1/one", "--set", "experiment.seeds=3"], "another configuration"),
    auvctl(&["exp", "--config", "exps/exp1/one/config.toml", "--resume", "busy/exp1/one"], "in use by another run"),
    auvctl(&["exp", "--shard", "1/10000", "--out", "o"], "fewer than 10000 shards"),
    auvctl(&["exp", "--shard", "0/3", "--out", "o"], "numbered 1..=3"),
    auvctl(&["exp", "--shard", "env", "--out", "o"], "SLURM_ARRAY_TASK_ID"),
    auvctl(
        &[
            "exp",
            "--config",
            "shards/exp1/shard-1-of-2/config.toml",
            "--set",
            "scenario.ticks=6",
            "--shard",
            "1/2",
            "--out",
            "shards",
        ],
        "another configuration",
    ),
    auvctl(&["exp", "--set", "scenario.ticks=10000000", "--out", "o"], "GiB"),
    // auvctl exp merge.
    auvctl(&["exp", "merge", "keep", "--out", "o"], "not a shard directory"),
    auvctl(&["exp", "merge", "shards/exp1/shard-1-of-2", "--out", "o"], "shard 2"),
    // Commands that read a finished run.
    auvctl(&["report", "held"], "still going on"),
    auvctl(&["export", "held", "--format", "csv"], "still going on"),
    auvctl(&["export", "keep", "--format", "csv"], "run.log"),
    auvctl(&["replay", "held"], "still going on"),
    auvctl(&["replay", "keep"], "config.toml"),
    auvctl(&["replay", "full", "--id", "7"], "controller 7"),
    auvctl(&["replay", "full", "--set", "mpc.horizn=9"], "mpc.horizn"),
    // Commands that talk to a running loop.
    auvctl(&["controllers"], "--run DIR or --domain NAME"),
    auvctl(&["controllers", "--run", "keep"], "not a run directory"),
    auvctl(&["swap", "--run", "keep", "--to", "2"], "not a run directory"),
    auvctl(&["start-controller", "--run", "keep", "--scheme", "lmpc", "--id", "2"], "not a run directory"),
    auvctl(&["stop-controller", "--run", "keep", "2"], "not a run directory"),
    auvctl(&["monitor", "--run", "keep", "--plain"], "not a run directory"),
    // auvctl join.
    auvctl(
        &["join", "tcp/127.0.0.1:9", "--link-insecure-no-auth", "--scheme", "lmpc", "--id", "2", "--out", "keep"],
        "not empty",
    ),
    auvctl(
        &[
            "join",
            "tcp/127.0.0.1:9",
            "--link-insecure-no-auth",
            "--scheme",
            "lmpc",
            "--id",
            "2",
            "--out",
            "held",
            "--force",
        ],
        "in use",
    ),
    auvctl(
        &[
            "join",
            "tcp/127.0.0.1:9",
            "--link-insecure-no-auth",
            "--scheme",
            "lmpc",
            "--id",
            "2",
            "--link-config",
            "missing.json5",
            "--out",
            "o",
        ],
        "missing.json5",
    ),
    Case {
        program: Some("no-link"),
        args: &["join", "tcp/127.0.0.1:9", "--link-insecure-no-auth", "--scheme", "lmpc", "--id", "2", "--out", "o"],
        words: "auv-link is not built",
    },
    // … its key: required (or the loud opt-out), and refused unless it is this user's own
    // regular file, closed to others, of a key's size.
    auvctl(&["join", "tcp/127.0.0.1:9", "--scheme", "lmpc", "--id", "2", "--out", "o"], "--link-key"),
    auvctl(
        &["join", "tcp/127.0.0.1:9", "--link-key", "missing.key", "--scheme", "lmpc", "--id", "2", "--out", "o"],
        "missing.key: cannot be read",
    ),
    auvctl(
        &["join", "tcp/127.0.0.1:9", "--link-key", "open.key", "--scheme", "lmpc", "--id", "2", "--out", "o"],
        "chmod 600",
    ),
    auvctl(
        &["join", "tcp/127.0.0.1:9", "--link-key", "short.key", "--scheme", "lmpc", "--id", "2", "--out", "o"],
        "is 15 bytes",
    ),
    auvctl(
        &["join", "tcp/127.0.0.1:9", "--link-key", "linked.key", "--scheme", "lmpc", "--id", "2", "--out", "o"],
        "symbolic link",
    ),
    auvctl(
        &["join", "tcp/127.0.0.1:9", "--link-key", "fifo.toml", "--scheme", "lmpc", "--id", "2", "--out", "o"],
        "not a regular file",
    ),
    Case {
        program: Some("no-link"),
        args: &["join", "tcp/127.0.0.1:9", "--link-key", "open.key", "--scheme", "lmpc", "--id", "2", "--out", "o"],
        words: "chmod 600",
    },
    auvctl(&["run", "--scheme", "lmpc", "--link-insecure-no-auth", "--out", "o"], "--link-listen"),
    // The process binaries, given a plan they cannot use.
    Case { program: Some("auv-plant"), args: &["--plan", "keep/plan.toml"], words: "cannot read the run plan" },
    Case { program: Some("auv-estimator"), args: &["--plan", "bad.toml"], words: "bad.toml" },
    Case { program: Some("auv-controller"), args: &["--plan", "full/config.toml", "--id", "1"], words: "config.toml" },
    Case { program: Some("auv-plant"), args: &["--plan", "full/plan.toml", "--serve"], words: "--serve" },
];

/// How long a refusal may take before it counts as a hang: not a speed (a refusal takes
/// milliseconds), a bound that keeps a hanging command from hanging the suite.
const HANG: std::time::Duration = std::time::Duration::from_secs(30);

/// Runs `command` to its exit, with stdin closed and stderr captured: (exit code, stderr), or
/// `None` if it was still running after [`HANG`] (then it is killed).
fn run_bounded(mut command: Command) -> Option<(Option<i32>, String)> {
    use std::process::Stdio;
    let stderr = tempfile::NamedTempFile::new().unwrap();
    let mut child =
        command.stdin(Stdio::null()).stdout(Stdio::null()).stderr(stderr.reopen().unwrap()).spawn().unwrap();
    let deadline = std::time::Instant::now() + HANG;
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return Some((status.code(), fs::read_to_string(stderr.path()).unwrap_or_default()));
        }
        if std::time::Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            return None;
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
}

#[test]
fn every_refusal_leaves_the_file_system_as_it_was() {
    let tmp = temp_dir();
    let root = tmp.path().join("scratch");
    fs::create_dir(&root).unwrap();
    let fixtures = fixtures(&root);
    let built = PathBuf::from(env!("CARGO_BIN_EXE_auvctl")).parent().unwrap().to_path_buf();
    let mut failures = Vec::new();
    for case in CASES {
        let program = match case.program {
            None => built.join("auvctl"),
            Some("no-link") => fixtures.no_link.clone(),
            Some(name) => built.join(name),
        };
        let before = snapshot(&root);
        let mut command = Command::new(&program);
        command.args(case.args).current_dir(&root);
        for var in ["SLURM_ARRAY_TASK_ID", "SLURM_ARRAY_TASK_COUNT", "JOB_COMPLETION_INDEX", "AUVMPC_SHARD_COUNT"] {
            command.env_remove(var);
        }
        let what = format!("{} {}", program.file_name().unwrap().to_string_lossy(), case.args.join(" "));
        let Some((code, message)) = run_bounded(command) else {
            failures.push(format!("{what}: still running after {HANG:?}: it hung instead of refusing (killed)"));
            continue;
        };
        let after = snapshot(&root);
        if code != Some(2) {
            failures.push(format!("{what}: exit {code:?}, not 2: {message}"));
        } else if !message.contains(case.words) {
            failures.push(format!("{what}: the message lacks {:?}: {message}", case.words));
        }
        if before != after {
            let changed: Vec<_> = before
                .keys()
                .chain(after.keys())
                .filter(|k| before.get(*k) != after.get(*k))
                .map(|k| k.display().to_string())
                .collect::<std::collections::BTreeSet<_>>()
                .into_iter()
                .collect();
            failures.push(format!("{what}: changed {changed:?}"));
        }
    }
    assert!(failures.is_empty(), "{} of {} refusals:\n{}", failures.len(), CASES.len(), failures.join("\n"));
    // A lock file another user made (in a directory both may write to) is not this user's lock.
    if nix::unistd::getuid().is_root() {
        let theirs = root.join("theirs");
        fs::create_dir(&theirs).unwrap();
        fs::write(theirs.join(auvmpc::record::lock::LOCK_FILE), "").unwrap();
        std::os::unix::fs::chown(theirs.join(auvmpc::record::lock::LOCK_FILE), Some(65534), Some(65534)).unwrap();
        let before = snapshot(&root);
        let out = crate::util::auvctl()
            .args(["sim", "--scheme", "lmpc", "--out", "theirs"])
            .current_dir(&root)
            .output()
            .unwrap();
        let message = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{message}");
        assert!(message.contains("belongs to another user (uid 65534)"), "{message}");
        assert_eq!(snapshot(&root), before);
    } else {
        eprintln!("skipped: a lock file of another user needs root (chown)");
    }
    // A lock file this user makes is private: 0600.
    let mode = fs::metadata(root.join("full").join(auvmpc::record::lock::LOCK_FILE)).unwrap().permissions().mode();
    assert_eq!(mode & 0o777, 0o600, "the lock file's mode is {:o}", mode & 0o777);
    // The message of a refusal is one line (clap's usage errors aside).
    let out = run_auvctl(&["sim", "--scheme", "lmpc", "--out", root.join("keep").to_str().unwrap()]);
    assert_eq!(String::from_utf8_lossy(&out.stderr).lines().count(), 1);
}
