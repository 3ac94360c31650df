//! `run.log`: the pipeline's binary per-tick log, in postcard.
//!
//! The file is a header record followed by one record per tick, each appended and flushed as
//! the tick completes, so a killed run keeps every completed tick; a record cut short by the
//! kill fails to decode and is reported as a truncated tail. postcard is not self-describing,
//! so the record types use no `flatten`, untagged enums or skipped fields.

use crate::record::{FormatError, RecordError, TrajectoryRow};
use serde::{Deserialize, Serialize};
use std::io::{self, Write};
use std::path::Path;

/// First bytes of every run log.
pub const MAGIC: [u8; 8] = *b"AUVMPCLG";
/// Version of the record types below.
pub const FORMAT_VERSION: u32 = 4;

/// One record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[expect(clippy::large_enum_variant, reason = "a tick is written every interval: boxing it would allocate in the loop")]
pub enum LogRecord {
    /// The first record.
    Header(LogHeader),
    /// One tick.
    Tick(TickLog),
}

/// What the run was.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LogHeader {
    /// [`MAGIC`].
    pub magic: [u8; 8],
    /// [`FORMAT_VERSION`].
    pub format_version: u32,
    /// The run seed.
    pub seed: u64,
    /// `lockstep` or `realtime`.
    pub clock: String,
    /// The resolved configuration, as TOML.
    pub config_toml: String,
}

/// A command received for a tick (from the active controller or a standby).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CommandLog {
    /// Controller id.
    pub controller: u32,
    /// τ(k) it proposed (N, N, N·m).
    pub tau: [f64; 3],
    /// Its compute time (ns).
    pub compute_ns: u64,
    /// Its solver time (ns).
    pub solve_ns: u64,
    /// Its solver iterations.
    pub iterations: u32,
    /// Its status code ([`crate::control::fallback::status_code`]: status + 10·fallback).
    pub status: u32,
}

/// One tick: the trajectory row, plus what only the pipeline knows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TickLog {
    /// k.
    pub tick: u64,
    /// t = k·Ts (s).
    pub t: f64,
    /// x(k).
    pub state: [f64; 6],
    /// x̂(k).
    pub estimate: [f64; 6],
    /// τ(k) applied (N, N, N·m).
    pub command: [f64; 3],
    /// Δu(k).
    pub delta: [f64; 3],
    /// b(k) (N, earth frame).
    pub drift: [f64; 2],
    /// w(k) (N, N, N·m, body frame).
    pub random_force: [f64; 3],
    /// Id of the applied controller (0: none, τ held).
    pub controller: u32,
    /// Its iterations.
    pub iterations: u32,
    /// Its status code ([`crate::control::fallback::status_code`]: status + 10·fallback).
    pub status: u32,
    /// The plant's yaw-rate excess max(0, |r(k)| − r_max) (rad/s; `trajectory.csv`'s
    /// `yaw_excess`).
    pub yaw_excess: f64,
    /// True if no valid active command arrived in time and τ(k−1) was held.
    pub missed: bool,
    /// True if the tick was lost: a realtime plant, itself paused or starved, reached the
    /// tick after its deadline and held τ(k−1) without publishing x(k) (`missed` too).
    pub lost: bool,
    /// State published → active command received (ns); `None` on a miss.
    pub loop_latency_ns: Option<u64>,
    /// Every command received for this tick.
    pub commands: Vec<CommandLog>,
    /// Wall clock when x(k) was published (ns since the Unix epoch).
    pub published_ns: u64,
    /// Wall clock when τ(k) was chosen and applied (ns since the Unix epoch): the instant a
    /// switch or failover took effect.
    pub applied_ns: u64,
}

impl TickLog {
    /// The log of `row` with the pipeline's extras.
    pub fn from_row(
        row: &TrajectoryRow,
        missed: bool,
        lost: bool,
        loop_latency_ns: Option<u64>,
        commands: Vec<CommandLog>,
        (published_ns, applied_ns): (u64, u64),
    ) -> Self {
        let arr3 = |v: &nalgebra::Vector3<f64>| [v[0], v[1], v[2]];
        Self {
            tick: row.tick,
            t: row.t,
            state: row.state.into(),
            estimate: row.estimate.into(),
            command: arr3(&row.command),
            delta: arr3(&row.delta),
            drift: [row.drift[0], row.drift[1]],
            random_force: arr3(&row.random_force),
            controller: row.controller,
            iterations: row.iterations,
            status: crate::control::fallback::status_code(row.status, row.fallback),
            yaw_excess: row.yaw_excess,
            missed,
            lost,
            loop_latency_ns,
            commands,
            published_ns,
            applied_ns,
        }
    }
}

