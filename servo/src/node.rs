//! The `servo` process's I/O: the drives on their CAN buses (SocketCAN or the virtual bus, as
//! asked), a control thread at the configured rate on absolute deadlines, plans in and the robot
//! state and status out over Zenoh. All the control logic lives in [`ServoCore`] and the
//! bridge's master.

use std::collections::BTreeMap;
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use hexapod_bridge::canopen::{sync_frame, Emcy, Function, NodeId};
use hexapod_bridge::cia402::{controlword, State};
use hexapod_bridge::master::{command_frame, BringUp, DriveFeedback, DriveSetup, HeartbeatMonitor};
use hexapod_bridge::transport::{CanTransport, TransportError};
use hexapod_bridge::units::Scaling;
use hexapod_bridge::CanFrame;
use hexapod_model::config::{ConfigArgs, ConfigSet};
use hexapod_model::keys::{Keys, Process, Topic};
use hexapod_model::messages::{Imu, RobotState, ServoStatus, StepComplete, StepPlan, Time};
use hexapod_model::{BodyPose, LegId, RobotModel, YawPitchRoll};
use hexapod_node::clock::Clock;
use hexapod_node::process::TransportChoice;
use hexapod_node::{declare_alive, decode_sample, JsonPublisher, SessionArgs};
use nalgebra::Vector3;
use tracing::{debug, error, info, warn};

use crate::answers::SyncAnswers;
use crate::core::{ServoCore, ServoFault};
use crate::odometry::{LegOdometry, TILT_TIME_CONSTANT_S};

/// Command-line arguments of the servo process.
#[derive(Debug, clap::Parser)]
#[command(
    name = "hexapod-servo",
    about = "The 1 kHz servo loop over CiA 402 drives"
)]
pub struct Args {
    #[command(flatten)]
    pub config: ConfigArgs,
    #[command(flatten)]
    pub session: SessionArgs,
    #[arg(long)]
    pub robot_id: Option<String>,
    /// CAN transport of every bus: never chosen for you.
    #[arg(long, value_enum, default_value = "socketcan")]
    pub transport: TransportChoice,
    /// Run the control thread under SCHED_FIFO at this priority (1-99), where permitted.
    #[arg(long, value_parser = clap::value_parser!(i32).range(1..=99))]
    pub rt_priority: Option<i32>,
    /// Pin the control thread to this CPU, where permitted.
    #[arg(long)]
    pub cpu: Option<usize>,
    /// Where the robot stands at start, X,Y,YAW (metres, metres, degrees).
    #[arg(
        long,
        default_value = "0,0,0",
        value_delimiter = ',',
        allow_hyphen_values = true
    )]
    pub start: Vec<f64>,
}

/// One bus: its transport and the legs and drives on it.
struct Bus {
    transport: Box<dyn CanTransport>,
    /// `(leg index, screw)` of each node.
    drives: BTreeMap<NodeId, (usize, usize)>,
    /// What each drive last reported. Node ids repeat across buses, so this and the heartbeat
    /// watch are per bus.
    feedback: BTreeMap<NodeId, DriveFeedback>,
    /// The drives' answers to the control loop's SYNCs (TPDO1), counted SYNC by SYNC.
    sync_answers: SyncAnswers,
    heartbeats: HeartbeatMonitor,
}

impl Bus {
    /// Send `frames`, a burst ending in a SYNC, counting the SYNC.
    fn send_cycle(&mut self, frames: &[CanFrame]) -> Result<(), TransportError> {
        self.transport.send_burst(frames)?;
        self.sync_answers.sync_sent();
        Ok(())
    }

