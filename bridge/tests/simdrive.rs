//! The simulated drive brought up and commanded by a scripted master over an in-memory bus:
//! SDO configuration, NMT, the CiA 402 state machine over RPDOs, CSP tracking on SYNC,
//! heartbeats, and faults raised as EMCY.

use hexapod_bridge::canopen::pdo::{
    MappingEntry, PdoConfig, PdoKind, EVENT_DRIVEN, SYNCHRONOUS_EVERY_SYNC,
};
use hexapod_bridge::canopen::sdo::{AbortCode, Address, Request, Response};
use hexapod_bridge::canopen::{sync_frame, Emcy, Function, NmtCommand, NmtState, NodeId};
use hexapod_bridge::cia402::{command_towards_enabled, controlword, object as od, State};
use hexapod_bridge::simdrive::{DriveSettings, SimDrive};
use hexapod_bridge::CanFrame;

const METRES_PER_COUNT: f64 = 3.814697265625e-8;

fn drive(node: u8) -> SimDrive {
    SimDrive::new(DriveSettings {
        node: NodeId::new(node).unwrap(),
        metres_per_count: METRES_PER_COUNT,
        max_speed_m_s: 0.1,
        max_accel_m_s2: 1.0,
        initial_position_m: 0.9,
        rated_force_n: 2000.0,
    })
}

fn rpdo1() -> PdoConfig {
    PdoConfig {
        kind: PdoKind::Rpdo(1),
        transmission_type: SYNCHRONOUS_EVERY_SYNC,
        entries: vec![
            MappingEntry::new(0x6040, 0, 16),
            MappingEntry::new(0x607A, 0, 32),
        ],
    }
}

fn tpdos() -> [PdoConfig; 2] {
    [
        PdoConfig {
            kind: PdoKind::Tpdo(1),
            transmission_type: SYNCHRONOUS_EVERY_SYNC,
            entries: vec![
                MappingEntry::new(0x6064, 0, 32),
                MappingEntry::new(0x6078, 0, 16),
            ],
        },
        PdoConfig {
            kind: PdoKind::Tpdo(2),
            transmission_type: EVENT_DRIVEN,
            entries: vec![MappingEntry::new(0x6041, 0, 16)],
        },
    ]
}

/// A synchronous SDO exchange with the drive.
fn sdo(d: &mut SimDrive, request: Request) -> Response {
    let frames = d.on_frame(&request.frame(d.node()).unwrap(), 0);
    assert_eq!(frames.len(), 1, "one answer to {request:?}");
    assert_eq!(frames[0].id(), Function::SdoTx.cob_id(d.node()));
    Response::parse(&frames[0]).unwrap()
}

fn write(d: &mut SimDrive, index: u16, subindex: u8, data: &[u8]) {
    let at = Address { index, subindex };
    let response = sdo(
        d,
        Request::Download {
            at,
            data: data.to_vec(),
        },
    );
    assert_eq!(response, Response::DownloadDone { at }, "write {at}");
}

/// Configure and start a drive; returns the frames seen.
fn bring_up(d: &mut SimDrive) -> Vec<CanFrame> {
    let mut seen = d.boot(0);
    assert_eq!(d.nmt_state(), NmtState::PreOperational);
    let node = d.node();
    write(
        d,
        od::MODES_OF_OPERATION,
        0,
        &[od::CYCLIC_SYNCHRONOUS_POSITION as u8],
    );
    write(d, od::HEARTBEAT_PRODUCER_MS, 0, &100u16.to_le_bytes());
    write(
        d,
        od::FOLLOWING_ERROR_WINDOW,
        0,
        &((0.005 / METRES_PER_COUNT) as u32).to_le_bytes(),
    );
    for config in std::iter::once(rpdo1()).chain(tpdos()) {
        for request in config.configuration_writes(node) {
            let at = match &request {
                Request::Download { at, .. } => *at,
                _ => unreachable!(),
            };
            assert_eq!(sdo(d, request), Response::DownloadDone { at });
        }
    }
    seen.extend(d.on_frame(&NmtCommand::Start.frame(None), 0));
    assert_eq!(d.nmt_state(), NmtState::Operational);
    seen
}

