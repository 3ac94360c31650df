//! Reports of runs.

pub mod chapter;
pub mod experiment;
pub mod figures;
pub mod summary;
pub mod swaps;

pub use summary::RunSummary;
