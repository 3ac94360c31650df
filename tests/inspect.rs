//! Seeing inside a run with the real processes: `auvctl replay` against the recording, and
//! `auvctl export` against the CSVs the plant wrote. The independent reference is always
//! `trajectory.csv` (text), not the postcard `run.log` the commands read.
#![allow(clippy::disallowed_methods)] // tests and benches time things with the clock itself

#[path = "support/processes.rs"]
mod processes;

use auvmpc::config::Config;
use auvmpc::control::{Controller, Scheme};
use auvmpc::record::{TrajectoryRow, controller_inputs, read_trajectory};
use processes::{Leftovers, run_auvctl};
use std::fs;
use std::path::Path;

fn rows(dir: &Path) -> Vec<TrajectoryRow> {
    read_trajectory(std::io::BufReader::new(fs::File::open(dir.join("trajectory.csv")).unwrap())).unwrap()
}

fn run_config(dir: &Path, overrides: &[String]) -> Config {
    auvmpc::config::load(Some(&dir.join("config.toml")), overrides).unwrap().config
}

/// `auvctl ARGS`: (exit code, stdout, stderr).
fn auvctl(args: &[&str]) -> (Option<i32>, String, String) {
    let out = run_auvctl(args);
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn lockstep_run(dir: &Path, scheme: &str, ticks: u32, extra: &[&str]) {
    let ticks = format!("scenario.ticks={ticks}");
    let mut args = vec!["run", "--scheme", scheme, "--seed", "5", "--set", &ticks, "--out", dir.to_str().unwrap()];
    args.extend_from_slice(extra);
    let (code, _, err) = auvctl(&args);
    assert_eq!(code, Some(0), "{err}");
}

#[test]
fn replay_of_every_schemes_run_is_bit_identical() {
    let tmp = Leftovers::guard();
    for scheme in ["lmpc", "nmpc", "rnn", "qp"] {
        let run = tmp.path().join(scheme);
        lockstep_run(&run, scheme, 40, &[]);
        let (code, out, err) = auvctl(&["replay", run.to_str().unwrap()]);
        assert_eq!(code, Some(0), "{scheme}: {out}{err}");
        assert!(out.contains(&format!("controller 1 ({scheme}): bit-identical — 40 recorded commands")), "{out}");
    }
}

#[test]
fn a_prepared_nmpc_runs_its_preparation_after_each_command_and_replays_bit_for_bit() {
    // `sqp_rti_split` and `sqp_advanced_step` prepare each next tick after the command is out
    // (`Controller::prepare`): the controller process does it and records its time in its own
    // histogram, and `auvctl replay` does it too, so the recording is reproduced exactly.
    let tmp = Leftovers::guard();
    for method in ["sqp_rti_split", "sqp_advanced_step"] {
        let run = tmp.path().join(method);
        let set = format!("nmpc.method=\"{method}\"");
        lockstep_run(&run, "nmpc", 40, &["--set", &set]);
        let (code, out, err) = auvctl(&["replay", run.to_str().unwrap()]);
        assert_eq!(code, Some(0), "{method}: {out}{err}");
        assert!(out.contains("controller 1 (nmpc): bit-identical — 40 recorded commands"), "{method}: {out}");
        let summary: serde_json::Value =
            serde_json::from_str(&fs::read_to_string(run.join("summary.json")).unwrap()).unwrap();
        let controller = &summary["pipeline"]["controllers"][0];
        // One preparation after each of the 40 commands but none after a fallback; the last
        // one prepares a tick that never comes.
        let prepared = controller["prepare_us"]["count"].as_u64().unwrap();
        let fallbacks = summary["metrics"]["fallbacks"]["brake"].as_u64().unwrap()
            + summary["metrics"]["fallbacks"]["qp"].as_u64().unwrap()
            + summary["metrics"]["fallbacks"]["shifted_plan"].as_u64().unwrap();
        assert_eq!(prepared + fallbacks, 40, "{method}: {controller}");
        assert!(run.join("latency/controller-1.prepare.hlog").is_file(), "{method}");
    }
    // Without a preparation there is no such histogram.
    let run = tmp.path().join("lm");
    lockstep_run(&run, "nmpc", 5, &[]);
    assert!(!run.join("latency/controller-1.prepare.hlog").exists());
}

#[test]
fn replay_refuses_a_run_whose_controllers_used_a_disturbance_estimate() {
    // run.log does not record d̂, so a replay of an `estimator.disturbance = "input"` run
    // could only disagree: it says why, exit 2.
    let tmp = Leftovers::guard();
    let run = tmp.path().join("input");
    lockstep_run(&run, "nmpc", 10, &["--set", "estimator.disturbance=\"input\""]);
    let (code, out, err) = auvctl(&["replay", run.to_str().unwrap()]);
    assert_eq!(code, Some(2), "{out}{err}");
    assert!(err.contains("estimator.disturbance") && err.contains("does not record"), "{err}");
}

#[test]
fn replay_checks_every_controller_of_a_swap_run() {
    let tmp = Leftovers::guard();
    let run = tmp.path().join("swap");
    lockstep_run(
        &run,
        "nmpc",
        60,
        &["--standby", "rnn:2", "--standby", "lmpc:3", "--swap-at", "20:2", "--swap-at", "40:3"],
    );
    let applied: Vec<u32> = rows(&run).iter().map(|r| r.controller).collect();
    assert_eq!((applied[19], applied[20], applied[40]), (1, 2, 3));
    for (id, scheme) in [(1, "nmpc"), (2, "rnn"), (3, "lmpc")] {
        let (code, out, err) = auvctl(&["replay", run.to_str().unwrap(), "--id", &id.to_string()]);
        assert_eq!(code, Some(0), "{out}{err}");
        assert!(out.contains(&format!("controller {id} ({scheme}): bit-identical")), "{out}");
        // Every command of the controller that run.log recorded is compared: its 20 applied
        // ones and the shadow commands it sent as a standby. (How many shadow commands are
        // recorded depends on the scheduling: run.log keeps those that came before the active
        // controller's, so the count comes from run.log, not from a guess.)
        let log = auvmpc::record::run_log::read_run_log_file(&run.join("run.log")).unwrap();
        let recorded = log.ticks.iter().flat_map(|t| &t.commands).filter(|c| c.controller == id).count();
        let compared: usize = out.split("— ").nth(1).unwrap().split(' ').next().unwrap().parse().unwrap();
        assert_eq!(compared, recorded, "controller {id}: {out}");
        assert!(compared >= 20, "controller {id} compared only {compared}: {out}");
    }
    let (code, _, err) = auvctl(&["replay", run.to_str().unwrap(), "--id", "7"]);
    assert_eq!(code, Some(2));
    assert!(err.contains("controller 7 never ran") && err.contains("1 nmpc, 2 rnn, 3 lmpc"), "{err}");
}

/// The first tick at which `scheme`, configured by `config`, commands something other than
/// what `recorded` applied (all ticks applied by the one controller).
fn first_differing_tick(config: &Config, scheme: Scheme, recorded: &[TrajectoryRow]) -> Option<u64> {
    let mut controller = config.controller(scheme);
    controller_inputs(recorded, &config.reference()).iter().zip(recorded).find_map(|(input, row)| {
        let out = controller.step(input);
        let same = (0..3).all(|i| out.command[i].to_bits() == row.command[i].to_bits());
        (!same || out.iterations != row.iterations).then_some(row.tick)
    })
}

#[test]
fn a_changed_config_makes_replay_report_the_first_differing_tick() {
    let tmp = Leftovers::guard();
    let run = tmp.path().join("rnn");
    // With the held-input prediction (the chapter's, pinned here: pre-stabilized, the default,
    // the network needs about one step a tick and no cap would bite) the warm-started network
    // needs one iteration at tick 0 but ~20 at tick 1 (the set-point step lands then), so an
    // iteration cap below that changes a later tick.
    lockstep_run(&run, "rnn", 40, &["--set", "mpc.prestabilize=none"]);
    let change = "rnn.max_iterations=15".to_owned();
    let expected = first_differing_tick(&run_config(&run, std::slice::from_ref(&change)), Scheme::Rnn, &rows(&run))
        .expect("the cap changes some tick");
    assert!(expected > 0, "the change should leave tick 0 alone");
    assert_eq!(first_differing_tick(&run_config(&run, &[]), Scheme::Rnn, &rows(&run)), None);

    let (code, out, err) = auvctl(&["replay", run.to_str().unwrap(), "--set", &change]);
    assert_eq!(code, Some(3), "{out}{err}");
    assert!(out.contains(&format!("first difference at tick {expected}, ")), "expected tick {expected}: {out}");
    assert!(out.contains(&format!("({expected} commands equal before it)")), "{out}");

    let (code, _, err) = auvctl(&["replay", run.to_str().unwrap(), "--set", "rnn.no_such_key=1"]);
    assert_eq!(code, Some(2));
    assert!(err.contains("rnn.no_such_key"), "{err}");
}

#[test]
fn a_counterfactual_is_that_scheme_on_the_recorded_inputs() {
    let tmp = Leftovers::guard();
    let run = tmp.path().join("nmpc");
    lockstep_run(&run, "nmpc", 30, &[]);
    let csv = tmp.path().join("what-if.csv");
    let (code, out, err) =
        auvctl(&["replay", run.to_str().unwrap(), "--scheme", "lmpc", "--out", csv.to_str().unwrap()]);
    assert_eq!(code, Some(0), "{out}{err}");
    assert!(out.contains("lmpc on the recorded inputs, 30 ticks"), "{out}");

    let recorded = rows(&run);
    let config = run_config(&run, &[]);
    let mut lmpc = config.controller(Scheme::Lmpc);
    let text = fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some(auvmpc::replay::COUNTERFACTUAL_HEADER));
    let inputs = controller_inputs(&recorded, &config.reference());
    let mut count = 0;
    for ((line, input), row) in lines.zip(&inputs).zip(&recorded) {
        let fields: Vec<f64> = line.split(',').take(8).map(|f| f.parse().unwrap()).collect();
        let expected = lmpc.step(input).command;
        for i in 0..3 {
            assert_eq!(fields[2 + i].to_bits(), expected[i].to_bits(), "tick {} τ{i}", row.tick);
            assert_eq!(fields[5 + i].to_bits(), row.command[i].to_bits(), "tick {} applied τ{i}", row.tick);
        }
        count += 1;
    }
    assert_eq!(count, recorded.len());
}

