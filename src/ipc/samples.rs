//! The fixed-layout samples exchanged over iceoryx2.
//!
//! Every sample is `#[repr(C)]`, holds only fixed-size numbers (no pointers), pads explicitly
//! to its alignment, carries [`LAYOUT_VERSION`] first, and has an explicit iceoryx2 type name
//! so that a C or Python (ctypes) reader with the same layout can open the services. The
//! layouts (field, offset, type, unit) are tabulated in the README and pinned by tests.
//!
//! This is the one module of the library that allows `unsafe`: iceoryx2's `ZeroCopySend`
//! derive emits an `unsafe impl` (the promise that the type is self-contained). Nothing here
//! is written by hand as `unsafe`.
#![allow(unsafe_code)]

use crate::model::{InputVector, StateVector};
use iceoryx2::prelude::ZeroCopySend;

/// Version of every layout in this module; bumped on any change.
pub const LAYOUT_VERSION: u32 = 5;

/// `auv/plant/state`: the true state at the start of tick k.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("auvmpc::PlantState")]
#[repr(C)]
pub struct PlantState {
    /// [`LAYOUT_VERSION`].
    pub layout_version: u32,
    /// Bit flags, [`PlantState::FINISHED`].
    pub flags: u32,
    /// k.
    pub tick: u64,
    /// t = k·Ts (s).
    pub time: f64,
    /// x(k) = (x m, y m, ψ rad) earth frame, (u m/s, v m/s, r rad/s) body frame.
    pub state: [f64; 6],
    /// τ(k−1), the saturated input applied over the last interval (N, N, N·m).
    pub applied: [f64; 3],
    /// Id of the controller whose command was applied over the last interval (0: none/held).
    pub applied_by: u32,
    /// Explicit padding to 8-byte alignment; always 0.
    pub padding: u32,
}

impl PlantState {
    /// Set on the sample after the last tick: the run is over.
    pub const FINISHED: u32 = 1;
}

/// `auv/estimate`: x̂(k) and what the controllers need besides it.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("auvmpc::Estimate")]
#[repr(C)]
pub struct Estimate {
    /// [`LAYOUT_VERSION`].
    pub layout_version: u32,
    /// Which estimator: 0 truth, 1 KF, 2 EKF.
    pub filter: u32,
    /// k.
    pub tick: u64,
    /// x̂(k), same units and frames as [`PlantState::state`].
    pub estimate: [f64; 6],
    /// u(k−1), the input applied over the last interval (N, N, N·m).
    pub applied_previous: [f64; 3],
    /// The set-point x_ref (same units as the state).
    pub reference: [f64; 6],
    /// d̂(k), the input-disturbance estimate (N, N earth frame, N·m body frame); zero with
    /// `estimator.disturbance = "none"`.
    pub disturbance: [f64; 3],
}

/// User header of `auv/command`: who sent it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("auvmpc::CommandHeader")]
#[repr(C)]
pub struct CommandHeader {
    /// The controller's id (`auv-controller --id`), ≥ 1.
    pub controller_id: u32,
    /// Incremented each time a process with this id starts.
    pub generation: u32,
}

/// `auv/command`: a controller's answer for tick k.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("auvmpc::Command")]
#[repr(C)]
pub struct Command {
    /// [`LAYOUT_VERSION`].
    pub layout_version: u32,
    /// status + 10·fallback ([`crate::control::fallback::status_code`]): 0 solved,
    /// 1 max_iterations, 2 max_time, 3 infeasible, 4 numerical_error, 5 held, plus 10 when the
    /// exact QP, 20 when the shifted plan, 30 when the brake produced τ.
    pub status: u32,
    /// k, the tick of the estimate this answers.
    pub tick: u64,
    /// τ(k), saturated (N, N, N·m).
    pub tau: [f64; 3],
    /// Δu(k) = τ(k) − u(k−1) (N, N, N·m).
    pub delta: [f64; 3],
    /// Estimate received → command ready to publish (ns).
    pub compute_ns: u64,
    /// The solver alone (ns).
    pub solve_ns: u64,
    /// Solver iterations.
    pub iterations: u32,
    /// 0 lmpc, 1 nmpc, 2 rnn, 3 qp, 254 custom (a controller of one's own, joined from
    /// outside), 255 no-op (transport benchmarks).
    pub scheme: u32,
}

