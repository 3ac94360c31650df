//! A loop that never fails silently, with the real binaries: signals that are not a stop do
//! not stop anything, every death is noticed and named, exit codes say what happened, and a
//! run directory belongs to one run at a time.
//!
//! The realtime tests here run at 100 ms (deadline 90 ms), not faster: they assert that every
//! missed tick lies inside a pause the test made, and this shared VM stalls a process for
//! 10–40 ms several times a minute, which would make misses at a 20 ms period that no pause
//! explains. The chaos test, which only counts ticks, runs at 20 ms.
#![allow(clippy::disallowed_methods)] // tests and benches time things with the clock itself

#[path = "support/processes.rs"]
mod processes;

use auvmpc::record::run_log::{RunLog, read_run_log};
use nix::sys::signal::{Signal, kill, killpg};
use nix::unistd::Pid;
use processes::{
    Child, Leftovers, find_pid, run_auvctl, spawn_auvctl, spawn_auvctl_job, wait_for_lines, zombie_children,
};
use std::fs;
use std::path::Path;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

fn now_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).unwrap().as_nanos() as u64
}

fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

fn run_log(dir: &Path) -> RunLog {
    read_run_log(&fs::read(dir.join("run.log")).unwrap()).unwrap()
}

fn signal(pid: i32, signal: Signal) {
    kill(Pid::from_raw(pid), signal).unwrap_or_else(|e| panic!("{signal:?} to {pid}: {e}"));
}

/// The pids of a running loop's processes, by name.
fn loop_pids(run: &Path, controllers: &[u32]) -> Vec<(String, i32)> {
    let mut pids = vec![
        ("auv-plant".to_owned(), find_pid(run, "auv-plant").expect("the plant runs")),
        ("auv-estimator".to_owned(), find_pid(run, "auv-estimator").expect("the estimator runs")),
    ];
    for id in controllers {
        let needle = format!("--id {id} ");
        let pid = processes::pids_mentioning(run)
            .into_iter()
            .find(|(_, cmd)| cmd.contains("auv-controller") && cmd.contains(&needle))
            .map(|(pid, _)| pid)
            .expect("the controller runs");
        pids.push((format!("auv-controller {id}"), pid));
    }
    pids
}

/// Every tick 0…K−1 is in the run log once, in order; each is applied (by a controller) or
/// missed (τ held, controller 0), never both; the counts agree with summary.json.
fn assert_every_tick_accounted(run: &Path, ticks: u64) -> RunLog {
    let log = run_log(run);
    let s = summary(run);
    assert_eq!(log.truncated_bytes, 0);
    assert_eq!(log.ticks.len() as u64, ticks, "every tick is in run.log");
    for (k, t) in log.ticks.iter().enumerate() {
        assert_eq!(t.tick, k as u64, "ticks in order, none twice");
        assert_eq!(t.missed, t.controller == 0, "tick {k}: applied by a controller, or missed and held");
        assert!(!t.lost || t.missed, "a lost tick is a missed one");
    }
    let missed = log.ticks.iter().filter(|t| t.missed).count() as u64;
    let lost = log.ticks.iter().filter(|t| t.lost).count() as u64;
    assert_eq!(s["ticks"], ticks);
    assert_eq!(s["missed_ticks"], missed, "{s}");
    assert_eq!(s["pipeline"]["lost_ticks"], lost, "{s}");
    let covered = s["pipeline"]["covered_ticks"].as_u64().unwrap();
    assert!(covered <= ticks - missed);
    log
}

/// No controller or process exited during the run (the supervisor logs every exit it sees).
fn assert_no_process_lost(run: &Path) {
    let events = fs::read_to_string(run.join("events.jsonl")).unwrap();
    assert!(!events.contains("_exited"), "a process exited during the run:\n{events}");
    for log in ["auv-plant", "auv-estimator", "auv-controller-1"] {
        let text = fs::read_to_string(run.join(format!("logs/{log}.log"))).unwrap();
        assert!(text.contains("exiting"), "{log} logs why it exits:\n{text}");
        assert!(!text.contains('\u{1b}'), "{log}'s log has no ANSI escapes:\n{text}");
    }
}

