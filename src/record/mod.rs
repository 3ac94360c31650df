//! Files a run writes: trajectory and timing CSVs, QP and NMPC-problem dumps, the binary run log, latency
//! histograms, the supervisor's event log, the run directory's lock, and the JSON summaries
//! (`summary.json`, `plant.json`): the file schemas every reader shares.

pub mod budget;
pub mod events;
pub mod export;
pub mod latency;
pub mod lock;
pub mod nmpc_dump;
pub mod plant_report;
pub mod qp_dump;
pub mod reserve;
pub mod run_log;
pub mod summary;
pub mod timing;
pub mod trajectory;
pub mod whole;

pub use nmpc_dump::{NmpcDumpWriter, NmpcProblemRecord, nmpc_record};
pub use qp_dump::{QpDumpWriter, parse_qp_record, qp_record};
pub use timing::{TIMING_HEADER, TimingRow, TimingWriter, read_timing};
pub use trajectory::{
    TRAJECTORY_COLUMNS, TRAJECTORY_HEADER, TrajectoryRow, TrajectoryWriter, controller_inputs, controller_inputs_along,
    read_trajectory, read_trajectory_file,
};

/// A file that could not be read, written or created, and why; a full disk says so first
/// (`disk full writing DIR/trajectory.csv: No space left on device (os error 28)`).
#[derive(Debug, thiserror::Error)]
#[error("{}{}: {source}", if source.raw_os_error() == Some(28) { "disk full writing " } else { "" }, path.display())]
pub struct FileError {
    /// The file (or directory).
    pub path: std::path::PathBuf,
    /// Why.
    #[source]
    pub source: std::io::Error,
}

/// `value` as TOML, for the files auvmpc writes of its own types: they always serialize (no
/// map with keys TOML cannot hold, no value out of its range), so a failure is a bug.
#[expect(clippy::expect_used, reason = "auvmpc's own file types always serialize; a failure is a bug")]
pub fn to_toml<T: serde::Serialize + ?Sized>(value: &T) -> String {
    toml::to_string(value).expect("auvmpc's types serialize to TOML")
}

/// `value` as one line of JSON (see [`to_toml`]).
#[expect(clippy::expect_used, reason = "auvmpc's own file types always serialize; a failure is a bug")]
pub fn to_json<T: serde::Serialize + ?Sized>(value: &T) -> String {
    serde_json::to_string(value).expect("auvmpc's types serialize to JSON")
}

/// `value` as indented JSON (see [`to_toml`]).
#[expect(clippy::expect_used, reason = "auvmpc's own file types always serialize; a failure is a bug")]
pub fn to_json_pretty<T: serde::Serialize + ?Sized>(value: &T) -> String {
    serde_json::to_string_pretty(value).expect("auvmpc's types serialize to JSON")
}

/// Wraps an I/O error with the file it happened to, for `map_err`: `.map_err(file_error(&path))?`.
pub fn file_error(path: impl Into<std::path::PathBuf>) -> impl FnOnce(std::io::Error) -> FileError {
    let path = path.into();
    move |source| FileError { path, source }
}

/// Text or bytes that are not in the format of the file they should be, and where: the file
/// and line when known (`trajectory.csv:12: expected 29 fields, found 3`).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{}{message}", place(file.as_deref(), *line))]
pub struct FormatError {
    /// The file, once known.
    pub file: Option<std::path::PathBuf>,
    /// The line (1-based), if it is a text file.
    pub line: Option<usize>,
    /// What is wrong.
    pub message: String,
}

fn place(file: Option<&std::path::Path>, line: Option<usize>) -> String {
    match (file, line) {
        (Some(f), Some(l)) => format!("{}:{l}: ", f.display()),
        (Some(f), None) => format!("{}: ", f.display()),
        (None, Some(l)) => format!("line {l}: "),
        (None, None) => String::new(),
    }
}

impl FormatError {
    /// What is wrong, not yet placed.
    pub fn new(message: impl Into<String>) -> Self {
        Self { file: None, line: None, message: message.into() }
    }

    /// What is wrong at `line` (1-based).
    pub fn at_line(line: usize, message: impl Into<String>) -> Self {
        Self { file: None, line: Some(line), message: message.into() }
    }
}

/// Why a run's file could not be read: it could not be opened or read, or it is not in its
/// format.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The file could not be opened or read.
    #[error(transparent)]
    File(#[from] FileError),
    /// A reader failed before the file was known.
    #[error("{0}")]
    Read(#[source] std::io::Error),
    /// It is not in its format.
    #[error(transparent)]
    Format(#[from] FormatError),
}

impl RecordError {
    /// The same error, placed in `path` (for readers that were given a reader, not a file).
    pub fn in_file(self, path: &std::path::Path) -> Self {
        match self {
            RecordError::Read(source) => RecordError::File(FileError { path: path.to_path_buf(), source }),
            RecordError::Format(e) if e.file.is_none() => {
                RecordError::Format(FormatError { file: Some(path.to_path_buf()), ..e })
            }
            other => other,
        }
    }
}