/// `auv/supervisor` (history 1): what the supervisor wants.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("auvmpc::Supervisor")]
#[repr(C)]
pub struct Supervisor {
    /// [`LAYOUT_VERSION`].
    pub layout_version: u32,
    /// [`Supervisor::WAIT`], [`Supervisor::RUN`] or [`Supervisor::STOP`].
    pub mode: u32,
    /// Id of the controller whose commands the plant applies.
    pub active_id: u32,
    /// Incremented with every change of `active_id` or `mode`.
    pub generation: u32,
    /// K, the ticks the plant runs.
    pub ticks: u64,
    /// First tick `active_id` applies to (0: at once, for the tick being decided).
    pub effective_tick: u64,
    /// Why `active_id` changed: [`SwitchEvent::MANUAL`] or [`SwitchEvent::FAILOVER`].
    pub reason: u32,
    /// 1: the fields below register who the loop's processes are, and samples from any other
    /// sender are dropped ([`super::senders`]); 0: no registry (a loop driven by hand, as some
    /// tests do), every sender's samples are taken. The supervisor always registers.
    pub registry: u32,
    /// The pid (as iceoryx2 stamps it, [`super::senders`]) of the plant, 0 if none.
    pub plant_pid: u32,
    /// The estimator's.
    pub estimator_pid: u32,
    /// The loop's link (`--link-listen`), which publishes far controllers' commands and heartbeats.
    pub link_pid: u32,
    /// How many of `controller_ids` / `controller_pids` are registered.
    pub controllers: u32,
    /// Registered controller ids.
    pub controller_ids: [u32; MAX_CONTROLLERS],
    /// The pid whose commands count as each registered controller's (for a controller joined
    /// over the link, the link's).
    pub controller_pids: [u32; MAX_CONTROLLERS],
}

impl Supervisor {
    /// Get ready; do not tick yet.
    pub const WAIT: u32 = 0;
    /// Run the loop.
    pub const RUN: u32 = 1;
    /// Finish the current tick and exit.
    pub const STOP: u32 = 2;

    /// Whether a sample from `from` (its sender's pid) is the plant's.
    pub fn is_plant(&self, from: u32) -> bool {
        self.registry == 0 || from == self.plant_pid
    }

    /// Whether a sample from `from` is the estimator's.
    pub fn is_estimator(&self, from: u32) -> bool {
        self.registry == 0 || from == self.estimator_pid
    }

    /// Whether a command or heartbeat from `from` is controller `id`'s.
    pub fn is_controller(&self, id: u32, from: u32) -> bool {
        self.registry == 0 || self.controller_pid(id) == Some(from)
    }

    /// The pid registered for controller `id`, if it is registered.
    pub fn controller_pid(&self, id: u32) -> Option<u32> {
        let n = (self.controllers as usize).min(MAX_CONTROLLERS);
        self.controller_ids[..n].iter().position(|&i| i == id).map(|at| self.controller_pids[at])
    }

    /// Registers exactly `controllers` (id, pid), in id order; more than [`MAX_CONTROLLERS`]
    /// are cut off (a fleet holds no more).
    pub fn register_controllers(&mut self, controllers: impl IntoIterator<Item = (u32, u32)>) {
        self.controller_ids = [0; MAX_CONTROLLERS];
        self.controller_pids = [0; MAX_CONTROLLERS];
        let mut n = 0;
        for (id, pid) in controllers.into_iter().take(MAX_CONTROLLERS) {
            (self.controller_ids[n], self.controller_pids[n]) = (id, pid);
            n += 1;
        }
        self.controllers = n as u32;
    }
}

/// `auv/switch` (history 16): the plant tells everyone whose commands it applies from now on.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("auvmpc::SwitchEvent")]
#[repr(C)]
pub struct SwitchEvent {
    /// [`LAYOUT_VERSION`].
    pub layout_version: u32,
    /// [`SwitchEvent::MANUAL`], [`SwitchEvent::FAILOVER`] or [`SwitchEvent::FALLBACK`].
    pub reason: u32,
    /// The first tick whose command came from `to`.
    pub tick: u64,
    /// The controller applied before.
    pub from: u32,
    /// The controller applied from `tick` on.
    pub to: u32,
    /// Wall clock when the plant applied it (ns since the Unix epoch).
    pub time_ns: u64,
}

