//! The controller processes of one loop, as the supervisor manages them: start, watch,
//! stop, and answer for them (`auvctl controllers`, `swap`, `start-controller`,
//! `stop-controller`). Besides its own children, a fleet takes in controllers started outside
//! the supervisor (`scripts/py_controller.py`, an `auv-controller` started by hand, or one
//! joined over a link from another host by `auvctl join`) when their heartbeat arrives
//! ([`Fleet::join`]), and watches them by their pid — or, over a link, where the pid is
//! another host's, by their heartbeat ([`LINK_SILENCE`]).

use super::PipelineError;
use super::child::{ChildProcess, describe_exit};
use super::requests::FleetView;
use crate::ipc::{ControllerEntry, MAX_CONTROLLERS, NodeStatus, host_bytes};
use crate::plan::ControllerKind;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Silence after which a controller joined over a link counts as gone: its heartbeat comes at
/// least once a second (`StatusReporter`), so three missed ones mean the process or the link
/// died. Only the supervisor's view waits this long: the plant fails over at the first tick
/// whose command is missing.
pub const LINK_SILENCE: Duration = Duration::from_secs(3);

/// How the supervisor knows a controller process.
enum Origin {
    /// Its own child, with its log.
    Spawned(ChildProcess),
    /// Started outside the supervisor: known from its heartbeat, watched by its pid (on this
    /// host). Its commands count whatever their generation (it chose its own).
    Joined {
        /// Its process id.
        pid: u32,
        /// Its heartbeat said it finished.
        finished: bool,
    },
    /// Joined over a link from another host: its pid is that host's, so it is watched by its
    /// heartbeat.
    Linked {
        /// Its process id on its own host.
        pid: u32,
        /// Its host's name.
        host: String,
        /// When its last heartbeat arrived.
        heard: Instant,
        /// Its heartbeat said it finished.
        finished: bool,
    },
}

struct Member {
    kind: ControllerKind,
    origin: Origin,
    generation: u32,
    last_tick: Option<u64>,
    p99_ns: u64,
    exited: bool,
}

impl Member {
    fn pid(&self) -> u32 {
        match &self.origin {
            Origin::Spawned(child) => child.pid().as_raw() as u32,
            Origin::Joined { pid, .. } | Origin::Linked { pid, .. } => *pid,
        }
    }

    /// Whether `status` is this member's heartbeat.
    fn sent(&self, status: &NodeStatus) -> bool {
        let linked = matches!(self.origin, Origin::Linked { .. });
        self.pid() == status.pid && linked == (status.linked != 0)
    }

    fn host(&self) -> Option<&str> {
        match &self.origin {
            Origin::Linked { host, .. } => Some(host),
            _ => None,
        }
    }
}

/// A controller whose process ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Gone {
    /// Its id.
    pub id: u32,
    /// Its process id.
    pub pid: u32,
    /// How it ended (`exited with code 0`, `was killed by SIGKILL`, …).
    pub how: String,
    /// It ended as asked (exit code 0, or a joined one's finished heartbeat).
    pub success: bool,
}

/// The controllers of one loop, by id.
pub struct Fleet {
    bin_dir: PathBuf,
    plan: PathBuf,
    logs: PathBuf,
    members: BTreeMap<u32, Member>,
    generations: BTreeMap<u32, u32>,
    /// Outside processes already considered for joining: (linked, host, pid).
    considered: BTreeSet<(bool, [u8; crate::ipc::HOST_LEN], u32)>,
}

impl Fleet {
    /// A fleet whose processes read the run plan `plan` and log into `logs/`.
    pub fn new(bin_dir: PathBuf, plan: PathBuf, logs: PathBuf) -> Self {
        Self {
            bin_dir,
            plan,
            logs,
            members: BTreeMap::new(),
            generations: BTreeMap::new(),
            considered: BTreeSet::new(),
        }
    }

