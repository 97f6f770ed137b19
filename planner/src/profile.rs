//! The local terrain reference (section 4.1, Table II, Fig. 6): the terrain profile along the
//! advancing plane between a swing leg's current and next footholds, and the generalized
//! trapezoid with a horizontal top that envelopes it.

use nalgebra::Vector3;
use thiserror::Error;

use crate::map::TerrainMap;

#[derive(Debug, Clone, PartialEq, Error)]
pub enum ProfileError {
    #[error("unknown terrain at ({x_m:.3}, {y_m:.3}) on the swing path")]
    UnknownTerrain { x_m: f64, y_m: f64 },
}

/// Heights along the advancing plane: `(s, z)` with `s` the horizontal distance from the start
/// foothold. Each sample is the highest mapped cell across the foot's width there.
#[derive(Debug, Clone, PartialEq)]
pub struct TerrainProfile {
    pub start_m: Vector3<f64>,
    pub end_m: Vector3<f64>,
    /// Horizontal unit vector from start to end (the advancing direction).
    pub direction: Vector3<f64>,
    pub length_m: f64,
    pub samples: Vec<[f64; 2]>,
}

impl TerrainProfile {
    /// Sample the map every `step_m` from `start` to `end`, taking the highest cell within
    /// `half_width_m` of each sample point. The feet themselves are left out within
    /// `foot_radius_m` of either end: a foot stands on its own foothold. `fallback_heading` gives
    /// the advancing direction when the footholds are (nearly) one above the other.
    pub fn sample(
        map: &TerrainMap,
        start: &Vector3<f64>,
        end: &Vector3<f64>,
        step_m: f64,
        half_width_m: f64,
        foot_radius_m: f64,
        fallback_heading_rad: f64,
    ) -> Result<Self, ProfileError> {
        let flat = Vector3::new(end.x - start.x, end.y - start.y, 0.0);
        let length_m = flat.norm();
        let direction = if length_m > 1e-6 {
            flat / length_m
        } else {
            Vector3::new(fallback_heading_rad.cos(), fallback_heading_rad.sin(), 0.0)
        };
        let count = (length_m / step_m).ceil() as usize;
        let mut samples = Vec::with_capacity(count + 1);
        for k in 0..=count {
            let s = (k as f64 * step_m).min(length_m);
            if s < foot_radius_m || s > length_m - foot_radius_m {
                continue;
            }
            let p = start + direction * s;
            let z = map
                .max_height_in_disc(p.x, p.y, half_width_m)
                .map_err(|(x_m, y_m)| ProfileError::UnknownTerrain { x_m, y_m })?;
            samples.push([s, z]);
        }
        Ok(Self {
            start_m: *start,
            end_m: *end,
            direction,
            length_m,
            samples,
        })
    }

    /// Distance along the advancing direction of a point from the start foothold.
    pub fn along_m(&self, p: &Vector3<f64>) -> f64 {
        (p - self.start_m).dot(&self.direction)
    }
}

/// The generalized trapezoid of Table II over a profile: from the start foothold up at gradient
/// `K1` to a horizontal top, and down at gradient `K2` (a positive number: the height lost per
/// metre) to the end foothold. It never lies below the profile: the ascent and descent sides
/// pass through the convex edge points of the profile seen from each foothold (Fig. 6).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trapezoid {
    pub k1: f64,
    pub k2: f64,
    /// H1 = top - start height, H2 = top - end height.
    pub h1_m: f64,
    pub h2_m: f64,
    /// Clearance m of the swing-leg reference above the trapezoid.
    pub clearance_m: f64,
    pub start_z_m: f64,
    pub end_z_m: f64,
    pub length_m: f64,
}

impl Trapezoid {
    /// The enveloping trapezoid of `profile` with clearance `clearance_m`.
    pub fn envelope(profile: &TerrainProfile, clearance_m: f64) -> Self {
        let (z0, z3, length) = (profile.start_m.z, profile.end_m.z, profile.length_m);
        let top = profile
            .samples
            .iter()
            .map(|p| p[1])
            .fold(z0.max(z3), f64::max);
        // The steepest rise seen from each foothold: the line through it and the convex edge
        // point of the profile. Points at or below the foothold never steepen it.
        let mut k1 = 0.0f64;
        let mut k2 = 0.0f64;
        for &[s, z] in &profile.samples {
            if s > 0.0 {
                k1 = k1.max((z - z0) / s);
            }
            if length - s > 0.0 {
                k2 = k2.max((z - z3) / (length - s));
            }
        }
        // Each foothold is a terrain point seen from the other.
        if length > 0.0 {
            k1 = k1.max((z3 - z0) / length);
            k2 = k2.max((z0 - z3) / length);
        }
        Self {
            k1,
            k2,
            h1_m: top - z0,
            h2_m: top - z3,
            clearance_m,
            start_z_m: z0,
            end_z_m: z3,
            length_m: length,
        }
    }

    pub fn top_m(&self) -> f64 {
        self.start_z_m + self.h1_m
    }

