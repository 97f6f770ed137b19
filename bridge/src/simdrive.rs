//! A simulated CiA 402 servo drive: the CANopen slave (NMT, SDO server, PDOs on SYNC, heartbeat,
//! EMCY) and the object dictionary entries the bridge uses, over a lead-screw plant in cyclic
//! synchronous position mode with speed and acceleration limits, a load force giving motor
//! current, and following-error and position-limit faults. Pure: frames in, frames out, time
//! passed in.

use crate::canopen::pdo::{MappingEntry, PdoConfig, PdoKind, EVENT_DRIVEN, SYNCHRONOUS_EVERY_SYNC};
use crate::canopen::sdo::{AbortCode, Address, Request, Response};
use crate::canopen::{Emcy, Function, NmtCommand, NmtState, NodeId};
use crate::cia402::{object as od, statusword, DriveStateMachine, State};
use crate::frame::CanFrame;

/// The drive's physical and default settings.
#[derive(Debug, Clone, PartialEq)]
pub struct DriveSettings {
    pub node: NodeId,
    pub metres_per_count: f64,
    pub max_speed_m_s: f64,
    pub max_accel_m_s2: f64,
    /// Screw length at power-on.
    pub initial_position_m: f64,
    /// Load force that draws the rated current (1000 per mille).
    pub rated_force_n: f64,
}

impl DriveSettings {
    /// A drive of the robot in `robot.toml`: its scaling, screw limits and rated force.
    pub fn of_robot(
        robot: &hexapod_model::config::RobotConfig,
        node: NodeId,
        initial_position_m: f64,
    ) -> Self {
        Self {
            node,
            metres_per_count: robot.drives.metres_per_count,
            max_speed_m_s: robot.leg.screw_max_speed_m_s,
            max_accel_m_s2: robot.leg.screw_max_accel_m_s2,
            initial_position_m,
            rated_force_n: robot.drives.rated_force_n,
        }
    }
}

/// One PDO's state in the drive.
#[derive(Debug, Clone, PartialEq)]
struct Pdo {
    config: PdoConfig,
    cob_id: u32,
}

impl Pdo {
    fn valid(&self) -> bool {
        self.cob_id & 0x8000_0000 == 0
    }
}

/// The simulated drive.
#[derive(Debug, Clone)]
pub struct SimDrive {
    settings: DriveSettings,
    nmt: NmtState,
    machine: DriveStateMachine,
    controlword: u16,
    mode: i8,
    heartbeat_ms: u16,
    limits: [i32; 2],
    following_window: u32,
    target: i32,
    /// The target latched at the last SYNC (CSP acts on SYNC).
    latched_target: i32,
    /// The one latched at the SYNC before: the drive interpolates from it to the latest over
    /// a SYNC period, as CSP drives do.
    previous_target: i32,
    /// Time stepped since the last SYNC, and between the last two (unknown before two).
    since_sync_s: f64,
    sync_period_s: Option<f64>,
    rpdos: [Pdo; 2],
    tpdos: [Pdo; 2],
    position_m: f64,
    velocity_m_s: f64,
    load_force_n: f64,
    error_register: u8,
    last_heartbeat_ms: u64,
    /// 0x1016 sub 1: the producer watched (its node id) and its time-out; off when zero.
    consumer_heartbeat: u32,
    /// When the watched producer was last heard; the watch starts at its first heartbeat
    /// (CiA 301) and stops once it has been lost, until it is heard again.
    producer_heard_ms: Option<u64>,
    last_statusword_sent: Option<u16>,
    /// Faults raised by the test harness (e.g. an injected drive fault).
    injected_fault: Option<u16>,
}

/// Mappable objects and their sizes in bits.
fn mappable(at: Address, receive: bool) -> Option<u8> {
    match (at.index, at.subindex, receive) {
        (od::CONTROLWORD, 0, true) => Some(16),
        (od::TARGET_POSITION, 0, true) => Some(32),
        (od::STATUSWORD, 0, false) => Some(16),
        (od::POSITION_ACTUAL, 0, false) => Some(32),
        (od::TORQUE_ACTUAL | od::CURRENT_ACTUAL, 0, false) => Some(16),
        _ => None,
    }
}

