//! Seeded, deterministic terrain generators. The terrain runs along +x from x = 0 and is centred
//! on y = 0; the feature begins at `start_m`, leaving flat ground for the robot to start on.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::{HeightField, TerrainError};

/// The kinds of generated terrain.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Generator {
    Flat,
    /// Stairs up, a landing, stairs down (0.15 m x 0.35 m by default, as in the paper).
    Stairs,
    /// Clusters of blocks 0.1-0.2 m high (Fig. 9).
    Obstacles,
    /// Fractal value noise of a given amplitude.
    Rough,
    /// A constant slope.
    Slope,
}

impl Generator {
    pub const NAMES: [&'static str; 5] = ["flat", "stairs", "obstacles", "rough", "slope"];

    pub fn from_name(name: &str) -> Option<Self> {
        Some(match name {
            "flat" => Generator::Flat,
            "stairs" => Generator::Stairs,
            "obstacles" => Generator::Obstacles,
            "rough" => Generator::Rough,
            "slope" => Generator::Slope,
            _ => return None,
        })
    }
}

/// Every generator parameter; each generator reads the ones it needs.
#[derive(Debug, Clone, PartialEq)]
pub struct GeneratorParams {
    pub length_m: f64,
    pub width_m: f64,
    pub cell_m: f64,
    pub seed: u64,
    /// Where the feature starts along x.
    pub start_m: f64,
    /// Stairs: riser height, tread depth, steps up (and as many down), landing length.
    pub rise_m: f64,
    pub tread_m: f64,
    pub steps: usize,
    pub landing_m: f64,
    /// Obstacles: block heights and the number of clusters.
    pub min_height_m: f64,
    pub max_height_m: f64,
    pub clusters: usize,
    /// Rough: peak amplitude of the noise.
    pub amplitude_m: f64,
    /// Slope: inclination.
    pub angle_deg: f64,
}

impl Default for GeneratorParams {
    fn default() -> Self {
        Self {
            length_m: 8.0,
            width_m: 3.0,
            cell_m: 0.01,
            seed: 1,
            start_m: 2.0,
            rise_m: 0.15,
            tread_m: 0.35,
            steps: 4,
            landing_m: 1.0,
            min_height_m: 0.1,
            max_height_m: 0.2,
            clusters: 6,
            amplitude_m: 0.05,
            angle_deg: 10.0,
        }
    }
}

/// An axis-aligned block of the obstacle field.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Block {
    x: (f64, f64),
    y: (f64, f64),
    height_m: f64,
}

