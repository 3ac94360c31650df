//! The one place the library reads a clock (`clippy.toml` forbids `Instant::now` and
//! `SystemTime::now` everywhere else). Clock readings go into timing records, latency
//! histograms, wall-clock stamps of events, and the schedules, deadlines and timeouts of the
//! process loops — never into a number the controllers, the filter or the plant compute from,
//! so that a seed reproduces a lockstep run bit for bit.

use std::time::{Instant, SystemTime, UNIX_EPOCH};

/// Now, on the monotonic clock: for schedules, deadlines, timeouts and intervals.
#[inline]
#[allow(clippy::disallowed_methods)]
pub fn now() -> Instant {
    Instant::now()
}

/// Now, on the wall clock (for stamps other tools line up with their own clocks).
#[inline]
#[allow(clippy::disallowed_methods)]
pub fn wall() -> SystemTime {
    SystemTime::now()
}

/// Now, on the wall clock, in nanoseconds since the Unix epoch (0 before it).
#[inline]
pub fn wall_ns() -> u64 {
    wall().duration_since(UNIX_EPOCH).map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// Measures one interval in nanoseconds.
#[derive(Debug, Clone, Copy)]
pub struct Stopwatch(Instant);

impl Stopwatch {
    /// Starts measuring now.
    #[inline]
    pub fn start() -> Self {
        Self(now())
    }

    /// Nanoseconds since [`Self::start`], saturating at u64::MAX.
    #[inline]
    pub fn elapsed_ns(&self) -> u64 {
        u64::try_from(self.0.elapsed().as_nanos()).unwrap_or(u64::MAX)
    }

    /// The instant it started.
    #[inline]
    pub fn started(&self) -> Instant {
        self.0
    }
}
