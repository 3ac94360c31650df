//! auvmpc — model-predictive control of a 3-DOF underwater vehicle.
#![deny(unsafe_code)] // only ipc::samples allows it, for iceoryx2's ZeroCopySend derive

pub mod cli;
pub mod clock;
pub mod config;
pub mod control;
pub mod estimate;
pub mod exit;
pub mod experiment;
pub mod floats;
pub mod ipc;
pub mod linalg;
pub mod metrics;
pub mod model;
pub mod monitor;
pub mod pipeline;
pub mod plan;
pub mod predict;
pub mod record;
pub mod replay;
pub mod report;
pub mod rng;
pub mod signals;
pub mod sim;
