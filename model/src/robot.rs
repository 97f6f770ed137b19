//! The whole robot: body, six hips and the shared leg geometry (its kinematics), and with the
//! `workspace` feature WS_convex and the RCMKM standstill.

use nalgebra::Vector3;
#[cfg(feature = "workspace")]
use thiserror::Error;

use crate::config::{RobotConfig, LEG_COUNT};
use crate::leg::{KinematicsError, LegGeometry};
use crate::pose::{BodyPose, HipPose, LegFrameMap};
#[cfg(feature = "workspace")]
use crate::workspace::{ConvexWorkspace, WorkspaceError, WorkspaceSettings};

/// A leg number 1-6 (1 left front, 2 left middle, 3 left rear, 4 right rear, 5 right middle,
/// 6 right front). Indexes into per-leg arrays with [`LegId::index`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct LegId(u8);

impl LegId {
    /// Leg `number` (1-6), or `None`.
    pub fn new(number: u8) -> Option<Self> {
        (1..=LEG_COUNT as u8)
            .contains(&number)
            .then_some(Self(number))
    }

    pub fn from_index(index: usize) -> Self {
        assert!(index < LEG_COUNT, "leg index {index} out of range");
        Self(index as u8 + 1)
    }

    pub fn number(self) -> u8 {
        self.0
    }

    pub fn index(self) -> usize {
        usize::from(self.0 - 1)
    }

    /// The leg mirrored across the body x-z plane.
    pub fn mirror(self) -> Self {
        Self(LEG_COUNT as u8 + 1 - self.0)
    }

    pub fn all() -> impl Iterator<Item = LegId> {
        (1..=LEG_COUNT as u8).map(Self)
    }

    /// Tripod 0 is {1, 3, 5}, tripod 1 is {2, 4, 6}.
    pub fn tripod(self) -> usize {
        usize::from((self.0 - 1) % 2)
    }

    /// The legs of tripod 0 ({1, 3, 5}) or 1 ({2, 4, 6}).
    pub fn tripod_legs(tripod: usize) -> [LegId; 3] {
        let t = (tripod % 2) as u8;
        [1 + t, 3 + t, 5 + t].map(LegId)
    }

    /// The legs that swing in step `step_index` (the tripods alternate, {1, 3, 5} first).
    pub fn swinging_in_step(step_index: u64) -> [LegId; 3] {
        Self::tripod_legs((step_index % 2) as usize)
    }

    /// The legs that stand in step `step_index`.
    pub fn standing_in_step(step_index: u64) -> [LegId; 3] {
        Self::tripod_legs(((step_index + 1) % 2) as usize)
    }
}

impl std::fmt::Display for LegId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "leg {}", self.0)
    }
}

