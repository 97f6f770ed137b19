//! The `perception` process's I/O: depth (the camera's images and calibration, or clouds, as
//! perception.toml's `[input]` says) and robot states in over Zenoh, the map out, a liveliness
//! token. The policy lives in [`MappingLoop`], the mapping in [`crate::Mapper`].

use std::time::{Duration, Instant};

use anyhow::Result;
use hexapod_model::camera::CameraMount;
use hexapod_model::config::DepthInput;
use hexapod_model::keys::{Process, Topic};
use hexapod_model::messages::{
    CameraCalibration, DepthImage, ElevationMap, PointCloud, RobotState,
};
use hexapod_node::{with_sample, Event, Node, ProcessArgs};
use tracing::{info, warn};

use crate::process::MappingLoop;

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
    node.every(
        Duration::from_secs_f64(mapping.publish_period_s()),
        Input::Publish,
    );
    info!(
        depth = %node.keys.topic(depth_topic),
        map = %node.keys.topic(Topic::ElevationMap),
        "perception started"
    );
    let started = Instant::now();
    loop {
        let event = node.next().await;
        let now_s = started.elapsed().as_secs_f64();
        match event {
            Event::Sample(Input::State, sample) => {
                let result = with_sample(&sample, |state: RobotState| mapping.on_state(&state));
                if let Err(e) = result {
                    warn!(count = mapping.refused, "robot state refused: {e}");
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
                let result = with_sample(&sample, |image: DepthImage| {
                    mapping.on_depth_image(&image, now_s)
                });
                match result {
                    Ok(map) => publisher.put(&map).await?,
                    Err(e) => warn!(
                        count = mapping.refused,
                        counters = ?mapping.mapper().map(|m| m.counters),
                        "depth image refused: {e}"
                    ),
                }
            }
            Event::Sample(Input::Cloud, sample) => {
                let result =
                    with_sample(&sample, |cloud: PointCloud| mapping.on_cloud(&cloud, now_s));
                match result {
                    Ok(map) => publisher.put(&map).await?,
                    Err(e) => warn!(
                        count = mapping.refused,
                        counters = ?mapping.mapper().map(|m| m.counters),
                        "cloud refused: {e}"
                    ),
                }
            }
            Event::Tick(_) => {
                if let Some(map) = mapping.on_tick(now_s, clock.now_ns()) {
                    publisher.put(&map).await?;
                }
            }
            Event::Stop => break,
            Event::Sample(Input::Publish, _) | Event::Query(..) | Event::Local(()) => {}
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
