//! The process pipeline, with the real binaries: it must add transport, not behaviour, and
//! fail safe. Each test uses its own temporary run directories and iceoryx2 domains, and
//! checks that none of its processes outlives it.
#![allow(clippy::disallowed_methods)] // tests and benches time things with the clock itself

#[path = "support/figures.rs"]
mod figures;
#[path = "support/processes.rs"]
mod processes;

use auvmpc::control::{Controller, Scheme};
use auvmpc::ipc::{Command, CommandHeader, Domain, Estimate, LAYOUT_VERSION, NodeStatus, Services};
use auvmpc::record::latency::{parse_percentile_distribution, read_interval_log, summarize};
use auvmpc::record::read_trajectory;
use auvmpc::record::run_log::read_run_log;
use processes::{Leftovers, bin, find_pid, run_auvctl, spawn_auvctl, wait_for_lines};
use std::fs;
use std::path::Path;
use std::process::Command as Process;
use std::time::{Duration, Instant};

fn read_rows(dir: &Path) -> Vec<auvmpc::record::TrajectoryRow> {
    read_trajectory(std::io::BufReader::new(fs::File::open(dir.join("trajectory.csv")).unwrap())).unwrap()
}

fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

#[test]
fn lockstep_runs_are_byte_identical_to_the_in_process_loop() {
    let tmp = Leftovers::guard();
    // The last case forces a fallback every tick (a one-step network, then the exact QP,
    // whose cap of 2 fails whenever more rows are active: the shifted plan or the brake), so
    // that the fallback levels travel through the wire code and the plant's record too.
    let forced = ["--set", "rnn.max_iterations=1", "--set", "qp.max_iterations=2", "--set", "mpc.yaw_rate_max=0.05"];
    // The disturbance model under a current, along a line: d̂ and the moving x_ref(k) travel
    // in the Estimate sample.
    let input = [
        "--set",
        "estimator.disturbance=\"input\"",
        "--set",
        "disturbance.drift_initial=[3.0,-2.0]",
        "--set",
        "scenario.reference=\"line\"",
    ];
    let cases: [(&str, &[&str]); 6] =
        [("lmpc", &[]), ("nmpc", &[]), ("rnn", &[]), ("qp", &[]), ("rnn", &forced), ("nmpc", &input)];
    for (i, (scheme, extra)) in cases.into_iter().enumerate() {
        let sim = tmp.path().join(format!("sim-{i}-{scheme}"));
        let run = tmp.path().join(format!("run-{i}-{scheme}"));
        let mut args = vec!["sim", "--scheme", scheme, "--seed", "11", "--out", sim.to_str().unwrap()];
        args.extend_from_slice(extra);
        let out = run_auvctl(&args);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        args[0] = "run";
        args[6] = run.to_str().unwrap();
        let out = run_auvctl(&args);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let trajectory = fs::read(sim.join("trajectory.csv")).unwrap();
        assert_eq!(
            trajectory,
            fs::read(run.join("trajectory.csv")).unwrap(),
            "{scheme} {extra:?}: the pipeline must reproduce auvctl sim byte for byte"
        );
        assert_eq!(summary(&run)["missed_ticks"], 0);
        if extra == forced {
            let text = String::from_utf8(trajectory).unwrap();
            // `status` is trajectory.csv's column 27 (the README's table; yaw_excess follows it).
            let statuses: Vec<&str> = text.lines().skip(1).filter_map(|l| l.split(',').nth(27)).collect();
            assert!(statuses.contains(&"max_iterations+qp"), "the forced run exercises fallback 1");
            let later = statuses.iter().any(|s| s.ends_with("+shifted_plan") || s.ends_with("+brake"));
            assert!(later, "the forced run exercises fallback 2 or 3");
        }
    }
}

/// Every `--wait` mode moves the same samples: a lockstep loop in each is byte-identical to
/// `auvctl sim`, and each process logs how often its input missed the spin window.
#[test]
fn every_wait_mode_runs_a_lockstep_loop_byte_identical_to_the_in_process_loop() {
    let tmp = Leftovers::guard();
    let sim = tmp.path().join("sim");
    let ticks = ["--set", "scenario.ticks=300"];
    let out =
        run_auvctl(&[&["sim", "--scheme", "nmpc", "--seed", "5", "--out", sim.to_str().unwrap()], &ticks[..]].concat());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let reference = fs::read(sim.join("trajectory.csv")).unwrap();
    for mode in ["block", "spin", "adaptive"] {
        let run = tmp.path().join(mode);
        let args = ["run", "--scheme", "nmpc", "--seed", "5", "--wait", mode, "--out", run.to_str().unwrap()];
        let out = run_auvctl(&[&args[..], &ticks[..]].concat());
        assert!(out.status.success(), "{mode}: {}", String::from_utf8_lossy(&out.stderr));
        assert_eq!(reference, fs::read(run.join("trajectory.csv")).unwrap(), "--wait {mode}");
        let plan = fs::read_to_string(run.join("plan.toml")).unwrap();
        assert!(plan.contains(&format!("waiting = \"{mode}\"")), "{mode}: the mode travels in the plan");
        for log in ["auv-plant", "auv-estimator", "auv-controller-1"] {
            let text = fs::read_to_string(run.join("logs").join(format!("{log}.log"))).unwrap();
            assert!(text.contains("spin_fallbacks="), "{mode} {log}: {text}");
        }
    }
}

