//! A loop across two hosts, stood in for by two iceoryx2 domains on this machine that reach
//! each other only over Zenoh on localhost TCP (`auvctl run --link-listen`, `auvctl join`):
//! a lockstep loop whose only controller is linked equals `auvctl sim` byte for byte; a
//! realtime loop swaps to a linked standby and back, and fails over from it when it or its
//! link is killed, with no missed tick. (Cargo feature `link`.)
#![allow(clippy::disallowed_methods)] // tests time things with the clock itself

#[path = "support/processes.rs"]
mod processes;

use processes::{Child, Leftovers, run_auvctl, spawn_auvctl, wait_for_lines};
use std::fs;
use std::path::Path;
use std::time::{Duration, Instant};

/// A free TCP port on localhost (bound, then released for the link to take).
fn free_endpoint() -> String {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    format!("tcp/127.0.0.1:{}", listener.local_addr().unwrap().port())
}

fn ok(args: &[&str]) -> String {
    let out = run_auvctl(args);
    assert!(out.status.success(), "auvctl {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&fs::read_to_string(path).unwrap()).unwrap()
}

/// Waits until `auvctl controllers` on `run` shows a line with all of `needles`.
fn wait_for_controller(run: &str, needles: &[&str], limit: Duration) -> String {
    let deadline = Instant::now() + limit;
    loop {
        let out = run_auvctl(&["controllers", "--run", run]);
        let table = String::from_utf8_lossy(&out.stdout).into_owned();
        if table.lines().any(|l| needles.iter().all(|n| l.contains(n))) {
            return table;
        }
        assert!(Instant::now() < deadline, "no controller line with {needles:?}:\n{table}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Waits until `file` contains `needle`, and returns its text.
fn wait_for_text(file: &Path, needle: &str, limit: Duration) -> String {
    let deadline = Instant::now() + limit;
    loop {
        let text = fs::read_to_string(file).unwrap_or_default();
        if text.contains(needle) {
            return text;
        }
        assert!(Instant::now() < deadline, "{} never said {needle:?}:\n{text}", file.display());
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Waits until the loop writing into `run` has its link listening (its key is written then).
fn wait_for_link(run: &Path) {
    wait_for_text(&run.join("logs/auv-link.log"), "linking domain", Duration::from_secs(30));
}

/// `auvctl join` of the loop in `run`, with the key that loop wrote.
fn join(endpoint: &str, run: &Path, scheme: &str, id: u32, out: &Path) -> Child {
    wait_for_link(run);
    let key = run.join("link.key");
    spawn_auvctl(&[
        "join",
        endpoint,
        "--link-key",
        key.to_str().unwrap(),
        "--scheme",
        scheme,
        "--id",
        &id.to_string(),
        "--out",
        out.to_str().unwrap(),
    ])
}

#[test]
fn a_lockstep_loop_whose_only_controller_is_linked_equals_the_in_process_loop() {
    let tmp = Leftovers::guard();
    let (run, far, sim) = (tmp.path().join("run"), tmp.path().join("far"), tmp.path().join("sim"));
    let endpoint = free_endpoint();
    let mut auvctl = spawn_auvctl(&[
        "run",
        "--scheme",
        "nmpc",
        "--seed",
        "7",
        "--clock",
        "lockstep",
        "--link-listen",
        &endpoint,
        "--remote-controller",
        "1",
        "--out",
        run.to_str().unwrap(),
    ]);
    let mut joined = join(&endpoint, &run, "nmpc", 1, &far);
    assert_eq!(auvctl.wait_timeout(Duration::from_secs(120)).code(), Some(0), "{}", auvctl.stderr());
    assert_eq!(joined.wait_timeout(Duration::from_secs(30)).code(), Some(0), "{}", joined.stderr());
    ok(&["sim", "--scheme", "nmpc", "--seed", "7", "--out", sim.to_str().unwrap()]);
    let piped = fs::read(run.join("trajectory.csv")).unwrap();
    assert_eq!(piped.iter().filter(|&&b| b == b'\n').count(), 101, "header and 100 ticks");
    assert!(piped == fs::read(sim.join("trajectory.csv")).unwrap(), "the linked loop's trajectory differs from sim's");

    // The loop knew where its controller ran; the far side kept its own latency files and
    // ran the loop's own plan.
    let events = fs::read_to_string(run.join("events.jsonl")).unwrap();
    let joined_line = events.lines().find(|l| l.contains("controller_joined")).expect("a controller_joined event");
    assert!(joined_line.contains("joined over the link"), "{joined_line}");
    assert!(far.join("latency/controller-1.compute.hlog").is_file());
    let far_plan = fs::read_to_string(far.join("plan.toml")).unwrap();
    let near_plan = fs::read_to_string(run.join("plan.toml")).unwrap();
    let config = |plan: &str| plan.split_once("[config").map(|(_, c)| c.to_owned()).unwrap();
    assert_eq!(config(&far_plan), config(&near_plan), "the joined controller runs the loop's configuration");
    ok(&["report", run.to_str().unwrap()]);
    let report = json(&run.join("report/report.json"));
    assert_eq!(report["controllers"][0]["place"].as_str().map(|p| p.starts_with("link:")), Some(true), "{report}");
    // Its latency files are on its own host: the report says so instead of printing zeros.
    let md = fs::read_to_string(run.join("report/report.md")).unwrap();
    let row = md.lines().find(|l| l.starts_with("| 1 nmpc (link:")).expect("the linked controller's row");
    assert!(row.contains("– (its files are on ") && !row.contains("0.0 µs"), "{row}");
}

/// A realtime loop at the chapter's 200 ms tick (deadline 160 ms) with the NMPC active and
/// listening on a link.
fn start_linked_realtime(run: &Path, endpoint: &str, ticks: u64) -> Child {
    spawn_auvctl(&[
        "run",
        "--scheme",
        "nmpc",
        "--clock",
        "realtime",
        "--deadline-ms",
        "160",
        "--link-listen",
        endpoint,
        "--out",
        run.to_str().unwrap(),
        "--set",
        &format!("scenario.ticks={ticks}"),
    ])
}

#[test]
fn a_linked_standby_is_swapped_in_and_out_and_failed_over_from_when_killed() {
    let tmp = Leftovers::guard();
    let (run, far) = (tmp.path().join("run"), tmp.path().join("far"));
    let dir = run.to_str().unwrap();
    let endpoint = free_endpoint();
    let mut auvctl = start_linked_realtime(&run, &endpoint, 80);
    wait_for_lines(&run.join("trajectory.csv"), 2, Duration::from_secs(30));
    let mut joined = join(&endpoint, &run, "lmpc", 2, &far);
    let table = wait_for_controller(dir, &["lmpc", "link:", "standby"], Duration::from_secs(30));
    assert!(table.lines().any(|l| l.contains("nmpc") && l.contains("local") && l.contains("active")), "{table}");

    let to_far = ok(&["swap", "--run", dir, "--to", "2"]);
    let far_tick: u64 = to_far.split("from tick ").nth(1).unwrap().trim().parse().unwrap();
    wait_for_lines(&run.join("trajectory.csv"), far_tick as usize + 6, Duration::from_secs(30));
    let back = ok(&["swap", "--run", dir, "--to", "1"]);
    let back_tick: u64 = back.split("from tick ").nth(1).unwrap().trim().parse().unwrap();
    wait_for_lines(&run.join("trajectory.csv"), back_tick as usize + 3, Duration::from_secs(30));
    ok(&["swap", "--run", dir, "--to", "2"]);
    wait_for_controller(dir, &["lmpc", "link:", "active"], Duration::from_secs(10));
    let killed_at = fs::read_to_string(run.join("trajectory.csv")).unwrap().lines().count();
    wait_for_lines(&run.join("trajectory.csv"), killed_at + 3, Duration::from_secs(30));
    // kill -9 of the far controller while it is active: the plant covers the tick from the
    // local standby, and the loop fails over to it.
    let far_pid = processes::find_pid(&far, "auv-controller").expect("the joined controller runs");
    nix::sys::signal::kill(nix::unistd::Pid::from_raw(far_pid), nix::sys::signal::Signal::SIGKILL).unwrap();

    assert_eq!(auvctl.wait_timeout(Duration::from_secs(60)).code(), Some(0), "{}", auvctl.stderr());
    let code = joined.wait_timeout(Duration::from_secs(30)).code();
    assert_eq!(code, Some(4), "auvctl join reports its controller's death: {}", joined.stderr());
    let s = json(&run.join("summary.json"));
    assert_eq!(s["missed_ticks"], 0, "{s}");
    let swaps: Vec<(u64, u64, String)> = s["swaps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|w| (w["from"].as_u64().unwrap(), w["to"].as_u64().unwrap(), w["reason"].as_str().unwrap().to_owned()))
        .collect();
    let expected = [(1, 2, "manual"), (2, 1, "manual"), (1, 2, "manual"), (2, 1, "failover")];
    let expected: Vec<(u64, u64, String)> = expected.iter().map(|&(f, t, r)| (f, t, r.to_owned())).collect();
    assert_eq!(swaps, expected);
    let events = fs::read_to_string(run.join("events.jsonl")).unwrap();
    assert!(events.contains("went silent over the link"), "the loop noticed the far controller's end:\n{events}");
}

#[test]
fn killing_the_link_of_an_active_linked_controller_fails_over_without_a_missed_tick() {
    let tmp = Leftovers::guard();
    let (run, far) = (tmp.path().join("run"), tmp.path().join("far"));
    let dir = run.to_str().unwrap();
    let endpoint = free_endpoint();
    let mut auvctl = start_linked_realtime(&run, &endpoint, 50);
    wait_for_lines(&run.join("trajectory.csv"), 2, Duration::from_secs(30));
    let mut joined = join(&endpoint, &run, "lmpc", 2, &far);
    wait_for_controller(dir, &["lmpc", "link:", "standby"], Duration::from_secs(30));
    ok(&["swap", "--run", dir, "--to", "2"]);
    wait_for_controller(dir, &["lmpc", "link:", "active"], Duration::from_secs(10));
    let now = fs::read_to_string(run.join("trajectory.csv")).unwrap().lines().count();
    wait_for_lines(&run.join("trajectory.csv"), now + 3, Duration::from_secs(30));
    // `auvctl join` names its link's pid: "auvctl: linking to … (auv-link pid N, …".
    let stderr = joined.stderr();
    let link_pid: i32 = stderr
        .split("(auv-link pid ")
        .nth(1)
        .and_then(|rest| rest.split(',').next())
        .and_then(|pid| pid.parse().ok())
        .unwrap_or_else(|| panic!("join names its link's pid: {stderr}"));
    nix::sys::signal::kill(nix::unistd::Pid::from_raw(link_pid), nix::sys::signal::Signal::SIGKILL).unwrap();

    assert_eq!(auvctl.wait_timeout(Duration::from_secs(60)).code(), Some(0), "{}", auvctl.stderr());
    assert_eq!(joined.wait_timeout(Duration::from_secs(30)).code(), Some(4), "{}", joined.stderr());
    assert!(joined.stderr().contains("auv-link"), "join names the link's end: {}", joined.stderr());
    let s = json(&run.join("summary.json"));
    assert_eq!(s["missed_ticks"], 0, "{s}");
    let last = s["swaps"].as_array().unwrap().last().unwrap().clone();
    assert_eq!(
        (last["from"].as_u64(), last["to"].as_u64(), last["reason"].as_str()),
        (Some(2), Some(1), Some("failover"))
    );
}

#[test]
fn a_bad_endpoint_and_a_remote_controller_without_a_link_are_refused() {
    let tmp = Leftovers::guard();
    let bad = run_auvctl(&["join", "127.0.0.1:7447", "--link-insecure-no-auth", "--scheme", "lmpc", "--id", "2"]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("not a Zenoh endpoint"));
    let refused = run_auvctl(&["run", "--scheme", "lmpc", "--remote-controller", "1"]);
    assert_eq!(refused.status.code(), Some(2), "--remote-controller needs --link-listen");
    assert!(String::from_utf8_lossy(&refused.stderr).contains("--link-listen"), "{refused:?}");
    let out = tmp.path().join("run");
    let no_config = run_auvctl(&[
        "run",
        "--scheme",
        "lmpc",
        "--link-listen",
        "--link-config",
        "/nonexistent/zenoh.json5",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(no_config.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&no_config.stderr)
            .contains("--link-config /nonexistent/zenoh.json5: not a readable file")
    );
    assert!(!out.join("trajectory.csv").exists(), "nothing ran");
}