#[test]
fn a_realtime_loop_rides_out_usr1_pauses_and_a_suspended_job() {
    let tmp = Leftovers::guard();
    let run = tmp.path().join("run");
    let ticks = 110u64;
    let (period_ms, deadline_ms) = (100u64, 90u64);
    let mut auvctl = spawn_auvctl_job(&[
        "run",
        "--scheme",
        "lmpc",
        "--standby",
        "nmpc:2",
        "--clock",
        "realtime",
        "--period-ms",
        &period_ms.to_string(),
        "--deadline-ms",
        &deadline_ms.to_string(),
        "--set",
        &format!("scenario.ticks={ticks}"),
        "--out",
        run.to_str().unwrap(),
    ]);
    wait_for_lines(&run.join("trajectory.csv"), 5, Duration::from_secs(30));
    let pids = loop_pids(&run, &[1, 2]);

    // SIGUSR1 writes each process's .hgrm now, and nothing else happens.
    let hgrm = |name: &str| match name {
        "auv-plant" => "plant.loop.hgrm".to_owned(),
        "auv-estimator" => "estimator.hgrm".to_owned(),
        other => format!("controller-{}.compute.hgrm", other.trim_start_matches("auv-controller ")),
    };
    for (name, pid) in &pids {
        let file = run.join("latency").join(hgrm(name));
        assert!(!file.exists(), "{} is written at exit or on SIGUSR1 only", file.display());
        signal(*pid, Signal::SIGUSR1);
        let limit = Instant::now() + Duration::from_secs(3);
        while !file.exists() {
            assert!(Instant::now() < limit, "{name} did not write {} on SIGUSR1", file.display());
            std::thread::sleep(Duration::from_millis(10));
        }
    }
    signal(auvctl.pid(), Signal::SIGUSR1);

    // SIGSTOP … SIGCONT of each process, 50–500 ms; then Ctrl-Z and `fg` of the whole job.
    let mut pauses: Vec<(u64, u64)> = Vec::new();
    let mut targets: Vec<(i32, u64)> = pids.iter().map(|(_, pid)| *pid).zip([500, 200, 50, 300]).collect();
    targets.push((auvctl.pid(), 400));
    for (pid, ms) in targets {
        std::thread::sleep(Duration::from_millis(300));
        let start = now_ns();
        signal(pid, Signal::SIGSTOP);
        std::thread::sleep(Duration::from_millis(ms));
        signal(pid, Signal::SIGCONT);
        pauses.push((start, now_ns()));
    }
    std::thread::sleep(Duration::from_millis(300));
    let job = Pid::from_raw(auvctl.pid());
    let start = now_ns();
    killpg(job, Signal::SIGTSTP).unwrap();
    std::thread::sleep(Duration::from_millis(400));
    killpg(job, Signal::SIGCONT).unwrap();
    pauses.push((start, now_ns()));

    let status = auvctl.wait_timeout(Duration::from_secs(60));
    assert_eq!(status.code(), Some(0), "{}", auvctl.stderr());
    assert_no_process_lost(&run);
    let log = assert_every_tick_accounted(&run, ticks);
    // A tick misses only if its deadline fell inside a pause: it was published at most a
    // deadline before the pause began, and at most a period after it ended (the loop needs
    // a moment to catch up on a backlog).
    let (period, deadline) = (period_ms * 1_000_000, deadline_ms * 1_000_000);
    for t in log.ticks.iter().filter(|t| t.missed) {
        let inside = pauses.iter().any(|&(a, b)| t.published_ns + deadline >= a && t.published_ns <= b + period);
        assert!(
            inside,
            "tick {} missed outside every pause (published at {}; pauses {pauses:?})",
            t.tick, t.published_ns
        );
    }
    for (name, _) in &pids {
        assert!(run.join("latency").join(hgrm(name)).exists());
    }
}

