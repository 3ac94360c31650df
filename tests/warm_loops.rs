//! Warm loops: `auvctl exp` keeps each job's plant, estimator and controller processes from one
//! loop to the next (`--serve`). A loop on kept processes must be the loop fresh processes run,
//! byte for byte; a kept process that dies is noticed and replaced; no process outlives the
//! experiment, even one that is killed.
#![allow(clippy::disallowed_methods)] // tests time things with the clock itself

#[path = "support/processes.rs"]
mod processes;

use auvmpc::control::Scheme;
use auvmpc::ipc::Domain;
use auvmpc::pipeline::PipelineError;
use auvmpc::pipeline::supervisor::SupervisorOptions;
use auvmpc::pipeline::warm::WarmLoops;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use processes::{Leftovers, bin, run_auvctl};
use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

fn run_dirs(experiment_root: &Path) -> Vec<PathBuf> {
    let latest = experiment_root.join("exp1/latest/runs");
    let mut dirs: Vec<_> = fs::read_dir(&latest).unwrap().map(|e| e.unwrap().path()).collect();
    dirs.sort();
    dirs
}

fn events(run: &Path) -> String {
    fs::read_to_string(run.join("events.jsonl")).unwrap()
}

/// The pid in a `start_controller` event's detail (`… (pid N…`).
fn controller_pid(run: &Path) -> u32 {
    let text = events(run);
    let at = text.find("(pid ").expect("the start event names the pid") + 5;
    text[at..].split(|c: char| !c.is_ascii_digit()).next().unwrap().parse().unwrap()
}

/// Runs and has not exited (a zombie not yet reaped counts as exited).
fn alive(pid: u32) -> bool {
    auvmpc::process::is_running(pid)
}

#[test]
fn an_experiment_on_kept_processes_writes_what_fresh_processes_write() {
    let tmp = Leftovers::guard();
    let (warm, fresh) = (tmp.path().join("warm"), tmp.path().join("fresh"));
    for (out, extra) in [(&warm, None), (&fresh, Some("--fresh-processes"))] {
        let mut args = vec!["exp", "--set", "experiment.seeds=2", "--quiet", "--out", out.to_str().unwrap()];
        args.extend(extra);
        let done = run_auvctl(&args);
        assert!(done.status.success(), "{}", String::from_utf8_lossy(&done.stderr));
    }
    let (warm_runs, fresh_runs) = (run_dirs(&warm), run_dirs(&fresh));
    assert_eq!(warm_runs.len(), 24, "3 readings × 4 schemes × 2 seeds");
    assert_eq!(warm_runs.iter().map(|d| d.file_name()).collect::<Vec<_>>(), {
        fresh_runs.iter().map(|d| d.file_name()).collect::<Vec<_>>()
    });
    for (w, f) in warm_runs.iter().zip(&fresh_runs) {
        for file in ["trajectory.csv", "plan.toml", "config.toml"] {
            let (a, b) = (fs::read(w.join(file)).unwrap(), fs::read(f.join(file)).unwrap());
            if file == "plan.toml" {
                // The run directory and the domain differ (one per job against one per loop),
                // and the supervisor's pid (`orders_from`, each experiment its own auvctl);
                // nothing else does.
                let strip = |t: &[u8]| {
                    let text = String::from_utf8_lossy(t).into_owned();
                    let keys = ["run_dir =", "name =", "root =", "orders_from ="];
                    let other = |l: &&str| keys.iter().any(|k| l.starts_with(k));
                    text.lines().filter(|l| !other(l)).collect::<Vec<_>>().join("\n")
                };
                assert_eq!(strip(&a), strip(&b), "{}", w.display());
            } else {
                assert!(a == b, "{} differs in {}", file, w.display());
            }
        }
        let summary = |d: &Path| -> serde_json::Value {
            serde_json::from_str(&fs::read_to_string(d.join("summary.json")).unwrap()).unwrap()
        };
        let (sw, sf) = (summary(w), summary(f));
        for key in ["metrics", "final_error", "ticks", "missed_ticks"] {
            assert_eq!(sw[key], sf[key], "{key} of {}", w.display());
        }
        // A finished warm loop's domain serves the next loop: no reader may find it from here.
        assert!(!w.join("config/iceoryx2.toml").exists(), "{}", w.display());
        assert!(f.join("config/iceoryx2.toml").exists(), "{}", f.display());
    }
    // One job: the first loop starts the processes, every later one runs on them.
    let kept = warm_runs.iter().filter(|d| events(d).contains("kept from the job's previous loop")).count();
    assert_eq!(kept, 23);
    let pids: std::collections::BTreeSet<u32> = warm_runs.iter().map(|d| controller_pid(d)).collect();
    assert_eq!(pids.len(), 1, "one controller process served every loop: {pids:?}");
    assert!(fresh_runs.iter().all(|d| !events(d).contains("kept")), "--fresh-processes keeps nothing");
    // The experiment ended its processes: they said why, and none outlives it.
    let pid = *pids.first().unwrap();
    assert!(!alive(pid), "controller {pid} outlived the experiment");
    let logs: String = warm_runs.iter().map(|d| fs::read_to_string(d.join("logs/auv-plant.log")).unwrap()).collect();
    assert!(logs.contains("exiting after 24 loops: the supervisor has no more"), "{logs}");
}