impl SwitchEvent {
    /// Ordered by the supervisor (`auvctl swap`).
    pub const MANUAL: u32 = 0;
    /// The active controller missed a command or died; a standby's command was applied.
    pub const FAILOVER: u32 = 1;
    /// The active controller's commands came from its fallback chain for
    /// `mpc.failover_after_fallbacks` ticks running; a standby that solved took over.
    pub const FALLBACK: u32 = 2;

    /// `manual`, `failover` or `fallback`.
    pub fn reason_name(reason: u32) -> &'static str {
        match reason {
            Self::FAILOVER => "failover",
            Self::FALLBACK => "fallback",
            _ => "manual",
        }
    }
}

/// Most controllers one loop tracks (and one control response lists).
pub const MAX_CONTROLLERS: usize = 12;

/// `auv/control/request`: an `auvctl` command for the running supervisor.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("auvmpc::ControlRequest")]
#[repr(C)]
pub struct ControlRequest {
    /// [`LAYOUT_VERSION`].
    pub layout_version: u32,
    /// [`ControlRequest::LIST`], [`ControlRequest::START`], [`ControlRequest::SWAP`] or
    /// [`ControlRequest::STOP`].
    pub op: u32,
    /// Chosen by the requester; echoed in the response.
    pub request_id: u64,
    /// The controller id concerned.
    pub id: u32,
    /// For START: the scheme code ([`Command::scheme`]).
    pub scheme: u32,
    /// For SWAP: the first tick to apply (0: the next one).
    pub at_tick: u64,
    /// Bit 0: force (STOP of the active controller fails over first).
    pub flags: u32,
    /// Explicit padding; always 0.
    pub padding: u32,
}

impl ControlRequest {
    /// List the controllers.
    pub const LIST: u32 = 1;
    /// Start a controller process as a standby.
    pub const START: u32 = 2;
    /// Make a controller the active one.
    pub const SWAP: u32 = 3;
    /// Stop a controller process.
    pub const STOP: u32 = 4;
    /// [`ControlRequest::flags`]: also stop the active controller (after failing over).
    pub const FORCE: u32 = 1;
}

/// One controller as the supervisor sees it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("auvmpc::ControllerEntry")]
#[repr(C)]
pub struct ControllerEntry {
    /// Controller id.
    pub id: u32,
    /// Scheme code.
    pub scheme: u32,
    /// [`ControllerEntry::ACTIVE`], [`ControllerEntry::STANDBY`], [`ControllerEntry::STARTING`]
    /// or [`ControllerEntry::EXITED`].
    pub role: u32,
    /// Process id.
    pub pid: u32,
    /// The last tick it answered (u64::MAX: none yet).
    pub last_tick: u64,
    /// p99 of its compute time so far (ns).
    pub p99_ns: u64,
    /// 1 if it reached the loop over a link (`auvctl join`), 0 if it runs on this host.
    pub linked: u32,
    /// Explicit padding; always 0.
    pub padding: u32,
    /// The host it runs on ([`NodeStatus::host`]).
    pub host: [u8; HOST_LEN],
}

impl ControllerEntry {
    /// Its commands are applied.
    pub const ACTIVE: u32 = 1;
    /// Computing in shadow.
    pub const STANDBY: u32 = 2;
    /// Started, no valid command yet.
    pub const STARTING: u32 = 3;
    /// The process has exited.
    pub const EXITED: u32 = 4;
}

/// `auv/control/response`: the supervisor's answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("auvmpc::ControlResponse")]
#[repr(C)]
pub struct ControlResponse {
    /// [`LAYOUT_VERSION`].
    pub layout_version: u32,
    /// 0: done; 1: refused (see `message`).
    pub status: u32,
    /// The request's id.
    pub request_id: u64,
    /// Entries used in `controllers`.
    pub count: u32,
    /// The active controller's id.
    pub active_id: u32,
    /// The plant's latest tick.
    pub tick: u64,
    /// The controllers, `count` of them.
    pub controllers: [ControllerEntry; MAX_CONTROLLERS],
    /// A UTF-8 message, NUL-padded.
    pub message: [u8; 240],
}

impl Default for ControlResponse {
    fn default() -> Self {
        Self {
            layout_version: LAYOUT_VERSION,
            status: 0,
            request_id: 0,
            count: 0,
            active_id: 0,
            tick: 0,
            controllers: [ControllerEntry::default(); MAX_CONTROLLERS],
            message: [0; 240],
        }
    }
}