impl SimDrive {
    pub fn new(settings: DriveSettings) -> Self {
        let node = settings.node;
        let empty = |kind| Pdo {
            config: PdoConfig {
                kind,
                transmission_type: SYNCHRONOUS_EVERY_SYNC,
                entries: Vec::new(),
            },
            cob_id: u32::from(kind.cob_id(node)) | 0x8000_0000,
        };
        let mut drive = Self {
            nmt: NmtState::BootUp,
            machine: DriveStateMachine::new(),
            controlword: 0,
            mode: 0,
            heartbeat_ms: 0,
            limits: [i32::MIN, i32::MAX],
            following_window: u32::MAX,
            target: 0,
            latched_target: 0,
            previous_target: 0,
            since_sync_s: 0.0,
            sync_period_s: None,
            rpdos: [empty(PdoKind::Rpdo(1)), empty(PdoKind::Rpdo(2))],
            tpdos: [empty(PdoKind::Tpdo(1)), empty(PdoKind::Tpdo(2))],
            position_m: settings.initial_position_m,
            velocity_m_s: 0.0,
            load_force_n: 0.0,
            error_register: 0,
            last_heartbeat_ms: 0,
            consumer_heartbeat: 0,
            producer_heard_ms: None,
            last_statusword_sent: None,
            injected_fault: None,
            settings,
        };
        drive.target = drive.position_counts();
        drive.latched_target = drive.target;
        drive.previous_target = drive.target;
        drive
    }

    pub fn node(&self) -> NodeId {
        self.settings.node
    }

    pub fn nmt_state(&self) -> NmtState {
        self.nmt
    }

    pub fn state(&self) -> State {
        self.machine.state()
    }

    pub fn position_m(&self) -> f64 {
        self.position_m
    }

    /// The screw's speed, m/s (extending positive).
    pub fn velocity_m_s(&self) -> f64 {
        self.velocity_m_s
    }

    pub fn set_load_force(&mut self, force_n: f64) {
        self.load_force_n = force_n;
    }

    /// Raise a drive fault with this EMCY error code (fault injection for tests).
    pub fn inject_fault(&mut self, error_code: u16) {
        self.injected_fault = Some(error_code);
    }

    fn position_counts(&self) -> i32 {
        (self.position_m / self.settings.metres_per_count).round() as i32
    }

    /// Per mille of rated current, as the drive reports it.
    pub fn current_per_mille(&self) -> i16 {
        let c = self.load_force_n / self.settings.rated_force_n * 1000.0;
        c.clamp(-32768.0, 32767.0) as i16
    }

    pub fn statusword(&self) -> u16 {
        let mut sw = self.machine.state().statusword_bits() | statusword::REMOTE;
        let following = (i64::from(self.latched_target) - i64::from(self.position_counts())).abs();
        if self.machine.state().is_enabled() && self.mode == od::CYCLIC_SYNCHRONOUS_POSITION {
            sw |= statusword::FOLLOWS_COMMAND;
            if following as u64 > u64::from(self.following_window) {
                sw |= statusword::FOLLOWING_ERROR;
            }
        }
        if following <= 1 {
            sw |= statusword::TARGET_REACHED;
        }
        sw
    }

    /// Power on: the boot-up message; the drive is then pre-operational.
    pub fn boot(&mut self, now_ms: u64) -> Vec<CanFrame> {
        self.nmt = NmtState::PreOperational;
        self.machine = DriveStateMachine::new();
        self.machine.initialised();
        self.last_heartbeat_ms = now_ms;
        vec![NmtState::BootUp.heartbeat(self.node())]
    }

