//! Warm loops: the plant, estimator and controller processes of an experiment's loops kept
//! from one loop to the next (`auvctl exp`, one set per worker).
//!
//! A loop of 100 lockstep ticks takes ~10 ms; starting its processes took four times that,
//! most of it each process opening its node and topics and the supervisor creating them
//! (measured with per-phase timestamps: the supervisor's ports 8 ms, spawning 6–15 ms, the
//! children ready 19 ms later, their teardown and the domain's removal 6–9 ms), and next the
//! ports (0.3–0.6 ms each: a new port connects to every port of its peers). Here the processes
//! serve loops ([`super::serve`]): the worker's domain, its topics, the processes' nodes and
//! their ports stay open, and a loop costs its run files, its files' reading and its ticks.
//!
//! What makes a loop on reused processes the same as one on fresh processes:
//! - every sample of the last loop was sent before this loop's plan went out (every process
//!   answered that its loop was over, and a sample is in its subscribers' buffers when its
//!   send returns), so a process that drops what its inputs hold when its loop starts (each
//!   `run_on` does) has nothing of the last loop left. The supervisor sends this loop's WAIT
//!   before the plan, so it is dropped with them; nothing depends on it (the plant waits for
//!   RUN, the others for STOP, both sent only after every process reported ready), and a
//!   process that subscribes later (a standby started during the loop) is given it as the
//!   topic's history, never the last loop's STOP;
//! - the supervisor's own subscribers are drained once every process has answered
//!   ([`super::supervisor::Ports::forget_earlier_loops`]);
//! - every state a loop computes with is built from its plan (seeded streams, filters,
//!   controllers); the processes keep only their nodes and ports.
//!
//! A loop that fails retires its processes (they exit, or are stopped) and the next loop starts
//! fresh ones, so a failure is seen exactly as with processes of one loop; so do loops this
//! cannot serve ([`WarmLoops::fits`]): they run as `auvctl run` runs them.

use super::PipelineError;
use super::child::ChildProcess;
use super::fleet::Fleet;
use super::run_dir::{DomainFiles, prepare_directory};
use super::supervisor::{
    Ports, Processes, SupervisorOptions, check_budget, drive, finish_run, open_loop, run as run_fresh, write_run_files,
};
use crate::ipc::Domain;
use crate::plan::{ControllerKind, PLAN_FILE, RunPlan};
use crate::record::summary::RunSummary;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// How long a process has to answer that its loop is done, or to exit when told there are no
/// more loops, before it is stopped.
const GRACE: Duration = Duration::from_secs(2);

/// The processes between two loops.
struct Idle {
    plant: ChildProcess,
    estimator: ChildProcess,
    /// The controller and its id (its node's name).
    controller: (ChildProcess, u32),
}

impl Idle {
    /// Which process ended since the last loop (a signal from outside), and how, if one did.
    fn ended(&mut self) -> Option<String> {
        [&mut self.plant, &mut self.estimator, &mut self.controller.0].into_iter().find_map(|child| {
            let status = child.poll()?;
            Some(format!("{} (pid {}) {}", child.name(), child.pid(), child.describe_end(status)))
        })
    }
}

/// One worker's loops on kept processes, in one domain of its own.
pub struct WarmLoops {
    bin_dir: PathBuf,
    /// Dropped first ([`Drop`]): the processes exit before the ports and files go.
    idle: Option<Idle>,
    ports: Ports,
    /// The worker's domain; removes its files when the worker is done (after the ports).
    domain: DomainFiles,
    /// Loops run on processes kept from an earlier loop.
    kept: u64,
}

impl WarmLoops {
    /// A new domain with the supervisor's ports; the processes start with the first loop.
    pub fn new(bin_dir: &Path) -> Result<Self, PipelineError> {
        let domain = Domain::unique();
        domain.iceoryx_config()?;
        super::run_dir::clean_stale_domains();
        let ports = Ports::open(&domain, None)?;
        Ok(Self { bin_dir: bin_dir.to_path_buf(), idle: None, ports, domain: DomainFiles(domain), kept: 0 })
    }

    /// Loops that ran on processes kept from an earlier loop.
    pub fn kept(&self) -> u64 {
        self.kept
    }

    /// The process ids of the plant, the estimator and the controller kept for the next loop,
    /// if there are any.
    pub fn pids(&self) -> Option<[u32; 3]> {
        let idle = self.idle.as_ref()?;
        let pid = |child: &ChildProcess| child.pid().as_raw() as u32;
        Some([pid(&idle.plant), pid(&idle.estimator), pid(&idle.controller.0)])
    }

    /// Whether `plan` can run on serving processes: one controller started by the supervisor,
    /// no planned swaps, no outside readers, no link, and a plan path that fits on a line.
    pub fn fits(plan: &RunPlan, options: &SupervisorOptions) -> bool {
        let one = matches!(plan.controllers.as_slice(), [c] if !c.outside && c.kind != ControllerKind::Custom);
        let line = plan.run_dir.join(PLAN_FILE).to_str().is_some_and(|p| !p.contains('\n'));
        one && plan.swaps.is_empty() && plan.wait_for_readers == 0 && options.link.is_none() && line
    }

