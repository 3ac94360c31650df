//! The controller processes of one loop, as the supervisor manages them: start, watch,
//! stop, and answer for them (`auvctl controllers`, `swap`, `start-controller`,
//! `stop-controller`).

use super::PipelineError;
use super::child::ChildProcess;
use super::requests::FleetView;
use crate::ipc::{ControllerEntry, MAX_CONTROLLERS, NodeStatus};
use crate::plan::ControllerKind;
use nix::sys::signal::{Signal, kill};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitStatus;
use std::time::Duration;

struct Member {
    kind: ControllerKind,
    child: ChildProcess,
    generation: u32,
    last_tick: Option<u64>,
    p99_ns: u64,
    exit: Option<ExitStatus>,
}

/// The controllers of one loop, by id.
pub struct Fleet {
    bin_dir: PathBuf,
    plan: PathBuf,
    logs: PathBuf,
    members: BTreeMap<u32, Member>,
    generations: BTreeMap<u32, u32>,
}

impl Fleet {
    /// A fleet whose processes read the run plan `plan` and log into `logs/`.
    pub fn new(bin_dir: PathBuf, plan: PathBuf, logs: PathBuf) -> Self {
        Self { bin_dir, plan, logs, members: BTreeMap::new(), generations: BTreeMap::new() }
    }

    /// Starts controller `id` running `kind` and returns its pid.
    pub fn start(&mut self, id: u32, kind: ControllerKind) -> Result<u32, String> {
        if id == 0 {
            return Err("controller ids start at 1".into());
        }
        if self.members.get(&id).is_some_and(|m| m.exit.is_none()) {
            return Err(format!("controller {id} is already running"));
        }
        if self.members.values().filter(|m| m.exit.is_none()).count() >= MAX_CONTROLLERS {
            return Err(format!("already {MAX_CONTROLLERS} controllers running, the most one loop takes"));
        }
        let generation = self.generations.get(&id).map_or(1, |g| g + 1);
        // The kind always explicitly: a controller started later, or an id of the plan started
        // again with another scheme, is not what the plan says.
        let args = [
            "--plan".to_owned(),
            self.plan.display().to_string(),
            "--id".to_owned(),
            id.to_string(),
            "--generation".to_owned(),
            generation.to_string(),
            "--scheme".to_owned(),
            kind.name().to_owned(),
        ];
        let log = self.logs.join(format!("auv-controller-{id}.log"));
        let child =
            ChildProcess::spawn_logged("auv-controller", &self.bin_dir, &args, &log).map_err(|e| e.to_string())?;
        let pid = child.pid().as_raw() as u32;
        self.generations.insert(id, generation);
        self.members.insert(id, Member { kind, child, generation, last_tick: None, p99_ns: 0, exit: None });
        Ok(pid)
    }

    /// Notes a valid command of `id` for `tick`.
    pub fn note_command(&mut self, id: u32, generation: u32, tick: u64) {
        if let Some(m) = self.members.get_mut(&id).filter(|m| m.generation == generation && m.exit.is_none()) {
            m.last_tick = Some(m.last_tick.map_or(tick, |t| t.max(tick)));
        }
    }

    /// Notes the status of controller `id` (if it is this fleet's process with that id).
    pub fn note_status(&mut self, id: u32, status: &NodeStatus) {
        if let Some(m) = self.members.get_mut(&id).filter(|m| m.child.pid().as_raw() as u32 == status.pid) {
            m.p99_ns = status.p99_ns;
        }
    }

    /// Reaps controllers that exited since the last call; returns their ids, pids and exit
    /// statuses.
    pub fn reap(&mut self) -> Vec<(u32, u32, ExitStatus)> {
        let mut gone = Vec::new();
        for (id, m) in &mut self.members {
            if m.exit.is_none()
                && let Some(status) = m.child.poll()
            {
                m.exit = Some(status);
                gone.push((*id, m.child.pid().as_raw() as u32, status));
            }
        }
        gone
    }

