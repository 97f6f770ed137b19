//! The goal body orientation (section 4.3, eqs. 25-27): the weighted least-squares rigid fit of
//! the RCMKM foot positions in the body frame to the footholds in the ground frame, by the SVD
//! of their covariance with the determinant correction (Sorkine).

pub use hexapod_model::pose::fit_rigid;

#[cfg(test)]
mod tests {
    use super::*;
    use hexapod_model::YawPitchRoll;
    use nalgebra::{Matrix3, Vector3};
    use proptest::prelude::*;

    fn footprint() -> Vec<Vector3<f64>> {
        [
            (0.64, 0.24),
            (0.0, 0.34),
            (-0.64, 0.24),
            (-0.64, -0.24),
            (0.0, -0.34),
            (0.64, -0.24),
        ]
        .iter()
        .map(|&(x, y)| Vector3::new(x, y, -0.69))
        .collect()
    }

    proptest! {
        #[test]
        fn the_fit_recovers_a_known_rotation_and_translation(
            yaw in -3.1f64..3.1, pitch in -0.4f64..0.4, roll in -0.4f64..0.4,
            tx in -2.0f64..2.0, ty in -2.0f64..2.0, tz in 0.0f64..1.0,
            w in proptest::collection::vec(0.1f64..5.0, 6),
        ) {
            let r = YawPitchRoll::new(yaw, pitch, roll).rotation();
            let t = Vector3::new(tx, ty, tz);
            let body = footprint();
            let ground: Vec<_> = body.iter().map(|b| r * b + t).collect();
            let (rf, tf) = fit_rigid(&body, &ground, &w).unwrap();
            prop_assert!((rf - r).norm() < 1e-9, "{rf} vs {r}");
            prop_assert!((tf - t).norm() < 1e-9);
            prop_assert!((rf.determinant() - 1.0).abs() < 1e-9);
        }
    }

    #[test]
    fn noisy_footholds_give_the_least_squares_rotation_never_a_reflection() {
        let body = footprint();
        // The footprint mirrored left to right: a reflection would fit it; the fit must still be
        // a rotation.
        let ground: Vec<_> = body.iter().map(|b| Vector3::new(b.x, -b.y, b.z)).collect();
        let (r, _) = fit_rigid(&body, &ground, &[1.0; 6]).unwrap();
        assert!((r.determinant() - 1.0).abs() < 1e-9);
        // Weights: the heavier points pull the fit; with two legs given almost no weight and
        // lifted 0.1 m, the body barely tilts.
        let mut ground: Vec<_> = body.clone();
        ground[0].z += 0.1;
        ground[5].z += 0.1;
        let (light, _) = fit_rigid(&body, &ground, &[1e-6, 1.0, 1.0, 1.0, 1.0, 1e-6]).unwrap();
        let (even, _) = fit_rigid(&body, &ground, &[1.0; 6]).unwrap();
        let pitch = |r: &Matrix3<f64>| YawPitchRoll::from_rotation(r).pitch_rad.abs();
        assert!(
            pitch(&light) < 1e-6 && pitch(&even) > 0.05,
            "{} {}",
            pitch(&light),
            pitch(&even)
        );
        assert!(fit_rigid(&body[..2], &ground[..2], &[1.0; 2]).is_none());
    }
}
