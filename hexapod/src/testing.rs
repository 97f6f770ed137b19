//! Fixtures shared by the binary's unit tests.

use hexapod_model::messages::{Header, SimTruth, Time, GROUND_FRAME};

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
