//! `auv-estimator`: the sensor and the filter of one closed loop.
#![forbid(unsafe_code)]
// Input a user gets wrong and I/O end in a named error, never a panic (clippy.toml lets
// tests unwrap); an `expect` left states an invariant the code itself keeps.
#![deny(clippy::unwrap_used, clippy::expect_used)]

use auvmpc::cli::{PlanArgs, process_main};
use clap::Parser;
use std::process::ExitCode;

/// The estimator process: for every state on `auv/plant/state` it draws the position/heading
/// measurement, runs the plan's filter and publishes x̂ on `auv/estimate`. Writes
/// latency/estimator.* into the plan's run directory. Started by `auvctl run`.
#[derive(Debug, Parser)]
#[command(name = "auv-estimator", version, about, long_about)]
struct Args {
    #[command(flatten)]
    plan: PlanArgs,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let node = auvmpc::pipeline::RoleId::Estimator.node_name();
    let open = auvmpc::pipeline::estimator::Ports::open;
    process_main("auv-estimator", &args.plan, (&node, "auv-estimator.log"), open, |plan, services, ports| {
        auvmpc::pipeline::estimator::run_on(plan, services, ports).map(drop)
    })
}