fn rpdo(d: &SimDrive, cw: u16, target: i32) -> CanFrame {
    let data = rpdo1().pack(&[u64::from(cw), u64::from(target as u32)]);
    CanFrame::new(u32::from(Function::Rpdo(1).cob_id(d.node())), &data).unwrap()
}

#[test]
fn bring_up_reaches_operation_enabled_and_csp_tracks_a_ramp() {
    let mut d = drive(2);
    let boot = bring_up(&mut d);
    assert_eq!(format!("{:?}", boot[0]), "702#00", "boot-up message");
    // The statusword comes back on TPDO2 when it changes; walk the state machine with RPDOs.
    let mut last_cw = 0;
    let mut now = 0u64;
    for _ in 0..6 {
        let Some(cw) = command_towards_enabled(d.state(), last_cw) else {
            continue;
        };
        d.on_frame(&rpdo(&d, cw, 0), now);
        last_cw = cw;
        now += 1;
    }
    assert_eq!(d.state(), State::OperationEnabled);
    // Targets: a 1 mm-per-second ramp for one second, a SYNC each millisecond.
    let start = (0.9 / METRES_PER_COUNT).round() as i32;
    let mut feedback = Vec::new();
    for k in 0..1000 {
        now += 1;
        let target_m = 0.9 + 0.001 * f64::from(k) / 1000.0;
        let target = (target_m / METRES_PER_COUNT).round() as i32;
        d.on_frame(&rpdo(&d, controlword::ENABLE_OPERATION, target), now);
        let out = d.on_frame(&sync_frame(), now);
        feedback.extend(out);
        d.step(0.001, now);
    }
    assert!((d.position_m() - 0.901).abs() < 2e-5, "{}", d.position_m());
    // TPDO1 every SYNC with position and current.
    let tpdo1: Vec<&CanFrame> = feedback
        .iter()
        .filter(|f| f.id() == Function::Tpdo(1).cob_id(d.node()))
        .collect();
    assert_eq!(tpdo1.len(), 1000);
    let values = tpdos()[0].unpack(tpdo1[999].data()).unwrap();
    let position = values[0] as u32 as i32;
    assert!((position - start - (0.001 / METRES_PER_COUNT) as i32).abs() < 600);
}

#[test]
fn a_target_that_stops_short_is_met_without_swinging_about_it() {
    // A ramp at 0.05 m/s that stops dead (a touchdown): the screw brakes at its acceleration
    // limit, overshoots by at most its braking distance v^2 / 2a (1.25 mm) and settles on the
    // target, instead of swinging about it for good (closing each error within one step at a
    // bounded acceleration is a limit cycle).
    let mut d = drive(3);
    bring_up(&mut d);
    let mut last_cw = 0;
    let mut now = 0u64;
    for _ in 0..6 {
        if let Some(cw) = command_towards_enabled(d.state(), last_cw) {
            d.on_frame(&rpdo(&d, cw, 0), now);
            last_cw = cw;
        }
        now += 1;
    }
    assert_eq!(d.state(), State::OperationEnabled);
    let counts = |m: f64| (m / METRES_PER_COUNT).round() as i32;
    let period_s = 0.004;
    let (speed, ramp_cycles) = (0.05, 100);
    let stop_m = 0.9 + speed * period_s * f64::from(ramp_cycles);
    let mut positions = Vec::new();
    for k in 0..750 {
        now += 4;
        let target_m = if k < ramp_cycles {
            0.9 + speed * period_s * f64::from(k)
        } else {
            stop_m
        };
        d.on_frame(
            &rpdo(&d, controlword::ENABLE_OPERATION, counts(target_m)),
            now,
        );
        d.on_frame(&sync_frame(), now);
        d.step(period_s, now);
        positions.push(d.position_m());
    }
    assert_eq!(d.state(), State::OperationEnabled, "no following error");
    let overshoot = positions.iter().fold(f64::NEG_INFINITY, |a, p| a.max(*p)) - stop_m;
    let braking_m = speed * speed / (2.0 * 1.0);
    assert!(overshoot <= braking_m + 1e-6, "overshoot {overshoot} m");
    // Settled: the last second within a micrometre of the target.
    for p in &positions[500..] {
        assert!((p - stop_m).abs() < 1e-6, "at {p}, target {stop_m}");
    }
}