    /// One frame from bus `name` at `now_ms`: a heartbeat, an EMCY (a fault unless it is the
    /// no-error one) or a drive's feedback (TPDO1 counts as its answer to the SYNC).
    fn take(&mut self, name: &str, frame: &CanFrame, now_ms: u64, core: &mut ServoCore) {
        self.heartbeats.receive(frame, now_ms);
        if let Ok((node, emcy)) = Emcy::parse(frame) {
            if emcy.error_code != Emcy::NO_ERROR {
                core.fault(ServoFault::Drive(format!(
                    "bus {name} node {} EMCY 0x{:04X}",
                    node.get(),
                    emcy.error_code
                )));
            }
        }
        if let Some((Function::Tpdo(pdo), Some(node))) = Function::of(frame.id()) {
            if let Some(f) = self.feedback.get_mut(&node) {
                if f.update(node, frame) && pdo == 1 {
                    if let Some(k) = self.drives.keys().position(|n| *n == node) {
                        self.sync_answers.answer(k);
                    }
                }
                if f.state() == Some(State::Fault) {
                    core.fault(ServoFault::Drive(format!(
                        "bus {name} node {} in Fault",
                        node.get()
                    )));
                }
            }
        }
    }
}

/// What the control thread shares with the publishers.
#[derive(Debug, Clone, Default)]
struct Shared {
    state: Option<RobotState>,
    cycle_us: Vec<f64>,
    misses: u64,
    fault: Option<String>,
}

/// Quick stop to every drive on every bus, then the SYNC that makes it take effect (RPDO1 is
/// synchronous). Best effort: a bus that fails to send is already the fault being handled.
fn quick_stop_all(buses: &mut BTreeMap<String, Bus>) {
    for bus in buses.values_mut() {
        let mut frames: Vec<CanFrame> = bus
            .drives
            .keys()
            .map(|n| command_frame(*n, controlword::QUICK_STOP, 0))
            .collect();
        frames.push(sync_frame());
        let _ = bus.send_cycle(&frames);
    }
}

