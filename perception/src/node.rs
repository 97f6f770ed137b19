//! The `perception` process's I/O: depth (the camera's images and calibration, or clouds, as
//! perception.toml's `[input]` says) and robot states in over Zenoh, the map out, a liveliness
//! token. The policy lives in [`MappingLoop`], the mapping in [`crate::Mapper`].

use std::time::{Duration, Instant};

use anyhow::Result;
use hexapod_model::camera::CameraMount;
use hexapod_model::config::DepthInput;
use hexapod_model::keys::{Process, Topic};
use hexapod_model::messages::{
    self, CameraCalibration, ElevationMap, PerceptionStatus, RobotState,
};
use hexapod_node::clock::Clock;
use hexapod_node::{
    decode_sample, encoding_of, put_wall_ns, with_sample, Event, MessagePublisher, Node,
    ProcessArgs,
};
use tracing::{info, warn};

use crate::process::{Arrival, Fused, MappingLoop, Refused, POSE_WAIT_MAX_S};

/// How often the status goes out.
const STATUS_PERIOD_S: f64 = 1.0;

/// Command-line arguments of the perception process.
#[derive(Debug, clap::Parser)]
#[command(
    name = "hexapod-perception",
    about = "Elevation mapping from depth images or clouds"
)]
pub struct Args {
    #[command(flatten)]
    pub process: ProcessArgs,
}

#[derive(Debug, Clone, Copy)]
enum Input {
    State,
    Calibration,
    Image,
    Cloud,
    Publish,
}

/// Run until SIGINT or SIGTERM.
pub async fn run(args: Args) -> Result<()> {
    let mut node = Node::<Input>::init(&args.process, Process::Perception).await?;
    // Stamps on the simulated clock when sim.toml scales it (the clouds and poses do).
    let clock = hexapod_node::clock::Clock::of_sim(&node.set.sim);
    node.subscribe(Topic::RobotState, Input::State).await?;
    let depth_topic = match node.set.perception.input.depth {
        DepthInput::Image => {
            node.subscribe(Topic::DepthCalibration, Input::Calibration)
                .await?;
            node.subscribe(Topic::DepthImage, Input::Image).await?;
            Topic::DepthImage
        }
        DepthInput::Points => {
            node.subscribe(Topic::DepthPoints, Input::Cloud).await?;
            Topic::DepthPoints
        }
    };
    let publisher = node.publisher::<ElevationMap>(Topic::ElevationMap).await?;
    let mut mapping = MappingLoop::new(
        node.set.perception.clone(),
        CameraMount::from_config(&node.set.robot.camera),
    );
    let status_out = node
        .publisher::<PerceptionStatus>(Topic::PerceptionStatus)
        .await?;
    node.answer(Topic::PerceptionStatus, Input::Publish).await?;
    // The timer publishes maps when depth is slower than their rate, and lets a held frame
    // go when no state comes for it.
    let tick_s = mapping.publish_period_s().min(POSE_WAIT_MAX_S / 4.0);
    node.every(Duration::from_secs_f64(tick_s), Input::Publish);
    info!(
        depth = %node.keys.topic(depth_topic),
        map = %node.keys.topic(Topic::ElevationMap),
        "perception started"
    );
    let started = Instant::now();
    let mut status_due_s = 0.0;
    loop {
        let event = node.next().await;
        let now_s = started.elapsed().as_secs_f64();
        match event {
            Event::Sample(Input::State, sample) => {
                let result = with_sample(&sample, |state: RobotState| mapping.on_state(&state));
                if let Err(e) = result {
                    warn!(count = mapping.refused, "robot state refused: {e}");
                }
                let released = timed(|| mapping.release_held(now_s));
                if let (Some(result), fuse_ms) = released {
                    publish(&mut mapping, &publisher, &clock, result.map(Some), fuse_ms).await?;
                }
            }
            Event::Sample(Input::Calibration, sample) => {
                let result = with_sample(&sample, |calibration: CameraCalibration| {
                    mapping.on_calibration(calibration)
                });
                if let Err(e) = result {
                    warn!(count = mapping.refused, "calibration refused: {e}");
                }
            }
            Event::Sample(Input::Image, sample) => {
                let take = |m: &mut MappingLoop, image, arrival, now_s| {
                    m.on_depth_image(image, arrival, now_s)
                };
                on_depth(&mut mapping, &publisher, &clock, &sample, now_s, take).await?;
            }
            Event::Sample(Input::Cloud, sample) => {
                let take =
                    |m: &mut MappingLoop, cloud, arrival, now_s| m.on_cloud(cloud, arrival, now_s);
                on_depth(&mut mapping, &publisher, &clock, &sample, now_s, take).await?;
            }
            Event::Tick(_) => {
                if let (Some(result), fuse_ms) = timed(|| mapping.release_held(now_s)) {
                    publish(&mut mapping, &publisher, &clock, result.map(Some), fuse_ms).await?;
                }
                if let Some(map) = mapping.on_tick(now_s, clock.now_ns()) {
                    publisher.put(&map).await?;
                }
                if now_s >= status_due_s {
                    status_due_s = now_s + STATUS_PERIOD_S;
                    status_out.put(&mapping.status(clock.now_ns())).await?;
                }
            }
            Event::Query(_, query) => {
                let status = mapping.status(clock.now_ns());
                let reply = query
                    .reply(query.key_expr().clone(), messages::encode(&status))
                    .encoding(encoding_of::<PerceptionStatus>())
                    .await;
                if let Err(e) = reply {
                    warn!("query reply failed: {e}");
                }
            }
            Event::Stop => break,
            Event::Sample(Input::Publish, _) | Event::Local(()) => {}
        }
    }
    info!(
        published = mapping.published(),
        refused = mapping.refused,
        "perception stopping"
    );
    node.close().await?;
    Ok(())
}

