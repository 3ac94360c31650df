//! How much a run writes, estimated before it writes anything: a run that would write more
//! than [`MAX_RUN_BYTES`], or more than its file system has free, is refused at once instead
//! of filling the disk hours later.
//!
//! The bytes per tick are measured on real runs and rounded up (`auvctl run --scheme nmpc
//! --set scenario.ticks=1000` and `=3000`, each with and without `--standby rnn:2`, and a
//! realtime run of 500 ticks at `--period-ms 20`): `trajectory.csv` 486 B per tick,
//! `timing.csv` 18 B per tick and controller, `run.log` 256 B per tick with one controller
//! and 31 B more per standby, an `.hlog` interval ~230 B, each `.hgrm` ~3.5 KB.

use std::path::Path;

/// The most one run directory (or one experiment directory, all its runs together) may
/// hold: 16 GiB, enough for [`crate::config::validate::MAX_TICKS`] ticks of a loop with one
/// controller, in lockstep or at a 0.2 s realtime tick.
pub const MAX_RUN_BYTES: u64 = 16 << 30;

/// A `trajectory.csv` row: 29 columns, 26 of them floats in shortest round-trip form.
const TRAJECTORY_ROW: u64 = 600;
/// A `timing.csv` row (per controller and tick), with 8-digit ticks and 9-digit ns.
const TIMING_ROW: u64 = 40;
/// A `run.log` record without its commands.
const RUN_LOG_TICK: u64 = 240;
/// One command in a `run.log` record.
const RUN_LOG_COMMAND: u64 = 40;
/// Process logs: at worst one warning line per tick (a missed or covered tick).
const LOG_LINE: u64 = 192;
/// One `.hlog` interval (one per second of wall time and latency file).
const HLOG_INTERVAL: u64 = 256;
/// Lockstep runs tick as fast as the compute: 0.1–1 ms per tick at the default horizons.
const LOCKSTEP_TICK_SECONDS: f64 = 1e-3;
/// config.toml, summary.json, plant.json, events.jsonl, the `.hgrm` files and `.hlog`
/// headers, per run and per controller.
const FIXED: u64 = 64 << 10;
const FIXED_PER_CONTROLLER: u64 = 16 << 10;
/// A number in a `--dump-qp` or `--dump-nmpc` JSON line (shortest round-trip f64 and a comma).
const QP_NUMBER: u64 = 25;

/// How a run keeps time, as far as its size is concerned.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pace {
    /// `auvctl sim`: no pipeline files (run.log, latency/, logs/).
    InProcess,
    /// A lockstep pipeline run.
    Lockstep,
    /// A realtime pipeline run with this wall time per tick (s).
    Realtime(f64),
}

/// What a run writes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunFiles {
    /// K.
    pub ticks: u64,
    /// Controllers (the active one and its standbys).
    pub controllers: u64,
    /// How it keeps time.
    pub pace: Pace,
    /// Numbers per tick in a `--dump-qp` or `--dump-nmpc` file (0: none).
    pub qp_numbers: u64,
}

impl RunFiles {
    /// Bytes per tick (all files that grow with the ticks).
    pub fn bytes_per_tick(&self) -> u64 {
        let c = self.controllers.max(1);
        let mut per_tick = TRAJECTORY_ROW + TIMING_ROW * c + QP_NUMBER * self.qp_numbers;
        if self.pace != Pace::InProcess {
            per_tick += RUN_LOG_TICK + RUN_LOG_COMMAND * c + LOG_LINE;
        }
        per_tick
    }

    /// The estimate, in bytes (saturating: an absurd run is simply "too large").
    pub fn bytes(&self) -> u64 {
        let c = self.controllers.max(1);
        let latency_files = 2 + 2 * c;
        let seconds = match self.pace {
            Pace::InProcess => 0.0,
            Pace::Lockstep => self.ticks as f64 * LOCKSTEP_TICK_SECONDS,
            Pace::Realtime(period) => self.ticks as f64 * period,
        };
        let intervals = seconds.ceil().min(u64::MAX as f64) as u64;
        // A pipeline run's processes (plant, estimator, controllers, auvctl) each hold a
        // reserve in logs/ while they run ([`super::reserve`]).
        let reserves = if self.pace == Pace::InProcess { 0 } else { (3 + c) * super::reserve::RESERVE_BYTES as u64 };
        self.ticks
            .saturating_mul(self.bytes_per_tick())
            .saturating_add(intervals.saturating_mul(latency_files * HLOG_INTERVAL))
            .saturating_add(FIXED + FIXED_PER_CONTROLLER * c + reserves)
    }
}

/// Numbers in one `--dump-qp` record of a QP with `variables` unknowns and `rows`
/// constraint rows: W, E, c, l, h and the solution.
pub fn qp_numbers(variables: usize, rows: usize) -> u64 {
    let (n, m) = (variables as u64, rows as u64);
    n * n + m * n + 2 * n + 2 * m
}

