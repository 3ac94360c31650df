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

/// The same for an optional array: `#[serde(default, with = "crate::floats::option")]`.
pub mod option {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    /// Writes `None` as `null`, an array as [`super::serialize`] does.
    pub fn serialize<S: Serializer, const N: usize>(values: &Option<[f64; N]>, s: S) -> Result<S::Ok, S::Error> {
        values.map(|v| v.iter().map(|x| x.is_finite().then_some(*x)).collect::<Vec<_>>()).serialize(s)
    }

    /// Reads `null` as `None`, an array's `null`s as NaN.
    pub fn deserialize<'de, D: Deserializer<'de>, const N: usize>(d: D) -> Result<Option<[f64; N]>, D::Error> {
        let read: Option<Vec<Option<f64>>> = Option::deserialize(d)?;
        read.map(|values| {
            let values: Vec<f64> = values.into_iter().map(|v| v.unwrap_or(f64::NAN)).collect();
            values.try_into().map_err(|v: Vec<f64>| serde::de::Error::invalid_length(v.len(), &"the array's length"))
        })
        .transpose()
    }
}

#[cfg(test)]
mod option_tests {
    #[derive(serde::Serialize, serde::Deserialize, Debug)]
    struct Holder {
        #[serde(default, with = "super::option")]
        x: Option<[f64; 2]>,
    }

    #[test]
    fn an_optional_array_with_a_nan_round_trips_through_json() {
        let text = serde_json::to_string(&Holder { x: Some([1.5, f64::NAN]) }).unwrap();
        assert_eq!(text, r#"{"x":[1.5,null]}"#);
        let back: Holder = serde_json::from_str(&text).unwrap();
        let x = back.x.unwrap();
        assert!(x[0] == 1.5 && x[1].is_nan());
        assert!(serde_json::from_str::<Holder>(r#"{"x":null}"#).unwrap().x.is_none());
        assert!(serde_json::from_str::<Holder>("{}").unwrap().x.is_none());
        assert!(serde_json::from_str::<Holder>(r#"{"x":[1.0]}"#).is_err(), "a wrong length is refused");
    }
}
