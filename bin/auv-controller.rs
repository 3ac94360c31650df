//! `auv-controller`: one MPC scheme answering every estimate with a command.
#![forbid(unsafe_code)]
// Input a user gets wrong and I/O end in a named error, never a panic (clippy.toml lets
// tests unwrap); an `expect` left states an invariant the code itself keeps.
#![deny(clippy::unwrap_used, clippy::expect_used)]

use auvmpc::cli::{PlanArgs, process_main};
use auvmpc::pipeline::PipelineError;
use auvmpc::pipeline::controller::{ControllerStart, run_on};
use auvmpc::plan::ControllerKind;
use clap::Parser;
use std::process::ExitCode;

/// A controller process: for every x̂ on `auv/estimate` it computes τ with its scheme and
/// publishes it on `auv/command` under its --id; the plant applies the active id's commands
/// (the others are standbys). Writes latency/controller-<id>.{compute,solve}.* into the plan's
/// run directory. Started by `auvctl run` (and `auvctl start-controller`).
#[derive(Debug, Parser)]
#[command(name = "auv-controller", version, about, long_about)]
struct Args {
    #[command(flatten)]
    plan: PlanArgs,
    /// This controller's id (≥ 1), unique among the loop's controllers.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    id: u32,
    /// What it runs: lmpc, nmpc, rnn, qp, or noop (answers u(k−1) at once: transport benchmarks)
    /// [default: the plan's controller with this id; with --serve, each loop's].
    #[arg(long, value_name = "SCHEME", value_parser = kind, conflicts_with = "serve")]
    scheme: Option<ControllerKind>,
    /// Start count of this id (set by the supervisor on restarts).
    #[arg(long, default_value_t = 1)]
    generation: u32,
    /// This process reaches the loop over a link from another host (set by `auvctl join`):
    /// its heartbeat says so, and the loop's supervisor watches it by that heartbeat.
    #[arg(long)]
    linked: bool,
}

fn kind(name: &str) -> Result<ControllerKind, String> {
    ControllerKind::from_name(name).ok_or_else(|| format!("unknown scheme `{name}`"))
}

fn main() -> ExitCode {
    let args = Args::parse();
    let node = auvmpc::pipeline::controller_node_name(args.id);
    let log_name = auvmpc::pipeline::controller_log_name(args.id);
    let open = auvmpc::pipeline::controller::Ports::open;
    process_main("auv-controller", &args.plan, (&node, &log_name), open, |plan, services, ports| {
        let kind = match args.scheme.or_else(|| plan.controller(args.id).map(|c| c.kind)) {
            Some(ControllerKind::Custom) => {
                return Err(PipelineError::Usage(
                    "`custom` is a controller of one's own that joins from outside (scripts/py_controller.py \
                     --scheme custom); auv-controller cannot run it"
                        .into(),
                ));
            }
            Some(kind) => kind,
            None => {
                return Err(PipelineError::Usage(format!(
                    "the plan starts no controller {}; give its --scheme",
                    args.id
                )));
            }
        };
        let start = ControllerStart { id: args.id, kind, generation: args.generation, linked: args.linked };
        run_on(plan, start, services, ports).map(drop)
    })
}