/// A deterministic hash of a lattice point to [-1, 1].
fn lattice_value(ix: i64, iy: i64, salt: u64) -> f64 {
    let mut h = (ix as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (iy as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ salt;
    // splitmix64 finaliser
    h = (h ^ (h >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h = (h ^ (h >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    h ^= h >> 31;
    (h >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
}

fn value_noise(x: f64, y: f64, salt: u64) -> f64 {
    let (ix, iy) = (x.floor(), y.floor());
    let (fx, fy) = (x - ix, y - iy);
    let smooth = |t: f64| t * t * (3.0 - 2.0 * t);
    let (sx, sy) = (smooth(fx), smooth(fy));
    let (ix, iy) = (ix as i64, iy as i64);
    let v00 = lattice_value(ix, iy, salt);
    let v10 = lattice_value(ix + 1, iy, salt);
    let v01 = lattice_value(ix, iy + 1, salt);
    let v11 = lattice_value(ix + 1, iy + 1, salt);
    let a = v00 + (v10 - v00) * sx;
    let b = v01 + (v11 - v01) * sx;
    a + (b - a) * sy
}

impl GeneratorParams {
    pub(crate) fn stairs_height(&self, x: f64) -> f64 {
        let along = x - self.start_m;
        if along < 0.0 {
            return 0.0;
        }
        let up = self.steps as f64 * self.tread_m;
        let level = if along < up {
            (along / self.tread_m).floor() + 1.0
        } else if along < up + self.landing_m {
            self.steps as f64
        } else {
            let down = ((along - up - self.landing_m) / self.tread_m).floor() + 1.0;
            (self.steps as f64 - down).max(0.0)
        };
        level * self.rise_m
    }

    pub(crate) fn blocks(&self) -> Vec<Block> {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let mut blocks = Vec::new();
        let x_span = (
            self.start_m + 0.3,
            (self.length_m - 1.0).max(self.start_m + 0.6),
        );
        let y_half = (self.width_m / 2.0 - 0.4).max(0.1);
        for _ in 0..self.clusters {
            let cx = rng.random_range(x_span.0..x_span.1);
            let cy = rng.random_range(-y_half..y_half);
            for _ in 0..rng.random_range(2..=5) {
                let (w, d) = (rng.random_range(0.15..0.35), rng.random_range(0.15..0.35));
                let x = cx + rng.random_range(-0.35..0.35);
                let y = cy + rng.random_range(-0.35..0.35);
                let height_m = if self.max_height_m > self.min_height_m {
                    rng.random_range(self.min_height_m..=self.max_height_m)
                } else {
                    self.min_height_m
                };
                blocks.push(Block {
                    x: (x - w / 2.0, x + w / 2.0),
                    y: (y - d / 2.0, y + d / 2.0),
                    height_m,
                });
            }
        }
        blocks
    }

    /// The height of the tallest of `blocks` at `(x, y)`, or the ground's 0.
    pub(crate) fn block_height(&self, blocks: &[Block], x: f64, y: f64) -> f64 {
        blocks
            .iter()
            .filter(|b| x >= b.x.0 && x < b.x.1 && y >= b.y.0 && y < b.y.1)
            .map(|b| b.height_m)
            .fold(0.0, f64::max)
    }

    pub(crate) fn rough_height(&self, x: f64, y: f64) -> f64 {
        // Five octaves from 0.8 m wavelength, halving amplitude; normalised to the amplitude.
        let mut sum = 0.0;
        let mut weight = 1.0;
        let mut total = 0.0;
        let mut frequency = 1.0 / 0.8;
        for octave in 0..5u64 {
            let salt = self.seed.wrapping_mul(0x2545_F491_4F6C_DD1D) ^ octave;
            sum += weight * value_noise(x * frequency, y * frequency, salt);
            total += weight;
            weight *= 0.5;
            frequency *= 2.0;
        }
        // Fade in over half a metre after the start, so the robot starts on flat ground.
        let fade = ((x - self.start_m) / 0.5).clamp(0.0, 1.0);
        self.amplitude_m * fade * sum / total
    }

    /// Checks every parameter before any grid is allocated.
    pub fn validate(&self) -> Result<(), TerrainError> {
        let bad =
            |name: &'static str, reason: String| Err(TerrainError::BadParameter { name, reason });
        for (name, v) in [
            ("length_m", self.length_m),
            ("width_m", self.width_m),
            ("cell_m", self.cell_m),
            ("tread_m", self.tread_m),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(name, format!("must be positive, got {v}"));
            }
        }
        for (name, v) in [
            ("start_m", self.start_m),
            ("rise_m", self.rise_m),
            ("landing_m", self.landing_m),
            ("amplitude_m", self.amplitude_m),
            ("angle_deg", self.angle_deg),
        ] {
            if !v.is_finite() {
                return bad(name, format!("must be finite, got {v}"));
            }
        }
        if !(self.min_height_m.is_finite() && self.min_height_m <= self.max_height_m) {
            return bad(
                "min_height_m",
                format!(
                    "must not exceed max_height_m ({} > {})",
                    self.min_height_m, self.max_height_m
                ),
            );
        }
        if self.angle_deg.abs() >= 80.0 {
            return bad(
                "angle_deg",
                format!("must be under 80 degrees, got {}", self.angle_deg),
            );
        }
        let cells = (self.length_m / self.cell_m) * (self.width_m / self.cell_m);
        if cells > 5e7 {
            return bad(
                "cell_m",
                format!("{cells:.0} cells is too many: use a larger cell"),
            );
        }
        Ok(())
    }

    /// Generate a terrain.
    pub fn generate(&self, kind: Generator) -> Result<HeightField, TerrainError> {
        self.validate()?;
        let cols = (self.length_m / self.cell_m).round() as usize + 1;
        let rows = (self.width_m / self.cell_m).round() as usize + 1;
        let (x0, y0) = (0.0, -((rows - 1) as f64) * self.cell_m / 2.0);
        match kind {
            Generator::Flat => HeightField::from_fn(x0, y0, self.cell_m, cols, rows, |_, _| 0.0),
            Generator::Stairs => HeightField::from_fn(x0, y0, self.cell_m, cols, rows, |x, _| {
                self.stairs_height(x)
            }),
            Generator::Obstacles => {
                let blocks = self.blocks();
                HeightField::from_fn(x0, y0, self.cell_m, cols, rows, |x, y| {
                    self.block_height(&blocks, x, y)
                })
            }
            Generator::Rough => HeightField::from_fn(x0, y0, self.cell_m, cols, rows, |x, y| {
                self.rough_height(x, y)
            }),
            Generator::Slope => {
                let gradient = self.angle_deg.to_radians().tan();
                HeightField::from_fn(x0, y0, self.cell_m, cols, rows, |x, _| {
                    gradient * (x - self.start_m).max(0.0)
                })
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> GeneratorParams {
        GeneratorParams {
            length_m: 6.0,
            width_m: 2.0,
            cell_m: 0.02,
            ..GeneratorParams::default()
        }
    }

    #[test]
    fn stairs_rise_and_fall_by_whole_risers() {
        let p = params();
        let t = p.generate(Generator::Stairs).unwrap();
        let h = |x: f64| t.height_at(x, 0.0).unwrap();
        assert_eq!(h(1.0), 0.0);
        // First tread 2.0..2.35 at one riser, fourth at four, landing at four, then down.
        assert!((h(2.17) - 0.15).abs() < 1e-12);
        assert!((h(3.23) - 0.60).abs() < 1e-12);
        assert!((h(3.9) - 0.60).abs() < 1e-12);
        assert!((h(4.57) - 0.45).abs() < 1e-12);
        assert!((h(5.8) - 0.0).abs() < 1e-12);
        let (lo, hi) = t.height_range_m().unwrap();
        assert!(lo == 0.0 && (hi - 0.6).abs() < 1e-12);
    }

    #[test]
    fn obstacles_are_blocks_within_the_height_band_and_seeded() {
        let p = params();
        let a = p.generate(Generator::Obstacles).unwrap();
        let b = p.generate(Generator::Obstacles).unwrap();
        assert_eq!(a, b, "same seed, same terrain");
        let other = GeneratorParams {
            seed: 2,
            ..p.clone()
        }
        .generate(Generator::Obstacles)
        .unwrap();
        assert_ne!(a, other);
        let heights: Vec<f64> = a.heights_m().iter().copied().filter(|h| *h > 0.0).collect();
        assert!(!heights.is_empty());
        assert!(
            heights.iter().all(|h| (0.1..=0.2).contains(h)),
            "heights out of band"
        );
        // The start area is clear.
        assert!((0..50).all(|c| a.cell_height_m(c, 50) == 0.0));
    }

    #[test]
    fn rough_terrain_stays_within_its_amplitude_and_starts_flat() {
        let p = params();
        let t = p.generate(Generator::Rough).unwrap();
        let (lo, hi) = t.height_range_m().unwrap();
        assert!(lo >= -p.amplitude_m && hi <= p.amplitude_m, "{lo} {hi}");
        assert!(hi - lo > p.amplitude_m * 0.5, "too smooth: {lo} {hi}");
        assert_eq!(t.height_at(1.5, 0.3), Some(0.0));
    }

    #[test]
    fn slope_has_its_angle() {
        let p = GeneratorParams {
            angle_deg: 15.0,
            ..params()
        };
        let t = p.generate(Generator::Slope).unwrap();
        let rise = t.height_at(4.0, 0.0).unwrap() - t.height_at(3.0, 0.0).unwrap();
        assert!((rise - 15f64.to_radians().tan()).abs() < 1e-9);
    }

    #[test]
    fn bad_parameters_are_refused_before_any_grid_is_built() {
        for (params, name) in [
            (
                GeneratorParams {
                    cell_m: 0.0,
                    ..params()
                },
                "cell_m",
            ),
            (
                GeneratorParams {
                    length_m: -1.0,
                    ..params()
                },
                "length_m",
            ),
            (
                GeneratorParams {
                    min_height_m: 0.3,
                    ..params()
                },
                "min_height_m",
            ),
            (
                GeneratorParams {
                    cell_m: 1e-5,
                    ..params()
                },
                "cell_m",
            ),
            (
                GeneratorParams {
                    rise_m: f64::NAN,
                    ..params()
                },
                "rise_m",
            ),
        ] {
            match params.generate(Generator::Flat) {
                Err(TerrainError::BadParameter { name: got, .. }) => assert_eq!(got, name),
                other => panic!("{name}: {other:?}"),
            }
        }
    }

    #[test]
    fn names_map_to_generators() {
        for name in Generator::NAMES {
            assert!(Generator::from_name(name).is_some());
        }
        assert!(Generator::from_name("moon").is_none());
    }
}