    /// React to a frame on the bus.
    pub fn on_frame(&mut self, frame: &CanFrame, now_ms: u64) -> Vec<CanFrame> {
        let node = self.node();
        match Function::of(frame.id()) {
            Some((Function::Nmt, _)) => match NmtCommand::parse(frame) {
                Ok((command, target)) if target.is_none_or(|t| t == node) => {
                    self.nmt_command(command, now_ms)
                }
                _ => Vec::new(),
            },
            Some((Function::SdoRx, Some(n))) if n == node && self.nmt != NmtState::Stopped => {
                let response = match Request::parse(frame) {
                    Ok(Request::Download { at, data }) => match self.write(at, &data) {
                        Ok(()) => Response::DownloadDone { at },
                        Err(code) => Response::Abort { at, code },
                    },
                    Ok(Request::Upload { at }) => match self.read(at) {
                        Ok(data) => Response::Uploaded { at, data },
                        Err(code) => Response::Abort { at, code },
                    },
                    Ok(Request::Abort { .. }) => return Vec::new(),
                    Err((at, code)) => Response::Abort { at, code },
                };
                vec![response.frame(node)]
            }
            Some((Function::Rpdo(k), Some(n)))
                if n == node && self.nmt == NmtState::Operational && (1..=2).contains(&k) =>
            {
                let pdo = &self.rpdos[usize::from(k - 1)];
                if pdo.valid() {
                    if let Some(values) = pdo.config.unpack(frame.data()) {
                        let entries = pdo.config.entries.clone();
                        for (e, v) in entries.iter().zip(values) {
                            // Mapped sizes are checked on mapping; writes cannot fail here.
                            let bytes = v.to_le_bytes();
                            let _ = self.write(e.at, &bytes[..usize::from(e.bits / 8)]);
                        }
                    }
                }
                Vec::new()
            }
            Some((Function::Heartbeat, Some(n)))
                if Some(n) == self.watched_producer().map(|w| w.0) =>
            {
                self.producer_heard_ms = Some(now_ms);
                Vec::new()
            }
            Some((Function::Sync, _)) if self.nmt == NmtState::Operational => {
                self.previous_target = self.latched_target;
                self.latched_target = self.target;
                if self.since_sync_s > 0.0 {
                    self.sync_period_s = Some(self.since_sync_s);
                }
                self.since_sync_s = 0.0;
                self.transmit_pdos(true)
            }
            _ => Vec::new(),
        }
    }

    fn nmt_command(&mut self, command: NmtCommand, now_ms: u64) -> Vec<CanFrame> {
        match command {
            NmtCommand::Start => self.nmt = NmtState::Operational,
            NmtCommand::Stop => self.nmt = NmtState::Stopped,
            NmtCommand::EnterPreOperational => self.nmt = NmtState::PreOperational,
            NmtCommand::ResetNode => {
                let settings = self.settings.clone();
                let position = self.position_m;
                *self = SimDrive::new(DriveSettings {
                    initial_position_m: position,
                    ..settings
                });
                return self.boot(now_ms);
            }
            NmtCommand::ResetCommunication => {
                let fresh = SimDrive::new(self.settings.clone());
                self.rpdos = fresh.rpdos;
                self.tpdos = fresh.tpdos;
                self.heartbeat_ms = 0;
                self.nmt = NmtState::PreOperational;
                return vec![NmtState::BootUp.heartbeat(self.node())];
            }
        }
        Vec::new()
    }

    /// The TPDOs due: synchronous ones on SYNC, event-driven ones when their values changed
    /// (here: the statusword).
    fn transmit_pdos(&mut self, on_sync: bool) -> Vec<CanFrame> {
        let mut out = Vec::new();
        let statusword = self.statusword();
        let changed = self.last_statusword_sent != Some(statusword);
        for k in 0..2 {
            let pdo = &self.tpdos[k];
            if !pdo.valid() || pdo.config.entries.is_empty() {
                continue;
            }
            let due = match pdo.config.transmission_type {
                SYNCHRONOUS_EVERY_SYNC => on_sync,
                EVENT_DRIVEN => changed,
                _ => false,
            };
            if !due {
                continue;
            }
            let values: Vec<u64> = pdo
                .config
                .entries
                .iter()
                .map(|e| {
                    let bytes = self.read(e.at).unwrap_or_default();
                    let mut b = [0u8; 8];
                    b[..bytes.len()].copy_from_slice(&bytes);
                    u64::from_le_bytes(b)
                })
                .collect();
            let data = pdo.config.pack(&values);
            out.push(CanFrame::new(pdo.cob_id & 0x7FF, &data).expect("mapped at most 64 bits"));
            if pdo
                .config
                .entries
                .iter()
                .any(|e| e.at.index == od::STATUSWORD)
            {
                self.last_statusword_sent = Some(statusword);
            }
        }
        out
    }