#[test]
fn export_gives_everything_in_the_run_log_as_csv_and_json() {
    let tmp = Leftovers::guard();
    let run = tmp.path().join("run");
    // The standby becomes active at tick 20, so that it surely sends commands: a standby in
    // lockstep answers as the scheduler lets it (the plant waits for the active alone), and on
    // a loaded machine it may miss every tick of a short run.
    lockstep_run(&run, "rnn", 30, &["--standby", "lmpc:2", "--swap-at", "20:2"]);
    let (code, out, err) = auvctl(&["export", run.to_str().unwrap(), "--format", "csv"]);
    assert_eq!(code, Some(0), "{out}{err}");
    assert!(out.starts_with("exported 30 ticks"), "{out}");

    // ticks.csv carries trajectory.csv byte for byte in its first 29 columns.
    let trajectory = fs::read_to_string(run.join("trajectory.csv")).unwrap();
    let ticks = fs::read_to_string(run.join("export/ticks.csv")).unwrap();
    assert_eq!(ticks.lines().count(), trajectory.lines().count());
    for (exported, written) in ticks.lines().zip(trajectory.lines()) {
        let columns = written.split(',').count();
        assert_eq!(columns, auvmpc::record::TRAJECTORY_COLUMNS);
        assert_eq!(exported.split(',').take(columns).collect::<Vec<_>>().join(","), written);
    }
    // commands.csv has every command the run log holds, the active's and the standby's.
    let commands = fs::read_to_string(run.join("export/commands.csv")).unwrap();
    let per_id = |id: &str| commands.lines().skip(1).filter(|l| l.split(',').nth(1) == Some(id)).count();
    let log = auvmpc::record::run_log::read_run_log_file(&run.join("run.log")).unwrap();
    let logged = |id: u32| log.ticks.iter().flat_map(|t| &t.commands).filter(|c| c.controller == id).count();
    assert_eq!((per_id("1"), per_id("2")), (logged(1), logged(2)), "{commands}");
    // Lockstep: the active of each tick answered it (1 until tick 19, 2 from tick 20).
    assert!(logged(1) >= 20 && logged(2) >= 10, "{commands}");

    let (code, _, err) =
        auvctl(&["export", run.to_str().unwrap(), "--format", "json", "--out", tmp.path().join("j").to_str().unwrap()]);
    assert_eq!(code, Some(0), "{err}");
    let doc: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(tmp.path().join("j/run.json")).unwrap()).unwrap();
    let recorded = rows(&run);
    let json_ticks = doc["ticks"].as_array().unwrap();
    assert_eq!(json_ticks.len(), recorded.len());
    for (t, row) in json_ticks.iter().zip(&recorded) {
        let command: Vec<f64> = t["command"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        assert_eq!(command, row.command.as_slice(), "tick {}", row.tick);
    }
    assert_eq!(doc["header"]["seed"], 5);

    // A run log cut mid-record (as a crash leaves it) still exports what it holds.
    let log = fs::read(run.join("run.log")).unwrap();
    let cut = tmp.path().join("cut");
    fs::create_dir(&cut).unwrap();
    fs::write(cut.join("run.log"), &log[..log.len() - 7]).unwrap();
    let (code, out, err) = auvctl(&["export", cut.to_str().unwrap(), "--format", "csv"]);
    assert_eq!(code, Some(0), "{err}");
    assert!(out.starts_with("exported 29 ticks") && out.contains("partial record"), "{out}");

    let (code, _, err) = auvctl(&["export", tmp.path().to_str().unwrap(), "--format", "csv"]);
    assert_eq!(code, Some(2));
    assert!(err.contains("run.log"), "{err}");
}

