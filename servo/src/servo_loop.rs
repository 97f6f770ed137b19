//! The whole servo process without its I/O: bring-up of every bus, then the control cycle with
//! its safety checks. Frames received, plans, IMU orientations and the time go in; the frames to
//! send and the events (state, status, step completions, refusals, faults) come out. The shell
//! (`node`) only moves frames and messages and keeps time, so everything here is tested against
//! simulated drives without a network, a clock or a kernel CAN stack.
//!
//! What the loop owns beside [`ServoCore`]'s interpolation and touchdown: the drives' feedback
//! per bus, the SYNC-answer gate (the plan moves on only with every drive's answer to the SYNC
//! that carried the last new commands), heartbeat and EMCY supervision, the quick stop, and the
//! leg odometry levelled by the IMU.

use hexapod_bridge::canopen::sdo::{Address, Request};
use hexapod_bridge::canopen::{sync_frame, Emcy, Function, NodeId};
use hexapod_bridge::cia402::{controlword, object, State};
use hexapod_bridge::master::{
    command_frame, BringUp, BringUpError, DriveFeedback, DriveSetup, HeartbeatMonitor,
    HeartbeatProducer, MasterHeartbeat,
};
use hexapod_bridge::units::{Scaling, UnitError};
use hexapod_bridge::CanFrame;
use hexapod_model::config::RobotConfig;
use hexapod_model::messages::{
    Header, OperatorAck, OperatorCommand, OperatorGoal, OperatorVerb, RobotState, ServoStatus,
    StepComplete, StepPhase, StepPlan, Time, GROUND_FRAME,
};
use hexapod_model::stats::{Histogram, Window};
use hexapod_model::{BodyPose, KinematicsError, LegId, RobotKinematics, Screws, YawPitchRoll};
use nalgebra::Vector3;
use thiserror::Error;

use crate::answers::SyncAnswers;
use crate::core::{PlanRejected, ServoCore, ServoFault};
use crate::odometry::{LegOdometry, OdometryError, TILT_TIME_CONSTANT_S};
use crate::stand_up::{StandUp, StandUpEvent, StandUpStage};

/// How long a bring-up that fails is started again while the drives may still be booting.
pub const BOOT_WAIT_MS: u64 = 10_000;
/// The pause before a failed bring-up is started again.
pub const BRING_UP_RETRY_MS: u64 = 200;
/// The bring-up's time-out for reaching Operation enabled (one SDO's is robot.toml's).
const ENABLE_TIMEOUT_MS: u64 = 2000;
/// Frames kept per bus for a bring-up still to come (boot-ups and heartbeats of its drives).
const INBOX_FRAMES: usize = 4096;
/// Plans kept between cycles: more than the planner ever sends in one.
const PLAN_QUEUE: usize = 8;
/// The robot state's period (100 Hz) and the status's (1 Hz), nanoseconds.
const STATE_PERIOD_NS: u64 = 10_000_000;
const STATUS_PERIOD_NS: u64 = 1_000_000_000;

/// A plan is as old as the robot state it was made from, by the servo's clock at `now_ns`: no
/// older than `max_age_s`, and no further ahead (the planner's host's clock is off).
fn plan_age_check(plan: &StepPlan, now_ns: u64, max_age_s: f64) -> Result<(), PlanRejected> {
    let age_s = (now_ns as f64 - plan.header.timestamp.as_nanos() as f64) * 1e-9;
    if age_s > max_age_s {
        Err(PlanRejected::TooOld {
            step: plan.step_index,
            age_s,
            max_age_s,
        })
    } else if -age_s > max_age_s {
        Err(PlanRejected::FromTheFuture {
            step: plan.step_index,
            ahead_s: -age_s,
            max_age_s,
        })
    } else {
        Ok(())
    }
}

/// Whether cycle `cycles` (counted from 1) of `cycle_ns` each is the first to reach a new
/// multiple of `period_ns`: a message of that period, on average at its rate whatever the cycle
/// rate (at 250 Hz the state comes after 12 and 8 ms in turn).
fn due(cycles: u64, cycle_ns: u64, period_ns: u64) -> bool {
    let elapsed_ns = cycles * cycle_ns;
    elapsed_ns / period_ns > elapsed_ns.saturating_sub(cycle_ns) / period_ns
}

/// One drive of a bus: its node id and the leg and screw it moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DriveAt {
    pub node: NodeId,
    /// Leg index, 0-5.
    pub leg: usize,
    /// Screw index, 0-2.
    pub screw: usize,
}

/// One CAN bus: its interface and its drives in node-id order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BusLayout {
    pub interface: String,
    pub drives: Vec<DriveAt>,
}

impl BusLayout {
    /// The buses of robot.toml, in interface-name order, each with its drives in node order.
    pub fn of_robot(config: &RobotConfig) -> Result<Vec<BusLayout>, ServoSetupError> {
        let mut buses: Vec<BusLayout> = Vec::new();
        for (leg, hip) in config.legs.iter().enumerate() {
            let k = match buses.iter().position(|b| b.interface == hip.can_interface) {
                Some(k) => k,
                None => {
                    buses.push(BusLayout {
                        interface: hip.can_interface.clone(),
                        drives: Vec::new(),
                    });
                    buses.len() - 1
                }
            };
            for (screw, id) in hip.node_ids.iter().enumerate() {
                let node = NodeId::new(*id).map_err(|_| ServoSetupError::NodeId {
                    leg: leg as u8 + 1,
                    id: *id,
                })?;
                buses[k].drives.push(DriveAt { node, leg, screw });
            }
        }
        buses.sort_by(|a, b| a.interface.cmp(&b.interface));
        for bus in &mut buses {
            bus.drives.sort_by_key(|d| d.node);
        }
        Ok(buses)
    }
}