    /// Starts controller `id` running `kind` and returns its pid.
    pub fn start(&mut self, id: u32, kind: ControllerKind) -> Result<u32, String> {
        if id == 0 {
            return Err("controller ids start at 1".into());
        }
        if kind == ControllerKind::Custom {
            return Err("a custom controller runs outside auvctl: start it yourself (e.g. scripts/py_controller.py \
                        --scheme custom); it joins from its heartbeat"
                .into());
        }
        if self.alive(id) {
            return Err(format!("controller {id} is already running"));
        }
        if self.running().len() >= MAX_CONTROLLERS {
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
        let log = self.logs.join(super::controller_log_name(id));
        let child =
            ChildProcess::spawn_logged("auv-controller", &self.bin_dir, &args, &log).map_err(|e| e.to_string())?;
        let pid = child.pid().as_raw() as u32;
        self.generations.insert(id, generation);
        let origin = Origin::Spawned(child);
        self.members.insert(id, Member { kind, origin, generation, last_tick: None, p99_ns: 0, exited: false });
        Ok(pid)
    }

    /// Takes in `child`, a process serving loops given this loop already
    /// ([`ChildProcess::serve`]), as controller `id` running `kind` (generation 1).
    pub(crate) fn adopt(&mut self, id: u32, kind: ControllerKind, child: ChildProcess) {
        self.generations.insert(id, 1);
        let origin = Origin::Spawned(child);
        self.members.insert(id, Member { kind, origin, generation: 1, last_tick: None, p99_ns: 0, exited: false });
    }

    /// Gives back controller `id`'s process, if the fleet started or adopted it.
    pub(crate) fn release(&mut self, id: u32) -> Option<ChildProcess> {
        match self.members.remove(&id)?.origin {
            Origin::Spawned(child) => Some(child),
            _ => None,
        }
    }

    /// Takes in controller `id` (process `pid`, running `kind`), started outside the
    /// supervisor, from its first heartbeat; `linked` names the host of one that reached the
    /// loop over a link. Refused if the id is running already, the fleet is full, or a
    /// process said to be on this host is not running here.
    pub fn join(&mut self, id: u32, kind: ControllerKind, pid: u32, linked: Option<&str>) -> Result<(), String> {
        if id == 0 {
            return Err("controller ids start at 1".into());
        }
        if self.alive(id) {
            return Err(format!("controller {id} is already running (pid {})", self.members[&id].pid()));
        }
        if self.running().len() >= MAX_CONTROLLERS {
            return Err(format!("already {MAX_CONTROLLERS} controllers running, the most one loop takes"));
        }
        let origin = match linked {
            Some(host) => Origin::Linked { pid, host: host.to_owned(), heard: crate::clock::now(), finished: false },
            None if !crate::process::is_running(pid) => {
                return Err(format!("its process {pid} does not run on this host"));
            }
            None => Origin::Joined { pid, finished: false },
        };
        self.members.insert(id, Member { kind, origin, generation: 0, last_tick: None, p99_ns: 0, exited: false });
        Ok(())
    }

    /// True the first time it is asked about the sender of `status`: an outside process is
    /// considered for joining once (a refusal is not repeated on each of its heartbeats).
    pub fn first_sight(&mut self, status: &NodeStatus) -> bool {
        self.considered.insert((status.linked != 0, status.host, status.pid))
    }

    /// Notes a valid command of `id` for `tick`.
    pub fn note_command(&mut self, id: u32, generation: u32, tick: u64) {
        let current = |m: &&mut Member| m.generation == generation || !matches!(m.origin, Origin::Spawned(_));
        if let Some(m) = self.members.get_mut(&id).filter(|m| !m.exited).filter(current) {
            m.last_tick = Some(m.last_tick.map_or(tick, |t| t.max(tick)));
        }
    }

    /// Notes the status of controller `id`; false if no member with that id sent it (a
    /// controller this fleet does not know: one to [`Fleet::join`]).
    pub fn note_status(&mut self, id: u32, status: &NodeStatus) -> bool {
        let Some(m) = self.members.get_mut(&id).filter(|m| m.sent(status)) else { return false };
        m.p99_ns = status.p99_ns;
        match &mut m.origin {
            Origin::Joined { finished, .. } => *finished |= status.is_done(),
            Origin::Linked { finished, heard, .. } => {
                *finished |= status.is_done();
                *heard = crate::clock::now();
            }
            Origin::Spawned(_) => {}
        }
        true
    }

    /// Reaps controllers that exited since the last call (a joined one: its process no longer
    /// runs, or its heartbeat said it finished; a linked one: its heartbeat said it finished,
    /// or stopped for [`LINK_SILENCE`]).
    pub fn reap(&mut self) -> Vec<Gone> {
        let mut gone = Vec::new();
        for (id, m) in &mut self.members {
            if m.exited {
                continue;
            }
            let ended = match &mut m.origin {
                Origin::Spawned(child) => child.poll().map(|status| (describe_exit(status), status.success())),
                Origin::Joined { pid, finished } => {
                    if *finished {
                        Some(("finished (its heartbeat said so)".to_owned(), true))
                    } else if !crate::process::is_running(*pid) {
                        Some(("ended (started outside auvctl, so its exit status is unknown)".to_owned(), false))
                    } else {
                        None
                    }
                }
                Origin::Linked { finished, heard, host, .. } => {
                    if *finished {
                        Some(("finished (its heartbeat said so)".to_owned(), true))
                    } else if heard.elapsed() > LINK_SILENCE {
                        let silent = LINK_SILENCE.as_secs();
                        Some((format!("went silent over the link from {host} (no heartbeat for {silent} s)"), false))
                    } else {
                        None
                    }
                }
            };
            if let Some((how, success)) = ended {
                m.exited = true;
                gone.push(Gone { id: *id, pid: m.pid(), how, success });
            }
        }
        gone
    }

    /// (id, pid) of every running controller, the pid as iceoryx2 stamps its samples
    /// ([`crate::ipc::senders`]): its own process's, or for one joined over the link, the
    /// loop's link (`link`), which publishes its commands and heartbeats here.
    pub fn registered(&self, link: u32) -> impl Iterator<Item = (u32, u32)> + '_ {
        self.members.iter().filter(|(_, m)| !m.exited).map(move |(&id, m)| match m.origin {
            Origin::Linked { .. } => (id, link),
            _ => (id, crate::ipc::senders::iceoryx_pid(m.pid())),
        })
    }