/// `--wait-for-readers 1` holds tick 0 until an outside reader is on both topics; then the
/// reader gets every tick, with the values the plant wrote to `trajectory.csv`.
#[test]
fn a_run_waits_for_its_readers_and_they_see_every_tick() {
    use auvmpc::ipc::{Estimate, PlantState, Services};
    use std::time::{Duration, Instant};
    let tmp = Leftovers::guard();
    let run = tmp.path().join("run");
    let mut auvctl = processes::spawn_auvctl(&[
        "run",
        "--scheme",
        "lmpc",
        "--seed",
        "6",
        "--set",
        "scenario.ticks=40",
        "--wait-for-readers",
        "1",
        "--out",
        run.to_str().unwrap(),
    ]);
    let domain = processes::wait_for_domain(&run, &auvctl, Duration::from_secs(20));
    let limit = Instant::now() + Duration::from_secs(20);
    // Every process ready, and still no tick 300 ms later (a 40-tick lockstep run takes
    // ~20 ms here once it starts).
    use auvmpc::ipc::NodeStatus;
    processes::wait_until_ready(
        &domain,
        &[NodeStatus::PLANT, NodeStatus::ESTIMATOR, NodeStatus::CONTROLLER],
        Duration::from_secs(20),
    );
    std::thread::sleep(Duration::from_millis(300));
    let written = fs::read_to_string(run.join("trajectory.csv")).unwrap_or_default();
    assert!(written.lines().count() <= 1, "ticked without its reader: {written}");

    let reader = Services::open(&domain, "test-reader").unwrap();
    let (states_in, estimates_in) =
        (reader.plant_state().unwrap().inbox().unwrap(), reader.estimate().unwrap().inbox().unwrap());
    let (mut states, mut estimates) = (Vec::new(), Vec::new());
    // Until the plant's "finished" sample; the estimate of the last tick precedes it.
    while !states.iter().any(|s: &PlantState| s.flags & PlantState::FINISHED != 0) {
        assert!(Instant::now() < limit + Duration::from_secs(20), "the run did not finish: {}", auvctl.stderr());
        states_in.drain(|_, s: PlantState| states.push(s)).unwrap();
        estimates_in.drain(|_, e: Estimate| estimates.push(e)).unwrap();
        std::thread::sleep(Duration::from_millis(5));
    }
    estimates_in.drain(|_, e: Estimate| estimates.push(e)).unwrap();
    drop((states_in, estimates_in, reader));
    assert_eq!(auvctl.wait_timeout(Duration::from_secs(10)).code(), Some(0), "{}", auvctl.stderr());
    // The reader detached, so the run removed its iceoryx2 files (it waits for readers).
    assert!(!domain.root_path().exists(), "{} left behind", domain.root_path().display());

    let recorded = rows(&run);
    states.retain(|s| s.flags & PlantState::FINISHED == 0);
    assert_eq!(states.iter().map(|s| s.tick).collect::<Vec<_>>(), (0..40).collect::<Vec<_>>());
    assert_eq!(estimates.iter().map(|e| e.tick).collect::<Vec<_>>(), (0..40).collect::<Vec<_>>());
    for ((s, e), row) in states.iter().zip(&estimates).zip(&recorded) {
        assert_eq!(s.state, <[f64; 6]>::from(row.state), "tick {}", row.tick);
        assert_eq!(e.estimate, <[f64; 6]>::from(row.estimate), "tick {}", row.tick);
    }
}

