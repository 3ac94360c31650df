//! Hot swaps and failover with the real processes: standbys in shadow, bumpless switches, no
//! missed tick on a failover, refusals that change nothing, and controllers that come and go.
#![allow(clippy::disallowed_methods)] // tests and benches time things with the clock itself

#[path = "support/figures.rs"]
mod figures;
#[path = "support/processes.rs"]
mod processes;

use auvmpc::config::Config;
use auvmpc::control::{Controller, Scheme, SolveStatus};
use auvmpc::ipc::NodeStatus;
use auvmpc::record::{TrajectoryRow, controller_inputs, read_trajectory};
use auvmpc::sim::ClosedLoop;
use processes::{Leftovers, run_auvctl, spawn_auvctl, wait_for_lines};
use std::fs;
use std::path::Path;
use std::time::{Duration, Instant};

fn rows(dir: &Path) -> Vec<TrajectoryRow> {
    read_trajectory(std::io::BufReader::new(fs::File::open(dir.join("trajectory.csv")).unwrap())).unwrap()
}

fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

fn ok(args: &[&str]) -> String {
    let out = run_auvctl(args);
    assert!(out.status.success(), "auvctl {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn refused(args: &[&str]) -> String {
    let out = run_auvctl(args);
    assert_eq!(
        out.status.code(),
        Some(2),
        "auvctl {args:?} should be refused: {}",
        String::from_utf8_lossy(&out.stdout)
    );
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn a_lockstep_swap_equals_the_in_process_loop_and_is_bumpless() {
    let tmp = Leftovers::guard();
    let run = tmp.path().join("run");
    ok(&[
        "run",
        "--scheme",
        "nmpc",
        "--seed",
        "4",
        "--standby",
        "rnn:2",
        "--swap-at",
        "50:2",
        "--out",
        run.to_str().unwrap(),
    ]);
    let s = summary(&run);
    assert_eq!(s["swaps"].as_array().unwrap().len(), 1);
    assert_eq!(
        (s["swaps"][0]["tick"].as_u64(), s["swaps"][0]["from"].as_u64(), s["swaps"][0]["to"].as_u64()),
        (Some(50), Some(1), Some(2))
    );
    assert_eq!(s["swaps"][0]["reason"], "manual");
    assert_eq!(s["missed_ticks"], 0);

    // The in-process loop whose controller changes at tick 50 (the standby computing in
    // shadow from the start, as the process did) gives the same bytes.
    let config = Config::default();
    let mut closed_loop =
        ClosedLoop::with_controllers(&config, 4, &[(1, Scheme::Nmpc), (2, Scheme::Rnn)], &[(0, 1), (50, 2)]);
    let mut expected = String::from(auvmpc::record::TRAJECTORY_HEADER);
    expected.push('\n');
    while !closed_loop.finished() {
        expected.push_str(&closed_loop.step().row.to_csv());
        expected.push('\n');
    }
    assert_eq!(fs::read_to_string(run.join("trajectory.csv")).unwrap(), expected);

    // Bumpless: at tick 50 the applied command is the RNN's shadow command computed from the
    // applied u(49) (NMPC's), which is not what it would compute from its own last output.
    // (The standby's own output is recomputed here: in lockstep the plant moves on once the
    // active command is in, so the standby's may miss the tick's log record.)
    let recorded = rows(&run);
    let inputs = controller_inputs(&recorded, &config.reference());
    let mut standby = config.controller(Scheme::Rnn);
    let mut own_49 = [0.0; 3];
    for input in &inputs[..50] {
        own_49 = standby.step(input).command.into();
    }
    let applied_49: [f64; 3] = recorded[49].command.into();
    assert_ne!(own_49, applied_49, "the standby's own last output differs from the applied input");
    let from_applied = standby.clone().step(&inputs[50]).command;
    let from_own =
        standby.clone().step(&auvmpc::control::ControlInput { applied_previous: own_49.into(), ..inputs[50] }).command;
    assert_eq!(recorded[50].command, from_applied, "the switch tick applies the shadow command from the applied input");
    assert_ne!(from_applied, from_own, "using its own last output would have given another command");
    assert_eq!(recorded[50].controller, 2);
    assert_eq!(recorded[49].controller, 1);
}

#[test]
fn killing_the_active_controller_fails_over_without_a_missed_tick() {
    let tmp = Leftovers::guard();
    let run = tmp.path().join("run");
    let mut auvctl = spawn_auvctl(&[
        "run",
        "--scheme",
        "nmpc",
        "--standby",
        "lmpc:2",
        "--out",
        run.to_str().unwrap(),
        "--set",
        "scenario.ticks=600",
    ]);
    wait_for_lines(&run.join("trajectory.csv"), 100, Duration::from_secs(20));
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(processes::find_pid(&run, "--id 1 ").expect("controller 1 runs")),
        nix::sys::signal::Signal::SIGKILL,
    )
    .unwrap();
    assert_eq!(auvctl.wait_timeout(Duration::from_secs(30)).code(), Some(0), "{}", auvctl.stderr());
    let s = summary(&run);
    assert_eq!(s["missed_ticks"], 0, "{s}");
    let swaps = s["swaps"].as_array().unwrap();
    assert_eq!(swaps.len(), 1, "{swaps:?}");
    assert_eq!((swaps[0]["from"].as_u64(), swaps[0]["to"].as_u64()), (Some(1), Some(2)));
    assert_eq!(swaps[0]["reason"], "failover");
    let tick = swaps[0]["tick"].as_u64().unwrap() as usize;
    let recorded = rows(&run);
    assert_eq!(recorded.len(), 600, "the loop finishes");
    assert!(recorded[..tick].iter().all(|r| r.controller == 1) && recorded[tick..].iter().all(|r| r.controller == 2));
    assert!(recorded.iter().all(|r| r.status != SolveStatus::Held));

    // The report finds the failover and times it from the supervisor's notice of the exit
    // (no injected kill time here) to the standby's first applied command.
    ok(&["report", run.to_str().unwrap()]);
    let report: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(run.join("report/report.json")).unwrap()).unwrap();
    let failover = &report["failover_latency"][0];
    assert_eq!(
        (failover["from"].as_u64(), failover["to"].as_u64(), failover["cause"].as_str()),
        (Some(1), Some(2), Some("exit"))
    );
    assert_eq!(failover["first_standby_tick"].as_u64(), Some(tick as u64));
    assert!(failover["latency_us"].as_f64().unwrap() > 0.0);
    let applied: Vec<u64> =
        report["controllers"].as_array().unwrap().iter().map(|c| c["applied_ticks"].as_u64().unwrap()).collect();
    assert_eq!(applied, vec![tick as u64, 600 - tick as u64]);
}

