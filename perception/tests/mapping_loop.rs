//! The perception process's policy ([`MappingLoop`]) without Zenoh: clouds wait for a robot
//! state, the ground under six standing feet is filled in, each fused cloud is published at
//! once with its own stamp, and the timer keeps the rate up only when clouds are slower.

use hexapod_model::messages::{Header, RobotState, StepPhase, Time, GROUND_FRAME};
use std::path::Path;

use hexapod_model::config::{load_file, PerceptionConfig, SimConfig};
use hexapod_model::{BodyPose, YawPitchRoll};
use hexapod_perception::process::{MappingLoop, Refused};
use hexapod_sim::camera::DepthCamera;
use hexapod_terrain::{Generator, GeneratorParams};
use nalgebra::Vector3;

fn config(name: &str) -> std::path::PathBuf {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../config")).join(name)
}

fn state(stamp_ns: u64, body: BodyPose, contacts: [bool; 6]) -> RobotState {
    RobotState {
        header: Header::new(Time::from_nanos(stamp_ns), stamp_ns, GROUND_FRAME),
        screws_m: [[0.9, 0.9, 0.9]; 6],
        // Feet at the corners of a 1.2 m x 1.0 m box 0.69 m below the body.
        feet_body_m: [
            [0.6, 0.5, -0.69],
            [0.0, 0.5, -0.69],
            [-0.6, 0.5, -0.69],
            [-0.6, -0.5, -0.69],
            [0.0, -0.5, -0.69],
            [0.6, -0.5, -0.69],
        ],
        contacts,
        body_pose: body,
        step_index: 0,
        phase: StepPhase::Holding,
    }
}

#[test]
fn clouds_wait_for_a_state_are_published_at_once_and_the_timer_fills_gaps_only() {
    let perception: PerceptionConfig = load_file(&config("perception.toml")).unwrap();
    let sim: SimConfig = load_file(&config("sim.toml")).unwrap();
    let mut mapping = MappingLoop::new(perception);
    let period_s = mapping.publish_period_s();
    let camera = DepthCamera::from_config(&sim.camera, 1);
    let terrain = GeneratorParams::default()
        .generate(Generator::Flat)
        .unwrap();
    let body = BodyPose::new(Vector3::new(1.0, 0.0, 0.69), YawPitchRoll::default());
    let cloud = camera.render(&terrain, &body, 1_050_000_000, 7);
    // No state yet: the cloud is dropped, and the timer has no map.
    assert!(matches!(
        mapping.on_cloud(&cloud, 0.0),
        Err(Refused::NoStateYet { seq: 7 })
    ));
    assert!(mapping.on_tick(0.0, 5).is_none());
    // Standing on six feet: the ground under the robot is filled in (the plane through them).
    mapping
        .on_state(&state(1_000_000_000, body, [true; 6]))
        .unwrap();
    let under = mapping.mapper().unwrap().map.cell_at(1.0, 0.0);
    assert!(
        under.is_some_and(|(h, _)| h.abs() < 1e-3),
        "under the body: {under:?}"
    );
    mapping
        .on_state(&state(1_100_000_000, body, [true; 6]))
        .unwrap();
    // An older state is refused.
    assert!(matches!(
        mapping.on_state(&state(900_000_000, body, [true; 6])),
        Err(Refused::StalePose { .. })
    ));
    // The cloud now: fused and published at once, stamped with the cloud's time.
    let map = mapping.on_cloud(&cloud, 1.0).unwrap();
    assert_eq!(map.0.header.timestamp.as_nanos(), 1_050_000_000);
    assert_eq!(map.0.header.seq, 1);
    // Within a period of it the timer adds nothing; after one it republishes with the data's
    // stamp (not the clock's).
    assert!(mapping.on_tick(1.0 + 0.5 * period_s, 42).is_none());
    let again = mapping.on_tick(1.0 + 1.01 * period_s, 42).unwrap();
    assert_eq!(again.0.header.timestamp.as_nanos(), 1_050_000_000);
    assert_eq!(again.0.header.seq, 2);
    assert_eq!(mapping.published(), 2);
    assert_eq!(mapping.refused, 2);
}