    /// Whether `id` runs.
    pub fn alive(&self, id: u32) -> bool {
        self.members.get(&id).is_some_and(|m| !m.exited)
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

    /// How many running controllers are linked from another host.
    pub fn linked(&self) -> usize {
        self.members.values().filter(|m| !m.exited && m.host().is_some()).count()
    }

    /// The ids of the running controllers.
    pub fn running(&self) -> Vec<u32> {
        self.members.iter().filter(|(_, m)| !m.exited).map(|(id, _)| *id).collect()
    }

    /// The lowest-id controller other than `active` that runs and answered tick `tick` or
    /// the one before: the standby a failover goes to.
    pub fn healthy_standby(&self, active: u32, tick: u64) -> Option<u32> {
        self.members
            .iter()
            .find(|(id, m)| **id != active && !m.exited && m.last_tick.is_some_and(|t| t + 1 >= tick))
            .map(|(id, _)| *id)
    }

    /// Asks `id` to exit (SIGTERM; it flushes its histograms).
    pub fn terminate(&mut self, id: u32) {
        if let Some(m) = self.members.get(&id).filter(|m| !m.exited) {
            let _ = kill(Pid::from_raw(i32::try_from(m.pid()).unwrap_or(i32::MAX)), Signal::SIGTERM);
        }
    }

    /// Stops every controller: its own children by SIGTERM after `grace`, then SIGKILL, and
    /// reaps them; a joined one (not its child, it exits on the STOP order) is waited for up
    /// to `grace`, so that its latency files are complete before the summary reads them. A
    /// linked one is not waited for: its files are on its own host, and it ends on the STOP
    /// order the link carries to it (or when the link ends).
    pub fn finish_all(&mut self, grace: Duration) {
        for m in self.members.values_mut().filter(|m| !m.exited) {
            if let Origin::Spawned(child) = &mut m.origin {
                // A process serving loops ends its loop and serves on.
                child.end_loop(grace);
            }
        }
        let until = crate::clock::now() + grace;
        for m in self.members.values_mut().filter(|m| !m.exited) {
            if let Origin::Joined { pid, .. } = m.origin {
                while crate::process::is_running(pid) && crate::clock::now() < until {
                    std::thread::sleep(Duration::from_millis(5));
                }
            }
            m.exited = true;
        }
    }

    /// Ends every controller process for good: one serving loops is told there are no more
    /// and given `grace` to exit; any other is stopped as [`Self::finish_all`] stops it.
    pub(crate) fn close_all(&mut self, grace: Duration) {
        for m in self.members.values_mut().filter(|m| !m.exited) {
            if let Origin::Spawned(child) = &mut m.origin {
                child.close(grace);
            }
        }
        self.finish_all(grace);
    }

    /// The table `auvctl controllers` shows: the running controllers, then as many exited
    /// ones as fit.
    pub fn entries(&self, active: u32) -> Vec<ControllerEntry> {
        let running = self.members.iter().filter(|(_, m)| !m.exited);
        let exited = self.members.iter().filter(|(_, m)| m.exited);
        running
            .chain(exited)
            .take(MAX_CONTROLLERS)
            .map(|(id, m)| ControllerEntry {
                id: *id,
                scheme: m.kind.code(),
                role: if m.exited {
                    ControllerEntry::EXITED
                } else if *id == active {
                    ControllerEntry::ACTIVE
                } else if m.last_tick.is_none() {
                    ControllerEntry::STARTING
                } else {
                    ControllerEntry::STANDBY
                },
                pid: m.pid(),
                last_tick: m.last_tick.unwrap_or(u64::MAX),
                p99_ns: m.p99_ns,
                linked: u32::from(m.host().is_some()),
                padding: 0,
                host: host_bytes(m.host().unwrap_or_default()),
            })
            .collect()
    }

    /// The log file of `id`, if the fleet started or adopted it (a joined one's is not ours).
    pub fn log(&self, id: u32) -> PathBuf {
        match self.members.get(&id).map(|m| &m.origin) {
            Some(Origin::Spawned(child)) => child.log().to_path_buf(),
            _ => PathBuf::new(),
        }
    }

    /// The log tail of `id` (for error messages; a joined one's log is not ours).
    pub fn log_tail(&self, id: u32) -> String {
        match self.members.get(&id).map(|m| &m.origin) {
            Some(Origin::Spawned(child)) => child.log_tail(),
            Some(Origin::Joined { pid, .. }) => format!("started outside auvctl as pid {pid}; see its own output"),
            Some(Origin::Linked { pid, host, .. }) => {
                format!("joined over the link from {host} as pid {pid} there; see auvctl join's output on {host}")
            }
            None => String::new(),
        }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::Scheme;

    fn status(id: u32, pid: u32, phase: u32) -> NodeStatus {
        NodeStatus { role: NodeStatus::CONTROLLER, id, pid, phase, p99_ns: 7, ..NodeStatus::default() }
    }

    #[test]
    fn a_controller_started_outside_joins_once_and_leaves_with_its_heartbeat() {
        let mut fleet = Fleet::new(PathBuf::new(), PathBuf::new(), PathBuf::new());
        let lmpc = ControllerKind::Scheme(Scheme::Lmpc);
        let me = std::process::id();
        assert!(!fleet.note_status(2, &status(2, me, NodeStatus::READY)), "unknown until it joins");
        let first = status(2, me, NodeStatus::READY);
        assert!(fleet.first_sight(&first) && !fleet.first_sight(&first), "considered once");
        assert!(fleet.join(2, lmpc, 0, None).unwrap_err().contains("does not run on this host"));
        fleet.join(2, lmpc, me, None).unwrap();
        assert!(fleet.join(2, lmpc, me, None).unwrap_err().contains(&format!("already running (pid {me})")));
        assert!(fleet.note_status(2, &status(2, me, NodeStatus::RUNNING)));
        // Its commands count whatever generation it chose.
        fleet.note_command(2, 9, 41);
        assert_eq!(fleet.last_tick(2), Some(41));
        let entry = fleet.entries(1)[0];
        assert_eq!((entry.id, entry.pid, entry.role, entry.p99_ns), (2, me, ControllerEntry::STANDBY, 7));
        assert_eq!(fleet.healthy_standby(1, 42), Some(2));
        assert!(fleet.reap().is_empty(), "it still runs");
        fleet.note_status(2, &status(2, me, NodeStatus::FINISHED));
        let gone = fleet.reap();
        assert_eq!(gone.len(), 1);
        assert_eq!((gone[0].id, gone[0].pid, gone[0].success), (2, me, true));
        assert!(!fleet.alive(2) && fleet.known(2));
        assert_eq!(fleet.entries(1)[0].role, ControllerEntry::EXITED);
        assert_eq!(fleet.healthy_standby(1, 42), None);
    }

    #[test]
    fn a_controller_joined_over_a_link_is_watched_by_its_heartbeat() {
        let mut fleet = Fleet::new(PathBuf::new(), PathBuf::new(), PathBuf::new());
        let lmpc = ControllerKind::Scheme(Scheme::Lmpc);
        // A pid of another host: nothing runs under it here, and that is no reason to refuse.
        let remote = NodeStatus { linked: 1, host: host_bytes("vehicle"), ..status(3, 0, NodeStatus::READY) };
        assert!(fleet.first_sight(&remote));
        let local_twin = status(3, 0, NodeStatus::READY);
        assert!(fleet.first_sight(&local_twin), "a local process with that pid is another sender");
        fleet.join(3, lmpc, 0, Some("vehicle")).unwrap();
        assert!(fleet.note_status(3, &remote));
        assert!(!fleet.note_status(3, &local_twin), "the same pid on this host is not the linked member");
        let entry = fleet.entries(1)[0];
        assert_eq!((entry.linked, crate::ipc::host_text(&entry.host)), (1, "vehicle".to_owned()));
        assert!(fleet.log_tail(3).contains("over the link from vehicle"));
        assert!(fleet.reap().is_empty(), "heard just now");
        // Silence past LINK_SILENCE: gone, not a success.
        if let Some(Member { origin: Origin::Linked { heard, .. }, .. }) = fleet.members.get_mut(&3) {
            *heard -= LINK_SILENCE + Duration::from_millis(10);
        }
        let gone = fleet.reap();
        assert_eq!(gone.len(), 1);
        assert!(!gone[0].success && gone[0].how.contains("went silent over the link from vehicle"), "{:?}", gone[0]);
        assert!(!fleet.alive(3));
    }
}