#[test]
fn the_report_recomputes_switches_and_latency_from_the_run_files() {
    let tmp = Leftovers::guard();
    let run = tmp.path().join("run");
    ok(&[
        "run",
        "--scheme",
        "lmpc",
        "--standby",
        "rnn:2",
        "--standby",
        "nmpc:3",
        "--swap-at",
        "30:2",
        "--swap-at",
        "60:3",
        "--out",
        run.to_str().unwrap(),
    ]);
    let printed = ok(&["report", run.to_str().unwrap()]);
    assert!(printed.contains("100 ticks, 0 missed, 2 switches"), "{printed}");
    let report: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(run.join("report/report.json")).unwrap()).unwrap();
    let recorded = rows(&run);
    for (switch, (tick, from, to)) in report["switches"].as_array().unwrap().iter().zip([(30, 1, 2), (60, 2, 3)]) {
        assert_eq!(
            (switch["tick"].as_u64(), switch["from"].as_u64(), switch["to"].as_u64()),
            (Some(tick), Some(from), Some(to))
        );
        let delta: Vec<f64> = switch["delta"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        let expected = recorded[tick as usize].command - recorded[tick as usize - 1].command;
        assert_eq!(delta, expected.as_slice(), "Δu at tick {tick} is τ(k) − τ(k−1)");
    }
    // Planned swaps carry no request, so no swap latency; no failover either.
    assert_eq!(report["swap_latency"].as_array().unwrap().len(), 0);
    assert_eq!(report["failover_latency"].as_array().unwrap().len(), 0);
    // Every controller computed in shadow too, not only on the ticks it was applied (a
    // lockstep standby that falls behind skips to the freshest estimate, so not every tick).
    for c in report["controllers"].as_array().unwrap() {
        assert!(c["compute_us"]["count"].as_u64().unwrap() > c["applied_ticks"].as_u64().unwrap(), "{c}");
    }
    let md = fs::read_to_string(run.join("report/report.md")).unwrap();
    assert!(md.contains("| 30 | 1 lmpc → 2 rnn | manual |"), "{md}");
    for figure in ["trajectory.svg", "latency.svg"] {
        figures::check_figure(&run.join("report").join(figure));
    }
    // A directory that is not a run is refused with the file it lacks.
    let out = run_auvctl(&["report", tmp.path().to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("config.toml"), "{}", String::from_utf8_lossy(&out.stderr));
}

/// `scripts/run_all.sh swap`, the 20 s scenario, end to end.
#[test]
fn the_swap_scenario_runs_with_no_missed_tick_and_reports_its_latencies() {
    let tmp = Leftovers::guard();
    let run = tmp.path().join("swap");
    let out = std::process::Command::new(concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/run_all.sh"))
        .args(["swap", "--out", run.to_str().unwrap()])
        .env("AUVCTL", processes::bin("auvctl"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(run.join("report/report.json")).unwrap()).unwrap();
    assert_eq!(report["missed_ticks"], 0);
    let switches: Vec<(u64, u64, String)> = report["switches"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| (s["from"].as_u64().unwrap(), s["to"].as_u64().unwrap(), s["reason"].as_str().unwrap().to_owned()))
        .collect();
    assert_eq!(switches, vec![(1, 2, "manual".to_owned()), (2, 3, "failover".to_owned())]);
    let swap = &report["swap_latency"][0];
    assert!(swap["ticks"].as_u64().unwrap() <= 2, "{swap}");
    let failover = &report["failover_latency"][0];
    assert_eq!(failover["cause"], "sigkill");
    assert!(failover["ticks"].as_u64().unwrap() <= 2, "{failover}");
    let recorded = rows(&run);
    assert_eq!(recorded.len(), 100);
    assert!(recorded.iter().all(|r| r.controller != 0));
    // Realtime, three controllers coming and going, one SIGKILLed: each still replays bit
    // for bit from the recording.
    for (id, scheme) in [(1, "nmpc"), (2, "rnn"), (3, "lmpc")] {
        let out = ok(&["replay", run.to_str().unwrap(), "--id", &id.to_string()]);
        assert!(out.starts_with(&format!("controller {id} ({scheme}): bit-identical")), "{out}");
    }
}

/// A realtime loop with generous timing (the deadline is 4/5 of the period, 160 ms at the
/// chapter's tick, against ~0.3 ms of work), so that the machine's own stalls (40+ ms a few
/// times a minute on this VM) do not make the checks about behaviour flaky.
fn start_realtime(dir: &Path, period_ms: u64, ticks: u64) -> processes::Child {
    let child = spawn_auvctl(&[
        "run",
        "--scheme",
        "lmpc",
        "--clock",
        "realtime",
        "--period-ms",
        &period_ms.to_string(),
        "--deadline-ms",
        &(period_ms * 4 / 5).to_string(),
        "--out",
        dir.to_str().unwrap(),
        "--set",
        &format!("scenario.ticks={ticks}"),
    ]);
    wait_for_lines(&dir.join("trajectory.csv"), 3, Duration::from_secs(20));
    child
}

#[test]
fn refused_swaps_and_stops_change_nothing() {
    let tmp = Leftovers::guard();
    let run = tmp.path().join("run");
    let dir = run.to_str().unwrap();
    // A 3 s period: a newly started controller gets its first estimate only at the next tick,
    // which leaves a window to check that a swap to it is refused.
    let mut auvctl = start_realtime(&run, 3000, 6);
    let before = ok(&["controllers", "--run", dir]);
    assert!(before.contains("lmpc") && before.contains("active"), "{before}");
    assert!(refused(&["swap", "--run", dir, "--to", "9"]).contains("no controller 9"));
    assert!(refused(&["swap", "--run", dir, "--to", "1"]).contains("already the active one"));
    assert!(refused(&["stop-controller", "--run", dir, "1"]).contains("--force"));
    assert!(refused(&["stop-controller", "--run", dir, "1", "--force"]).contains("no standby"));
    // A standby that has not answered yet cannot be swapped to; one that has exited neither.
    ok(&["start-controller", "--run", dir, "--scheme", "rnn", "--id", "2"]);
    assert!(refused(&["swap", "--run", dir, "--to", "2"]).contains("has not produced a valid command yet"));
    let deadline = Instant::now() + Duration::from_secs(10);
    while !ok(&["controllers", "--run", dir]).contains("standby") {
        assert!(Instant::now() < deadline, "the new controller never became a standby");
        std::thread::sleep(Duration::from_millis(50));
    }
    ok(&["stop-controller", "--run", dir, "2"]);
    let deadline = Instant::now() + Duration::from_secs(10);
    while !ok(&["controllers", "--run", dir]).contains("exited") {
        assert!(Instant::now() < deadline);
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(refused(&["swap", "--run", dir, "--to", "2"]).contains("has exited"));
    assert!(refused(&["start-controller", "--run", dir, "--scheme", "nmpc", "--id", "1"]).contains("already running"));
    assert!(ok(&["controllers", "--run", dir]).contains("active controller 1"));
    auvctl.signal(nix::sys::signal::Signal::SIGINT);
    auvctl.wait_timeout(Duration::from_secs(20));
    let report: serde_json::Value = serde_json::from_str(&fs::read_to_string(run.join("plant.json")).unwrap()).unwrap();
    assert_eq!(report["swaps"].as_array().unwrap().len(), 0, "every refusal left controller 1 active");
    let recorded = rows(&run);
    assert!(
        recorded.iter().all(|r| r.controller == 1),
        "{:?}",
        recorded.iter().map(|r| (r.controller, r.status)).collect::<Vec<_>>()
    );
}

#[test]
fn manual_swap_and_forced_stop_on_a_running_loop() {
    let tmp = Leftovers::guard();
    let run = tmp.path().join("run");
    let dir = run.to_str().unwrap();
    let mut auvctl = start_realtime(&run, 200, 40);
    ok(&["start-controller", "--run", dir, "--scheme", "rnn", "--id", "2", "--wait"]);
    let swapped = ok(&["swap", "--run", dir, "--to", "2"]);
    let tick: u64 = swapped.split("from tick ").nth(1).unwrap().trim().parse().unwrap();
    ok(&["start-controller", "--run", dir, "--scheme", "lmpc", "--id", "3", "--wait"]);
    assert_eq!(ok(&["controllers", "--run", dir]).lines().filter(|l| l.contains("standby")).count(), 2);
    let forced = ok(&["stop-controller", "--run", dir, "2", "--force"]);
    assert!(forced.contains("failing over from 2 to 1"), "{forced}");
    auvctl.wait_timeout(Duration::from_secs(30));
    let s = summary(&run);
    let swaps = s["swaps"].as_array().unwrap();
    assert_eq!(swaps.len(), 2, "{swaps:?}");
    assert_eq!(swaps[0]["tick"], tick);
    assert_eq!((swaps[0]["to"].as_u64(), swaps[0]["reason"].as_str()), (Some(2), Some("manual")));
    assert_eq!((swaps[1]["from"].as_u64(), swaps[1]["to"].as_u64()), (Some(2), Some(1)));
    assert_eq!(s["missed_ticks"], 0);
    let recorded = rows(&run);
    assert_eq!(recorded[tick as usize].controller, 2);
    assert_eq!(recorded.last().unwrap().controller, 1);
    assert_eq!(recorded.len(), 40);
}

#[test]
fn controllers_join_and_leave_twenty_times_without_leaks() {
    let tmp = Leftovers::guard();
    let run = tmp.path().join("run");
    let dir = run.to_str().unwrap();
    let mut auvctl = start_realtime(&run, 200, 100_000);
    for cycle in 0..20 {
        let id = (2 + cycle % 5).to_string();
        let started = ok(&["start-controller", "--run", dir, "--scheme", "lmpc", "--id", &id, "--wait"]);
        assert!(started.contains(&format!("controller {id} answers")), "cycle {cycle}: {started}");
        ok(&["stop-controller", "--run", dir, &id]);
        let deadline = Instant::now() + Duration::from_secs(10);
        while ok(&["controllers", "--run", dir])
            .lines()
            .any(|l| l.trim_start().starts_with(&format!("{id} ")) && !l.contains("exited"))
        {
            assert!(Instant::now() < deadline, "cycle {cycle}: controller {id} did not exit");
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    // Only the loop's own processes remain (no zombies: they are reaped), and the domain has
    // no dead nodes: every stopped controller released its ports.
    let alive: Vec<String> = processes::pids_mentioning(&run).into_iter().map(|(_, c)| c).collect();
    assert_eq!(alive.iter().filter(|c| c.contains("auv-controller")).count(), 1, "{alive:#?}");
    let domain = auvmpc::pipeline::client::domain_of_run(&run).unwrap();
    let config = domain.iceoryx_config().unwrap();
    let mut states = Vec::new();
    iceoryx2::node::Node::<iceoryx2::prelude::ipc::Service>::list(&config, |state| {
        states.push(format!("{state:?}"));
        iceoryx2::prelude::CallbackProgression::Continue
    })
    .unwrap();
    assert!(states.iter().all(|s| s.starts_with("Alive")), "{states:#?}");
    assert!(states.len() <= 6, "plant, estimator, one controller, auvctl and clients at most: {states:#?}");
    let mut statuses = 0;
    let probe = auvmpc::ipc::Services::open(&domain, "test-probe").unwrap();
    let inbox = probe.status().unwrap().inbox().unwrap();
    std::thread::sleep(Duration::from_millis(1200));
    inbox.drain(|_, s: NodeStatus| statuses += usize::from(s.role == NodeStatus::CONTROLLER && s.id == 1)).unwrap();
    assert!(statuses >= 1, "controller 1 still reports");
    drop((inbox, probe));
    auvctl.signal(nix::sys::signal::Signal::SIGINT);
    assert_eq!(auvctl.wait_timeout(Duration::from_secs(20)).code(), Some(130), "{}", auvctl.stderr());
    // Interrupted runs keep every completed tick but write no summary.
    let recorded = rows(&run);
    // The loop kept ticking through the cycles (each takes a tick or two of 200 ms).
    assert!(recorded.len() >= 20, "{} ticks", recorded.len());
    assert!(
        recorded.iter().all(|r| r.controller == 1 && r.status != SolveStatus::Held),
        "no tick missed while controllers came and went"
    );
}

#[test]
fn contradictory_controller_options_are_refused_before_anything_starts() {
    let tmp = Leftovers::guard();
    let run = tmp.path().join("run");
    let dir = run.to_str().unwrap();
    for (args, expected) in [
        (vec!["--standby", "rnn:1"], "id 1 is taken"),
        (vec!["--standby", "rnn:2", "--swap-at", "50:3"], "no controller 3"),
        (vec!["--standby", "rnn:2", "--swap-at", "100:2"], "the tick must be in 1..100"),
        (vec!["--standby", "rnn:2", "--swap-at", "60:2", "--swap-at", "40:1"], "increasing tick order"),
        (vec!["--swap-at", "x:2"], "TICK must be a tick number"),
        (vec!["--standby", "pid:2"], "unknown scheme `pid`"),
    ] {
        let out = run_auvctl(&[&["run", "--scheme", "lmpc", "--out", dir][..], &args].concat());
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains(expected), "{args:?}: {stderr}");
        assert!(!run.join("trajectory.csv").exists(), "{args:?}: nothing ran");
    }
}