#[test]
fn a_chaos_of_signals_loses_no_process_and_no_tick() {
    use rand::{RngExt, SeedableRng};
    let tmp = Leftovers::guard();
    let run = tmp.path().join("run");
    let ticks = 500u64; // 10 s at 20 ms
    let mut auvctl = spawn_auvctl(&[
        "run",
        "--scheme",
        "rnn",
        "--standby",
        "lmpc:2",
        "--clock",
        "realtime",
        "--period-ms",
        "20",
        "--set",
        &format!("scenario.ticks={ticks}"),
        "--out",
        run.to_str().unwrap(),
    ]);
    wait_for_lines(&run.join("trajectory.csv"), 5, Duration::from_secs(30));
    let mut targets = loop_pids(&run, &[1, 2]);
    targets.push(("auvctl".into(), auvctl.pid()));
    // A fixed seed: a failure names the signal sequence that caused it.
    let seed = 9;
    let mut rng = auvmpc::rng::SimRng::seed_from_u64(seed);
    let mut sent = Vec::new();
    while auvctl.try_status().is_none() && sent.len() < 40 {
        std::thread::sleep(Duration::from_millis(rng.random_range(200..400)));
        let (name, pid) = &targets[rng.random_range(0..targets.len())];
        if rng.random_bool(0.5) {
            let _ = kill(Pid::from_raw(*pid), Signal::SIGUSR1);
            sent.push(format!("SIGUSR1 → {name}"));
        } else {
            let ms = rng.random_range(1..=100);
            let _ = kill(Pid::from_raw(*pid), Signal::SIGSTOP);
            std::thread::sleep(Duration::from_millis(ms));
            let _ = kill(Pid::from_raw(*pid), Signal::SIGCONT);
            sent.push(format!("SIGSTOP {ms} ms → {name}"));
        }
    }
    let status = auvctl.wait_timeout(Duration::from_secs(60));
    assert_eq!(status.code(), Some(0), "seed {seed}, {sent:?}: {}", auvctl.stderr());
    assert!(sent.len() >= 20, "{sent:?}");
    assert_no_process_lost(&run);
    assert_every_tick_accounted(&run, ticks);
}

/// How long a dead child may stay a zombie: a bound on "reaped at all while the loop is
/// stopping", not a speed (the supervisor looks every 50 ms; the machine is shared).
const REAPED_WITHIN: Duration = Duration::from_secs(5);