/// Run until SIGINT or SIGTERM (or a fault at bring-up).
pub async fn run(args: Args) -> Result<()> {
    let set = ConfigSet::load(&args.config.config_dir).map_err(anyhow::Error::new)?;
    let model = RobotModel::from_config(&set.robot).context("robot model")?;
    let keys = Keys::new(args.robot_id.as_deref().unwrap_or(&set.robot.id))?;
    let clock = Clock::of_sim(&set.sim);
    if !clock.is_wall() && args.transport != TransportChoice::Virtual {
        anyhow::bail!(
            "{}: time_scale {} is for the simulated robot on the virtual bus; real drives run on the wall clock",
            set.dir.join("sim.toml").display(),
            clock.scale()
        );
    }
    let session = args.session.open(&set.dir).await?;
    let _alive = declare_alive(&session, &keys, Process::Servo).await?;
    let c = set.robot.clone();
    // One transport per interface.
    let mut buses: BTreeMap<String, Bus> = BTreeMap::new();
    for (i, hip) in c.legs.iter().enumerate() {
        if !buses.contains_key(&hip.can_interface) {
            let transport = args
                .transport
                .open(Some(&session), &keys, &hip.can_interface)
                .with_context(|| {
                    format!(
                        "CAN interface {}{}",
                        hip.can_interface,
                        args.transport.hint()
                    )
                })?;
            buses.insert(
                hip.can_interface.clone(),
                Bus {
                    transport,
                    drives: BTreeMap::new(),
                    feedback: BTreeMap::new(),
                    // Counted from the control loop on, once the drives are known.
                    sync_answers: SyncAnswers::new(0),
                    heartbeats: HeartbeatMonitor::default(),
                },
            );
        }
        let bus = buses.get_mut(&hip.can_interface).expect("inserted");
        for (s, n) in hip.node_ids.iter().enumerate() {
            bus.drives.insert(NodeId::new(*n)?, (i, s));
        }
    }
    let transport_name = format!("{:?}", args.transport).to_lowercase();
    info!(transport = %transport_name, buses = buses.len(), "servo starting");

    let (plans_tx, plans_rx) = mpsc::channel::<StepPlan>();
    let (complete_tx, complete_rx) = tokio::sync::mpsc::unbounded_channel::<StepComplete>();
    let realtime = (args.rt_priority, args.cpu);
    let imu = Arc::new(Mutex::new(None::<YawPitchRoll>));
    let shared = Arc::new(Mutex::new(Shared::default()));
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let [x, y, yaw_deg] = <[f64; 3]>::try_from(args.start.as_slice())
        .ok()
        .filter(|v| v.iter().all(|x| x.is_finite()))
        .context("--start: give X,Y,YAW (three finite numbers)")?;
    let control = {
        let (shared, imu, stop) = (shared.clone(), imu.clone(), stop.clone());
        std::thread::Builder::new()
            .name("servo-control".into())
            .spawn(move || {
                hexapod_node::process::apply_realtime("control thread", realtime.0, realtime.1);
                control_loop(
                    model,
                    c,
                    buses,
                    (plans_rx, complete_tx),
                    imu,
                    shared,
                    stop,
                    (x, y, yaw_deg.to_radians()),
                    clock,
                )
            })?
    };

    let plans = session
        .declare_subscriber(keys.topic(Topic::StepPlan))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let imus = session
        .declare_subscriber(keys.topic(Topic::Imu))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let state_out =
        JsonPublisher::<RobotState>::declare(&session, keys.topic(Topic::RobotState)).await?;
    let status_out =
        JsonPublisher::<ServoStatus>::declare(&session, keys.topic(Topic::ServoStatus)).await?;
    let complete_out =
        JsonPublisher::<StepComplete>::declare(&session, keys.topic(Topic::StepComplete)).await?;
    let mut complete_rx = complete_rx;
    let mut state_tick = tokio::time::interval(clock.wall(Duration::from_millis(10)));
    let mut status_tick = tokio::time::interval(Duration::from_secs(1));
    let mut terminate = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
    let mut seq = 0u64;
    let mut state_seq = 0u64;
    loop {
        tokio::select! {
            sample = plans.recv_async() => {
                let Ok(sample) = sample else { break };
                match decode_sample::<StepPlan>(&sample) {
                    Ok(plan) => { let _ = plans_tx.send(plan); }
                    Err(e) => warn!("step plan refused: {e}"),
                }
            }
            sample = imus.recv_async() => {
                let Ok(sample) = sample else { break };
                match decode_sample::<Imu>(&sample) {
                    Ok(m) => *imu.lock().expect("imu lock") = Some(m.orientation),
                    Err(e) => warn!("IMU sample refused: {e}"),
                }
            }
            _ = state_tick.tick() => {
                // Each state once: a control thread running late has not made a new one.
                let state = shared.lock().expect("shared lock").state.take();
                if let Some(mut state) = state {
                    // Numbered as published, so a subscriber can count what it missed.
                    state_seq += 1;
                    state.seq = state_seq;
                    state_out.put(&state).await?;
                }
            }
            _ = status_tick.tick() => {
                seq += 1;
                let status = {
                let mut s = shared.lock().expect("shared lock");
                let mut times = std::mem::take(&mut s.cycle_us);
                times.sort_by(f64::total_cmp);
                    ServoStatus {
                    timestamp: Time::from_nanos(clock.now_ns()),
                    seq,
                    frame_id: "ground".into(),
                    cycle_hz: set.robot.drives.cycle_hz,
                    cycle_time_p50_us: times.get(times.len() / 2).copied().unwrap_or(0.0),
                    cycle_time_max_us: times.last().copied().unwrap_or(0.0),
                    deadline_misses: s.misses,
                    can_transport: transport_name.clone(),
                    fault: s.fault.clone(),
                    }
                };
                status_out.put(&status).await?;
            }
            complete = complete_rx.recv() => {
                if let Some(event) = complete {
                    complete_out.put(&event).await?;
                }
            }
            _ = tokio::signal::ctrl_c() => break,
            _ = terminate.recv() => break,
        }
        if control.is_finished() {
            break;
        }
    }
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let result = control
        .join()
        .map_err(|_| anyhow::anyhow!("control thread panicked"))?;
    session.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
    result
}

