//! A loop across two hosts, stood in for by two iceoryx2 domains on this machine that reach
//! each other only over Zenoh on localhost TCP (`auvctl run --link-listen`, `auvctl join
//! --link-key`): a lockstep loop whose only controller is linked equals `auvctl sim` byte for
//! byte; a realtime loop swaps to a linked standby and back, and fails over from it when it or
//! its link is killed, with no missed tick. And who may use the link (issue 25): a plain PyPI
//! eclipse-zenoh peer (`tests/support/zenoh_peer.py`, as another OS user when the suite runs
//! as root) without the run's key, or with a wrong one, is refused and named in the loop's
//! link log; one with the key cannot publish the supervisor's orders; without authentication
//! (`--link-insecure-no-auth`) its forged STOP ends the loop. (Cargo feature `link`.)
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

// ---- Who may use the link: the attacks of issue 25 by a plain Zenoh peer -------------------

/// The Python of the venv `scripts/py_venv.sh` makes (PyPI eclipse-zenoh among its packages;
/// it installs what is missing).
fn venv_python() -> std::path::PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let out = std::process::Command::new(root.join("scripts/py_venv.sh")).current_dir(root).output().unwrap();
    assert!(out.status.success(), "scripts/py_venv.sh: {}", String::from_utf8_lossy(&out.stderr));
    root.join(String::from_utf8_lossy(&out.stdout).trim())
}

/// A system user for the attacker when the suite runs as root, removed when dropped.
struct OtherUser {
    name: &'static str,
    uid: u32,
    gid: u32,
}

impl OtherUser {
    fn create(name: &'static str) -> Self {
        let id = |flag: &str| std::process::Command::new("id").args([flag, name]).output().unwrap();
        // Another test's useradd may hold /etc/passwd's lock for a moment: try again then.
        for attempt in 1..=5 {
            if id("-u").status.success() {
                break;
            }
            let created = std::process::Command::new("useradd")
                .args(["--system", "--no-create-home", "--shell", "/usr/sbin/nologin", name])
                .output()
                .unwrap();
            let said = String::from_utf8_lossy(&created.stderr).into_owned();
            assert!(created.status.success() || (said.contains("lock") && attempt < 5), "useradd: {said}");
        }
        let number = |flag: &str| String::from_utf8_lossy(&id(flag).stdout).trim().parse().unwrap();
        Self { name, uid: number("-u"), gid: number("-g") }
    }
}

impl Drop for OtherUser {
    fn drop(&mut self) {
        let _ = std::process::Command::new("userdel").arg(self.name).output();
    }
}

/// The attacker: `tests/support/zenoh_peer.py` under PyPI eclipse-zenoh, as another OS user
/// when the suite runs as root (`setpriv`, which execs: killing it kills the peer), else as
/// this user. Its report goes to `dir/NAME.report`.
struct Attackers {
    user: Option<OtherUser>,
    /// The interpreter the attacker runs (another user cannot enter root's home, where the
    /// venv's interpreter may live: then the system's, with the venv's packages on its path).
    python: std::path::PathBuf,
    site_packages: String,
    dir: std::path::PathBuf,
}

impl Attackers {
    fn new(tmp: &Path, user_name: &'static str) -> Self {
        use std::os::unix::fs::PermissionsExt;
        let venv = venv_python();
        let site = std::process::Command::new(&venv)
            .args(["-c", "import os, zenoh; print(os.path.dirname(os.path.dirname(zenoh.__file__)))"])
            .output()
            .unwrap();
        assert!(site.status.success(), "the venv has no zenoh: {}", String::from_utf8_lossy(&site.stderr));
        let site_packages = String::from_utf8_lossy(&site.stdout).trim().to_owned();
        let dir = tmp.join("attacker");
        fs::create_dir(&dir).unwrap();
        if !nix::unistd::getuid().is_root() {
            eprintln!("the attacker runs as this user (the suite is not root: no second user to make)");
            return Self { user: None, python: venv, site_packages, dir };
        }
        let user = OtherUser::create(user_name);
        // Our test directory becomes traversable for it, its own directory writable; nothing
        // else of ours readable.
        fs::set_permissions(tmp, fs::Permissions::from_mode(0o711)).unwrap();
        std::os::unix::fs::chown(&dir, Some(user.uid), Some(user.gid)).unwrap();
        let real = fs::canonicalize(&venv).unwrap();
        let candidates = [real, "/usr/bin/python3".into(), "/usr/local/bin/python3".into()];
        let mut this = Self { user: Some(user), python: std::path::PathBuf::new(), site_packages, dir };
        let python = candidates.into_iter().find(|python| {
            this.python = python.clone();
            this.command(&["-c", "import zenoh"]).output().is_ok_and(|o| o.status.success())
        });
        assert!(python.is_some(), "no Python that user {user_name} can run imports the venv's zenoh");
        this
    }