fn plan(dir: &Path, scheme: Scheme, seed: u64, ticks: u64) -> auvmpc::plan::RunPlan {
    let mut config = auvmpc::config::Config::default();
    config.scenario.ticks = ticks;
    let request = auvmpc::plan::RunRequest {
        scheme,
        noop: false,
        id: 1,
        seed,
        out: dir.to_path_buf(),
        clock: auvmpc::plan::Clock::LOCKSTEP,
        waiting: auvmpc::ipc::Waiting::Block,
        standbys: Vec::new(),
        swaps: Vec::new(),
        wait_for_readers: 0,
    };
    auvmpc::plan::RunPlan::new(&config, &request).unwrap()
}

fn options() -> SupervisorOptions {
    let bin_dir = bin("auv-plant").parent().unwrap().to_path_buf();
    SupervisorOptions { bin_dir, force: false, announce: false, link: None }
}

#[test]
fn a_kept_process_that_dies_is_noticed_and_the_next_loop_gets_new_ones() {
    let tmp = Leftovers::guard();
    let options = options();
    let mut loops = WarmLoops::new(&options.bin_dir).unwrap();
    let first = loops.run(&plan(&tmp.path().join("a"), Scheme::Lmpc, 1, 30), &options).unwrap();
    let pids = loops.pids().expect("the processes are kept");
    assert!(pids.iter().all(|&p| alive(p)));

    // Killed between two loops: the next loop runs on new processes, and as the first did.
    kill(Pid::from_raw(pids[0] as i32), Signal::SIGKILL).unwrap();
    // Dead (a zombie until the loops reap it) before the next loop asks: a process killed in
    // the instant between its check and the loop's start fails that loop instead (DESIGN §1).
    let stat = format!("/proc/{}/stat", pids[0]);
    while fs::read_to_string(&stat).is_ok_and(|s| !s.contains(") Z ")) {
        std::thread::sleep(Duration::from_millis(5));
    }
    let again = loops.run(&plan(&tmp.path().join("b"), Scheme::Lmpc, 1, 30), &options).unwrap();
    assert_eq!(loops.kept(), 0, "nothing was kept for the second loop");
    assert_eq!(again.metrics, first.metrics);
    assert_eq!(
        fs::read(tmp.path().join("a/trajectory.csv")).unwrap(),
        fs::read(tmp.path().join("b/trajectory.csv")).unwrap()
    );
    let renewed = loops.pids().unwrap();
    assert!(renewed.iter().all(|p| !pids.contains(p)), "{pids:?} against {renewed:?}");
    assert!(!alive(pids[1]) && !alive(pids[2]), "the survivors of the killed set were retired");

    // Stopped in the middle of a loop (SIGTERM to the plant): that loop is interrupted and says
    // so, its processes retire, and the next loop runs on new ones.
    let long = tmp.path().join("c");
    let signal = std::thread::spawn({
        let (trajectory, plant) = (long.join("trajectory.csv"), renewed[0]);
        move || {
            processes::wait_for_lines(&trajectory, 20, Duration::from_secs(30));
            kill(Pid::from_raw(plant as i32), Signal::SIGTERM).unwrap();
        }
    });
    let stopped = loops.run(&plan(&long, Scheme::Lmpc, 2, 1_000_000), &options);
    signal.join().unwrap();
    match stopped {
        Err(PipelineError::Interrupted { by, .. }) => assert!(by.contains("SIGTERM (to auv-plant)"), "{by}"),
        other => panic!("expected the loop to be interrupted: {other:?}"),
    }
    assert!(loops.pids().is_none(), "an interrupted loop's processes are not kept");
    assert!(renewed.iter().all(|&p| !alive(p)), "{renewed:?} outlived their interrupted loop");
    let next = loops.run(&plan(&tmp.path().join("d"), Scheme::Rnn, 3, 30), &options).unwrap();
    assert_eq!(next.ticks, 30);
    let kept = loops.pids().unwrap();
    drop(loops);
    assert!(kept.iter().all(|&p| !alive(p)), "dropping the loops ends their processes");
}