/// Watches `auvctl`'s children until it exits: none may stay a zombie (exited, not reaped)
/// for more than `grace`. Returns the exit status and how long after `since` it came.
fn wait_reaping(auvctl: &mut Child, since: Instant, grace: Duration) -> (std::process::ExitStatus, Duration) {
    let mut seen: Vec<(i32, Instant)> = Vec::new();
    let limit = Instant::now() + Duration::from_secs(30);
    loop {
        if let Some(status) = auvctl.try_status() {
            return (status, since.elapsed());
        }
        for pid in zombie_children(auvctl.pid()) {
            match seen.iter().find(|(p, _)| *p == pid) {
                Some((_, first)) => assert!(first.elapsed() < grace, "child {pid} stayed a zombie for {grace:?}"),
                None => seen.push((pid, Instant::now())),
            }
        }
        assert!(Instant::now() < limit, "auvctl did not exit: {}", auvctl.stderr());
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn a_killed_estimator_stops_the_loop_with_exit_4_naming_it_and_is_reaped_at_once() {
    let tmp = Leftovers::guard();
    for clock in ["lockstep", "realtime"] {
        let run = tmp.path().join(clock);
        let mut args = vec!["run", "--scheme", "nmpc", "--standby", "lmpc:2", "--clock", clock, "--out"];
        args.push(run.to_str().unwrap());
        args.extend(["--set", "scenario.ticks=100000"]);
        if clock == "realtime" {
            args.extend(["--period-ms", "20"]);
        }
        let mut auvctl = spawn_auvctl(&args);
        wait_for_lines(&run.join("trajectory.csv"), 30, Duration::from_secs(30));
        let estimator = find_pid(&run, "auv-estimator").unwrap();
        signal(estimator, Signal::SIGKILL);
        let (status, took) = wait_reaping(&mut auvctl, Instant::now(), REAPED_WITHIN);
        let stderr = auvctl.stderr();
        assert_eq!(status.code(), Some(4), "{clock}: {stderr}");
        assert!(stderr.contains(&format!("auv-estimator (pid {estimator}) was killed by SIGKILL")), "{stderr}");
        eprintln!("{clock}: exit 4 {took:?} after the SIGKILL");
        let events = fs::read_to_string(run.join("events.jsonl")).unwrap();
        assert!(events.contains("\"process_exited\"") && events.contains("auv-estimator"), "{events}");
        // Every tick the plant completed is on disk.
        let rows = fs::read_to_string(run.join("trajectory.csv")).unwrap().lines().count() as u64 - 1;
        assert_eq!(run_log(&run).ticks.len() as u64, rows);
    }
}

#[test]
fn a_realtime_loop_without_a_controller_stops_with_exit_3() {
    let tmp = Leftovers::guard();
    let run = tmp.path().join("run");
    let mut auvctl = spawn_auvctl(&[
        "run",
        "--scheme",
        "lmpc",
        "--clock",
        "realtime",
        "--period-ms",
        "20",
        "--max-misses",
        "10",
        "--set",
        "scenario.ticks=100000",
        "--out",
        run.to_str().unwrap(),
    ]);
    wait_for_lines(&run.join("trajectory.csv"), 30, Duration::from_secs(30));
    let controller = find_pid(&run, "auv-controller").unwrap();
    signal(controller, Signal::SIGKILL);
    let (status, _) = wait_reaping(&mut auvctl, Instant::now(), REAPED_WITHIN);
    let stderr = auvctl.stderr();
    assert_eq!(status.code(), Some(3), "{stderr}");
    assert!(stderr.contains("no command from controller 1 for 10 consecutive ticks"), "{stderr}");
    assert!(stderr.contains(&format!("pid {controller}) was killed by SIGKILL")), "{stderr}");
    let log = run_log(&run);
    let rows = fs::read_to_string(run.join("trajectory.csv")).unwrap().lines().count() - 1;
    assert_eq!(log.ticks.len(), rows, "every completed tick is on disk");
    assert!(log.ticks.iter().rev().take(10).all(|t| t.missed), "the last ten ticks held τ");
}

/// The estimator paused (SIGSTOP, held until the loop ends): the commands stop because the
/// estimates did, and the message names the estimator, not the controller that had nothing
/// to answer.
#[test]
fn a_loop_whose_estimator_stops_names_the_estimator() {
    let tmp = Leftovers::guard();
    for clock in ["realtime", "lockstep"] {
        let run = tmp.path().join(clock);
        let mut args = vec!["run", "--scheme", "lmpc", "--clock", clock, "--max-misses", "5"];
        args.extend(["--set", "scenario.ticks=100000", "--out", run.to_str().unwrap()]);
        if clock == "realtime" {
            args.extend(["--period-ms", "20"]);
        } else {
            args.extend(["--timeout-ms", "100"]);
        }
        let mut auvctl = spawn_auvctl(&args);
        wait_for_lines(&run.join("trajectory.csv"), 10, Duration::from_secs(30));
        let estimator = find_pid(&run, "auv-estimator").unwrap();
        signal(estimator, Signal::SIGSTOP);
        let status = auvctl.wait_timeout(Duration::from_secs(60));
        let _ = kill(Pid::from_raw(estimator), Signal::SIGCONT);
        let stderr = auvctl.stderr();
        assert_eq!(status.code(), Some(3), "{clock}: {stderr}");
        assert!(
            stderr.contains("no estimate from the estimator for 5 consecutive ticks")
                && stderr.contains("so controller 1 had nothing to answer"),
            "{clock}: {stderr}"
        );
        let plant: serde_json::Value =
            serde_json::from_str(&fs::read_to_string(run.join("plant.json")).unwrap()).unwrap();
        assert_eq!(plant["outcome"]["estimator_silent"], true, "{clock}: {plant}");
    }
}

/// Fills `path`'s file system: writes until it is refused for want of space.
fn fill(path: &Path) {
    use std::io::Write;
    let mut file = fs::File::create(path).unwrap();
    for chunk in [1 << 20, 4 << 10, 1] {
        let bytes = vec![0u8; chunk];
        while file.write_all(&bytes).is_ok() {}
    }
}

/// A small tmpfs, unmounted on drop.
struct Tmpfs(std::path::PathBuf);

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount").arg("-l").arg(&self.0).status();
    }
}

