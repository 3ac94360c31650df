//! A controller process: one scheme, answering every estimate with a command, whether it is
//! the active controller or a standby (the plant decides which command it applies). It
//! records its compute and solver times in `latency/controller-<id>.{compute,solve}.*`.

use super::{PipelineError, Role, RoleId, interruption};
use crate::clock::Stopwatch;
use crate::control::fallback::status_code;
use crate::control::{AnyController, ControlInput, ControlOutput, Controller, Fallback, Scheme, SolveStatus};
use crate::ipc::senders::Trust;
use crate::ipc::services::ESTIMATE;
use crate::ipc::waiting::{Waiter, attach, new_waitset};
use crate::ipc::{
    Command, CommandHeader, Estimate, Inbox, IpcError, LAYOUT_VERSION, NodeStatus, Outbox, Services, Supervisor,
};
use crate::model::{InputVector, StateVector};
use crate::plan::{ControllerKind, RunPlan};
use crate::record::latency::LatencyRecorder;
use std::time::Duration;

/// Which controller process this is: what identifies it beside the plan.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ControllerStart {
    /// Its id (≥ 1).
    pub id: u32,
    /// What it runs.
    pub kind: ControllerKind,
    /// Incremented by the supervisor each time a process with this id starts.
    pub generation: u32,
    /// It reaches the loop's domain over a link (started by `auvctl join` on another host):
    /// its heartbeat says so, and the supervisor watches it by that heartbeat.
    pub linked: bool,
}

/// How a controller run went.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ControllerRunReport {
    /// Commands published.
    pub answered: u64,
    /// Estimates rejected as invalid.
    pub rejected: u64,
    /// Estimates skipped because a newer one was already waiting (realtime overload).
    pub skipped: u64,
}

/// The controller's side of one tick: the command for an estimate, published and timed.
struct Answering<'a> {
    controller: Option<AnyController>,
    header: CommandHeader,
    scheme_code: u32,
    command_out: &'a Outbox<Command, CommandHeader>,
    compute: LatencyRecorder,
    solve: LatencyRecorder,
    /// The real-time iteration's preparation for the next tick, after the command is out
    /// (`nmpc.method = "sqp_rti_split"` or `"sqp_advanced_step"`).
    prepare: Option<LatencyRecorder>,
    last_tick: Option<u64>,
    report: ControllerRunReport,
}

/// What a controller is given for `estimate`: its tick, x̂(k), the reference, the applied
/// u(k−1) and the disturbance estimate, as the sample carries them.
pub fn control_input(estimate: &Estimate) -> ControlInput {
    ControlInput {
        tick: estimate.tick,
        estimate: StateVector::from(estimate.estimate),
        reference: StateVector::from(estimate.reference),
        applied_previous: InputVector::from(estimate.applied_previous),
        disturbance: InputVector::from(estimate.disturbance),
    }
}

impl Answering<'_> {
    /// Computes τ(k) for `estimate` (received at `received`) and publishes it.
    fn answer(&mut self, estimate: &Estimate, received: Stopwatch) -> Result<(), IpcError> {
        let input = control_input(estimate);
        let out = match self.controller.as_mut() {
            Some(c) => c.step(&input),
            // The no-op controller: u(k−1) at once, to measure the transport alone.
            None => ControlOutput {
                command: input.applied_previous,
                iterations: 0,
                status: SolveStatus::Solved,
                fallback: Fallback::None,
                solve_ns: 0,
            },
        };
        let compute_ns = received.elapsed_ns();
        self.command_out.send_with_header(
            self.header,
            Command {
                layout_version: LAYOUT_VERSION,
                status: status_code(out.status, out.fallback),
                tick: estimate.tick,
                tau: out.command.into(),
                delta: (out.command - input.applied_previous).into(),
                compute_ns,
                solve_ns: out.solve_ns,
                iterations: out.iterations,
                scheme: self.scheme_code,
            },
        )?;
        self.compute.record(compute_ns);
        self.solve.record(out.solve_ns);
        self.last_tick = Some(estimate.tick);
        self.report.answered += 1;
        // The command is out: the next tick's preparation, outside its compute time.
        if let (Some(controller), Some(recorder)) = (self.controller.as_mut(), self.prepare.as_mut()) {
            let clock = Stopwatch::start();
            if controller.prepare() {
                recorder.record(clock.elapsed_ns());
            }
        }
        Ok(())
    }

    /// Closes the latency intervals if due, or writes the files now (`dump`).
    fn roll(&mut self, dump: bool) -> std::io::Result<()> {
        let mut prepare = self.prepare.iter_mut();
        if dump {
            self.compute.flush().and_then(|()| self.solve.flush())?;
            prepare.try_for_each(LatencyRecorder::flush)
        } else {
            self.compute.roll_if_due().and_then(|()| self.solve.roll_if_due())?;
            prepare.try_for_each(LatencyRecorder::roll_if_due)
        }
    }
}