/// `auv-plant --serve` on its own: the protocol's refusals and its end.
#[test]
fn a_serving_process_answers_done_and_refuses_a_plan_of_another_domain() {
    let tmp = Leftovers::guard();
    // Nothing to serve: exit 0, saying so.
    let out = Command::new(bin("auv-plant")).arg("--serve").stdin(Stdio::null()).output().unwrap();
    assert_eq!(out.status.code(), Some(0));
    assert!(String::from_utf8_lossy(&out.stderr).contains("exiting after 0 loops"), "{out:?}");
    // --serve and --plan exclude each other; --serve --scheme too (each plan names the scheme).
    let plan_file = tmp.path().join("x/plan.toml");
    for args in [
        vec!["auv-plant", "--serve", "--plan", plan_file.to_str().unwrap()],
        vec!["auv-controller", "--serve", "--id", "1", "--scheme", "lmpc"],
    ] {
        let out = Command::new(bin(args[0])).args(&args[1..]).stdin(Stdio::null()).output().unwrap();
        assert_eq!(out.status.code(), Some(2), "{args:?}: {out:?}");
        assert!(String::from_utf8_lossy(&out.stderr).contains("cannot be used with"), "{out:?}");
    }
    // The second plan is of another domain: refused with exit 2 and a reason, in its run's log.
    let (one, two) = (tmp.path().join("one"), tmp.path().join("two"));
    let domain = Domain::unique();
    processes::plan_in(&one, &domain, Scheme::Lmpc, 1);
    processes::plan_in(&two, &Domain::unique(), Scheme::Lmpc, 1);
    for dir in [&one, &two] {
        fs::create_dir_all(dir.join("logs")).unwrap();
    }
    // The first loop's STOP, sent until the estimator has taken it and exited.
    let services = auvmpc::ipc::Services::open(&domain, "test-supervisor").unwrap();
    let orders = services.supervisor().unwrap().outbox().unwrap();
    let stop = auvmpc::ipc::Supervisor {
        layout_version: auvmpc::ipc::LAYOUT_VERSION,
        mode: auvmpc::ipc::Supervisor::STOP,
        active_id: 1,
        generation: 1,
        ..auvmpc::ipc::Supervisor::default()
    };
    let mut child = Command::new(bin("auv-estimator"))
        .arg("--serve")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut input = child.stdin.take().unwrap();
    writeln!(input, "{}", one.join("plan.toml").display()).unwrap();
    writeln!(input, "{}", two.join("plan.toml").display()).unwrap();
    drop(input);
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    let status = loop {
        orders.send(stop).unwrap();
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        assert!(std::time::Instant::now() < deadline, "the estimator did not end its loop on STOP");
        std::thread::sleep(Duration::from_millis(20));
    };
    assert_eq!(status.code(), Some(2), "a plan of another domain is a usage error");
    let mut answers = String::new();
    std::io::Read::read_to_string(&mut child.stdout.take().unwrap(), &mut answers).unwrap();
    assert_eq!(answers, "done\n", "the first loop, answered");
    let first = fs::read_to_string(one.join("logs/auv-estimator.log")).unwrap();
    assert!(first.contains("the supervisor's STOP"), "{first}");
    let second = fs::read_to_string(two.join("logs/auv-estimator.log")).unwrap();
    assert!(second.contains("is of domain") && second.contains("(exit 2)"), "{second}");
    drop((orders, services));
    let _ = domain.remove_files();
}