#[test]
fn heartbeats_come_at_their_period_and_faults_raise_emcy() {
    let mut d = drive(3);
    bring_up(&mut d);
    let mut last_cw = 0;
    for _ in 0..6 {
        if let Some(cw) = command_towards_enabled(d.state(), last_cw) {
            d.on_frame(&rpdo(&d, cw, 0), 0);
            last_cw = cw;
        }
    }
    let mut heartbeats = 0;
    let mut emcy = Vec::new();
    for now in 1..=1000u64 {
        if now == 500 {
            d.inject_fault(0x5530);
        }
        for f in d.step(0.001, now) {
            if f.id() == Function::Heartbeat.cob_id(d.node()) {
                heartbeats += 1;
                assert_eq!(f.data(), [NmtState::Operational as u8]);
            }
            if f.id() == Function::Emcy.cob_id(d.node()) {
                emcy.push(Emcy::parse(&f).unwrap().1);
            }
        }
    }
    assert_eq!(heartbeats, 10);
    assert_eq!(emcy.len(), 1);
    assert_eq!(emcy[0].error_code, 0x5530);
    assert_eq!(d.state(), State::Fault);
    // Fault reset (rising edge) brings it back to Switch on disabled.
    d.on_frame(&rpdo(&d, controlword::FAULT_RESET, 0), 1001);
    assert_eq!(d.state(), State::SwitchOnDisabled);
}

/// A drive enabled in CSP, watching node 127's heartbeat with a 150 ms time-out.
fn watching_the_master(node: u8) -> SimDrive {
    let mut d = drive(node);
    bring_up(&mut d);
    let entry = (127u32 << 16) | 150;
    write(&mut d, od::CONSUMER_HEARTBEAT_TIME, 1, &entry.to_le_bytes());
    let mut last_cw = 0;
    for _ in 0..6 {
        if let Some(cw) = command_towards_enabled(d.state(), last_cw) {
            d.on_frame(&rpdo(&d, cw, 0), 0);
            last_cw = cw;
        }
    }
    assert_eq!(d.state(), State::OperationEnabled);
    d
}

#[test]
fn a_drive_whose_master_falls_silent_runs_its_fault_reaction_with_an_emcy() {
    let mut d = watching_the_master(2);
    let master = NmtState::Operational.heartbeat(NodeId::new(127).unwrap());
    let other = NmtState::Operational.heartbeat(NodeId::new(3).unwrap());
    let counts = |m: f64| (m / METRES_PER_COUNT).round() as i32;
    let mut emcy = Vec::new();
    let mut stopped_at_m = None;
    let mut faulted_at_ms = None;
    // The master beats every 50 ms and ramps the screw at 5 cm/s for 1 s; then it is gone
    // (killed): the SYNCs, the targets and its heartbeat all stop. Another node's heartbeat
    // goes on and must not count for the master's.
    for now in 1..=2000u64 {
        let alive = now <= 1000;
        if alive {
            if now % 50 == 0 {
                d.on_frame(&master, now);
            }
            let target = counts(0.9 + 0.05 * now as f64 / 1000.0);
            d.on_frame(&rpdo(&d, controlword::ENABLE_OPERATION, target), now);
            d.on_frame(&sync_frame(), now);
        }
        if now % 50 == 25 {
            d.on_frame(&other, now);
        }
        for f in d.step(0.001, now) {
            if f.id() == Function::Emcy.cob_id(d.node()) {
                emcy.push((now, Emcy::parse(&f).unwrap().1));
            }
        }
        if d.state() == State::Fault && faulted_at_ms.is_none() {
            faulted_at_ms = Some(now);
            stopped_at_m = Some(d.position_m());
        }
    }
    // Last heard at 1000 ms: lost once 150 ms have passed, reported once.
    assert_eq!(emcy.len(), 1, "{emcy:?}");
    let (at_ms, e) = emcy[0];
    assert_eq!(at_ms, 1151);
    assert_eq!(e.error_code, Emcy::HEARTBEAT);
    assert_eq!(
        e.error_register & 0x11,
        0x11,
        "generic and communication bits"
    );
    // The fault reaction brought the screw to rest, and it stays there.
    assert_eq!(d.state(), State::Fault);
    let faulted_at_ms = faulted_at_ms.unwrap();
    assert!(
        faulted_at_ms >= at_ms && faulted_at_ms <= at_ms + 100,
        "{faulted_at_ms}"
    );
    assert_eq!(Some(d.position_m()), stopped_at_m);
    let consumer = sdo(
        &mut d,
        Request::Upload {
            at: Address {
                index: od::CONSUMER_HEARTBEAT_TIME,
                subindex: 1,
            },
        },
    );
    assert!(
        matches!(consumer, Response::Uploaded { data, .. } if data == ((127u32 << 16) | 150).to_le_bytes())
    );
}

