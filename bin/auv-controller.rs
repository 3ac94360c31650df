//! `auv-controller`: one MPC scheme answering every estimate with a command.
#![forbid(unsafe_code)]

use auvmpc::cli::{ProcessArgs, SchemeArg, exit_with, init_process};
use auvmpc::pipeline::PipelineError;
use auvmpc::pipeline::controller::{ControllerOptions, run};
use clap::Parser;
use std::process::ExitCode;

/// A controller process: for every x̂ on `auv/estimate` it computes τ with its scheme and
/// publishes it on `auv/command` under its --id; the plant applies the active id's commands
/// (the others are standbys). Writes latency/controller-<id>.{compute,solve}.* into
/// --run-dir. Started by `auvctl run`.
#[derive(Debug, Parser)]
#[command(name = "auv-controller", version, about, long_about)]
struct Args {
    #[command(flatten)]
    process: ProcessArgs,
    /// The controller scheme.
    #[arg(long, value_enum)]
    scheme: SchemeArg,
    /// This controller's id (≥ 1), unique among the loop's controllers.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    id: u32,
    /// Start count of this id (set by the supervisor on restarts).
    #[arg(long, default_value_t = 1)]
    generation: u32,
    /// Answer u(k−1) at once instead of computing (transport benchmarks).
    #[arg(long)]
    noop: bool,
}

fn main() -> ExitCode {
    let args = Args::parse();
    exit_with(
        "auv-controller",
        (|| -> Result<(), PipelineError> {
            init_process()?;
            let options = ControllerOptions {
                config: args.process.config.load()?.config,
                scheme: (!args.noop).then(|| args.scheme.into()),
                id: args.id,
                generation: args.generation,
                run_dir: args.process.run_dir.clone(),
                domain: args.process.domain()?,
                waiting: args.process.waiting(),
            };
            run(&options)?;
            Ok(())
        })(),
    )
}
