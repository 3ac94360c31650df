//! The estimator process: the sensor model and the filter. It turns each `PlantState` into an
//! `Estimate` and records its own step time in `latency/estimator.*`.

use super::{PipelineError, Role, RoleId, interruption};
use crate::clock::Stopwatch;
use crate::estimate::{EstimateDiverged, check_estimate};
use crate::ipc::senders::Trust;
use crate::ipc::services::PLANT_STATE;
use crate::ipc::waiting::{Waiter, attach, new_waitset};
use crate::ipc::{Estimate, Inbox, IpcError, LAYOUT_VERSION, NodeStatus, Outbox, PlantState, Services, Supervisor};
use crate::plan::RunPlan;
use crate::record::latency::LatencyRecorder;
use crate::sim::EstimationStage;
use std::time::Duration;

/// How an estimator run went.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct EstimatorReport {
    /// States rejected (non-finite, wrong version, or an old tick).
    pub rejected: u64,
    /// Ticks coasted through because their state never arrived (realtime overload).
    pub skipped: u64,
}

/// The filter's side of one tick: estimate x̂(k) from x(k) and publish it.
struct Filtering<'a> {
    stage: EstimationStage,
    filter_code: u32,
    reference: crate::control::ReferencePath,
    estimate_out: &'a Outbox<Estimate>,
    step_time: LatencyRecorder,
    next_tick: u64,
    report: EstimatorReport,
}

/// What a batch of states ended with.
enum Outcome {
    /// Go on.
    Continue,
    /// The plant's last state came.
    Finished,
    /// x̂ became non-finite (it was not published).
    Diverged(EstimateDiverged),
}

impl Filtering<'_> {
    /// Takes one state: rejects an invalid or old one, coasts through ticks that never came,
    /// estimates and publishes x̂(k).
    fn on_state(&mut self, s: &PlantState) -> Result<Outcome, IpcError> {
        if s.layout_version == LAYOUT_VERSION && s.flags & PlantState::FINISHED != 0 {
            return Ok(Outcome::Finished);
        }
        if s.validate(None).is_err() || s.tick < self.next_tick {
            self.report.rejected += 1;
            return Ok(Outcome::Continue);
        }
        // A realtime plant that catches up after a stall can outrun the subscriber's buffer;
        // coast through the lost ticks rather than waiting for them forever.
        for _ in self.next_tick..s.tick {
            self.stage.skip_tick(&s.applied_vector());
            self.report.skipped += 1;
        }
        let clock = Stopwatch::start();
        let xhat = self.stage.estimate(&s.state_vector(), &s.applied_vector());
        if let Err(e) = check_estimate(s.tick, &xhat, &s.state_vector()) {
            // Never publish it: the controllers would reject it and the loop go open.
            return Ok(Outcome::Diverged(e));
        }
        self.estimate_out.send(Estimate {
            layout_version: LAYOUT_VERSION,
            filter: self.filter_code,
            tick: s.tick,
            estimate: xhat.into(),
            applied_previous: s.applied,
            reference: self.reference.at(s.tick).into(),
            disturbance: self.stage.disturbance().into(),
        })?;
        self.step_time.record(clock.elapsed_ns());
        self.next_tick = s.tick + 1;
        Ok(Outcome::Continue)
    }
}

/// Runs until the plant's last state, a STOP, a stopping signal or the parent's exit, and
/// logs which. States that never arrived are coasted through and reported as `misses` in the
/// status; an estimate that is not finite stops the process (exit 4) without being published.
pub fn run(plan: &RunPlan) -> Result<EstimatorReport, PipelineError> {
    let services = Services::open(&plan.domain, &RoleId::Estimator.node_name())?;
    run_on(plan, &services, &Ports::open(&services)?)
}

/// The estimator's ports, kept from loop to loop by a process serving loops.
pub struct Ports {
    states: Inbox<PlantState>,
    estimate_out: Outbox<Estimate>,
    supervisor: Inbox<Supervisor>,
}

