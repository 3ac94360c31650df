//! The supervisor's decisions on `auvctl`'s requests (`controllers`, `start-controller`,
//! `swap`, `stop-controller`), as a pure function of the request, what the supervisor knows
//! of its controllers and its current order: [`decide`] says what to do, or why not, and the
//! supervisor carries it out. Requests are decoded from their wire form once, at receipt
//! ([`Request::decode`]).

use crate::ipc::{ControlRequest, LAYOUT_VERSION, Supervisor, SwitchEvent};
use crate::plan::ControllerKind;

/// Why a request was refused: the message goes back to `auvctl` (exit 2 there).
pub type Refusal = String;

/// A control request, decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Request {
    /// List the controllers.
    List,
    /// Start controller `id` running `kind`, as a standby.
    Start {
        /// Its id.
        id: u32,
        /// What it runs.
        kind: ControllerKind,
    },
    /// Make `id` active from tick `at_tick` (0: the next tick).
    Swap {
        /// The controller.
        id: u32,
        /// The first tick it applies to; 0 or a past tick means the next one.
        at_tick: u64,
    },
    /// Stop controller `id`; the active one only with `force` (after a failover).
    Stop {
        /// The controller.
        id: u32,
        /// Fail over first if it is the active one.
        force: bool,
    },
}

impl Request {
    /// Decodes `r`; refuses another layout version, an unknown operation or scheme code.
    pub fn decode(r: &ControlRequest) -> Result<Self, Refusal> {
        if r.layout_version != LAYOUT_VERSION {
            return Err(format!(
                "request layout {} does not match this supervisor's {LAYOUT_VERSION}",
                r.layout_version
            ));
        }
        Ok(match r.op {
            ControlRequest::LIST => Request::List,
            ControlRequest::START => Request::Start {
                id: r.id,
                kind: ControllerKind::from_code(r.scheme).ok_or_else(|| format!("unknown scheme code {}", r.scheme))?,
            },
            ControlRequest::SWAP => Request::Swap { id: r.id, at_tick: r.at_tick },
            ControlRequest::STOP => Request::Stop { id: r.id, force: r.flags & ControlRequest::FORCE != 0 },
            other => return Err(format!("unknown request {other}")),
        })
    }

    /// Its name in `events.jsonl`.
    pub fn event_name(&self) -> &'static str {
        match self {
            Request::List => "list_request",
            Request::Start { .. } => "start_request",
            Request::Swap { .. } => "swap_request",
            Request::Stop { .. } => "stop_request",
        }
    }

    /// The controller it is about (0 for a list).
    pub fn id(&self) -> u32 {
        match *self {
            Request::List => 0,
            Request::Start { id, .. } | Request::Swap { id, .. } | Request::Stop { id, .. } => id,
        }
    }
}

/// What the supervisor knows of its controllers, for deciding.
pub trait FleetView {
    /// The ids of the running controllers.
    fn running(&self) -> Vec<u32>;
    /// Whether `id` ever ran.
    fn known(&self, id: u32) -> bool;
    /// Whether `id` runs.
    fn alive(&self, id: u32) -> bool;
    /// Whether `id` has sent a valid command yet.
    fn answered(&self, id: u32) -> bool;
    /// The standby a failover from `active` at `tick` goes to, if one is ready.
    fn healthy_standby(&self, active: u32, tick: u64) -> Option<u32>;
}

/// What carrying out a request takes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Action {
    /// Answer with the list (`reply`).
    List {
        /// The answer's message.
        reply: String,
    },
    /// Spawn controller `id` (spawning may still fail: that refuses the request).
    Start {
        /// Its id.
        id: u32,
        /// What it runs.
        kind: ControllerKind,
    },
    /// Publish `order` (a swap).
    Order {
        /// The new order.
        order: Supervisor,
        /// The answer's message.
        reply: String,
    },
    /// Stop the standby `id` (SIGTERM; it flushes its histograms).
    StopStandby {
        /// The standby.
        id: u32,
    },
    /// Publish `order` (a failover), and stop `stop` once the plant has switched.
    FailoverThenStop {
        /// The new order.
        order: Supervisor,
        /// The controller to stop after the switch.
        stop: u32,
        /// The answer's message.
        reply: String,
    },
}