/// `auvctl exp` SIGKILLed in the middle of its loops: its kept processes notice, log why, and
/// exit (nothing outlives the experiment by more than a moment).
///
/// The experiment must still be running when the kill lands, whatever the machine's load: it
/// has 2000 loops (far more than can run while this test looks), and auvctl is stopped
/// (SIGSTOP) once five have started, so that it cannot go on to finish while the test checks
/// that its three kept processes are alive; then it is killed.
#[test]
fn kept_processes_end_when_the_experiment_is_killed() {
    let tmp = Leftovers::guard();
    let out = tmp.path().join("killed");
    let long = [
        "--set",
        "experiment.seeds=2000",
        "--set",
        "experiment.schemes=[\"lmpc\"]",
        "--set",
        "experiment.readings=[\"ours\"]",
        "--set",
        "scenario.ticks=10",
    ];
    let mut exp = processes::spawn_auvctl(&[&["exp", "--quiet", "--out", out.to_str().unwrap()][..], &long].concat());
    // A few loops started: the processes are the kept ones by then.
    let runs = || fs::read_dir(out.join("exp1/latest/runs")).map(|d| d.flatten().count()).unwrap_or(0);
    let deadline = std::time::Instant::now() + Duration::from_secs(120);
    while runs() < 5 {
        assert!(exp.try_status().is_none(), "the experiment ended before its fifth loop: {}", exp.stderr());
        assert!(std::time::Instant::now() < deadline, "no loops after 120 s: {}", exp.stderr());
        std::thread::sleep(Duration::from_millis(10));
    }
    exp.signal(Signal::SIGSTOP);
    let kept = processes::children_of(exp.pid());
    assert!(runs() < 2000, "the experiment ran all of its loops before it was stopped");
    assert_eq!(kept.len(), 3, "plant, estimator and controller: {kept:?}");
    exp.signal(Signal::SIGKILL);
    exp.wait_timeout(Duration::from_secs(10));
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    while kept.iter().any(|&p| alive(p as u32)) {
        assert!(
            std::time::Instant::now() < deadline,
            "{kept:?} outlived the killed experiment by 30 s:\n{}",
            kept.iter()
                .map(|&p| format!(
                    "{}{}",
                    processes::process_tree(p),
                    fs::read_to_string(format!("/proc/{p}/status"))
                        .unwrap_or_default()
                        .lines()
                        .filter(|l| l.starts_with("PPid") || l.starts_with("State"))
                        .collect::<Vec<_>>()
                        .join(" ")
                ))
                .collect::<String>()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let logs: String = fs::read_dir(out.join("exp1/latest/runs"))
        .unwrap()
        .flatten()
        .flat_map(|run| fs::read_dir(run.path().join("logs")).into_iter().flatten().flatten())
        .map(|log| fs::read_to_string(log.path()).unwrap_or_default())
        .collect();
    assert!(logs.matches("its parent (auvctl) is gone").count() >= 3, "{logs}");
    // Nobody was left to remove the job's domain: the loop that was running still names it.
    for run in fs::read_dir(out.join("exp1/latest/runs")).unwrap().flatten() {
        if let Ok(domain) = auvmpc::pipeline::client::domain_of_run(&run.path()) {
            let _ = domain.remove_files();
        }
    }
}
