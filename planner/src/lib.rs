//! The planner of Tian & Gao (2017), sections 3 and 4, as pure logic: footstep costs on the
//! elevation map, foothold search, the trapezoidal terrain reference, the whole-body step program
//! (Clarabel), the goal orientation by SVD, trajectories, and their validation at 1 ms. The
//! `hexapod-planner` process (in `node`) does the I/O.

pub mod cost;
pub mod map;
pub mod message;
pub mod node;
pub mod orientation;
pub mod planner;
pub mod process;
pub mod profile;
pub mod program;
pub mod search;
pub mod testing;
pub mod timing;
pub mod validate;

pub use cost::FootstepCost;
pub use map::{BallCarving, TerrainMap};
pub use planner::{PlanError, Planner, RobotSnapshot, StepOutcome};
pub use search::ReferencePath;
