//! Reports of runs.

pub mod aggregate;
pub mod chapter;
pub mod envelope;
pub mod experiment;
pub mod figures;
pub mod run;
pub mod seeds;
pub mod statistics;
pub mod stress;

use crate::record::{FileError, RecordError};
use std::path::{Path, PathBuf};

/// Why a report could not be written, always naming the file.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// A file or directory could not be read or written.
    #[error(transparent)]
    File(#[from] FileError),
    /// A run's file is not in its format.
    #[error(transparent)]
    Record(#[from] RecordError),
    /// A file every run directory has is missing or unreadable.
    #[error("{missing} (is {} a run directory of `auvctl run`?)", dir.display())]
    NotARun {
        /// The directory asked for.
        dir: PathBuf,
        /// The file that could not be read.
        missing: FileError,
    },
    /// The run's configuration does not load.
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    /// What a file holds, or should hold, cannot be used: a figure the plotting library could
    /// not draw, a histogram that does not decode or merge, a configuration that does not load.
    #[error("{}: {message}", path.display())]
    Content {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

/// For `map_err`: what went wrong with the content of `path`.
pub(crate) fn content_error<E: std::fmt::Display>(path: &Path) -> impl FnOnce(E) -> ReportError + '_ {
    move |e| ReportError::Content { path: path.to_path_buf(), message: e.to_string() }
}
