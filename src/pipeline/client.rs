//! The `auvctl` side of the control requests (`controllers`, `start-controller`, `swap`,
//! `stop-controller`): one request to the running loop's supervisor, one answer.

use super::PipelineError;
use crate::ipc::{ControlRequest, ControlResponse, ControllerEntry, Domain, LAYOUT_VERSION, Services};
use std::fmt::Write as _;
use std::path::Path;
use std::time::{Duration, Instant};

/// The domain of the loop whose run directory is `dir`, from its `config/iceoryx2.toml`: the
/// root path written there (so a reader finds the run wherever its runtime directory was)
/// and the name from it (older files without a root: from the prefix).
pub fn domain_of_run(dir: &Path) -> Result<Domain, PipelineError> {
    let path = dir.join("config/iceoryx2.toml");
    let text = std::fs::read_to_string(&path).map_err(|source| PipelineError::Io { path: path.clone(), source })?;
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
    let prefix =
        value("prefix").ok_or_else(|| PipelineError::Process(format!("{}: no prefix line", path.display())))?;
    let name = prefix.strip_prefix("auv_").and_then(|p| p.strip_suffix('_')).unwrap_or(prefix).replace('_', "-");
    Ok(Domain::new(&name)?)
}

/// Sends `request` to the supervisor of `domain` and waits up to `timeout` for its answer.
pub fn request(
    domain: &Domain,
    mut request: ControlRequest,
    timeout: Duration,
) -> Result<ControlResponse, PipelineError> {
    let services = Services::open(domain, &format!("auvctl-client-{}", std::process::id()))?;
    let answers = services.control_response.inbox()?;
    let requests = services.control_request.outbox()?;
    let waitset = super::new_waitset()?;
    let _guard = super::attach(&waitset, answers.listener())?;
    request.layout_version = LAYOUT_VERSION;
    // Unique among the clients of one loop: the process id and the clock's low bits.
    let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.subsec_nanos());
    request.request_id = u64::from(std::process::id()) << 32 | u64::from(nanos);
    let deadline = Instant::now() + timeout;
    let mut sent_at: Option<Instant> = None;
    loop {
        // Resend every 200 ms until answered: the first sample can precede the connection
        // to a supervisor that has not yet seen this new publisher. The supervisor answers a
        // repeated request id from its memory, so a resent request acts once.
        if sent_at.is_none_or(|t| t.elapsed() >= Duration::from_millis(200)) {
            requests.send(request)?;
            sent_at = Some(Instant::now());
        }
        let mut answer = None;
        answers.drain(|_, r: ControlResponse| {
            if r.request_id == request.request_id {
                answer = Some(r);
            }
        })?;
        if let Some(answer) = answer {
            return Ok(answer);
        }
        let now = Instant::now();
        if now >= deadline {
            return Err(PipelineError::Process(format!(
                "no answer from the supervisor of domain {} within {timeout:?}: is the loop still running?",
                domain.name()
            )));
        }
        if super::wait(&waitset, (deadline - now).min(Duration::from_millis(200)))? == super::Woke::Terminate {
            return Err(PipelineError::Process("interrupted before the supervisor answered".into()));
        }
    }
}

/// Waits until controller `id` of the loop in `domain` has answered (it is a standby or the
/// active one), asking the supervisor every 50 ms for at most `timeout`. A controller that
/// exits meanwhile, or does not answer in time, is an error.
pub fn wait_until_answering(domain: &Domain, id: u32, timeout: Duration) -> Result<(), PipelineError> {
    let deadline = Instant::now() + timeout;
    loop {
        let list = ControlRequest { op: ControlRequest::LIST, ..ControlRequest::default() };
        let answer =
            request(domain, list, deadline.saturating_duration_since(Instant::now()).max(Duration::from_secs(1)))?;
        let entry = answer.controllers[..answer.count as usize].iter().find(|e| e.id == id);
        match entry.map(|e| e.role) {
            Some(ControllerEntry::STANDBY | ControllerEntry::ACTIVE) => return Ok(()),
            Some(ControllerEntry::EXITED) | None => {
                return Err(PipelineError::Process(format!("controller {id} exited before it answered")));
            }
            _ => {}
        }
        if Instant::now() >= deadline {
            return Err(PipelineError::Process(format!("controller {id} has not answered within {timeout:?}")));
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The controller table of an answer.
pub fn format_controllers(answer: &ControlResponse) -> String {
    let mut out = format!("plant at tick {}, active controller {}\n", answer.tick, answer.active_id);
    let _ = writeln!(
        out,
        "{:>4}  {:<6} {:<9} {:>8} {:>10} {:>12}",
        "id", "scheme", "role", "pid", "last tick", "p99 compute"
    );
    for e in &answer.controllers[..answer.count as usize] {
        let scheme = crate::control::Scheme::from_code(e.scheme).map_or("noop", |s| s.name());
        let role = match e.role {
            ControllerEntry::ACTIVE => "active",
            ControllerEntry::STANDBY => "standby",
            ControllerEntry::STARTING => "starting",
            _ => "exited",
        };
        let last = if e.last_tick == u64::MAX { "–".to_owned() } else { e.last_tick.to_string() };
        let p99 = if e.p99_ns == 0 { "–".to_owned() } else { format!("{:.1} µs", e.p99_ns as f64 / 1e3) };
        let _ = writeln!(out, "{:>4}  {:<6} {:<9} {:>8} {:>10} {:>12}", e.id, scheme, role, e.pid, last, p99);
    }
    out
}
