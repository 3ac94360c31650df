//! Integration tests of auvmpc: each module checks one piece against an independent
//! reference (another solver, a plain implementation, a brute-force simulation, or a
//! physical property). Tolerances are named where they are used, with the reason.
#![allow(clippy::disallowed_methods)] // tests and benches time things with the clock itself

#[path = "support/reference.rs"]
mod reference;
mod util;

mod cli;
mod closed_loop;
mod config;
mod current;
mod filters;
mod layers;
mod layouts;
mod long_horizons;
mod nmpc;
mod nmpc_reference;
mod offset_free;
mod plant_metrics;
mod prediction;
mod qp_solver;
mod refusals;
mod rti;
mod statistics;
mod terminal_cost;
