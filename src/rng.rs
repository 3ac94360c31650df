//! Seeded random streams.
//!
//! Every random draw in a run comes from a named stream derived from the run seed, so a
//! seed reproduces a run bit for bit whether the plant and sensor live in one process
//! (`auvctl sim`) or in separate ones (the pipeline). The generator is named
//! (Xoshiro256++), never `StdRng`, whose algorithm may change between rand releases.

use rand::SeedableRng;

/// The generator behind every stream.
pub type SimRng = rand::rngs::Xoshiro256PlusPlus;

/// The independent random streams of one run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u64)]
pub enum Stream {
    /// Drift force and random force acting on the plant.
    PlantDisturbance = 1,
    /// Measurement noise of the position/heading sensor.
    SensorNoise = 2,
}

/// The generator for `stream` of the run with `seed`.
pub fn stream(seed: u64, stream: Stream) -> SimRng {
    SimRng::seed_from_u64(splitmix64(seed ^ splitmix64(stream as u64)))
}

/// SplitMix64's output function (Steele, Lea & Flood 2014): decorrelates nearby seeds
/// before they reach the generator's own seeding.
fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::RngExt;

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let a: Vec<u64> = (0..4).map(|_| 0).scan(stream(7, Stream::SensorNoise), |r, _| Some(r.random())).collect();
        let b: Vec<u64> = (0..4).map(|_| 0).scan(stream(7, Stream::SensorNoise), |r, _| Some(r.random())).collect();
        let c: Vec<u64> =
            (0..4).map(|_| 0).scan(stream(7, Stream::PlantDisturbance), |r, _| Some(r.random())).collect();
        let d: Vec<u64> = (0..4).map(|_| 0).scan(stream(8, Stream::SensorNoise), |r, _| Some(r.random())).collect();
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert_ne!(a, d);
    }
}