    /// Where the ascent side reaches the top (`s1`) and the descent side leaves it (`s2`); a
    /// side of zero height has zero run.
    pub fn corners_m(&self) -> (f64, f64) {
        let s1 = if self.h1_m > 0.0 && self.k1 > 0.0 {
            self.h1_m / self.k1
        } else {
            0.0
        };
        let s2 = if self.h2_m > 0.0 && self.k2 > 0.0 {
            self.length_m - self.h2_m / self.k2
        } else {
            self.length_m
        };
        (s1.min(self.length_m), s2.max(0.0))
    }

    /// Height of the trapezoid at distance `s` along the advancing plane.
    pub fn height_at(&self, s: f64) -> f64 {
        let top = self.top_m();
        let up = if self.k1 > 0.0 {
            self.start_z_m + self.k1 * s
        } else {
            top
        };
        let down = if self.k2 > 0.0 {
            self.end_z_m + self.k2 * (self.length_m - s)
        } else {
            top
        };
        top.min(up).min(down)
    }

    /// The collision regions C1, C2, C3 of the swing foot (Fig. 8, eqs. 19-21) as lower bounds
    /// `z >= a + g s` on its height: C1 above the line from the start foothold to the top of the
    /// ascent raised by the clearance, C2 above the top raised by the clearance, C3 above the line
    /// from the raised top of the descent to the end foothold. Each contains its footholds, never
    /// dips below the trapezoid, and clears it by m at the top corners. `min_run_m` is the
    /// horizontal run of a side of zero height.
    pub fn swing_regions(&self, min_run_m: f64) -> [HeightBound; 3] {
        let (s1, s2) = self.corners_m();
        let raised = self.top_m() + self.clearance_m;
        let run1 = s1.max(min_run_m);
        let run3 = (self.length_m - s2).max(min_run_m);
        // Never shallower than the trapezoid's own side (a short run could make it so).
        let g1 = ((raised - self.start_z_m) / run1).max(self.k1);
        let g3 = ((raised - self.end_z_m) / run3).max(self.k2);
        [
            HeightBound {
                z0_m: self.start_z_m,
                slope: g1,
            },
            HeightBound {
                z0_m: raised,
                slope: 0.0,
            },
            HeightBound {
                z0_m: self.end_z_m + g3 * self.length_m,
                slope: -g3,
            },
        ]
    }
}

/// A lower bound `z >= z0 + slope * s` on a height along the advancing plane.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeightBound {
    pub z0_m: f64,
    pub slope: f64,
}

impl HeightBound {
    pub fn at(&self, s: f64) -> f64 {
        self.z0_m + self.slope * s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn profile(start_z: f64, end_z: f64, samples: Vec<[f64; 2]>, length: f64) -> TerrainProfile {
        TerrainProfile {
            start_m: Vector3::new(0.0, 0.0, start_z),
            end_m: Vector3::new(length, 0.0, end_z),
            direction: Vector3::x(),
            length_m: length,
            samples,
        }
    }

    #[test]
    fn a_stair_step_gives_a_rise_to_the_tread_edge() {
        // Tread at 0 until s = 0.2, then 0.15 up; the end foothold on the upper tread.
        let samples = (1..=19)
            .map(|k| {
                let s = k as f64 * 0.025;
                [s, if s >= 0.2 { 0.15 } else { 0.0 }]
            })
            .collect();
        let t = Trapezoid::envelope(&profile(0.0, 0.15, samples, 0.5), 0.05);
        assert!((t.k1 - 0.75).abs() < 1e-12, "{t:?}"); // 0.15 / 0.2
        assert_eq!((t.k2, t.h1_m, t.h2_m), (0.0, 0.15, 0.0));
        let (s1, s2) = t.corners_m();
        assert!((s1 - 0.2).abs() < 1e-12 && s2 == 0.5);
        // C1 through the foothold and (0.2, 0.2); C2 at 0.2.
        let [c1, c2, c3] = t.swing_regions(0.05);
        assert!((c1.at(0.0) - 0.0).abs() < 1e-12 && (c1.at(0.2) - 0.2).abs() < 1e-12);
        assert_eq!(c2.at(0.3), 0.2);
        // C3 from the raised top 0.05 before the end down to the end foothold.
        assert!((c3.at(0.5) - 0.15).abs() < 1e-12 && (c3.at(0.45) - 0.2).abs() < 1e-12);
    }

    proptest! {
        #[test]
        fn the_trapezoid_and_its_regions_never_cut_the_terrain(
            heights in proptest::collection::vec(-0.2f64..0.3, 3..40),
            start_z in -0.1f64..0.2,
            end_z in -0.1f64..0.2,
        ) {
            let n = heights.len();
            let length = (n + 1) as f64 * 0.025;
            let samples: Vec<[f64; 2]> = heights
                .iter()
                .enumerate()
                .map(|(k, &z)| [(k + 1) as f64 * 0.025, z])
                .collect();
            let t = Trapezoid::envelope(&profile(start_z, end_z, samples.clone(), length), 0.05);
            let regions = t.swing_regions(0.05);
            for [s, z] in samples {
                prop_assert!(t.height_at(s) >= z - 1e-12, "trapezoid below {s} {z}");
                for r in &regions {
                    prop_assert!(r.at(s) >= t.height_at(s) - 1e-12, "region below at {s}");
                }
            }
            // The footholds lie in their regions.
            prop_assert!((regions[0].at(0.0) - start_z).abs() < 1e-12);
            prop_assert!((regions[2].at(length) - end_z).abs() < 1e-9);
        }
    }
}