/// Monitors attach to a realtime run, one is SIGKILLed mid-run, another watches to the end:
/// no tick is missed, and the trajectory is byte for byte the in-process loop's (with every
/// command in time, a realtime run computes exactly what a lockstep one does). At the
/// chapter's 200 ms tick with a 150 ms deadline, like the other realtime tests: this shared VM
/// stalls for 40+ ms now and then, which is not what this test is about.
#[test]
fn monitors_attach_and_die_without_touching_a_realtime_loop() {
    use nix::sys::signal::Signal;
    use std::time::Duration;
    let tmp = Leftovers::guard();
    let run = tmp.path().join("run");
    let dir = run.to_str().unwrap();
    let mut looping = processes::spawn_auvctl(&[
        "run",
        "--scheme",
        "rnn",
        "--seed",
        "8",
        "--clock",
        "realtime",
        "--deadline-ms",
        "150",
        "--set",
        "scenario.ticks=30",
        "--out",
        dir,
    ]);
    let monitor = || processes::spawn_auvctl(&["monitor", "--run", dir, "--plain", "--interval", "0.1"]);
    processes::wait_for_lines(&run.join("trajectory.csv"), 5, Duration::from_secs(20));
    let killed = monitor();
    processes::wait_for_lines(&run.join("trajectory.csv"), 15, Duration::from_secs(20));
    killed.signal(Signal::SIGKILL);
    let watcher = std::process::Command::new(processes::bin("auvctl"))
        .args(["monitor", "--run", dir, "--interval", "0.1"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    assert_eq!(looping.wait_timeout(Duration::from_secs(30)).code(), Some(0), "{}", looping.stderr());
    // Not a terminal: text snapshots, the last one at the finish.
    let out = watcher.wait_with_output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}{}", String::from_utf8_lossy(&out.stderr));
    assert!(text.trim_end().ends_with("the loop finished"), "{text}");
    let last = text.rsplit(" auvmpc monitor │").next().unwrap();
    assert!(last.contains("│ tick 29 │ t 5.8 s │ finished") && last.contains("missed ticks 0"), "{last}");
    // Active while it ran; at the finish the controller has reported its exit.
    assert!(text.contains("│1    rnn     active") && last.contains("│1    rnn     exited"), "{last}");

    let summary: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(run.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["missed_ticks"], 0, "{summary}");
    let sim = tmp.path().join("sim");
    let (code, _, err) = auvctl(&[
        "sim",
        "--scheme",
        "rnn",
        "--seed",
        "8",
        "--set",
        "scenario.ticks=30",
        "--out",
        sim.to_str().unwrap(),
    ]);
    assert_eq!(code, Some(0), "{err}");
    assert!(
        fs::read(run.join("trajectory.csv")).unwrap() == fs::read(sim.join("trajectory.csv")).unwrap(),
        "the monitored realtime run differs from the in-process loop"
    );
}

/// While a realtime loop runs, every process's status carries its p99 (the plant's loop
/// latency, the estimator's step, each controller's compute), and `auvctl controllers` shows
/// each controller's: the once-a-second status is the heartbeat too, and must not go out
/// without the numbers.
#[test]
fn a_running_loop_reports_every_processs_p99() {
    use auvmpc::ipc::{LAYOUT_VERSION, NodeStatus, Services};
    use std::collections::BTreeSet;
    use std::time::Duration;
    let tmp = Leftovers::guard();
    let run = tmp.path().join("run");
    let dir = run.to_str().unwrap();
    let ticks = "scenario.ticks=300";
    let args = ["run", "--scheme", "lmpc", "--standby", "nmpc:2", "--clock", "realtime", "--period-ms", "50"];
    let mut looping = processes::spawn_auvctl(&[&args[..], &["--set", ticks, "--out", dir]].concat());
    let domain = processes::wait_for_domain(&run, &looping, Duration::from_secs(20));
    let probe = Services::open(&domain, "test-p99").unwrap();
    let statuses = probe.status().unwrap().inbox().unwrap();
    // (role, id) of every process whose running status carried a p99.
    let want: BTreeSet<(u32, u32)> =
        [(NodeStatus::PLANT, 0), (NodeStatus::ESTIMATOR, 0), (NodeStatus::CONTROLLER, 1), (NodeStatus::CONTROLLER, 2)]
            .into();
    let mut seen = BTreeSet::new();
    let mut listed = String::new();
    let shown = |table: &str| {
        let rows: Vec<&str> = table.lines().filter(|l| l.contains(" local ")).collect();
        rows.len() == 2 && rows.iter().all(|r| r.ends_with(" µs") && !r.contains("exited"))
    };
    while seen != want || !shown(&listed) {
        assert!(
            looping.try_status().is_none(),
            "the loop ended before every process reported a p99 while running: {seen:?} of {want:?}; \
             last `auvctl controllers`:\n{listed}{}",
            looping.stderr()
        );
        statuses
            .drain(|_, s: NodeStatus| {
                let running = s.phase == NodeStatus::READY || s.phase == NodeStatus::RUNNING;
                if s.layout_version == LAYOUT_VERSION && running && s.p99_ns > 0 {
                    let id = if s.role == NodeStatus::CONTROLLER { s.id } else { 0 };
                    seen.insert((s.role, id));
                }
            })
            .unwrap();
        if !shown(&listed) {
            let (_, out, _) = auvctl(&["controllers", "--run", dir]);
            listed = out;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    drop((statuses, probe));
    looping.signal(nix::sys::signal::Signal::SIGINT);
    looping.wait_timeout(Duration::from_secs(30));
}
