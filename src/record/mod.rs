//! Files a run writes: trajectory and timing CSVs, QP dumps, the binary run log, latency
//! histograms, the supervisor's event log, the run directory's lock, and the JSON summaries
//! (`summary.json`, `plant.json`): the file schemas every reader shares.

pub mod budget;
pub mod events;
pub mod export;
pub mod latency;
pub mod lock;
pub mod plant_report;
pub mod qp_dump;
pub mod run_log;
pub mod summary;
pub mod timing;
pub mod trajectory;

pub use qp_dump::{QpDumpWriter, parse_qp_record, qp_record};
pub use timing::{TIMING_HEADER, TimingRow, TimingWriter, read_timing};
pub use trajectory::{TRAJECTORY_HEADER, TrajectoryRow, TrajectoryWriter, controller_inputs, read_trajectory};

/// A file that could not be read, written or created, and why.
#[derive(Debug, thiserror::Error)]
#[error("{}: {source}", path.display())]
pub struct FileError {
    /// The file (or directory).
    pub path: std::path::PathBuf,
    /// Why.
    #[source]
    pub source: std::io::Error,
}

/// Wraps an I/O error with the file it happened to, for `map_err`: `.map_err(file_error(&path))?`.
pub fn file_error(path: impl Into<std::path::PathBuf>) -> impl FnOnce(std::io::Error) -> FileError {
    let path = path.into();
    move |source| FileError { path, source }
}
