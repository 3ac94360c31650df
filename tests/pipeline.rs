//! The process pipeline, with the real binaries: it must add transport, not behaviour, and
//! fail safe. Each test uses its own temporary run directories and iceoryx2 domains, and
//! checks that none of its processes outlives it.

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
    let cases: [(&str, &[&str]); 5] = [("lmpc", &[]), ("nmpc", &[]), ("rnn", &[]), ("qp", &[]), ("rnn", &forced)];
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
        if !extra.is_empty() {
            let text = String::from_utf8(trajectory).unwrap();
            assert!(text.contains(",max_iterations+qp\n"), "the forced run exercises fallback 1");
            let later = text.contains("+shifted_plan\n") || text.contains("+brake\n");
            assert!(later, "the forced run exercises fallback 2 or 3");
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
fn a_realtime_run_keeps_its_cadence_without_misses() {
    // The chapter's tick and a generous deadline (150 ms against ~0.1 ms of work): this checks
    // that the realtime clock ticks on schedule and applies every command, not how fast the
    // machine is. (This VM stalls for 40+ ms a few times a minute; shorter deadlines miss.)
    let tmp = Leftovers::guard();
    for scheme in ["lmpc", "rnn"] {
        let run = tmp.path().join(scheme);
        let started = Instant::now();
        let out = run_auvctl(&[
            "run",
            "--scheme",
            scheme,
            "--out",
            run.to_str().unwrap(),
            "--clock",
            "realtime",
            "--period-ms",
            "200",
            "--deadline-ms",
            "150",
            "--set",
            "scenario.ticks=15",
        ]);
        let wall = started.elapsed();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let s = summary(&run);
        assert_eq!(s["pipeline"]["clock"], "realtime");
        assert_eq!(s["missed_ticks"], 0, "{scheme}: {s}");
        let ticking = s["pipeline"]["wall_time_s"].as_f64().unwrap();
        // 15 ticks on a 200 ms schedule: the last starts at 2.8 s.
        assert!((2.8..4.0).contains(&ticking), "{scheme}: 15 ticks took {ticking} s");
        assert!(wall >= Duration::from_millis(2800));
        assert_eq!(read_rows(&run).len(), 15);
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
    assert_eq!(status.code(), Some(1), "auvctl reports the stopped loop");
    let stderr = auvctl.stderr();
    assert!(stderr.contains("no command from controller 1 for 3 consecutive ticks"), "{stderr}");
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

fn spawn_alone(program: &str, domain: &Domain, dir: &Path, extra: &[&str]) -> processes::Child {
    let mut cmd = Process::new(bin(program));
    cmd.args(["--domain", domain.name(), "--run-dir", dir.to_str().unwrap()]).args(extra);
    processes::Child::spawn(cmd)
}

#[test]
fn sigterm_and_sigint_make_every_process_flush_and_exit_0() {
    use nix::sys::signal::Signal;
    let tmp = Leftovers::guard();
    for signal in [Signal::SIGTERM, Signal::SIGINT] {
        for (program, extra) in [
            ("auv-plant", vec![]),
            ("auv-estimator", vec!["--filter", "ekf"]),
            ("auv-controller", vec!["--scheme", "rnn", "--id", "4"]),
        ] {
            let domain = Domain::unique();
            let dir = tmp.path().join(format!("{program}-{signal:?}"));
            let mut child = spawn_alone(program, &domain, &dir, &extra);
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
    let toml = fs::read_to_string(first.join("config/iceoryx2.toml")).unwrap();
    let prefix = toml.lines().find_map(|l| l.strip_prefix("prefix = \"")).unwrap().trim_end_matches('"').to_owned();
    let domain_name = prefix.trim_start_matches("auv_").trim_end_matches('_').to_owned();
    auvctl.signal(nix::sys::signal::Signal::SIGKILL);
    auvctl.wait_timeout(Duration::from_secs(5));
    // Its children notice that their parent is gone and exit.
    let deadline = Instant::now() + Duration::from_secs(10);
    while !processes::pids_mentioning(&first).is_empty() {
        assert!(Instant::now() < deadline, "orphaned pipeline processes did not exit");
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(Path::new(&format!("/tmp/auvmpc/{domain_name}")).exists(), "the killed run left its domain behind");
    std::thread::sleep(auvmpc::pipeline::supervisor::STALE_AFTER);
    let second = tmp.path().join("second");
    let out = run_auvctl(&["run", "--scheme", "rnn", "--out", second.to_str().unwrap(), "--set", "scenario.ticks=20"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(!Path::new(&format!("/tmp/auvmpc/{domain_name}")).exists(), "the dead run's domain was cleaned");
    let leftover_shm =
        fs::read_dir("/dev/shm").unwrap().flatten().any(|e| e.file_name().to_string_lossy().starts_with(&prefix));
    assert!(!leftover_shm, "no shared memory of the dead run remains");
}

#[test]
fn invalid_and_unexpected_commands_are_rejected_and_never_applied() {
    // This test is the controller: for every estimate it sends a NaN command, one for a
    // future tick, one from an unknown id, then the valid one. Only the valid one may act.
    let tmp = Leftovers::guard();
    let domain = Domain::unique();
    let dir = tmp.path().join("run");
    fs::create_dir_all(&dir).unwrap();
    let config = auvmpc::config::Config::default();
    fs::write(dir.join("config.toml"), toml::to_string(&config).unwrap()).unwrap();
    let config_arg = dir.join("config.toml");
    let config_arg = config_arg.to_str().unwrap();
    let mut plant =
        spawn_alone("auv-plant", &domain, &dir, &["--config", config_arg, "--seed", "3", "--timeout-ms", "2000"]);
    let mut estimator =
        spawn_alone("auv-estimator", &domain, &dir, &["--config", config_arg, "--seed", "3", "--filter", "ekf"]);
    let services = Services::open(&domain, "fake-controller").unwrap();
    let estimates = services.estimate.inbox().unwrap();
    let commands = services.command.outbox().unwrap();
    let orders = services.supervisor.outbox().unwrap();
    processes::wait_until_ready(&domain, &[NodeStatus::PLANT, NodeStatus::ESTIMATOR], Duration::from_secs(10));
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
            padding: 0,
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
            let input = auvmpc::control::ControlInput {
                tick: e.tick,
                estimate: e.estimate.into(),
                reference: e.reference.into(),
                applied_previous: e.applied_previous.into(),
            };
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
            padding: 0,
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
    out.insert("jc".into(), serde_json::json!(jc));
    serde_json::Value::Object(out)
}

fn latest(root: &Path, name: &str) -> std::path::PathBuf {
    fs::canonicalize(root.join(name).join("latest")).unwrap()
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
    for scheme in ["lmpc", "nmpc", "rnn", "qp"] {
        let s = &summary["schemes"][scheme];
        assert_eq!(s["seeds"], 2);
        let per_run: Vec<serde_json::Value> = (1..=2)
            .map(|seed| {
                csv_metrics(&dir.join(format!("runs/{scheme}-N9-Nu1-s{seed:03}")), reference, config.scenario.ts)
            })
            .collect();
        for key in ["mse_est", "mse_track", "ess_est", "ess_track", "jt_est", "jt_track", "jc"] {
            for i in 0..3 {
                let values: Vec<f64> = per_run.iter().map(|m| m[key][i].as_f64().unwrap()).collect();
                let (mean, std) = auvmpc::report::experiment::mean_std(&values);
                let reported = s[key][i].as_f64().unwrap();
                // Same arithmetic in another order: agreement to 1e-12 relative.
                assert!(
                    (reported - mean).abs() <= 1e-12 * mean.abs().max(1e-300),
                    "{scheme} {key}[{i}]: {reported} vs {mean}"
                );
                let std_reported = s[format!("{key}_std")][i].as_f64().unwrap();
                assert!((std_reported - std).abs() <= 1e-9 * std.abs().max(1e-300), "{scheme} {key}_std[{i}]");
                if key != "jc" {
                    let cell = auvmpc::report::experiment::shown(reported, std_reported);
                    assert!(report.contains(&cell), "{scheme} {key}[{i}]: report.md lacks {cell}");
                }
            }
        }
        // Runtime: merged HDR histogram over both seeds' ticks; its median agrees with the
        // exact timing.csv median to the histogram's 3 significant digits.
        let runtime = &s["runtime_us"];
        let mut exact: Vec<u64> = Vec::new();
        for seed in 1..=2 {
            let timing = fs::read_to_string(dir.join(format!("runs/{scheme}-N9-Nu1-s{seed:03}/timing.csv"))).unwrap();
            exact.extend(timing.lines().skip(1).map(|l| l.split(',').nth(2).unwrap().parse::<u64>().unwrap()));
        }
        exact.sort_unstable();
        let exact_p50 = exact[(exact.len() as f64 * 0.5).ceil() as usize - 1] as f64 / 1e3;
        let p50 = runtime["p50"].as_f64().unwrap();
        assert!((p50 - exact_p50).abs() <= 2e-3 * exact_p50 + 1e-3, "{scheme}: HDR p50 {p50} vs exact {exact_p50}");
        let (merged, runs) =
            read_interval_log(&fs::read(dir.join(format!("latency/{scheme}.compute.hlog"))).unwrap()).unwrap();
        assert_eq!((merged.len(), runs), (60, 2), "{scheme}: merged histogram of 2 × 30 ticks");
    }
    for figure in ["positions", "inputs", "velocities", "estimation_errors", "latency"] {
        let svg = fs::read_to_string(dir.join(format!("figures/{figure}.svg"))).unwrap();
        assert!(svg.starts_with("<svg") && svg.contains("</svg>"), "{figure}.svg");
        assert!(report.contains(&format!("figures/{figure}.svg")), "report links {figure}");
    }
    for table in ["Table 3.2", "Table 3.3", "Table 3.4", "Table 3.5", "Table 3.6", "How to recompute"] {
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
    ]);
    let runs = out.join("exp1/latest/runs");
    let deadline = Instant::now() + Duration::from_secs(60);
    while fs::read_dir(&runs)
        .map(|d| d.flatten().filter(|e| e.path().join("summary.json").exists()).count())
        .unwrap_or(0)
        < 3
    {
        assert!(Instant::now() < deadline, "no runs finished");
        std::thread::sleep(Duration::from_millis(20));
    }
    exp.signal(nix::sys::signal::Signal::SIGINT);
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

    let resumed = Process::new(bin("auvctl"))
        .args([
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
            "--resume",
            dir.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(resumed.status.success(), "{}", String::from_utf8_lossy(&resumed.stderr));
    let summary: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    for scheme in ["lmpc", "nmpc", "rnn", "qp"] {
        assert_eq!(summary["schemes"][scheme]["seeds"], 8);
    }
    for (entry, bytes) in finished.iter().zip(kept) {
        assert_eq!(fs::read(entry.path().join("trajectory.csv")).unwrap(), bytes, "finished runs are kept, not rerun");
    }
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
