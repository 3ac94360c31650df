//! A loop across two hosts, the part that needs no Zenoh: the endpoint a link listens on or
//! connects to ([`Endpoint`]), the options of a loop that listens ([`LinkOptions`]), how the
//! `auv-link` process is started ([`spawn_link`]), and `auvctl join` ([`join`]): a controller
//! on this host, in a domain of its own, linked to a loop on another.
//!
//! The link itself is iceoryx2's (crates `iceoryx2-link`, `-link-tunnel`,
//! `-integrations-zenoh-link-carrier`, 0.10), run by the `auv-link` binary (the `link` cargo
//! feature, [`super::link`]). It mirrors the [`LINKED_TOPICS`] of one domain into the other
//! over a Zenoh session, sample for sample, so a controller on the far side reads the same
//! estimates and writes commands the plant receives as if it ran beside it.

use super::PipelineError;
use super::child::ChildProcess;
use super::run_dir::{DomainFiles, prepare_directory};
use crate::ipc::services::LINKED_TOPICS;
use crate::ipc::waiting::{attach, new_waitset, wait};
use crate::ipc::{Domain, NodeStatus, PlanText, RunningTimeout, Sender, Services, Woke};
use crate::plan::{ControllerKind, PLAN_FILE, RunPlan};
use crate::record::file_error;
use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// A Zenoh endpoint, `<protocol>/<address>`: `tcp/127.0.0.1:7447`, `tls/vehicle.local:7447`,
/// `quic/[::1]:7447`, `unixsock-stream//tmp/auv.sock`. Checked once, where it is read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Endpoint(String);

/// The endpoint `auvctl run --link-listen` listens on when given none: this host only.
pub const DEFAULT_ENDPOINT: &str = "tcp/127.0.0.1:7447";

/// The protocols the link's Zenoh is built with (the carrier's features).
const PROTOCOLS: [&str; 6] = ["tcp", "tls", "udp", "quic", "ws", "unixsock-stream"];

impl Endpoint {
    /// `text` as an endpoint, or what is wrong with it.
    pub fn parse(text: &str) -> Result<Self, String> {
        let advice = format!("write <protocol>/<address>, e.g. {DEFAULT_ENDPOINT}");
        let Some((protocol, address)) = text.split_once('/') else {
            return Err(format!("`{text}` is not a Zenoh endpoint: {advice}"));
        };
        if !PROTOCOLS.contains(&protocol) {
            return Err(format!("`{text}`: unknown protocol `{protocol}` (one of {}); {advice}", PROTOCOLS.join(", ")));
        }
        if protocol == "unixsock-stream" {
            return if address.starts_with('/') {
                Ok(Self(text.to_owned()))
            } else {
                Err(format!("`{text}`: a unixsock-stream endpoint names an absolute socket path"))
            };
        }
        // The address proper, before Zenoh's `#metadata` or `?config` parts.
        let address = address.split(['#', '?']).next().unwrap_or_default();
        let port = address.rsplit_once(':').map(|(host, port)| (host, port.parse::<u16>()));
        match port {
            Some((host, Ok(port))) if !host.is_empty() && port > 0 => Ok(Self(text.to_owned())),
            _ => Err(format!("`{text}`: the address must be HOST:PORT with a port in 1–65535; {advice}")),
        }
    }

    /// The endpoint as Zenoh writes it.
    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// Whether only this host can reach it (a loopback address or a Unix socket).
    pub fn is_local(&self) -> bool {
        let address = self.0.split_once('/').map_or("", |(_, a)| a);
        self.0.starts_with("unixsock-stream/")
            || ["127.", "localhost:", "[::1]:"].iter().any(|prefix| address.starts_with(prefix))
    }
}

impl fmt::Display for Endpoint {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// A loop reachable over a link (`auvctl run --link-listen`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LinkOptions {
    /// Where the link listens.
    pub listen: Endpoint,
    /// A Zenoh configuration file (JSON5) the link starts from: TLS, access control, … .
    pub zenoh_config: Option<PathBuf>,
    /// Admit every peer that reaches the endpoint (`--link-insecure-no-auth`): no per-run key,
    /// no access control of ours.
    pub insecure_no_auth: bool,
}