#[test]
fn the_watch_starts_at_the_masters_first_heartbeat_and_a_zero_time_turns_it_off() {
    // Configured but never heard: no fault (CiA 301 starts the watch at the first heartbeat).
    let mut d = watching_the_master(4);
    for now in 1..=1000u64 {
        assert!(d
            .step(0.001, now)
            .iter()
            .all(|f| f.id() != Function::Emcy.cob_id(d.node())));
    }
    assert_eq!(d.state(), State::OperationEnabled);
    // Heard, then the watch turned off (time zero): silence is no fault either.
    let master = NmtState::Operational.heartbeat(NodeId::new(127).unwrap());
    d.on_frame(&master, 1001);
    write(
        &mut d,
        od::CONSUMER_HEARTBEAT_TIME,
        1,
        &(127u32 << 16).to_le_bytes(),
    );
    for now in 1002..=2000u64 {
        d.step(0.001, now);
    }
    assert_eq!(d.state(), State::OperationEnabled);
    // Reserved bits are refused.
    let at = Address {
        index: od::CONSUMER_HEARTBEAT_TIME,
        subindex: 1,
    };
    assert_eq!(
        sdo(
            &mut d,
            Request::Download {
                at,
                data: (1u32 << 24 | 150).to_le_bytes().to_vec()
            }
        ),
        Response::Abort {
            at,
            code: AbortCode::VALUE_RANGE
        }
    );
}

#[test]
fn a_target_beyond_the_following_window_faults_with_following_error() {
    let mut d = drive(4);
    bring_up(&mut d);
    write(
        &mut d,
        od::FOLLOWING_ERROR_WINDOW,
        0,
        &((0.002 / METRES_PER_COUNT) as u32).to_le_bytes(),
    );
    let mut last_cw = 0;
    for _ in 0..6 {
        if let Some(cw) = command_towards_enabled(d.state(), last_cw) {
            d.on_frame(&rpdo(&d, cw, 0), 0);
            last_cw = cw;
        }
    }
    // A 10 mm jump: the screw cannot follow within 2 mm.
    let jump = ((0.9 + 0.01) / METRES_PER_COUNT) as i32;
    d.on_frame(&rpdo(&d, controlword::ENABLE_OPERATION, jump), 1);
    d.on_frame(&sync_frame(), 1);
    let out = d.step(0.001, 1);
    let emcy: Vec<Emcy> = out
        .iter()
        .filter_map(|f| Emcy::parse(f).ok().map(|e| e.1))
        .collect();
    assert_eq!(emcy.len(), 1);
    assert_eq!(emcy[0].error_code, Emcy::FOLLOWING_ERROR);
    // It brakes to a stop, then reports Fault.
    for now in 2..200 {
        d.step(0.001, now);
    }
    assert_eq!(d.state(), State::Fault);
}

