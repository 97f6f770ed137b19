//! The perception process's policy ([`MappingLoop`]) without Zenoh: depth waits for a robot
//! state, images for their camera's calibration, the ground under six standing feet is filled
//! in, each fused image or cloud is published at once with its own stamp, and the timer keeps
//! the rate up only when they are slower.

use hexapod_model::messages::{Header, RobotState, StepPhase, Time, GROUND_FRAME};
use std::path::Path;

use hexapod_model::camera::CameraMount;
use hexapod_model::config::ConfigSet;
use hexapod_model::{BodyPose, YawPitchRoll};
use hexapod_perception::process::{MappingLoop, Refused};
use hexapod_perception::{DepthRejection, DepthSource};
use hexapod_sim::camera::DepthCamera;
use hexapod_terrain::{Generator, GeneratorParams};
use nalgebra::Vector3;

fn config() -> ConfigSet {
    ConfigSet::load(Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../config"))).unwrap()
}

fn mapping_and_camera() -> (MappingLoop, DepthCamera) {
    let set = config();
    let mount = CameraMount::from_config(&set.robot.camera);
    (
        MappingLoop::new(set.perception.clone(), mount),
        DepthCamera::from_config(&set.sim.camera, &set.robot.camera, 1),
    )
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

/// The robot at `body` in states 0.1 s apart, a tripod swinging (no footprint prior), around a
/// frame at 1.05 s.
fn walking_around_a_frame(mapping: &mut MappingLoop, body: BodyPose) {
    for stamp_ns in [1_000_000_000, 1_100_000_000] {
        mapping
            .on_state(&state(stamp_ns, body, [false; 6]))
            .unwrap();
    }
}

#[test]
fn depth_waits_for_a_state_is_published_at_once_and_the_timer_fills_gaps_only() {
    let (mut mapping, camera) = mapping_and_camera();
    let period_s = mapping.publish_period_s();
    let terrain = GeneratorParams::default()
        .generate(Generator::Flat)
        .unwrap();
    let body = BodyPose::new(Vector3::new(1.0, 0.0, 0.69), YawPitchRoll::default());
    let frame = camera.render(&terrain, &body, 1_050_000_000, 7);
    let image = camera.image(&frame);
    mapping.on_calibration(camera.calibration(&frame)).unwrap();
    // No state yet: the image is dropped, and the timer has no map.
    assert!(matches!(
        mapping.on_depth_image(&image, 0.0),
        Err(Refused::NoStateYet {
            input: DepthSource::Image,
            seq: 7
        })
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
    // The image now: fused and published at once, stamped with the image's time.
    let map = mapping.on_depth_image(&image, 1.0).unwrap();
    assert_eq!(map.0.header.timestamp.as_nanos(), 1_050_000_000);
    assert_eq!(map.0.header.seq, 1);
    // Within a period of it the timer adds nothing; after one it republishes with the data's
    // stamp (not the clock's).
    assert!(mapping.on_tick(1.0 + 0.5 * period_s, 42).is_none());
    let again = mapping.on_tick(1.0 + 1.01 * period_s, 42).unwrap();
    assert_eq!(again.0.header.timestamp.as_nanos(), 1_050_000_000);
    assert_eq!(again.0.header.seq, 2);
    // A cloud of the next frame is fused the same way.
    mapping
        .on_state(&state(1_200_000_000, body, [true; 6]))
        .unwrap();
    let cloud = camera.cloud(&camera.render(&terrain, &body, 1_150_000_000, 8));
    let map = mapping.on_cloud(&cloud, 2.0).unwrap();
    assert_eq!(map.0.header.timestamp.as_nanos(), 1_150_000_000);
    assert_eq!(mapping.published(), 3);
    assert_eq!(mapping.refused, 2);
}

#[test]
fn an_image_waits_for_its_cameras_calibration_and_another_cameras_is_refused() {
    let (mut mapping, camera) = mapping_and_camera();
    let terrain = GeneratorParams::default()
        .generate(Generator::Flat)
        .unwrap();
    let body = BodyPose::new(Vector3::new(1.0, 0.0, 0.69), YawPitchRoll::default());
    walking_around_a_frame(&mut mapping, body);
    let frame = camera.render(&terrain, &body, 1_050_000_000, 3);
    let image = camera.image(&frame);
    fn refused<T>(r: Result<T, Refused>) -> String {
        r.map(|_| ()).unwrap_err().to_string()
    }
    let e = refused(mapping.on_depth_image(&image, 0.0));
    assert!(e.contains("no calibration of camera `depth_camera`"), "{e}");
    // Another camera's calibration does not stand in for this one's.
    let mut other = camera.calibration(&frame);
    other.header.frame_id = "rear_camera".into();
    let e = refused(mapping.on_calibration(other));
    assert!(
        e.contains("`rear_camera`") && e.contains("`depth_camera`"),
        "{e}"
    );
    assert!(matches!(
        mapping.on_depth_image(&image, 0.0),
        Err(Refused::Depth(DepthRejection::NoCalibration { .. }))
    ));
    // A calibration of another size, or with distortion, cannot unproject the image.
    let mut small = camera.calibration(&frame);
    small.width = 160;
    mapping.on_calibration(small).unwrap();
    let e = refused(mapping.on_depth_image(&image, 0.0));
    assert!(e.contains("320 x 240") && e.contains("160 x 240"), "{e}");
    let mut distorted = camera.calibration(&frame);
    distorted.d[0] = 0.05;
    mapping.on_calibration(distorted).unwrap();
    let e = refused(mapping.on_depth_image(&image, 0.0));
    assert!(e.contains("distortion"), "{e}");
    // Twice without its calibration, then the wrong size, then distorted.
    assert_eq!(mapping.mapper().unwrap().counters.depth_uncalibrated, 4);
    // The camera's own: fused.
    mapping.on_calibration(camera.calibration(&frame)).unwrap();
    mapping.on_depth_image(&image, 0.0).unwrap();
    assert_eq!(mapping.refused, 5);
}

#[test]
fn an_image_maps_the_ground_as_the_same_frames_cloud_does() {
    let terrain = GeneratorParams::default()
        .generate(Generator::Stairs)
        .unwrap();
    let body = BodyPose::new(
        Vector3::new(1.6, 0.1, 0.69),
        YawPitchRoll::new(0.2, -0.1, 0.05),
    );
    let mut maps = Vec::new();
    for use_image in [true, false] {
        let (mut mapping, camera) = mapping_and_camera();
        walking_around_a_frame(&mut mapping, body);
        let frame = camera.render(&terrain, &body, 1_050_000_000, 1);
        mapping.on_calibration(camera.calibration(&frame)).unwrap();
        let map = match use_image {
            true => mapping.on_depth_image(&camera.image(&frame), 0.0),
            false => mapping.on_cloud(&camera.cloud(&frame), 0.0),
        };
        maps.push(map.unwrap());
    }
    let heights =
        |i: usize| -> Vec<f32> { maps[i].0.cells(["height"]).unwrap().map(|[h]| h).collect() };
    let (from_image, from_cloud) = (heights(0), heights(1));
    let mut differences_m = Vec::new();
    for (a, b) in from_image.iter().zip(&from_cloud) {
        assert_eq!(a.is_nan(), b.is_nan(), "the same cells observed");
        if !a.is_nan() {
            differences_m.push(f64::from((a - b).abs()));
        }
    }
    differences_m.sort_by(f64::total_cmp);
    let n = differences_m.len();
    let at = |q: f64| differences_m[((n - 1) as f64 * q) as usize];
    println!(
        "{n} cells: |image - cloud| p50 {:.5} m, p99 {:.5} m, max {:.5} m",
        at(0.5),
        at(0.99),
        at(1.0)
    );
    assert!(n > 1000, "{n} cells observed");
    // Most cells differ by the image's rounding to whole millimetres; a cell on a stair's edge
    // may gate its points the other way. Against the true stairs, the two are as accurate.
    assert!(at(0.5) < 5e-4, "median difference {} m", at(0.5));
    let rms_m = |i: usize| {
        let mapped = &maps[i].0;
        let (ox, oy) = mapped.origin_m();
        let (cell_m, columns) = (mapped.cell_size.x, mapped.column_count as usize);
        let squares: Vec<f64> = heights(i)
            .iter()
            .enumerate()
            .filter(|(_, h)| !h.is_nan())
            .map(|(k, h)| {
                let x = ox + ((k % columns) as f64 + 0.5) * cell_m;
                let y = oy + ((k / columns) as f64 + 0.5) * cell_m;
                (f64::from(*h) - terrain.height_at(x, y).unwrap()).powi(2)
            })
            .collect();
        (squares.iter().sum::<f64>() / squares.len() as f64).sqrt()
    };
    let (image_rms_m, cloud_rms_m) = (rms_m(0), rms_m(1));
    assert!(
        (image_rms_m - cloud_rms_m).abs() < 1e-3,
        "rms error from the image {image_rms_m} m, from the cloud {cloud_rms_m} m"
    );
}
