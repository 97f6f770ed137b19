//! The perception process's policy ([`MappingLoop`]) without Zenoh: depth waits for a robot
//! state, images for their camera's calibration, the ground under six standing feet is filled
//! in, each fused image or cloud is published at once with its own stamp, and the timer keeps
//! the rate up only when they are slower.

use hexapod_model::messages::{Header, RobotState, StepPhase, Time, GROUND_FRAME};
use std::path::Path;

use hexapod_model::camera::CameraMount;
use hexapod_model::config::ConfigSet;
use hexapod_model::messages::{DepthImage, ElevationMap, PointCloud};
use hexapod_model::{BodyPose, YawPitchRoll};
use hexapod_perception::process::{Arrival, MappingLoop, Refused, POSE_WAIT_MAX_S};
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

/// An image fused at once (not held for a pose), and its map.
fn image_in(
    mapping: &mut MappingLoop,
    image: &DepthImage,
    now_s: f64,
) -> Result<ElevationMap, Refused> {
    mapping
        .on_depth_image(image.clone(), Arrival::default(), now_s)
        .map(|fused| fused.expect("fused at once, not held").map)
}

fn cloud_in(
    mapping: &mut MappingLoop,
    cloud: &PointCloud,
    now_s: f64,
) -> Result<ElevationMap, Refused> {
    mapping
        .on_cloud(cloud.clone(), Arrival::default(), now_s)
        .map(|fused| fused.expect("fused at once, not held").map)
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
        image_in(&mut mapping, &image, 0.0),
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
    let map = image_in(&mut mapping, &image, 1.0).unwrap();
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
    let map = cloud_in(&mut mapping, &cloud, 2.0).unwrap();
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
    let e = refused(image_in(&mut mapping, &image, 0.0));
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
        image_in(&mut mapping, &image, 0.0),
        Err(Refused::Depth(DepthRejection::NoCalibration { .. }))
    ));
    // A calibration of another size, or with distortion, cannot unproject the image.
    let mut small = camera.calibration(&frame);
    small.width = 160;
    mapping.on_calibration(small).unwrap();
    let e = refused(image_in(&mut mapping, &image, 0.0));
    assert!(e.contains("320 x 240") && e.contains("160 x 240"), "{e}");
    let mut distorted = camera.calibration(&frame);
    distorted.d[0] = 0.05;
    mapping.on_calibration(distorted).unwrap();
    let e = refused(image_in(&mut mapping, &image, 0.0));
    assert!(e.contains("distortion"), "{e}");
    // Twice without its calibration, then the wrong size, then distorted.
    assert_eq!(mapping.mapper().unwrap().counters.depth_uncalibrated, 4);
    // The camera's own: fused.
    mapping.on_calibration(camera.calibration(&frame)).unwrap();
    image_in(&mut mapping, &image, 0.0).unwrap();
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
            true => image_in(&mut mapping, &camera.image(&frame), 0.0),
            false => cloud_in(&mut mapping, &camera.cloud(&frame), 0.0),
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

#[test]
fn a_frame_exposed_after_the_newest_state_waits_for_the_next_and_is_placed_between_them() {
    let terrain = GeneratorParams::default()
        .generate(Generator::Stairs)
        .unwrap();
    let at = |x: f64| BodyPose::new(Vector3::new(x, 0.0, 0.69), YawPitchRoll::new(0.1, 0.0, 0.0));
    let (mut mapping, camera) = mapping_and_camera();
    for (stamp_ns, x) in [(1_000_000_000, 1.4), (1_100_000_000, 1.5)] {
        mapping
            .on_state(&state(stamp_ns, at(x), [false; 6]))
            .unwrap();
    }
    // Exposed at 1.15 s, the body then at 1.55 m, between the states at 1.1 s and 1.2 s.
    let frame = camera.render(&terrain, &at(1.55), 1_150_000_000, 4);
    mapping.on_calibration(camera.calibration(&frame)).unwrap();
    let image = camera.image(&frame);
    let arrival = Arrival {
        put_ns: Some(1_152_000_000),
        arrived_ns: 1_153_000_000,
        decode_ms: 0.01,
    };
    assert!(mapping
        .on_depth_image(image.clone(), arrival, 10.0)
        .unwrap()
        .is_none());
    assert!(
        mapping.release_held(10.001).is_none(),
        "released before a state covers it"
    );
    mapping
        .on_state(&state(1_200_000_000, at(1.6), [false; 6]))
        .unwrap();
    let fused = mapping.release_held(10.005).unwrap().unwrap();
    assert_eq!(fused.map.0.header.timestamp.as_nanos(), 1_150_000_000);
    assert!(
        (fused.pose_wait_ms - 5.0).abs() < 1e-6,
        "{}",
        fused.pose_wait_ms
    );
    mapping.record(&fused, 1.0, 0.5, 9.0);
    let status = mapping.status(1_210_000_000);
    assert_eq!((status.inputs_fused, status.inputs_held_for_pose), (1, 1));
    assert!(
        (status.camera_ms.p50 - 2.0).abs() < 1e-9 && (status.transport_ms.p50 - 1.0).abs() < 1e-9
    );
    assert_eq!(
        (status.fuse_ms.p50, status.exposure_to_map_ms.max),
        (1.0, 9.0)
    );

    // The same frame fused where a state stands at its exposure, at the pose interpolated.
    let (mut exact, _) = mapping_and_camera();
    exact
        .on_state(&state(1_100_000_000, at(1.5), [false; 6]))
        .unwrap();
    exact
        .on_state(&state(1_150_000_000, at(1.55), [false; 6]))
        .unwrap();
    exact.on_calibration(camera.calibration(&frame)).unwrap();
    let expected = image_in(&mut exact, &image, 0.0).unwrap();
    let heights =
        |m: &ElevationMap| -> Vec<f32> { m.0.cells(["height"]).unwrap().map(|[h]| h).collect() };
    let (held, direct) = (heights(&fused.map), heights(&expected));
    assert_eq!(held.len(), direct.len());
    let observed = held.iter().filter(|h| !h.is_nan()).count();
    assert!(observed > 1000, "{observed} cells observed");
    for (a, b) in held.iter().zip(&direct) {
        assert!(
            a.is_nan() && b.is_nan() || (a - b).abs() < 1e-4,
            "{a} vs {b}"
        );
    }

    // A newer frame while one waits: the older is dropped, named.
    let later =
        |seq: u64, stamp_ns: u64| camera.image(&camera.render(&terrain, &at(1.65), stamp_ns, seq));
    assert!(mapping
        .on_depth_image(later(5, 1_250_000_000), Arrival::default(), 11.0)
        .unwrap()
        .is_none());
    let e = mapping
        .on_depth_image(later(6, 1_260_000_000), Arrival::default(), 11.01)
        .unwrap_err();
    assert!(
        matches!(e, Refused::Superseded { seq: 5, by: 6, .. }),
        "{e}"
    );
    // No state for it in time: refused, saying how long it waited.
    assert!(mapping
        .release_held(11.01 + 0.5 * POSE_WAIT_MAX_S)
        .is_none());
    let e = mapping
        .release_held(11.01 + 1.001 * POSE_WAIT_MAX_S)
        .unwrap()
        .unwrap_err();
    assert!(matches!(e, Refused::NoPoseInTime { seq: 6, .. }), "{e}");
    assert!(e.to_string().contains("within 100 ms"), "{e}");
    assert_eq!(mapping.refused, 2);
    assert!(mapping.release_held(12.0).is_none(), "nothing left held");
}
