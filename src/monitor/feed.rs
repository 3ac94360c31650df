//! Subscribing a monitor to a running loop: subscribers and listeners only (no publisher,
//! no service created), so attaching or detaching — or being killed — cannot change what the
//! loop does. The topics overwrite a slow subscriber's oldest samples rather than block.

use super::MonitorState;
use crate::ipc::Woke;
use crate::ipc::waiting::{attach, new_waitset, wait};
use crate::ipc::{
    Command, CommandHeader, Domain, Estimate, IpcError, NodeStatus, PlantState, Services, Supervisor, SwitchEvent,
};
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// A controller without a heartbeat for this long is shown as silent (they beat ≥ 1/s).
pub const SILENT_AFTER: Duration = Duration::from_secs(3);

/// How long after the plant's last state the monitor waits for the controllers' exits before
/// its last snapshot.
const SETTLE: Duration = Duration::from_millis(500);

/// Why watching stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum MonitorError {
    /// No loop runs in the domain.
    #[error(
        "no running loop in domain {0} (iceoryx2 root {1}): the loop has ended, or not started yet; \
         `auvctl run --out DIR` names it in DIR/config/iceoryx2.toml"
    )]
    NoLoop(String, String),
    /// iceoryx2 failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// The terminal could not be set up, drawn on or written to.
    #[error("terminal: {0} (with no terminal, use --plain)")]
    Terminal(std::io::Error),
}

/// What the caller wants after an update.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    /// Keep watching.
    Continue,
    /// Detach.
    Stop,
}

/// How watching ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ended {
    /// The plant sent its "finished" sample.
    Finished,
    /// The loop's iceoryx2 files went away, or it went silent with no node left (it stopped
    /// without finishing).
    Gone,
    /// The caller asked to stop.
    Detached,
    /// SIGINT or SIGTERM.
    Interrupted,
}

/// Watches the loop in `domain`, calling `update` with the folded state at most every
/// `refresh` (and once more at the end), until `update` says stop, the loop ends, or a
/// termination signal arrives.
pub fn watch(
    domain: &Domain,
    refresh: Duration,
    mut update: impl FnMut(&MonitorState) -> Flow,
) -> Result<Ended, MonitorError> {
    domain.iceoryx_config()?; // a root in another user's directory says so, not "no loop"
    let root = domain.root_path();
    if !root.exists() || domain.live_nodes() == 0 {
        return Err(MonitorError::NoLoop(domain.name().to_owned(), root.display().to_string()));
    }
    let services = Services::open(domain, "auvctl-monitor")?;
    let states = services.plant_state()?.inbox()?;
    let estimates = services.estimate()?.inbox()?;
    let statuses = services.status()?.inbox()?;
    let commands = services.command()?.inbox()?;
    let switches = services.switch()?.inbox()?;
    let orders = services.supervisor()?.inbox()?;
    let waitset = new_waitset()?;
    let _state_guard = attach(&waitset, states.listener())?;
    let _status_guard = attach(&waitset, statuses.listener())?;

    let mut state = MonitorState::new(domain.name());
    let mut heard: BTreeMap<u32, Instant> = BTreeMap::new();
    let mut last_update = crate::clock::now() - refresh;
    let mut last_sample = crate::clock::now();
    let mut finished_at = None;
    loop {
        let woke = wait(&waitset, refresh)?;
        states.drain(|_, s: PlantState| {
            last_sample = crate::clock::now();
            state.on_state(&s);
        })?;
        estimates.drain(|_, e: Estimate| state.on_estimate(&e))?;
        statuses.drain(|_, s: NodeStatus| {
            last_sample = crate::clock::now();
            if s.role == NodeStatus::CONTROLLER {
                heard.insert(s.id, crate::clock::now());
            }
            state.on_status(&s);
            if s.role == NodeStatus::CONTROLLER && state.needs_language(s.id, s.pid) {
                // A linked controller's pid is another host's: it is `auvctl join`'s auv-controller.
                let language = if s.linked == 0 {
                    crate::process::language(s.pid)
                } else {
                    format!("rust, link:{}", crate::ipc::host_text(&s.host))
                };
                state.set_language(s.id, s.pid, language);
            }
        })?;
        commands.drain(|h: CommandHeader, c: Command| state.on_command(&h, &c))?;
        switches.drain(|_, s: SwitchEvent| state.on_switch(&s))?;
        orders.drain(|_, s: Supervisor| state.on_supervisor(&s))?;
        for (id, at) in &heard {
            if at.elapsed() > SILENT_AFTER {
                state.mark_silent(*id);
            }
        }
        let settled = || state.controllers.values().all(|c| c.phase >= NodeStatus::FINISHED || c.silent);
        let ended = if woke == Woke::Terminate {
            Some(Ended::Interrupted)
        } else if state.finished && (settled() || finished_at.get_or_insert_with(crate::clock::now).elapsed() > SETTLE)
        {
            // The controllers end on the supervisor's STOP, which follows the plant's last
            // state by a millisecond or so: the last snapshot waits for them (briefly).
            Some(Ended::Finished)
        } else if !root.exists() || (last_sample.elapsed() > SILENT_AFTER && domain.live_nodes() <= 1) {
            // The files are gone, or the loop went silent and only this node is left.
            Some(Ended::Gone)
        } else {
            None
        };
        if ended.is_some() || last_update.elapsed() >= refresh {
            last_update = crate::clock::now();
            if update(&state) == Flow::Stop {
                return Ok(Ended::Detached);
            }
        }
        if let Some(ended) = ended {
            return Ok(ended);
        }
    }
}
