//! The `perception` process's I/O: clouds and robot states in over Zenoh, the map out, a
//! liveliness token. The policy lives in [`MappingLoop`], the mapping in [`crate::Mapper`].

use std::time::{Duration, Instant};

use anyhow::Result;
use hexapod_model::keys::{Process, Topic};
use hexapod_model::messages::{ElevationMap, PointCloud, RobotState};
use hexapod_node::{with_sample, Event, Node, ProcessArgs};
use tracing::{info, warn};

use crate::process::MappingLoop;

/// Command-line arguments of the perception process.
#[derive(Debug, clap::Parser)]
#[command(
    name = "hexapod-perception",
    about = "Elevation mapping from depth clouds"
)]
pub struct Args {
    #[command(flatten)]
    pub process: ProcessArgs,
}

#[derive(Debug, Clone, Copy)]
enum Input {
    State,
    Cloud,
    Publish,
}

/// Run until SIGINT or SIGTERM.
pub async fn run(args: Args) -> Result<()> {
    let mut node = Node::<Input>::init(&args.process, Process::Perception).await?;
    // Stamps on the simulated clock when sim.toml scales it (the clouds and poses do).
    let clock = hexapod_node::clock::Clock::of_sim(&node.set.sim);
    node.subscribe(Topic::RobotState, Input::State).await?;
    node.subscribe(Topic::DepthPoints, Input::Cloud).await?;
    let publisher = node.publisher::<ElevationMap>(Topic::ElevationMap).await?;
    let mut mapping = MappingLoop::new(node.set.perception.clone());
    node.every(
        Duration::from_secs_f64(mapping.publish_period_s()),
        Input::Publish,
    );
    info!(
        cloud = %node.keys.topic(Topic::DepthPoints),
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
