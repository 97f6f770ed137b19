//! Perception: depth clouds and body poses into the robot-centric rolling elevation map that the
//! planner reads (paper, section 2.1). Pure logic; the `node` module does the Zenoh I/O.

pub mod evaluate;
pub mod ingest;
pub mod map;
pub mod message;
pub mod pose_history;

pub use ingest::{CloudRejection, Counters, Mapper, NoiseModel, CLOUD_FRAME};
pub use map::{ElevationMap, FuseOutcome, MapSettings};
pub use pose_history::PoseHistory;