    /// Runs the loop of `plan` (its domain replaced by this worker's) as
    /// [`super::supervisor::run`] does, on the processes of the previous loop if it succeeded;
    /// a plan that does not [fit](Self::fits) runs on fresh processes in its own domain.
    pub fn run(&mut self, plan: &RunPlan, options: &SupervisorOptions) -> Result<RunSummary, PipelineError> {
        if !Self::fits(plan, options) {
            return run_fresh(plan, options);
        }
        let plan = &RunPlan { domain: self.domain.0.clone(), ..plan.clone() };
        check_budget(plan)?;
        let _lock = prepare_directory(&plan.run_dir, options.force)?;
        write_run_files(plan, options)?;
        let result = self.run_written(plan);
        // The domain goes on to the job's next loop: a reader that found it from this run's
        // directory would see that loop, not this one.
        let _ = std::fs::remove_file(plan.run_dir.join("config/iceoryx2.toml"));
        let _ = std::fs::remove_dir(plan.run_dir.join("config"));
        result
    }

    /// The loop of `plan`, whose files are written, from its WAIT to its summary; keeps its
    /// processes for the next loop if it succeeded, retires them otherwise.
    fn run_written(&mut self, plan: &RunPlan) -> Result<RunSummary, PipelineError> {
        self.ports.forget_earlier_loops()?;
        let (order, mut events) = open_loop(plan, &self.ports)?;
        let spawned = crate::clock::now();
        let mut procs = self.lend(plan, &mut events)?;
        let result = drive(plan, None, &self.ports, &mut procs, (order, events, spawned))
            .and_then(|looped| finish_run(plan, looped, &procs));
        match result {
            Ok(_) => self.take_back(procs, plan.active().id),
            Err(_) => retire(procs),
        }
        result
    }

    /// The loop's processes, given its plan: the kept ones, or new ones if there are none
    /// (or the controller's id changed). Records the controller's start in `events`.
    fn lend(&mut self, plan: &RunPlan, events: &mut super::run_dir::EventLog) -> Result<Processes, PipelineError> {
        let logs = plan.run_dir.join("logs");
        let plan_file = plan.run_dir.join(PLAN_FILE);
        let active = plan.active();
        let controller_log = logs.join(super::controller_log_name(active.id));
        let idle = match self.idle.take() {
            Some(mut idle) => match idle.ended() {
                None if idle.controller.1 == active.id => Some(idle),
                ended => {
                    if let Some(how) = ended {
                        tracing::warn!("{how} between two loops; new processes run the next loop");
                    }
                    retire_idle(idle);
                    None
                }
            },
            None => None,
        };
        let kept = idle.is_some();
        let Idle { mut plant, mut estimator, controller: (mut controller, _) } = match idle {
            Some(idle) => idle,
            None => Idle {
                plant: ChildProcess::spawn_serving("auv-plant", &self.bin_dir, &[], &logs.join("auv-plant.log"))?,
                estimator: ChildProcess::spawn_serving(
                    "auv-estimator",
                    &self.bin_dir,
                    &[],
                    &logs.join("auv-estimator.log"),
                )?,
                controller: (
                    ChildProcess::spawn_serving(
                        "auv-controller",
                        &self.bin_dir,
                        &["--id".to_owned(), active.id.to_string()],
                        &controller_log,
                    )?,
                    active.id,
                ),
            },
        };
        plant.serve(&plan_file, &logs.join("auv-plant.log"))?;
        estimator.serve(&plan_file, &logs.join("auv-estimator.log"))?;
        controller.serve(&plan_file, &controller_log)?;
        let pid = controller.pid();
        let mut fleet = Fleet::new(self.bin_dir.clone(), plan_file, logs);
        fleet.adopt(active.id, active.kind, controller);
        let detail = if kept {
            format!("at start, active (pid {pid}, kept from the job's previous loop)")
        } else {
            format!("at start, active (pid {pid}; it serves the job's next loops)")
        };
        events.write(0, "start_controller", active.id, active.kind.name(), &detail)?;
        self.kept += u64::from(kept);
        Ok(Processes { plant, estimator, fleet, link: None })
    }

    /// Keeps the processes of a loop that succeeded if every one answered and can serve on;
    /// retires them otherwise.
    fn take_back(&mut self, procs: Processes, id: u32) {
        let Processes { mut plant, mut estimator, mut fleet, link: _ } = procs;
        let mut controller = fleet.release(id);
        let serve_on = controller.as_mut().is_some_and(ChildProcess::can_serve);
        match controller {
            Some(controller) if serve_on && plant.can_serve() && estimator.can_serve() => {
                self.idle = Some(Idle { plant, estimator, controller: (controller, id) });
            }
            controller => {
                tracing::info!("a process of the loop cannot serve another; the next loop starts new ones");
                for mut child in [Some(plant), Some(estimator), controller].into_iter().flatten() {
                    child.close(GRACE);
                }
            }
        }
    }
}

/// Ends the processes of a loop that failed: each is told there are no more loops and given
/// [`GRACE`] to exit (one that already has is reaped).
fn retire(procs: Processes) {
    let Processes { mut plant, mut estimator, mut fleet, link: _ } = procs;
    plant.close(GRACE);
    estimator.close(GRACE);
    fleet.close_all(GRACE);
}

fn retire_idle(idle: Idle) {
    let Idle { mut plant, mut estimator, controller: (mut controller, _) } = idle;
    for child in [&mut plant, &mut estimator, &mut controller] {
        child.close(GRACE);
    }
}

impl Drop for WarmLoops {
    fn drop(&mut self) {
        if let Some(idle) = self.idle.take() {
            retire_idle(idle);
        }
    }
}
