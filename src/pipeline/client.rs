//! The `auvctl` side of the control requests (`controllers`, `start-controller`, `swap`,
//! `stop-controller`): one request to the running loop's supervisor, one answer.

use super::PipelineError;
use crate::exit::Exit;
use crate::ipc::waiting::{attach, new_waitset, wait};
use crate::ipc::{ControlRequest, ControlResponse, ControllerEntry, Domain, LAYOUT_VERSION, Services, Woke};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Why a request to a running loop did not go through.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// The supervisor refused it (nothing changed); the reason is its answer.
    #[error("refused: {0}")]
    Refused(String),
    /// The directory is not a run directory (no `config/iceoryx2.toml` naming its domain).
    #[error("{}: not a run directory of `auvctl run` (no readable config/iceoryx2.toml): {reason}", dir.display())]
    NotARun {
        /// The directory.
        dir: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// Nobody answered: the loop has ended, or never ran in this domain.
    #[error(
        "no answer from the supervisor of domain {domain} within {timeout:?}: is the loop still running? \
         (`auvctl run --out DIR` names its domain in DIR/config/iceoryx2.toml)"
    )]
    NoAnswer {
        /// The domain.
        domain: String,
        /// How long it waited.
        timeout: Duration,
    },
    /// A stopping signal arrived first.
    #[error("interrupted by {0} before the supervisor answered")]
    Interrupted(String),
    /// The controller waited for exited first.
    #[error("controller {0} exited before it answered")]
    Exited(u32),
    /// The controller waited for did not answer in time.
    #[error("controller {id} has not answered within {timeout:?}")]
    Silent {
        /// The controller.
        id: u32,
        /// How long it waited.
        timeout: Duration,
    },
    /// The transport failed.
    #[error(transparent)]
    Pipeline(#[from] PipelineError),
}

impl ClientError {
    /// The exit code ([`crate::exit`]).
    pub fn exit(&self) -> Exit {
        match self {
            ClientError::Refused(_) | ClientError::NotARun { .. } | ClientError::NoAnswer { .. } => Exit::Usage,
            ClientError::Interrupted(_) => Exit::Interrupted,
            ClientError::Exited(_) => Exit::Died,
            ClientError::Silent { .. } => Exit::Failed,
            ClientError::Pipeline(e) => e.exit(),
        }
    }
}

impl From<crate::ipc::IpcError> for ClientError {
    fn from(e: crate::ipc::IpcError) -> Self {
        ClientError::Pipeline(e.into())
    }
}

/// The domain of the loop whose run directory is `dir`, from its `config/iceoryx2.toml`: the
/// root path written there (so a reader finds the run wherever its runtime directory was)
/// and the name from it (older files without a root: from the prefix).
pub fn domain_of_run(dir: &Path) -> Result<Domain, ClientError> {
    let not_a_run = |reason: String| ClientError::NotARun { dir: dir.to_path_buf(), reason };
    let path = dir.join("config/iceoryx2.toml");
    let text = std::fs::read_to_string(&path).map_err(|e| not_a_run(e.to_string()))?;
    let value = |key: &str| {
        text.lines()
            .find_map(|l| l.trim().strip_prefix(key)?.trim_start().strip_prefix('='))
            .map(|v| v.trim().trim_matches('"'))
    };
    let root = value("root-path").map(std::path::PathBuf::from);
    if let Some(root) = root
        && let Some(name) = root.file_name().map(|n| n.to_string_lossy().into_owned())
    {
        return Ok(Domain::with_root(&name, root)?);
    }
    let prefix = value("prefix").ok_or_else(|| not_a_run("no prefix line".into()))?;
    let name = prefix.strip_prefix("auv_").and_then(|p| p.strip_suffix('_')).unwrap_or(prefix).replace('_', "-");
    Domain::new(&name).map_err(|e| not_a_run(e.to_string()))
}

