//! Perception: depth (images or clouds) and body poses into the robot-centric rolling elevation map that the
//! planner reads (paper, section 2.1). Every module but `node` is pure logic; `node` does the
//! Zenoh I/O of the `hexapod-perception` process.

pub mod evaluate;
pub mod ingest;
pub mod map;
pub mod message;
pub mod node;
pub mod pose_history;
pub mod process;

pub use ingest::{
    CloudPoints, Counters, DepthRejection, DepthSource, InstructionSet, Mapper, NoiseModel,
    CLOUD_FRAME,
};
pub use map::{BlockOutcome, ElevationMap, FuseOutcome, GridTransform, MapSettings, BLOCK_POINTS};
pub use pose_history::PoseHistory;
