//! `simdrive`: simulated CiA 402 drives serving a set of node ids on one CAN interface, over
//! SocketCAN (vcan or a real bus) or the Zenoh virtual bus, whichever is asked for; it never
//! falls back from one to the other. The drives' plants advance on a clock at the control cycle rate with absolute
//! deadlines. SIGUSR1 injects a fault into the first drive served (EMCY, then Fault), for tests
//! of the master's reaction.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use clap::Parser;
use hexapod_bridge::canopen::NodeId;
use hexapod_bridge::simdrive::{DriveSettings, SimDrive};
use hexapod_model::config::{ConfigArgs, ConfigSet};
use hexapod_model::keys::{Keys, Process};
use hexapod_model::{LegId, RobotModel};
use hexapod_node::process::TransportChoice;
use hexapod_node::SessionArgs;
use tracing::{info, warn};

/// CiA 402 error code of a following error (the fault SIGUSR1 injects).
const FOLLOWING_ERROR_CODE: u16 = 0x8611;

#[derive(Debug, Parser)]
#[command(
    name = "simdrive",
    about = "Simulated CiA 402 servo drives on a CAN interface"
)]
struct Args {
    #[command(flatten)]
    config: ConfigArgs,
    #[command(flatten)]
    session: SessionArgs,
    /// Serve this leg's drives (its interface and node ids from robot.toml).
    #[arg(long, conflicts_with_all = ["interface", "nodes"])]
    leg: Option<u8>,
    /// CAN interface (with --nodes).
    #[arg(long, requires = "nodes")]
    interface: Option<String>,
    /// Node ids, comma-separated (with --interface).
    #[arg(long, value_delimiter = ',')]
    nodes: Vec<u8>,
    #[arg(long, value_enum, default_value = "socketcan")]
    transport: TransportChoice,
    /// Robot id of the virtual bus keys [default: robot.toml's id].
    #[arg(long)]
    robot_id: Option<String>,
    /// Screw length at power-on [default: the RCMKM standstill screw of each drive].
    #[arg(long)]
    initial_position_m: Option<f64>,
    /// A constant load force on every screw (its current shows it). The simulated robot sets
    /// loads from its own contact model; standalone drives have none, so tests of the
    /// touchdown path can ask for one here.
    #[arg(long, default_value_t = 0.0)]
    load_force_n: f64,
    /// Rate of the drives' plant and of this process's loop [default: robot.toml's
    /// drives.cycle_hz, the rate the targets change at].
    #[arg(long)]
    plant_hz: Option<f64>,
    /// Run the drive loop under SCHED_FIFO at this priority (1-99) where permitted: simulated
    /// drives stand in for hardware, which is never descheduled.
    #[arg(long, value_parser = clap::value_parser!(i32).range(1..=99))]
    rt_priority: Option<i32>,
    /// Pin the drive loop to this CPU where permitted.
    #[arg(long)]
    cpu: Option<usize>,
}

fn main() -> std::process::ExitCode {
    hexapod_node::process::init_tracing();
    hexapod_node::process::exit_code(run(Args::parse()))
}