/// `f`'s result and how long it took, milliseconds.
fn timed<R>(f: impl FnOnce() -> R) -> (R, f64) {
    let start = Instant::now();
    let result = f();
    (result, start.elapsed().as_secs_f64() * 1e3)
}

/// A depth sample (an image or a cloud) at `now_s`: decoded, its times as it came taken (on
/// the stamps' clock), given to the loop by `take`, and its map out; a refusal counted.
async fn on_depth<T: messages::Message>(
    mapping: &mut MappingLoop,
    publisher: &MessagePublisher<ElevationMap>,
    clock: &Clock,
    sample: &zenoh::sample::Sample,
    now_s: f64,
    take: impl FnOnce(&mut MappingLoop, T, Arrival, f64) -> Result<Option<Fused>, Refused>,
) -> Result<()> {
    let arrived_ns = clock.now_ns();
    let (decoded, decode_ms) = timed(|| decode_sample::<T>(sample));
    let arrival = Arrival {
        put_ns: put_wall_ns(sample).map(|wall_ns| clock.at(wall_ns)),
        arrived_ns,
        decode_ms,
    };
    match decoded {
        Ok(input) => {
            let (result, fuse_ms) = timed(|| take(mapping, input, arrival, now_s));
            publish(mapping, publisher, clock, result, fuse_ms).await
        }
        Err(e) => {
            mapping.refused += 1;
            warn!(count = mapping.refused, "{} refused: {e}", T::SCHEMA);
            Ok(())
        }
    }
}

/// A fused input's map out, and its times into the status; a refusal logged.
async fn publish(
    mapping: &mut MappingLoop,
    publisher: &MessagePublisher<ElevationMap>,
    clock: &Clock,
    result: Result<Option<Fused>, Refused>,
    fuse_ms: f64,
) -> Result<()> {
    match result {
        Ok(Some(fused)) => {
            let start = Instant::now();
            publisher.put(&fused.map).await?;
            let publish_ms = start.elapsed().as_secs_f64() * 1e3;
            let stamp_ns = fused.map.0.header.timestamp.as_nanos();
            let exposure_to_map_ms = (clock.now_ns() as f64 - stamp_ns as f64) / 1e6;
            mapping.record(&fused, fuse_ms, publish_ms, exposure_to_map_ms);
        }
        Ok(None) => {}
        Err(e) => warn!(
            count = mapping.refused,
            counters = ?mapping.mapper().map(|m| m.counters),
            "depth refused: {e}"
        ),
    }
    Ok(())
}