impl LinkOptions {
    /// Starts the loop's `auv-link`, listening, its output in `log`: first the run's key in
    /// `run_dir/link.key` (unless [`Self::insecure_no_auth`]), which it admits peers with.
    pub(crate) fn spawn(
        &self,
        bin_dir: &Path,
        domain: &Domain,
        run_dir: &Path,
        log: &Path,
    ) -> Result<ChildProcess, PipelineError> {
        check_link_built(bin_dir)?;
        let key = if self.insecure_no_auth {
            tracing::warn!(
                "--link-insecure-no-auth: the link at {} admits every peer that reaches it — any user of this \
                 host, and any host that can reach the address — to read the estimates and the plan and to \
                 send commands, supervisor orders and a STOP",
                self.listen
            );
            None
        } else {
            Some(super::link_key::LinkKey::generate()?.write_new(run_dir)?)
        };
        let config = self.zenoh_config.as_deref();
        spawn_link(bin_dir, domain, LinkSide::Listen, &self.listen, config, key.as_deref(), log)
    }

    /// How a controller joins the loop in `run_dir` (`auvctl join ENDPOINT --link-key …`).
    pub(crate) fn join_command(&self, run_dir: &Path) -> String {
        if self.insecure_no_auth {
            format!("auvctl join {} --link-insecure-no-auth", self.listen)
        } else {
            let key = run_dir.join(super::link_key::KEY_FILE);
            format!("auvctl join {} --link-key {} (a copy of it, mode 0600)", self.listen, key.display())
        }
    }

    /// Refuses a plan too large for [`crate::ipc::PlanText`], which carries it to controllers
    /// that join over the link (checked before the run writes anything).
    pub(crate) fn check_plan_fits(&self, plan: &crate::plan::RunPlan) -> Result<(), PipelineError> {
        let bytes = plan.to_toml().len();
        if bytes <= crate::ipc::PLAN_TEXT_CAPACITY {
            return Ok(());
        }
        Err(PipelineError::Usage(format!(
            "the plan is {bytes} bytes, more than the {} a controller joining over the link can receive",
            crate::ipc::PLAN_TEXT_CAPACITY
        )))
    }
}

/// Refuses a build without `auv-link` (the cargo feature `link`), saying how to build it.
pub(crate) fn check_link_built(bin_dir: &Path) -> Result<(), PipelineError> {
    if bin_dir.join("auv-link").is_file() {
        return Ok(());
    }
    Err(PipelineError::Usage(format!(
        "{}/auv-link is not built: the link is the cargo feature `link`; build it with \
         `cargo build --release --features link`",
        bin_dir.display()
    )))
}

/// How an `auv-link` reaches the other side.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkSide {
    /// Waits for the other side at the endpoint (the loop's host).
    Listen,
    /// Connects to the other side's endpoint (the controller's host).
    Connect,
}

/// Starts `auv-link` for `domain`, its output in `log`, admitting (listening) or
/// authenticated by (connecting) the key in `key`, or without one. A binary built without the
/// `link` feature is missing, and the error says how to build it. The key goes as its file's
/// path, never its text: a command line is every user's to read (`/proc/*/cmdline`).
pub(crate) fn spawn_link(
    bin_dir: &Path,
    domain: &Domain,
    side: LinkSide,
    endpoint: &Endpoint,
    zenoh_config: Option<&Path>,
    key: Option<&Path>,
    log: &Path,
) -> Result<ChildProcess, PipelineError> {
    check_link_built(bin_dir)?;
    let flag = match side {
        LinkSide::Listen => "--listen",
        LinkSide::Connect => "--connect",
    };
    let mut args = vec![
        "--domain".to_owned(),
        domain.name().to_owned(),
        "--domain-root".to_owned(),
        domain.root_path().display().to_string(),
        flag.to_owned(),
        endpoint.as_str().to_owned(),
    ];
    if let Some(file) = zenoh_config {
        args.extend(["--zenoh-config".to_owned(), file.display().to_string()]);
    }
    match key {
        Some(file) => args.extend(["--key".to_owned(), file.display().to_string()]),
        None => args.push("--insecure-no-auth".to_owned()),
    }
    ChildProcess::spawn_logged("auv-link", bin_dir, &args, log)
}