    /// The producer the consumer heartbeat watches and its time-out, if on.
    fn watched_producer(&self) -> Option<(NodeId, u64)> {
        let node = ((self.consumer_heartbeat >> 16) & 0x7F) as u8;
        let timeout_ms = u64::from(self.consumer_heartbeat & 0xFFFF);
        (timeout_ms > 0)
            .then(|| NodeId::new(node).ok())
            .flatten()
            .map(|n| (n, timeout_ms))
    }

    /// Whether the watched producer has been silent past its time-out at `now_ms`; the watch
    /// then stops until it is heard again, so the loss is reported once.
    fn producer_lost(&mut self, now_ms: u64) -> bool {
        let (Some((_, timeout_ms)), Some(heard)) =
            (self.watched_producer(), self.producer_heard_ms)
        else {
            return false;
        };
        let lost = now_ms.saturating_sub(heard) > timeout_ms;
        if lost {
            self.producer_heard_ms = None;
        }
        lost
    }

    /// Advance the plant by `dt_s`; returns the frames the drive sends meanwhile (EMCY on a
    /// fault, event-driven TPDOs on a state change, heartbeats). A `dt_s` of zero (or not a
    /// positive number) moves nothing but still checks faults and sends what is due.
    pub fn step(&mut self, dt_s: f64, now_ms: u64) -> Vec<CanFrame> {
        let mut out = Vec::new();
        if dt_s > 0.0 {
            self.integrate(dt_s);
        }
        if self.producer_lost(now_ms) {
            // The master is gone: the fault reaction (CiA 402: a quick-stop ramp, then Fault),
            // with the communication bit of the error register.
            self.error_register |= 0x10;
            self.injected_fault.get_or_insert(Emcy::HEARTBEAT);
        }
        self.check_faults(&mut out);
        self.send_due(now_ms, &mut out);
        out
    }

    /// Move the screw for `dt_s` (positive) towards what the state commands.
    fn integrate(&mut self, dt_s: f64) {
        let state = self.machine.state();
        let (v_max, a_max) = (self.settings.max_speed_m_s, self.settings.max_accel_m_s2);
        // Where the screw is driven to: the latched target when enabled in CSP, a stop when
        // quick-stopping or reacting to a fault, nowhere otherwise (the brake holds).
        let commanded_velocity = match state {
            State::OperationEnabled if self.mode == od::CYCLIC_SYNCHRONOUS_POSITION => {
                // The reference runs from the previous target to the latest over one SYNC
                // period and then holds. The screw follows it at its speed, and closes an error
                // no faster than it can brake to a stop on the reference: a target that stops
                // short (a touchdown, a quick change) is met without overshoot, where closing
                // every error within the step would swing about the target for good.
                let mpc = self.settings.metres_per_count;
                let (from_m, to_m) = (
                    f64::from(self.previous_target) * mpc,
                    f64::from(self.latched_target) * mpc,
                );
                let period_s = self.sync_period_s.unwrap_or(dt_s).max(dt_s);
                let u = (self.since_sync_s / period_s).min(1.0);
                let reference_m = from_m + (to_m - from_m) * u;
                let reference_speed = if self.since_sync_s < period_s {
                    (to_m - from_m) / period_s
                } else {
                    0.0
                };
                let error_m = reference_m - self.position_m;
                let closing = (error_m.abs() / dt_s).min((2.0 * a_max * error_m.abs()).sqrt());
                (reference_speed + error_m.signum() * closing).clamp(-v_max, v_max)
            }
            State::QuickStopActive | State::FaultReactionActive => 0.0,
            _ => {
                self.velocity_m_s = 0.0;
                0.0
            }
        };
        let dv = (commanded_velocity - self.velocity_m_s).clamp(-a_max * dt_s, a_max * dt_s);
        self.velocity_m_s += dv;
        self.position_m += self.velocity_m_s * dt_s;
        self.since_sync_s += dt_s;
        match state {
            State::QuickStopActive if self.velocity_m_s == 0.0 => self.machine.quick_stop_done(),
            State::FaultReactionActive if self.velocity_m_s == 0.0 => {
                self.machine.fault_reaction_done()
            }
            _ => {}
        }
    }

