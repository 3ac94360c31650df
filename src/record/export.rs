//! `auvctl export`: the postcard `run.log` as CSV or JSON, for tools that cannot read
//! postcard. Nothing is dropped: every tick, every command received (active and standbys),
//! the wall-clock instants and the header.
//!
//! - CSV: `ticks.csv` (the `trajectory.csv` columns, byte for byte the same values, then
//!   `missed,loop_latency_ns,published_ns,applied_ns,lost`), `commands.csv` (one row per command
//!   received in time: `tick,controller,tau_x,tau_y,tau_n,compute_ns,solve_ns,iterations,status`)
//!   and `header.json`.
//! - JSON: `run.json`, one document `{"header": …, "ticks": [ … ], "truncated_bytes": n}` with
//!   the records' own field names (non-finite numbers, such as a missing estimate, are `null`).

use crate::control::fallback::{decode_status, status_name};
use crate::record::RecordError;
use crate::record::TRAJECTORY_HEADER;
use crate::record::run_log::{LogHeader, RunLog, read_run_log_file};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Output format of [`export`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExportFormat {
    /// `ticks.csv`, `commands.csv`, `header.json`.
    Csv,
    /// `run.json`.
    Json,
}

/// The columns `ticks.csv` adds to `trajectory.csv`'s.
pub const TICK_EXTRA_HEADER: &str = "missed,loop_latency_ns,published_ns,applied_ns,lost";
/// The header of `commands.csv`.
pub const COMMANDS_HEADER: &str = "tick,controller,tau_x,tau_y,tau_n,compute_ns,solve_ns,iterations,status";

fn header_json(header: &LogHeader, log: &RunLog) -> serde_json::Value {
    serde_json::json!({
        "format_version": header.format_version,
        "seed": header.seed,
        "clock": header.clock,
        "config_toml": header.config_toml,
        "ticks": log.ticks.len(),
        "truncated_bytes": log.truncated_bytes,
    })
}

fn write(path: &Path, text: &str) -> Result<(), String> {
    std::fs::write(path, text).map_err(|e| format!("{}: {e}", path.display()))
}

/// Why [`export_run`] failed.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// The run log is missing or is not one (the message names the file).
    #[error(transparent)]
    RunLog(RecordError),
    /// An output could not be written.
    #[error("{0}")]
    Write(String),
}

/// What [`export_run`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct Exported {
    /// Ticks in the run log.
    pub ticks: usize,
    /// Bytes at its end that were a partial record (a crash mid-write), skipped.
    pub truncated_bytes: usize,
    /// The files written.
    pub files: Vec<PathBuf>,
}

/// Exports `dir/run.log` into `out` (default `dir/export`) as `format`.
pub fn export_run(dir: &Path, format: ExportFormat, out: Option<&Path>) -> Result<Exported, ExportError> {
    let log = read_run_log_file(&dir.join("run.log")).map_err(ExportError::RunLog)?;
    let out = out.map_or_else(|| dir.join("export"), Path::to_path_buf);
    let files = export(&log, format, &out).map_err(ExportError::Write)?;
    Ok(Exported { ticks: log.ticks.len(), truncated_bytes: log.truncated_bytes, files })
}

/// Writes `log` into `out` (created) as `format`; returns the files written.
pub fn export(log: &RunLog, format: ExportFormat, out: &Path) -> Result<Vec<PathBuf>, String> {
    std::fs::create_dir_all(out).map_err(|e| format!("{}: {e}", out.display()))?;
    match format {
        ExportFormat::Json => {
            let doc = serde_json::json!({
                "header": header_json(&log.header, log),
                "ticks": log.ticks,
                "truncated_bytes": log.truncated_bytes,
            });
            let path = out.join("run.json");
            write(&path, &(serde_json::to_string(&doc).map_err(|e| e.to_string())? + "\n"))?;
            Ok(vec![path])
        }
        ExportFormat::Csv => {
            let mut ticks = format!("{TRAJECTORY_HEADER},{TICK_EXTRA_HEADER}\n");
            let mut commands = format!("{COMMANDS_HEADER}\n");
            for t in &log.ticks {
                let latency = t.loop_latency_ns.map(|ns| ns.to_string()).unwrap_or_default();
                let _ = writeln!(
                    ticks,
                    "{},{},{latency},{},{},{}",
                    t.row().map_err(|e| e.to_string())?.to_csv(),
                    u8::from(t.missed),
                    t.published_ns,
                    t.applied_ns,
                    u8::from(t.lost)
                );
                for c in &t.commands {
                    let status = decode_status(c.status).map_or("unknown".into(), |(s, f)| status_name(s, f));
                    let _ = writeln!(
                        commands,
                        "{},{},{:?},{:?},{:?},{},{},{},{status}",
                        t.tick, c.controller, c.tau[0], c.tau[1], c.tau[2], c.compute_ns, c.solve_ns, c.iterations
                    );
                }
            }
            let paths = [out.join("ticks.csv"), out.join("commands.csv"), out.join("header.json")];
            write(&paths[0], &ticks)?;
            write(&paths[1], &commands)?;
            let header = serde_json::to_string_pretty(&header_json(&log.header, log)).map_err(|e| e.to_string())?;
            write(&paths[2], &(header + "\n"))?;
            Ok(paths.to_vec())
        }
    }
}