#[test]
fn latency_files_decode_and_agree_with_the_summary() {
    let tmp = Leftovers::guard();
    let run = tmp.path().join("run");
    let out = run_auvctl(&["run", "--scheme", "rnn", "--out", run.to_str().unwrap(), "--set", "scenario.ticks=60"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let s = summary(&run);
    for (file, key) in [
        ("plant.loop", &s["pipeline"]["loop_latency_us"]),
        ("controller-1.compute", &s["pipeline"]["controllers"][0]["compute_us"]),
        ("controller-1.solve", &s["pipeline"]["controllers"][0]["solve_us"]),
        ("estimator", &s["pipeline"]["estimator_us"]),
    ] {
        let (histogram, intervals) =
            read_interval_log(&fs::read(run.join(format!("latency/{file}.hlog"))).unwrap()).unwrap();
        assert_eq!(histogram.len(), 60, "{file}: one value per tick");
        assert!(intervals >= 1);
        let table =
            parse_percentile_distribution(&fs::read_to_string(run.join(format!("latency/{file}.hgrm"))).unwrap())
                .unwrap();
        assert_eq!(table.total_count, 60, "{file}");
        let decoded = summarize(&histogram);
        assert_eq!(key["count"], 60);
        for p in ["p50", "p90", "p99", "max"] {
            let json = key[p].as_f64().unwrap();
            let from_hlog = serde_json::to_value(decoded).unwrap()[p].as_f64().unwrap();
            assert_eq!(json, from_hlog, "{file} {p}: summary.json must be the .hlog's reading");
        }
        // The .hgrm table's value at a quantile is the histogram's (µs, printed to 3 decimals).
        let p99_table = table.value_at_quantile(0.99).unwrap();
        assert!((p99_table - decoded.p99).abs() <= 1e-3 + 1e-3 * decoded.p99, "{file}: {p99_table} vs {}", decoded.p99);
        assert!((table.max - decoded.max).abs() <= 1e-3 + 1e-3 * decoded.max, "{file}");
    }
    let log = read_run_log(&fs::read(run.join("run.log")).unwrap()).unwrap();
    assert_eq!(log.ticks.len(), 60);
    assert_eq!(log.truncated_bytes, 0);
    assert_eq!(log.header.clock, "lockstep");
    let rows = read_rows(&run);
    for (row, tick) in rows.iter().zip(&log.ticks) {
        assert_eq!(
            tick.state,
            <[f64; 6]>::from(row.state),
            "run.log and trajectory.csv hold the same tick {}",
            row.tick
        );
        assert_eq!(tick.loop_latency_ns.is_some(), !tick.missed);
    }
}

#[test]
fn a_realtime_run_keeps_its_cadence_without_misses_and_applies_what_lockstep_applies() {
    // The chapter's tick and a generous deadline (150 ms against ~0.1 ms of work): this checks
    // that the realtime clock ticks on schedule and applies every command, not how fast the
    // machine is. (This VM stalls for 40+ ms a few times a minute; shorter deadlines miss.)
    // With every command in time the loop applies what lockstep applies, whichever way the
    // stages wait: `adaptive` sleeps until its input is due on the tick grid (`Cadence`) and
    // spins around it, and a wrong due instant would cost latency, never a sample.
    let tmp = Leftovers::guard();
    for (scheme, wait) in [("lmpc", "block"), ("rnn", "block"), ("lmpc", "adaptive")] {
        let run = tmp.path().join(format!("{scheme}-{wait}"));
        let lockstep = tmp.path().join(format!("{scheme}-{wait}-lockstep"));
        let args = ["run", "--scheme", scheme, "--set", "scenario.ticks=15", "--out"];
        let out = run_auvctl(&[&args[..], &[lockstep.to_str().unwrap()]].concat());
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let started = Instant::now();
        let out = run_auvctl(
            &[
                &args[..],
                &[run.to_str().unwrap(), "--clock", "realtime", "--period-ms", "200", "--deadline-ms", "150"],
                &["--wait", wait],
            ]
            .concat(),
        );
        let wall = started.elapsed();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let s = summary(&run);
        assert_eq!(s["pipeline"]["clock"], "realtime");
        assert_eq!(s["missed_ticks"], 0, "{scheme}, --wait {wait}: {s}");
        let ticking = s["pipeline"]["wall_time_s"].as_f64().unwrap();
        // 15 ticks on a 200 ms schedule: the last starts at 2.8 s.
        assert!((2.8..4.0).contains(&ticking), "{scheme}, --wait {wait}: 15 ticks took {ticking} s");
        assert!(wall >= Duration::from_millis(2800));
        assert_eq!(read_rows(&run).len(), 15);
        assert_eq!(
            fs::read(run.join("trajectory.csv")).unwrap(),
            fs::read(lockstep.join("trajectory.csv")).unwrap(),
            "{scheme}, --wait {wait}: the realtime loop applied other commands than lockstep"
        );
    }
}

#[test]
fn killing_the_only_controller_holds_tau_counts_misses_and_stops_clearly() {
    let tmp = Leftovers::guard();
    let run = tmp.path().join("run");
    let mut auvctl = spawn_auvctl(&[
        "run",
        "--scheme",
        "nmpc",
        "--out",
        run.to_str().unwrap(),
        "--timeout-ms",
        "200",
        "--max-misses",
        "3",
        "--set",
        "scenario.ticks=1000000",
    ]);
    wait_for_lines(&run.join("trajectory.csv"), 40, Duration::from_secs(20));
    let controller = find_pid(&run, "auv-controller").expect("the controller runs");
    nix::sys::signal::kill(nix::unistd::Pid::from_raw(controller), nix::sys::signal::Signal::SIGKILL).unwrap();
    let status = auvctl.wait_timeout(Duration::from_secs(20));
    assert_eq!(status.code(), Some(3), "auvctl reports the stopped loop: no command came");
    let stderr = auvctl.stderr();
    assert!(stderr.contains("no command from controller 1 for 3 consecutive ticks"), "{stderr}");
    assert!(stderr.contains("was killed by SIGKILL") && stderr.contains("no standby was ready"), "{stderr}");
    let rows = read_rows(&run);
    let held: Vec<_> = rows.iter().filter(|r| r.status == auvmpc::control::SolveStatus::Held).collect();
    assert_eq!(held.len(), 3, "three held ticks, then the stop");
    for pair in rows.windows(2).filter(|p| p[1].status == auvmpc::control::SolveStatus::Held) {
        assert_eq!(pair[1].command, pair[0].command, "τ is held");
        assert_eq!(pair[1].controller, 0);
    }
    let log = read_run_log(&fs::read(run.join("run.log")).unwrap()).unwrap();
    assert_eq!(log.ticks.len(), rows.len(), "the run log keeps every completed tick");
    assert_eq!(log.ticks.iter().filter(|t| t.missed).count(), 3);
    let report: serde_json::Value = serde_json::from_str(&fs::read_to_string(run.join("plant.json")).unwrap()).unwrap();
    assert_eq!(report["misses"], 3);
    // With no standby to fail over to, both the plant and the supervisor say so.
    let plant_log = fs::read_to_string(run.join("logs/auv-plant.log")).unwrap();
    assert!(plant_log.contains("no valid command in time and no standby; holding τ"), "{plant_log}");
    let events = fs::read_to_string(run.join("events.jsonl")).unwrap();
    assert!(events.contains("\"no_standby\""), "{events}");
}

/// Starts `program` alone on a plan (an NMPC loop with `seed`, in `domain`) written into `dir`.
fn spawn_alone(program: &str, domain: &Domain, dir: &Path, seed: u64, extra: &[&str]) -> processes::Child {
    processes::plan_in(dir, domain, Scheme::Nmpc, seed);
    processes::spawn_on_plan(program, dir, extra)
}

#[test]
fn sigterm_and_sigint_make_every_process_flush_and_exit_0() {
    use nix::sys::signal::Signal;
    let tmp = Leftovers::guard();
    for signal in [Signal::SIGTERM, Signal::SIGINT] {
        for (program, extra) in
            [("auv-plant", vec![]), ("auv-estimator", vec![]), ("auv-controller", vec!["--scheme", "rnn", "--id", "4"])]
        {
            let domain = Domain::unique();
            let dir = tmp.path().join(format!("{program}-{signal:?}"));
            let mut child = spawn_alone(program, &domain, &dir, 1, &extra);
            let role = match program {
                "auv-plant" => NodeStatus::PLANT,
                "auv-estimator" => NodeStatus::ESTIMATOR,
                _ => NodeStatus::CONTROLLER,
            };
            processes::wait_until_ready(&domain, &[role], Duration::from_secs(10));
            child.signal(signal);
            let status = child.wait_timeout(Duration::from_secs(5));
            assert_eq!(status.code(), Some(0), "{program} on {signal:?}: {}", child.stderr());
            let _ = domain.remove_files();
        }
    }
    // Mid-run: SIGTERM to the plant ends the run early with every completed tick on disk.
    let run = tmp.path().join("mid-run");
    let mut auvctl =
        spawn_auvctl(&["run", "--scheme", "lmpc", "--out", run.to_str().unwrap(), "--set", "scenario.ticks=1000000"]);
    wait_for_lines(&run.join("trajectory.csv"), 200, Duration::from_secs(20));
    let plant = find_pid(&run, "auv-plant").expect("the plant runs");
    nix::sys::signal::kill(nix::unistd::Pid::from_raw(plant), Signal::SIGTERM).unwrap();
    auvctl.wait_timeout(Duration::from_secs(20));
    let report: serde_json::Value = serde_json::from_str(&fs::read_to_string(run.join("plant.json")).unwrap()).unwrap();
    assert_eq!(report["interrupted"], true);
    let ticks = report["ticks"].as_u64().unwrap();
    assert_eq!(read_rows(&run).len() as u64, ticks);
    let log = read_run_log(&fs::read(run.join("run.log")).unwrap()).unwrap();
    assert_eq!(log.ticks.len() as u64, ticks);
    assert_eq!(log.truncated_bytes, 0);
}

#[test]
fn a_run_after_a_killed_run_cleans_up_and_works() {
    let tmp = Leftovers::guard();
    let first = tmp.path().join("killed");
    let mut auvctl =
        spawn_auvctl(&["run", "--scheme", "rnn", "--out", first.to_str().unwrap(), "--set", "scenario.ticks=1000000"]);
    wait_for_lines(&first.join("trajectory.csv"), 50, Duration::from_secs(20));
    let domain = auvmpc::pipeline::client::domain_of_run(&first).unwrap();
    let (root, prefix) = (domain.root_path(), domain.prefix());
    auvctl.signal(nix::sys::signal::Signal::SIGKILL);
    auvctl.wait_timeout(Duration::from_secs(5));
    // Its children notice that their parent is gone and exit.
    let deadline = Instant::now() + Duration::from_secs(10);
    while !processes::pids_mentioning(&first).is_empty() {
        assert!(Instant::now() < deadline, "orphaned pipeline processes did not exit");
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(root.exists(), "the killed run left its domain behind");
    std::thread::sleep(auvmpc::pipeline::supervisor::STALE_AFTER);
    let second = tmp.path().join("second");
    let out = run_auvctl(&["run", "--scheme", "rnn", "--out", second.to_str().unwrap(), "--set", "scenario.ticks=20"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(!root.exists(), "the dead run's domain was cleaned");
    let leftover_shm =
        fs::read_dir("/dev/shm").unwrap().flatten().any(|e| e.file_name().to_string_lossy().starts_with(&prefix));
    assert!(!leftover_shm, "no shared memory of the dead run remains");
}

/// A plant and an estimator started alone on one plan (seed 3) in `tmp/run`, both ready, and
/// this test's node on their domain: the test plays the supervisor and the controller.
struct HandDriven {
    domain: Domain,
    dir: std::path::PathBuf,
    plant: processes::Child,
    estimator: processes::Child,
    services: Services,
}

impl HandDriven {
    fn start(tmp: &Leftovers, node: &str) -> Self {
        let domain = Domain::unique();
        let dir = tmp.path().join("run");
        fs::create_dir_all(&dir).unwrap();
        let plant = spawn_alone("auv-plant", &domain, &dir, 3, &[]);
        let estimator = spawn_alone("auv-estimator", &domain, &dir, 3, &[]);
        let services = Services::open(&domain, node).unwrap();
        processes::wait_until_ready(&domain, &[NodeStatus::PLANT, NodeStatus::ESTIMATOR], Duration::from_secs(10));
        Self { domain, dir, plant, estimator, services }
    }
}

#[test]
fn invalid_and_unexpected_commands_are_rejected_and_never_applied() {
    // This test is the controller: for every estimate it sends a NaN command, one for a
    // future tick, one from an unknown id, then the valid one. Only the valid one may act.
    let tmp = Leftovers::guard();
    let HandDriven { domain, dir, mut plant, mut estimator, services } = HandDriven::start(&tmp, "fake-controller");
    let config = auvmpc::config::Config::default();
    let estimates = services.estimate().unwrap().inbox().unwrap();
    let commands = services.command().unwrap().outbox().unwrap();
    let orders = services.supervisor().unwrap().outbox().unwrap();
    let ticks = 30u64;
    orders
        .send(auvmpc::ipc::Supervisor {
            layout_version: LAYOUT_VERSION,
            mode: auvmpc::ipc::Supervisor::RUN,
            active_id: 1,
            generation: 1,
            ticks,
            effective_tick: 0,
            reason: 0,
            ..auvmpc::ipc::Supervisor::default()
        })
        .unwrap();
    let mut controller = config.controller(Scheme::Rnn);
    let header = CommandHeader { controller_id: 1, generation: 1 };
    let mut answered = 0;
    let deadline = Instant::now() + Duration::from_secs(30);
    while answered < ticks {
        assert!(Instant::now() < deadline, "the loop stalled at tick {answered}");
        let mut pending: Vec<Estimate> = Vec::new();
        estimates.drain(|_, e| pending.push(e)).unwrap();
        for e in pending {
            let input = auvmpc::pipeline::controller::control_input(&e);
            let out = controller.step(&input);
            let good =
                Command { layout_version: LAYOUT_VERSION, tick: e.tick, tau: out.command.into(), ..Command::default() };
            let mut nan = good;
            nan.tau[0] = f64::NAN;
            let future = Command { tick: e.tick + 5, tau: [400.0, 400.0, 100.0], ..good };
            let version = Command { layout_version: 99, tau: [-400.0, 0.0, 0.0], ..good };
            commands.send_with_header(header, nan).unwrap();
            commands.send_with_header(header, future).unwrap();
            commands.send_with_header(header, version).unwrap();
            commands
                .send_with_header(CommandHeader { controller_id: 7, generation: 1 }, Command { tau: [-1.0; 3], ..good })
                .unwrap();
            commands.send_with_header(header, good).unwrap();
            answered += 1;
        }
        std::thread::sleep(Duration::from_micros(200));
    }
    assert_eq!(plant.wait_timeout(Duration::from_secs(10)).code(), Some(0), "{}", plant.stderr());
    orders
        .send(auvmpc::ipc::Supervisor {
            layout_version: LAYOUT_VERSION,
            mode: auvmpc::ipc::Supervisor::STOP,
            active_id: 1,
            generation: 2,
            ticks,
            effective_tick: 0,
            reason: 0,
            ..auvmpc::ipc::Supervisor::default()
        })
        .unwrap();
    estimator.wait_timeout(Duration::from_secs(5));
    let report: serde_json::Value = serde_json::from_str(&fs::read_to_string(dir.join("plant.json")).unwrap()).unwrap();
    assert_eq!(report["rejected"], 3 * ticks, "NaN, future-tick and wrong-version commands are counted");
    assert_eq!(report["misses"], 0);
    // The applied inputs are exactly the in-process controller's on the same estimates.
    let rows = read_rows(&dir);
    let mut reference = config.controller(Scheme::Rnn);
    for input in auvmpc::record::controller_inputs(&rows, &config.reference()) {
        let row = &rows[input.tick as usize];
        assert_eq!(row.command, reference.step(&input).command, "tick {}", row.tick);
        assert_eq!(row.controller, 1, "only controller 1's commands are applied");
    }
    drop((estimates, commands, orders, services));
    let _ = domain.remove_files();
}

#[test]
fn an_order_to_make_an_unregistered_controller_active_is_refused_and_its_commands_dropped() {
    // This test is the supervisor (the plan's `orders_from`) and controller 1, the one it
    // registers. It orders controller 7 active before the start and again mid-run, and sends
    // commands as 7 beside its own: neither order is followed, 7's commands are counted as
    // unregistered, and every applied command is controller 1's.
    let tmp = Leftovers::guard();
    let HandDriven { domain, dir, mut plant, mut estimator, services } = HandDriven::start(&tmp, "test-supervisor");
    let config = auvmpc::config::Config::default();
    let estimates = services.estimate().unwrap().inbox().unwrap();
    let commands = services.command().unwrap().outbox().unwrap();
    let orders = services.supervisor().unwrap().outbox().unwrap();
    let ticks = 20u64;
    let mut order = auvmpc::ipc::Supervisor {
        layout_version: LAYOUT_VERSION,
        mode: auvmpc::ipc::Supervisor::RUN,
        active_id: 7,
        generation: 1,
        ticks,
        registry: 1,
        plant_pid: plant.pid() as u32,
        estimator_pid: estimator.pid() as u32,
        ..auvmpc::ipc::Supervisor::default()
    };
    order.register_controllers([(1, std::process::id())]);
    orders.send(order).unwrap();
    orders.send(auvmpc::ipc::Supervisor { active_id: 1, generation: 2, ..order }).unwrap();
    let mut controller = config.controller(Scheme::Rnn);
    let deadline = Instant::now() + Duration::from_secs(30);
    let mut answered = 0;
    while answered < ticks {
        assert!(Instant::now() < deadline, "the loop stalled at tick {answered}");
        let mut pending: Vec<Estimate> = Vec::new();
        estimates.drain(|_, e| pending.push(e)).unwrap();
        for e in pending {
            if e.tick == 5 {
                orders.send(auvmpc::ipc::Supervisor { active_id: 7, generation: 3, ..order }).unwrap();
            }
            let input = auvmpc::pipeline::controller::control_input(&e);
            let good = Command {
                layout_version: LAYOUT_VERSION,
                tick: e.tick,
                tau: controller.step(&input).command.into(),
                ..Command::default()
            };
            let seven = CommandHeader { controller_id: 7, generation: 1 };
            commands.send_with_header(seven, Command { tau: [-300.0, 300.0, -50.0], ..good }).unwrap();
            commands.send_with_header(CommandHeader { controller_id: 1, generation: 1 }, good).unwrap();
            answered += 1;
        }
        std::thread::sleep(Duration::from_micros(200));
    }
    assert_eq!(plant.wait_timeout(Duration::from_secs(10)).code(), Some(0), "{}", plant.stderr());
    orders.send(auvmpc::ipc::Supervisor { mode: auvmpc::ipc::Supervisor::STOP, generation: 4, ..order }).unwrap();
    estimator.wait_timeout(Duration::from_secs(5));
    let report: serde_json::Value = serde_json::from_str(&fs::read_to_string(dir.join("plant.json")).unwrap()).unwrap();
    assert_eq!(report["swaps"], serde_json::json!([]), "{report}");
    assert_eq!(report["unregistered_commands"], ticks, "every command of 7: {report}");
    assert_eq!(report["foreign_samples"], 0, "{report}");
    assert!(read_rows(&dir).iter().all(|r| r.controller == 1), "only controller 1's commands are applied");
    let log = plant.stderr();
    let refusals = log.matches("refused the order to make controller 7 active").count();
    assert_eq!(refusals, 2, "the order before the start and the one at tick 5: {log}");
    drop((estimates, commands, orders, services));
    let _ = domain.remove_files();
}

#[test]
fn wrong_arguments_exit_2_with_clap_errors() {
    let tmp = Leftovers::guard();
    let dir = tmp.path().to_str().unwrap().to_owned();
    for (program, args) in [
        ("auv-plant", vec!["--run-dir", &dir]),
        ("auv-plant", vec!["--domain", "UPPER", "--run-dir", &dir]),
        ("auv-plant", vec!["--domain", "d1", "--run-dir", &dir, "--clock", "sundial"]),
        ("auv-plant", vec!["--domain", "d1", "--run-dir", &dir, "--clock", "realtime", "--period-ms", "-5"]),
        ("auv-estimator", vec!["--domain", "d1", "--run-dir", &dir, "--filter", "ukf"]),
        ("auv-controller", vec!["--domain", "d1", "--run-dir", &dir, "--scheme", "pid", "--id", "1"]),
        ("auv-controller", vec!["--domain", "d1", "--run-dir", &dir, "--scheme", "rnn", "--id", "0"]),
        (
            "auv-controller",
            vec!["--domain", "d1", "--run-dir", &dir, "--scheme", "rnn", "--id", "1", "--set", "mpc.horizon=0"],
        ),
    ] {
        let out = Process::new(bin(program)).args(&args).output().unwrap();
        assert_eq!(out.status.code(), Some(2), "{program} {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    }
    // `--wait` takes one of its three modes, and `--busy-poll` is gone (`--wait spin`).
    for (args, words) in [
        (
            vec!["run", "--scheme", "rnn", "--out", &dir, "--wait", "sometimes"],
            "[possible values: block, spin, adaptive]",
        ),
        (vec!["run", "--scheme", "rnn", "--out", &dir, "--wait"], "a value is required for '--wait <WAIT>'"),
        (vec!["run", "--scheme", "rnn", "--out", &dir, "--busy-poll"], "unexpected argument '--busy-poll'"),
    ] {
        let out = run_auvctl(&args);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(words), "{args:?}: {err}");
    }
    for args in [
        vec!["run", "--scheme", "rnn"],
        vec![
            "run",
            "--scheme",
            "rnn",
            "--out",
            &dir,
            "--clock",
            "realtime",
            "--deadline-ms",
            "500",
            "--period-ms",
            "100",
        ],
    ] {
        let out = run_auvctl(&args);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {}", String::from_utf8_lossy(&out.stderr));
    }
}

#[test]
fn parallel_runs_do_not_interfere() {
    let tmp = Leftovers::guard();
    let dirs: Vec<_> = (0..3).map(|i| tmp.path().join(format!("parallel-{i}"))).collect();
    let mut children: Vec<_> = dirs
        .iter()
        .enumerate()
        .map(|(i, d)| {
            spawn_auvctl(&["run", "--scheme", "lmpc", "--seed", &(20 + i).to_string(), "--out", d.to_str().unwrap()])
        })
        .collect();
    for child in &mut children {
        assert_eq!(child.wait_timeout(Duration::from_secs(60)).code(), Some(0), "{}", child.stderr());
    }
    for (i, dir) in dirs.iter().enumerate() {
        let sim = tmp.path().join(format!("sim-{i}"));
        let out =
            run_auvctl(&["sim", "--scheme", "lmpc", "--seed", &(20 + i).to_string(), "--out", sim.to_str().unwrap()]);
        assert!(out.status.success());
        assert_eq!(
            fs::read(sim.join("trajectory.csv")).unwrap(),
            fs::read(dir.join("trajectory.csv")).unwrap(),
            "run {i}"
        );
    }
}

/// Independent recomputation of a run's metrics from its trajectory.csv (plain arithmetic on
/// the CSV columns, not the library's metrics code).
fn csv_metrics(dir: &Path, reference: [f64; 3], ts: f64) -> serde_json::Value {
    let text = fs::read_to_string(dir.join("trajectory.csv")).unwrap();
    let rows: Vec<Vec<f64>> =
        text.lines().skip(1).map(|l| l.split(',').take(25).map(|v| v.parse().unwrap()).collect()).collect();
    let wrap = |a: f64| {
        let w = a.rem_euclid(std::f64::consts::TAU);
        if w > std::f64::consts::PI { w - std::f64::consts::TAU } else { w }
    };
    let k = rows.len() as f64;
    let mut out = serde_json::Map::new();
    for (name, other) in [("track", None), ("est", Some(8usize))] {
        let mut mse = [0.0; 3];
        let mut ess = [0.0; 3];
        let mut jt = [0.0; 3];
        for row in &rows {
            for i in 0..3 {
                let target = other.map_or(reference[i], |c| row[c + i]);
                let mut e = row[2 + i] - target;
                if i == 2 {
                    e = wrap(e);
                }
                mse[i] += e * e / k;
                jt[i] += e * e * ts;
                ess[i] = e.abs();
            }
        }
        out.insert(format!("mse_{name}"), serde_json::json!(mse));
        out.insert(format!("ess_{name}"), serde_json::json!(ess));
        out.insert(format!("jt_{name}"), serde_json::json!(jt));
    }
    let jc: Vec<f64> = (0..3).map(|i| rows.iter().map(|r| r[17 + i] * r[17 + i]).sum::<f64>() / k).collect();
    let du2: Vec<f64> = (0..3).map(|i| rows.iter().map(|r| r[17 + i] * r[17 + i]).sum::<f64>()).collect();
    out.insert("jc".into(), serde_json::json!(jc));
    out.insert("du2_sum".into(), serde_json::json!(du2));
    // The plant's largest |r| (column `r`), for the yaw-rate table.
    out.insert("peak_r".into(), serde_json::json!(rows.iter().map(|r| r[7].abs()).fold(0.0, f64::max)));
    serde_json::Value::Object(out)
}

fn latest(root: &Path, name: &str) -> std::path::PathBuf {
    fs::canonicalize(root.join(name).join("latest")).unwrap()
}

/// The exact mean of a run's `compute_ns` in µs, from its timing.csv.
fn exact_compute(dirs: &[std::path::PathBuf]) -> Vec<u64> {
    let mut exact = Vec::new();
    for dir in dirs {
        let timing = fs::read_to_string(dir.join("timing.csv")).unwrap();
        exact.extend(timing.lines().skip(1).map(|l| l.split(',').nth(2).unwrap().parse::<u64>().unwrap()));
    }
    exact
}

/// The mean and sample standard deviation (n − 1), computed here.
fn mean_and_std(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    (mean, (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt())
}

const READINGS: [&str; 3] = ["chapter", "chapter_tuned", "ours"];
const SCHEMES: [&str; 4] = ["lmpc", "nmpc", "rnn", "qp"];
/// The schemes with a number in the chapter.
const CHAPTER_SCHEMES: [&str; 3] = ["lmpc", "nmpc", "rnn"];

/// The prediction a reading of an exp1 summary.json resolved to.
fn s_prediction(summary: &serde_json::Value, reading: &str) -> String {
    summary["readings"][reading]["prediction"].as_str().unwrap().to_owned()
}

#[test]
fn a_reduced_exp1_report_is_recomputable_from_its_runs() {
    let tmp = Leftovers::guard();
    let out = tmp.path().join("runs");
    let args = [
        "exp",
        "--config",
        "config/exp1.toml",
        "--out",
        out.to_str().unwrap(),
        "--quiet",
        "--set",
        "experiment.seeds=2",
        "--set",
        "scenario.ticks=30",
    ];
    let result = Process::new(bin("auvctl")).args(args).current_dir(env!("CARGO_MANIFEST_DIR")).output().unwrap();
    assert!(result.status.success(), "{}", String::from_utf8_lossy(&result.stderr));
    let stdout = String::from_utf8_lossy(&result.stdout);
    assert!(stdout.contains("report: "), "{stdout}");
    let dir = latest(&out, "exp1");
    let summary: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    let report = fs::read_to_string(dir.join("report.md")).unwrap();
    let config = auvmpc::config::Config::default();
    let reference = config.scenario.setpoint_position;
    // Every reading ran with its own settings, written into each run's config.toml.
    for (reading, model, linearization, profile, prestabilize, prediction) in [
        ("chapter", "fixed", "current_point", "seed", "auto", "held"),
        ("chapter_tuned", "fixed", "current_point", "tuned", "auto", "held"),
        ("ours", "successive", "planned_trajectory", "tuned", "auto", "held"),
    ] {
        let r = &summary["readings"][reading];
        assert_eq!((r["lmpc_model"].as_str(), r["rnn_linearization"].as_str()), (Some(model), Some(linearization)));
        assert_eq!(r["profile"], profile, "{reading}");
        assert_eq!(r["prediction"], prediction, "{reading}");
        let line = format!("| `{reading}` |");
        let row = report.lines().find(|l| l.starts_with(&line)).unwrap_or_else(|| panic!("readings: {line}"));
        assert!(row.ends_with(&format!("| {prediction} (`{prestabilize}` at N = 9) |")), "{row}");
        let run: toml::Value = toml::from_str(
            &fs::read_to_string(dir.join(format!("runs/{reading}-lmpc-N9-Nu1-s001/config.toml"))).unwrap(),
        )
        .unwrap();
        assert_eq!(run["lmpc"]["model"].as_str(), Some(model), "{reading}");
        assert_eq!(run["rnn"]["linearization"].as_str(), Some(linearization), "{reading}");
        assert_eq!(run["estimator"]["profile"].as_str(), Some(profile), "{reading}");
        assert_eq!(run["mpc"]["prestabilize"].as_str(), Some(prestabilize), "{reading}");
        let run_summary: serde_json::Value = serde_json::from_str(
            &fs::read_to_string(dir.join(format!("runs/{reading}-lmpc-N9-Nu1-s001/summary.json"))).unwrap(),
        )
        .unwrap();
        assert_eq!(run_summary["prediction"], prediction, "{reading}");
    }
    // Every number of every reading against the recomputation from the run directories.
    let mut recomputed = std::collections::BTreeMap::new();
    for reading in READINGS {
        for scheme in SCHEMES {
            let s = &summary["readings"][reading]["schemes"][scheme];
            assert_eq!(s["seeds"], 2);
            let dirs: Vec<_> =
                (1..=2).map(|seed| dir.join(format!("runs/{reading}-{scheme}-N9-Nu1-s{seed:03}"))).collect();
            let per_run: Vec<serde_json::Value> =
                dirs.iter().map(|d| csv_metrics(d, reference, config.scenario.ts)).collect();
            for key in ["mse_est", "mse_track", "ess_est", "ess_track", "jt_est", "jt_track", "jc", "du2_sum"] {
                for i in 0..3 {
                    let values: Vec<f64> = per_run.iter().map(|m| m[key][i].as_f64().unwrap()).collect();
                    let (mean, std) = mean_and_std(&values);
                    let reported = s[key][i].as_f64().unwrap();
                    // Same arithmetic in another order: agreement to 1e-12 relative.
                    assert!(
                        (reported - mean).abs() <= 1e-12 * mean.abs().max(1e-300),
                        "{reading} {scheme} {key}[{i}]: {reported} vs {mean}"
                    );
                    let std_reported = s[format!("{key}_std")][i].as_f64().unwrap();
                    assert!(
                        (std_reported - std).abs() <= 1e-9 * std.abs().max(1e-300),
                        "{reading} {scheme} {key}_std[{i}]"
                    );
                    // (ΣΔu² is printed for Table 3.6's like-for-like reading only; checked below.)
                    let cell = auvmpc::report::experiment::shown(reported, std_reported);
                    assert!(
                        key == "du2_sum" || report.contains(&cell),
                        "{reading} {scheme} {key}[{i}]: report.md lacks {cell}"
                    );
                    recomputed.insert((reading, scheme, key, i), (mean, std));
                }
            }
            // Runtime: merged HDR histogram over both seeds' ticks; its median and mean agree
            // with the exact timing.csv values to the histogram's 3 significant digits.
            let runtime = &s["runtime_us"];
            let mut exact = exact_compute(&dirs);
            exact.sort_unstable();
            let exact_p50 = exact[(exact.len() as f64 * 0.5).ceil() as usize - 1] as f64 / 1e3;
            let exact_mean = exact.iter().sum::<u64>() as f64 / exact.len() as f64 / 1e3;
            let (p50, mean) = (runtime["p50"].as_f64().unwrap(), runtime["mean"].as_f64().unwrap());
            assert!((p50 - exact_p50).abs() <= 2e-3 * exact_p50 + 1e-3, "{scheme}: HDR p50 {p50} vs exact {exact_p50}");
            assert!((mean - exact_mean).abs() <= 2e-3 * exact_mean + 1e-3, "{scheme}: HDR mean {mean} vs {exact_mean}");
            recomputed.insert((reading, scheme, "runtime", 0), (exact_mean, 0.0));
            let (merged, runs) =
                read_interval_log(&fs::read(dir.join(format!("latency/{reading}-{scheme}.compute.hlog"))).unwrap())
                    .unwrap();
            assert_eq!((merged.len(), runs), (60, 2), "{reading} {scheme}: merged histogram of 2 × 30 ticks");
            // The plant's peak |r|/r_max per seed from the `r` column: mean, std and largest as the
            // yaw-rate table prints them (3 decimals) and as summary.json holds them (1e-12
            // relative: the same operations; the std 1e-9 as above).
            let r_max = config.mpc.yaw_rate_max;
            let ratios: Vec<f64> = per_run.iter().map(|m| m["peak_r"].as_f64().unwrap() / r_max).collect();
            let (mean, std) = mean_and_std(&ratios);
            let largest = ratios.iter().copied().fold(0.0, f64::max);
            let y = &s["yaw_rate_limit"];
            assert!((y["peak_ratio"].as_f64().unwrap() - mean).abs() <= 1e-12 * mean, "{reading} {scheme}: {y}");
            assert!((y["peak_ratio_std"].as_f64().unwrap() - std).abs() <= 1e-9 * std.max(1e-300), "{y}");
            assert_eq!(y["peak_ratio_max"].as_f64(), Some(largest), "{reading} {scheme}");
            let title = auvmpc::control::Scheme::ALL.iter().find(|x| x.name() == scheme).unwrap().title();
            let row = format!(
                "| `{reading}` | {} | {title} | {r_max:.4} | {mean:.3} ± {std:.3} ({largest:.3}) |",
                s_prediction(&summary, reading)
            );
            assert!(report.contains(&row), "the yaw-rate table lacks {row}");
        }
        for figure in ["positions", "inputs", "velocities", "estimation_errors", "latency"] {
            let svg = fs::read_to_string(dir.join(format!("figures/{reading}/{figure}.svg"))).unwrap();
            assert!(svg.starts_with("<svg") && svg.contains("</svg>"), "{reading}/{figure}.svg");
            assert!(report.contains(&format!("figures/{reading}/{figure}.svg")), "report links {reading}/{figure}");
        }
    }
    // The table mapping: each chapter number is printed beside the metric and reading the
    // README documents for it (Metrics), the like-for-like comparison, as recomputed above.
    let shown = |(mean, std): (f64, f64)| auvmpc::report::experiment::shown(mean, std);
    let chapter_states: [(&str, &str, &str, [[f64; 3]; 3]); 3] = [
        (
            "3.2",
            "mse_est",
            "chapter",
            [[0.0074, 0.0987, 0.1049], [4.9461e-4, 3.0781e-4, 0.0011], [3.5321e-4, 2.2462e-4, 9.2110e-4]],
        ),
        (
            "3.3",
            "ess_est",
            "chapter_tuned",
            [[0.0015, 0.0580, 0.0253], [0.0005, 0.0035, 0.0008], [0.0007, 0.0003, 0.0013]],
        ),
        (
            "3.4",
            "mse_track",
            "chapter_tuned",
            [[0.5081, 0.3666, 0.0536], [0.8395, 0.4269, 0.0406], [0.5602, 0.3524, 0.0293]],
        ),
    ];
    let sci = |v: f64| format!("{v:.3e}");
    for (table, key, reading, published) in chapter_states {
        let section = report.split(&format!("## Table {table} ")).nth(1).unwrap().split("\n## ").next().unwrap();
        assert!(section.contains(&format!("**like-for-like: `{key}`, `{reading}`**")), "Table {table}'s heading");
        for (s, scheme) in CHAPTER_SCHEMES.iter().enumerate() {
            for (i, state) in ["x", "y", "ψ"].iter().enumerate() {
                let row = format!(
                    "| {scheme} | {state} | {} | **{}** |",
                    sci(published[s][i]),
                    shown(recomputed[&(reading, *scheme, key, i)])
                );
                assert!(section.contains(&row), "Table {table} lacks the row {row}");
            }
        }
    }
    let section = report.split("## Table 3.6 ").nth(1).unwrap().split("\n## ").next().unwrap();
    let chapter_jc = [[400.88, 120.03, 121.76], [340.96, 156.69, 15.291], [370.56, 242.82, 109.10]];
    for (s, scheme) in CHAPTER_SCHEMES.iter().enumerate() {
        for (i, input) in ["X (N²)", "Y (N²)", "N ((N·m)²)"].iter().enumerate() {
            let jc = recomputed[&("chapter_tuned", *scheme, "jc", i)];
            let sum = recomputed[&("chapter_tuned", *scheme, "du2_sum", i)];
            let row = format!("| {input} | {scheme} | {} | **{}** |", sci(chapter_jc[s][i]), shown(jc));
            assert!(section.contains(&row), "Table 3.6 lacks the row {row}");
            assert!(section.contains(&format!(" | {} | ", shown(sum))), "Table 3.6 lacks K·J_c {}", shown(sum));
        }
    }
    let section = report.split("## Table 3.5 ").nth(1).unwrap().split("\n## ").next().unwrap();
    for (scheme, chapter_ms) in [("lmpc", "0.2 ms"), ("nmpc", "91.2 ms"), ("rnn", "7.9 ms")] {
        let prefix = format!("| {scheme} | `chapter` | {chapter_ms} | **");
        let line = section.lines().find(|l| l.starts_with(&prefix)).unwrap_or_else(|| panic!("Table 3.5: {prefix}"));
        let shown_us: f64 = line[prefix.len()..].split(' ').next().unwrap().parse().unwrap();
        let (exact, _) = recomputed[&("chapter", scheme, "runtime", 0)];
        assert!((shown_us - exact).abs() <= 2e-3 * exact + 0.01, "Table 3.5 {scheme}: {shown_us} vs exact {exact}");
    }
    assert!(report.contains("figures/yaw_rate_peak.svg"), "the yaw-rate figure");
    // Every figure renders (rsvg-convert) with a title and labelled axes: 3 readings × 5 + 1.
    assert_eq!(figures::check_figures(&dir.join("figures")), 16);
    for table in [
        "Table 3.2",
        "Table 3.3",
        "Table 3.4",
        "Table 3.5",
        "Table 3.6",
        "The yaw-rate limit in the plant",
        "At a glance",
        "How to recompute",
    ] {
        assert!(report.contains(table), "report lacks {table}");
    }
    // A second invocation never overwrites: a new directory, and `latest` moves to it.
    let again = Process::new(bin("auvctl")).args(args).current_dir(env!("CARGO_MANIFEST_DIR")).output().unwrap();
    assert!(again.status.success());
    let second = latest(&out, "exp1");
    assert_ne!(second, dir);
    assert!(dir.join("report.md").exists(), "the first experiment is untouched");
}

#[test]
fn the_horizons_report_prints_the_prediction_and_the_plants_yaw_rate_per_row() {
    // Experiment 2's file pins `mpc.prestabilize = "auto"`, the chapter's rule: N = 11 held,
    // N = 12 pre-stabilized — the formulation change the report must show per row.
    let tmp = Leftovers::guard();
    let out = tmp.path().join("runs");
    let args = [
        "exp",
        "--config",
        "config/exp2.toml",
        "--out",
        out.to_str().unwrap(),
        "--quiet",
        "--set",
        "experiment.seeds=1",
        "--set",
        "experiment.schemes=[\"lmpc\", \"qp\"]",
        "--set",
        "experiment.horizons=[11, 12]",
        "--set",
        "experiment.control_horizons=[1]",
        "--set",
        "scenario.ticks=10",
    ];
    let result = Process::new(bin("auvctl")).args(args).current_dir(env!("CARGO_MANIFEST_DIR")).output().unwrap();
    assert!(result.status.success(), "{}", String::from_utf8_lossy(&result.stderr));
    let dir = latest(&out, "exp2");
    let summary: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    let report = fs::read_to_string(dir.join("report.md")).unwrap();
    let grid = summary["grid"].as_array().unwrap();
    assert_eq!(grid.len(), 4);
    for cell in grid {
        let (scheme, n) = (cell["scheme"].as_str().unwrap(), cell["N"].as_u64().unwrap());
        let expected = if n > 11 { "prestabilized" } else { "held" };
        assert_eq!(cell["prediction"], expected, "{scheme} N = {n}");
        let run = dir.join(format!("runs/ours-{scheme}-N{n}-Nu1-s001"));
        let run_summary: serde_json::Value =
            serde_json::from_str(&fs::read_to_string(run.join("summary.json")).unwrap()).unwrap();
        assert_eq!(run_summary["prediction"], expected, "{scheme} N = {n}: the run's own summary");
        // The robust summaries of one seed: its own values, exactly, with a zero-width interval.
        let mean_us = run_summary["compute_us"]["mean"].as_f64().unwrap();
        let mse = &run_summary["metrics"]["tracking"]["mse"];
        let mse_position = mse[0].as_f64().unwrap() + mse[1].as_f64().unwrap();
        for (key, value) in [("mean_us_robust", mean_us), ("mse_position_robust", mse_position)] {
            let r = &cell[key];
            assert_eq!(r["n"], 1, "{scheme} N = {n} {key}");
            for field in [&r["median"], &r["q1"], &r["q3"], &r["ci95"][0], &r["ci95"][1]] {
                assert_eq!(field.as_f64(), Some(value), "{scheme} N = {n} {key}: {r}");
            }
        }
        // The row of the spread table, with the prediction and the plant's peak |r|/r_max (one
        // seed: std 0, the largest the same) recomputed from the run's trajectory.csv.
        let peak = csv_metrics(&run, [0.0; 3], 0.2)["peak_r"].as_f64().unwrap() / (std::f64::consts::PI / 6.0);
        let y = &cell["yaw_rate_limit"];
        assert!((y["peak_ratio"].as_f64().unwrap() - peak).abs() <= 1e-12 * peak, "{y} vs {peak}");
        let prefix = format!("| {scheme} | {n} | 1 | {expected} | 1 |");
        let row = report.lines().find(|l| l.starts_with(&prefix)).unwrap_or_else(|| panic!("no row {prefix}"));
        assert!(row.contains(&format!("| {peak:.3} ± 0.000 ({peak:.3}) |")), "{row}");
    }
    assert!(report.contains("N = 11 (held): ours") && report.contains("N = 12 (prestabilized): ours"), "Table 3.7");
    assert!(figures::check_figures(&dir.join("figures")) >= 1, "the runtime figure");
}

#[test]
fn an_interrupted_experiment_keeps_its_runs_and_resumes() {
    let tmp = Leftovers::guard();
    let out = tmp.path().join("runs");
    let config = repo_config("config/exp1.toml");
    let mut exp = spawn_auvctl(&[
        "exp",
        "--config",
        &config,
        "--out",
        out.to_str().unwrap(),
        "--quiet",
        "--set",
        "experiment.seeds=8",
        "--set",
        "scenario.ticks=200",
        "--set",
        "experiment.readings=[\"ours\"]",
    ]);
    let runs = out.join("exp1/latest/runs");
    let finished = || {
        fs::read_dir(&runs).map(|d| d.flatten().filter(|e| e.path().join("summary.json").exists()).count()).unwrap_or(0)
    };
    let deadline = Instant::now() + Duration::from_secs(60);
    while finished() < 3 {
        assert!(exp.try_status().is_none(), "the experiment ended: {}", exp.stderr());
        assert!(Instant::now() < deadline, "no runs finished");
        std::thread::sleep(Duration::from_millis(20));
    }
    // Stopped first, so that it cannot finish its loops before the interrupt lands, however
    // loaded the machine (only auvctl writes a summary.json).
    exp.signal(nix::sys::signal::Signal::SIGSTOP);
    assert!(finished() < 32, "all 32 loops finished before the experiment could be stopped");
    exp.signal(nix::sys::signal::Signal::SIGINT);
    exp.signal(nix::sys::signal::Signal::SIGCONT);
    let status = exp.wait_timeout(Duration::from_secs(30));
    assert_eq!(status.code(), Some(130), "{}", exp.stderr());
    let stderr = exp.stderr();
    assert!(stderr.contains("interrupted after") && stderr.contains("--resume"), "{stderr}");
    let dir = latest(&out, "exp1");
    let finished: Vec<_> =
        fs::read_dir(dir.join("runs")).unwrap().flatten().filter(|e| e.path().join("summary.json").exists()).collect();
    assert!(finished.len() >= 3 && finished.len() < 32, "{} finished", finished.len());
    assert!(!dir.join("report.md").exists(), "no report for an unfinished experiment");
    let kept: Vec<_> = finished.iter().map(|e| fs::read(e.path().join("trajectory.csv")).unwrap()).collect();

    // The hint, as printed (the first command had --config and --set; the hint needs neither).
    let (hint, resumed) = processes::run_hint(&stderr, "Resume with: ");
    assert!(resumed.status.success(), "{hint}: {}", String::from_utf8_lossy(&resumed.stderr));
    let summary: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    for scheme in ["lmpc", "nmpc", "rnn", "qp"] {
        assert_eq!(summary["readings"]["ours"]["schemes"][scheme]["seeds"], 8, "{hint}");
    }
    for (entry, bytes) in finished.iter().zip(kept) {
        assert_eq!(fs::read(entry.path().join("trajectory.csv")).unwrap(), bytes, "finished runs are kept, not rerun");
    }
    assert_eq!(fs::read_dir(out.join("exp1")).unwrap().count(), 2, "{hint} resumed in place: one directory and latest");
}

fn repo_config(relative: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(relative).to_string_lossy().into_owned()
}

#[test]
fn experiment_input_errors_are_reported_clearly() {
    let tmp = Leftovers::guard();
    let bad = tmp.path().join("bad.toml");
    fs::write(&bad, "[experiment]\nseeds = 0\n").unwrap();
    let out = tmp.path().join("runs");
    let result = run_auvctl(&["exp", "--config", bad.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert_eq!(result.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert!(stderr.contains(&format!("{}:2:1: experiment.seeds", bad.display())), "{stderr}");
    assert!(!out.exists(), "nothing written");
    fs::write(&bad, "[experiment]\nschemes = [\"pid\"]\n").unwrap();
    let result = run_auvctl(&["exp", "--config", bad.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert_eq!(result.status.code(), Some(2), "{}", String::from_utf8_lossy(&result.stderr));
    let result =
        run_auvctl(&["exp", "--config", &repo_config("config/exp1.toml"), "--resume", tmp.path().to_str().unwrap()]);
    assert_eq!(result.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&result.stderr).contains("not an experiment directory"));
    let capped = run_auvctl(&[
        "exp",
        "--config",
        &repo_config("config/exp1.toml"),
        "--out",
        out.to_str().unwrap(),
        "--quiet",
        "--jobs",
        "64",
        "--set",
        "experiment.seeds=1",
        "--set",
        "scenario.ticks=5",
        "--set",
        "experiment.schemes=[\"lmpc\"]",
    ]);
    assert!(capped.status.success(), "{}", String::from_utf8_lossy(&capped.stderr));
    assert!(String::from_utf8_lossy(&capped.stderr).contains("capped at"), "a note on the capped --jobs");
}

/// HdrHistogram's Java jar: `HDRHISTOGRAM_JAR`, or where Debian's `libhdrhistogram-java` puts it.
fn hdrhistogram_jar() -> String {
    const INSTALL: &str = "install HdrHistogram's Java tools and a JRE: `sudo apt-get install -y libhdrhistogram-java \
                           default-jre-headless` on Debian (.ci/run does), or point HDRHISTOGRAM_JAR at an \
                           HdrHistogram 2.1 jar";
    let jar = std::env::var("HDRHISTOGRAM_JAR").unwrap_or_else(|_| "/usr/share/java/hdrhistogram.jar".into());
    assert!(Path::new(&jar).is_file(), "{jar} is missing: {INSTALL}");
    match Process::new("java").arg("-version").output() {
        Ok(out) if out.status.success() => jar,
        Ok(out) => panic!("`java -version` failed ({}): {INSTALL}", String::from_utf8_lossy(&out.stderr)),
        Err(e) => panic!("cannot run `java` ({e}): {INSTALL}"),
    }
}

/// Runs Java's `HistogramLogProcessor` on `hlog` as users call it (no `-tag`, values in µs) and
/// checks that it prints exactly the `.hgrm` beside it; returns the table's total count.
fn java_reads_as_we_wrote(jar: &str, hlog: &Path) -> u64 {
    let out = Process::new("java")
        .args(["-cp", jar, "org.HdrHistogram.HistogramLogProcessor", "-i"])
        .arg(hlog)
        .args(["-outputValueUnitRatio", "1000"])
        .output()
        .unwrap();
    // The processor runs in a thread of its own: an exception there (the NullPointerException
    // of a log without untagged intervals) still exits 0, so its stderr must be empty too (but
    // for the JVM's note on options taken from the environment).
    let stderr = String::from_utf8_lossy(&out.stderr);
    let complaints: Vec<&str> = stderr.lines().filter(|l| !l.starts_with("Picked up ")).collect();
    assert!(out.status.success() && complaints.is_empty(), "{}: the Java processor failed: {stderr}", hlog.display());
    let java = String::from_utf8(out.stdout).unwrap();
    // The processor first prints the log's StartTime (with a local-time date); the `.hgrm` has
    // the table alone (the StartTime is in the `.hlog`). Everything else must be identical:
    // the value rows and the footer (mean, standard deviation, max, count, buckets).
    let table = match java.strip_prefix("#[StartTime: ") {
        Some(rest) => rest.split_once('\n').unwrap().1,
        None => java.as_str(),
    };
    let hgrm = hlog.with_extension("hgrm");
    let ours = fs::read_to_string(&hgrm).unwrap();
    if let Some((n, (a, b))) = table.lines().zip(ours.lines()).enumerate().find(|(_, (a, b))| a != b) {
        panic!("{} line {}: Java prints\n{a}\nwe wrote\n{b}\n(Java's whole output:\n{java})", hgrm.display(), n + 1);
    }
    assert_eq!(table, ours, "{}: Java's output has other lines than ours", hgrm.display());
    let parsed = parse_percentile_distribution(&ours).unwrap();
    assert!(
        parsed.rows.len() > 2 || parsed.total_count == 0,
        "{}: a table of {} rows",
        hgrm.display(),
        parsed.rows.len()
    );
    parsed.total_count
}

/// Every `.hlog` in `dir`, sorted.
fn hlogs(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut files: Vec<_> = fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension() == Some("hlog".as_ref()))
        .collect();
    files.sort();
    files
}

#[test]
fn hdr_files_are_what_the_java_histogram_log_processor_reads() {
    let jar = hdrhistogram_jar();
    let tmp = Leftovers::guard();
    // A loop with a standby controller, in both clocks: every latency file kind of a run.
    for (clock, ticks, extra) in [("lockstep", 60, &[][..]), ("realtime", 30, &["--period-ms", "20"][..])] {
        let run = tmp.path().join(clock);
        let mut args = vec!["run", "--scheme", "rnn", "--standby", "lmpc:2", "--clock", clock, "--out"];
        args.push(run.to_str().unwrap());
        let ticks_setting = format!("scenario.ticks={ticks}");
        args.extend(["--set", &ticks_setting]);
        args.extend(extra);
        let out = run_auvctl(&args);
        assert!(out.status.success(), "{clock}: {}", String::from_utf8_lossy(&out.stderr));
        let log = read_run_log(&fs::read(run.join("run.log")).unwrap()).unwrap();
        let ticks = ticks as u64;
        assert_eq!(log.ticks.len() as u64, ticks);
        let applied = log.ticks.iter().filter(|t| t.loop_latency_ns.is_some()).count() as u64;
        let files = hlogs(&run.join("latency"));
        let names: Vec<String> = files.iter().map(|f| f.file_stem().unwrap().to_string_lossy().into_owned()).collect();
        assert_eq!(
            names,
            [
                "controller-1.compute",
                "controller-1.solve",
                "controller-2.compute",
                "controller-2.solve",
                "estimator",
                "plant.loop"
            ],
            "{clock}"
        );
        let timing = auvmpc::record::read_timing(fs::File::open(run.join("timing.csv")).unwrap()).unwrap();
        for (file, name) in files.iter().zip(&names) {
            let count = java_reads_as_we_wrote(&jar, file);
            assert_eq!(count, read_interval_log(&fs::read(file).unwrap()).unwrap().0.len(), "{clock} {name}");
            let expected = if name == "plant.loop" {
                applied..=applied
            } else if let Some(id) = name.strip_prefix("controller-").and_then(|n| n.split('.').next()) {
                // Every command a controller sent reached timing.csv but perhaps its last (sent
                // after the plant stopped); a controller computes on the newest estimate only,
                // so a standby skips ticks the loop ran ahead of it.
                let sent = timing.iter().filter(|r| r.controller.to_string() == id).count() as u64;
                // (A standby the loaded machine starved may have sent none: its log then holds
                // one empty interval, as the recorder below.)
                if clock == "lockstep" && id == "1" { ticks..=ticks } else { sent..=sent + 1 }
            } else if clock == "lockstep" {
                ticks..=ticks
            } else {
                // Realtime: the estimator coasts through ticks a stall lost.
                1..=ticks
            };
            assert!(expected.contains(&count), "{clock} {name}: {count} values, expected {expected:?}");
        }
    }
    // A recorder that never recorded (a standby that never answered): its log has one empty
    // interval, which Java reads (it fails on a log without intervals), and its `.hgrm` is
    // Java's table of an empty histogram.
    let empty = tmp.path().join("empty");
    fs::create_dir_all(&empty).unwrap();
    let mut recorder =
        auvmpc::record::latency::LatencyRecorder::create(&empty, "controller-9.compute", Duration::from_secs(1))
            .unwrap();
    recorder.flush().unwrap();
    drop(recorder);
    let file = empty.join("controller-9.compute.hlog");
    assert_eq!(java_reads_as_we_wrote(&jar, &file), 0);
    assert_eq!(read_interval_log(&fs::read(&file).unwrap()).unwrap().1, 1, "one interval");
    // An experiment's merged files: one untagged interval per run.
    let out = tmp.path().join("exp");
    let result = Process::new(bin("auvctl"))
        .args(["exp", "--config", "config/exp1.toml", "--out", out.to_str().unwrap(), "--quiet"])
        .args(["--set", "experiment.seeds=2", "--set", "experiment.schemes=[\"lmpc\"]", "--set", "scenario.ticks=30"])
        .args(["--set", "experiment.readings=[\"ours\"]"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    assert!(result.status.success(), "{}", String::from_utf8_lossy(&result.stderr));
    let latency = latest(&out, "exp1").join("latency");
    let files = hlogs(&latency);
    assert_eq!(files.len(), 2, "{files:?}");
    for file in &files {
        assert_eq!(java_reads_as_we_wrote(&jar, file), 60, "{}: 2 runs × 30 ticks", file.display());
        let text = fs::read_to_string(file).unwrap();
        assert_eq!(text.matches("\n#run ours-lmpc-N9-Nu1-s00").count(), 2, "each run named:\n{text}");
    }
}

/// How long a refusal may take before it counts as a hang: not a speed (a refusal takes
/// milliseconds and happens before anything is spawned or written; "nothing written" is what
/// shows that nothing started), a bound far above any load of the machine.
const REFUSAL_WALL: Duration = Duration::from_secs(30);

/// `auvctl args` (with `env`) exits 2 at once with one line containing `words`, and `out`
/// does not exist.
fn refused_at_once(args: &[&str], env: &[(&str, &str)], out: &Path, words: &str) -> String {
    let started = Instant::now();
    let result = Process::new(bin("auvctl")).args(args).envs(env.iter().copied()).output().unwrap();
    let wall = started.elapsed();
    let message = String::from_utf8_lossy(&result.stderr).into_owned();
    assert_eq!(result.status.code(), Some(2), "{args:?}: {message}");
    assert_eq!(message.lines().count(), 1, "{args:?}: one line, got {message:?}");
    assert!(message.contains(words), "{args:?}: {message:?} lacks {words:?}");
    assert!(!out.exists(), "{args:?} wrote {}", out.display());
    assert!(wall < REFUSAL_WALL, "{args:?} took {wall:?}");
    message
}

#[test]
fn a_run_beyond_its_directory_budget_is_refused_and_the_budget_itself_runs() {
    let tmp = Leftovers::guard();
    let out = tmp.path().join("huge");
    let dir = out.to_str().unwrap();
    // 10⁷ realtime ticks with four controllers: ~17.4 GiB estimated, beyond 16 GiB.
    let mut args = vec!["run", "--scheme", "lmpc", "--out", dir, "--clock", "realtime"];
    args.extend(["--set", "scenario.ticks=10000000", "--standby", "rnn:2", "--standby", "nmpc:3"]);
    args.extend(["--standby", "lmpc:4"]);
    let message = refused_at_once(&args, &[], &out, "beyond the 16.0 GiB");
    assert!(message.contains("10000000 ticks") && message.contains("4 controllers"), "{message}");
    // At the bounds — 10⁷ ticks, one controller, within the budget — the run starts and
    // ticks (interrupted here: it would take hours).
    let mut running = spawn_auvctl(&["run", "--scheme", "lmpc", "--out", dir, "--set", "scenario.ticks=10000000"]);
    wait_for_lines(&out.join("trajectory.csv"), 50, Duration::from_secs(30));
    running.signal(nix::sys::signal::Signal::SIGINT);
    running.wait_timeout(Duration::from_secs(20));
    assert!(read_rows(&out).len() >= 50);
}

#[test]
fn wait_for_readers_is_bounded_by_the_subscriber_qos_and_its_bound_works() {
    use auvmpc::pipeline::supervisor::max_outside_readers;
    let tmp = Leftovers::guard();
    let out = tmp.path().join("readers");
    let dir = out.to_str().unwrap();
    let most = max_outside_readers();
    assert_eq!(most, 3, "auv/estimate: 16 subscribers, the plant and 12 controllers are the loop's own");
    let past = (most + 1).to_string();
    let message = refused_at_once(
        &["run", "--scheme", "lmpc", "--out", dir, "--wait-for-readers", &past],
        &[],
        &out,
        "at most 3",
    );
    assert!(message.contains("auv/estimate allows 16 subscribers"), "{message}");

    // At the bound: three readers subscribe, and the run goes ahead and finishes.
    let at = most.to_string();
    let mut auvctl = spawn_auvctl(&[
        "run",
        "--scheme",
        "lmpc",
        "--out",
        dir,
        "--set",
        "scenario.ticks=20",
        "--wait-for-readers",
        &at,
    ]);
    let domain = processes::wait_for_domain(&out, &auvctl, Duration::from_secs(20));
    let readers: Vec<_> = (0..most)
        .map(|i| {
            let node = Services::open(&domain, &format!("test-reader-{i}")).unwrap();
            let inboxes = (node.plant_state().unwrap().inbox().unwrap(), node.estimate().unwrap().inbox().unwrap());
            (node, inboxes)
        })
        .collect();
    // Readers that leave once the last tick is written let the run remove its files itself.
    wait_for_lines(&out.join("trajectory.csv"), 20, Duration::from_secs(60));
    drop(readers);
    assert_eq!(auvctl.wait_timeout(Duration::from_secs(60)).code(), Some(0), "{}", auvctl.stderr());
    assert_eq!(read_rows(&out).len(), 20);
    assert!(!domain.root_path().exists(), "{} left behind", domain.root_path().display());
}

/// A short run directory for XDG_RUNTIME_DIR (its `auvmpc` must fit the socket-path limit).
fn short_private_dir(tag: &str) -> std::path::PathBuf {
    use std::os::unix::fs::PermissionsExt;
    let dir = std::path::PathBuf::from(format!("/tmp/{tag}{}", std::process::id()));
    let _ = fs::remove_dir_all(&dir);
    fs::create_dir(&dir).unwrap();
    fs::set_permissions(&dir, fs::Permissions::from_mode(0o700)).unwrap();
    dir
}

#[test]
fn the_runtime_directory_is_per_user_private_and_printed() {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    let tmp = Leftovers::guard();
    let xdg = short_private_dir("ax");
    let xdg_str = xdg.to_str().unwrap();
    let env = [("XDG_RUNTIME_DIR", xdg_str)];
    let run = |name: &str, env: &[(&str, &str)]| {
        let out = tmp.path().join(name);
        let result = Process::new(bin("auvctl"))
            .args(["run", "--scheme", "lmpc", "--set", "scenario.ticks=5", "--out", out.to_str().unwrap()])
            .envs(env.iter().copied())
            .output()
            .unwrap();
        (out, result)
    };

    // $XDG_RUNTIME_DIR of this user, mode 0700: the roots go under $XDG_RUNTIME_DIR/auvmpc.
    let (out, result) = run("xdg", &env);
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert!(result.status.success(), "{stderr}");
    let runtime = xdg.join("auvmpc");
    let meta = fs::metadata(&runtime).unwrap();
    assert_eq!((meta.permissions().mode() & 0o777, meta.uid()), (0o700, nix::unistd::getuid().as_raw()));
    let domain = auvmpc::pipeline::client::domain_of_run(&out).unwrap();
    assert_eq!(domain.root_path().parent(), Some(runtime.as_path()));
    // Its first line names the domain and the root; stdout is the summary alone.
    let first = stderr.lines().next().unwrap_or_default();
    assert!(first.contains(&format!("iceoryx2 domain {}", domain.name())), "{first}");
    assert!(first.contains(&domain.root_path().display().to_string()), "{first}");
    assert!(String::from_utf8_lossy(&result.stdout).starts_with("lmpc with kf | seed 1 | 5 ticks"));
    assert!(!domain.root_path().exists(), "the run removed its domain");

    // A runtime directory open to the group is refused, with what and how to fix it.
    fs::set_permissions(&runtime, fs::Permissions::from_mode(0o750)).unwrap();
    let refused = tmp.path().join("refused");
    let args = ["run", "--scheme", "lmpc", "--out", refused.to_str().unwrap()];
    let message = refused_at_once(&args, &env, &refused, "mode 750");
    assert!(message.contains(&runtime.display().to_string()) && message.contains("chmod 700"), "{message}");

    // An XDG_RUNTIME_DIR that is not private (or not the user's) is not used at all.
    fs::set_permissions(&xdg, fs::Permissions::from_mode(0o755)).unwrap();
    let (out, result) = run("fallback", &env);
    assert!(result.status.success(), "{}", String::from_utf8_lossy(&result.stderr));
    let fallback = auvmpc::ipc::domain::fallback_runtime_dir(nix::unistd::getuid().as_raw());
    assert_eq!(auvmpc::pipeline::client::domain_of_run(&out).unwrap().root_path().parent(), Some(fallback.as_path()));
    fs::remove_dir_all(&xdg).unwrap();
}

#[test]
fn a_run_removes_global_mgmt_segments_that_no_domain_claims() {
    // What a node that could not be created leaves: only iceoryx2's 16-byte global_mgmt
    // segment, with no root. An old one goes; a young one (a run starting now) stays.
    let tmp = Leftovers::guard();
    let hash = "9204dd183d1c4d8e1ff592a30766ffa6765aa8b5";
    let segment = |tag: &str| {
        Path::new(auvmpc::ipc::domain::SHM_DIR)
            .join(format!("auv_{tag}{:x}_{hash}_node.0_10_0.global_mgmt", std::process::id()))
    };
    let (old, young) = (segment("zo"), segment("zy"));
    fs::write(&old, [0u8; 16]).unwrap();
    fs::write(&young, [0u8; 16]).unwrap();
    let long_ago = std::time::SystemTime::now() - Duration::from_secs(60);
    fs::File::options().write(true).open(&old).unwrap().set_modified(long_ago).unwrap();
    let out = tmp.path().join("run");
    let result = run_auvctl(&["run", "--scheme", "lmpc", "--set", "scenario.ticks=3", "--out", out.to_str().unwrap()]);
    assert!(result.status.success(), "{}", String::from_utf8_lossy(&result.stderr));
    assert!(!old.exists(), "the orphaned segment was removed");
    assert!(young.exists(), "a young segment may belong to a domain being created");
    fs::remove_file(&young).unwrap();
}

/// A system user for [`a_second_user_runs_a_loop_beside_the_first`], removed (with its
/// runtime directory) when dropped.
struct TestUser {
    name: &'static str,
    uid: u32,
}

impl TestUser {
    /// Creates `name` (or reuses it, if an interrupted test left it).
    fn create(name: &'static str) -> Self {
        let exists = Process::new("id").args(["-u", name]).output().is_ok_and(|o| o.status.success());
        if !exists {
            let created = Process::new("useradd")
                .args(["--system", "--no-create-home", "--shell", "/usr/sbin/nologin", name])
                .output()
                .expect("useradd runs");
            assert!(created.status.success(), "useradd: {}", String::from_utf8_lossy(&created.stderr));
        }
        let id = Process::new("id").args(["-u", name]).output().unwrap();
        let uid = String::from_utf8_lossy(&id.stdout).trim().parse().expect("a numeric uid");
        Self { name, uid }
    }
}

impl Drop for TestUser {
    fn drop(&mut self) {
        let _ = Process::new("userdel").arg(self.name).output();
        let _ = fs::remove_dir_all(auvmpc::ipc::domain::fallback_runtime_dir(self.uid));
    }
}

#[test]
fn a_second_user_runs_a_loop_beside_the_first() {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    if !nix::unistd::getuid().is_root() {
        eprintln!("skipped: creating a second user needs root (useradd, runuser); run the suite as root to check it");
        return;
    }
    let user = TestUser::create("auvmpc-second");
    // The second user reads a copy of the binaries and writes its own output directory;
    // the test directory becomes traversable (0711) for it, nothing else of ours readable.
    let tmp = Leftovers::guard();
    fs::set_permissions(tmp.path(), fs::Permissions::from_mode(0o711)).unwrap();
    let bin_dir = tmp.path().join("bin");
    fs::create_dir(&bin_dir).unwrap();
    for name in ["auvctl", "auv-plant", "auv-estimator", "auv-controller"] {
        fs::copy(bin(name), bin_dir.join(name)).unwrap();
        fs::set_permissions(bin_dir.join(name), fs::Permissions::from_mode(0o755)).unwrap();
    }
    fs::set_permissions(&bin_dir, fs::Permissions::from_mode(0o755)).unwrap();
    let theirs = tmp.path().join("second");
    fs::create_dir(&theirs).unwrap();
    std::os::unix::fs::chown(&theirs, Some(user.uid), None).unwrap();

    // Our loop runs in real time; theirs starts while it runs.
    let ours = tmp.path().join("first");
    let realtime = ["--clock", "realtime", "--period-ms", "50"];
    let mut first = spawn_auvctl(
        &[&["run", "--scheme", "lmpc", "--out", ours.to_str().unwrap(), "--set", "scenario.ticks=400"][..], &realtime]
            .concat(),
    );
    wait_for_lines(&ours.join("trajectory.csv"), 5, Duration::from_secs(30));
    let their_run = theirs.join("run");
    let mut command = Process::new("runuser");
    command.args(["-u", user.name, "--"]).arg(bin_dir.join("auvctl"));
    command.args(["run", "--scheme", "nmpc", "--set", "scenario.ticks=40", "--out", their_run.to_str().unwrap()]);
    command.args(realtime);
    let mut second = processes::Child::spawn(command);
    wait_for_lines(&their_run.join("trajectory.csv"), 5, Duration::from_secs(30));

    // Both loops live at once, each in its own runtime directory: 0700 and its user's.
    let our_domain = auvmpc::pipeline::client::domain_of_run(&ours).unwrap();
    let their_domain = auvmpc::pipeline::client::domain_of_run(&their_run).unwrap();
    assert!(our_domain.root_path().exists() && their_domain.root_path().exists(), "both loops run");
    let our_dir = our_domain.root_path().parent().unwrap().to_path_buf();
    let their_dir = their_domain.root_path().parent().unwrap().to_path_buf();
    assert_eq!(their_dir, auvmpc::ipc::domain::fallback_runtime_dir(user.uid));
    assert_ne!(our_dir, their_dir);
    for (dir, uid) in [(&our_dir, 0), (&their_dir, user.uid)] {
        let meta = fs::symlink_metadata(dir).unwrap();
        assert!(meta.is_dir());
        assert_eq!(meta.permissions().mode() & 0o777, 0o700, "{}", dir.display());
        assert_eq!(meta.uid(), uid, "{}", dir.display());
    }
    // Every shared-memory file of either loop is its user's alone (0600) — iceoryx2 makes its
    // global_mgmt segment 0666 for every user, and the loop's processes make it private — so
    // the second user cannot write into ours.
    let shm_files = |domain: &auvmpc::ipc::Domain| -> Vec<std::path::PathBuf> {
        fs::read_dir(auvmpc::ipc::domain::SHM_DIR)
            .unwrap()
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().starts_with(&domain.prefix()))
            .map(|e| e.path())
            .collect()
    };
    for (domain, uid) in [(&our_domain, 0), (&their_domain, user.uid)] {
        let files = shm_files(domain);
        assert!(files.iter().any(|f| f.to_string_lossy().ends_with(".global_mgmt")), "{files:?}");
        for file in &files {
            let meta = fs::metadata(file).unwrap();
            assert_eq!((meta.uid(), meta.permissions().mode() & 0o777), (uid, 0o600), "{}", file.display());
        }
    }
    let ours_mgmt = shm_files(&our_domain).into_iter().find(|f| f.to_string_lossy().ends_with(".global_mgmt")).unwrap();
    let before = fs::read(&ours_mgmt).unwrap();
    let overwrite = Process::new("runuser")
        .args(["-u", user.name, "--", "sh", "-c", "printf 'their bytes' > \"$0\""])
        .arg(&ours_mgmt)
        .output()
        .unwrap();
    assert!(!overwrite.status.success(), "the second user wrote into {}", ours_mgmt.display());
    assert_eq!(fs::read(&ours_mgmt).unwrap(), before);
    let listed = run_auvctl(&["controllers", "--run", ours.to_str().unwrap()]);
    assert!(listed.status.success(), "{}", String::from_utf8_lossy(&listed.stderr));
    assert_eq!(second.wait_timeout(Duration::from_secs(60)).code(), Some(0), "theirs: {}", second.stderr());
    first.signal(nix::sys::signal::Signal::SIGINT);

    assert_eq!(first.wait_timeout(Duration::from_secs(60)).code(), Some(130), "ours: {}", first.stderr());
    assert!(read_rows(&ours).len() > 5);
    assert_eq!(read_rows(&their_run).len(), 40);
    // Each run removed its own files, shared memory included.
    for domain in [&our_domain, &their_domain] {
        assert!(!domain.root_path().exists(), "{} left behind", domain.root_path().display());
        let prefix = domain.prefix();
        let left: Vec<_> = fs::read_dir(auvmpc::ipc::domain::SHM_DIR)
            .unwrap()
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
            .map(|e| e.file_name())
            .collect();
        assert!(left.is_empty(), "{prefix}: {left:?}");
    }
    drop(tmp);
    drop(user);
}

/// The three processes, each told only the plan file (and the controller its id), with this
/// test as their supervisor, give the same trajectory as `auvctl sim`: the plan is all a
/// process needs.
#[test]
fn processes_started_from_a_plan_file_alone_reproduce_the_lockstep_run() {
    use auvmpc::plan::{Clock, PLAN_FILE, RunPlan, RunRequest};
    let tmp = Leftovers::guard();
    let reference = tmp.path().join("sim");
    let sim = ["sim", "--scheme", "rnn", "--seed", "4", "--set", "scenario.ticks=40", "--out"];
    let out = run_auvctl(&[&sim[..], &[reference.to_str().unwrap()]].concat());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));

    let dir = tmp.path().join("by-hand");
    fs::create_dir_all(&dir).unwrap();
    let mut config = auvmpc::config::Config::default();
    config.scenario.ticks = 40;
    let request = RunRequest {
        scheme: Scheme::Rnn,
        noop: false,
        id: 1,
        seed: 4,
        out: dir.clone(),
        clock: Clock::LOCKSTEP,
        waiting: auvmpc::ipc::Waiting::Block,
        standbys: Vec::new(),
        swaps: Vec::new(),
        wait_for_readers: 0,
    };
    let plan = RunPlan::new(&config, &request).unwrap();
    plan.write(&dir.join(PLAN_FILE)).unwrap();
    let mut children = [
        processes::spawn_on_plan("auv-plant", &dir, &[]),
        processes::spawn_on_plan("auv-estimator", &dir, &[]),
        processes::spawn_on_plan("auv-controller", &dir, &["--id", "1"]),
    ];
    let services = Services::open(&plan.domain, "test-supervisor").unwrap();
    let orders = services.supervisor().unwrap().outbox().unwrap();
    let roles = [NodeStatus::PLANT, NodeStatus::ESTIMATOR, NodeStatus::CONTROLLER];
    processes::wait_until_ready(&plan.domain, &roles, Duration::from_secs(10));
    let order = auvmpc::ipc::Supervisor {
        layout_version: LAYOUT_VERSION,
        mode: auvmpc::ipc::Supervisor::RUN,
        active_id: 1,
        generation: 1,
        ticks: 40,
        ..auvmpc::ipc::Supervisor::default()
    };
    orders.send(order).unwrap();
    let plant_exit = children[0].wait_timeout(Duration::from_secs(30));
    assert_eq!(plant_exit.code(), Some(0), "{}", children[0].stderr());
    orders.send(auvmpc::ipc::Supervisor { mode: auvmpc::ipc::Supervisor::STOP, generation: 2, ..order }).unwrap();
    for child in &mut children[1..] {
        assert_eq!(child.wait_timeout(Duration::from_secs(10)).code(), Some(0), "{}", child.stderr());
    }
    assert_eq!(
        fs::read(dir.join("trajectory.csv")).unwrap(),
        fs::read(reference.join("trajectory.csv")).unwrap(),
        "byte-identical to auvctl sim"
    );
    drop((orders, services));
    let _ = plan.domain.remove_files();
}

#[test]
fn a_process_refuses_a_plan_it_cannot_use_with_exit_2() {
    let tmp = Leftovers::guard();
    let dir = tmp.path().join("plans");
    let plan = processes::plan_in(&dir, &Domain::unique(), Scheme::Lmpc, 1);
    let good = plan.to_toml();
    let path = dir.join(auvmpc::plan::PLAN_FILE);
    for (text, words) in [
        (good.replacen(&format!("version = {}", auvmpc::plan::PLAN_VERSION), "version = 99", 1), "its `version` is 99"),
        (good.replacen("seed = 1", "seed = 1\ncolour = \"red\"", 1), "unknown field `colour`"),
        (good.replacen("filter = \"kf\"", "filter = \"ukf\"", 1), "unknown variant `ukf`"),
        (good.replacen("ts = 0.2", "ts = -0.2", 1), "config.scenario.ts"),
        ("not toml at all [".to_owned(), "not a run plan"),
    ] {
        fs::write(&path, &text).unwrap();
        for (program, extra) in [("auv-plant", &[][..]), ("auv-estimator", &[]), ("auv-controller", &["--id", "1"])] {
            let out = Process::new(bin(program)).arg("--plan").arg(&path).args(extra).output().unwrap();
            let stderr = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.code(), Some(2), "{program}: {stderr}");
            assert!(stderr.contains(words), "{program}: {words:?} in {stderr}");
        }
    }
    let missing = Process::new(bin("auv-plant")).arg("--plan").arg(dir.join("none.toml")).output().unwrap();
    assert_eq!(missing.status.code(), Some(2), "{}", String::from_utf8_lossy(&missing.stderr));
}

#[test]
fn the_exp1_medians_quartiles_and_paired_p_values_equal_numpy_and_scipy_on_the_run_files() {
    // A reduced exp1 (one reading, three schemes, 8 seeds); the run files alone, read back
    // here, against NumPy's percentiles and SciPy's Wilcoxon test (tests/support/statistics_reference.py).
    let tmp = Leftovers::guard();
    let out = tmp.path().join("runs");
    let args = [
        "exp",
        "--config",
        "config/exp1.toml",
        "--out",
        out.to_str().unwrap(),
        "--quiet",
        "--set",
        "experiment.seeds=8",
        "--set",
        "scenario.ticks=40",
        "--set",
        "experiment.readings=[\"chapter_tuned\"]",
        "--set",
        "experiment.schemes=[\"lmpc\", \"nmpc\", \"rnn\"]",
    ];
    let result = Process::new(bin("auvctl")).args(args).current_dir(env!("CARGO_MANIFEST_DIR")).output().unwrap();
    assert!(result.status.success(), "{}", String::from_utf8_lossy(&result.stderr));
    let dir = latest(&out, "exp1");
    let summary: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    let report = fs::read_to_string(dir.join("report.md")).unwrap();
    let schemes = ["lmpc", "nmpc", "rnn"];
    let metric = |run: &serde_json::Value, key: &str| -> f64 {
        let m = &run["metrics"];
        match key {
            "jc_total" => m["control_cost_total"].as_f64().unwrap(),
            "mse_position" => m["tracking"]["mse"][0].as_f64().unwrap() + m["tracking"]["mse"][1].as_f64().unwrap(),
            _ => m["tracking"]["mse"][2].as_f64().unwrap(),
        }
    };
    let keys = ["jc_total", "mse_position", "mse_heading"];
    let runs: std::collections::BTreeMap<&str, Vec<serde_json::Value>> = schemes
        .iter()
        .map(|s| {
            let per_seed = (1..=8)
                .map(|seed| {
                    let path = dir.join(format!("runs/chapter_tuned-{s}-N9-Nu1-s{seed:03}/summary.json"));
                    serde_json::from_str(&fs::read_to_string(path).unwrap()).unwrap()
                })
                .collect();
            (*s, per_seed)
        })
        .collect();
    // The reference's input: each (scheme, metric)'s values, and each pair's differences with
    // the p-value method ours must have chosen (exact: no ties among |d|, n ≤ 50).
    let mut samples = Vec::new();
    let mut pairs = Vec::new();
    for s in schemes {
        for k in keys {
            samples.push(runs[s].iter().map(|r| metric(r, k)).collect::<Vec<f64>>());
        }
    }
    for k in keys {
        for (i, a) in schemes.iter().enumerate() {
            for b in &schemes[i + 1..] {
                let d: Vec<f64> = (0..8).map(|j| metric(&runs[a][j], k) - metric(&runs[b][j], k)).collect();
                let mut abs: Vec<f64> = d.iter().filter(|v| **v != 0.0).map(|v| v.abs()).collect();
                abs.sort_by(f64::total_cmp);
                let tied = abs.windows(2).any(|w| w[0] == w[1]);
                pairs.push((k, *a, *b, d, if tied { "approx" } else { "exact" }));
            }
        }
    }
    let input = tmp.path().join("reference.json");
    let wilcoxon: Vec<serde_json::Value> =
        pairs.iter().map(|(_, _, _, d, m)| serde_json::json!({"d": d, "method": m})).collect();
    fs::write(&input, serde_json::json!({"quantiles": samples, "wilcoxon": wilcoxon}).to_string()).unwrap();
    let venv = Process::new("scripts/py_venv.sh").current_dir(env!("CARGO_MANIFEST_DIR")).output().unwrap();
    assert!(venv.status.success(), "{}", String::from_utf8_lossy(&venv.stderr));
    let python = Path::new(env!("CARGO_MANIFEST_DIR")).join(String::from_utf8_lossy(&venv.stdout).trim());
    let output = Process::new(python)
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/support/statistics_reference.py"))
        .arg(&input)
        .output()
        .unwrap();
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let reference: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    // summary.json's robust fields: the same order statistics interpolated the same way (1e-13).
    let mut q = reference["quantiles"].as_array().unwrap().iter();
    for s in schemes {
        for k in keys {
            let want = q.next().unwrap();
            let robust = &summary["readings"]["chapter_tuned"]["schemes"][s]["robust"][k];
            assert_eq!(robust["n"], 8);
            for (field, i) in [("q1", 0), ("median", 1), ("q3", 2)] {
                let (got, w) = (robust[field].as_f64().unwrap(), want[i].as_f64().unwrap());
                assert!((got - w).abs() <= 1e-13 * w.abs().max(1e-300), "{s} {k} {field}: {got} vs NumPy {w}");
            }
            let (lo, hi) = (robust["ci95"][0].as_f64().unwrap(), robust["ci95"][1].as_f64().unwrap());
            assert!(lo <= robust["median"].as_f64().unwrap() && robust["median"].as_f64().unwrap() <= hi);
        }
    }
    // The report's paired rows: p as printed (4 significant digits) against SciPy's.
    for ((k, a, b, _, _), want) in pairs.iter().zip(reference["wilcoxon"].as_array().unwrap()) {
        let head = format!("| `chapter_tuned` | {k} | {a} | {b} | 8 |");
        let row = report.lines().find(|l| l.starts_with(&head)).unwrap_or_else(|| panic!("no row {head}"));
        let p: f64 = row.split('|').nth(7).unwrap().trim().parse().unwrap();
        let w = want["p"].as_f64().unwrap();
        assert!((p - w).abs() <= 5e-4 * w, "{row}: p vs SciPy {w}");
    }
}
