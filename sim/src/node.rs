//! The `hexapod-sim` process: the robot's hardware and world. It hosts the 18 simulated drives
//! on the CAN buses of robot.toml (SocketCAN or the Zenoh virtual bus, as asked; never one for
//! the other), moves the quasi-static robot by the drives' screw lengths, gives each drive the
//! load its screw carries, and publishes what the robot's sensors would: the depth camera's
//! images and calibration (`sensors/depth/image`, `sensors/depth/calibration`, 10 Hz; the same
//! frames as clouds on `sensors/depth/points` when sim.toml asks), the IMU orientation
//! (`sensors/imu`, 100 Hz), and the ground truth with the world's own checks (`sim/truth`,
//! 50 Hz).

use hexapod_model::messages::{CameraCalibration, DepthImage, Imu, PointCloud, SimTruth};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use clap::Parser;
use hexapod_bridge::canopen::NodeId;
use hexapod_bridge::simdrive::{DriveSettings, SimDrive};
use hexapod_bridge::transport::CanBuses;
use hexapod_model::config::ConfigSet;
use hexapod_model::keys::{Process, Topic};
use hexapod_model::{LegId, RobotModel};
use hexapod_node::clock::Clock;
use hexapod_node::process::TransportChoice;
use hexapod_node::{Event, LocalSender, Node, ProcessArgs};
use tracing::{debug, error, info, warn};

use crate::camera::DepthCamera;
use crate::plant::{BusDrives, Plant};
use crate::sensors::{FrameRequest, Sensors};
use crate::truth::TrueRobot;
use crate::world::World;

#[derive(Debug, Parser)]
#[command(
    name = "hexapod-sim",
    about = "The simulated robot: drives, world and sensors"
)]
pub struct Args {
    #[command(flatten)]
    pub process: ProcessArgs,
    /// Terrain: flat | stairs | obstacles | rough | slope | FILE.asc [default: sim.toml's].
    #[arg(long)]
    pub terrain: Option<String>,
    /// Standing start X,Y,YAW (metres, metres, degrees) [default: 1 m in from the terrain's
    /// low-x edge, centred in y, facing +x].
    #[arg(long, allow_hyphen_values = true)]
    pub start: Option<String>,
    #[arg(long, value_enum, default_value = "virtual")]
    pub transport: TransportChoice,
    /// Run the drive loop (the simulated drives' own timing, which real drives keep in
    /// hardware) under SCHED_FIFO at this priority (1-99), where permitted.
    #[arg(long, value_parser = clap::value_parser!(i32).range(1..=99))]
    pub rt_priority: Option<i32>,
}

/// The camera thread's nice value: below the drive loop's.
const CAMERA_NICE: i32 = 10;

/// Messages from the simulation thread to the publishers.
enum Outgoing {
    Imu(Imu),
    Camera(Box<CameraFrame>),
    Truth(Box<SimTruth>),
    /// The simulation thread has ended.
    Ended,
}

/// One depth frame as the camera sends it.
struct CameraFrame {
    image: DepthImage,
    calibration: CameraCalibration,
    /// The same frame as a cloud, when sim.toml asks for it.
    cloud: Option<PointCloud>,
}

/// The standing start: `X,Y,YAW` (metres, metres, degrees) when given, else 1 m in from the
/// terrain's low-x edge, centred in y, facing +x. Yaw in radians.
pub fn start_pose(
    text: Option<&str>,
    terrain: &hexapod_terrain::HeightField,
) -> Result<(f64, f64, f64)> {
    let Some(text) = text else {
        let (x0, _, y0, y1) = terrain.extent_m();
        return Ok((x0 + 1.0, (y0 + y1) / 2.0, 0.0));
    };
    let [x, y, yaw_deg] = hexapod_node::process::parse_numbers::<3>(text, "X,Y,YAW")
        .map_err(|e| anyhow::anyhow!("--start: {e}"))?;
    Ok((x, y, yaw_deg.to_radians()))
}

