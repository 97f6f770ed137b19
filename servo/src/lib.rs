//! The servo core: step plans turned into screw commands every cycle (interpolation of eqs.
//! 23-24, inverse kinematics of eqs. 2-4, bounds that no command may leave), touchdown by
//! indirect force estimation with early-stop and late-extension (section 5), and the robot
//! state, its body pose by leg odometry levelled by the IMU. Pure: the measured screws and
//! currents and the cycle go in, commands and the estimate come out.

pub mod answers;
pub mod core;
pub mod node;
pub mod odometry;
pub mod servo_loop;
pub mod stand_up;
pub mod testing;
pub mod touchdown;

pub use crate::core::{PlanRejected, ServoCore, ServoFault};
pub use crate::odometry::{LegOdometry, OdometryError};
pub use crate::servo_loop::{
    BusLayout, OperatorInput, Outbox, ServoError, ServoEvent, ServoLoop, ServoSetupError,
    StartPose, Tick,
};
pub use crate::stand_up::{StandUp, StandUpEvent, StandUpStage};
