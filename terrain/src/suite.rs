//! The seeded terrains of `hexapod suite`: case `k` of seed `S` is one family's terrain, its
//! parameters drawn from `S` and `k` alone (so any case can be made again by itself), with the
//! robot's start and how far it walks. The families take turns (case `k` is family `k mod 6`),
//! so six cases cover every family once.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::generate::GeneratorParams;
use crate::{HeightField, TerrainError};

/// A kind of terrain the suite walks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Family {
    /// Two steps up, a landing, two steps down: rise 0.05-0.18 m, treads 0.30-0.50 m,
    /// approached square or at up to 20 degrees.
    Stairs,
    /// Clusters of blocks 0.05 m to 0.10-0.20 m high.
    Obstacles,
    /// Fractal hills within 0.05-0.15 m, starting under the robot or ahead of it.
    RoughHills,
    /// A slope of 4-12 degrees, up or down.
    Slope,
    /// Rough ground (0.02-0.05 m) over obstacles, a slope or low stairs.
    Mixture,
    /// A ridge 0.10-0.18 m high with lower, rough ground behind it that the camera cannot see
    /// until the robot is on or near the ridge.
    Occluded,
}

impl Family {
    pub const ALL: [Family; 6] = [
        Family::Stairs,
        Family::Obstacles,
        Family::RoughHills,
        Family::Slope,
        Family::Mixture,
        Family::Occluded,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Family::Stairs => "stairs",
            Family::Obstacles => "obstacles",
            Family::RoughHills => "rough-hills",
            Family::Slope => "slope",
            Family::Mixture => "mixture",
            Family::Occluded => "occluded",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|f| f.name() == name)
    }

    /// The family of case `index`.
    pub fn of_case(index: usize) -> Self {
        Self::ALL[index % Self::ALL.len()]
    }
}

/// Where the robot starts on a case's terrain and how far it walks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Start {
    pub x_m: f64,
    pub y_m: f64,
    pub yaw_rad: f64,
    /// Along the start heading.
    pub goal_distance_m: f64,
}

/// One terrain of the suite.
#[derive(Debug, Clone, PartialEq)]
pub struct Case {
    pub index: usize,
    pub family: Family,
    /// What was drawn, e.g. "rise 0.12 m, tread 0.41 m, landing 0.62 m, approached at 14 deg".
    pub description: String,
    pub start: Start,
    pub terrain: HeightField,
}

/// The suite's terrains: 8 m x 3 m at 1 cm, as the named generators make them.
fn base(seed: u64) -> GeneratorParams {
    GeneratorParams {
        seed,
        ..GeneratorParams::default()
    }
}

/// How far every case walks but the stairs, which walk over their whole flight.
const GOAL_DISTANCE_M: f64 = 3.0;

/// Blocks from 0.05 m up to a height drawn from `max_height_m`, in a number of clusters drawn
/// from `clusters`.
fn obstacle_field(
    p: &GeneratorParams,
    rng: &mut ChaCha8Rng,
    max_height_m: std::ops::RangeInclusive<f64>,
    clusters: std::ops::RangeInclusive<usize>,
) -> GeneratorParams {
    GeneratorParams {
        min_height_m: 0.05,
        max_height_m: rng.random_range(max_height_m),
        clusters: rng.random_range(clusters),
        ..p.clone()
    }
}

