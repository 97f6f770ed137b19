//! Shared by every hexapod process: the robot model of Tian & Gao (2017), section 2.1 (2UPS-1UP
//! leg kinematics, WS_convex, RCMKM), the configuration loader, the message types and the key
//! expressions.

pub mod camera;
pub mod config;
pub mod geometry;
pub mod grid;
pub mod interval;
pub mod keys;
pub mod leg;
pub mod messages;
pub mod pose;
pub mod robot;
pub mod stats;
pub mod trajectory;
#[cfg(feature = "workspace")]
pub mod workspace;

pub use leg::{KinematicsError, LegGeometry, LegPart, CONTACT_TOLERANCE_M, FOOT_ASSEMBLY_M};
pub use pose::{BodyPose, HipPose, LegFrameMap, YawPitchRoll};
pub use robot::{Body, LegId, RobotKinematics, Screws};
#[cfg(feature = "workspace")]
pub use robot::{ModelError, RobotModel};
#[cfg(feature = "workspace")]
pub use workspace::ConvexWorkspace;