    /// `python ARGS` as the attacker.
    fn command(&self, args: &[&str]) -> std::process::Command {
        let mut command = match &self.user {
            Some(user) => {
                let mut c = std::process::Command::new("setpriv");
                c.args(["--reuid", &user.uid.to_string(), "--regid", &user.gid.to_string(), "--clear-groups", "--"]);
                c.arg(&self.python);
                c
            }
            None => std::process::Command::new(&self.python),
        };
        command.args(args).env("PYTHONPATH", &self.site_packages).env("HOME", &self.dir);
        command
    }

    /// Gives the attacker a copy of `key` it alone can read.
    fn key_copy(&self, key: &Path) -> std::path::PathBuf {
        let copy = self.dir.join("stolen.key");
        fs::copy(key, &copy).unwrap();
        if let Some(user) = &self.user {
            std::os::unix::fs::chown(&copy, Some(user.uid), Some(user.gid)).unwrap();
        }
        copy
    }

    /// Starts an attacker `name` connecting to `endpoint` from `bind`, with `key` or none,
    /// forging `forge` (`stop`, `switch`). Returns it and its report file.
    fn spawn(
        &self,
        name: &str,
        endpoint: &str,
        bind: &str,
        key: Option<&Path>,
        forge: &str,
    ) -> (Child, std::path::PathBuf) {
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/support/zenoh_peer.py");
        let report = self.dir.join(format!("{name}.report"));
        let mut args = vec![
            script.to_str().unwrap(),
            "--connect",
            endpoint,
            "--bind",
            bind,
            "--forge",
            forge,
            "--report",
            report.to_str().unwrap(),
        ];
        if let Some(key) = key {
            args.extend(["--key", key.to_str().unwrap()]);
        }
        (Child::spawn(self.command(&args)), report)
    }

    /// Checks that the attacker reporting in `report` ran as the other user (when there is one).
    fn assert_other_user(&self, report: &Path) {
        let uid = self.user.as_ref().map_or_else(|| nix::unistd::getuid().as_raw(), |u| u.uid);
        wait_for_text(report, &format!("opened as uid {uid}\n"), Duration::from_secs(30));
    }
}

/// A free TCP port on the loopback address `host` (bound, then released), as `host:port`.
fn free_address(host: &str) -> String {
    let listener = std::net::TcpListener::bind((host, 0)).unwrap();
    format!("{host}:{}", listener.local_addr().unwrap().port())
}

/// A lockstep NMPC loop (seed 7) whose only controller joins over the link, listening.
fn start_awaiting_loop(run: &Path, endpoint: &str) -> Child {
    spawn_auvctl(&[
        "run",
        "--scheme",
        "nmpc",
        "--seed",
        "7",
        "--clock",
        "lockstep",
        "--link-listen",
        endpoint,
        "--remote-controller",
        "1",
        "--out",
        run.to_str().unwrap(),
    ])
}

/// The loop in `run` applied its own controller's commands only: its trajectory is
/// byte-identical to `auvctl sim` with the same seed, no swap happened, and no controller but
/// 1 appears in its events.
fn assert_unaffected(run: &Path, sim: &Path) {
    ok(&["sim", "--scheme", "nmpc", "--seed", "7", "--out", sim.to_str().unwrap()]);
    let piped = fs::read(run.join("trajectory.csv")).unwrap();
    assert!(
        piped == fs::read(sim.join("trajectory.csv")).unwrap(),
        "the attacked loop's trajectory differs from sim's"
    );
    let s = json(&run.join("summary.json"));
    assert_eq!(s["swaps"].as_array().map(Vec::len), Some(0), "{s}");
    let events = fs::read_to_string(run.join("events.jsonl")).unwrap();
    assert!(!events.contains("controller 9") && !events.contains("\"to\":9"), "{events}");
}