/// Case `index` of the suite of `seed`.
pub fn case(seed: u64, index: usize) -> Result<Case, TerrainError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(index as u64);
    // The generators' own noise and block layouts, seeded apart for every case.
    let p = base(rng.random());
    let family = Family::of_case(index);
    let straight = Start {
        x_m: 1.0,
        y_m: 0.0,
        yaw_rad: 0.0,
        goal_distance_m: GOAL_DISTANCE_M,
    };
    let grid = |height: &dyn Fn(f64, f64) -> f64| {
        let cols = (p.length_m / p.cell_m).round() as usize + 1;
        let rows = (p.width_m / p.cell_m).round() as usize + 1;
        let y0 = -((rows - 1) as f64) * p.cell_m / 2.0;
        HeightField::from_fn(0.0, y0, p.cell_m, cols, rows, height)
    };
    let (description, start, terrain) = match family {
        Family::Stairs => {
            let stairs = GeneratorParams {
                rise_m: rng.random_range(0.05..=0.18),
                tread_m: rng.random_range(0.30..=0.50),
                steps: 2,
                landing_m: rng.random_range(0.4..=0.8),
                ..p.clone()
            };
            // Square on half the time, else at up to 20 degrees either way; the path centred
            // across the flight.
            let yaw_deg: f64 = if rng.random_bool(0.5) {
                0.0
            } else {
                rng.random_range(5.0..=20.0) * if rng.random_bool(0.5) { 1.0 } else { -1.0 }
            };
            let yaw_rad = yaw_deg.to_radians();
            // Up, across the landing, down, and half a metre on, from 1 m before the first riser.
            let flight_m = 2.0 * stairs.steps as f64 * stairs.tread_m + stairs.landing_m;
            let goal_distance_m = ((stairs.start_m - 1.0) + flight_m + 0.5) / yaw_rad.cos();
            let start = Start {
                x_m: 1.0,
                y_m: -0.5 * goal_distance_m * yaw_rad.sin(),
                yaw_rad,
                goal_distance_m,
            };
            (
                format!(
                    "rise {:.3} m, tread {:.2} m, landing {:.2} m, approached at {yaw_deg:.0} deg",
                    stairs.rise_m, stairs.tread_m, stairs.landing_m
                ),
                start,
                grid(&|x, _| stairs.stairs_height(x))?,
            )
        }
        Family::Obstacles => {
            let obstacles = obstacle_field(&p, &mut rng, 0.10..=0.20, 4..=8);
            let blocks = obstacles.blocks();
            (
                format!(
                    "{} clusters of {} blocks, 0.05-{:.2} m high",
                    obstacles.clusters,
                    blocks.len(),
                    obstacles.max_height_m
                ),
                straight,
                grid(&|x, y| obstacles.block_height(&blocks, x, y))?,
            )
        }
        Family::RoughHills => {
            let hills = GeneratorParams {
                amplitude_m: rng.random_range(0.05..=0.15),
                // From under the robot's start (its feet on the hills) to a metre ahead of it.
                start_m: rng.random_range(0.0..=2.0),
                ..p.clone()
            };
            (
                format!(
                    "hills within {:.3} m, from x = {:.2} m",
                    hills.amplitude_m, hills.start_m
                ),
                straight,
                grid(&|x, y| hills.rough_height(x, y))?,
            )
        }
        Family::Slope => {
            let angle_deg =
                rng.random_range(4.0..=12.0) * if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            let gradient = f64::tan(f64::to_radians(angle_deg));
            let from_m = p.start_m;
            (
                format!(
                    "{} at {:.1} deg",
                    if angle_deg > 0.0 { "up" } else { "down" },
                    angle_deg.abs()
                ),
                straight,
                grid(&|x, _| gradient * (x - from_m).max(0.0))?,
            )
        }
        Family::Mixture => {
            let rough = GeneratorParams {
                amplitude_m: rng.random_range(0.02..=0.05),
                ..p.clone()
            };
            let under = rng.random_range(0..3);
            let (what, terrain) = match under {
                0 => {
                    let obstacles = obstacle_field(&p, &mut rng, 0.08..=0.15, 4..=6);
                    let blocks = obstacles.blocks();
                    (
                        format!("obstacles 0.05-{:.2} m", obstacles.max_height_m),
                        grid(&|x, y| {
                            obstacles.block_height(&blocks, x, y) + rough.rough_height(x, y)
                        })?,
                    )
                }
                1 => {
                    let angle_deg: f64 = rng.random_range(3.0..=8.0);
                    let gradient = angle_deg.to_radians().tan();
                    let from_m = p.start_m;
                    (
                        format!("a {angle_deg:.1} deg slope"),
                        grid(&|x, y| gradient * (x - from_m).max(0.0) + rough.rough_height(x, y))?,
                    )
                }
                _ => {
                    let stairs = GeneratorParams {
                        rise_m: rng.random_range(0.05..=0.10),
                        tread_m: rng.random_range(0.40..=0.50),
                        steps: 2,
                        landing_m: 0.5,
                        ..p.clone()
                    };
                    (
                        format!("stairs of {:.3} m", stairs.rise_m),
                        grid(&|x, y| stairs.stairs_height(x) + rough.rough_height(x, y))?,
                    )
                }
            };
            (
                format!("rough within {:.3} m over {what}", rough.amplitude_m),
                straight,
                terrain,
            )
        }
        Family::Occluded => {
            let rise_m = rng.random_range(0.10..=0.18);
            let top_m = rng.random_range(0.30..=0.60);
            let drop_m = rng.random_range(0.0..=0.10);
            let behind = GeneratorParams {
                amplitude_m: 0.03,
                start_m: p.start_m + top_m,
                ..p.clone()
            };
            let (from_m, to_m) = (p.start_m, p.start_m + top_m);
            (
                format!(
                    "a ridge {rise_m:.3} m high and {top_m:.2} m across, ground {drop_m:.3} m lower and rough behind it"
                ),
                straight,
                grid(&|x, y| {
                    if x < from_m {
                        0.0
                    } else if x < to_m {
                        rise_m
                    } else {
                        -drop_m + behind.rough_height(x, y)
                    }
                })?,
            )
        }
    };
    Ok(Case {
        index,
        family,
        description,
        start,
        terrain,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_case_is_made_again_alike_from_its_seed_and_number_alone() {
        let a = case(7, 4).unwrap();
        assert_eq!(a, case(7, 4).unwrap());
        assert_ne!(a.terrain, case(8, 4).unwrap().terrain);
        // Cases of one family differ within a seed.
        assert_ne!(a.terrain, case(7, 10).unwrap().terrain);
        assert_eq!(a.family, case(7, 10).unwrap().family);
    }

    #[test]
    fn six_cases_cover_every_family_within_its_ranges() {
        let families: Vec<Family> = (0..6).map(|k| case(1, k).unwrap().family).collect();
        assert_eq!(families, Family::ALL);
        for k in 0..60 {
            let c = case(3, k).unwrap();
            let (lo, hi) = c.terrain.height_range_m().unwrap();
            let s = c.start;
            let ground_at_start = c.terrain.height_at(s.x_m, s.y_m).unwrap();
            match c.family {
                Family::Stairs => {
                    // Two risers up, within 0.05-0.18 m each; flat at the start.
                    assert!(lo == 0.0 && (0.10..=0.36).contains(&hi), "{c:?}");
                    assert!(s.yaw_rad.abs() <= 20f64.to_radians() + 1e-12);
                    assert_eq!(ground_at_start, 0.0);
                    // The walk ends past the flight, on the terrain.
                    let end_x = s.x_m + s.goal_distance_m * s.yaw_rad.cos();
                    let end_y = s.y_m + s.goal_distance_m * s.yaw_rad.sin();
                    assert!(end_x < 7.0 && end_y.abs() < 0.8, "{c:?}");
                    assert_eq!(
                        c.terrain.height_at(end_x, end_y),
                        Some(0.0),
                        "{}",
                        c.description
                    );
                }
                Family::Obstacles => {
                    assert!(
                        lo == 0.0 && (0.05..=0.20).contains(&hi),
                        "{}",
                        c.description
                    );
                    assert_eq!(ground_at_start, 0.0);
                }
                Family::RoughHills => assert!(lo >= -0.15 && hi <= 0.15, "{}", c.description),
                Family::Slope => {
                    let rise = c.terrain.height_at(4.0, 0.0).unwrap()
                        - c.terrain.height_at(3.0, 0.0).unwrap();
                    let deg = rise.atan().to_degrees().abs();
                    assert!(
                        (4.0 - 1e-9..=12.0 + 1e-9).contains(&deg),
                        "{}",
                        c.description
                    );
                }
                // Up to 8 degrees over the 6 m from the slope's foot, and the rough ground on it.
                Family::Mixture => assert!(lo >= -0.05 && hi <= 0.9, "{}", c.description),
                Family::Occluded => {
                    assert!(
                        lo >= -0.13 && (0.10..=0.18).contains(&hi),
                        "{}",
                        c.description
                    );
                    assert_eq!(ground_at_start, 0.0);
                }
            }
        }
    }

    #[test]
    fn family_names_round_trip() {
        for f in Family::ALL {
            assert_eq!(Family::from_name(f.name()), Some(f));
        }
        assert_eq!(Family::from_name("moon"), None);
    }
}
