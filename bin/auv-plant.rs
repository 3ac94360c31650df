//! `auv-plant`: the simulated vehicle and the clock of one closed loop.
#![forbid(unsafe_code)]

use auvmpc::cli::{ClockArgs, ProcessArgs, SwapAt, exit_with, init_process};
use auvmpc::pipeline::PipelineError;
use auvmpc::pipeline::plant::{PlantOptions, run};
use clap::Parser;
use std::process::ExitCode;

/// The plant process: simulates the vehicle (truth), publishes its state on
/// `auv/plant/state` every tick, applies the active controller's command from `auv/command`,
/// and writes the run's trajectory.csv, timing.csv, run.log and latency/plant.loop.* into
/// --run-dir. Started by `auvctl run`; waits for the supervisor's start order.
#[derive(Debug, Parser)]
#[command(name = "auv-plant", version, about, long_about)]
struct Args {
    #[command(flatten)]
    process: ProcessArgs,
    /// Run seed: the drift and random-force stream derive from it.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[command(flatten)]
    clock: ClockArgs,
    /// Planned swap: from tick TICK apply controller ID's commands (repeatable). The plant
    /// holds the plan itself, so a lockstep run switches at exactly that tick.
    #[arg(long, value_name = "TICK:ID")]
    swap_at: Vec<SwapAt>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    exit_with(
        "auv-plant",
        (|| -> Result<(), PipelineError> {
            init_process()?;
            let config = args.process.config.load()?.config;
            let options = PlantOptions {
                clock: args.clock.clock(config.scenario.ts)?,
                config,
                seed: args.seed,
                run_dir: args.process.run_dir.clone(),
                domain: args.process.domain()?,
                waiting: args.process.waiting(),
                planned_swaps: args.swap_at.iter().map(|s| (s.tick, s.id)).collect(),
            };
            run(&options)?;
            Ok(())
        })(),
    )
}
