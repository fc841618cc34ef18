//! Validators every configuration table uses, so messages read the same everywhere. Each
//! returns a [`KeyError`] naming the key (relative to the table) and what to give instead.

use crate::KeyError;

/// `value` must be finite.
pub fn finite(key: &str, value: f64) -> Result<f64, KeyError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(KeyError::new(
            key,
            format!("must be a finite number, got {value}"),
        ))
    }
}

/// `value` must be finite and `> 0`.
pub fn positive(key: &str, value: f64, unit: &str) -> Result<f64, KeyError> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(KeyError::new(
            key,
            format!("must be > 0 {unit}, got {value}"),
        ))
    }
}

/// `value` must be finite and `>= 0`.
pub fn non_negative(key: &str, value: f64, unit: &str) -> Result<f64, KeyError> {
    if value.is_finite() && value >= 0.0 {
        Ok(value)
    } else {
        Err(KeyError::new(
            key,
            format!("must be >= 0 {unit}, got {value}"),
        ))
    }
}

/// `value` must lie in `[lo, hi]` (finite).
pub fn within(key: &str, value: f64, lo: f64, hi: f64, unit: &str) -> Result<f64, KeyError> {
    if value.is_finite() && (lo..=hi).contains(&value) {
        Ok(value)
    } else {
        Err(KeyError::new(
            key,
            format!("must be between {lo} and {hi} {unit}, got {value}"),
        ))
    }
}

/// An integer count in `[lo, hi]`.
pub fn count(key: &str, value: u64, lo: u64, hi: u64) -> Result<u64, KeyError> {
    if (lo..=hi).contains(&value) {
        Ok(value)
    } else {
        Err(KeyError::new(
            key,
            format!("must be between {lo} and {hi}, got {value}"),
        ))
    }
}

/// Exactly `n` values, one per `what` (joint, axis), each passing `each`; copied into the
/// front of a fixed-capacity array (the rest stays 0).
pub fn per<const CAP: usize>(
    key: &str,
    values: &[f64],
    n: usize,
    what: &str,
    unit: &str,
    each: impl Fn(&str, f64, &str) -> Result<f64, KeyError>,
) -> Result<[f64; CAP], KeyError> {
    if values.len() != n {
        return Err(KeyError::new(
            key,
            format!(
                "expected {n} values [{unit}], one per {what}, got {}",
                values.len()
            ),
        ));
    }
    let mut out = [0.0; CAP];
    for (i, v) in values.iter().enumerate() {
        out[i] = each(&format!("{key}[{i}]"), *v, unit)?;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arrays_need_one_value_per_joint_and_name_the_index() {
        let e = per::<8>("tau_max_nm", &[1.0, 2.0, 3.0], 2, "joint", "N m", positive).unwrap_err();
        assert_eq!(e.key, "tau_max_nm");
        assert!(
            e.problem
                .contains("expected 2 values [N m], one per joint, got 3"),
            "{e}"
        );
        let e = per::<8>("tau_max_nm", &[1.0, -2.0], 2, "joint", "N m", positive).unwrap_err();
        assert_eq!(e.key, "tau_max_nm[1]");
        let ok = per::<8>("d", &[1.0, 2.0], 2, "joint", "x", non_negative).unwrap();
        assert_eq!(&ok[..3], &[1.0, 2.0, 0.0]);
        assert!(within("k", f64::NAN, 0.0, 1.0, "s").is_err());
        assert!(
            count("n", 0, 1, 10)
                .unwrap_err()
                .problem
                .contains("between 1 and 10")
        );
    }
}
