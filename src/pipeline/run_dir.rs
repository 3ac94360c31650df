//! The run directory and the run's iceoryx2 files, as the supervisor keeps them: the directory
//! made ready for a run, the stale domains of dead runs removed, this run's domain files
//! removed at its end, and the files it reads back (`events.jsonl`, `plant.json`, `.hlog`).

use super::PipelineError;
use crate::ipc::Domain;
use crate::record::events::{EventWriter, read_events};
use crate::record::file_error;
use crate::record::latency::{LatencySummary, read_interval_log, summarize};
use crate::record::lock::{DirLock, LOCK_FILE};
use crate::record::plant_report::PlantReport;
use std::fs;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// What a run writes into its directory: `--force` removes these first, so that nothing of
/// an earlier run (a latency log, an injected event) is mistaken for this one's.
const RUN_FILES: [&str; 14] = [
    "plan.toml",
    "link.key",
    "trajectory.csv",
    "timing.csv",
    "run.log",
    "plant.json",
    "summary.json",
    "events.jsonl",
    "injected.jsonl",
    "config.toml",
    "latency",
    "logs",
    "config",
    "report",
];

/// Claims `out` for a run and makes it ready: refused, with nothing written, if another run
/// holds it or (without `force`) it holds files ([`DirLock::claim`]); with `force`, emptied of
/// an earlier run's files. The lock returned keeps every other run out until it is dropped,
/// so no live run's files are touched.
pub(crate) fn prepare_directory(out: &Path, force: bool) -> Result<DirLock, PipelineError> {
    debug_assert!(!RUN_FILES.contains(&LOCK_FILE));
    let lock = DirLock::claim(out, force)?;
    if force {
        for name in RUN_FILES {
            let path = out.join(name);
            let removed = if path.is_dir() { fs::remove_dir_all(&path) } else { fs::remove_file(&path) };
            match removed {
                Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(file_error(path)(e).into()),
                _ => {}
            }
        }
    }
    for dir in [out.to_path_buf(), out.join("latency"), out.join("logs"), out.join("config")] {
        fs::create_dir_all(&dir).map_err(file_error(dir))?;
    }
    Ok(lock)
}

/// Where a process of the loop keeps its reserve ([`crate::record::reserve`]): beside its log
/// `logs/<log_name>`.
pub(crate) fn reserve_path(run_dir: &Path, log_name: &str) -> PathBuf {
    run_dir.join("logs").join(format!(".{log_name}.reserve"))
}

/// A domain directory younger than this is never cleaned: its first node may be starting.
pub const STALE_AFTER: Duration = Duration::from_secs(2);

/// Removes the files of earlier runs' domains whose processes are all gone (a run killed
/// before it could clean up), in this user's runtime directory only, and the `global_mgmt`
/// segments of this user that no domain root claims any more (see
/// [`crate::ipc::domain::remove_orphaned_shared_memory`]). A domain with a live node, or
/// younger than [`STALE_AFTER`], is left alone: deleting a live run's files would corrupt it.
/// Once per process: an experiment's hundreds of loops need it before the first only (their
/// own domains each clean up after themselves), and every listing of another run's nodes is
/// time the loop does not tick.
pub fn clean_stale_domains() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(clean_stale_domains_now);
}

fn clean_stale_domains_now() {
    let base = crate::ipc::runtime_dir();
    for entry in fs::read_dir(&base).into_iter().flatten().flatten() {
        let young = entry
            .metadata()
            .and_then(|m| m.modified())
            .map(|t| t.elapsed().unwrap_or_default() < STALE_AFTER)
            .unwrap_or(true);
        let Ok(domain) = Domain::new(&entry.file_name().to_string_lossy()) else { continue };
        if young || domain.live_nodes() > 0 {
            continue;
        }
        if domain.remove_files().is_ok() {
            tracing::info!(domain = domain.name(), "removed the files of a dead run");
        }
    }
    // Every place a root of this user can be claims its domains: with and without
    // XDG_RUNTIME_DIR, and the /tmp/auvmpc-<uid> and shared /tmp/auvmpc of earlier versions.
    let uid = crate::ipc::domain::user_id();
    let roots = [
        base,
        crate::ipc::domain::fallback_runtime_dir(uid),
        PathBuf::from(format!("/tmp/auvmpc-{uid}")),
        PathBuf::from("/tmp/auvmpc"),
    ];
    for prefix in crate::ipc::domain::remove_orphaned_shared_memory(&roots, STALE_AFTER) {
        tracing::info!(prefix, "removed shared memory of a domain without a root");
    }
}

