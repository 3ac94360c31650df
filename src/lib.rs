//! auvmpc — real-time model-predictive control of a 3-DOF autonomous underwater vehicle.
//!
//! The numerical core — the vehicle ([`model`]), its filters ([`estimate`]), predictions
//! ([`predict`]) and the three controllers of the thesis chapter ([`control`]: linear MPC,
//! Levenberg–Marquardt NMPC, MPC-RNN) — is plain structs with `step` methods that never touch
//! I/O. [`sim`] runs a closed loop of them in one process; [`pipeline`] runs the same stages as
//! separate processes over iceoryx2 ([`ipc`]), each reading one resolved [`RunPlan`].
//! [`record`] holds every file a run writes, [`report`] and [`replay`] read them back.
//!
//! The entry points a user of the crate needs are re-exported here:
//!
//! ```no_run
//! use auvmpc::{ClosedLoop, Config, Scheme};
//! let config = Config::default(); // the chapter's experiment 1
//! let mut closed_loop = ClosedLoop::new(&config, Scheme::Nmpc, 1, 1);
//! while !closed_loop.finished() {
//!     let record = closed_loop.step();
//!     println!("{}", record.row.to_csv());
//! }
//! ```
#![deny(unsafe_code)]
// only ipc::samples allows it, for iceoryx2's ZeroCopySend derive
// Input a user gets wrong and I/O end in a named error, never a panic (clippy.toml lets
// tests unwrap); an `expect` left states an invariant the code itself keeps, with its reason.
#![deny(clippy::unwrap_used, clippy::expect_used)]

pub mod cli;
pub mod clock;
pub mod config;
pub mod control;
pub mod estimate;
pub mod exit;
pub mod experiment;
pub(crate) mod floats;
pub mod ipc;
pub(crate) mod linalg;
pub mod metrics;
pub mod model;
pub mod monitor;
pub mod pipeline;
pub mod plan;
pub mod predict;
pub mod process;
pub mod record;
pub mod replay;
pub mod report;
pub mod rng;
pub mod signals;
pub mod sim;

pub use config::{Config, ConfigError, Filter, load};
pub use control::{AnyController, ControlInput, ControlOutput, Controller, Scheme, SolveStatus};
pub use exit::Exit;
pub use model::{InputVector, StateVector};
pub use plan::{Clock, RunPlan, RunRequest};
pub use record::TrajectoryRow;
pub use record::summary::RunSummary;
pub use sim::{ClosedLoop, run_to_directory};
