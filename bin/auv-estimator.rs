//! `auv-estimator`: the sensor and the filter of one closed loop.
#![forbid(unsafe_code)]

use auvmpc::cli::{ProcessArgs, exit_with, init_process};
use auvmpc::config::FilterChoice;
use auvmpc::pipeline::PipelineError;
use auvmpc::pipeline::estimator::{EstimatorOptions, run};
use clap::{Parser, ValueEnum};
use std::process::ExitCode;

/// The estimator process: for every state on `auv/plant/state` it draws the position/heading
/// measurement, runs the filter and publishes x̂ on `auv/estimate`. Writes
/// latency/estimator.* into --run-dir. Started by `auvctl run`.
#[derive(Debug, Parser)]
#[command(name = "auv-estimator", version, about, long_about)]
struct Args {
    #[command(flatten)]
    process: ProcessArgs,
    /// Run seed: the sensor-noise stream derives from it.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// The filter.
    #[arg(long, value_enum)]
    filter: FilterArg,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum FilterArg {
    /// Linear Kalman filter on the affine model (the chapter's pairing for linear MPC).
    Kf,
    /// Extended Kalman filter (for NMPC and MPC-RNN).
    Ekf,
    /// Perfect state feedback: x̂ = x.
    Truth,
}

fn main() -> ExitCode {
    let args = Args::parse();
    exit_with(
        "auv-estimator",
        (|| -> Result<(), PipelineError> {
            init_process()?;
            let options = EstimatorOptions {
                config: args.process.config.load()?.config,
                seed: args.seed,
                filter: match args.filter {
                    FilterArg::Kf => FilterChoice::Kf,
                    FilterArg::Ekf => FilterChoice::Ekf,
                    FilterArg::Truth => FilterChoice::Truth,
                },
                run_dir: args.process.run_dir.clone(),
                domain: args.process.domain()?,
                waiting: args.process.waiting(),
            };
            run(&options)?;
            Ok(())
        })(),
    )
}