/// Decides `request` for a loop whose plant is at `plant_tick` and whose current order is
/// `order`. Nothing changes on a refusal.
pub fn decide(
    request: &Request,
    fleet: &impl FleetView,
    order: &Supervisor,
    plant_tick: u64,
) -> Result<Action, Refusal> {
    let running = || {
        let ids = fleet.running();
        if ids.is_empty() { "none".to_owned() } else { ids.iter().map(u32::to_string).collect::<Vec<_>>().join(", ") }
    };
    match *request {
        Request::List => {
            Ok(Action::List { reply: format!("{} controllers; active {}", fleet.running().len(), order.active_id) })
        }
        Request::Start { id, kind } => {
            if id == 0 {
                return Err("controller ids start at 1".into());
            }
            if fleet.alive(id) {
                return Err(format!("controller {id} is already running"));
            }
            Ok(Action::Start { id, kind })
        }
        Request::Swap { id, at_tick } => {
            if !fleet.known(id) {
                return Err(format!("no controller {id}; running: {}", running()));
            }
            if !fleet.alive(id) {
                return Err(format!("controller {id} has exited; running: {}", running()));
            }
            if !fleet.answered(id) {
                return Err(format!("controller {id} has not produced a valid command yet; try again in a tick"));
            }
            if order.active_id == id {
                return Err(format!("controller {id} is already the active one"));
            }
            let tick = at_tick.max(plant_tick + 1);
            let order = changed(order, id, tick, SwitchEvent::MANUAL);
            Ok(Action::Order { order, reply: format!("controller {id} becomes active from tick {tick}") })
        }
        Request::Stop { id, force } => {
            if !fleet.alive(id) {
                return Err(format!("no running controller {id}; running: {}", running()));
            }
            if order.active_id != id {
                return Ok(Action::StopStandby { id });
            }
            if !force {
                return Err(format!(
                    "controller {id} is the active one; swap first, or pass --force to fail over and stop it"
                ));
            }
            let to = fleet
                .healthy_standby(id, plant_tick)
                .ok_or_else(|| format!("controller {id} is active and no standby is ready to take over"))?;
            let tick = plant_tick + 1;
            Ok(Action::FailoverThenStop {
                order: changed(order, to, tick, SwitchEvent::FAILOVER),
                stop: id,
                reply: format!("failing over from {id} to {to} at tick {tick}, then stopping {id}"),
            })
        }
    }
}