/// Sends `request` to the supervisor of `domain` and waits up to `timeout` for its answer; a
/// refusal is [`ClientError::Refused`].
pub fn request(
    domain: &Domain,
    mut request: ControlRequest,
    timeout: Duration,
) -> Result<ControlResponse, ClientError> {
    let services = Services::open(domain, &format!("auvctl-client-{}", std::process::id()))?;
    let answers = services.control_response()?.inbox()?;
    let requests = services.control_request()?.outbox()?;
    let waitset = new_waitset()?;
    let _guard = attach(&waitset, answers.listener())?;
    request.layout_version = LAYOUT_VERSION;
    // Unique among the clients of one loop: the process id and the clock's low bits.
    let nanos = crate::clock::wall().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.subsec_nanos());
    request.request_id = u64::from(std::process::id()) << 32 | u64::from(nanos);
    let deadline = crate::clock::now() + timeout;
    let mut sent_at: Option<Instant> = None;
    loop {
        // Resend every 200 ms until answered: the first sample can precede the connection
        // to a supervisor that has not yet seen this new publisher. The supervisor answers a
        // repeated request id from its memory, so a resent request acts once.
        if sent_at.is_none_or(|t| t.elapsed() >= Duration::from_millis(200)) {
            requests.send(request)?;
            sent_at = Some(crate::clock::now());
        }
        let mut answer = None;
        answers.drain(|_, r: ControlResponse| {
            if r.request_id == request.request_id {
                answer = Some(r);
            }
        })?;
        if let Some(answer) = answer {
            if answer.status != 0 {
                return Err(ClientError::Refused(answer.message()));
            }
            return Ok(answer);
        }
        let now = crate::clock::now();
        if now >= deadline {
            return Err(ClientError::NoAnswer { domain: domain.name().to_owned(), timeout });
        }
        if wait(&waitset, (deadline - now).min(Duration::from_millis(200)))? == Woke::Terminate {
            return Err(ClientError::Interrupted(crate::signals::termination().unwrap_or("a signal").to_owned()));
        }
    }
}

/// Waits until controller `id` of the loop in `domain` has answered (it is a standby or the
/// active one), asking the supervisor every 50 ms for at most `timeout`. A controller that
/// exits meanwhile, or does not answer in time, is an error.
pub fn wait_until_answering(domain: &Domain, id: u32, timeout: Duration) -> Result<(), ClientError> {
    let deadline = crate::clock::now() + timeout;
    loop {
        let list = ControlRequest { op: ControlRequest::LIST, ..ControlRequest::default() };
        let answer =
            request(domain, list, deadline.saturating_duration_since(crate::clock::now()).max(Duration::from_secs(1)))?;
        let entry = answer.controllers[..answer.count as usize].iter().find(|e| e.id == id);
        match entry.map(|e| e.role) {
            Some(ControllerEntry::STANDBY | ControllerEntry::ACTIVE) => return Ok(()),
            Some(ControllerEntry::EXITED) | None => return Err(ClientError::Exited(id)),
            _ => {}
        }
        if crate::clock::now() >= deadline {
            return Err(ClientError::Silent { id, timeout });
        }
        if let Some(signal) = crate::signals::termination() {
            return Err(ClientError::Interrupted(signal.to_owned()));
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The controller table of an answer (the language read from each running process).
pub fn format_controllers(answer: &ControlResponse) -> String {
    let mut out = format!("plant at tick {}, active controller {}\n", answer.tick, answer.active_id);
    let _ = writeln!(
        out,
        "{:>4}  {:<6} {:<8} {:<16} {:<9} {:>8} {:>10} {:>12}",
        "id", "scheme", "language", "where", "role", "pid", "last tick", "p99 compute"
    );
    for e in &answer.controllers[..answer.count as usize] {
        let scheme = crate::plan::ControllerKind::from_code(e.scheme).map_or("?", |k| k.name());
        let role = match e.role {
            ControllerEntry::ACTIVE => "active",
            ControllerEntry::STANDBY => "standby",
            ControllerEntry::STARTING => "starting",
            _ => "exited",
        };
        let last = if e.last_tick == u64::MAX { "–".to_owned() } else { e.last_tick.to_string() };
        let p99 = if e.p99_ns == 0 { "–".to_owned() } else { format!("{:.1} µs", e.p99_ns as f64 / 1e3) };
        // From the process on this host (the supervisor's and this client's): `rust`, `python`,
        // …; one linked from another host is the `auv-controller` that `auvctl join` started.
        let language = match (e.role, e.linked) {
            (ControllerEntry::EXITED, _) => "–".to_owned(),
            (_, 0) => crate::process::language(e.pid),
            _ => "rust".to_owned(),
        };
        let place = if e.linked == 0 { "local".to_owned() } else { format!("link:{}", crate::ipc::host_text(&e.host)) };
        let _ = writeln!(
            out,
            "{:>4}  {:<6} {:<8} {:<16} {:<9} {:>8} {:>10} {:>12}",
            e.id, scheme, language, place, role, e.pid, last, p99
        );
    }
    out
}
