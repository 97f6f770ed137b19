//! Fixtures for the tests of the recordings, the views and the tools that use them (the
//! `hexapod` binary's): messages as the stack publishes them.

use hexapod_model::messages::{
    self, ElevationMap, Grid, Header, RobotState, SimTruth, StepPhase, Time, GROUND_FRAME,
};
use hexapod_model::{BodyPose, YawPitchRoll};
use nalgebra::Vector3;

/// A ground truth at `second` with the margin and contacts given, off the stand, nothing
/// violated.
pub fn truth_with(margin_m: f64, contacts: [bool; 6], second: u64) -> SimTruth {
    SimTruth {
        header: Header::new(
            Time::from_nanos(second * 1_000_000_000),
            second,
            GROUND_FRAME,
        ),
        body_pose: Default::default(),
        feet_m: [[0.0; 3]; 6],
        contacts,
        stability_margin_m: margin_m,
        on_stand: false,
        screws_m: [[0.8; 3]; 6],
        screw_loads_n: [[0.0; 3]; 6],
        collisions: vec![],
        penetration_m: 0.0,
        screw_violations: vec![],
        edge_touchdowns: vec![],
        slips: vec![],
        slid_m: [0.0; 6],
        failure: None,
    }
}

/// A robot state standing on six feet 0.7 m below the body, at (1, 2, 0.8), yawed 0.5 rad.
pub fn robot_state(seq: u64) -> RobotState {
    RobotState {
        header: Header::new(Time { sec: 1, nsec: 0 }, seq, GROUND_FRAME),
        screws_m: [[0.9; 3]; 6],
        feet_body_m: [[0.6, 0.2, -0.7]; 6],
        contacts: [true; 6],
        body_pose: BodyPose::new(
            Vector3::new(1.0, 2.0, 0.8),
            YawPitchRoll::new(0.5, 0.0, 0.0),
        ),
        step_index: 3,
        phase: StepPhase::Holding,
    }
}

/// The encoding and payload of [`robot_state`] as the servo publishes it.
pub fn robot_state_sample() -> (String, Vec<u8>) {
    (
        messages::encoding::<RobotState>(),
        messages::encode(&robot_state(1)),
    )
}

/// The encoding and payload of a 4 x 3 elevation map as perception publishes it.
pub fn elevation_map_sample() -> (String, Vec<u8>) {
    let map = ElevationMap(Grid::pack(
        Header::new(Time::from_nanos(42), 1, GROUND_FRAME),
        (0.0, 0.0),
        0.025,
        4,
        ["height", "variance"],
        (0..12).map(|i| [i as f32 * 0.01, 1e-4]),
    ));
    (messages::encoding::<ElevationMap>(), messages::encode(&map))
}