/// What `auvctl join` is asked for.
#[derive(Debug, Clone, PartialEq)]
pub struct JoinRequest {
    /// The loop's link (`auvctl run --link-listen ENDPOINT` on its host).
    pub endpoint: Endpoint,
    /// A Zenoh configuration file for this side's link.
    pub zenoh_config: Option<PathBuf>,
    /// The loop's key (`--link-key`, checked by [`super::link_key::LinkKey::read`]), or none
    /// for a loop that listens with `--link-insecure-no-auth`.
    pub key: Option<PathBuf>,
    /// The controller's scheme.
    pub kind: ControllerKind,
    /// Its id in the loop.
    pub id: u32,
    /// Where its plan, latency files and logs go.
    pub out: PathBuf,
    /// Overwrite an earlier join's files in `out`.
    pub force: bool,
    /// Where the `auv-*` binaries are.
    pub bin_dir: PathBuf,
}

/// How a joined controller's run went.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct JoinReport {
    /// The controller's id.
    pub id: u32,
    /// The last tick it answered (its heartbeat's).
    pub last_tick: u64,
    /// How its process ended (`exited with code 0 (exiting after … : the supervisor's STOP)`).
    pub how: String,
}

/// How long `auvctl join` waits for the loop's plan to come over the link.
pub const PLAN_TIMEOUT: Duration = Duration::from_secs(30);

/// Runs `auvctl join`: a domain of this host's own, its link to the loop at the endpoint, the
/// loop's plan from `auv/plan` (so the controller runs exactly the loop's configuration), and
/// the controller, until it ends — on the loop's STOP (exit 0), its own death, the link's end
/// or a stopping signal; each is an error but the first. Both processes are reaped.
pub fn join(request: &JoinRequest) -> Result<JoinReport, PipelineError> {
    let out = &request.out;
    // The refusals that need no link come before anything is written.
    if let Some(key) = &request.key {
        super::link_key::LinkKey::read(key, "--link-key")?;
    }
    check_link_built(&request.bin_dir)?;
    let domain = Domain::unique();
    domain.iceoryx_config()?;
    let before = Untouched::of(out);
    let lock = prepare_directory(out, request.force)?;
    let joined = join_claimed(request, domain);
    // Refused by what only the loop could tell (its plan), before the plan was taken (then
    // plan.toml would be written): leave the directory as it was.
    if let Err(e) = &joined
        && e.exit() == crate::exit::Exit::Usage
        && !out.join(PLAN_FILE).exists()
    {
        drop(lock);
        before.restore(out);
    }
    joined
}

/// What of a join's output directory existed before it was claimed, so that a refusal after
/// the claim can take back what the join created (nothing it found is removed). A directory
/// it created goes entirely; in one that existed, its lock file stays (removing a lock file
/// could let two runs lock two files of one name; it does not make the directory non-empty).
struct Untouched {
    existed: bool,
    entries: std::collections::HashSet<std::ffi::OsString>,
}

impl Untouched {
    fn of(dir: &Path) -> Self {
        let entries = std::fs::read_dir(dir).into_iter().flatten().flatten().map(|e| e.file_name()).collect();
        Self { existed: dir.exists(), entries }
    }

    fn restore(&self, dir: &Path) {
        if !self.existed {
            let _ = std::fs::remove_dir_all(dir);
            return;
        }
        for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
            if !self.entries.contains(&entry.file_name()) && entry.file_name() != crate::record::lock::LOCK_FILE {
                let path = entry.path();
                let _ = if path.is_dir() { std::fs::remove_dir_all(&path) } else { std::fs::remove_file(&path) };
            }
        }
    }
}