#[test]
fn a_peer_without_the_key_or_with_a_wrong_one_is_refused_and_named_and_the_loop_is_unaffected() {
    use std::os::unix::fs::PermissionsExt;
    let tmp = Leftovers::guard();
    let attackers = Attackers::new(tmp.path(), "auvmpc-zpeer-a");
    let (run, far, sim) = (tmp.path().join("run"), tmp.path().join("far"), tmp.path().join("sim"));
    let endpoint = free_endpoint();
    let mut auvctl = start_awaiting_loop(&run, &endpoint);
    wait_for_link(&run);
    let key = run.join("link.key");
    assert_eq!(fs::metadata(&key).unwrap().permissions().mode() & 0o777, 0o600);
    let wrong = attackers.dir.join("wrong.key");
    fs::write(&wrong, format!("controller:{}\n", "5".repeat(64))).unwrap();
    if let Some(user) = &attackers.user {
        std::os::unix::fs::chown(&wrong, Some(user.uid), Some(user.gid)).unwrap();
    }
    let (no_key, wrong_key) = (free_address("127.0.0.2"), free_address("127.0.0.3"));
    let (mut a, a_report) = attackers.spawn("no-key", &endpoint, &no_key, None, "switch");
    let (mut b, b_report) = attackers.spawn("wrong-key", &endpoint, &wrong_key, Some(&wrong), "switch");
    // Both are refused at the handshake, each named with its address; only then does the
    // loop's controller join, and the loop runs while they keep trying.
    let log = run.join("logs/auv-link.log");
    wait_for_text(&log, &format!("refused a peer at tcp/{no_key}: it gave no key"), Duration::from_secs(30));
    wait_for_text(
        &log,
        &format!("refused a peer at tcp/{wrong_key}: its key is not this run's"),
        Duration::from_secs(30),
    );
    let mut joined = join(&endpoint, &run, "nmpc", 1, &far);
    assert_eq!(auvctl.wait_timeout(Duration::from_secs(120)).code(), Some(0), "{}", auvctl.stderr());
    assert_eq!(joined.wait_timeout(Duration::from_secs(30)).code(), Some(0), "{}", joined.stderr());
    assert!(a.try_status().is_none() && b.try_status().is_none(), "the attackers kept trying to the end");
    drop((a, b));
    assert_unaffected(&run, &sim);
    // They never got in: neither found one of the loop's services.
    for report in [a_report, b_report] {
        attackers.assert_other_user(&report);
        let said = fs::read_to_string(&report).unwrap();
        assert!(said.contains("opened") && !said.contains("found"), "{}: {said}", report.display());
    }
    // The secret is in link.key only: no log, event or plan of either side holds it.
    let secret = fs::read_to_string(&key).unwrap().trim().split_once(':').unwrap().1.to_owned();
    for dir in [&run, &far] {
        for entry in fs::read_dir(dir).unwrap().chain(fs::read_dir(dir.join("logs")).unwrap()).flatten() {
            let path = entry.path();
            if path != key && path.is_file() {
                let text = String::from_utf8_lossy(&fs::read(&path).unwrap()).into_owned();
                assert!(!text.contains(&secret), "{} holds the key", path.display());
            }
        }
    }
}