/// Runs until a STOP, a stopping signal or the parent's exit, and logs which.
pub fn run(plan: &RunPlan, start: ControllerStart) -> Result<ControllerRunReport, PipelineError> {
    let role_id = RoleId::Controller { id: start.id, kind: start.kind };
    let services = Services::open(&plan.domain, &role_id.node_name())?;
    run_on(plan, start, &services, &Ports::open(&services)?)
}

/// A controller's ports, kept from loop to loop by a process serving loops.
pub struct Ports {
    estimates: Inbox<Estimate>,
    command_out: Outbox<Command, CommandHeader>,
    supervisor: Inbox<Supervisor>,
}

impl Ports {
    /// Opens them on `services`.
    pub fn open(services: &Services) -> Result<Self, PipelineError> {
        Ok(Self {
            estimates: services.estimate()?.inbox()?,
            command_out: services.command()?.outbox()?,
            supervisor: services.supervisor()?.inbox()?,
        })
    }
}

/// [`run`] on a node already open in the plan's domain, with its ports (a process serving
/// several loops keeps both).
pub fn run_on(
    plan: &RunPlan,
    start: ControllerStart,
    services: &Services,
    ports: &Ports,
) -> Result<ControllerRunReport, PipelineError> {
    let role_id = RoleId::Controller { id: start.id, kind: start.kind };
    let mut role = Role::new(plan, role_id, services)?;
    let Ports { estimates, command_out, supervisor } = ports;
    // What an earlier loop left (its last estimates and orders): its processes have ended it.
    estimates.drain(|_, _| {})?;
    // Their registry is taken (a standby that starts mid-run has only the latest order, as
    // history), their STOP is not: it may be an earlier loop's.
    let mut trust = Trust::new(plan.orders_from);
    supervisor.drain_from(|from, _, s| {
        trust.order(from, &s);
    })?;
    let waitset = new_waitset()?;
    let _estimate_guard = attach(&waitset, estimates.listener())?;
    let _supervisor_guard = attach(&waitset, supervisor.listener())?;
    let node = role_id.node_name();
    let mut answering = Answering {
        controller: start.kind.scheme().map(|s| plan.config.controller(s)),
        header: CommandHeader { controller_id: start.id, generation: start.generation },
        scheme_code: start.kind.code(),
        command_out,
        compute: role.recorder(&format!("{node}.compute"))?,
        solve: role.recorder(&format!("{node}.solve"))?,
        prepare: match start.kind.scheme() {
            Some(Scheme::Nmpc) if plan.config.nmpc.method.prepares() => {
                Some(role.recorder(&format!("{node}.prepare"))?)
            }
            _ => None,
        },
        last_tick: None,
        report: ControllerRunReport::default(),
    };
    let mut pending: Option<(Estimate, Stopwatch)> = None;
    let mut stop = false;
    if start.linked {
        role.status.mark_linked();
    }
    let mut waiter = Waiter::new(&waitset, plan.waiting);
    let mut next_input = super::NextInput::new(&plan.clock);
    role.status.phase(NodeStatus::READY)?;

    let reason = loop {
        // Wait; follow the supervisor; keep the newest valid estimate; answer it.
        let woke = waiter.wait(Duration::from_millis(500), &[estimates, supervisor])?;
        if let Some(why) = interruption(woke, &role.parent) {
            break why;
        }
        supervisor.take_from(|from, _, s: Supervisor| {
            stop |= trust.order(from, &s) && s.layout_version == LAYOUT_VERSION && s.mode == Supervisor::STOP;
        })?;
        if stop {
            break "the supervisor's STOP".to_owned();
        }
        let (last_tick, report) = (answering.last_tick, &mut answering.report);
        estimates.take_from(|from, _, e: Estimate| {
            // Over a link, the estimates come from this host's link, as the orders do.
            let genuine =
                if start.linked { trust.orders_sender(from, ESTIMATE) } else { trust.estimator(from, ESTIMATE) };
            if !genuine {
                return;
            }
            let received = Stopwatch::start();
            let fresh = last_tick.is_none_or(|t| e.tick > t);
            if !fresh || e.validate(None).is_err() {
                report.rejected += 1;
            } else if pending.replace((e, received)).is_some() {
                report.skipped += 1;
            }
        })?;
        // SIGUSR1: the files now, whether or not an estimate is waiting.
        let dump = crate::signals::take_dump_request();
        if let Some((estimate, received)) = pending.take() {
            answering.answer(&estimate, received)?;
            waiter.expect(next_input.after(estimate.tick, received.started()));
        }
        answering.roll(dump).map_err(role.latency_error())?;
        let (report, compute) = (answering.report, answering.compute.total());
        let p99 = || compute.value_at_quantile(0.99);
        role.status.progress(answering.last_tick.unwrap_or(0), report.skipped, report.rejected, p99)?;
    };
    let report = answering.report;
    tracing::info!(
        spin_fallbacks = waiter.fallbacks(),
        foreign_samples = trust.foreign.count,
        "exiting after {} commands (last tick {:?}): {reason}",
        report.answered,
        answering.last_tick
    );
    answering.roll(true).map_err(role.latency_error())?;
    role.status.set_p99(answering.compute.total().value_at_quantile(0.99));
    role.status.phase(NodeStatus::FINISHED)?;
    Ok(report)
}