/// A disk that fills in the middle of a run: the loop stops (exit 4) naming the cause — a
/// full disk, the file, os error 28 — in auvctl's message and in the dying process's log (its
/// reserve made room for it), events.jsonl still parses and records the exit, and
/// trajectory.csv holds whole rows only.
#[test]
fn a_disk_that_fills_mid_run_is_named_and_leaves_whole_rows() {
    if !nix::unistd::getuid().is_root() {
        eprintln!("skipped: mounting a small tmpfs needs root; run the suite as root to check a full disk");
        return;
    }
    let tmp = Leftovers::guard();
    let mnt = tmp.path().join("small");
    fs::create_dir(&mnt).unwrap();
    let mounted =
        std::process::Command::new("mount").args(["-t", "tmpfs", "-o", "size=256m", "tmpfs"]).arg(&mnt).status();
    if !mounted.is_ok_and(|s| s.success()) {
        eprintln!("skipped: cannot mount a tmpfs here (a container without CAP_SYS_ADMIN?)");
        return;
    }
    let _unmount = Tmpfs(mnt.clone());
    let run = mnt.join("run");
    let mut auvctl =
        spawn_auvctl(&["run", "--scheme", "lmpc", "--set", "scenario.ticks=200000", "--out", run.to_str().unwrap()]);
    wait_for_lines(&run.join("trajectory.csv"), 20, Duration::from_secs(30));
    // The plant paused while the disk fills, so that the fill, not the run's end, comes first.
    let plant = find_pid(&run, "auv-plant").unwrap();
    signal(plant, Signal::SIGSTOP);
    fill(&mnt.join("filler"));
    signal(plant, Signal::SIGCONT);
    let status = auvctl.wait_timeout(Duration::from_secs(60));
    let stderr = auvctl.stderr();
    assert_eq!(status.code(), Some(4), "{stderr}");
    assert!(stderr.contains("disk full writing ") && stderr.contains("(os error 28)"), "{stderr}");
    assert!(stderr.contains(run.to_str().unwrap()), "the file is named: {stderr}");
    let logs: String = fs::read_dir(run.join("logs"))
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().ends_with(".log"))
        .map(|e| fs::read_to_string(e.path()).unwrap())
        .collect();
    assert!(logs.contains("disk full writing"), "the dying process logged why: {logs}");
    let events = auvmpc::record::events::read_events(&run.join("events.jsonl")).unwrap();
    let last = events.last().unwrap();
    assert!(last.event == "loop_ended" && last.id == 4 && last.detail.contains("disk full writing"), "{events:?}");
    let text = fs::read_to_string(run.join("trajectory.csv")).unwrap();
    assert!(text.ends_with('\n'), "trajectory.csv ends in a whole row");
    let rows = auvmpc::record::read_trajectory(text.as_bytes()).unwrap();
    assert!(rows.len() >= 20, "{} rows", rows.len());
    fs::remove_file(mnt.join("filler")).unwrap();
}

#[test]
fn a_diverging_plant_exits_4_and_keeps_every_finite_tick() {
    let tmp = Leftovers::guard();
    // The controllers' model a thousand times heavier than the vehicle and thrusters at the
    // 10⁶ bound, all within the bounds: every command is a thousand times too strong, the yaw
    // rate grows until the plant's RK4 is unstable (tick 8 with truth feedback). (A far
    // set-point no longer does it: the fallback chain brakes the vehicle.)
    let far = ["--set", "plant.tau_max=[1e6, 1e6, 1e6]", "--set", "plant.tau_min=[-1e6, -1e6, -1e6]"];
    let far = [&far[..], &["--set", "model.mass=[25800.0, 33800.0, 2760.0]"]].concat();
    let truth = ["--set", "estimator.filter=truth"];
    let sim = tmp.path().join("sim");
    let out = run_auvctl(&[&["sim", "--scheme", "lmpc", "--out", sim.to_str().unwrap()], &far[..], &truth].concat());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(4), "{stderr}");
    assert!(stderr.contains("plant state diverged at tick"), "{stderr}");
    let rows = fs::read_to_string(sim.join("trajectory.csv")).unwrap();
    assert!(rows.lines().count() > 2 && !rows.contains("NaN"), "the rows up to the divergence are on disk, finite");
    assert!(!sim.join("summary.json").exists(), "no summary of a failed run");

    let run = tmp.path().join("run");
    let out = run_auvctl(&[&["run", "--scheme", "lmpc", "--out", run.to_str().unwrap()], &far[..], &truth].concat());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(4), "{stderr}");
    assert!(stderr.contains("plant state diverged at tick"), "{stderr}");
    let plant: serde_json::Value = serde_json::from_str(&fs::read_to_string(run.join("plant.json")).unwrap()).unwrap();
    assert_eq!(plant["outcome"]["kind"], "diverged", "{plant}");
    assert_eq!(fs::read_to_string(run.join("trajectory.csv")).unwrap(), rows, "the pipeline diverges where sim does");
}

