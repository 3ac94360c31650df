//! The one place the library reads the wall clock. Clock readings go only into timing
//! records and latency histograms, never into anything that feeds back into the loop, so
//! that a seed reproduces a run bit for bit.

use std::time::Instant;

/// Measures one interval in nanoseconds.
#[derive(Debug, Clone, Copy)]
pub struct Stopwatch(Instant);

impl Stopwatch {
    /// Starts measuring now.
    #[inline]
    pub fn start() -> Self {
        Self(Instant::now())
    }

    /// Nanoseconds since [`Self::start`], saturating at u64::MAX.
    #[inline]
    pub fn elapsed_ns(&self) -> u64 {
        u64::try_from(self.0.elapsed().as_nanos()).unwrap_or(u64::MAX)
    }
}
