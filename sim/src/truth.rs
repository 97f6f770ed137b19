//! The true robot: robot.toml's model as built, which real hardware never is. Each leg has its
//! own joint centres and screw zeros, the body its own COG, the legs their own masses moving
//! with them; the planner and the servo never see any of it (they keep robot.toml). Drawn once
//! from sim.toml's `[truth]` and a seed; `exact` is the model itself, bit for bit.
//!
//! The robot is calibrated as a real one is commissioned: its drives are zeroed with the feet
//! at the RCMKM standstill, so that there the true feet are the model's but for the zeroing's
//! own error (`screw_zero_offset_m`), and the joint errors show away from it. Uncalibrated,
//! 5 mm joint errors put a foot up to 8 cm off: the spherical joints sit 8 cm apart on the
//! shin, and a millimetre's difference between the two UPS screws swings the foot sideways
//! by seven.

use hexapod_model::config::{ConfigSet, TruthConfig};
use hexapod_model::{Body, HipPose, KinematicsError, LegGeometry, LegId, RobotModel, Screws};
use nalgebra::{Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use thiserror::Error;

#[derive(Debug, Clone, PartialEq, Error)]
pub enum TruthError {
    #[error(
        "sim.toml truth.leg_mass_kg {leg_mass_kg}: six legs would weigh more than robot.toml's body.total_mass_kg {total_mass_kg}"
    )]
    LegsTooHeavy {
        leg_mass_kg: f64,
        total_mass_kg: f64,
    },
    #[error("sim.toml truth.joint_offset_m: leg {leg} cannot reach its standstill to be zeroed: {source}")]
    Uncalibrated {
        leg: u8,
        #[source]
        source: KinematicsError,
    },
}

/// One drive's current error, newtons of screw force.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DriveError {
    /// Constant offset of the reading.
    pub offset_n: f64,
    /// Coulomb friction of the screw, read against its motion.
    pub friction_n: f64,
    /// Standard deviation of the reading's noise.
    pub noise_n: f64,
}

/// How far the true robot is from the model, as the walk report gives it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TruthSummary {
    /// `exact`, `paper`, or `custom`.
    pub preset: String,
    pub seed: u64,
    /// The largest distance of a true joint centre from the model's (hips, universal and
    /// spherical joints).
    pub max_joint_offset_m: f64,
    /// The largest zeroing error (the calibration's, not the zero offset it found).
    pub max_screw_zero_error_m: f64,
    /// The body's COG from the model's.
    pub cog_offset_m: [f64; 3],
    pub leg_mass_kg: f64,
    pub friction_coefficient: Option<f64>,
    pub max_current_offset_per_mille: f64,
    pub imu_bias_rad: [f64; 3],
}

/// The robot as the simulator moves it.
#[derive(Debug, Clone)]
pub struct TrueRobot {
    /// Each leg's own geometry (robot.toml's bounds: the mechanical stops).
    pub legs: [LegGeometry; 6],
    pub hips: [HipPose; 6],
    /// True screw length = the drive's reading + this (the calibration's zero and its error).
    pub screw_zero_m: Screws,
    /// The zeroing's error alone.
    pub screw_zero_error_m: Screws,
    /// The body, its COG its own (the body's alone, without the legs).
    pub body: Body,
    pub body_mass_kg: f64,
    pub leg_mass_kg: f64,
    pub friction_coefficient: f64,
    pub shin_radius_m: f64,
    pub foot_tip_diameter_m: f64,
    /// Each drive's current error, by leg and screw.
    pub drive_errors: [[DriveError; 3]; 6],
    /// The IMU's bias on yaw, pitch and roll.
    pub imu_bias_rad: [f64; 3],
    /// The seed it was drawn from (truth's and the terrain's), for its noise.
    pub seed: u64,
    summary: TruthSummary,
}

/// Uniform within plus or minus `bound`; a zero bound draws nothing, so that `exact` is the
/// model bit for bit.
fn uniform(rng: &mut ChaCha8Rng, bound: f64) -> f64 {
    if bound > 0.0 {
        rng.random_range(-bound..=bound)
    } else {
        0.0
    }
}

impl TrueRobot {
    /// The true robot of `set`: robot.toml's `model` drawn away from itself by sim.toml's
    /// `[truth]`, seeded by its seed and the terrain's.
    pub fn of(model: &RobotModel, set: &ConfigSet) -> Result<Self, TruthError> {
        Self::draw(
            model,
            &set.sim.truth,
            set.sim.terrain.seed,
            set.robot.drives.rated_force_n,
        )
    }

