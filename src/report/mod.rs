//! Reports of runs.

pub mod chapter;
pub mod experiment;
pub mod figures;
pub mod run;
