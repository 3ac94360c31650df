//! Spawning the real binaries in tests, and making sure none of them outlives its test.

#![allow(dead_code)]

use auvmpc::ipc::{Domain, LAYOUT_VERSION, NodeStatus, Services};
use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Output, Stdio};
use std::time::{Duration, Instant};

/// The path of one of this package's binaries.
pub fn bin(name: &str) -> PathBuf {
    let path = match name {
        "auvctl" => env!("CARGO_BIN_EXE_auvctl"),
        "auv-plant" => env!("CARGO_BIN_EXE_auv-plant"),
        "auv-estimator" => env!("CARGO_BIN_EXE_auv-estimator"),
        "auv-controller" => env!("CARGO_BIN_EXE_auv-controller"),
        other => panic!("no binary {other}"),
    };
    PathBuf::from(path)
}

/// Runs `auvctl` to completion.
pub fn run_auvctl(args: &[&str]) -> Output {
    Command::new(bin("auvctl")).args(args).output().expect("auvctl starts")
}

/// A running child whose stderr goes to a file; killed and reaped on drop.
pub struct Child {
    child: std::process::Child,
    stderr: tempfile::NamedTempFile,
    status: Option<ExitStatus>,
}

impl Child {
    /// Starts `command` with stdout discarded and stderr captured.
    pub fn spawn(mut command: Command) -> Self {
        let stderr = tempfile::NamedTempFile::new().unwrap();
        let child = command
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(stderr.reopen().unwrap())
            .spawn()
            .expect("the binary starts");
        Self { child, stderr, status: None }
    }

    /// Its process id.
    pub fn pid(&self) -> i32 {
        self.child.id() as i32
    }

    /// Sends `signal`.
    pub fn signal(&self, signal: nix::sys::signal::Signal) {
        let pid = nix::unistd::Pid::from_raw(self.child.id() as i32);
        nix::sys::signal::kill(pid, signal).expect("signal delivered");
    }