    /// `model` drawn away from itself by `truth`, seeded by `truth.seed` and `terrain_seed`;
    /// currents in per mille of `rated_force_n`.
    pub fn draw(
        model: &RobotModel,
        truth: &TruthConfig,
        terrain_seed: u64,
        rated_force_n: f64,
    ) -> Result<Self, TruthError> {
        let total_mass_kg = model.body.total_mass_kg;
        if 6.0 * truth.leg_mass_kg >= total_mass_kg {
            return Err(TruthError::LegsTooHeavy {
                leg_mass_kg: truth.leg_mass_kg,
                total_mass_kg,
            });
        }
        let seed = truth.seed ^ terrain_seed.rotate_left(17) ^ 0x7407_4ABE;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut within = |bound: f64| uniform(&mut rng, bound);
        let mut offset = |bound: f64| Vector3::new(within(bound), within(bound), within(bound));
        let j = truth.joint_offset_m;
        let mut max_joint_offset_m: f64 = 0.0;
        let mut legs: [LegGeometry; 6] = std::array::from_fn(|_| model.leg.clone());
        let mut hips = model.hips;
        for i in 0..6 {
            let d = offset(j);
            hips[i].position_m += d;
            max_joint_offset_m = max_joint_offset_m.max(d.norm());
            for k in 0..2 {
                let d = offset(j);
                legs[i].ups_hip_joints_m[k] += d;
                max_joint_offset_m = max_joint_offset_m.max(d.norm());
                let d = offset(j);
                legs[i].ups_shin_joints_m[k] += d;
                max_joint_offset_m = max_joint_offset_m.max(d.norm());
            }
        }
        let cog = offset(truth.cog_offset_m);
        // Zeroed at the standstill: each drive reads there what the model says its screw is,
        // and the true screw is as long as the true leg needs for the model's foot, but for
        // the zeroing's error.
        let screw_zero_error_m: Screws =
            std::array::from_fn(|_| std::array::from_fn(|_| within(truth.screw_zero_offset_m)));
        let mut screw_zero_m = screw_zero_error_m;
        if j > 0.0 {
            let home_reading = model
                .screws_from_leg(&model.rcmkm_leg_m)
                .map_err(|source| TruthError::Uncalibrated { leg: 1, source })?;
            for leg in LegId::all() {
                let i = leg.index();
                let home_leg = hips[i].body_to_leg(&model.rcmkm_body_m(leg));
                let home_true =
                    legs[i]
                        .inverse(&home_leg)
                        .map_err(|source| TruthError::Uncalibrated {
                            leg: leg.number(),
                            source,
                        })?;
                for s in 0..3 {
                    screw_zero_m[i][s] += home_true[s] - home_reading[s];
                }
            }
        }
        let per_mille_n = rated_force_n / 1000.0;
        let drive_errors = std::array::from_fn(|_| {
            std::array::from_fn(|_| DriveError {
                offset_n: within(truth.current_offset_per_mille) * per_mille_n,
                friction_n: truth.screw_friction_per_mille * per_mille_n,
                noise_n: truth.current_noise_per_mille * per_mille_n,
            })
        });
        let imu_bias_rad = std::array::from_fn(|_| within(truth.imu_bias_rad));
        let body_mass_kg = total_mass_kg - 6.0 * truth.leg_mass_kg;
        let mut body = model.body.clone();
        body.cog_offset_m += cog;
        body.mass_kg = body_mass_kg;
        let summary = TruthSummary {
            preset: truth.preset_name().unwrap_or("custom").to_string(),
            seed: truth.seed,
            max_joint_offset_m,
            max_screw_zero_error_m: screw_zero_error_m
                .iter()
                .flatten()
                .fold(0.0, |a: f64, z| a.max(z.abs())),
            cog_offset_m: cog.into(),
            leg_mass_kg: truth.leg_mass_kg,
            friction_coefficient: truth
                .friction_coefficient
                .is_finite()
                .then_some(truth.friction_coefficient),
            max_current_offset_per_mille: drive_errors
                .iter()
                .flatten()
                .fold(0.0, |a: f64, e: &DriveError| a.max(e.offset_n.abs()))
                / per_mille_n,
            imu_bias_rad,
        };
        Ok(Self {
            legs,
            hips,
            screw_zero_m,
            screw_zero_error_m,
            body,
            body_mass_kg,
            leg_mass_kg: truth.leg_mass_kg,
            friction_coefficient: truth.friction_coefficient,
            shin_radius_m: model.shin_radius_m,
            foot_tip_diameter_m: model.foot_tip_diameter_m,
            drive_errors,
            imu_bias_rad,
            seed,
            summary,
        })
    }

