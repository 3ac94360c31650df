//! `auv-plant`: the simulated vehicle and the clock of one closed loop.
#![forbid(unsafe_code)]
// Input a user gets wrong and I/O end in a named error, never a panic (clippy.toml lets
// tests unwrap); an `expect` left states an invariant the code itself keeps.
#![deny(clippy::unwrap_used, clippy::expect_used)]

use auvmpc::cli::{PlanArgs, process_main};
use clap::Parser;
use std::process::ExitCode;

/// The plant process: simulates the vehicle (truth), publishes its state on
/// `auv/plant/state` every tick, applies the active controller's command from `auv/command`,
/// and writes the run's trajectory.csv, timing.csv, run.log, plant.json and
/// latency/plant.loop.* into the plan's run directory. Started by `auvctl run`, which writes
/// the plan; waits for the supervisor's start order.
#[derive(Debug, Parser)]
#[command(name = "auv-plant", version, about, long_about)]
struct Args {
    #[command(flatten)]
    plan: PlanArgs,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let node = auvmpc::pipeline::RoleId::Plant.node_name();
    let open = auvmpc::pipeline::plant::Ports::open;
    process_main("auv-plant", &args.plan, (&node, "auv-plant.log"), open, |plan, services, ports| {
        auvmpc::pipeline::plant::run_on(plan, services, ports).map(drop)
    })
}
