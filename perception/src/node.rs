//! The `perception` process's I/O: clouds and robot states in over Zenoh, the map out at the
//! configured rate, a liveliness token. All the logic lives in [`Mapper`].

use std::time::Duration;

use anyhow::{Context, Result};
use hexapod_model::config::{ConfigArgs, ConfigSet};
use hexapod_model::keys::{Keys, Process, Topic};
use hexapod_model::messages::{self, PointCloud, RobotState};

/// How far around the standing feet the footprint prior reaches: the foothold search box and
/// the concave-corner box behind a rear foot (Table I).
const FOOTPRINT_MARGIN_M: f64 = 0.3;
/// Its variance: a centimetre, well inside the planner's limit.
const FOOTPRINT_VARIANCE_M2: f32 = 1e-4;
use hexapod_node::{declare_alive, decode_sample, JsonPublisher, SessionArgs};
use tracing::{info, warn};

use crate::ingest::Mapper;

/// Command-line arguments of the perception process.
#[derive(Debug, clap::Parser)]
#[command(
    name = "hexapod-perception",
    about = "Elevation mapping from depth clouds"
)]
pub struct Args {
    #[command(flatten)]
    pub config: ConfigArgs,
    #[command(flatten)]
    pub session: SessionArgs,
    /// Robot id in the key expressions [default: robot.toml's id].
    #[arg(long)]
    pub robot_id: Option<String>,
}

/// Run until SIGINT or SIGTERM.
pub async fn run(args: Args) -> Result<()> {
    let set = ConfigSet::load(&args.config.config_dir).map_err(anyhow::Error::new)?;
    // Stamps on the simulated clock when sim.toml scales it (the clouds and poses do).
    let clock = hexapod_node::clock::Clock::of_sim(&set.sim);
    let keys = Keys::new(args.robot_id.as_deref().unwrap_or(&set.robot.id))?;
    let session = args.session.open(&set.dir).await?;
    info!(
        cloud = %keys.topic(Topic::DepthPoints),
        map = %keys.topic(Topic::ElevationMap),
        "perception started"
    );
    let _alive = declare_alive(&session, &keys, Process::Perception).await?;
    let clouds = session
        .declare_subscriber(keys.topic(Topic::DepthPoints))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let states = session
        .declare_subscriber(keys.topic(Topic::RobotState))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let publisher =
        JsonPublisher::<messages::ElevationMap>::declare(&session, keys.topic(Topic::ElevationMap))
            .await?;

    let mut mapper: Option<Mapper> = None;
    let mut stale_poses = 0u64;
    let period = Duration::from_secs_f64(1.0 / set.perception.map.publish_hz);
    let mut tick = tokio::time::interval(period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut seq = 0u64;
    // The map's timestamp is its newest fused cloud's (the data's time); None before any.
    let mut data_stamp_ns: Option<u64> = None;
    let mut last_publish = tokio::time::Instant::now();
    let mut rejected_clouds = 0u64;
    let mut bad_states = 0u64;
    let mut terminate = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .context("SIGTERM handler")?;
    loop {
        tokio::select! {
            sample = states.recv_async() => {
                let Ok(sample) = sample else { break };
                match decode_sample::<RobotState>(&sample) {
                    Ok(state) => {
                        let stamp = state.timestamp.as_nanos();
                        let mapper = mapper.get_or_insert_with(|| {
                            let p = state.body_pose.position_m;
                            Mapper::from_config(&set.perception, p[0], p[1])
                        });
                        if !mapper.poses.push(stamp, state.body_pose) {
                            stale_poses += 1;
                            warn!(count = stale_poses, stamp, "robot state out of order or not finite");
                        } else if state.contacts == [true; 6] {
                            // Standing: the ground under the robot, which the camera cannot
                            // see, is where its feet are.
                            let feet: Vec<nalgebra::Vector3<f64>> = state
                                .feet_body_m
                                .iter()
                                .map(|f| state.body_pose.body_to_ground(&nalgebra::Vector3::from(*f)))
                                .collect();
                            mapper.map.fill_footprint(
                                &feet,
                                FOOTPRINT_MARGIN_M,
                                FOOTPRINT_VARIANCE_M2,
                                stamp,
                            );
                        }
                    }
                    Err(e) => {
                        bad_states += 1;
                        warn!(count = bad_states, "robot state refused: {e}");
                    }
                }
            }
            sample = clouds.recv_async() => {
                let Ok(sample) = sample else { break };
                let Some(mapper) = mapper.as_mut() else {
                    rejected_clouds += 1;
                    warn!(count = rejected_clouds, "cloud dropped: no robot state yet");
                    continue;
                };
                let result = decode_sample::<PointCloud>(&sample)
                    .map_err(|e| e.to_string())
                    .and_then(|cloud| {
                        mapper.fuse_cloud(&cloud).map_err(|e| e.to_string())?;
                        Ok(cloud.timestamp.as_nanos())
                    });
                match result {
                    Ok(stamp) => {
                        // Publish at once: the planner gets each cloud's terrain without waiting.
                        data_stamp_ns = Some(data_stamp_ns.map_or(stamp, |s| s.max(stamp)));
                        seq += 1;
                        publisher.put(&mapper.map.to_message(stamp, seq)).await?;
                        last_publish = tokio::time::Instant::now();
                    }
                    Err(e) => {
                        rejected_clouds += 1;
                        warn!(count = rejected_clouds, counters = ?mapper.counters, "cloud refused: {e}");
                    }
                }
            }
            _ = tick.tick() => {
                // Keep the rate up when clouds are slower than `publish_hz`.
                if let Some(mapper) = &mapper {
                    if last_publish.elapsed() >= period {
                        seq += 1;
                        let stamp = data_stamp_ns.unwrap_or_else(|| clock.now_ns());
                        publisher.put(&mapper.map.to_message(stamp, seq)).await?;
                        last_publish = tokio::time::Instant::now();
                    }
                }
            }
            _ = tokio::signal::ctrl_c() => break,
            _ = terminate.recv() => break,
        }
    }
    info!(published = seq, rejected_clouds, "perception stopping");
    session.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(())
}