impl ControlResponse {
    /// Sets the message (truncated at a character boundary to fit).
    pub fn set_message(&mut self, text: &str) {
        let mut end = text.len().min(self.message.len());
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        self.message = [0; 240];
        self.message[..end].copy_from_slice(&text.as_bytes()[..end]);
    }

    /// The message.
    pub fn message(&self) -> String {
        let end = self.message.iter().position(|&b| b == 0).unwrap_or(self.message.len());
        String::from_utf8_lossy(&self.message[..end]).into_owned()
    }
}

/// `auv/status`: each process's heartbeat, published on every state change and at least
/// once per second.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("auvmpc::NodeStatus")]
#[repr(C)]
pub struct NodeStatus {
    /// [`LAYOUT_VERSION`].
    pub layout_version: u32,
    /// [`NodeStatus::PLANT`], [`NodeStatus::ESTIMATOR`] or [`NodeStatus::CONTROLLER`].
    pub role: u32,
    /// The controller id (0 for the other roles).
    pub id: u32,
    /// [`NodeStatus::READY`], [`NodeStatus::RUNNING`], [`NodeStatus::FINISHED`] or
    /// [`NodeStatus::FAILED`].
    pub phase: u32,
    /// The last tick handled.
    pub tick: u64,
    /// The process id.
    pub pid: u32,
    /// The controller's scheme code ([`Command::scheme`]); 0 for other roles.
    pub scheme: u32,
    /// Deadline misses (plant) or ticks without an answer (controller).
    pub misses: u64,
    /// Samples rejected as invalid (non-finite, wrong version, unexpected tick).
    pub rejected: u64,
    /// p99 of the role's per-tick latency so far (ns): compute for controllers, loop for the plant.
    pub p99_ns: u64,
    /// 1 if the sender reached the loop's domain over a link (a controller started by
    /// `auvctl join` on another host), 0 if it runs on the loop's host. A linked sender's pid
    /// is of its own host: the supervisor watches it by its heartbeat instead.
    pub linked: u32,
    /// Explicit padding; always 0.
    pub padding: u32,
    /// The sender's host name (UTF-8, NUL-padded, cut at [`HOST_LEN`] bytes).
    pub host: [u8; HOST_LEN],
}

/// Bytes of a host name in [`NodeStatus`] and [`ControllerEntry`].
pub const HOST_LEN: usize = 32;

/// `name` as the NUL-padded bytes of a sample's `host` field (cut at a character boundary).
pub fn host_bytes(name: &str) -> [u8; HOST_LEN] {
    let mut end = name.len().min(HOST_LEN);
    while !name.is_char_boundary(end) {
        end -= 1;
    }
    let mut bytes = [0; HOST_LEN];
    bytes[..end].copy_from_slice(&name.as_bytes()[..end]);
    bytes
}

/// The host name in a sample's `host` field.
pub fn host_text(bytes: &[u8; HOST_LEN]) -> String {
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(HOST_LEN);
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

impl NodeStatus {
    /// The plant process.
    pub const PLANT: u32 = 1;
    /// The estimator process.
    pub const ESTIMATOR: u32 = 2;
    /// A controller process.
    pub const CONTROLLER: u32 = 3;
    /// Ports open, waiting for the supervisor.
    pub const READY: u32 = 1;
    /// Ticking.
    pub const RUNNING: u32 = 2;
    /// Done; files written.
    pub const FINISHED: u32 = 3;
    /// Stopped on an error.
    pub const FAILED: u32 = 4;

    /// Who sent it, decoded: `None` for a sample of another layout version or an unknown role.
    pub fn sender(&self) -> Option<Sender> {
        if self.layout_version != LAYOUT_VERSION {
            return None;
        }
        match self.role {
            Self::PLANT => Some(Sender::Plant),
            Self::ESTIMATOR => Some(Sender::Estimator),
            Self::CONTROLLER => Some(Sender::Controller(self.id)),
            _ => None,
        }
    }

    /// True if the sender has its ports open (ready, running or past it).
    pub fn is_ready(&self) -> bool {
        self.phase >= Self::READY
    }

    /// True if the sender is done, finished or failed.
    pub fn is_done(&self) -> bool {
        matches!(self.phase, Self::FINISHED | Self::FAILED)
    }
}

/// The process a [`NodeStatus`] comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Sender {
    /// The plant.
    Plant,
    /// The estimator.
    Estimator,
    /// The controller with this id.
    Controller(u32),
}

