//! auvmpc — model-predictive control of a 3-DOF underwater vehicle.
#![forbid(unsafe_code)]

pub mod clock;
pub mod config;
pub mod control;
pub mod estimate;
pub mod linalg;
pub mod metrics;
pub mod model;
pub mod predict;
pub mod record;
pub mod report;
pub mod rng;
pub mod sim;