/// [`join`] in its claimed output directory.
fn join_claimed(request: &JoinRequest, domain: Domain) -> Result<JoinReport, PipelineError> {
    let out = &request.out;
    let logs = out.join("logs");
    super::run_dir::clean_stale_domains();
    let _domain_files = DomainFiles(domain.clone());
    // Every topic opened here first, with its pinned QoS: the mirrors the link makes of the
    // loop's services are then ours, not iceoryx2's defaults.
    let services = Services::open(&domain, "auvctl-join")?;
    let plans = services.plan()?.inbox()?;
    let statuses = services.status()?.inbox()?;
    let waitset = new_waitset()?;
    let _plan_guard = attach(&waitset, plans.listener())?;
    let _status_guard = attach(&waitset, statuses.listener())?;
    let config = request.zenoh_config.as_deref();
    let link_log = logs.join("auv-link.log");
    let key = request.key.as_deref();
    let mut link = spawn_link(&request.bin_dir, &domain, LinkSide::Connect, &request.endpoint, config, key, &link_log)?;
    eprintln!(
        "auvctl: linking to {} (auv-link pid {}, log {}); topics {}",
        request.endpoint,
        link.pid(),
        link_log.display(),
        LINKED_TOPICS.join(", ")
    );

    let plan = receive_plan(request, &plans, &waitset, &mut link)?;
    // Here the loop's orders (and estimates) come from this host's link, which relays them.
    let orders_from = crate::ipc::senders::iceoryx_pid(link.pid().as_raw() as u32);
    let plan = RunPlan { domain: domain.clone(), run_dir: out.clone(), orders_from, ..plan };
    plan.write(&out.join(PLAN_FILE))?;
    let iox = out.join("config/iceoryx2.toml");
    std::fs::create_dir_all(out.join("config")).map_err(file_error(out.join("config")))?;
    crate::record::whole::write_whole(&iox, domain.iceoryx_toml().as_bytes()).map_err(file_error(iox))?;
    let args = [
        "--plan".to_owned(),
        out.join(PLAN_FILE).display().to_string(),
        "--id".to_owned(),
        request.id.to_string(),
        "--scheme".to_owned(),
        request.kind.name().to_owned(),
        "--linked".to_owned(),
    ];
    let log = logs.join(super::controller_log_name(request.id));
    let mut controller = ChildProcess::spawn_logged("auv-controller", &request.bin_dir, &args, &log)?;
    eprintln!(
        "auvctl: controller {} ({}, pid {}) joined the loop at {}; its files go to {}",
        request.id,
        request.kind.name(),
        controller.pid(),
        request.endpoint,
        out.display()
    );
    let ended = watch(request, &statuses, &waitset, &mut link, &mut controller);
    controller.finish(Duration::from_secs(2));
    // The link last, so that the controller's last heartbeat crosses it.
    link.terminate(Duration::from_secs(2));
    ended
}

/// Waits for the loop's plan on `auv/plan`, at most [`PLAN_TIMEOUT`].
fn receive_plan(
    request: &JoinRequest,
    plans: &crate::ipc::Inbox<PlanText>,
    waitset: &iceoryx2::waitset::WaitSet<iceoryx2::prelude::ipc::Service>,
    link: &mut ChildProcess,
) -> Result<RunPlan, PipelineError> {
    let mut limit = RunningTimeout::new(PLAN_TIMEOUT);
    loop {
        let mut text: Option<Result<String, ()>> = None;
        plans.drain(|_, p: PlanText| text = Some(p.toml().map(str::to_owned).ok_or(())))?;
        match text {
            Some(Ok(toml)) => {
                let source = PathBuf::from(format!("the plan from {}", request.endpoint));
                return RunPlan::from_toml(&toml, &source).map_err(|e| {
                    PipelineError::Usage(format!(
                        "the loop at {} sent a plan this auvctl cannot run ({e}); run the same auvmpc version on both hosts",
                        request.endpoint
                    ))
                });
            }
            Some(Err(())) => {
                return Err(PipelineError::Usage(format!(
                    "the loop at {} sent a plan of another sample layout: run the same auvmpc version on both hosts",
                    request.endpoint
                )));
            }
            None => {}
        }
        if let Some(status) = link.poll() {
            return Err(PipelineError::Process(format!(
                "the link to {} ended before the loop's plan came: auv-link {} ({})",
                request.endpoint,
                link.describe_end(status),
                link.log_tail()
            )));
        }
        if limit.expired() {
            return Err(PipelineError::Process(format!(
                "no plan came over the link from {} within {} s: is `auvctl run --link-listen {}` running there, \
                 can this host reach it, and is --link-key that run's link.key? (the loop's logs/auv-link.log names \
                 a refused peer; this side's: {})",
                request.endpoint,
                PLAN_TIMEOUT.as_secs(),
                request.endpoint,
                link.log().display()
            )));
        }
        if wait(waitset, Duration::from_millis(100))? == Woke::Terminate {
            return Err(join_interrupted(&request.out));
        }
    }
}

