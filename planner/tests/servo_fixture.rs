//! The servo's tests and benchmarks track a real plan without linking the planner: the plan of
//! the first step on flat ground, kept in `servo/fixtures/first_step_on_flat.json`. This test
//! keeps that file the planner's current plan. After a change to the planner's output, write it
//! anew with `HEXAPOD_WRITE_FIXTURES=1 cargo test -p hexapod-planner --test servo_fixture`.

use std::path::Path;

use hexapod_model::messages::{decode, Message, StepPlan};
use hexapod_planner::testing::FlatStart;

fn fixture_path() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../servo/fixtures/first_step_on_flat.json")
}

/// Every number of a plan, in one order.
fn numbers(plan: &StepPlan) -> Vec<f64> {
    let mut v = Vec::new();
    for o in [&plan.start_orientation, &plan.end_orientation] {
        v.extend([o.yaw_rad, o.pitch_rad, o.roll_rad]);
    }
    for c in &plan.configurations {
        v.extend(c.body_m);
        v.extend(c.feet_m.as_flattened());
    }
    v.extend(plan.segment_durations_s);
    v.push(plan.min_stability_margin_m);
    v
}

#[test]
fn the_servo_fixture_is_the_planners_first_step_on_flat_ground() {
    let start = FlatStart::shipped();
    let path = fixture_path();
    if std::env::var_os("HEXAPOD_WRITE_FIXTURES").is_some() {
        let json = serde_json::to_string_pretty(&start.plan).unwrap();
        std::fs::write(&path, json + "\n").unwrap();
    }
    let text = std::fs::read_to_string(&path).unwrap();
    let fixture: StepPlan = decode(text.as_bytes(), Some(StepPlan::SCHEMA)).unwrap();
    assert_eq!(
        (fixture.step_index, fixture.swing_legs),
        (start.plan.step_index, start.plan.swing_legs)
    );
    // Clarabel's iterates differ between machines in the last bits only; a planner change moves
    // footholds by millimetres.
    for (k, (a, b)) in numbers(&fixture)
        .iter()
        .zip(numbers(&start.plan))
        .enumerate()
    {
        assert!(
            (a - b).abs() < 1e-6,
            "number {k} of the fixture is {a}, the planner now gives {b}: write the fixture anew \
             (HEXAPOD_WRITE_FIXTURES=1 cargo test -p hexapod-planner --test servo_fixture)"
        );
    }
    // It starts where the servo's tests stand the robot: the standing start's body and feet.
    let first = &fixture.configurations[0];
    assert!((nalgebra::Vector3::from(first.body_m) - start.state.body.position()).norm() < 1e-9);
    for (foot, standing) in first.feet_m.iter().zip(&start.state.feet_m) {
        assert!((nalgebra::Vector3::from(*foot) - standing).norm() < 1e-9);
    }
}
