//! Ray casting against independent checks: the hit lies on the bilinear surface, and the ray is
//! above the surface everywhere before it.

use hexapod_terrain::{Generator, GeneratorParams, HeightField};
use nalgebra::Vector3;
use proptest::prelude::*;
use std::sync::OnceLock;

fn terrain() -> &'static HeightField {
    static T: OnceLock<HeightField> = OnceLock::new();
    T.get_or_init(|| {
        GeneratorParams {
            length_m: 4.0,
            width_m: 2.0,
            cell_m: 0.025,
            start_m: 0.0,
            amplitude_m: 0.2,
            ..GeneratorParams::default()
        }
        .generate(Generator::Rough)
        .unwrap()
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn hits_are_on_the_surface_and_first(
        ox in 0.2..3.8f64, oy in -0.8..0.8f64, oz in 0.3..1.5f64,
        yaw in 0.0..std::f64::consts::TAU, pitch in 0.2..1.5f64,
    ) {
        let t = terrain();
        let origin = Vector3::new(ox, oy, oz);
        let dir = Vector3::new(yaw.cos() * pitch.cos(), yaw.sin() * pitch.cos(), -pitch.sin());
        if let Some(hit) = t.raycast(&origin, &dir, 10.0) {
            let surface = t.height_at(hit.point.x, hit.point.y).unwrap();
            prop_assert!((hit.point.z - surface).abs() < 1e-9, "{hit:?} vs surface {surface}");
            // Every sample before the hit is above the terrain (or off the grid).
            for k in 0..400 {
                let s = hit.t * k as f64 / 400.0;
                let p = origin + dir * s;
                if let Some(h) = t.height_at(p.x, p.y) {
                    prop_assert!(p.z >= h - 1e-9, "ray below terrain at t = {s} before hit {}", hit.t);
                }
            }
        } else {
            // A miss: the ray never goes below the surface within the grid.
            for k in 0..400 {
                let p = origin + dir * (10.0 * k as f64 / 400.0);
                if let Some(h) = t.height_at(p.x, p.y) {
                    prop_assert!(p.z > h - 1e-9, "missed but below terrain at {p:?}");
                }
            }
        }
    }
}