/// Numbers in one `--dump-nmpc` record at horizons N and Nu, keys counted as numbers: the
/// N references, U⁰ and U, K, M, D, a terminal P, and the scalars.
pub fn nmpc_numbers(horizon: usize, control_horizon: usize) -> u64 {
    let (n, nu) = (horizon as u64, control_horizon as u64);
    6 * n + 2 * 3 * nu + 18 + 18 + 81 + 9 + 64
}

/// A run that would write too much.
#[derive(Debug, thiserror::Error)]
pub enum BudgetError {
    /// More than [`MAX_RUN_BYTES`].
    #[error(
        "{what} would write about {} ({detail}), beyond the {} a run or an experiment may write; lower scenario.ticks",
        human(*bytes),
        human(*limit)
    )]
    TooLarge {
        /// What would write it.
        what: String,
        /// The estimate.
        bytes: u64,
        /// How it was estimated.
        detail: String,
        /// The limit.
        limit: u64,
    },
    /// More than the file system has free.
    #[error(
        "{what} would write about {} into {}, whose file system has {} free; free some space or lower scenario.ticks",
        human(*bytes),
        dir.display(),
        human(*free)
    )]
    NoSpace {
        /// What would write it.
        what: String,
        /// The estimate.
        bytes: u64,
        /// Where.
        dir: std::path::PathBuf,
        /// Bytes available to this user there.
        free: u64,
    },
}

/// `bytes` as KiB/MiB/GiB with three digits.
pub fn human(bytes: u64) -> String {
    let units = [("GiB", 30), ("MiB", 20), ("KiB", 10)];
    for (unit, shift) in units {
        if bytes >= 1 << shift {
            return format!("{:.1} {unit}", bytes as f64 / (1u64 << shift) as f64);
        }
    }
    format!("{bytes} B")
}

/// Refuses `bytes` (written by `what` into `dir`, which need not exist yet) beyond
/// [`MAX_RUN_BYTES`] or beyond the free space of the file system `dir` would be on. The
/// free space is checked too because a run that fills the disk fails hours in (keeping its
/// completed ticks, but not what was asked), and the estimate is conservative.
pub fn check(what: &str, bytes: u64, detail: impl FnOnce() -> String, dir: &Path) -> Result<(), BudgetError> {
    if bytes > MAX_RUN_BYTES {
        return Err(BudgetError::TooLarge { what: what.to_owned(), bytes, detail: detail(), limit: MAX_RUN_BYTES });
    }
    if let Some(free) = free_space(dir)
        && bytes > free
    {
        return Err(BudgetError::NoSpace { what: what.to_owned(), bytes, dir: dir.to_path_buf(), free });
    }
    Ok(())
}

/// Bytes available to this user on the file system of `dir` (or of its nearest existing
/// ancestor), if it can be asked.
fn free_space(dir: &Path) -> Option<u64> {
    let absolute = std::path::absolute(dir).ok()?;
    let existing = absolute.ancestors().find(|p| p.exists())?;
    let stats = nix::sys::statvfs::statvfs(existing).ok()?;
    Some(stats.blocks_available().saturating_mul(stats.fragment_size()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_estimate_covers_measured_runs() {
        // The run directories measured for the constants above (bytes of every file).
        let run = |ticks, controllers| RunFiles { ticks, controllers, pace: Pace::Lockstep, qp_numbers: 0 };
        for (files, measured) in [(run(1000, 1), 798_391), (run(1000, 2), 852_987), (run(3000, 1), 2_320_974)] {
            let estimate = files.bytes();
            assert!(estimate >= measured, "{files:?}: {estimate} < {measured}");
            assert!(estimate < 3 * measured, "{files:?}: {estimate} is not an estimate of {measured}");
        }
    }

    #[test]
    fn the_limit_is_exact_and_absurd_runs_saturate() {
        let here = std::env::temp_dir();
        assert!(check("x", 1 << 20, String::new, &here).is_ok());
        // At the limit only the free space can refuse (this disk may have less than 16 GiB).
        assert!(!matches!(check("x", MAX_RUN_BYTES, String::new, &here), Err(BudgetError::TooLarge { .. })));
        assert!(matches!(check("x", MAX_RUN_BYTES + 1, String::new, &here), Err(BudgetError::TooLarge { .. })));
        let free = free_space(&here).expect("statvfs answers for the temp dir");
        assert!(matches!(
            check("x", free + 1, String::new, &here),
            Err(BudgetError::NoSpace { .. }) | Err(BudgetError::TooLarge { .. })
        ));
        let absurd = RunFiles { ticks: u64::MAX, controllers: 12, pace: Pace::Realtime(1e300), qp_numbers: 1 << 40 };
        assert_eq!(absurd.bytes(), u64::MAX);
        assert_eq!(human(16 << 30), "16.0 GiB");
        assert_eq!(human(1536), "1.5 KiB");
    }
}