/// Watches the controller and the link until one of them ends or a stopping signal comes.
fn watch(
    request: &JoinRequest,
    statuses: &crate::ipc::Inbox<NodeStatus>,
    waitset: &iceoryx2::waitset::WaitSet<iceoryx2::prelude::ipc::Service>,
    link: &mut ChildProcess,
    controller: &mut ChildProcess,
) -> Result<JoinReport, PipelineError> {
    let mut last_tick = 0;
    loop {
        let woke = wait(waitset, Duration::from_millis(100))?;
        statuses.drain(|_, s: NodeStatus| {
            if s.sender() == Some(Sender::Controller(request.id)) && s.linked != 0 {
                last_tick = last_tick.max(s.tick);
            }
        })?;
        if woke == Woke::Terminate {
            return Err(join_interrupted(&request.out));
        }
        if let Some(status) = controller.poll() {
            let how = controller.describe_end(status);
            if status.success() {
                return Ok(JoinReport { id: request.id, last_tick, how });
            }
            return Err(PipelineError::ProcessDied {
                process: format!("controller {}", request.id),
                pid: controller.pid().as_raw() as u32,
                how,
                tick: last_tick,
                log: controller.log().to_path_buf(),
            });
        }
        if let Some(status) = link.poll() {
            return Err(PipelineError::ProcessDied {
                process: "auv-link".into(),
                pid: link.pid().as_raw() as u32,
                how: format!("{} (the loop at {} is out of reach)", link.describe_end(status), request.endpoint),
                tick: last_tick,
                log: link.log().to_path_buf(),
            });
        }
    }
}

fn join_interrupted(out: &Path) -> PipelineError {
    PipelineError::Interrupted {
        by: crate::signals::termination().unwrap_or("a stopping signal").to_owned(),
        ticks: 0,
        dir: out.to_path_buf(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_are_checked_where_they_are_read() {
        for good in [DEFAULT_ENDPOINT, "tls/vehicle.local:7447", "quic/[::1]:7447", "unixsock-stream//tmp/a.sock"] {
            assert_eq!(Endpoint::parse(good).unwrap().as_str(), good);
        }
        for (bad, says) in [
            ("127.0.0.1:7447", "is not a Zenoh endpoint"),
            ("http/host:80", "unknown protocol `http`"),
            ("tcp/127.0.0.1", "HOST:PORT"),
            ("tcp/127.0.0.1:0", "1–65535"),
            ("tcp/127.0.0.1:99999", "1–65535"),
            ("tcp/:7447", "HOST:PORT"),
            ("unixsock-stream/rel.sock", "absolute socket path"),
        ] {
            let error = Endpoint::parse(bad).unwrap_err();
            assert!(error.contains(says), "{bad}: {error}");
        }
        assert!(Endpoint::parse(DEFAULT_ENDPOINT).unwrap().is_local());
        assert!(Endpoint::parse("tcp/localhost:7447").unwrap().is_local());
        assert!(!Endpoint::parse("tcp/0.0.0.0:7447").unwrap().is_local());
        assert!(!Endpoint::parse("tcp/192.168.1.5:7447").unwrap().is_local());
    }
}
