//! Reports of runs.

pub mod summary;

pub use summary::RunSummary;
