//! serde for arrays of f64 that may hold non-finite numbers, in JSON: NaN and ±∞ are written as
//! `null` (JSON has no number for them) and read back as NaN, so a file that records a
//! diverged state stays readable. Use it as `#[serde(with = "crate::floats")]`.

use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// Writes finite values as numbers, the others as `null`.
pub fn serialize<S: Serializer, const N: usize>(values: &[f64; N], s: S) -> Result<S::Ok, S::Error> {
    let shown: [Option<f64>; N] = values.map(|v| v.is_finite().then_some(v));
    shown.serialize(s)
}

/// Reads numbers, and `null` as NaN.
pub fn deserialize<'de, D: Deserializer<'de>, const N: usize>(d: D) -> Result<[f64; N], D::Error> {
    let read: Vec<Option<f64>> = Vec::deserialize(d)?;
    let values: Vec<f64> = read.into_iter().map(|v| v.unwrap_or(f64::NAN)).collect();
    values.try_into().map_err(|v: Vec<f64>| serde::de::Error::invalid_length(v.len(), &"the array's length"))
}