#[test]
fn an_estimator_whose_estimate_diverges_stops_with_exit_4_instead_of_publishing_it() {
    use auvmpc::ipc::{Domain, LAYOUT_VERSION, NodeStatus, PlantState, Services};
    // This test is the plant: a state within every validity check (finite numbers) but so
    // large that the filter's arithmetic overflows.
    let tmp = Leftovers::guard();
    let domain = Domain::unique();
    let dir = tmp.path().join("estimator");
    processes::plan_in(&dir, &domain, auvmpc::control::Scheme::Nmpc, 1);
    let mut estimator = processes::spawn_on_plan("auv-estimator", &dir, &[]);
    let services = Services::open(&domain, "fake-plant").unwrap();
    let states = services.plant_state().unwrap().outbox().unwrap();
    let estimates = services.estimate().unwrap().inbox().unwrap();
    let orders = services.supervisor().unwrap().outbox().unwrap();
    processes::wait_until_ready(&domain, &[NodeStatus::ESTIMATOR], Duration::from_secs(10));
    // As the supervisor (the plan's `orders_from` is this process): this process is the plant.
    let order = auvmpc::ipc::Supervisor {
        layout_version: LAYOUT_VERSION,
        registry: 1,
        plant_pid: std::process::id(),
        ..auvmpc::ipc::Supervisor::default()
    };
    orders.send(order).unwrap();
    let huge = 1e300;
    for tick in 0..3 {
        let state = [huge * (tick as f64 + 1.0), -huge, 1.0, huge, huge, 1.0];
        let sample = PlantState { layout_version: LAYOUT_VERSION, tick, state, ..PlantState::default() };
        if states.send(sample).is_err() || estimator.try_status().is_some() {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let status = estimator.wait_timeout(Duration::from_secs(10));
    let stderr = estimator.stderr();
    assert_eq!(status.code(), Some(4), "{stderr}");
    assert!(stderr.contains("the estimate diverged at tick"), "{stderr}");
    let mut published = Vec::new();
    estimates.drain(|_, e| published.push(e)).unwrap();
    assert!(published.iter().all(|e| e.estimate.iter().all(|v| v.is_finite())), "no non-finite estimate was published");
    drop((states, estimates, orders, services));
    let _ = domain.remove_files();
}

#[test]
fn one_directory_holds_one_run_at_a_time() {
    let tmp = Leftovers::guard();
    let reference = tmp.path().join("reference");
    let out = run_auvctl(&[
        "sim",
        "--scheme",
        "lmpc",
        "--seed",
        "4",
        "--set",
        "scenario.ticks=60",
        "--out",
        reference.to_str().unwrap(),
    ]);
    assert!(out.status.success());
    let expected = fs::read(reference.join("trajectory.csv")).unwrap();
    for attempt in 0..20 {
        let dir = tmp.path().join(format!("race-{attempt}"));
        let args =
            ["run", "--scheme", "lmpc", "--seed", "4", "--set", "scenario.ticks=60", "--out", dir.to_str().unwrap()];
        let mut first = spawn_auvctl(&args);
        let mut second = spawn_auvctl(&args);
        let codes =
            [first.wait_timeout(Duration::from_secs(30)).code(), second.wait_timeout(Duration::from_secs(30)).code()];
        let refused = if codes == [Some(0), Some(2)] { &second } else { &first };
        assert!(
            codes == [Some(0), Some(2)] || codes == [Some(2), Some(0)],
            "attempt {attempt}: {codes:?}: {} / {}",
            first.stderr(),
            second.stderr()
        );
        let message = refused.stderr();
        assert!(message.contains("in use by another run (pid") || message.contains("not empty"), "{message}");
        assert_eq!(
            fs::read(dir.join("trajectory.csv")).unwrap(),
            expected,
            "attempt {attempt}: the run's files are its own"
        );
    }

    // --force into a live run's directory is refused too, and the live run is untouched. The
    // run is held live (not made long: a long lockstep run's length depends on the machine's
    // load) by waiting for an outside reader, which this test attaches once it is done.
    let reference = tmp.path().join("held-reference");
    let ticks = "scenario.ticks=50";
    assert!(
        run_auvctl(&["sim", "--scheme", "lmpc", "--set", ticks, "--out", reference.to_str().unwrap()]).status.success()
    );
    let live = tmp.path().join("live");
    let held = ["run", "--scheme", "lmpc", "--set", ticks, "--wait-for-readers", "1", "--out", live.to_str().unwrap()];
    let mut running = spawn_auvctl(&held);
    let domain = processes::wait_for_domain(&live, &running, Duration::from_secs(30));
    for args in [
        vec!["run", "--scheme", "rnn", "--force", "--out", live.to_str().unwrap()],
        vec!["sim", "--scheme", "rnn", "--force", "--out", live.to_str().unwrap()],
        vec!["export", live.to_str().unwrap(), "--format", "csv"],
        vec!["replay", live.to_str().unwrap()],
        vec!["report", live.to_str().unwrap()],
    ] {
        let out = run_auvctl(&args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains(&format!("pid {}", running.pid())), "{args:?} names the holder: {stderr}");
    }
    // The reader the run waits for: on both topics, kept until the run is over.
    let reader = auvmpc::ipc::Services::open(&domain, "test-reader").unwrap();
    let inboxes = (reader.plant_state().unwrap().inbox().unwrap(), reader.estimate().unwrap().inbox().unwrap());
    assert_eq!(running.wait_timeout(Duration::from_secs(60)).code(), Some(0), "{}", running.stderr());
    drop((inboxes, reader));
    assert_eq!(fs::read(live.join("trajectory.csv")).unwrap(), fs::read(reference.join("trajectory.csv")).unwrap());
    assert!(!live.join("export").exists() && !live.join("report").exists());
}

#[test]
fn clock_options_of_the_other_clock_are_refused() {
    let tmp = Leftovers::guard();
    for (clock, flag, value) in
        [("lockstep", "--period-ms", "20"), ("lockstep", "--deadline-ms", "5"), ("realtime", "--timeout-ms", "100")]
    {
        let dir = tmp.path().join(format!("{clock}{flag}"));
        let out =
            run_auvctl(&["run", "--scheme", "lmpc", "--clock", clock, flag, value, "--out", dir.to_str().unwrap()]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{clock} {flag}: {stderr}");
        assert!(stderr.contains(&format!("{flag}: does not apply to --clock {clock}")), "{stderr}");
        assert!(!dir.exists(), "nothing written");
    }
}

#[test]
fn an_interrupted_sim_exits_130_and_keeps_its_ticks() {
    let tmp = Leftovers::guard();
    let dir = tmp.path().join("sim");
    let mut sim =
        spawn_auvctl(&["sim", "--scheme", "nmpc", "--set", "scenario.ticks=1000000", "--out", dir.to_str().unwrap()]);
    wait_for_lines(&dir.join("trajectory.csv"), 100, Duration::from_secs(30));
    sim.signal(Signal::SIGINT);
    let status = sim.wait_timeout(Duration::from_secs(10));
    assert_eq!(status.code(), Some(130), "{}", sim.stderr());
    assert!(sim.stderr().contains("interrupted by SIGINT"), "{}", sim.stderr());
    let text = fs::read_to_string(dir.join("trajectory.csv")).unwrap();
    assert!(text.ends_with('\n'), "whole rows only");
}

/// A second iceoryx2 process of the same user — this test — opens publishers on a live
/// loop's services before its first tick and sends what a rogue would: the supervisor's STOP
/// and a switch to a controller 9 that does not exist, commands as the active controller 1
/// for every tick, plant states (to the estimator), estimates (to the controller) and a
/// heartbeat claiming the plant finished. None of it is obeyed: the loop runs its ticks and
/// its trajectory is byte for byte the in-process loop's; the plant counts every forged order
/// and command (all sent before tick 0, so all in its buffers: the count is exact) and
/// names this process's pid, in plant.json, the summary and events.jsonl.
#[test]
fn a_second_publisher_on_a_live_loop_is_counted_and_never_obeyed() {
    use auvmpc::ipc::{Command, CommandHeader, Estimate, LAYOUT_VERSION, NodeStatus, PlantState, Services, Supervisor};
    let tmp = Leftovers::guard();
    let (reference, run) = (tmp.path().join("reference"), tmp.path().join("run"));
    let ticks = 40u64;
    let set_ticks = format!("scenario.ticks={ticks}");
    let sim = run_auvctl(&[
        "sim",
        "--scheme",
        "lmpc",
        "--seed",
        "5",
        "--set",
        &set_ticks,
        "--out",
        reference.to_str().unwrap(),
    ]);
    assert!(sim.status.success(), "{}", String::from_utf8_lossy(&sim.stderr));
    // One outside reader (this test) holds tick 0 until the forgeries are in the buffers.
    let mut auvctl = spawn_auvctl(&[
        "run",
        "--scheme",
        "lmpc",
        "--seed",
        "5",
        "--set",
        &set_ticks,
        "--wait-for-readers",
        "1",
        "--out",
        run.to_str().unwrap(),
    ]);
    let domain = processes::wait_for_domain(&run, &auvctl, Duration::from_secs(20));
    let roles = [NodeStatus::PLANT, NodeStatus::ESTIMATOR, NodeStatus::CONTROLLER];
    processes::wait_until_ready(&domain, &roles, Duration::from_secs(20));
    let rogue = Services::open(&domain, "rogue").unwrap();
    let (orders, commands) =
        (rogue.supervisor().unwrap().outbox().unwrap(), rogue.command().unwrap().outbox().unwrap());
    let order =
        Supervisor { layout_version: LAYOUT_VERSION, active_id: 1, generation: 1000, ticks, ..Supervisor::default() };
    orders.send(Supervisor { mode: Supervisor::STOP, ..order }).unwrap();
    orders.send(Supervisor { mode: Supervisor::RUN, active_id: 9, generation: 1001, ..order }).unwrap();
    for tick in 0..ticks {
        let forged = Command { layout_version: LAYOUT_VERSION, tick, tau: [123.0, -77.0, 11.0], ..Command::default() };
        commands.send_with_header(CommandHeader { controller_id: 1, generation: 1 }, forged).unwrap();
    }
    let state = PlantState {
        layout_version: LAYOUT_VERSION,
        state: [123.0, -77.0, 11.0, 0.0, 0.0, 0.0],
        ..PlantState::default()
    };
    rogue.plant_state().unwrap().outbox().unwrap().send(state).unwrap();
    let estimate = Estimate {
        layout_version: LAYOUT_VERSION,
        estimate: [123.0, -77.0, 11.0, 0.0, 0.0, 0.0],
        ..Estimate::default()
    };
    rogue.estimate().unwrap().outbox().unwrap().send(estimate).unwrap();
    let finished = NodeStatus {
        layout_version: LAYOUT_VERSION,
        role: NodeStatus::PLANT,
        phase: NodeStatus::FINISHED,
        pid: std::process::id(),
        ..NodeStatus::default()
    };
    rogue.status().unwrap().outbox().unwrap().send(finished).unwrap();
    // Now the outside reader: the loop starts.
    let _states = rogue.plant_state().unwrap().reader().unwrap();
    let _estimates = rogue.estimate().unwrap().reader().unwrap();
    let status = auvctl.wait_timeout(Duration::from_secs(60));
    assert_eq!(status.code(), Some(0), "{}", auvctl.stderr());
    assert_eq!(
        fs::read(run.join("trajectory.csv")).unwrap(),
        fs::read(reference.join("trajectory.csv")).unwrap(),
        "the loop did what the in-process loop does"
    );
    let plant: serde_json::Value = serde_json::from_str(&fs::read_to_string(run.join("plant.json")).unwrap()).unwrap();
    let me = u64::from(std::process::id());
    assert_eq!(plant["foreign_samples"], 2 + ticks, "both orders and every command: {plant}");
    assert_eq!(plant["foreign_senders"], serde_json::json!([me]), "{plant}");
    assert_eq!(plant["swaps"], serde_json::json!([]), "no switch: {plant}");
    assert_eq!(plant["outcome"]["kind"], "finished", "{plant}");
    let s = summary(&run);
    assert!(s["pipeline"]["foreign_samples"].as_u64().unwrap() >= 2 + ticks, "{s}");
    let events = fs::read_to_string(run.join("events.jsonl")).unwrap();
    let named = events.lines().filter(|l| l.contains("\"foreign_sample\"")).any(|l| l.contains(&me.to_string()));
    assert!(named, "an event names the foreign sender {me}: {events}");
    // The estimator and the controller dropped theirs, each naming this pid once.
    for log in ["auv-estimator.log", "auv-controller-1.log"] {
        let text = fs::read_to_string(run.join("logs").join(log)).unwrap();
        assert!(text.contains(&format!("from pid {me}")), "{log}: {text}");
    }
}
