//! `timing.csv`: per tick and controller, the measured compute and solver times (ns). Kept
//! apart from `trajectory.csv` because clock readings differ between runs.

use super::{FormatError, RecordError};
use std::io::{self, Write};

/// The CSV header.
pub const TIMING_HEADER: &str = "tick,controller,compute_ns,solve_ns";

/// One controller's timing at one tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TimingRow {
    /// k.
    pub tick: u64,
    /// Controller id.
    pub controller: u32,
    /// Estimate received → command ready (linearize + predict + solve), ns.
    pub compute_ns: u64,
    /// The solver alone, ns.
    pub solve_ns: u64,
}

/// Streams timing rows, flushing each.
#[derive(Debug)]
pub struct TimingWriter<W: Write> {
    out: W,
}

impl<W: Write> TimingWriter<W> {
    /// Writes the header.
    pub fn new(mut out: W) -> io::Result<Self> {
        writeln!(out, "{TIMING_HEADER}")?;
        Ok(Self { out })
    }

    /// Appends one row and flushes.
    pub fn write(&mut self, row: &TimingRow) -> io::Result<()> {
        writeln!(self.out, "{},{},{},{}", row.tick, row.controller, row.compute_ns, row.solve_ns)?;
        self.out.flush()
    }
}

/// Reads a `timing.csv`. A last line without its newline is a row a kill cut short: it is
/// skipped if it does not parse; any other bad line is an error naming it.
pub fn read_timing(mut input: impl io::Read) -> Result<Vec<TimingRow>, RecordError> {
    let mut text = String::new();
    input.read_to_string(&mut text).map_err(RecordError::Read)?;
    let mut rows = Vec::new();
    for (n, line) in text.split_inclusive('\n').enumerate() {
        let complete = line.ends_with('\n');
        let line = line.trim_end();
        if n == 0 {
            if line != TIMING_HEADER {
                return Err(FormatError::at_line(1, format!("expected the header `{TIMING_HEADER}`")).into());
            }
            continue;
        }
        let fields: Vec<u64> = line.split(',').filter_map(|f| f.trim().parse().ok()).collect();
        let [tick, controller, compute_ns, solve_ns] = fields[..] else {
            if !complete {
                break;
            }
            return Err(FormatError::at_line(n + 1, format!("expected 4 integers, got `{line}`")).into());
        };
        let controller =
            u32::try_from(controller).map_err(|_| FormatError::at_line(n + 1, "controller id too large"))?;
        rows.push(TimingRow { tick, controller, compute_ns, solve_ns });
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_round_trip_and_bad_lines_are_named() {
        let mut out = TimingWriter::new(Vec::new()).unwrap();
        let row = TimingRow { tick: 7, controller: 2, compute_ns: 1234, solve_ns: 567 };
        out.write(&row).unwrap();
        assert_eq!(read_timing(out.out.as_slice()).unwrap(), vec![row]);
        let bad = format!("{TIMING_HEADER}\n1,2,3\n");
        assert!(read_timing(bad.as_bytes()).unwrap_err().to_string().starts_with("line 2:"));
        let cut = format!("{TIMING_HEADER}\n1,2,3,4\n2,2,3");
        assert_eq!(read_timing(cut.as_bytes()).unwrap().len(), 1);
    }
}