    /// Whether `id` runs.
    pub fn alive(&self, id: u32) -> bool {
        self.members.get(&id).is_some_and(|m| m.exit.is_none())
    }

    /// Whether `id` ever ran.
    pub fn known(&self, id: u32) -> bool {
        self.members.contains_key(&id)
    }

    /// The last tick `id` answered.
    pub fn last_tick(&self, id: u32) -> Option<u64> {
        self.members.get(&id).and_then(|m| m.last_tick)
    }

    /// The scheme name of `id` (`noop` for the no-op controller, `?` for an unknown id).
    pub fn scheme_name(&self, id: u32) -> &'static str {
        self.members.get(&id).map_or("?", |m| m.kind.name())
    }

    /// The ids of the running controllers.
    pub fn running(&self) -> Vec<u32> {
        self.members.iter().filter(|(_, m)| m.exit.is_none()).map(|(id, _)| *id).collect()
    }

    /// The lowest-id controller other than `active` that runs and answered tick `tick` or
    /// the one before: the standby a failover goes to.
    pub fn healthy_standby(&self, active: u32, tick: u64) -> Option<u32> {
        self.members
            .iter()
            .find(|(id, m)| **id != active && m.exit.is_none() && m.last_tick.is_some_and(|t| t + 1 >= tick))
            .map(|(id, _)| *id)
    }

    /// Asks `id` to exit (SIGTERM; it flushes its histograms).
    pub fn terminate(&mut self, id: u32) {
        if let Some(m) = self.members.get(&id).filter(|m| m.exit.is_none()) {
            let _ = kill(m.child.pid(), Signal::SIGTERM);
        }
    }

    /// Stops every controller (SIGTERM after `grace`, then SIGKILL) and reaps it.
    pub fn finish_all(&mut self, grace: Duration) {
        for m in self.members.values_mut() {
            if m.exit.is_none() {
                m.exit = Some(m.child.finish(grace));
            }
        }
    }

    /// The table `auvctl controllers` shows: the running controllers, then as many exited
    /// ones as fit.
    pub fn entries(&self, active: u32) -> Vec<ControllerEntry> {
        let running = self.members.iter().filter(|(_, m)| m.exit.is_none());
        let exited = self.members.iter().filter(|(_, m)| m.exit.is_some());
        running
            .chain(exited)
            .take(MAX_CONTROLLERS)
            .map(|(id, m)| ControllerEntry {
                id: *id,
                scheme: m.kind.code(),
                role: if m.exit.is_some() {
                    ControllerEntry::EXITED
                } else if *id == active {
                    ControllerEntry::ACTIVE
                } else if m.last_tick.is_none() {
                    ControllerEntry::STARTING
                } else {
                    ControllerEntry::STANDBY
                },
                pid: m.child.pid().as_raw() as u32,
                last_tick: m.last_tick.unwrap_or(u64::MAX),
                p99_ns: m.p99_ns,
            })
            .collect()
    }

    /// The log tail of `id` (for error messages).
    pub fn log_tail(&self, id: u32) -> String {
        self.members.get(&id).map(|m| m.child.log_tail()).unwrap_or_default()
    }
}

impl FleetView for Fleet {
    fn running(&self) -> Vec<u32> {
        Fleet::running(self)
    }
    fn known(&self, id: u32) -> bool {
        Fleet::known(self, id)
    }
    fn alive(&self, id: u32) -> bool {
        Fleet::alive(self, id)
    }
    fn answered(&self, id: u32) -> bool {
        self.last_tick(id).is_some()
    }
    fn healthy_standby(&self, active: u32, tick: u64) -> Option<u32> {
        Fleet::healthy_standby(self, active, tick)
    }
}

/// Converts a spawn failure for the supervisor's own start-up.
pub fn start_error(id: u32, message: String) -> PipelineError {
    PipelineError::Process(format!("cannot start controller {id}: {message}"))
}