/// Why a received sample was not used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Rejection {
    /// Written by a different layout version.
    #[error("layout version {0}, expected {LAYOUT_VERSION}")]
    LayoutVersion(u32),
    /// A NaN or infinite number.
    #[error("non-finite number")]
    NonFinite,
    /// Not the tick the receiver is working on.
    #[error("tick {got}, expected {expected}")]
    UnexpectedTick {
        /// The sample's tick.
        got: u64,
        /// The receiver's tick.
        expected: u64,
    },
}

fn check(version: u32, numbers: &[&[f64]], tick: u64, expected: Option<u64>) -> Result<(), Rejection> {
    if version != LAYOUT_VERSION {
        return Err(Rejection::LayoutVersion(version));
    }
    if !numbers.iter().all(|part| part.iter().all(|v| v.is_finite())) {
        return Err(Rejection::NonFinite);
    }
    match expected {
        Some(expected) if expected != tick => Err(Rejection::UnexpectedTick { got: tick, expected }),
        _ => Ok(()),
    }
}

impl PlantState {
    /// Checks version, finiteness and (if given) the tick.
    pub fn validate(&self, expected_tick: Option<u64>) -> Result<(), Rejection> {
        check(self.layout_version, &[&[self.time], &self.state, &self.applied], self.tick, expected_tick)
    }

    /// x(k).
    pub fn state_vector(&self) -> StateVector {
        StateVector::from(self.state)
    }

    /// τ(k−1).
    pub fn applied_vector(&self) -> InputVector {
        InputVector::from(self.applied)
    }
}

impl Estimate {
    /// Checks version, finiteness and (if given) the tick.
    pub fn validate(&self, expected_tick: Option<u64>) -> Result<(), Rejection> {
        check(
            self.layout_version,
            &[&self.estimate, &self.applied_previous, &self.reference, &self.disturbance],
            self.tick,
            expected_tick,
        )
    }
}

impl Command {
    /// Checks version, finiteness and (if given) the tick.
    pub fn validate(&self, expected_tick: Option<u64>) -> Result<(), Rejection> {
        check(self.layout_version, &[&self.tau, &self.delta], self.tick, expected_tick)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validation_rejects_nan_versions_and_ticks() {
        let good = Command { layout_version: LAYOUT_VERSION, tick: 4, ..Command::default() };
        assert_eq!(good.validate(Some(4)), Ok(()));
        assert_eq!(good.validate(Some(5)), Err(Rejection::UnexpectedTick { got: 4, expected: 5 }));
        assert_eq!(Command { layout_version: 9, ..good }.validate(None), Err(Rejection::LayoutVersion(9)));
        let mut nan = good;
        nan.tau[1] = f64::NAN;
        assert_eq!(nan.validate(Some(4)), Err(Rejection::NonFinite));
    }
}

/// Bytes of plan text one [`PlanText`] carries.
pub const PLAN_TEXT_CAPACITY: usize = 16384;

/// `auv/plan` (history 1): the run plan as TOML (`plan.toml`), published by the supervisor of a
/// loop that listens on a link (`auvctl run --link-listen`), so that a controller joining from
/// another host (`auvctl join`) runs exactly the loop's configuration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("auvmpc::PlanText")]
#[repr(C)]
pub struct PlanText {
    /// [`LAYOUT_VERSION`].
    pub layout_version: u32,
    /// Bytes of `text` used.
    pub len: u32,
    /// The plan's TOML (UTF-8), `len` bytes of it.
    pub text: [u8; PLAN_TEXT_CAPACITY],
}

impl Default for PlanText {
    fn default() -> Self {
        Self { layout_version: LAYOUT_VERSION, len: 0, text: [0; PLAN_TEXT_CAPACITY] }
    }
}

impl PlanText {
    /// `toml` as a sample; `None` if it does not fit.
    pub fn new(toml: &str) -> Option<Self> {
        let bytes = toml.as_bytes();
        let mut plan = Self::default();
        plan.text.get_mut(..bytes.len())?.copy_from_slice(bytes);
        plan.len = bytes.len() as u32;
        Some(plan)
    }

    /// The plan's TOML; `None` for another layout version, a bad length or bytes that are not
    /// UTF-8.
    pub fn toml(&self) -> Option<&str> {
        if self.layout_version != LAYOUT_VERSION {
            return None;
        }
        std::str::from_utf8(self.text.get(..self.len as usize)?).ok()
    }
}
