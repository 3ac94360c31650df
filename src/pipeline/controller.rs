//! A controller process: one scheme, answering every estimate with a command, whether it is
//! the active controller or a standby (the plant decides which command it applies). It
//! records its compute and solver times in `latency/controller-<id>.{compute,solve}.*`.

use super::{ParentWatch, PipelineError, Signals, StatusReporter, Woke, attach, io_error, new_waitset, wait};
use crate::clock::Stopwatch;
use crate::config::Config;
use crate::control::{ControlInput, Controller, Scheme};
use crate::ipc::{Command, CommandHeader, Domain, Estimate, LAYOUT_VERSION, NodeStatus, Services, Supervisor};
use crate::model::{InputVector, StateVector};
use crate::record::latency::LatencyRecorder;
use std::path::PathBuf;
use std::time::Duration;

/// The scheme code of the no-op controller of transport benchmarks.
pub const NOOP_SCHEME: u32 = 255;

/// What a controller needs to run.
#[derive(Debug, Clone)]
pub struct ControllerOptions {
    /// The resolved configuration.
    pub config: Config,
    /// The scheme, or `None` for the no-op controller (answers u(k−1) at once; for measuring
    /// the transport alone).
    pub scheme: Option<Scheme>,
    /// This controller's id (≥ 1).
    pub id: u32,
    /// Incremented by the supervisor each time a process with this id starts.
    pub generation: u32,
    /// Where `latency/` goes.
    pub run_dir: PathBuf,
    /// The run's iceoryx2 domain.
    pub domain: Domain,
    /// Block (default) or spin while waiting.
    pub waiting: super::Waiting,
}

/// How a controller run went.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ControllerReport {
    /// Commands published.
    pub answered: u64,
    /// Estimates rejected as invalid.
    pub rejected: u64,
    /// Estimates skipped because a newer one was already waiting (realtime overload).
    pub skipped: u64,
}

/// Runs until a STOP, a signal or the parent's exit.
pub fn run(options: &ControllerOptions) -> Result<ControllerReport, PipelineError> {
    let node_name = format!("controller-{}", options.id);
    let services = Services::open(&options.domain, &node_name)?;
    let estimates = services.estimate.inbox()?;
    let command_out = services.command.outbox()?;
    let supervisor = services.supervisor.inbox()?;
    let scheme_code = options.scheme.map_or(NOOP_SCHEME, Scheme::code);
    let mut status = StatusReporter::new(&services, NodeStatus::CONTROLLER, options.id, scheme_code)?;
    let waitset = new_waitset()?;
    let _estimate_guard = attach(&waitset, estimates.listener())?;
    let _supervisor_guard = attach(&waitset, supervisor.listener())?;
    let signals = Signals::register()?;
    let parent = ParentWatch::new();
    let mut controller = options.scheme.map(|s| options.config.controller(s));
    let header = CommandHeader { controller_id: options.id, generation: options.generation };
    let latency_dir = options.run_dir.join("latency");
    std::fs::create_dir_all(&latency_dir).map_err(io_error(latency_dir.clone()))?;
    let recorder = |what: &str| {
        LatencyRecorder::create(&latency_dir, &format!("{node_name}.{what}"), Duration::from_secs(1))
            .map_err(io_error(latency_dir.clone()))
    };
    let (mut compute, mut solve) = (recorder("compute")?, recorder("solve")?);
    let mut report = ControllerReport::default();
    let mut last_tick: Option<u64> = None;
    let mut pending: Option<(Estimate, Stopwatch)> = None;
    let mut stop = false;
    status.phase(NodeStatus::READY)?;

    while !stop {
        if parent.orphaned() || wait(&waitset, options.waiting.timeout(Duration::from_millis(500)))? == Woke::Terminate
        {
            break;
        }
        status.heartbeat()?;
        supervisor
            .drain(|_, s: Supervisor| stop |= s.layout_version == LAYOUT_VERSION && s.mode == Supervisor::STOP)?;
        estimates.drain(|_, e: Estimate| {
            let received = Stopwatch::start();
            let fresh = last_tick.is_none_or(|t| e.tick > t);
            if !fresh || e.validate(None).is_err() {
                report.rejected += 1;
            } else if pending.replace((e, received)).is_some() {
                report.skipped += 1;
            }
        })?;
        let Some((estimate, received)) = pending.take() else { continue };
        let input = ControlInput {
            tick: estimate.tick,
            estimate: StateVector::from(estimate.estimate),
            reference: StateVector::from(estimate.reference),
            applied_previous: InputVector::from(estimate.applied_previous),
        };
        let (tau, iterations, status_code, solve_ns) = match controller.as_mut() {
            Some(c) => {
                let out = c.step(&input);
                (
                    out.command,
                    out.iterations,
                    crate::control::fallback::status_code(out.status, out.fallback),
                    out.solve_ns,
                )
            }
            None => (input.applied_previous, 0, crate::control::SolveStatus::Solved.code(), 0),
        };
        let compute_ns = received.elapsed_ns();
        command_out.send_with_header(
            header,
            Command {
                layout_version: LAYOUT_VERSION,
                status: status_code,
                tick: estimate.tick,
                tau: tau.into(),
                delta: (tau - input.applied_previous).into(),
                compute_ns,
                solve_ns,
                iterations,
                scheme: scheme_code,
            },
        )?;
        compute.record(compute_ns);
        solve.record(solve_ns);
        last_tick = Some(estimate.tick);
        report.answered += 1;
        // Lazily: the path is cloned only on an error, not every tick.
        compute.roll_if_due().and_then(|()| solve.roll_if_due()).map_err(|e| io_error(&latency_dir)(e))?;
        if signals.take_dump_request() {
            compute.flush().and_then(|()| solve.flush()).map_err(|e| io_error(&latency_dir)(e))?;
        }
        status.progress(estimate.tick, report.skipped, report.rejected, compute.total().value_at_quantile(0.99))?;
    }
    compute.flush().and_then(|()| solve.flush()).map_err(io_error(latency_dir))?;
    status.phase(NodeStatus::FINISHED)?;
    Ok(report)
}
