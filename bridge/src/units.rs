//! Screw metres to drive position counts and back, by `metres_per_count` of `robot.toml`.

use thiserror::Error;

#[derive(Debug, Clone, PartialEq, Error)]
pub enum UnitError {
    #[error("screw length {0} m is not finite")]
    NotFinite(f64),
    #[error("screw length {length_m} m is {counts} counts, outside the drive's 32-bit range")]
    OutOfRange { length_m: f64, counts: f64 },
}

/// The drive's position scaling.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scaling {
    pub metres_per_count: f64,
}

impl Scaling {
    /// The nearest count to a length.
    pub fn counts(&self, length_m: f64) -> Result<i32, UnitError> {
        if !length_m.is_finite() {
            return Err(UnitError::NotFinite(length_m));
        }
        let counts = (length_m / self.metres_per_count).round();
        if counts < f64::from(i32::MIN) || counts > f64::from(i32::MAX) {
            return Err(UnitError::OutOfRange { length_m, counts });
        }
        Ok(counts as i32)
    }

    pub fn metres(&self, counts: i32) -> f64 {
        f64::from(counts) * self.metres_per_count
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lengths_scale_to_counts_and_back_within_half_a_count() {
        // robot.toml: 0.005 m per revolution over 2^17 counts.
        let s = Scaling {
            metres_per_count: 0.005 / 131_072.0,
        };
        assert_eq!(s.counts(0.005).unwrap(), 131_072);
        // 0.691 m x 26 214 400 counts/m = 18 114 150.4.
        assert_eq!(s.counts(0.691).unwrap(), 18_114_150);
        for l in [0.691, 0.9, 1.112] {
            let back = s.metres(s.counts(l).unwrap());
            assert!((back - l).abs() <= s.metres_per_count / 2.0);
        }
        assert!(matches!(s.counts(f64::NAN), Err(UnitError::NotFinite(_))));
        assert!(matches!(s.counts(100.0), Err(UnitError::OutOfRange { .. })));
    }
}
