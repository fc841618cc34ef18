//! Fixed-size arrays that must have exactly their size in the file. serde's own `[f64; N]`
//! reads the first `N` values of a longer TOML array and ignores the rest, so a third value
//! for a two-joint arm would pass unnoticed; these refuse it, naming how many were expected.
//!
//! Use as `#[serde(deserialize_with = "tdyn_scenario::exact::array")]` (or `option_array`
//! for an `Option<[f64; N]>`, with `#[serde(default)]`).

use serde::de::{Deserialize, Deserializer, Error};

/// Exactly `N` numbers.
pub fn array<'de, D: Deserializer<'de>, const N: usize>(d: D) -> Result<[f64; N], D::Error> {
    let v = Vec::<f64>::deserialize(d)?;
    let n = v.len();
    v.try_into()
        .map_err(|_| D::Error::invalid_length(n, &format!("exactly {N} values").as_str()))
}

/// An optional array of exactly `N` numbers.
pub fn option_array<'de, D: Deserializer<'de>, const N: usize>(
    d: D,
) -> Result<Option<[f64; N]>, D::Error> {
    let v = Option::<Vec<f64>>::deserialize(d)?;
    match v {
        None => Ok(None),
        Some(v) => {
            let n = v.len();
            v.try_into()
                .map(Some)
                .map_err(|_| D::Error::invalid_length(n, &format!("exactly {N} values").as_str()))
        }
    }
}

#[cfg(test)]
mod tests {
    #[derive(Debug, serde::Deserialize)]
    #[allow(dead_code)]
    struct T {
        #[serde(deserialize_with = "super::array")]
        a: [f64; 2],
        #[serde(default, deserialize_with = "super::option_array")]
        b: Option<[f64; 3]>,
    }

    #[test]
    fn a_longer_or_shorter_array_is_refused_naming_the_size() {
        assert!(toml::from_str::<T>("a = [1.0, 2.0]").is_ok());
        let e = toml::from_str::<T>("a = [1.0, 2.0, 3.0]").unwrap_err();
        assert!(e.message().contains("exactly 2 values"), "{e}");
        assert!(toml::from_str::<T>("a = [1.0]").is_err());
        assert!(toml::from_str::<T>("a = [1.0, 2.0]\nb = [1.0, 2.0]").is_err());
        assert!(toml::from_str::<T>("a = [1.0, 2.0]").unwrap().b.is_none());
    }
}