    /// Waits for the exit; kills the child and fails the test if that takes longer than `limit`.
    pub fn wait_timeout(&mut self, limit: Duration) -> ExitStatus {
        let deadline = Instant::now() + limit;
        loop {
            if let Some(status) = self.status {
                return status;
            }
            if let Some(status) = self.child.try_wait().unwrap() {
                self.status = Some(status);
                return status;
            }
            if Instant::now() > deadline {
                let tree = process_tree(self.child.id() as i32);
                let _ = self.child.kill();
                let _ = self.child.wait();
                panic!("the process did not exit within {limit:?}: {}\nits processes then:\n{tree}", self.stderr());
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// The exit status, if it has exited.
    pub fn try_status(&mut self) -> Option<ExitStatus> {
        if self.status.is_none() {
            self.status = self.child.try_wait().unwrap();
        }
        self.status
    }

    /// What it wrote to stderr so far.
    pub fn stderr(&self) -> String {
        fs::read_to_string(self.stderr.path()).unwrap_or_default()
    }
}

impl Drop for Child {
    fn drop(&mut self) {
        if self.status.is_none() && self.child.try_wait().ok().flatten().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Starts `auvctl` without waiting.
pub fn spawn_auvctl(args: &[&str]) -> Child {
    let mut command = Command::new(bin("auvctl"));
    command.args(args);
    Child::spawn(command)
}

/// Starts `auvctl` in a process group of its own (its children join it), so that a test can
/// signal the whole job as a terminal's Ctrl-Z does, without signalling itself.
pub fn spawn_auvctl_job(args: &[&str]) -> Child {
    use std::os::unix::process::CommandExt;
    let mut command = Command::new(bin("auvctl"));
    command.args(args).process_group(0);
    Child::spawn(command)
}

/// `pid` and its descendants, one line each with every thread's state and kernel wait channel,
/// for the message of a test whose process hangs.
pub fn process_tree(pid: i32) -> String {
    let field = |pid: i32, name: &str| fs::read_to_string(format!("/proc/{pid}/{name}")).unwrap_or_default();
    let mut out = String::new();
    let mut todo = vec![pid];
    while let Some(p) = todo.pop() {
        let cmdline = field(p, "cmdline").replace('\0', " ");
        let mut threads = Vec::new();
        for task in fs::read_dir(format!("/proc/{p}/task")).into_iter().flatten().flatten() {
            let stat = fs::read_to_string(task.path().join("stat")).unwrap_or_default();
            let state = stat.rsplit_once(") ").map_or("?", |(_, r)| r.split_whitespace().next().unwrap_or("?"));
            let wchan = fs::read_to_string(task.path().join("wchan")).unwrap_or_default();
            threads.push(format!("{}:{state}:{wchan}", task.file_name().to_string_lossy()));
        }
        out.push_str(&format!("  {p} {} [{}]\n", cmdline.trim(), threads.join(" ")));
        for entry in fs::read_dir("/proc").into_iter().flatten().flatten() {
            let Ok(child) = entry.file_name().to_string_lossy().parse::<i32>() else { continue };
            let stat = fs::read_to_string(entry.path().join("stat")).unwrap_or_default();
            let ppid = stat.rsplit_once(") ").and_then(|(_, r)| r.split_whitespace().nth(1)?.parse::<i32>().ok());
            if ppid == Some(p) {
                todo.push(child);
            }
        }
    }
    out
}

/// The children of `parent`, each with its state letter (`R`, `S`, `Z`, …).
fn children_with_state(parent: i32) -> Vec<(i32, String)> {
    let mut children = Vec::new();
    for entry in fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<i32>() else { continue };
        let Ok(stat) = fs::read_to_string(entry.path().join("stat")) else { continue };
        // `pid (comm) state ppid …`; comm may hold spaces and parentheses.
        let Some(rest) = stat.rsplit_once(") ").map(|(_, r)| r) else { continue };
        let mut fields = rest.split_whitespace();
        let (state, ppid) = (fields.next(), fields.next().and_then(|p| p.parse::<i32>().ok()));
        if let (Some(state), Some(parent_pid)) = (state, ppid)
            && parent_pid == parent
        {
            children.push((pid, state.to_owned()));
        }
    }
    children
}

/// The children of `parent`.
pub fn children_of(parent: i32) -> Vec<i32> {
    children_with_state(parent).into_iter().map(|(pid, _)| pid).collect()
}

/// The children of `parent` that are zombies (exited, not yet reaped).
pub fn zombie_children(parent: i32) -> Vec<i32> {
    children_with_state(parent).into_iter().filter(|(_, state)| state == "Z").map(|(pid, _)| pid).collect()
}

/// Writes the plan of a lockstep loop of `scheme` with `seed`, in `domain`, into `dir`
/// (created), for starting its processes alone, and returns it.
pub fn plan_in(dir: &Path, domain: &Domain, scheme: auvmpc::control::Scheme, seed: u64) -> auvmpc::plan::RunPlan {
    use auvmpc::plan::{Clock, PLAN_FILE, RunPlan, RunRequest};
    fs::create_dir_all(dir).unwrap();
    let request = RunRequest {
        scheme,
        noop: false,
        id: 1,
        seed,
        out: dir.to_path_buf(),
        clock: Clock::LOCKSTEP,
        waiting: auvmpc::ipc::Waiting::Block,
        standbys: Vec::new(),
        swaps: Vec::new(),
        wait_for_readers: 0,
    };
    let mut plan = RunPlan::new(&auvmpc::config::Config::default(), &request).unwrap();
    plan.domain = domain.clone();
    plan.write(&dir.join(PLAN_FILE)).unwrap();
    plan
}

/// Starts `program` (`auv-plant`, …) alone on the plan in `dir`, with `extra` arguments.
pub fn spawn_on_plan(program: &str, dir: &Path, extra: &[&str]) -> Child {
    let mut command = Command::new(bin(program));
    command.arg("--plan").arg(dir.join(auvmpc::plan::PLAN_FILE)).args(extra);
    Child::spawn(command)
}

/// The first process whose command line mentions `path` and contains `needle`.
pub fn find_pid(path: &Path, needle: &str) -> Option<i32> {
    pids_mentioning(path).into_iter().find(|(_, cmdline)| cmdline.contains(needle)).map(|(pid, _)| pid)
}

/// Processes whose command line mentions `path`, with their command lines.
pub fn pids_mentioning(path: &Path) -> Vec<(i32, String)> {
    let needle = path.to_string_lossy().into_owned();
    let mut found = Vec::new();
    for entry in fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<i32>() else { continue };
        if pid == std::process::id() as i32 {
            continue;
        }
        let Ok(raw) = fs::read(entry.path().join("cmdline")) else { continue };
        let cmdline = String::from_utf8_lossy(&raw).replace('\0', " ");
        let zombie = fs::read_to_string(entry.path().join("stat")).map(|s| s.contains(") Z ")).unwrap_or(false);
        if cmdline.contains(&needle) && !zombie {
            found.push((pid, cmdline));
        }
    }
    found
}

/// A temporary directory for a test's runs that, when the test ends, checks that no process
/// started with a path inside it is still alive (and kills any it finds).
pub struct Leftovers {
    dir: tempfile::TempDir,
}

impl Leftovers {
    /// A fresh directory.
    pub fn guard() -> Self {
        Self { dir: tempfile::Builder::new().prefix("auvmpc-pipe-").tempdir().unwrap() }
    }

    /// Its path.
    pub fn path(&self) -> &Path {
        self.dir.path()
    }
}

impl Drop for Leftovers {
    fn drop(&mut self) {
        let deadline = Instant::now() + Duration::from_secs(5);
        let mut left = pids_mentioning(self.dir.path());
        while !left.is_empty() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(50));
            left = pids_mentioning(self.dir.path());
        }
        for (pid, _) in &left {
            let _ = nix::sys::signal::kill(nix::unistd::Pid::from_raw(*pid), nix::sys::signal::Signal::SIGKILL);
        }
        if !left.is_empty() && !std::thread::panicking() {
            panic!("processes outlived the test: {left:?}");
        }
    }
}

/// Waits until `file` has at least `rows` lines after its header.
pub fn wait_for_lines(file: &Path, rows: usize, limit: Duration) {
    let deadline = Instant::now() + limit;
    loop {
        let lines = fs::read_to_string(file).map(|t| t.lines().count()).unwrap_or(0);
        if lines > rows {
            return;
        }
        assert!(Instant::now() < deadline, "{} reached only {lines} lines", file.display());
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Waits until the run `child` writes into `run` has named its iceoryx2 domain (in
/// `config/iceoryx2.toml`), and returns it.
pub fn wait_for_domain(run: &Path, child: &Child, limit: Duration) -> Domain {
    let iox = run.join("config/iceoryx2.toml");
    let deadline = Instant::now() + limit;
    while !iox.exists() {
        assert!(Instant::now() < deadline, "no {}: {}", iox.display(), child.stderr());
        std::thread::sleep(Duration::from_millis(20));
    }
    auvmpc::pipeline::client::domain_of_run(run).unwrap()
}

/// Waits until a process of each of `roles` ([`NodeStatus::PLANT`], …) has reported ready
/// in `domain`.
pub fn wait_until_ready(domain: &Domain, roles: &[u32], limit: Duration) {
    let probe = Services::open(domain, "test-probe").expect("probe node");
    let status = probe.status().unwrap().inbox().unwrap();
    let deadline = Instant::now() + limit;
    let mut seen = Vec::new();
    loop {
        status
            .drain(|_, s: NodeStatus| {
                if s.layout_version == LAYOUT_VERSION && s.phase >= NodeStatus::READY {
                    seen.push(s.role);
                }
            })
            .unwrap();
        if roles.iter().all(|r| seen.contains(r)) {
            return;
        }
        assert!(Instant::now() < deadline, "roles {roles:?} not all ready in domain {} (saw {seen:?})", domain.name());
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Runs, with `sh`, the command a message printed after `marker` (to the end of its line,
/// without auvctl's closing ` (exit N)`), with this build's binaries first on PATH: the
/// hints auvmpc prints must work as printed.
pub fn run_hint(message: &str, marker: &str) -> (String, Output) {
    let at = message.find(marker).unwrap_or_else(|| panic!("no {marker:?} in {message}")) + marker.len();
    let line = message[at..].lines().next().unwrap_or("").trim();
    let command = match line.rfind(" (exit ") {
        Some(cut) if line.ends_with(')') => &line[..cut],
        _ => line,
    };
    let bins = bin("auvctl").parent().unwrap().to_path_buf();
    let path = format!("{}:{}", bins.display(), std::env::var("PATH").unwrap_or_default());
    let output = Command::new("sh").arg("-c").arg(command).env("PATH", path).output().expect("sh starts");
    (command.to_owned(), output)
}
