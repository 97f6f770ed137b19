//! Latency from a depth image published to its map published, over Zenoh on loopback, with the
//! `hexapod-perception` process in between; beside it, in the same run, the baseline of the same
//! image published to a second session and decoded there (one hop, no mapping).
//!
//! `cargo bench -p hexapod-perception --bench depth_to_map [-- --images N --width W --height H]`
//! prints the medians and percentiles.

use hexapod_model::camera::Pinhole;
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
use hexapod_node::{decode_sample, MessagePublisher, SessionArgs};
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

fn percentile_ms(sorted: &[Duration], q: f64) -> f64 {
    let k = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[k].as_secs_f64() * 1e3
}

fn report(name: &str, mut samples: Vec<Duration>) -> f64 {
    samples.sort();
    let p50 = percentile_ms(&samples, 0.5);
    println!(
        "{name:<28} n={:<4} p50 {p50:7.2} ms  p90 {:7.2} ms  p99 {:7.2} ms  max {:7.2} ms",
        samples.len(),
        percentile_ms(&samples, 0.9),
        percentile_ms(&samples, 0.99),
        percentile_ms(&samples, 1.0),
    );
    p50
}

fn arg(name: &str, default: u32) -> u32 {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == name)
        .and_then(|k| args.get(k + 1))
        .map(|v| v.parse().expect("a number"))
        .unwrap_or(default)
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() {
    // `cargo bench` passes `--bench`; `cargo test --benches` runs it once, quickly.
    let quick = !std::env::args().any(|a| a == "--bench");
    let images_n = if quick { 3 } else { arg("--images", 100) };
    let hub = HubArgs::loopback()
        .open(&shipped_config())
        .await
        .expect("the hub");
    let endpoint = hub.endpoint().to_string();
    let robot_id = format!("lat{}", std::process::id());
    let session = hub.session;
    let peer = SessionArgs::connecting_to(&endpoint)
        .open(&shipped_config())
        .await
        .expect("second zenoh session");
    let _perception = KillOnDrop(
        Command::new(env!("CARGO_BIN_EXE_hexapod-perception"))
            .args(["--config-dir", shipped_config().to_str().unwrap()])
            .args(["--connect", &endpoint])
            .args(["--robot-id", &robot_id])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("hexapod-perception starts"),
    );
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
    let baseline_key = format!("{}/bench/baseline", keys.topic(Topic::DepthImage));
    let baseline_out = MessagePublisher::<DepthImage>::declare(&session, baseline_key.clone())
        .await
        .unwrap();
    let baseline_in = peer.declare_subscriber(&baseline_key).await.unwrap();

    let set = ConfigSet::load(&shipped_config()).unwrap();
    let mut camera = DepthCamera::from_config(&set.sim.camera, &set.robot.camera, 1);
    let c = &set.sim.camera;
    camera.pinhole = Pinhole::from_fov(
        arg("--width", c.width_px),
        arg("--height", c.height_px),
        c.horizontal_fov_deg.to_radians(),
        c.vertical_fov_deg.to_radians(),
    );
    let terrain = GeneratorParams {
        length_m: 5.0,
        start_m: 1.5,
        ..GeneratorParams::default()
    }
    .generate(Generator::Stairs)
    .unwrap();
    let body = BodyPose::new(Vector3::new(1.0, 0.0, 0.69), YawPitchRoll::default());
    let t0 = 1_000_000_000u64;
    let period_ns = 100_000_000u64;
    let rendered: Vec<(DepthImage, CameraCalibration)> = (0..u64::from(images_n) + 20)
        .map(|k| {
            let frame = camera.render(&terrain, &body, t0 + k * period_ns, k);
            (camera.image(&frame), camera.calibration(&frame))
        })
        .collect();
    println!(
        "depth image {}x{} ({} bytes of pixels), {} images at 10 Hz",
        camera.pinhole.width_px,
        camera.pinhole.height_px,
        rendered[0].0.data.0.len(),
        images_n
    );

    let mut latencies = Vec::new();
    let mut baseline = Vec::new();
    let mut lost = 0;
    let started = Instant::now();
    for (k, (image, calibration)) in rendered.iter().enumerate() {
        let stamp = t0 + k as u64 * period_ns;
        states.put(&state(stamp, body)).await.unwrap();
        states.put(&state(stamp + period_ns, body)).await.unwrap();
        tokio::time::sleep(Duration::from_millis(20)).await;
        calibrations.put(calibration).await.unwrap();
        // Before the process is up, images are lost: warm up until a map comes back, then
        // measure.
        let warm = !latencies.is_empty() || k >= 20;
        let sent = Instant::now();
        images.put(image).await.unwrap();
        let deadline = tokio::time::Instant::now() + Duration::from_millis(1000);
        let mut got = None;
        while let Ok(Ok(sample)) = tokio::time::timeout_at(deadline, maps.recv_async()).await {
            let map: ElevationMap = decode_sample(&sample).expect("a valid map");
            if map.0.header.timestamp.as_nanos() == image.header.timestamp.as_nanos() {
                got = Some(sent.elapsed());
                break;
            }
        }
        match got {
            Some(latency) => latencies.push(latency),
            None if warm => lost += 1,
            None => {}
        }
        // The baseline: the same image, one hop to a second session, decoded.
        let sent = Instant::now();
        baseline_out.put(image).await.unwrap();
        if let Ok(Ok(sample)) =
            tokio::time::timeout(Duration::from_millis(1000), baseline_in.recv_async()).await
        {
            let _: DepthImage = decode_sample(&sample).expect("a valid image");
            baseline.push(sent.elapsed());
        }
        if latencies.len() >= images_n as usize {
            break;
        }
        tokio::time::sleep(Duration::from_millis(60)).await;
        if started.elapsed() > Duration::from_secs(120) {
            break;
        }
    }
    assert!(
        !latencies.is_empty(),
        "no map came back from the perception process"
    );
    let mapped = report("depth image -> map", latencies);
    let hop = report("baseline: image, one hop", baseline);
    println!(
        "ratio {:.1}x the one-hop baseline; {lost} images without a map",
        mapped / hop
    );
    session.close().await.unwrap();
    peer.close().await.unwrap();
}
