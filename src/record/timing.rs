//! `timing.csv`: per tick and controller, the measured compute and solver times (ns). Kept
//! apart from `trajectory.csv` because clock readings differ between runs.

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