#[test]
fn the_object_dictionary_answers_and_refuses_like_a_drive() {
    let mut d = drive(5);
    d.boot(0);
    let at = |index, subindex| Address { index, subindex };
    assert_eq!(
        sdo(&mut d, Request::Upload { at: at(0x1000, 0) }),
        Response::Uploaded {
            at: at(0x1000, 0),
            data: od::DEVICE_TYPE_SERVO.to_le_bytes().to_vec()
        }
    );
    let refusals = [
        (Request::Upload { at: at(0x2000, 0) }, AbortCode::NO_OBJECT),
        (
            Request::Upload { at: at(0x6040, 3) },
            AbortCode::NO_SUBINDEX,
        ),
        (
            Request::Download {
                at: at(0x6041, 0),
                data: vec![0, 0],
            },
            AbortCode::READ_ONLY,
        ),
        (
            Request::Download {
                at: at(0x6060, 0),
                data: vec![3],
            },
            AbortCode::VALUE_RANGE,
        ),
        (
            Request::Download {
                at: at(0x6040, 0),
                data: vec![6],
            },
            AbortCode::LENGTH_MISMATCH,
        ),
        // Remapping a valid PDO is refused; an unmappable object too.
        (
            Request::Download {
                at: at(0x1A00, 1),
                data: 0x6064_0020u32.to_le_bytes().to_vec(),
            },
            AbortCode::DEVICE_STATE,
        ),
    ];
    // Make TPDO1 valid first so the remap refusal applies.
    write(&mut d, 0x1800, 1, &0x185u32.to_le_bytes());
    for (request, code) in refusals {
        let a = match &request {
            Request::Upload { at } | Request::Download { at, .. } => *at,
            _ => unreachable!(),
        };
        assert_eq!(sdo(&mut d, request), Response::Abort { at: a, code }, "{a}");
    }
    write(&mut d, 0x1800, 1, &(0x185u32 | 0x8000_0000).to_le_bytes());
    let unmappable = Request::Download {
        at: at(0x1A00, 1),
        data: 0x6060_0008u32.to_le_bytes().to_vec(),
    };
    assert_eq!(
        sdo(&mut d, unmappable),
        Response::Abort {
            at: at(0x1A00, 1),
            code: AbortCode::CANNOT_MAP
        }
    );
    // A stopped node answers no SDO; NMT to another node does not touch it.
    d.on_frame(&NmtCommand::Stop.frame(Some(NodeId::new(6).unwrap())), 0);
    assert_eq!(d.nmt_state(), NmtState::PreOperational);
    d.on_frame(&NmtCommand::Stop.frame(Some(d.node())), 0);
    let upload = Request::Upload { at: at(0x1000, 0) }
        .frame(d.node())
        .unwrap();
    assert!(d.on_frame(&upload, 0).is_empty());
}

/// Three drives and a master exchanging frames each millisecond, as on one bus.
struct Bus {
    drives: Vec<SimDrive>,
    to_master: Vec<CanFrame>,
}

impl Bus {
    fn new(nodes: &[u8]) -> Self {
        let mut drives: Vec<SimDrive> = nodes.iter().map(|n| drive(*n)).collect();
        let to_master = drives.iter_mut().flat_map(|d| d.boot(0)).collect();
        Self { drives, to_master }
    }

    /// Deliver the master's frames to every drive, step them 1 ms, collect what they send.
    fn cycle(&mut self, from_master: &[CanFrame], now_ms: u64) -> Vec<CanFrame> {
        let mut out = std::mem::take(&mut self.to_master);
        for d in &mut self.drives {
            for f in from_master {
                out.extend(d.on_frame(f, now_ms));
            }
            out.extend(d.step(0.001, now_ms));
        }
        out
    }
}

fn setup(node: u8) -> hexapod_bridge::master::DriveSetup {
    hexapod_bridge::master::DriveSetup {
        node: NodeId::new(node).unwrap(),
        heartbeat_ms: 50,
        master_heartbeat: None,
        limits_counts: [
            (0.691 / METRES_PER_COUNT) as i32,
            (1.112 / METRES_PER_COUNT) as i32,
        ],
        following_window_counts: (0.005 / METRES_PER_COUNT) as u32,
    }
}