pub fn main(args: Args) -> Result<()> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let mut node = runtime.block_on(Node::<(), Outgoing>::init(&args.process, Process::Sim))?;
    let (set, session, keys) = (node.set.clone(), node.session.clone(), node.keys.clone());
    let model = RobotModel::from_config(&set.robot).context("robot model")?;
    let terrain_spec = args.terrain.clone().unwrap_or(set.sim.terrain.kind.clone());
    let terrain = hexapod_terrain::named_or_file(
        &terrain_spec,
        set.sim.terrain.seed,
        &hexapod_terrain::AscLimits::configured(set.sim.terrain.max_cells),
    )?;
    let (x, y, yaw) = start_pose(args.start.as_deref(), &terrain)?;

    // The drives, at the RCMKM standstill, on their buses.
    let standstill = model.screws_from_leg(&model.rcmkm_leg_m)?;
    let c = &set.robot;
    let mut interfaces: Vec<String> = Vec::new();
    let mut drives: Vec<BusDrives> = Vec::new();
    for leg in LegId::all() {
        let hip = &c.legs[leg.index()];
        let k = match interfaces.iter().position(|i| *i == hip.can_interface) {
            Some(k) => k,
            None => {
                interfaces.push(hip.can_interface.clone());
                drives.push(Vec::new());
                interfaces.len() - 1
            }
        };
        for (s, n) in hip.node_ids.iter().enumerate() {
            let drive = SimDrive::new(DriveSettings::of_robot(c, NodeId::new(*n)?, standstill[s]));
            drives[k].push((drive, leg.index(), s));
        }
    }
    let buses = args
        .transport
        .open_buses(Some(&session), &keys, &interfaces)
        .with_context(|| args.transport.naming(&interfaces))?;
    let robot = TrueRobot::of(&model, &set)?;
    info!(truth = ?robot.summary(), "sim: the true robot");
    let world = World::on_stand(
        robot,
        terrain,
        x,
        y,
        yaw,
        &[standstill; 6],
        set.sim.stand.clearance_m,
    )
    .context("placing the robot on its stand at its start")?;
    let plant = Plant::new(drives, world, 1.0 / set.robot.drives.cycle_hz);
    info!(
        terrain = %terrain_spec,
        x, y, yaw_deg = yaw.to_degrees(),
        transport = %buses.kind(),
        buses = interfaces.len(),
        "sim: robot on its stand"
    );

    let stop = Arc::new(AtomicBool::new(false));
    let out_tx = node.local();
    let camera = DepthCamera::from_config(&set.sim.camera, &set.robot.camera, set.sim.terrain.seed);
    let loop_set = set.clone();
    let loop_stop = stop.clone();
    let rt_priority = args.rt_priority;
    let sim = std::thread::Builder::new()
        .name("sim".into())
        .spawn(move || {
            let result = simulate(
                &loop_set,
                plant,
                buses,
                camera,
                &out_tx,
                &loop_stop,
                rt_priority,
            );
            out_tx.send_last(Outgoing::Ended);
            result
        })?;

    runtime.block_on(async {
        let imu_out = node.publisher::<Imu>(Topic::Imu).await?;
        let image_out = node.publisher::<DepthImage>(Topic::DepthImage).await?;
        let calibration_out = node
            .publisher::<CameraCalibration>(Topic::DepthCalibration)
            .await?;
        let cloud_out = match set.sim.camera.publish_cloud {
            true => Some(node.publisher::<PointCloud>(Topic::DepthPoints).await?),
            false => None,
        };
        let truth_out = node.publisher::<SimTruth>(Topic::SimTruth).await?;
        loop {
            match node.next().await {
                Event::Local(Outgoing::Imu(m)) => imu_out.put(&m).await?,
                Event::Local(Outgoing::Camera(frame)) => {
                    // The calibration first: a subscriber that has it can use the image at once.
                    calibration_out.put(&frame.calibration).await?;
                    image_out.put(&frame.image).await?;
                    if let (Some(out), Some(cloud)) = (&cloud_out, &frame.cloud) {
                        out.put(cloud).await?;
                    }
                }
                Event::Local(Outgoing::Truth(m)) => truth_out.put(&m).await?,
                Event::Local(Outgoing::Ended) | Event::Stop => break,
                Event::Sample(..) | Event::Query(..) | Event::Tick(()) => {}
            }
        }
        anyhow::Ok(())
    })?;
    stop.store(true, Ordering::Relaxed);
    let result = match sim.join() {
        Ok(result) => result,
        Err(_) => bail!("the simulation thread panicked"),
    };
    runtime.block_on(node.close())?;
    result
}