#[test]
fn a_peer_with_the_key_may_not_publish_the_supervisors_orders_and_is_named() {
    let tmp = Leftovers::guard();
    let attackers = Attackers::new(tmp.path(), "auvmpc-zpeer-b");
    let (run, far, sim) = (tmp.path().join("run"), tmp.path().join("far"), tmp.path().join("sim"));
    let endpoint = free_endpoint();
    let mut auvctl = start_awaiting_loop(&run, &endpoint);
    wait_for_link(&run);
    let stolen = attackers.key_copy(&run.join("link.key"));
    let from = free_address("127.0.0.4");
    let (mut peer, report) = attackers.spawn("with-key", &endpoint, &from, Some(&stolen), "switch");
    // It gets in (a controller's role) and finds the loop's services; its switch to
    // controller 9 and its STOP are dropped by the link's access control, which names it.
    attackers.assert_other_user(&report);
    wait_for_text(&report, "sent a STOP", Duration::from_secs(30));
    let said = wait_for_text(&report, "sent commands as controller 9", Duration::from_secs(30));
    assert!(said.contains("found auvmpc::Supervisor"), "{said}");
    let log = run.join("logs/auv-link.log");
    let logged =
        wait_for_text(&log, "refused Put (ingress) on auv/supervisor (samples) from peer", Duration::from_secs(30));
    let line = logged.lines().find(|l| l.contains("on auv/supervisor (samples)")).unwrap();
    assert!(line.contains(&format!("at tcp/{from}")), "the denial names the peer's address: {line}");
    let mut joined = join(&endpoint, &run, "nmpc", 1, &far);
    assert_eq!(auvctl.wait_timeout(Duration::from_secs(120)).code(), Some(0), "{}", auvctl.stderr());
    assert_eq!(joined.wait_timeout(Duration::from_secs(30)).code(), Some(0), "{}", joined.stderr());
    assert!(peer.try_status().is_none(), "the attacker kept forging to the end");
    drop(peer);
    assert_unaffected(&run, &sim);
    let log = fs::read_to_string(&log).unwrap();
    assert!(!log.contains("on auv/command (samples) from"), "a controller's own topic is not refused:\n{log}");
}

#[test]
fn an_insecure_link_admits_any_peer_but_its_forged_stop_is_dropped_as_the_links_not_the_supervisors() {
    // Without the key the peer gets in, and its STOP crosses the link; but on the loop's host
    // the link publishes it, not the supervisor the plan names (`orders_from`): the plant
    // drops it, logs its sender once and counts it, and the loop goes on until interrupted.
    let tmp = Leftovers::guard();
    let attackers = Attackers::new(tmp.path(), "auvmpc-zpeer-c");
    let run = tmp.path().join("run");
    let endpoint = free_endpoint();
    let mut auvctl = spawn_auvctl(&[
        "run",
        "--scheme",
        "lmpc",
        "--clock",
        "realtime",
        "--period-ms",
        "50",
        "--link-listen",
        &endpoint,
        "--link-insecure-no-auth",
        "--set",
        "scenario.ticks=6000",
        "--out",
        run.to_str().unwrap(),
    ]);
    wait_for_link(&run);
    assert!(!run.join("link.key").exists(), "no key without authentication");
    let from = free_address("127.0.0.5");
    let (_peer, report) = attackers.spawn("insecure", &endpoint, &from, None, "stop");
    let needle = "dropped a sample on auv/supervisor from pid";
    wait_for_text(&run.join("logs/auv-plant.log"), needle, Duration::from_secs(60));
    assert!(auvctl.try_status().is_none(), "the loop goes on: {}", auvctl.stderr());
    auvctl.signal(nix::sys::signal::Signal::SIGINT);
    let code = auvctl.wait_timeout(Duration::from_secs(30)).code();
    let stderr = auvctl.stderr();
    assert!(
        stderr.contains("--link-insecure-no-auth: the link at") && stderr.contains("admits every peer"),
        "{stderr}"
    );
    assert_eq!(code, Some(130), "ended by our SIGINT, not the forged STOP: {stderr}");
    assert!(!stderr.contains("the supervisor's STOP"), "{stderr}");
    let plant: serde_json::Value = serde_json::from_str(&fs::read_to_string(run.join("plant.json")).unwrap()).unwrap();
    assert!(plant["foreign_samples"].as_u64().unwrap() >= 1, "{plant}");
    assert_eq!(plant["swaps"], serde_json::json!([]), "{plant}");
    attackers.assert_other_user(&report);
    assert!(fs::read_to_string(&report).unwrap().contains("sent a STOP"));
}