#[test]
fn the_master_brings_three_drives_to_operation_enabled() {
    use hexapod_bridge::master::{BringUp, HeartbeatMonitor};
    let mut bus = Bus::new(&[1, 2, 3]);
    let (mut bring_up, mut to_drives) =
        BringUp::start(vec![setup(1), setup(2), setup(3)], 0, 50, 500);
    let mut monitor = HeartbeatMonitor::default();
    for n in 1..=3 {
        monitor.watch(NodeId::new(n).unwrap(), 0);
    }
    let mut now = 0;
    while !bring_up.done() {
        now += 1;
        assert!(now < 300, "bring-up took over 300 ms");
        let received = bus.cycle(&to_drives, now);
        for f in &received {
            monitor.receive(f, now);
        }
        to_drives = bring_up.poll(&received, now).unwrap();
    }
    assert!(bus
        .drives
        .iter()
        .all(|d| d.state() == State::OperationEnabled));
    assert!(bus
        .drives
        .iter()
        .all(|d| d.nmt_state() == NmtState::Operational));
    // Enabling did not move any screw.
    assert!(bus
        .drives
        .iter()
        .all(|d| (d.position_m() - 0.9).abs() < 1e-9));
    // Heartbeats keep coming; one drive falling silent is noticed within three periods.
    for _ in 0..200 {
        now += 1;
        for f in bus.cycle(&[], now) {
            monitor.receive(&f, now);
        }
    }
    assert!(monitor.check(now, 150).is_ok());
    bus.drives.remove(1);
    let mut lost = None;
    for _ in 0..200 {
        now += 1;
        for f in bus.cycle(&[], now) {
            monitor.receive(&f, now);
        }
        if let Err(e) = monitor.check(now, 150) {
            lost = Some(e);
            break;
        }
    }
    let lost = lost.expect("the silent drive is noticed");
    assert_eq!(lost.node, 2);
    assert!(lost.silent_ms <= 151);
}

#[test]
fn a_drive_that_never_sends_its_statusword_tpdo_is_enabled_through_sdo_reads() {
    use hexapod_bridge::master::{BringUp, STATUSWORD_SILENCE_MS};
    let mut bus = Bus::new(&[1, 2]);
    let (mut bring_up, mut to_drives) = BringUp::start(vec![setup(1), setup(2)], 0, 50, 2000);
    let mut now = 0;
    let mut statusword_reads = 0;
    while !bring_up.done() {
        now += 1;
        assert!(now < 1500, "bring-up took over 1.5 s");
        // The bus loses every TPDO2 (statusword) of both drives.
        let received: Vec<CanFrame> = bus
            .cycle(&to_drives, now)
            .into_iter()
            .filter(|f| !(0x281..=0x282).contains(&f.id()))
            .collect();
        to_drives = bring_up.poll(&received, now).unwrap();
        statusword_reads += to_drives
            .iter()
            .filter(|f| (0x601..=0x602).contains(&f.id()) && f.data()[..4] == [0x40, 0x41, 0x60, 0])
            .count();
    }
    assert!(bus
        .drives
        .iter()
        .all(|d| d.state() == State::OperationEnabled));
    // Three transitions each (shutdown, switch on, enable), each seen by one read after the
    // silence, and none sooner.
    assert!(
        (6..=12).contains(&statusword_reads),
        "{statusword_reads} statusword reads"
    );
    assert!(now >= 3 * STATUSWORD_SILENCE_MS, "enabled after {now} ms");
}

#[test]
fn a_drive_that_does_not_answer_is_named() {
    use hexapod_bridge::master::{BringUp, BringUpError};
    let mut bus = Bus::new(&[1, 3]); // node 2 is missing
    let (mut bring_up, mut to_drives) =
        BringUp::start(vec![setup(1), setup(2), setup(3)], 0, 50, 500);
    let mut now = 0;
    let error = loop {
        now += 1;
        assert!(now < 200);
        let received = bus.cycle(&to_drives, now);
        match bring_up.poll(&received, now) {
            Ok(frames) => to_drives = frames,
            Err(e) => break e,
        }
    };
    assert!(
        matches!(error, BringUpError::Sdo { node: 2, .. }),
        "{error}"
    );
    assert_eq!(
        error.to_string(),
        "drive 2: node 2: SDO 0x6060:0 timed out after 50 ms"
    );
}