/// Where the robot stands at the start.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StartPose {
    pub x_m: f64,
    pub y_m: f64,
    pub yaw_rad: f64,
}

/// The time of one call: the drives' clock (simulated milliseconds, monotonic, for bring-up
/// time-outs and heartbeats) and the stamp of the messages made in it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tick {
    pub drive_ms: u64,
    pub stamp_ns: u64,
}

/// The SDO write that turns a drive's watch of the master's heartbeat off (0x1016:1 = 0).
fn stop_watching_the_master() -> Request {
    Request::Download {
        at: Address {
            index: object::CONSUMER_HEARTBEAT_TIME,
            subindex: 1,
        },
        data: 0u32.to_le_bytes().to_vec(),
    }
}

/// Why the loop could not be set up.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ServoSetupError {
    #[error("robot.toml: leg {leg}: node id {id} is not a CANopen node id (1-127)")]
    NodeId { leg: u8, id: u8 },
    #[error("robot.toml: the screw bounds do not fit the drives' counts: {0}")]
    Limits(#[source] UnitError),
    #[error("robot.toml: drives.master_node_id {0} is not a CANopen node id (1-127)")]
    MasterNodeId(u8),
    #[error(
        "robot.toml: the drives' heartbeat time-out, {0} ms, does not fit 0x1016 (at most 65535 ms)"
    )]
    HeartbeatTimeout(u64),
}