impl Ports {
    /// Opens them on `services`.
    pub fn open(services: &Services) -> Result<Self, PipelineError> {
        Ok(Self {
            states: services.plant_state()?.inbox()?,
            estimate_out: services.estimate()?.outbox()?,
            supervisor: services.supervisor()?.inbox()?,
        })
    }
}

/// [`run`] on a node already open in the plan's domain, with its ports (a process serving
/// several loops keeps both).
pub fn run_on(plan: &RunPlan, services: &Services, ports: &Ports) -> Result<EstimatorReport, PipelineError> {
    let mut role = Role::new(plan, RoleId::Estimator, services)?;
    let Ports { states, estimate_out, supervisor } = ports;
    // What an earlier loop left (its last states and orders): its processes have ended it.
    states.drain(|_, _| {})?;
    // Their registry is taken, their STOP is not: it may be an earlier loop's.
    let mut trust = Trust::new(plan.orders_from);
    supervisor.drain_from(|from, _, s| {
        trust.order(from, &s);
    })?;
    let waitset = new_waitset()?;
    let _state_guard = attach(&waitset, states.listener())?;
    let _supervisor_guard = attach(&waitset, supervisor.listener())?;
    let mut filtering = Filtering {
        stage: EstimationStage::new(&plan.config, plan.filter, plan.seed),
        filter_code: plan.filter.code(),
        reference: plan.config.reference_path(),
        estimate_out,
        step_time: role.recorder("estimator")?,
        next_tick: 0,
        report: EstimatorReport::default(),
    };
    let mut waiter = Waiter::new(&waitset, plan.waiting);
    let mut next_input = super::NextInput::new(&plan.clock);
    role.status.phase(NodeStatus::READY)?;

    let mut stop = false;
    let reason = loop {
        // Wait; follow the supervisor; take the states that came; keep the files and the
        // status up to date (the status, sent at least once a second, is the heartbeat).
        let woke = waiter.wait(Duration::from_millis(500), &[states, supervisor])?;
        if let Some(why) = interruption(woke, &role.parent) {
            break why;
        }
        supervisor.take_from(|from, _, s: Supervisor| {
            stop |= trust.order(from, &s) && s.layout_version == LAYOUT_VERSION && s.mode == Supervisor::STOP;
        })?;
        let mut outcome = Ok(Outcome::Continue);
        let mut arrived = None;
        states.take_from(|from, _, s: PlantState| {
            if !trust.plant(from, PLANT_STATE) {
                return;
            }
            arrived.get_or_insert_with(|| (s.tick, crate::clock::now()));
            if matches!(outcome, Ok(Outcome::Continue)) {
                outcome = filtering.on_state(&s);
            }
        })?;
        if let Some((tick, at)) = arrived {
            waiter.expect(next_input.after(tick, at));
        }
        match outcome? {
            Outcome::Continue => {}
            Outcome::Finished => break "the plant's last state".to_owned(),
            Outcome::Diverged(e) => {
                tracing::error!("exiting: {e}");
                super::run_dir::write_estimate_diverged(&plan.run_dir, &e);
                filtering.step_time.flush().map_err(role.latency_error())?;
                role.status.phase(NodeStatus::FAILED)?;
                return Err(PipelineError::EstimateDiverged(e));
            }
        }
        if stop {
            break "the supervisor's STOP".to_owned();
        }
        let dump = crate::signals::take_dump_request();
        let rolled = if dump { filtering.step_time.flush() } else { filtering.step_time.roll_if_due() };
        rolled.map_err(role.latency_error())?;
        let (report, step_time) = (filtering.report, filtering.step_time.total());
        let p99 = || step_time.value_at_quantile(0.99);
        role.status.progress(filtering.next_tick.saturating_sub(1), report.skipped, report.rejected, p99)?;
    };
    tracing::info!(
        spin_fallbacks = waiter.fallbacks(),
        foreign_samples = trust.foreign.count,
        "exiting after tick {}: {reason}",
        filtering.next_tick.saturating_sub(1)
    );
    filtering.step_time.flush().map_err(role.latency_error())?;
    role.status.set_p99(filtering.step_time.total().value_at_quantile(0.99));
    role.status.phase(NodeStatus::FINISHED)?;
    Ok(filtering.report)
}
