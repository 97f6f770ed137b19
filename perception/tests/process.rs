//! Cross-process: the `hexapod-perception` binary turns a depth image and its calibration
//! published over Zenoh into a map on the map key.

use hexapod_model::messages::{
    CameraCalibration, DepthImage, ElevationMap, Header, RobotState, StepPhase, Time, GROUND_FRAME,
};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use hexapod_model::config::ConfigSet;
use hexapod_model::keys::{Keys, Topic};
use hexapod_model::{BodyPose, YawPitchRoll};
use hexapod_node::hub::HubArgs;
use hexapod_node::testing::{shipped_config, KillOnDrop};
use hexapod_node::{decode_sample, MessagePublisher};
use hexapod_sim::DepthCamera;
use hexapod_terrain::{Generator, GeneratorParams};
use nalgebra::Vector3;

fn state(stamp_ns: u64, body: BodyPose) -> RobotState {
    RobotState {
        header: Header::new(Time::from_nanos(stamp_ns), stamp_ns, GROUND_FRAME),
        screws_m: [[0.9, 0.9, 0.9]; 6],
        feet_body_m: [[0.0, 0.0, -0.69]; 6],
        contacts: [true; 6],
        body_pose: body,
        step_index: 0,
        phase: StepPhase::Holding,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_depth_image_published_over_zenoh_comes_back_as_a_map() {
    let hub = HubArgs::loopback().open(&shipped_config()).await.unwrap();
    let endpoint = hub.endpoint().to_string();
    let robot_id = format!("xp{}", std::process::id());
    let session = hub.session;
    let child = Command::new(env!("CARGO_BIN_EXE_hexapod-perception"))
        .args(["--config-dir", shipped_config().to_str().unwrap()])
        .args(["--connect", &endpoint, "--robot-id", &robot_id])
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let _child = KillOnDrop(child);

    let keys = Keys::new(&robot_id).unwrap();
    let maps = session
        .declare_subscriber(keys.topic(Topic::ElevationMap))
        .await
        .unwrap();
    let images = MessagePublisher::<DepthImage>::declare(&session, keys.topic(Topic::DepthImage))
        .await
        .unwrap();
    let calibrations = MessagePublisher::<CameraCalibration>::declare(
        &session,
        keys.topic(Topic::DepthCalibration),
    )
    .await
    .unwrap();
    let states = MessagePublisher::<RobotState>::declare(&session, keys.topic(Topic::RobotState))
        .await
        .unwrap();

    let set = ConfigSet::load(&shipped_config()).unwrap();
    let camera = DepthCamera::from_config(&set.sim.camera, &set.robot.camera, 1);
    let terrain = GeneratorParams {
        length_m: 5.0,
        start_m: 1.5,
        ..GeneratorParams::default()
    }
    .generate(Generator::Stairs)
    .unwrap();
    let body = BodyPose::new(Vector3::new(1.0, 0.0, 0.69), YawPitchRoll::default());

    let started = Instant::now();
    let mut k = 0u64;
    let map = loop {
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "no map with data within 30 s"
        );
        // Two poses around the image's timestamp, then its calibration and the image.
        let t0 = 1_000_000_000 + k * 200_000_000;
        states.put(&state(t0, body)).await.unwrap();
        states.put(&state(t0 + 100_000_000, body)).await.unwrap();
        tokio::time::sleep(Duration::from_millis(20)).await;
        let frame = camera.render(&terrain, &body, t0 + 50_000_000, k);
        calibrations.put(&camera.calibration(&frame)).await.unwrap();
        images.put(&camera.image(&frame)).await.unwrap();
        k += 1;
        // Drain every map that arrived (the node publishes per image and on its timer), so a
        // slow reader does not fall behind and keep sending images.
        let deadline = tokio::time::Instant::now() + Duration::from_millis(300);
        let mut found = None;
        while let Ok(Ok(sample)) = tokio::time::timeout_at(deadline, maps.recv_async()).await {
            let map: ElevationMap = decode_sample(&sample).unwrap();
            let observed = map
                .0
                .data
                .0
                .chunks_exact(8)
                .filter(|c| !f32::from_le_bytes(c[0..4].try_into().unwrap()).is_nan())
                .count();
            if observed > 300 {
                found = Some(map);
                break;
            }
        }
        if let Some(map) = found {
            break map;
        }
    };
    assert_eq!(map.0.header.frame_id, "ground");
    // perception.toml: 4 m at 0.025 m.
    assert_eq!(map.0.column_count, 160);
    let n = map.0.column_count as usize;
    // Observed cells carry the true stair heights. Riser-facing edge cells can take the riser's
    // height, so the bound is on the bulk: median error under 1 cm, 80% within 3 cm.
    let (ox, oy) = (map.0.pose.position.x, map.0.pose.position.y);
    let cell = map.0.cell_size.x;
    let mut errors: Vec<f64> = Vec::new();
    for (k, c) in map.0.data.0.chunks_exact(8).enumerate() {
        let h = f32::from_le_bytes(c[0..4].try_into().unwrap());
        if h.is_nan() {
            continue;
        }
        let (col, row) = (k % n, k / n);
        let (x, y) = (
            ox + (col as f64 + 0.5) * cell,
            oy + (row as f64 + 0.5) * cell,
        );
        errors.push((f64::from(h) - terrain.height_at(x, y).unwrap()).abs());
    }
    errors.sort_by(f64::total_cmp);
    let median = errors[errors.len() / 2];
    let within = errors.iter().filter(|e| **e < 0.03).count() as f64 / errors.len() as f64;
    assert!(
        median < 0.01 && within > 0.8,
        "median {median} m, {within} within 3 cm"
    );
    session.close().await.unwrap();
}