    /// Injected faults, following error, position limit: EMCY and the fault reaction.
    fn check_faults(&mut self, out: &mut Vec<CanFrame>) {
        let fault = if let Some(code) = self.injected_fault.take() {
            Some(code)
        } else if self.machine.state().is_enabled() {
            let following =
                (i64::from(self.latched_target) - i64::from(self.position_counts())).abs();
            if following as u64 > u64::from(self.following_window) {
                Some(Emcy::FOLLOWING_ERROR)
            } else if self.latched_target < self.limits[0] || self.latched_target > self.limits[1] {
                Some(Emcy::POSITION_LIMIT)
            } else {
                None
            }
        } else {
            None
        };
        if let Some(code) = fault {
            if !matches!(
                self.machine.state(),
                State::Fault | State::FaultReactionActive
            ) {
                self.machine.fault();
                self.error_register |= 0x01;
                out.push(
                    Emcy {
                        error_code: code,
                        error_register: self.error_register,
                        vendor: [0; 5],
                    }
                    .frame(self.node()),
                );
            }
        }
    }

    /// Event-driven TPDOs on a state change, and the heartbeat when its period is up.
    fn send_due(&mut self, now_ms: u64, out: &mut Vec<CanFrame>) {
        if self.nmt == NmtState::Operational {
            out.extend(self.transmit_pdos(false));
        }
        if self.heartbeat_ms > 0
            && now_ms.saturating_sub(self.last_heartbeat_ms) >= u64::from(self.heartbeat_ms)
        {
            self.last_heartbeat_ms = now_ms;
            out.push(self.nmt.heartbeat(self.node()));
        }
    }

    /// SDO read of an object.
    pub fn read(&self, at: Address) -> Result<Vec<u8>, AbortCode> {
        let le32 = |v: u32| v.to_le_bytes().to_vec();
        Ok(match (at.index, at.subindex) {
            (od::DEVICE_TYPE, 0) => le32(od::DEVICE_TYPE_SERVO),
            (od::ERROR_REGISTER, 0) => vec![self.error_register],
            (od::IDENTITY, 0) => vec![1],
            (od::IDENTITY, 1) => le32(od::VENDOR_ID),
            (od::HEARTBEAT_PRODUCER_MS, 0) => self.heartbeat_ms.to_le_bytes().to_vec(),
            (od::CONSUMER_HEARTBEAT_TIME, 0) => vec![1],
            (od::CONSUMER_HEARTBEAT_TIME, 1) => le32(self.consumer_heartbeat),
            (od::CONTROLWORD, 0) => self.controlword.to_le_bytes().to_vec(),
            (od::STATUSWORD, 0) => self.statusword().to_le_bytes().to_vec(),
            (od::MODES_OF_OPERATION, 0) => vec![self.mode as u8],
            (od::MODES_OF_OPERATION_DISPLAY, 0) => vec![self.mode as u8],
            (od::POSITION_ACTUAL, 0) => self.position_counts().to_le_bytes().to_vec(),
            (od::FOLLOWING_ERROR_WINDOW, 0) => le32(self.following_window),
            (od::TORQUE_ACTUAL | od::CURRENT_ACTUAL, 0) => {
                self.current_per_mille().to_le_bytes().to_vec()
            }
            (od::TARGET_POSITION, 0) => self.target.to_le_bytes().to_vec(),
            (od::SOFTWARE_POSITION_LIMIT, 0) => vec![2],
            (od::SUPPORTED_DRIVE_MODES, 0) => le32(od::SUPPORTS_CSP),
            (od::SOFTWARE_POSITION_LIMIT, s @ 1..=2) => {
                self.limits[usize::from(s - 1)].to_le_bytes().to_vec()
            }
            (i @ (0x1400..=0x1401 | 0x1800..=0x1801), s) => {
                let pdo = self.pdo(i)?;
                match s {
                    0 => vec![2],
                    1 => le32(pdo.cob_id),
                    2 => vec![pdo.config.transmission_type],
                    _ => return Err(AbortCode::NO_SUBINDEX),
                }
            }
            (i @ (0x1600..=0x1601 | 0x1A00..=0x1A01), s) => {
                let pdo = self.pdo(i)?;
                match s {
                    0 => vec![pdo.config.entries.len() as u8],
                    s if usize::from(s) <= pdo.config.entries.len() => {
                        le32(pdo.config.entries[usize::from(s) - 1].encode())
                    }
                    s if s <= 8 => le32(0),
                    _ => return Err(AbortCode::NO_SUBINDEX),
                }
            }
            (
                od::DEVICE_TYPE
                | od::ERROR_REGISTER
                | od::HEARTBEAT_PRODUCER_MS
                | od::CONSUMER_HEARTBEAT_TIME
                | od::IDENTITY,
                _,
            )
            | (od::CONTROLWORD..=od::SUPPORTED_DRIVE_MODES, _)
                if self.exists(at.index) =>
            {
                return Err(AbortCode::NO_SUBINDEX)
            }
            _ => return Err(AbortCode::NO_OBJECT),
        })
    }