    /// The model itself, as `exact` draws it.
    pub fn exact(model: &RobotModel) -> Self {
        Self::draw(model, &TruthConfig::exact(), 0, 1.0).expect("massless legs")
    }

    pub fn summary(&self) -> &TruthSummary {
        &self.summary
    }

    pub fn hip(&self, leg: LegId) -> &HipPose {
        &self.hips[leg.index()]
    }

    pub fn leg(&self, leg: LegId) -> &LegGeometry {
        &self.legs[leg.index()]
    }

    /// The true screw lengths of the drives' readings.
    pub fn true_screws(&self, readings: &Screws) -> Screws {
        std::array::from_fn(|i| std::array::from_fn(|s| readings[i][s] + self.screw_zero_m[i][s]))
    }

    /// Every foot in the body frame at the drives' readings.
    pub fn feet_body(
        &self,
        readings: &Screws,
    ) -> Result<[Vector3<f64>; 6], (LegId, KinematicsError)> {
        let screws = self.true_screws(readings);
        let mut feet = [Vector3::zeros(); 6];
        for leg in LegId::all() {
            let i = leg.index();
            let foot_leg = self.legs[i].forward(&screws[i]).map_err(|e| (leg, e))?;
            feet[i] = self.hips[i].leg_to_body(&foot_leg);
        }
        Ok(feet)
    }

    /// The screw-length Jacobian of a leg at a body-frame foot position (rows L1-L3).
    pub fn jacobian(
        &self,
        leg: LegId,
        foot_body_m: &Vector3<f64>,
    ) -> Result<Matrix3<f64>, KinematicsError> {
        let foot_leg = self.hip(leg).body_to_leg(foot_body_m);
        Ok(self.leg(leg).inverse_with_jacobian(&foot_leg)?.1)
    }

    /// Every joint centre of a leg at a body-frame foot position, in the body frame: the hip,
    /// the two universal joints, the two spherical joints, the foot tip.
    pub fn joint_points_body(
        &self,
        leg: LegId,
        foot_body_m: &Vector3<f64>,
    ) -> Result<[Vector3<f64>; 6], KinematicsError> {
        let hip = self.hip(leg);
        let foot_leg = hip.body_to_leg(foot_body_m);
        Ok(self
            .leg(leg)
            .joint_points(&foot_leg)?
            .map(|p| hip.leg_to_body(&p)))
    }