/// Bring every bus up, then run the control cycle until stopped.
#[allow(clippy::too_many_arguments)]
fn control_loop(
    model: RobotModel,
    c: hexapod_model::config::RobotConfig,
    mut buses: BTreeMap<String, Bus>,
    (plans, complete): (
        mpsc::Receiver<StepPlan>,
        tokio::sync::mpsc::UnboundedSender<StepComplete>,
    ),
    imu: Arc<Mutex<Option<YawPitchRoll>>>,
    shared: Arc<Mutex<Shared>>,
    stop: Arc<std::sync::atomic::AtomicBool>,
    start: (f64, f64, f64),
    clock: Clock,
) -> Result<()> {
    let scaling = Scaling {
        metres_per_count: c.drives.metres_per_count,
    };
    let window = (c.drives.following_window_m / c.drives.metres_per_count) as u32;
    let limits = [
        scaling.counts(
            c.leg
                .screw_min_m
                .iter()
                .fold(f64::INFINITY, |a, b| a.min(*b)),
        )?,
        scaling.counts(c.leg.screw_max_m.iter().fold(0.0f64, |a, b| a.max(*b)))?,
    ];
    let t0 = Instant::now();
    // Drive time (bring-up time-outs, heartbeats) runs on the simulated clock.
    let ms = |at: Instant| clock.simulated(at.duration_since(t0)).as_millis() as u64;
    // Bring-up, every bus in turn (each bus's drives in parallel).
    for (name, bus) in buses.iter_mut() {
        let setups: Vec<DriveSetup> = bus
            .drives
            .keys()
            .map(|n| DriveSetup {
                node: *n,
                heartbeat_ms: c.drives.heartbeat_ms,
                limits_counts: limits,
                following_window_counts: window,
            })
            .collect();
        // Drives may still be booting: a bring-up that fails is started again until the
        // boot wait is over, and then its error (naming the drive) stands.
        let boot_wait = Duration::from_secs(10);
        let first_try = Instant::now();
        let (mut bring_up, mut out) = BringUp::start(setups.clone(), ms(Instant::now()), 100, 2000);
        while !bring_up.done() {
            if stop.load(std::sync::atomic::Ordering::Relaxed) {
                return Ok(());
            }
            bus.transport.send_burst(&out)?;
            let mut received = Vec::new();
            let end = Instant::now() + Duration::from_millis(1);
            while let Some(r) = bus
                .transport
                .recv(end.saturating_duration_since(Instant::now()))?
            {
                received.push(r.frame);
            }
            match bring_up.poll(&received, ms(Instant::now())) {
                Ok(frames) => out = frames,
                Err(e) if first_try.elapsed() < boot_wait => {
                    warn!(bus = %name, "{e}; retrying while the drives boot");
                    std::thread::sleep(Duration::from_millis(200));
                    (bring_up, out) = BringUp::start(setups.clone(), ms(Instant::now()), 100, 2000);
                }
                Err(e) => return Err(e).with_context(|| format!("bring-up of bus {name}")),
            }
        }
        let nodes: Vec<NodeId> = bus.drives.keys().copied().collect();
        for n in nodes {
            let f = *bring_up.feedback(n).expect("known drive");
            bus.feedback.insert(n, f);
            bus.heartbeats.watch(n, ms(Instant::now()));
        }
        bus.sync_answers = SyncAnswers::new(bus.drives.len());
        info!(bus = %name, drives = bus.drives.len(), "drives in Operation enabled");
    }
    // The present screws, and the body standing on them at the start pose.
    let mut screws = [[0.0; 3]; 6];
    for bus in buses.values() {
        for (n, f) in &bus.feedback {
            let (i, s) = bus.drives[n];
            screws[i][s] = scaling.metres(f.position_counts.context("no position from a drive")?);
        }
    }
    let level = BodyPose::new(
        Vector3::new(start.0, start.1, 0.0),
        YawPitchRoll::new(start.2, 0.0, 0.0),
    );
    let feet_z: f64 = LegId::all()
        .map(|l| {
            model
                .foot_body_from_screws(l, &screws[l.index()])
                .map(|f| f.z)
        })
        .sum::<Result<f64, _>>()?
        / 6.0;
    let body = BodyPose::new(Vector3::new(start.0, start.1, -feet_z), level.orientation);
    let mut core = ServoCore::new(
        model.clone(),
        c.touchdown.clone(),
        c.drives.cycle_hz,
        screws,
        body,
        0,
    );
    let mut odometry = LegOdometry::standing(model.clone(), body, &screws)?;
    // The IMU levels the odometry with this time constant: long against its noise, short
    // against the tilt the legs' estimate picks up over a step.
    let tilt_gain = (1.0 / c.drives.cycle_hz / TILT_TIME_CONSTANT_S).min(1.0);
    let mut odometry_failed = false;
    let period = clock.wall(Duration::from_secs_f64(1.0 / c.drives.cycle_hz));
    let heartbeat_timeout_ms =
        u64::from(c.drives.heartbeat_ms) * u64::from(c.drives.heartbeat_timeout_periods);
    let mut deadline = Instant::now() + period;
    let mut stopped_drives = false;
    let mut held_cycles = 0u64;
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        let cycle_start = Instant::now();
        let now = ms(cycle_start);
        // Feedback from every bus. Answers to the last SYNC still on their way are waited
        // for up to half a period (a loaded virtual bus), so that the plan can move on in
        // this cycle rather than hold for the next.
        let wait_until = cycle_start + period / 2;
        loop {
            for (name, bus) in buses.iter_mut() {
                loop {
                    match bus.transport.recv(Duration::ZERO) {
                        Ok(Some(r)) => bus.take(name, &r.frame, now, &mut core),
                        Ok(None) => break,
                        Err(e) => {
                            core.fault(ServoFault::Drive(format!("bus {name}: {e}")));
                            break;
                        }
                    }
                }
            }
            let left = wait_until.saturating_duration_since(Instant::now());
            if core.current_fault().is_some() || left.is_zero() {
                break;
            }
            // Wait on a bus still owing answers (not a polling sleep); the others are
            // drained on the next pass.
            let Some((name, bus)) = buses.iter_mut().find(|(_, b)| !b.sync_answers.answered())
            else {
                break;
            };
            match bus.transport.recv(left) {
                Ok(Some(r)) => bus.take(name, &r.frame, now, &mut core),
                Ok(None) => {}
                Err(e) => core.fault(ServoFault::Drive(format!("bus {name}: {e}"))),
            }
        }
        // The cycle's own time runs from here: the wait for feedback is the bus's.
        let work_start = Instant::now();
        let mut currents = [[0.0; 3]; 6];
        for bus in buses.values() {
            for (n, (i, s)) in &bus.drives {
                if let Some(f) = bus.feedback.get(n) {
                    currents[*i][*s] = f64::from(f.current_per_mille.unwrap_or(0));
                    if let Some(p) = f.position_counts {
                        screws[*i][*s] = scaling.metres(p);
                    }
                }
            }
        }
        for (name, bus) in &buses {
            if let Err(lost) = bus.heartbeats.check(now, heartbeat_timeout_ms) {
                core.fault(ServoFault::Drive(format!("bus {name}: {lost}")));
            }
        }
        while let Ok(plan) = plans.try_recv() {
            match core.accept_plan(&plan) {
                Ok(()) => info!(step = plan.step_index, "plan accepted"),
                Err(e) => warn!("{e}"),
            }
        }
        let step_before = core.step_index();
        let contacts_before = core.contacts();
        // The plan moves on only with every drive's answer to the SYNC that carried the last
        // new commands in hand: a leg reaching for the ground must not go on blind while its
        // feedback is late (a loaded virtual bus; on a CAN bus the answers come within the
        // cycle). Until then the last commands are repeated, with the SYNC that keeps the
        // drives in step.
        let answered = buses.values().all(|b| b.sync_answers.answered());
        let result = if answered || core.current_fault().is_some() {
            // The commands of this cycle go out with the next SYNC: its answers are awaited.
            for bus in buses.values_mut() {
                bus.sync_answers.await_next_sync();
            }
            core.cycle(&currents, &screws)
        } else {
            held_cycles += 1;
            Ok(*core.commands_m())
        };
        match result {
            Ok(commands) => {
                // Each bus's targets and then its SYNC, as one burst.
                for (name, bus) in buses.iter_mut() {
                    let mut frames = Vec::with_capacity(bus.drives.len() + 1);
                    for (n, (i, s)) in &bus.drives {
                        let target = scaling.counts(commands[*i][*s])?;
                        frames.push(command_frame(*n, controlword::ENABLE_OPERATION, target));
                    }
                    frames.push(sync_frame());
                    bus.send_cycle(&frames)
                        .with_context(|| format!("bus {name}"))?;
                }
            }
            Err(fault) => {
                if !stopped_drives {
                    error!("quick stop: {fault}");
                    shared.lock().expect("shared lock").fault = Some(fault.to_string());
                    stopped_drives = true;
                }
                // Every cycle: quick stop to every drive, and the SYNC that makes synchronous
                // RPDOs take effect.
                quick_stop_all(&mut buses);
            }
        }
        if core.contacts() != contacts_before {
            // Touchdowns as the servo saw them, with the commanded feet in the plan's frame.
            let body = core.planned_body();
            let feet_z_mm: Vec<String> = LegId::all()
                .map(|l| {
                    model
                        .foot_body_from_screws(l, &core.commands_m()[l.index()])
                        .map_or("-".into(), |f| {
                            format!("{:.2}", body.body_to_ground(&f).z * 1e3)
                        })
                })
                .collect();
            debug!(
                step = core.step_index(),
                contacts = ?core.contacts(),
                "contacts changed; commanded feet z, mm: {}",
                feet_z_mm.join(" ")
            );
        }
        // The robot state from the measured screws: the body by leg odometry, levelled by
        // the IMU.
        match odometry.update(&screws, core.contacts(), core.load_onset_cycles()) {
            Ok(_) => odometry_failed = false,
            Err(e) => {
                // The last estimate stands; said once per spell.
                if !odometry_failed {
                    warn!("leg odometry: {e}");
                }
                odometry_failed = true;
            }
        }
        let imu_orientation = *imu.lock().expect("imu lock");
        if let Some(reference) = imu_orientation {
            odometry.level_toward(&reference, tilt_gain);
        }
        let body = odometry.body();
        if core.step_index() != step_before {
            // The touchdown configuration, for the next plan.
            let _ = complete.send(StepComplete {
                timestamp: Time::from_nanos(clock.now_ns()),
                seq: step_before,
                frame_id: "ground".into(),
                step_index: step_before,
                screws_m: screws,
                orientation: body.orientation,
            });
            info!(step = step_before, "step complete");
        }
        let mut feet_body_m = [[0.0; 3]; 6];
        for l in LegId::all() {
            if let Ok(f) = model.foot_body_from_screws(l, &screws[l.index()]) {
                feet_body_m[l.index()] = [f.x, f.y, f.z];
            }
        }
        let state = RobotState {
            timestamp: Time::from_nanos(clock.now_ns()),
            seq: 0,
            frame_id: "ground".into(),
            screws_m: screws,
            feet_body_m,
            contacts: core.contacts(),
            body_pose: body,
            step_index: core.step_index(),
            phase: core.phase(),
        };
        {
            let mut s = shared.lock().expect("shared lock");
            s.state = Some(state);
            s.cycle_us.push(work_start.elapsed().as_secs_f64() * 1e6);
        }
        // Absolute deadlines: a late cycle is counted and the schedule moves on.
        let late = Instant::now().saturating_duration_since(deadline);
        if late > Duration::ZERO {
            shared.lock().expect("shared lock").misses += 1;
            if late > period {
                deadline = Instant::now();
            }
        } else {
            std::thread::sleep(deadline - Instant::now());
        }
        deadline += period;
    }
    // Leaving (SIGTERM, SIGINT): every drive quick-stops and holds where it is.
    quick_stop_all(&mut buses);
    info!(
        cycles_held_for_feedback = held_cycles,
        "drives quick-stopped: holding"
    );
    Ok(())
}
