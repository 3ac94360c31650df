//! The estimator process: the sensor model and the filter. It turns each `PlantState` into an
//! `Estimate` and records its own step time in `latency/estimator.*`.

use super::{ParentWatch, PipelineError, StatusReporter, interruption, io_error};
use crate::clock::Stopwatch;
use crate::config::{Config, FilterChoice};
use crate::ipc::waiting::{attach, new_waitset, wait};
use crate::ipc::{Domain, Estimate, LAYOUT_VERSION, NodeStatus, PlantState, Services, Supervisor, Waiting};
use crate::record::latency::LatencyRecorder;
use crate::sim::{EstimationStage, check_estimate};
use std::path::PathBuf;
use std::time::Duration;

/// What the estimator needs to run.
#[derive(Debug, Clone)]
pub struct EstimatorOptions {
    /// The resolved configuration.
    pub config: Config,
    /// The run seed (sensor-noise stream).
    pub seed: u64,
    /// KF, EKF or truth.
    pub filter: FilterChoice,
    /// Where `latency/` goes.
    pub run_dir: PathBuf,
    /// The run's iceoryx2 domain.
    pub domain: Domain,
    /// Block (default) or spin while waiting.
    pub waiting: Waiting,
}

fn filter_code(filter: FilterChoice) -> u32 {
    match filter {
        FilterChoice::Truth => 0,
        FilterChoice::Kf => 1,
        FilterChoice::Ekf | FilterChoice::Auto => 2,
    }
}

/// Runs until the plant's last state, a STOP, a stopping signal or the parent's exit, and
/// logs which. Returns the number of states rejected (non-finite, wrong version, or an old
/// tick). States that never arrived are coasted through and reported as `misses` in the
/// status.
pub fn run(options: &EstimatorOptions) -> Result<u64, PipelineError> {
    let services = Services::open(&options.domain, "estimator")?;
    let states = services.plant_state.inbox()?;
    let estimate_out = services.estimate.outbox()?;
    let supervisor = services.supervisor.inbox()?;
    let mut status = StatusReporter::new(&services, NodeStatus::ESTIMATOR, 0, 0)?;
    let waitset = new_waitset()?;
    let _state_guard = attach(&waitset, states.listener())?;
    let _supervisor_guard = attach(&waitset, supervisor.listener())?;
    let parent = ParentWatch::new();
    let mut stage = EstimationStage::new(&options.config, options.filter, options.seed);
    let reference: [f64; 6] = options.config.reference().into();
    let latency_dir = options.run_dir.join("latency");
    std::fs::create_dir_all(&latency_dir).map_err(io_error(latency_dir.clone()))?;
    let mut step_time = LatencyRecorder::create(&latency_dir, "estimator", Duration::from_secs(1))
        .map_err(io_error(latency_dir.clone()))?;
    let mut next_tick = 0u64;
    let mut rejected = 0u64;
    let mut skipped = 0u64;
    let mut finished = false;
    let mut stop = false;
    let mut failure = None;
    let mut diverged = None;
    status.phase(NodeStatus::READY)?;

    let reason = loop {
        if finished {
            break "the plant's last state".to_owned();
        }
        if stop {
            break "the supervisor's STOP".to_owned();
        }
        if let Some(why) = interruption(wait(&waitset, options.waiting.timeout(Duration::from_millis(500)))?, &parent) {
            break why;
        }
        status.heartbeat()?;
        supervisor
            .drain(|_, s: Supervisor| stop |= s.layout_version == LAYOUT_VERSION && s.mode == Supervisor::STOP)?;
        states.drain(|_, s: PlantState| {
            if failure.is_some() || diverged.is_some() || finished {
                return;
            }
            if s.layout_version == LAYOUT_VERSION && s.flags & PlantState::FINISHED != 0 {
                finished = true;
                return;
            }
            if s.validate(None).is_err() || s.tick < next_tick {
                rejected += 1;
                return;
            }
            // A realtime plant that catches up after a stall can outrun the subscriber's
            // buffer; coast through the lost ticks rather than waiting for them forever.
            for _ in next_tick..s.tick {
                stage.skip_tick(&s.applied_vector());
                skipped += 1;
            }
            let clock = Stopwatch::start();
            let xhat = stage.estimate(&s.state_vector(), &s.applied_vector());
            if let Err(e) = check_estimate(s.tick, &xhat, &s.state_vector()) {
                // Never publish it: the controllers would reject it and the loop go open.
                diverged = Some(e);
                return;
            }
            let sample = Estimate {
                layout_version: LAYOUT_VERSION,
                filter: filter_code(options.filter),
                tick: s.tick,
                estimate: xhat.into(),
                applied_previous: s.applied,
                reference,
            };
            if let Err(e) = estimate_out.send(sample) {
                failure = Some(e);
            }
            step_time.record(clock.elapsed_ns());
            next_tick = s.tick + 1;
        })?;
        if let Some(e) = failure.take() {
            return Err(e.into());
        }
        if let Some(e) = diverged.take() {
            tracing::error!("exiting: {e}");
            step_time.flush().map_err(|e| io_error(&latency_dir)(e))?;
            status.phase(NodeStatus::FAILED)?;
            return Err(PipelineError::EstimateDiverged(e));
        }
        // Lazily: the path is cloned only on an error, not every tick.
        step_time.roll_if_due().map_err(|e| io_error(&latency_dir)(e))?;
        if crate::signals::take_dump_request() {
            step_time.flush().map_err(|e| io_error(&latency_dir)(e))?;
        }
        status.progress(next_tick.saturating_sub(1), skipped, rejected, step_time.total().value_at_quantile(0.99))?;
    };
    tracing::info!("exiting after tick {}: {reason}", next_tick.saturating_sub(1));
    step_time.flush().map_err(io_error(latency_dir))?;
    status.phase(NodeStatus::FINISHED)?;
    Ok(rejected)
}