/// Removes the run's domain files when the run ends, however it ends: declared before the
/// run's processes, it is dropped after they are reaped.
pub(crate) struct DomainFiles(pub(crate) Domain);

impl Drop for DomainFiles {
    fn drop(&mut self) {
        remove_domain_files(&self.0);
    }
}

/// How long a finished run waits for outside readers to detach before leaving its files.
const READERS_DETACH: Duration = Duration::from_secs(2);

/// Removes the files of a finished run's domain, once no node is alive in it. An outside
/// reader (a monitor, scripts/watch_state.py, `iox2`) may still be attached, and deleting
/// the files under a live node corrupts it; if one stays past [`READERS_DETACH`], the files
/// are left to a later run's [`clean_stale_domains`].
fn remove_domain_files(domain: &Domain) {
    if domain.iceoryx_config().is_err() {
        return; // not a directory of ours: nothing of this run can be in it
    }
    let limit = crate::clock::now() + READERS_DETACH;
    while domain.live_nodes() > 0 {
        if crate::clock::now() > limit {
            tracing::info!(
                domain = domain.name(),
                "a reader is still attached; leaving the domain's files to a later run"
            );
            return;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    if let Err(e) = domain.remove_files() {
        tracing::warn!("could not remove the files of domain {}: {e}", domain.name());
    }
}

/// `events.jsonl`, with errors that name it.
pub(crate) struct EventLog {
    writer: EventWriter,
    path: PathBuf,
}

impl EventLog {
    pub(crate) fn create(path: &Path) -> Result<Self, PipelineError> {
        Ok(Self { writer: EventWriter::create(path).map_err(file_error(path))?, path: path.to_path_buf() })
    }

    pub(crate) fn write(
        &mut self,
        tick: u64,
        event: &str,
        id: u32,
        scheme: &str,
        detail: &str,
    ) -> Result<(), PipelineError> {
        Ok(self.writer.write(tick, event, id, scheme, detail).map_err(file_error(self.path.clone()))?)
    }
}

/// The file the estimator leaves when its estimate became non-finite, so that the supervisor
/// can tell that death from any other (JSON of [`crate::estimate::EstimateDiverged`]).
pub(crate) const ESTIMATE_DIVERGED_FILE: &str = "estimate_diverged.json";

/// Records the estimator's divergence in `out` (best effort: its log says it too).
pub(crate) fn write_estimate_diverged(out: &Path, diverged: &crate::estimate::EstimateDiverged) {
    let path = out.join(ESTIMATE_DIVERGED_FILE);
    let json = crate::record::to_json(diverged);
    if let Err(e) = fs::write(&path, json + "\n") {
        tracing::warn!("cannot write {}: {e}", path.display());
    }
}

/// The estimator's divergence, if it left one.
pub(crate) fn read_estimate_diverged(out: &Path) -> Option<crate::estimate::EstimateDiverged> {
    serde_json::from_str(&fs::read_to_string(out.join(ESTIMATE_DIVERGED_FILE)).ok()?).ok()
}

pub(crate) fn read_plant_report(out: &Path) -> Option<PlantReport> {
    serde_json::from_str(&fs::read_to_string(out.join("plant.json")).ok()?).ok()
}

/// The scheme of a controller started (or joined) during the run, from the supervisor's event log.
pub(crate) fn scheme_from_log(out: &Path, id: u32) -> String {
    read_events(&out.join("events.jsonl"))
        .unwrap_or_default()
        .into_iter()
        .find(|e| (e.event == "start_request" || e.event == "controller_joined") && e.id == id)
        .map_or_else(|| "?".into(), |e| e.scheme)
}

pub(crate) fn hdr_summary(path: &Path) -> LatencySummary {
    fs::read(path).ok().and_then(|bytes| read_interval_log(&bytes).ok()).map(|(h, _)| summarize(&h)).unwrap_or_default()
}