/// `order` with `to` active from `tick` for `reason`, one generation on.
pub fn changed(order: &Supervisor, to: u32, tick: u64, reason: u32) -> Supervisor {
    Supervisor { active_id: to, generation: order.generation + 1, effective_tick: tick, reason, ..*order }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::Scheme;

    /// A fleet of (id, alive, answered) controllers; the lowest-id answered one other than
    /// the active is the healthy standby.
    struct Fake(Vec<(u32, bool, bool)>);

    impl FleetView for Fake {
        fn running(&self) -> Vec<u32> {
            self.0.iter().filter(|c| c.1).map(|c| c.0).collect()
        }
        fn known(&self, id: u32) -> bool {
            self.0.iter().any(|c| c.0 == id)
        }
        fn alive(&self, id: u32) -> bool {
            self.0.iter().any(|c| c.0 == id && c.1)
        }
        fn answered(&self, id: u32) -> bool {
            self.0.iter().any(|c| c.0 == id && c.2)
        }
        fn healthy_standby(&self, active: u32, _tick: u64) -> Option<u32> {
            self.0.iter().find(|c| c.0 != active && c.1 && c.2).map(|c| c.0)
        }
    }

    fn order(active: u32) -> Supervisor {
        Supervisor {
            layout_version: LAYOUT_VERSION,
            mode: Supervisor::RUN,
            active_id: active,
            generation: 4,
            ..Supervisor::default()
        }
    }

    fn wire(op: u32, id: u32) -> ControlRequest {
        ControlRequest { layout_version: LAYOUT_VERSION, op, id, ..ControlRequest::default() }
    }

    #[test]
    fn requests_are_decoded_once_and_bad_ones_refused() {
        assert_eq!(Request::decode(&wire(ControlRequest::LIST, 0)), Ok(Request::List));
        let start = ControlRequest { scheme: Scheme::Rnn.code(), ..wire(ControlRequest::START, 3) };
        assert_eq!(Request::decode(&start), Ok(Request::Start { id: 3, kind: ControllerKind::Scheme(Scheme::Rnn) }));
        let noop = ControlRequest { scheme: ControllerKind::NOOP_CODE, ..start };
        assert_eq!(Request::decode(&noop), Ok(Request::Start { id: 3, kind: ControllerKind::Noop }));
        let force = ControlRequest { flags: ControlRequest::FORCE, ..wire(ControlRequest::STOP, 2) };
        assert_eq!(Request::decode(&force), Ok(Request::Stop { id: 2, force: true }));
        assert!(Request::decode(&ControlRequest { scheme: 77, ..start }).unwrap_err().contains("scheme code 77"));
        assert!(Request::decode(&wire(9, 1)).unwrap_err().contains("unknown request 9"));
        let old = ControlRequest { layout_version: 1, ..wire(ControlRequest::LIST, 0) };
        assert!(Request::decode(&old).unwrap_err().contains("layout 1"));
    }

    #[test]
    fn swaps_go_to_live_answered_others_from_the_next_tick() {
        let fleet = Fake(vec![(1, true, true), (2, true, true), (3, true, false), (4, false, true)]);
        let swap = |id, at_tick| decide(&Request::Swap { id, at_tick }, &fleet, &order(1), 40);
        let Ok(Action::Order { order: o, reply }) = swap(2, 0) else { panic!() };
        assert_eq!((o.active_id, o.generation, o.effective_tick, o.reason), (2, 5, 41, SwitchEvent::MANUAL));
        assert!(reply.contains("from tick 41"));
        let Ok(Action::Order { order: o, .. }) = swap(2, 60) else { panic!() };
        assert_eq!(o.effective_tick, 60, "a future tick is kept");
        assert!(swap(9, 0).unwrap_err().starts_with("no controller 9; running: 1, 2, 3"));
        assert!(swap(4, 0).unwrap_err().contains("has exited"));
        assert!(swap(3, 0).unwrap_err().contains("not produced a valid command yet"));
        assert!(swap(1, 0).unwrap_err().contains("already the active one"));
    }

    #[test]
    fn stopping_the_active_one_needs_force_and_a_ready_standby() {
        let fleet = Fake(vec![(1, true, true), (2, true, true)]);
        let stop = |id, force, fleet: &Fake| decide(&Request::Stop { id, force }, fleet, &order(1), 10);
        assert_eq!(stop(2, false, &fleet), Ok(Action::StopStandby { id: 2 }));
        assert!(stop(1, false, &fleet).unwrap_err().contains("pass --force"));
        let Ok(Action::FailoverThenStop { order: o, stop: gone, .. }) = stop(1, true, &fleet) else { panic!() };
        assert_eq!((o.active_id, o.effective_tick, o.reason, gone), (2, 11, SwitchEvent::FAILOVER, 1));
        let alone = Fake(vec![(1, true, true), (2, true, false)]);
        assert!(stop(1, true, &alone).unwrap_err().contains("no standby is ready"));
        assert!(stop(5, true, &alone).unwrap_err().contains("no running controller 5"));
    }

    #[test]
    fn starts_need_a_free_id() {
        let fleet = Fake(vec![(1, true, true), (2, false, true)]);
        let start = |id| decide(&Request::Start { id, kind: ControllerKind::Noop }, &fleet, &order(1), 0);
        assert!(start(1).unwrap_err().contains("already running"));
        assert_eq!(start(2), Ok(Action::Start { id: 2, kind: ControllerKind::Noop }), "an exited id may start again");
        assert!(start(0).unwrap_err().contains("start at 1"));
        let Ok(Action::List { reply }) = decide(&Request::List, &fleet, &order(1), 0) else { panic!() };
        assert_eq!(reply, "1 controllers; active 1");
    }
}