/// Why the loop ended before it could run the robot.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ServoError {
    #[error("bring-up of bus {interface}: {source}")]
    BringUp {
        interface: String,
        #[source]
        source: BringUpError,
    },
    #[error("bus {interface}: drive {node} reported no position at bring-up")]
    NoPosition { interface: String, node: u8 },
    #[error("leg {leg}: the screws at bring-up have no foot position: {source}")]
    Standing {
        leg: u8,
        #[source]
        source: KinematicsError,
    },
    #[error("leg odometry at bring-up: {0}")]
    Odometry(#[source] OdometryError),
    #[error("the stand-up at bring-up: {0}")]
    StandUp(#[source] ServoFault),
}

/// What happened in a call, for the shell to publish or log.
#[derive(Debug, Clone, PartialEq)]
pub enum ServoEvent {
    /// A bring-up failed while the drives may still be booting; it starts again.
    BringUpRetry {
        interface: String,
        error: BringUpError,
    },
    /// Every drive of a bus is in Operation enabled.
    BusUp {
        interface: String,
        drives: usize,
    },
    /// Every bus is up: the control cycle runs from now on, the stand-up first.
    Running,
    /// What the stand-up did (a foot found the ground, the body lifts, levels).
    StandUp(StandUpEvent),
    /// Stood up and levelled: the walk's servo core takes plans from now on.
    StoodUp {
        body: BodyPose,
    },
    PlanAccepted {
        step_index: u64,
    },
    /// The plan taken last, again (the planner republishes a plan until it sees the step
    /// start): nothing to do, and no refusal.
    PlanRepeated {
        step_index: u64,
    },
    PlanRefused(PlanRejected),
    /// The first fault: every drive is quick-stopped from this cycle on.
    QuickStop(ServoFault),
    /// The servo's contact state changed; the commanded feet's heights in the plan's frame.
    ContactsChanged {
        step_index: u64,
        contacts: [bool; 6],
        commanded_feet_z_m: [Option<f64>; 6],
    },
    /// The leg odometry could not fit the body (the last estimate stands); once per spell.
    OdometryFailed(OdometryError),
    StepComplete(StepComplete),
    State(RobotState),
    Status(ServoStatus),
    /// The loop stopped on request: every drive was quick-stopped.
    Stopped {
        cycles_held_for_feedback: u64,
    },
}

/// What a call sends: one burst per bus (in [`BusLayout`] order; empty: nothing to send) and
/// its events. Kept by the shell and cleared by each call, so a cycle allocates nothing new.
#[derive(Debug, Default)]
pub struct Outbox {
    pub bursts: Vec<Vec<CanFrame>>,
    pub events: Vec<ServoEvent>,
}

impl Outbox {
    fn reset(&mut self, buses: usize) {
        self.bursts.resize_with(buses, Vec::new);
        self.bursts.iter_mut().for_each(Vec::clear);
        self.events.clear();
    }
}

/// One bus's drives and what the loop knows of them.
#[derive(Debug, Clone)]
struct Bus {
    layout: BusLayout,
    /// What each drive last reported, in layout order.
    feedback: Vec<DriveFeedback>,
    /// The drives' answers to the control loop's SYNCs (TPDO1), counted SYNC by SYNC.
    sync_answers: SyncAnswers,
    heartbeats: HeartbeatMonitor,
    /// Frames waiting for this bus's bring-up.
    inbox: Vec<CanFrame>,
    up: bool,
}

impl Bus {
    fn drive(&self, node: NodeId) -> Option<usize> {
        self.layout.drives.iter().position(|d| d.node == node)
    }

    /// Quick stop to every drive, then the SYNC that makes it take effect (RPDO1 is
    /// synchronous).
    fn quick_stop(&mut self, burst: &mut Vec<CanFrame>) {
        burst.clear();
        burst.extend(
            self.layout
                .drives
                .iter()
                .map(|d| command_frame(d.node, controlword::QUICK_STOP, 0)),
        );
        burst.push(sync_frame());
        self.sync_answers.sync_sent();
    }
}

#[derive(Debug, Clone)]
struct BringingUp {
    bus: usize,
    bring_up: BringUp,
    /// The frames of the bring-up's next poll.
    pending: Vec<CanFrame>,
    first_try_ms: u64,
    /// A failed attempt starts again at this time.
    retry_at_ms: Option<u64>,
}

#[derive(Debug, Clone)]
struct Running {
    /// Before the first step; `None` once stood up.
    stand_up: Option<Box<StandUp>>,
    core: ServoCore,
    odometry: LegOdometry,
    odometry_failed: bool,
    /// The measured screws, as last reported.
    screws_m: Screws,
    cycles: u64,
    held_cycles: u64,
    quick_stopped: bool,
}

#[derive(Debug, Clone)]
enum Stage {
    BringingUp(BringingUp),
    Running(Box<Running>),
    Stopped,
}

/// Cycle times and deadline misses, as the shell measured them, for the status.
#[derive(Debug, Clone)]
struct CycleStats {
    work_us: Vec<f64>,
    /// Every cycle's work over the run, to the microsecond up to 20 ms.
    run_work_us: Histogram,
    misses: u64,
    /// From each plan's put to its arrival here, the last [`PLAN_LATENCIES`].
    plan_latency_ms: Window,
}

impl Default for CycleStats {
    fn default() -> Self {
        Self {
            work_us: Vec::new(),
            run_work_us: Histogram::new(1.0, 20_000.0),
            misses: 0,
            plan_latency_ms: Window::new(PLAN_LATENCIES),
        }
    }
}

/// Plan latencies kept for the status's percentiles: a long walk's worth.
const PLAN_LATENCIES: usize = 4096;

/// The servo process's logic.
#[derive(Debug, Clone)]
pub struct ServoLoop {
    model: RobotKinematics,
    config: RobotConfig,
    transport: String,
    scaling: Scaling,
    limits_counts: [i32; 2],
    start: StartPose,
    buses: Vec<Bus>,
    stage: Stage,
    /// The master's heartbeat, as the drives are told to watch it.
    master_heartbeat: MasterHeartbeat,
    heartbeat: HeartbeatProducer,
    imu: Option<YawPitchRoll>,
    plans: Vec<StepPlan>,
    /// Plans dropped because the queue was full.
    plans_dropped: u64,
    plans_received: u64,
    plans_refused: u64,
    plans_repeated: u64,
    /// The last plan taken, by its step and envelope: the same plan again is a repeat.
    last_accepted: Option<(u64, Header)>,
    stats: CycleStats,
    /// The control period, nanoseconds of the drives' clock.
    cycle_ns: u64,
    state_seq: u64,
    status_seq: u64,
    operator: OperatorState,
}

/// What operators have said: paused or not, a stop asked for, the last command and goal (both
/// in the status), and whether a status is owed at once (the acknowledgement).
#[derive(Debug, Clone, Default)]
struct OperatorState {
    paused: bool,
    stop: Option<String>,
    last: Option<OperatorAck>,
    goal: Option<OperatorGoal>,
    status_owed: bool,
}

/// An operator's command, as the servo takes it.
#[derive(Debug, Clone, PartialEq)]
pub enum OperatorInput {
    /// A new goal: the planner follows it; the servo keeps it in its status for a restarted
    /// planner.
    Goal(OperatorGoal),
    /// Finish the step under way, then take no new plan until resumed.
    Pause(OperatorCommand),
    Resume(OperatorCommand),
    /// Quick-stop every drive in the next cycle.
    Stop(OperatorCommand),
}

impl ServoLoop {
    /// The loop for `buses`, bringing up the first at `now_ms`; `transport` names the CAN
    /// transport for the status.
    pub fn new(
        model: RobotKinematics,
        config: &RobotConfig,
        buses: Vec<BusLayout>,
        start: StartPose,
        transport: &str,
        now_ms: u64,
    ) -> Result<Self, ServoSetupError> {
        let scaling = Scaling {
            metres_per_count: config.drives.metres_per_count,
        };
        let min_m = config
            .leg
            .screw_min_m
            .iter()
            .fold(f64::INFINITY, |a, b| a.min(*b));
        let max_m = config.leg.screw_max_m.iter().fold(0.0f64, |a, b| a.max(*b));
        let limits_counts = [
            scaling.counts(min_m).map_err(ServoSetupError::Limits)?,
            scaling.counts(max_m).map_err(ServoSetupError::Limits)?,
        ];
        let cycle_hz = config.drives.cycle_hz;
        let d = &config.drives;
        let master_node = NodeId::new(d.master_node_id)
            .map_err(|_| ServoSetupError::MasterNodeId(d.master_node_id))?;
        let master_heartbeat = MasterHeartbeat {
            node: master_node,
            timeout_ms: u16::try_from(d.heartbeat_timeout_ms())
                .map_err(|_| ServoSetupError::HeartbeatTimeout(d.heartbeat_timeout_ms()))?,
        };
        let buses: Vec<Bus> = buses
            .into_iter()
            .map(|layout| Bus {
                feedback: vec![DriveFeedback::default(); layout.drives.len()],
                // Counted from the control loop on.
                sync_answers: SyncAnswers::new(layout.drives.len()),
                heartbeats: HeartbeatMonitor::default(),
                inbox: Vec::new(),
                up: false,
                layout,
            })
            .collect();
        let mut servo = Self {
            model,
            config: config.clone(),
            transport: transport.to_string(),
            scaling,
            limits_counts,
            start,
            buses,
            stage: Stage::Stopped,
            master_heartbeat,
            heartbeat: HeartbeatProducer::new(master_node, d.heartbeat_ms),
            imu: None,
            plans: Vec::new(),
            plans_dropped: 0,
            plans_received: 0,
            plans_refused: 0,
            plans_repeated: 0,
            last_accepted: None,
            stats: CycleStats::default(),
            cycle_ns: ((1e9 / cycle_hz).round() as u64).max(1),
            state_seq: 0,
            status_seq: 0,
            operator: OperatorState::default(),
        };
        servo.stage = servo.bring_up_bus(0, now_ms, now_ms);
        Ok(servo)
    }

    /// The buses, in the order of [`Outbox::bursts`] and of `bus` arguments.
    pub fn buses(&self) -> impl Iterator<Item = &BusLayout> {
        self.buses.iter().map(|b| &b.layout)
    }

    pub fn is_running(&self) -> bool {
        matches!(self.stage, Stage::Running(_))
    }

    /// How long the shell waits between calls: a millisecond while bringing up, a control
    /// period once running, seconds of the drives' clock.
    pub fn period_s(&self) -> f64 {
        match self.stage {
            Stage::Running(_) => 1.0 / self.config.drives.cycle_hz,
            _ => 1e-3,
        }
    }

    /// The servo core, once running.
    pub fn core(&self) -> Option<&ServoCore> {
        match &self.stage {
            Stage::Running(r) => Some(&r.core),
            _ => None,
        }
    }

    /// The body pose by leg odometry once running (where the stand-up moves it before).
    pub fn body(&self) -> Option<BodyPose> {
        match &self.stage {
            Stage::Running(r) => Some(
                r.stand_up
                    .as_ref()
                    .map_or_else(|| r.odometry.body(), |s| s.body()),
            ),
            _ => None,
        }
    }

    /// The stand-up, until the robot has stood up.
    pub fn stand_up(&self) -> Option<&StandUp> {
        match &self.stage {
            Stage::Running(r) => r.stand_up.as_deref(),
            _ => None,
        }
    }

    /// The phase the robot state reports, once running.
    pub fn phase(&self) -> Option<StepPhase> {
        match &self.stage {
            Stage::Running(r) => Some(self.phase_of(r)),
            _ => None,
        }
    }

    /// The fault the robot stopped for, if any.
    pub fn fault(&self) -> Option<&ServoFault> {
        self.core().and_then(ServoCore::current_fault)
    }

    /// A bus still owing answers to the SYNC of the last new commands, which the shell waits
    /// on (up to half a period) before the cycle; `None` when nothing is owed.
    pub fn awaiting_answers(&self) -> Option<usize> {
        match &self.stage {
            Stage::Running(r) if r.core.current_fault().is_none() => {
                self.buses.iter().position(|b| !b.sync_answers.answered())
            }
            _ => None,
        }
    }

    /// Plans queued for the next cycle.
    pub fn plan(&mut self, plan: StepPlan) {
        self.plans_received += 1;
        if self.plans.len() >= PLAN_QUEUE {
            self.plans.remove(0);
            self.plans_dropped += 1;
        }
        self.plans.push(plan);
    }

    /// An operator's command; acknowledged in the status of the next cycle.
    pub fn operator(&mut self, input: OperatorInput) {
        let (verb, header, issued_by) = match &input {
            OperatorInput::Goal(g) => (OperatorVerb::Goal, &g.header, &g.issued_by),
            OperatorInput::Pause(c) => (OperatorVerb::Pause, &c.header, &c.issued_by),
            OperatorInput::Resume(c) => (OperatorVerb::Resume, &c.header, &c.issued_by),
            OperatorInput::Stop(c) => (OperatorVerb::Stop, &c.header, &c.issued_by),
        };
        let o = &mut self.operator;
        o.last = Some(OperatorAck {
            verb,
            issued_by: issued_by.clone(),
            timestamp: header.timestamp,
            seq: header.seq,
        });
        o.status_owed = true;
        match input {
            OperatorInput::Goal(goal) => o.goal = Some(goal),
            OperatorInput::Pause(_) => o.paused = true,
            OperatorInput::Resume(_) => o.paused = false,
            OperatorInput::Stop(c) => {
                o.stop.get_or_insert(c.issued_by);
            }
        }
    }

    /// Whether an operator has paused the walk.
    pub fn paused(&self) -> bool {
        self.operator.paused
    }

    /// The IMU's orientation, which levels the odometry's roll and pitch.
    pub fn imu(&mut self, orientation: YawPitchRoll) {
        self.imu = Some(orientation);
    }

    /// A frame from bus `bus` at `now_ms`: a heartbeat, an EMCY (a fault unless it is the
    /// no-error one) or a drive's feedback (TPDO1 counts as its answer to the SYNC). Frames of
    /// a bus not yet brought up wait for its bring-up.
    pub fn receive(&mut self, bus: usize, frame: &CanFrame, now_ms: u64) {
        let Some(b) = self.buses.get_mut(bus) else {
            return;
        };
        if !b.up {
            if b.inbox.len() >= INBOX_FRAMES {
                b.inbox.remove(0);
            }
            b.inbox.push(*frame);
            return;
        }
        b.heartbeats.receive(frame, now_ms);
        let mut faults = Vec::new();
        if let Ok((node, emcy)) = Emcy::parse(frame) {
            if emcy.error_code != Emcy::NO_ERROR {
                faults.push(ServoFault::Emcy {
                    interface: b.layout.interface.clone(),
                    node: node.get(),
                    error_code: emcy.error_code,
                });
            }
        }
        if let Some((Function::Tpdo(pdo), Some(node))) = Function::of(frame.id()) {
            if let Some(k) = b.drive(node) {
                if b.feedback[k].update(node, frame) && pdo == 1 {
                    b.sync_answers.answer(k);
                }
                if b.feedback[k].state() == Some(State::Fault) {
                    faults.push(ServoFault::DriveFault {
                        interface: b.layout.interface.clone(),
                        node: node.get(),
                    });
                }
            }
        }
        for fault in faults {
            self.stop_for(fault);
        }
    }

    /// A transport error on bus `bus`: the robot stops.
    pub fn bus_error(&mut self, bus: usize, detail: &str) {
        let interface = self
            .buses
            .get(bus)
            .map_or_else(|| format!("#{bus}"), |b| b.layout.interface.clone());
        self.stop_for(ServoFault::Bus {
            interface,
            detail: detail.to_string(),
        });
    }

    fn stop_for(&mut self, fault: ServoFault) {
        if let Stage::Running(r) = &mut self.stage {
            r.core.fault(fault);
        }
    }

    /// How long a plan took from its publisher to this process (the shell's measurement, by
    /// the Zenoh timestamp it was put with), for the status.
    pub fn plan_latency(&mut self, latency_ms: f64) {
        // A non-finite latency is not kept.
        self.stats.plan_latency_ms.push(latency_ms);
    }

    /// How long the last cycle's work took and whether it missed its deadline (the shell's
    /// measurements), for the status.
    pub fn record_cycle(&mut self, work_us: f64, missed: bool) {
        self.stats.work_us.push(work_us);
        self.stats.run_work_us.push(work_us);
        self.stats.misses += u64::from(missed);
    }

    /// One call: a bring-up poll while bringing up, a control cycle once running.
    pub fn step(&mut self, tick: Tick, out: &mut Outbox) -> Result<(), ServoError> {
        out.reset(self.buses.len());
        match std::mem::replace(&mut self.stage, Stage::Stopped) {
            Stage::BringingUp(b) => {
                self.stage = self.bring_up_step(b, tick.drive_ms, out)?;
                if self.is_running() {
                    out.events.push(ServoEvent::Running);
                }
            }
            Stage::Running(mut r) => {
                self.cycle(&mut r, tick, out);
                self.stage = Stage::Running(r);
            }
            Stage::Stopped => {}
        }
        // The master's heartbeat on every bus brought up, which its drives watch: when it
        // stops (this process gone), they run their fault reaction by themselves.
        if !matches!(self.stage, Stage::Stopped) {
            if let Some(beat) = self.heartbeat.due(tick.drive_ms) {
                for (bus, burst) in self.buses.iter().zip(&mut out.bursts) {
                    if bus.up {
                        burst.push(beat);
                    }
                }
            }
        }
        Ok(())
    }

    /// Leave: every drive quick-stops and holds where it is.
    pub fn stop(&mut self, out: &mut Outbox) {
        out.reset(self.buses.len());
        let held = match &self.stage {
            Stage::Running(r) => r.held_cycles,
            _ => 0,
        };
        for (bus, burst) in self.buses.iter_mut().zip(&mut out.bursts) {
            if bus.up {
                bus.quick_stop(burst);
                // Leaving in good order, the master tells its drives to stop watching its
                // heartbeat: a stop is not a loss, and they hold quick-stopped, not faulted.
                burst.extend(
                    bus.layout
                        .drives
                        .iter()
                        .filter_map(|d| stop_watching_the_master().frame(d.node).ok()),
                );
            }
        }
        out.events.push(ServoEvent::Stopped {
            cycles_held_for_feedback: held,
        });
        self.stage = Stage::Stopped;
    }

    fn setups(&self, bus: usize) -> Vec<DriveSetup> {
        let d = &self.config.drives;
        let window = (d.following_window_m / d.metres_per_count) as u32;
        self.buses[bus]
            .layout
            .drives
            .iter()
            .map(|drive| DriveSetup {
                node: drive.node,
                heartbeat_ms: d.heartbeat_ms,
                master_heartbeat: Some(self.master_heartbeat),
                limits_counts: self.limits_counts,
                following_window_counts: window,
            })
            .collect()
    }

    fn bring_up_bus(&self, bus: usize, now_ms: u64, first_try_ms: u64) -> Stage {
        let sdo_timeout_ms = u64::from(self.config.drives.sdo_timeout_ms);
        let (bring_up, pending) =
            BringUp::start(self.setups(bus), now_ms, sdo_timeout_ms, ENABLE_TIMEOUT_MS);
        Stage::BringingUp(BringingUp {
            bus,
            bring_up,
            pending,
            first_try_ms,
            retry_at_ms: None,
        })
    }

    /// Send what the bring-up asked for, then poll it with what came back. Drives may still
    /// be booting: a bring-up that fails is started again until [`BOOT_WAIT_MS`] is over,
    /// and then its error (naming the drive) stands.
    fn bring_up_step(
        &mut self,
        mut b: BringingUp,
        now_ms: u64,
        out: &mut Outbox,
    ) -> Result<Stage, ServoError> {
        let interface = self.buses[b.bus].layout.interface.clone();
        if let Some(at) = b.retry_at_ms {
            if now_ms < at {
                return Ok(Stage::BringingUp(b));
            }
            // The failed attempt's answers are no answers to the new one.
            self.buses[b.bus].inbox.clear();
            return Ok(self.bring_up_bus(b.bus, now_ms, b.first_try_ms));
        }
        if !b.pending.is_empty() {
            out.bursts[b.bus].append(&mut b.pending);
            return Ok(Stage::BringingUp(b));
        }
        let received = std::mem::take(&mut self.buses[b.bus].inbox);
        match b.bring_up.poll(&received, now_ms) {
            Ok(frames) => b.pending = frames,
            Err(error) if now_ms.saturating_sub(b.first_try_ms) < BOOT_WAIT_MS => {
                out.events
                    .push(ServoEvent::BringUpRetry { interface, error });
                b.retry_at_ms = Some(now_ms + BRING_UP_RETRY_MS);
                return Ok(Stage::BringingUp(b));
            }
            Err(source) => return Err(ServoError::BringUp { interface, source }),
        }
        if !b.bring_up.done() {
            // Sent now: the next call polls with what a whole period brought back.
            out.bursts[b.bus].append(&mut b.pending);
            return Ok(Stage::BringingUp(b));
        }
        let bus = &mut self.buses[b.bus];
        for (k, drive) in bus.layout.drives.iter().enumerate() {
            bus.feedback[k] = b.bring_up.feedback(drive.node).copied().unwrap_or_default();
            bus.heartbeats.watch(drive.node, now_ms);
        }
        bus.sync_answers = SyncAnswers::new(bus.layout.drives.len());
        bus.up = true;
        out.events.push(ServoEvent::BusUp {
            interface,
            drives: bus.layout.drives.len(),
        });
        // Frames that came meanwhile are this bus's first feedback.
        for frame in std::mem::take(&mut bus.inbox) {
            self.receive(b.bus, &frame, now_ms);
        }
        if b.bus + 1 < self.buses.len() {
            return Ok(self.bring_up_bus(b.bus + 1, now_ms, now_ms));
        }
        self.start_running().map(|r| Stage::Running(Box::new(r)))
    }

    /// The present screws, and the body held on its stand over them at the start pose: the
    /// ground frame's origin is the ground the feet would stand on there, level.
    fn start_running(&self) -> Result<Running, ServoError> {
        let mut screws = [[0.0; 3]; 6];
        for bus in &self.buses {
            for (drive, feedback) in bus.layout.drives.iter().zip(&bus.feedback) {
                let counts = feedback.position_counts.ok_or(ServoError::NoPosition {
                    interface: bus.layout.interface.clone(),
                    node: drive.node.get(),
                })?;
                screws[drive.leg][drive.screw] = self.scaling.metres(counts);
            }
        }
        let mut feet_z_m = 0.0;
        for leg in LegId::all() {
            feet_z_m += self
                .model
                .foot_body_from_screws(leg, &screws[leg.index()])
                .map_err(|source| ServoError::Standing {
                    leg: leg.number(),
                    source,
                })?
                .z
                / 6.0;
        }
        let s = self.start;
        let stand = BodyPose::new(
            Vector3::new(s.x_m, s.y_m, -feet_z_m),
            YawPitchRoll::new(s.yaw_rad, 0.0, 0.0),
        );
        let c = &self.config;
        let stand_up = StandUp::new(
            self.model.clone(),
            c.touchdown.clone(),
            c.stand_up.clone(),
            c.drives.cycle_hz,
            screws,
            stand,
        )
        .map_err(ServoError::StandUp)?;
        let (core, odometry) = self
            .walk_from(screws, &screws, stand)
            .map_err(ServoError::Odometry)?;
        Ok(Running {
            stand_up: Some(Box::new(stand_up)),
            core,
            odometry,
            odometry_failed: false,
            screws_m: screws,
            cycles: 0,
            held_cycles: 0,
            quick_stopped: false,
        })
    }

    /// The walk's servo core from the commands, and its odometry from the measured screws,
    /// the body standing at `body`.
    fn walk_from(
        &self,
        commands_m: Screws,
        measured_m: &Screws,
        body: BodyPose,
    ) -> Result<(ServoCore, LegOdometry), OdometryError> {
        let c = &self.config;
        let core = ServoCore::new(
            self.model.clone(),
            c.touchdown.clone(),
            c.drives.cycle_hz,
            commands_m,
            body,
            0,
        );
        let odometry = LegOdometry::standing(self.model.clone(), body, measured_m)?;
        Ok((core, odometry))
    }

    /// Stood up: the walk's core and odometry take over from the levelled stance.
    fn stood_up(&self, r: &mut Running, out: &mut Outbox) {
        let Some(stand_up) = r.stand_up.take_if(|s| s.stage() == StandUpStage::Ready) else {
            return;
        };
        let body = stand_up.body();
        match self.walk_from(*stand_up.commands_m(), &r.screws_m, body) {
            Ok((core, odometry)) => {
                r.core = core;
                r.odometry = odometry;
                out.events.push(ServoEvent::StoodUp { body });
            }
            Err(e) => {
                let fault = match e {
                    OdometryError::Kinematics { leg, source } => ServoFault::Kinematics {
                        leg,
                        reason: format!("the stood-up stance: {source}"),
                    },
                    OdometryError::TooFewContacts(_) | OdometryError::Degenerate => {
                        ServoFault::DegenerateStance
                    }
                };
                r.core.fault(fault.clone());
                out.events.push(ServoEvent::QuickStop(fault));
                r.quick_stopped = true;
                r.stand_up = Some(stand_up);
            }
        }
    }

    /// The phase the state reports: standing up until the walk's core takes over.
    fn phase_of(&self, r: &Running) -> StepPhase {
        match &r.stand_up {
            Some(_) if r.core.current_fault().is_some() => StepPhase::Fault,
            Some(_) => StepPhase::StandingUp,
            None => r.core.phase(),
        }
    }

    /// One control cycle, on the feedback received since the last.
    fn cycle(&mut self, r: &mut Running, tick: Tick, out: &mut Outbox) {
        let now_ms = tick.drive_ms;
        let mut currents = [[0.0; 3]; 6];
        for bus in &self.buses {
            for (drive, f) in bus.layout.drives.iter().zip(&bus.feedback) {
                currents[drive.leg][drive.screw] = f64::from(f.current_per_mille.unwrap_or(0));
                if let Some(p) = f.position_counts {
                    r.screws_m[drive.leg][drive.screw] = self.scaling.metres(p);
                }
            }
        }
        let heartbeat_timeout_ms = self.config.drives.heartbeat_timeout_ms();
        for bus in &self.buses {
            if let Err(lost) = bus.heartbeats.check(now_ms, heartbeat_timeout_ms) {
                r.core.fault(ServoFault::Heartbeat {
                    interface: bus.layout.interface.clone(),
                    source: lost,
                });
            }
            if let Some((node, state)) = bus.heartbeats.first_not_operational() {
                r.core.fault(ServoFault::NotOperational {
                    interface: bus.layout.interface.clone(),
                    node: node.get(),
                    state,
                });
            }
        }
        if let Some(issued_by) = &self.operator.stop {
            if r.core.current_fault().is_none() {
                r.core.fault(ServoFault::OperatorStop {
                    issued_by: issued_by.clone(),
                });
            }
        }
        // Paused, plans wait (the newest kept) for the resume; the step under way goes on.
        let plans = if self.operator.paused {
            0
        } else {
            self.plans.len()
        };
        let max_age_s = self.config.drives.plan_max_age_s;
        let standing_up = r.stand_up.is_some();
        for plan in self.plans.drain(..plans) {
            let repeat = (plan.step_index, plan.header.clone());
            if self.last_accepted.as_ref() == Some(&repeat) {
                self.plans_repeated += 1;
                out.events.push(ServoEvent::PlanRepeated {
                    step_index: plan.step_index,
                });
                continue;
            }
            let taken = plan_age_check(&plan, tick.stamp_ns, max_age_s).and_then(|()| {
                if standing_up {
                    Err(PlanRejected::Busy(StepPhase::StandingUp))
                } else {
                    r.core.accept_plan(&plan)
                }
            });
            out.events.push(match taken {
                Ok(()) => {
                    self.last_accepted = Some(repeat);
                    ServoEvent::PlanAccepted {
                        step_index: plan.step_index,
                    }
                }
                Err(e) => {
                    self.plans_refused += 1;
                    ServoEvent::PlanRefused(e)
                }
            });
        }
        let step_before = r.core.step_index();
        let contacts_before = r.core.contacts();
        // The plan moves on only with every drive's answer to the SYNC that carried the last
        // new commands in hand: a leg reaching for the ground must not go on blind while its
        // feedback is late (a loaded virtual bus; on a CAN bus the answers come within the
        // cycle). Until then the last commands are repeated, with the SYNC that keeps the
        // drives in step.
        let answered = self.buses.iter().all(|b| b.sync_answers.answered());
        let result = if answered || r.core.current_fault().is_some() {
            // The commands of this cycle go out with the next SYNC: its answers are awaited.
            for bus in &mut self.buses {
                bus.sync_answers.await_next_sync();
            }
            match (&mut r.stand_up, r.core.current_fault()) {
                (Some(_), Some(fault)) => Err(fault.clone()),
                (Some(stand_up), None) => stand_up.cycle(&currents).map(|(commands, happened)| {
                    out.events
                        .extend(happened.into_iter().map(ServoEvent::StandUp));
                    commands
                }),
                (None, _) => r.core.cycle(&currents, &r.screws_m),
            }
        } else {
            r.held_cycles += 1;
            Ok(match &r.stand_up {
                Some(stand_up) => *stand_up.commands_m(),
                None => *r.core.commands_m(),
            })
        };
        let targets = result.and_then(|commands| self.targets_counts(&commands));
        match targets {
            Ok(targets) => {
                // Each bus's targets and then its SYNC, as one burst.
                for (bus, burst) in self.buses.iter_mut().zip(&mut out.bursts) {
                    burst.extend(bus.layout.drives.iter().map(|d| {
                        command_frame(
                            d.node,
                            controlword::ENABLE_OPERATION,
                            targets[d.leg][d.screw],
                        )
                    }));
                    burst.push(sync_frame());
                    bus.sync_answers.sync_sent();
                }
            }
            Err(fault) => {
                if !r.quick_stopped {
                    r.core.fault(fault.clone());
                    out.events.push(ServoEvent::QuickStop(fault));
                    r.quick_stopped = true;
                }
                // Every cycle: quick stop to every drive, and the SYNC that makes synchronous
                // RPDOs take effect.
                for (bus, burst) in self.buses.iter_mut().zip(&mut out.bursts) {
                    bus.quick_stop(burst);
                }
            }
        }
        if r.core.contacts() != contacts_before {
            let body = r.core.planned_body();
            let commands = r.core.commands_m();
            out.events.push(ServoEvent::ContactsChanged {
                step_index: r.core.step_index(),
                contacts: r.core.contacts(),
                commanded_feet_z_m: std::array::from_fn(|i| {
                    self.model
                        .foot_body_from_screws(LegId::from_index(i), &commands[i])
                        .ok()
                        .map(|f| body.body_to_ground(&f).z)
                }),
            });
        }
        self.stood_up(r, out);
        // The robot state from the measured screws: the body by leg odometry, levelled by
        // the IMU with a time constant long against its noise, short against the tilt the
        // legs' estimate picks up over a step. Standing up, the body is where the stand-up
        // moves it (on the stand, then over the feet it found).
        if r.stand_up.is_none() {
            match r
                .odometry
                .update(&r.screws_m, r.core.contacts(), r.core.load_onset_cycles())
            {
                Ok(_) => r.odometry_failed = false,
                Err(e) => {
                    if !r.odometry_failed {
                        out.events.push(ServoEvent::OdometryFailed(e));
                    }
                    r.odometry_failed = true;
                }
            }
            if let Some(reference) = self.imu {
                let tilt_gain = (1.0 / self.config.drives.cycle_hz / TILT_TIME_CONSTANT_S).min(1.0);
                r.odometry.level_toward(&reference, tilt_gain);
            }
        }
        let (body, contacts) = match &r.stand_up {
            Some(stand_up) => (stand_up.body(), stand_up.contacts()),
            None => (r.odometry.body(), r.core.contacts()),
        };
        let timestamp = Time::from_nanos(tick.stamp_ns);
        if r.core.step_index() != step_before {
            // The touchdown configuration, for the next plan.
            out.events.push(ServoEvent::StepComplete(StepComplete {
                header: Header::new(timestamp, step_before, GROUND_FRAME),
                step_index: step_before,
                screws_m: r.screws_m,
                orientation: body.orientation,
            }));
        }
        r.cycles += 1;
        if due(r.cycles, self.cycle_ns, STATE_PERIOD_NS) {
            // Numbered as published, so a subscriber can count what it missed.
            self.state_seq += 1;
            let mut feet_body_m = [[0.0; 3]; 6];
            for l in LegId::all() {
                if let Ok(f) = self.model.foot_body_from_screws(l, &r.screws_m[l.index()]) {
                    feet_body_m[l.index()] = [f.x, f.y, f.z];
                }
            }
            out.events.push(ServoEvent::State(RobotState {
                header: Header::new(timestamp, self.state_seq, GROUND_FRAME),
                screws_m: r.screws_m,
                feet_body_m,
                contacts,
                body_pose: body,
                step_index: r.core.step_index(),
                phase: self.phase_of(r),
            }));
        }
        if std::mem::take(&mut self.operator.status_owed)
            || due(r.cycles, self.cycle_ns, STATUS_PERIOD_NS)
        {
            self.status_seq += 1;
            let mut times = std::mem::take(&mut self.stats.work_us);
            times.sort_by(f64::total_cmp);
            let latency = self.stats.plan_latency_ms.percentiles();
            out.events.push(ServoEvent::Status(ServoStatus {
                header: Header::new(timestamp, self.status_seq, GROUND_FRAME),
                cycle_hz: self.config.drives.cycle_hz,
                cycle_time_p50_us: times.get(times.len() / 2).copied().unwrap_or(0.0),
                cycle_time_max_us: times.last().copied().unwrap_or(0.0),
                run_cycle_time_us: self.stats.run_work_us.percentiles(),
                deadline_misses: self.stats.misses,
                can_transport: self.transport.clone(),
                fault: r.core.current_fault().map(ToString::to_string),
                paused: self.operator.paused,
                operator_ack: self.operator.last.clone(),
                operator_goal: self.operator.goal.clone(),
                plans_received: self.plans_received,
                plans_refused: self.plans_refused,
                plans_repeated: self.plans_repeated,
                peak_accel_lag_m: r.core.peak_accel_lag_m(),
                plan_latency_p50_ms: latency.p50,
                plan_latency_p99_ms: latency.p99,
                plan_latencies: self.stats.plan_latency_ms.len() as u64,
            }));
            times.clear();
            self.stats.work_us = times;
        }
    }

    /// The commands in drive counts; a command the counts cannot hold is a fault.
    fn targets_counts(&self, commands_m: &Screws) -> Result<[[i32; 3]; 6], ServoFault> {
        let mut targets = [[0i32; 3]; 6];
        for (i, leg) in commands_m.iter().enumerate() {
            for (s, length_m) in leg.iter().enumerate() {
                targets[i][s] =
                    self.scaling
                        .counts(*length_m)
                        .map_err(|source| ServoFault::Counts {
                            leg: i as u8 + 1,
                            screw: s + 1,
                            source,
                        })?;
            }
        }
        Ok(targets)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn periodic_messages_keep_their_rate_at_any_cycle_rate() {
        for cycle_hz in [1000u64, 500, 250, 200, 125] {
            let cycle_ns = 1_000_000_000 / cycle_hz;
            let states = (1..=cycle_hz)
                .filter(|k| due(*k, cycle_ns, STATE_PERIOD_NS))
                .count();
            let statuses = (1..=cycle_hz * 3)
                .filter(|k| due(*k, cycle_ns, STATUS_PERIOD_NS))
                .count();
            assert!(
                (99..=100).contains(&states),
                "{states} states a second at {cycle_hz} Hz"
            );
            assert_eq!(statuses, 3, "at {cycle_hz} Hz");
        }
        // At 1 kHz, exactly every tenth cycle.
        assert!((1..=30)
            .filter(|k| due(*k, 1_000_000, STATE_PERIOD_NS))
            .eq([10, 20, 30]));
    }
}