fn run(args: Args) -> Result<()> {
    let set = ConfigSet::load(&args.config.config_dir).map_err(anyhow::Error::new)?;
    let model = RobotModel::from_config(&set.robot).context("robot model")?;
    let (interface, nodes, rcmkm) = match (args.leg, &args.interface) {
        (Some(n), _) => {
            let leg = LegId::new(n).with_context(|| format!("--leg {n}: legs are 1-6"))?;
            let hip = &set.robot.legs[leg.index()];
            let screws = model.screws_from_leg(&model.rcmkm_leg_m)?;
            (
                hip.can_interface.clone(),
                hip.node_ids.to_vec(),
                screws.to_vec(),
            )
        }
        (None, Some(i)) => {
            let screws = model.screws_from_leg(&model.rcmkm_leg_m)?;
            let rcmkm = (0..args.nodes.len()).map(|k| screws[k % 3]).collect();
            (i.clone(), args.nodes.clone(), rcmkm)
        }
        (None, None) => bail!("give --leg N, or --interface IFACE --nodes N,N,N"),
    };
    let c = &set.robot;
    let mut drives: Vec<SimDrive> = nodes
        .iter()
        .zip(&rcmkm)
        .map(|(n, screw)| -> Result<SimDrive> {
            Ok(SimDrive::new(DriveSettings::of_robot(
                c,
                NodeId::new(*n).with_context(|| format!("node id {n}"))?,
                args.initial_position_m.unwrap_or(*screw),
            )))
        })
        .collect::<Result<_>>()?;
    if !args.load_force_n.is_finite() {
        bail!("--load-force-n must be a finite number");
    }
    for d in &mut drives {
        d.set_load_force(args.load_force_n);
    }
    // The session (virtual bus only) must outlive the transport.
    let runtime;
    let session = match args.transport {
        TransportChoice::Socketcan => None,
        TransportChoice::Virtual => {
            runtime = tokio::runtime::Builder::new_multi_thread()
                .worker_threads(1)
                .enable_all()
                .build()?;
            Some(runtime.block_on(args.session.open_as(&set.dir, Process::Sim.name()))?)
        }
    };
    let keys = Keys::new(args.robot_id.as_deref().unwrap_or(&set.robot.id))?;
    let mut bus = args
        .transport
        .open(session.as_ref(), &keys, &interface)
        .with_context(|| format!("CAN interface {interface}{}", args.transport.hint()))?;
    info!(
        transport = %bus.kind(),
        interface = %bus.interface(),
        nodes = ?nodes,
        "simdrive serving"
    );
    let stop = Arc::new(AtomicBool::new(false));
    let fault = Arc::new(AtomicBool::new(false));
    signal_flags(stop.clone(), fault.clone());
    hexapod_node::process::apply_realtime("drive loop", args.rt_priority, args.cpu);
    let start = Instant::now();
    let now_ms = |at: Instant| at.duration_since(start).as_millis() as u64;
    let boot: Vec<_> = drives.iter_mut().flat_map(|d| d.boot(0)).collect();
    bus.send_burst(&boot)?;
    let plant_hz = args.plant_hz.unwrap_or(c.drives.cycle_hz);
    if !(plant_hz.is_finite() && (1.0..=20_000.0).contains(&plant_hz)) {
        bail!("--plant-hz {plant_hz}: give a rate in 1-20000 Hz");
    }
    let period = Duration::from_secs_f64(1.0 / plant_hz);
    let mut deadline = start + period;
    let mut plant_clock = hexapod_sim::PlantClock::new(start, period);
    let mut late = 0u64;
    while !stop.load(Ordering::Relaxed) {
        if fault.swap(false, Ordering::Relaxed) {
            // SIGUSR1: a fault in the first drive served, as a following error would raise.
            warn!(node = drives[0].node().get(), "fault injected (SIGUSR1)");
            drives[0].inject_fault(FOLLOWING_ERROR_CODE);
        }
        // Frames until the deadline.
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            match bus.recv(left) {
                Ok(Some(r)) => {
                    let now = now_ms(Instant::now());
                    let answers: Vec<_> = drives
                        .iter_mut()
                        .flat_map(|d| d.on_frame(&r.frame, now))
                        .collect();
                    bus.send_burst(&answers)?;
                }
                Ok(None) => break,
                Err(e) => warn!("{e}"),
            }
        }
        let dt_s = plant_clock.step_s();
        let now = now_ms(deadline);
        let frames: Vec<_> = drives.iter_mut().flat_map(|d| d.step(dt_s, now)).collect();
        bus.send_burst(&frames)?;
        // Absolute deadlines: no drift; a late cycle is counted, not made up.
        deadline += period;
        let lag = Instant::now().saturating_duration_since(deadline);
        if lag > period {
            late += 1;
            deadline = Instant::now() + period;
        }
    }
    info!(late_cycles = late, "simdrive stopping");
    Ok(())
}

/// Set `stop` on SIGINT or SIGTERM and `fault` on SIGUSR1 (a small thread waits on them
/// through tokio).
fn signal_flags(stop: Arc<AtomicBool>, fault: Arc<AtomicBool>) {
    use tokio::signal::unix::{signal, SignalKind};
    std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .expect("signal runtime");
        rt.block_on(async {
            let mut term = signal(SignalKind::terminate()).expect("SIGTERM handler");
            let mut usr1 = signal(SignalKind::user_defined1()).expect("SIGUSR1 handler");
            loop {
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => break,
                    _ = term.recv() => break,
                    _ = usr1.recv() => fault.store(true, Ordering::Relaxed),
                }
            }
        });
        stop.store(true, Ordering::Relaxed);
    });
}