/// The simulation loop: a cycle for each of the servo's SYNCs, and at the drives' cycle rate on
/// absolute deadlines while none come.
fn simulate(
    set: &ConfigSet,
    mut plant: Plant,
    mut buses: Box<dyn CanBuses>,
    camera: DepthCamera,
    out: &LocalSender<(), Outgoing>,
    stop: &AtomicBool,
    rt_priority: Option<i32>,
) -> Result<()> {
    // The cycle and every time the drives see run on the simulated clock (sim.toml's time
    // scale); the loop waits the wall-clock share of a period.
    let clock = Clock::of_sim(&set.sim);
    let period = clock.wall(Duration::from_secs_f64(1.0 / set.robot.drives.cycle_hz));
    let mut sensors = Sensors::new(set, plant.world().robot().imu_bias_rad)?;
    // The camera renders on its own thread: a frame takes longer than a cycle.
    let (frame_tx, frame_rx) = std::sync::mpsc::sync_channel::<FrameRequest>(1);
    let terrain = plant.world().terrain().clone();
    let camera_out = out.clone();
    let publish_cloud = set.sim.camera.publish_cloud;
    std::thread::Builder::new()
        .name("camera".into())
        .spawn(move || {
            // Rendering is the sensor's work, not the drives': it yields the cores to the
            // drive loop when they are short.
            hexapod_node::process::lower_priority("camera thread", CAMERA_NICE);
            while let Ok(frame) = frame_rx.recv() {
                let frame = camera.render(&terrain, &frame.body, frame.stamp_ns, frame.seq);
                let sent = CameraFrame {
                    image: camera.image(&frame),
                    calibration: camera.calibration(&frame),
                    cloud: publish_cloud.then(|| camera.cloud(&frame)),
                };
                // A frame the publishers have no room for is dropped, as a busy camera's is.
                camera_out.send(Outgoing::Camera(Box::new(sent)));
            }
        })?;

    // Real time for this thread only, after the camera's has started: a thread inherits its
    // creator's policy, and the rendering is to yield to everything.
    hexapod_node::process::apply_realtime("drive loop", rt_priority, None);
    let start = Instant::now();
    let ms = |at: Instant| clock.simulated(at.duration_since(start)).as_millis() as u64;
    send_all(buses.as_mut(), plant.boot(0))?;
    let mut deadline = start + period;
    let mut plant_clock = crate::PlantClock::new(start, period);
    let mut cycle: u64 = 0;
    let mut failure_logged = false;
    let mut last_contacts = [true; 6];
    let mut received: Vec<Vec<hexapod_bridge::CanFrame>> =
        vec![Vec::new(); buses.interfaces().len()];
    let n_buses = buses.interfaces().len();
    let mut synced = vec![false; n_buses];
    while !stop.load(Ordering::Relaxed) {
        // The drives answer a SYNC as it comes, as real drives do: the cycle runs once every
        // bus has its SYNC (on the virtual bus they come in one message), or at the deadline
        // when none comes (before the servo's first, after it is gone), so that the drives
        // keep time on their own.
        synced.iter_mut().for_each(|s| *s = false);
        loop {
            let errors = buses.drain(&mut |b, r| {
                synced[b] |= crate::plant::is_sync(&r.frame);
                received[b].push(r.frame);
            });
            for e in errors {
                warn!("{e}");
            }
            let left = deadline.saturating_duration_since(Instant::now());
            let Some(b) = synced.iter().position(|s| !s).filter(|_| !left.is_zero()) else {
                break;
            };
            if let Err(e) = buses.wait(b, left) {
                // A closed bus: the deadline keeps the time, not the bus.
                warn!("{e}");
                std::thread::sleep(deadline.saturating_duration_since(Instant::now()));
                break;
            }
        }
        let on_sync = synced.iter().all(|s| *s);
        let elapsed_s = plant_clock.step_s() * clock.scale();
        let now = ms(Instant::now());
        let output = plant.cycle(&received, now, elapsed_s, true);
        for r in received.iter_mut() {
            r.clear();
        }
        send_all(buses.as_mut(), output.frames)?;
        if let Some(e) = plant.failure() {
            if !failure_logged {
                error!("the simulated robot: {e}");
                failure_logged = true;
            }
        }
        let stamp = clock.now_ns();
        if let Some(o) = plant.observation() {
            if o.contacts != last_contacts {
                // Which feet the robot stands on, as it changes: what a margin dip is made of.
                let terrain = plant.world().terrain();
                let gaps_mm: Vec<String> = o
                    .feet_m
                    .iter()
                    .map(|f| {
                        terrain
                            .height_at(f.x, f.y)
                            .map_or("-".into(), |h| format!("{:.2}", (f.z - h) * 1e3))
                    })
                    .collect();
                debug!(
                    cycle,
                    contacts = ?o.contacts,
                    margin_m = o.stability_margin_m,
                    "contacts changed; feet above the terrain, mm: {}",
                    gaps_mm.join(" ")
                );
                last_contacts = o.contacts;
            }
        }
        let readings = sensors.read(&mut plant, cycle, stamp);
        if let Some(imu) = readings.imu {
            out.send(Outgoing::Imu(imu));
        }
        // Dropped when the camera is still busy with the last frame.
        if let Some(frame) = readings.frame {
            if frame_tx.try_send(frame).is_ok() {
                sensors.frame_taken();
            }
        }
        if let Some(truth) = readings.truth {
            out.send(Outgoing::Truth(truth));
        }
        cycle += 1;
        if on_sync {
            // The servo keeps the time while it sends SYNCs; the deadline only stands in
            // when one is a period overdue.
            deadline = Instant::now() + 2 * period;
        } else {
            deadline += period;
            let lag = Instant::now().saturating_duration_since(deadline);
            if lag > period {
                deadline = Instant::now() + period;
            }
        }
    }
    Ok(())
}

/// Send each bus its frames, in order, every bus's together; the drives' EMCYs are logged (a
/// drive faulting by itself, e.g. when the servo is gone, is news the servo may not be there
/// to tell).
fn send_all(buses: &mut dyn CanBuses, frames: Vec<Vec<hexapod_bridge::CanFrame>>) -> Result<()> {
    for (interface, frames) in buses.interfaces().iter().zip(&frames) {
        for (node, emcy) in frames
            .iter()
            .filter_map(|f| hexapod_bridge::canopen::Emcy::parse(f).ok())
            .filter(|(_, e)| e.error_code != hexapod_bridge::canopen::Emcy::NO_ERROR)
        {
            warn!(
                bus = %interface,
                "drive {}: EMCY 0x{:04X} ({}): fault reaction",
                node.get(),
                emcy.error_code,
                hexapod_bridge::canopen::Emcy::meaning(emcy.error_code)
            );
        }
    }
    // The error names its bus.
    match buses.send_bursts(&frames).into_iter().next() {
        Some(e) => Err(e.into()),
        None => Ok(()),
    }
}