impl TickLog {
    /// The `trajectory.csv` row this record holds (the inverse of [`TickLog::from_row`]).
    pub fn row(&self) -> Result<TrajectoryRow, FormatError> {
        use crate::model::{InputVector, StateVector};
        let (status, fallback) = crate::control::fallback::decode_status(self.status)
            .ok_or_else(|| FormatError::new(format!("tick {}: unknown status code {}", self.tick, self.status)))?;
        Ok(TrajectoryRow {
            tick: self.tick,
            t: self.t,
            state: StateVector::from(self.state),
            estimate: StateVector::from(self.estimate),
            command: InputVector::from(self.command),
            delta: InputVector::from(self.delta),
            drift: nalgebra::Vector2::from(self.drift),
            random_force: nalgebra::Vector3::from(self.random_force),
            controller: self.controller,
            iterations: self.iterations,
            status,
            fallback,
            yaw_excess: self.yaw_excess,
        })
    }
}

/// Appends records, flushing each.
#[derive(Debug)]
pub struct RunLogWriter<W: Write> {
    out: W,
}

impl<W: Write> RunLogWriter<W> {
    /// Writes the header.
    pub fn new(mut out: W, header: &LogHeader) -> io::Result<Self> {
        write_record(&mut out, &LogRecord::Header(header.clone()))?;
        Ok(Self { out })
    }

    /// Appends one tick and flushes.
    pub fn append(&mut self, tick: &TickLog) -> io::Result<()> {
        write_record(&mut self.out, &LogRecord::Tick(tick.clone()))
    }
}

/// Encodes first, then writes: an I/O error (a full disk) stays the I/O error it is — written
/// through postcard's writer it became "the serialize buffer is full".
fn write_record(out: &mut impl Write, record: &LogRecord) -> io::Result<()> {
    let bytes = postcard::to_stdvec(record).map_err(|e| io::Error::other(format!("postcard: {e}")))?;
    out.write_all(&bytes)?;
    out.flush()
}

/// A decoded run log.
#[derive(Debug, Clone, PartialEq)]
pub struct RunLog {
    /// The header.
    pub header: LogHeader,
    /// The ticks, in order.
    pub ticks: Vec<TickLog>,
    /// Bytes at the end that do not decode (a record cut short by a kill).
    pub truncated_bytes: usize,
}

/// Reads and decodes the run log at `path`; errors name the file.
pub fn read_run_log_file(path: &Path) -> Result<RunLog, RecordError> {
    let bytes = std::fs::read(path).map_err(super::file_error(path))?;
    read_run_log(&bytes).map_err(|e| RecordError::Format(FormatError { file: Some(path.to_path_buf()), ..e }))
}

/// Decodes a run log.
pub fn read_run_log(bytes: &[u8]) -> Result<RunLog, FormatError> {
    let (first, mut rest) = postcard::take_from_bytes::<LogRecord>(bytes)
        .map_err(|e| FormatError::new(format!("not a run log (header: {e})")))?;
    let LogRecord::Header(header) = first else { return Err(FormatError::new("not a run log: no header record")) };
    if header.magic != MAGIC {
        return Err(FormatError::new("not a run log: bad magic"));
    }
    if header.format_version != FORMAT_VERSION {
        return Err(FormatError::new(format!(
            "run log format {}, this build reads {FORMAT_VERSION}",
            header.format_version
        )));
    }
    let mut ticks = Vec::new();
    while !rest.is_empty() {
        match postcard::take_from_bytes::<LogRecord>(rest) {
            Ok((LogRecord::Tick(t), tail)) => {
                ticks.push(t);
                rest = tail;
            }
            Ok((LogRecord::Header(_), _)) => return Err(FormatError::new("a second header inside the log")),
            Err(_) => break,
        }
    }
    Ok(RunLog { header, ticks, truncated_bytes: rest.len() })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A full device (`/dev/full`): the writer's error is the device's ENOSPC, not postcard's.
    #[test]
    fn a_full_disk_is_an_io_error_of_its_own() {
        let Ok(full) = std::fs::OpenOptions::new().write(true).open("/dev/full") else { return };
        let header = LogHeader {
            magic: MAGIC,
            format_version: FORMAT_VERSION,
            seed: 1,
            clock: "lockstep".into(),
            config_toml: String::new(),
        };
        let error = RunLogWriter::new(full, &header).unwrap_err();
        assert_eq!(error.raw_os_error(), Some(28), "{error}");
    }
}