/// Why a robot model could not be built.
#[cfg(feature = "workspace")]
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ModelError {
    #[error(transparent)]
    Workspace(#[from] WorkspaceError),
    #[error("RCMKM foot position is not reachable: {0}")]
    Kinematics(#[from] KinematicsError),
}

/// Screw lengths L1, L2, L3 of the six legs, metres, legs 1-6.
pub type Screws = [[f64; 3]; LEG_COUNT];

/// Body properties used by the planner and the simulator.
#[derive(Debug, Clone, PartialEq)]
pub struct Body {
    pub length_m: f64,
    pub width_m: f64,
    pub height_m: f64,
    pub mass_kg: f64,
    pub total_mass_kg: f64,
    pub cog_offset_m: Vector3<f64>,
}

/// The robot's kinematics: body, six hips and the shared leg geometry. This is all the servo
/// needs; the workspace analysis (WS_convex and the RCMKM, a cone program) is [`RobotModel`]'s,
/// behind the `workspace` feature, so that the real-time process links no optimiser.
#[derive(Debug, Clone)]
pub struct RobotKinematics {
    pub id: String,
    pub body: Body,
    pub leg: LegGeometry,
    pub hips: [HipPose; LEG_COUNT],
    pub foot_tip_diameter_m: f64,
    pub shin_radius_m: f64,
    pub screw_max_speed_m_s: f64,
    pub screw_max_accel_m_s2: f64,
}

impl RobotKinematics {
    /// The kinematics of a validated configuration.
    pub fn from_config(config: &RobotConfig) -> Self {
        let l = &config.leg;
        let leg = LegGeometry {
            up_screw_offset_m: l.up_screw_offset_m,
            ups_hip_joints_m: l.ups_hip_joints_m.map(Vector3::from),
            ups_shin_joints_m: l.ups_shin_joints_m.map(Vector3::from),
            screw_min_m: l.screw_min_m,
            screw_max_m: l.screw_max_m,
        };
        let hips = std::array::from_fn(|i| HipPose {
            position_m: Vector3::from(config.legs[i].hip_position_m),
            yaw_rad: config.legs[i].hip_yaw_deg.to_radians(),
        });
        let b = &config.body;
        Self {
            id: config.id.clone(),
            body: Body {
                length_m: b.length_m,
                width_m: b.width_m,
                height_m: b.height_m,
                mass_kg: b.mass_kg,
                total_mass_kg: b.total_mass_kg,
                cog_offset_m: Vector3::from(b.cog_offset_m),
            },
            leg,
            hips,
            foot_tip_diameter_m: l.foot_tip_diameter_m,
            shin_radius_m: l.shin_radius_m,
            screw_max_speed_m_s: l.screw_max_speed_m_s,
            screw_max_accel_m_s2: l.screw_max_accel_m_s2,
        }
    }

    pub fn hip(&self, leg: LegId) -> &HipPose {
        &self.hips[leg.index()]
    }

    /// Leg inverse kinematics from a leg-frame foot position (eq. 1).
    pub fn screws_from_leg(&self, foot_leg_m: &Vector3<f64>) -> Result<[f64; 3], KinematicsError> {
        self.leg.inverse(foot_leg_m)
    }

    /// Leg inverse kinematics from a body-frame foot position.
    pub fn screws_from_body(
        &self,
        leg: LegId,
        foot_body_m: &Vector3<f64>,
    ) -> Result<[f64; 3], KinematicsError> {
        self.leg.inverse(&self.hip(leg).body_to_leg(foot_body_m))
    }

    /// Leg inverse kinematics from a ground-frame foot position and body pose (eq. 2).
    pub fn screws_from_ground(
        &self,
        leg: LegId,
        body: &BodyPose,
        foot_ground_m: &Vector3<f64>,
    ) -> Result<[f64; 3], KinematicsError> {
        self.screws_from_body(leg, &body.ground_to_body(foot_ground_m))
    }

    /// Forward kinematics into the leg frame, started below the hip at the UP screw's reach
    /// (whose distance from the hip it fixes exactly).
    pub fn foot_leg_from_screws(
        &self,
        screws_m: &[f64; 3],
    ) -> Result<Vector3<f64>, KinematicsError> {
        self.leg.forward(screws_m)
    }

    /// Forward kinematics into the body frame.
    pub fn foot_body_from_screws(
        &self,
        leg: LegId,
        screws_m: &[f64; 3],
    ) -> Result<Vector3<f64>, KinematicsError> {
        Ok(self
            .hip(leg)
            .leg_to_body(&self.foot_leg_from_screws(screws_m)?))
    }

    /// Every leg's foot (body frame) from its screw lengths, or the first leg without one
    /// and why.
    pub fn feet_body_from_screws(
        &self,
        screws_m: &[[f64; 3]; LEG_COUNT],
    ) -> Result<[Vector3<f64>; LEG_COUNT], (LegId, KinematicsError)> {
        let mut feet = [Vector3::zeros(); LEG_COUNT];
        for leg in LegId::all() {
            feet[leg.index()] = self
                .foot_body_from_screws(leg, &screws_m[leg.index()])
                .map_err(|e| (leg, e))?;
        }
        Ok(feet)
    }

    /// The affine map of eq. (18) for a leg at a fixed body orientation.
    pub fn leg_frame_map(&self, leg: LegId, body: &crate::pose::YawPitchRoll) -> LegFrameMap {
        LegFrameMap::new(self.hip(leg), body)
    }

    /// Every joint centre of a leg at a leg-frame foot position, in the body frame: the hip, the
    /// two UPS universal joints, the two spherical joints, the foot tip.
    pub fn joint_points_body(
        &self,
        leg: LegId,
        foot_leg_m: &Vector3<f64>,
    ) -> Result<[Vector3<f64>; 6], KinematicsError> {
        let hip = self.hip(leg);
        Ok(self
            .leg
            .joint_points(foot_leg_m)?
            .map(|p| hip.leg_to_body(&p)))
    }
}

/// The robot model: its kinematics and the workspace analysis of section 2.1 (WS_convex and the
/// RCMKM standstill). It reads as its kinematics (`model.leg`, `model.screws_from_ground`).
#[cfg(feature = "workspace")]
#[derive(Debug, Clone)]
pub struct RobotModel {
    pub kinematics: RobotKinematics,
    pub workspace: ConvexWorkspace,
    /// RCMKM foot position in the leg frame (the same for every leg).
    pub rcmkm_leg_m: Vector3<f64>,
    /// Its kinematic margin.
    pub rcmkm_margin_m: f64,
}

#[cfg(feature = "workspace")]
impl std::ops::Deref for RobotModel {
    type Target = RobotKinematics;

    fn deref(&self) -> &RobotKinematics {
        &self.kinematics
    }
}

#[cfg(feature = "workspace")]
impl RobotModel {
    /// Build the model from a validated configuration (computes WS_convex and RCMKM).
    pub fn from_config(config: &RobotConfig) -> Result<Self, ModelError> {
        let kinematics = RobotKinematics::from_config(config);
        let settings = WorkspaceSettings {
            grid_step_m: config.leg.workspace_grid_step_m,
            ..WorkspaceSettings::default()
        };
        let workspace = ConvexWorkspace::build(&kinematics.leg, &settings)?;
        let (rcmkm_leg_m, rcmkm_margin_m) = workspace.chebyshev_centre()?;
        kinematics.leg.inverse(&rcmkm_leg_m)?;
        Ok(Self {
            kinematics,
            workspace,
            rcmkm_leg_m,
            rcmkm_margin_m,
        })
    }

    /// RCMKM foot position of a leg in the body frame: the default standstill configuration.
    pub fn rcmkm_body_m(&self, leg: LegId) -> Vector3<f64> {
        self.hip(leg).leg_to_body(&self.rcmkm_leg_m)
    }

    /// Height of the body centre above flat ground at the RCMKM standstill.
    pub fn standstill_height_m(&self) -> f64 {
        -self.rcmkm_body_m(LegId::from_index(0)).z
    }

    /// Kinematic margin of a leg-frame foot position in WS_convex.
    pub fn kinematic_margin_m(&self, foot_leg_m: &Vector3<f64>) -> f64 {
        self.workspace.margin_m(foot_leg_m)
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use std::sync::OnceLock;

    /// The kinematics of the shipped `config/robot.toml`, built once per test binary.
    pub(crate) fn test_robot() -> &'static RobotKinematics {
        static MODEL: OnceLock<RobotKinematics> = OnceLock::new();
        MODEL.get_or_init(|| {
            let path =
                std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/robot.toml");
            let config: RobotConfig = crate::config::load_file(&path).expect("shipped robot.toml");
            RobotKinematics::from_config(&config)
        })
    }

    #[test]
    fn leg_ids_mirror_and_form_tripods() {
        let ids: Vec<_> = LegId::all().map(|l| l.number()).collect();
        assert_eq!(ids, [1, 2, 3, 4, 5, 6]);
        assert_eq!(LegId::new(1).unwrap().mirror().number(), 6);
        assert_eq!(LegId::new(3).unwrap().mirror().number(), 4);
        let tripod0: Vec<_> = LegId::all()
            .filter(|l| l.tripod() == 0)
            .map(|l| l.number())
            .collect();
        assert_eq!(tripod0, [1, 3, 5]);
        assert!(LegId::new(0).is_none() && LegId::new(7).is_none());
        let numbers = |legs: [LegId; 3]| legs.map(LegId::number);
        assert_eq!(numbers(LegId::swinging_in_step(0)), [1, 3, 5]);
        assert_eq!(numbers(LegId::standing_in_step(0)), [2, 4, 6]);
        assert_eq!(numbers(LegId::swinging_in_step(7)), [2, 4, 6]);
        assert!(LegId::tripod_legs(1).iter().all(|l| l.tripod() == 1));
    }
}