    /// The whole robot's COG in the body frame with the feet at `feet_body_m`: the body's own
    /// and each leg's, at the middle of its shin and actuators (each about a third of the
    /// leg's mass), so that it moves with the swinging legs.
    pub fn cog_body(&self, feet_body_m: &[Vector3<f64>; 6]) -> Vector3<f64> {
        let total_kg = self.body_mass_kg + 6.0 * self.leg_mass_kg;
        let mut moment = self.body.cog_offset_m * self.body_mass_kg;
        if self.leg_mass_kg > 0.0 {
            for leg in LegId::all() {
                // A foot without a leg configuration (never one the world has accepted) keeps
                // its mass at the hip.
                let centre = self
                    .joint_points_body(leg, &feet_body_m[leg.index()])
                    .map(|p| ((p[0] + p[5]) + (p[1] + p[3]) + (p[2] + p[4])) / 6.0)
                    .unwrap_or(self.hip(leg).position_m);
                moment += centre * self.leg_mass_kg;
            }
        }
        moment / total_kg
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_model::{model, standstill};
    use hexapod_model::RobotModel;

    fn paper(m: &RobotModel, terrain_seed: u64) -> TrueRobot {
        TrueRobot::draw(m, &TruthConfig::paper(), terrain_seed, 1600.0).unwrap()
    }

    #[test]
    fn exact_is_the_model_bit_for_bit() {
        let m = model();
        let truth = TrueRobot::exact(&m);
        let mut screws = standstill(&m);
        screws[2][1] += 0.03;
        screws[4][0] -= 0.05;
        let feet = truth.feet_body(&screws).unwrap();
        assert_eq!(feet, m.feet_body_from_screws(&screws).unwrap());
        assert_eq!(truth.cog_body(&feet), m.body.cog_offset_m);
        for leg in LegId::all() {
            let foot_leg = m.hip(leg).body_to_leg(&feet[leg.index()]);
            assert_eq!(
                truth.joint_points_body(leg, &feet[leg.index()]).unwrap(),
                m.joint_points_body(leg, &foot_leg).unwrap()
            );
        }
        assert_eq!(truth.summary().preset, "exact");
        assert_eq!(truth.drive_errors, [[DriveError::default(); 3]; 6]);
        assert_eq!(truth.imu_bias_rad, [0.0; 3]);
    }

    #[test]
    fn paper_offsets_are_drawn_within_their_bounds_and_differ_by_seed() {
        let m = model();
        let bound = TruthConfig::paper();
        let mut largest = [0.0f64; 4];
        for seed in 0..50 {
            let t = paper(&m, seed);
            for i in 0..6 {
                let hip = (t.hips[i].position_m - m.hips[i].position_m).amax();
                let mut joints = hip;
                for k in 0..2 {
                    joints = joints
                        .max((t.legs[i].ups_hip_joints_m[k] - m.leg.ups_hip_joints_m[k]).amax())
                        .max((t.legs[i].ups_shin_joints_m[k] - m.leg.ups_shin_joints_m[k]).amax());
                }
                assert_eq!(t.hips[i].yaw_rad, m.hips[i].yaw_rad);
                assert!(
                    joints <= bound.joint_offset_m,
                    "seed {seed} leg {i}: {joints}"
                );
                largest[0] = largest[0].max(joints);
                let zero = t.screw_zero_error_m[i]
                    .iter()
                    .fold(0.0f64, |a, z| a.max(z.abs()));
                assert!(zero <= bound.screw_zero_offset_m);
                largest[1] = largest[1].max(zero);
            }
            let cog = (t.body.cog_offset_m - m.body.cog_offset_m).amax();
            assert!(cog <= bound.cog_offset_m);
            largest[2] = largest[2].max(cog);
            let bias = t.imu_bias_rad.iter().fold(0.0f64, |a, b| a.max(b.abs()));
            assert!(bias <= bound.imu_bias_rad);
            largest[3] = largest[3].max(bias / bound.imu_bias_rad);
            assert_eq!(t.body_mass_kg, 200.0);
            assert_eq!(t.summary().preset, "paper");
        }
        // The draws fill their bounds (uniform: the largest of hundreds is near the bound).
        assert!(largest[0] > 0.9 * bound.joint_offset_m, "{largest:?}");
        assert!(largest[1] > 0.9 * bound.screw_zero_offset_m, "{largest:?}");
        assert!(largest[2] > 0.8 * bound.cog_offset_m, "{largest:?}");
        assert!(largest[3] > 0.8, "{largest:?}");
        let (a, b) = (paper(&m, 1), paper(&m, 2));
        assert_ne!(a.screw_zero_m, b.screw_zero_m);
        // Zeroed at the standstill: the zero found there is more than its error.
        assert!(a.screw_zero_m.iter().flatten().any(|z| z.abs() > 0.002));
        assert_eq!(paper(&m, 1).screw_zero_m, a.screw_zero_m);
    }

    #[test]
    fn a_hip_offset_moves_its_foot_by_exactly_the_offset() {
        let m = model();
        let mut truth = TrueRobot::exact(&m);
        let d = Vector3::new(0.004, -0.003, 0.005);
        truth.hips[1].position_m += d;
        let screws = standstill(&m);
        let model_feet = m.feet_body_from_screws(&screws).unwrap();
        let feet = truth.feet_body(&screws).unwrap();
        for i in 0..6 {
            let expected = if i == 1 { d } else { Vector3::zeros() };
            assert!(
                (feet[i] - model_feet[i] - expected).norm() < 1e-12,
                "leg {}",
                i + 1
            );
        }
    }

    #[test]
    fn screw_zeros_make_the_true_foot_the_models_foot_of_the_reading_plus_the_zero() {
        // The model's inverse kinematics of where the true foot is gives the drive's reading
        // plus its zero offset: the drive reads short by exactly the zero.
        let m = model();
        let mut truth = TrueRobot::exact(&m);
        truth.screw_zero_m = [[0.002, -0.0015, 0.001]; 6];
        let screws = standstill(&m);
        let feet = truth.feet_body(&screws).unwrap();
        for leg in LegId::all() {
            let lengths = m.screws_from_body(leg, &feet[leg.index()]).unwrap();
            for s in 0..3 {
                let expected = screws[leg.index()][s] + truth.screw_zero_m[leg.index()][s];
                assert!((lengths[s] - expected).abs() < 1e-9, "{leg} L{}", s + 1);
            }
        }
    }

    #[test]
    fn the_calibrated_paper_truth_puts_each_foot_within_its_zeroing_error_of_the_model() {
        // Zeroed at the standstill, the true feet there are the model's but for the zeroing's
        // error, which moves a foot through the true leg's inverse Jacobian by at most its
        // largest singular value times the error's norm (10 % for second order; the true
        // leg's Jacobian is within its 5 mm joints of the model's, taken as the model's).
        // Away from it (a foot 0.1 m forward and 0.05 m up, the stance's corner) the joint
        // errors show too, but the calibration holds them to millimetres.
        let m = model();
        let screws = standstill(&m);
        let model_feet = m.feet_body_from_screws(&screws).unwrap();
        let (_, jacobian) = m.leg.inverse_with_jacobian(&m.rcmkm_leg_m).unwrap();
        let gain = jacobian.try_inverse().unwrap().singular_values().max();
        let mut corner_leg = m.rcmkm_leg_m;
        corner_leg += Vector3::new(0.1, 0.0, 0.05);
        let corner = [m.screws_from_leg(&corner_leg).unwrap(); 6];
        let model_corner = m.feet_body_from_screws(&corner).unwrap();
        let (mut worst_home_m, mut worst_corner_m): (f64, f64) = (0.0, 0.0);
        for seed in 0..20 {
            let t = paper(&m, seed);
            let feet = t.feet_body(&screws).unwrap();
            let feet_corner = t.feet_body(&corner).unwrap();
            for i in 0..6 {
                let bound = 1.1 * gain * Vector3::from(t.screw_zero_error_m[i]).norm();
                let error = (feet[i] - model_feet[i]).norm();
                assert!(
                    error <= bound,
                    "seed {seed} leg {}: {error} > {bound}",
                    i + 1
                );
                worst_home_m = worst_home_m.max(error);
                worst_corner_m = worst_corner_m.max((feet_corner[i] - model_corner[i]).norm());
            }
        }
        // As the README gives them (1.9 cm and 2.2 cm over these 20 robots).
        assert!(
            worst_home_m > 0.003 && worst_home_m < 0.02,
            "worst {worst_home_m} m"
        );
        assert!(worst_corner_m < 0.03, "worst {worst_corner_m} m");
        // Uncalibrated, the joint errors alone would put feet centimetres off.
        let t = paper(&m, 3);
        let mut raw = t.clone();
        raw.screw_zero_m = [[0.0; 3]; 6];
        let off = raw.feet_body(&screws).unwrap();
        let uncalibrated = (0..6)
            .map(|i| (off[i] - model_feet[i]).norm())
            .fold(0.0, f64::max);
        assert!(uncalibrated > 0.02, "uncalibrated {uncalibrated} m");
    }

    #[test]
    fn leg_masses_hang_the_cog_lower_and_move_it_with_a_swinging_foot() {
        let m = model();
        let mut truth = TrueRobot::exact(&m);
        truth.leg_mass_kg = 10.0;
        truth.body_mass_kg = 200.0;
        let screws = standstill(&m);
        let feet = truth.feet_body(&screws).unwrap();
        let cog = truth.cog_body(&feet);
        // The robot is mirror-symmetric: the legs leave y alone; they hang below the body.
        assert!((cog.y - m.body.cog_offset_m.y).abs() < 1e-9);
        assert!(cog.z < m.body.cog_offset_m.z - 0.03, "{cog}");
        // A foot 0.2 m forward swings its shin about the hip's universal joint: the shin's
        // spherical joints, 0.25 m up it, travel (r - 0.25) / r as far (the hip and the
        // universal joints stay), so the leg's centre moves (1 + 2 (r - 0.25) / r) / 6 of it.
        let mut moved = feet;
        moved[0].x += 0.2;
        let shift = truth.cog_body(&moved).x - cog.x;
        let r = m.rcmkm_leg_m.norm();
        let up_shin_m = m.leg.ups_shin_joints_m[0].z;
        let expected = 10.0 / 260.0 * 0.2 * (1.0 + 2.0 * (r - up_shin_m) / r) / 6.0;
        assert!(
            (shift - expected).abs() < 0.1 * expected,
            "{shift} vs {expected}"
        );
    }
}