    fn exists(&self, index: u16) -> bool {
        matches!(
            index,
            od::CONTROLWORD
                | od::STATUSWORD
                | od::MODES_OF_OPERATION
                | od::MODES_OF_OPERATION_DISPLAY
                | od::POSITION_ACTUAL
                | od::FOLLOWING_ERROR_WINDOW
                | od::TORQUE_ACTUAL
                | od::CURRENT_ACTUAL
                | od::TARGET_POSITION
                | od::SOFTWARE_POSITION_LIMIT
                | od::SUPPORTED_DRIVE_MODES
                | od::DEVICE_TYPE
                | od::ERROR_REGISTER
                | od::HEARTBEAT_PRODUCER_MS
                | od::CONSUMER_HEARTBEAT_TIME
                | od::IDENTITY
        )
    }

    fn pdo(&self, index: u16) -> Result<&Pdo, AbortCode> {
        Ok(match index {
            0x1400 | 0x1600 => &self.rpdos[0],
            0x1401 | 0x1601 => &self.rpdos[1],
            0x1800 | 0x1A00 => &self.tpdos[0],
            0x1801 | 0x1A01 => &self.tpdos[1],
            _ => return Err(AbortCode::NO_OBJECT),
        })
    }

    fn pdo_mut(&mut self, index: u16) -> Result<(&mut Pdo, bool), AbortCode> {
        Ok(match index {
            0x1400 | 0x1600 => (&mut self.rpdos[0], true),
            0x1401 | 0x1601 => (&mut self.rpdos[1], true),
            0x1800 | 0x1A00 => (&mut self.tpdos[0], false),
            0x1801 | 0x1A01 => (&mut self.tpdos[1], false),
            _ => return Err(AbortCode::NO_OBJECT),
        })
    }

    /// SDO (or RPDO) write of an object.
    pub fn write(&mut self, at: Address, data: &[u8]) -> Result<(), AbortCode> {
        let need = |n: usize| {
            if data.len() == n {
                Ok(())
            } else {
                Err(AbortCode::LENGTH_MISMATCH)
            }
        };
        let u16v = || u16::from_le_bytes([data[0], data[1]]);
        let u32v = || u32::from_le_bytes([data[0], data[1], data[2], data[3]]);
        match (at.index, at.subindex) {
            (od::HEARTBEAT_PRODUCER_MS, 0) => {
                need(2)?;
                self.heartbeat_ms = u16v();
            }
            (od::CONSUMER_HEARTBEAT_TIME, 1) => {
                need(4)?;
                // Bits 24-31 are reserved, and a node id is 7 bits.
                let entry = u32v();
                if entry & 0xFF80_0000 != 0 {
                    return Err(AbortCode::VALUE_RANGE);
                }
                self.consumer_heartbeat = entry;
                self.producer_heard_ms = None;
            }
            (od::CONTROLWORD, 0) => {
                need(2)?;
                self.controlword = u16v();
                let was_enabled = self.machine.state().is_enabled();
                self.machine.apply(self.controlword);
                if !was_enabled && self.machine.state().is_enabled() {
                    // Enabling holds the present position until targets arrive.
                    self.target = self.position_counts();
                    self.latched_target = self.target;
                    self.previous_target = self.target;
                }
            }
            (od::MODES_OF_OPERATION, 0) => {
                need(1)?;
                let mode = data[0] as i8;
                if mode != od::CYCLIC_SYNCHRONOUS_POSITION && mode != 0 {
                    return Err(AbortCode::VALUE_RANGE);
                }
                self.mode = mode;
            }
            (od::TARGET_POSITION, 0) => {
                need(4)?;
                self.target = u32v() as i32;
            }
            (od::FOLLOWING_ERROR_WINDOW, 0) => {
                need(4)?;
                self.following_window = u32v();
            }
            (od::SOFTWARE_POSITION_LIMIT, s @ 1..=2) => {
                need(4)?;
                self.limits[usize::from(s - 1)] = u32v() as i32;
            }
            (i @ (0x1400..=0x1401 | 0x1800..=0x1801), s) => {
                let (pdo, _) = self.pdo_mut(i)?;
                match s {
                    1 => {
                        need(4)?;
                        let v = u32v();
                        // Only the node's own default COB-ID, valid or not, is accepted here.
                        if v & 0x7FF != pdo.cob_id & 0x7FF {
                            return Err(AbortCode::VALUE_RANGE);
                        }
                        pdo.cob_id = v;
                    }
                    2 => {
                        need(1)?;
                        if !matches!(data[0], SYNCHRONOUS_EVERY_SYNC | EVENT_DRIVEN) {
                            return Err(AbortCode::VALUE_RANGE);
                        }
                        pdo.config.transmission_type = data[0];
                    }
                    0 => return Err(AbortCode::READ_ONLY),
                    _ => return Err(AbortCode::NO_SUBINDEX),
                }
            }
            (i @ (0x1600..=0x1601 | 0x1A00..=0x1A01), s) => {
                let (pdo, receive) = self.pdo_mut(i)?;
                if pdo.valid() {
                    // Remapping needs the PDO invalidated first.
                    return Err(AbortCode::DEVICE_STATE);
                }
                match s {
                    0 => {
                        need(1)?;
                        let n = usize::from(data[0]);
                        if n > pdo.config.entries.len() {
                            return Err(AbortCode::VALUE_RANGE);
                        }
                        pdo.config.entries.truncate(n);
                    }
                    1..=8 => {
                        need(4)?;
                        let entry = MappingEntry::decode(u32v());
                        if mappable(entry.at, receive) != Some(entry.bits) {
                            return Err(AbortCode::CANNOT_MAP);
                        }
                        let k = usize::from(s) - 1;
                        if k > pdo.config.entries.len() {
                            return Err(AbortCode::VALUE_RANGE);
                        }
                        let mut entries = pdo.config.entries.clone();
                        entries.truncate(k);
                        entries.push(entry);
                        let bits: u32 = entries.iter().map(|e| u32::from(e.bits)).sum();
                        if bits > 64 {
                            return Err(AbortCode::PDO_TOO_LONG);
                        }
                        pdo.config.entries = entries;
                    }
                    _ => return Err(AbortCode::NO_SUBINDEX),
                }
            }
            (od::DEVICE_TYPE | od::ERROR_REGISTER, 0)
            | (
                od::STATUSWORD
                | od::MODES_OF_OPERATION_DISPLAY
                | od::POSITION_ACTUAL
                | od::TORQUE_ACTUAL
                | od::CURRENT_ACTUAL,
                0,
            )
            | (od::SOFTWARE_POSITION_LIMIT | od::SUPPORTED_DRIVE_MODES, 0)
            | (od::IDENTITY, 0..=1)
            | (od::CONSUMER_HEARTBEAT_TIME, 0) => return Err(AbortCode::READ_ONLY),
            (i, _) if self.exists(i) => return Err(AbortCode::NO_SUBINDEX),
            _ => return Err(AbortCode::NO_OBJECT),
        }
        Ok(())
    }
}
