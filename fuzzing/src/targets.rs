//! One function a target. Each returns quietly on input its decoder refuses, and panics when
//! a property of the decoder breaks.

use std::path::Path;

use hexapod_bridge::burst;
use hexapod_model::config::{
    parse_str, ConfigErrors, PerceptionConfig, PlannerConfig, RecordConfig, RobotConfig, SimConfig,
};
use hexapod_model::messages::{decode_named, reencode_named, schema_names, MessageError};
use hexapod_terrain::{AscLimits, HeightField};

/// Every message type's decoder. The first byte picks the schema, the rest is the payload as
/// it would arrive on its key (JSON, or protobuf for the bulk messages). Whatever decodes has
/// validated (the decoder validates), and re-encodes to a payload that decodes to the same
/// message; a refusal names its schema.
pub fn messages(data: &[u8]) {
    let Some((&pick, payload)) = data.split_first() else {
        return;
    };
    let names = schema_names();
    let schema = names[usize::from(pick) % names.len()];
    match reencode_named(schema, payload, None) {
        Ok((message, again)) => match decode_named(schema, &again) {
            Ok(twice) => assert_eq!(twice, message, "{schema}: re-encoded, it decodes else"),
            Err(e) => panic!("{schema}: decoded, re-encoded and then refused: {e}"),
        },
        Err(
            MessageError::Json { schema: named, .. }
            | MessageError::Protobuf { schema: named, .. }
            | MessageError::Invalid { schema: named, .. },
        ) => {
            assert_eq!(named, schema, "the refusal names another schema");
        }
        Err(e) => panic!("{schema}: a refusal that names no payload problem: {e}"),
    }
}

/// The ESRI ASCII reader, within a small cap (so that the fuzzer cannot spend its memory on
/// a grid the cap would allow in use). What it accepts is within the cap and writes out to a
/// file that reads back the same grid (heights to the micrometre the writer keeps); what it
/// refuses it refuses at a line of the file.
pub fn asc(data: &[u8]) {
    // The file reader refuses other bytes before parsing (`read_asc_file`).
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let limits = AscLimits {
        max_cells: 1 << 16,
        source: "the fuzz target's cap",
    };
    match HeightField::from_asc_within(text, &limits) {
        Ok(grid) => {
            assert!(grid.cols() * grid.rows() <= limits.max_cells);
            let written = grid.to_asc();
            let back = HeightField::from_asc_within(&written, &limits)
                .unwrap_or_else(|e| panic!("a grid read in does not read back written out: {e}"));
            assert_eq!((back.cols(), back.rows()), (grid.cols(), grid.rows()));
            assert_eq!(back.cell_m(), grid.cell_m());
            for (a, b) in grid.heights_m().iter().zip(back.heights_m()) {
                assert!(
                    (a.is_nan() && b.is_nan()) || (a - b).abs() <= 1e-6 * a.abs().max(1.0),
                    "height {a} written out reads back {b}"
                );
            }
        }
        Err(e) => {
            let lines = text.lines().count().max(1);
            assert!(
                (1..=lines + 1).contains(&e.line),
                "an error at line {} of a {lines}-line file: {e}",
                e.line
            );
            assert!(!e.message.is_empty());
        }
    }
}

/// The virtual CAN bus's burst decoder. A burst it accepts names each bus once, holds at least
/// one classic frame for each, and is exactly what the encoder makes of its buses' frames: the
/// wire form has one spelling.
pub fn can_burst(data: &[u8]) {
    if let Some(b) = burst::decode(data) {
        assert!(!b.buses.is_empty());
        for (k, bus) in b.buses.iter().enumerate() {
            assert!(burst::is_valid_interface(bus.interface));
            assert!(b.buses[..k].iter().all(|o| o.interface != bus.interface));
            assert!(!bus.frames.is_empty());
            for frame in &bus.frames {
                assert!(frame.id() <= hexapod_bridge::CanFrame::MAX_ID);
                assert!(frame.data().len() <= 8);
            }
        }
        let again = burst::encode(
            b.sender_id,
            b.buses
                .iter()
                .map(|bus| (bus.interface, bus.frames.as_slice())),
        );
        assert_eq!(again.as_deref(), Ok(data), "a second spelling");
    }
}

/// The configuration loader, for each of its TOML files (the first byte picks which). Every
/// error names the file and where in it (a line or a key, the line within the file).
pub fn config(data: &[u8]) {
    let Some((&pick, text)) = data.split_first() else {
        return;
    };
    let Ok(text) = std::str::from_utf8(text) else {
        return;
    };
    let check = |name: &str, result: Result<(), ConfigErrors>| {
        let Err(ConfigErrors(errors)) = result else {
            return;
        };
        assert!(!errors.is_empty(), "{name}: refused with no error");
        let lines = text.lines().count().max(1);
        for e in &errors {
            assert_eq!(e.file, Path::new(name), "{e}");
            assert!(e.line.is_some() || e.key.is_some(), "{name}: nowhere: {e}");
            if let Some(line) = e.line {
                assert!(
                    (1..=lines + 1).contains(&line),
                    "{name}: line {line} of {lines}: {e}"
                );
            }
            assert!(!e.message.is_empty(), "{e}");
        }
    };
    match pick % 5 {
        0 => check(
            "robot.toml",
            parse_str::<RobotConfig>(Path::new("robot.toml"), text).map(|_| ()),
        ),
        1 => check(
            "planner.toml",
            parse_str::<PlannerConfig>(Path::new("planner.toml"), text).map(|_| ()),
        ),
        2 => check(
            "perception.toml",
            parse_str::<PerceptionConfig>(Path::new("perception.toml"), text).map(|_| ()),
        ),
        3 => check(
            "sim.toml",
            parse_str::<SimConfig>(Path::new("sim.toml"), text).map(|_| ()),
        ),
        _ => check(
            "record.toml",
            parse_str::<RecordConfig>(Path::new("record.toml"), text).map(|_| ()),
        ),
    }
}

/// A bus with three simulated drives and the master bringing them up, fed arbitrary frames
/// between its own. The input is a stream of bus events ([`crate::inputs::BusEvents`]): a frame
/// is put on the bus (every drive and the master receive it), a wait `k` lets `k % 8`
/// milliseconds pass (each drive steps, the master polls what arrived). Whatever arrives,
/// nothing panics, each drive's power state moves only along CiA 402's transitions, and its
/// screw moves no faster than its speed limit.
pub fn can_bus(data: &[u8]) {
    use crate::inputs::{typed, BusEvent, BusEvents, Frame};
    use hexapod_bridge::canopen::NodeId;
    use hexapod_bridge::master::{BringUp, DriveSetup};
    use hexapod_bridge::simdrive::{DriveSettings, SimDrive};
    use hexapod_bridge::CanFrame;

    const METRES_PER_COUNT: f64 = 1e-6;
    const MAX_SPEED_M_S: f64 = 0.1;
    let nodes = [1u8, 2, 3].map(|n| NodeId::new(n).expect("1-3 are node ids"));
    let mut drives = nodes.map(|node| {
        SimDrive::new(DriveSettings {
            node,
            metres_per_count: METRES_PER_COUNT,
            max_speed_m_s: MAX_SPEED_M_S,
            max_accel_m_s2: 1.0,
            initial_position_m: 0.9,
            rated_force_n: 2000.0,
        })
    });
    let setups = nodes
        .iter()
        .map(|&node| DriveSetup {
            node,
            heartbeat_ms: 50,
            master_heartbeat: None,
            limits_counts: [
                (0.691 / METRES_PER_COUNT) as i32,
                (1.112 / METRES_PER_COUNT) as i32,
            ],
            following_window_counts: (0.005 / METRES_PER_COUNT) as u32,
        })
        .collect();
    let mut now_ms = 0u64;
    let mut to_master: Vec<CanFrame> = Vec::new();
    for d in &mut drives {
        to_master.extend(d.boot(now_ms));
    }
    let (mut master, mut to_drives) = BringUp::start(setups, now_ms, 50, 500);
    let mut master_failed = false;
    let Ok(events) = typed::<BusEvents<Frame>>(data) else {
        return;
    };
    // Deliver frames to the drives, checking each one's state change.
    let deliver = |drives: &mut [SimDrive; 3], frames: &[CanFrame], now_ms: u64| {
        let mut out = Vec::new();
        for d in drives.iter_mut() {
            for f in frames {
                let before = d.state();
                out.extend(d.on_frame(f, now_ms));
                check_transition(before, d.state());
            }
        }
        out
    };
    for event in events.0 {
        let op = match event {
            BusEvent::Frame(Frame { id, data }) => {
                let frame =
                    CanFrame::new(u32::from(id), &data).expect("11 bits and 8 bytes at most");
                to_master.push(frame);
                to_master.extend(deliver(&mut drives, &[frame], now_ms));
                continue;
            }
            BusEvent::Wait(op) => op,
        };
        let dt_ms = u64::from(op % 8);
        now_ms += dt_ms;
        let frames = std::mem::take(&mut to_drives);
        to_master.extend(deliver(&mut drives, &frames, now_ms));
        for d in &mut drives {
            let (before, at) = (d.state(), d.position_m());
            to_master.extend(d.step(dt_ms as f64 * 1e-3, now_ms));
            check_transition(before, d.state());
            let moved = (d.position_m() - at).abs();
            assert!(
                moved <= MAX_SPEED_M_S * dt_ms as f64 * 1e-3 + METRES_PER_COUNT,
                "a screw moved {moved} m in {dt_ms} ms"
            );
        }
        if !master_failed {
            match master.poll(&std::mem::take(&mut to_master), now_ms) {
                Ok(frames) => to_drives = frames,
                // A bring-up that fails says so and sends nothing more.
                Err(_) => master_failed = true,
            }
        } else {
            to_master.clear();
        }
    }
}

/// The power state machine's transitions (CiA 402 figure: 1-16), and two of them taken in
/// one event (3 + 4 on one controlword, 13 + 14 within one step).
fn check_transition(from: hexapod_bridge::cia402::State, to: hexapod_bridge::cia402::State) {
    use hexapod_bridge::cia402::State::{self, *};
    fn single(from: State, to: State) -> bool {
        matches!(
            (from, to),
            (NotReadyToSwitchOn, SwitchOnDisabled)      // 1
                | (SwitchOnDisabled, ReadyToSwitchOn)   // 2
                | (ReadyToSwitchOn, SwitchedOn)         // 3
                | (SwitchedOn, OperationEnabled)        // 4
                | (OperationEnabled, SwitchedOn)        // 5
                | (SwitchedOn, ReadyToSwitchOn)         // 6
                | (ReadyToSwitchOn, SwitchOnDisabled)   // 7
                | (OperationEnabled, ReadyToSwitchOn)   // 8
                | (OperationEnabled, SwitchOnDisabled)  // 9
                | (SwitchedOn, SwitchOnDisabled)        // 10
                | (OperationEnabled, QuickStopActive)   // 11
                | (QuickStopActive, SwitchOnDisabled)   // 12
                | (QuickStopActive, OperationEnabled)   // 16
                | (FaultReactionActive, Fault)          // 14
                | (Fault, SwitchOnDisabled) // 15
        ) || (to == FaultReactionActive && !matches!(from, Fault | FaultReactionActive))
        // 13
    }
    let ok = from == to
        || single(from, to)
        || State::ALL
            .iter()
            .any(|&via| single(from, via) && single(via, to));
    assert!(ok, "the drive went from {from:?} to {to:?}");
}

/// The servo's plan acceptance and the cycles after it, on well-typed plans: the planner's
/// first step on flat ground (the servo's fixture) with its numbers changed by the input's
/// edits ([`crate::inputs::PlanEdits`]: which number, set to any finite value, scaled or
/// shifted). Whatever the plan, nothing panics; a plan taken is run for up to 3 s of
/// 1 ms cycles (the drives at their commands, no load), and every command is within the screw
/// bounds, every change within the screw speed and every change of rate within the screw
/// acceleration, until the step ends or the servo faults.
pub fn servo_plan(data: &[u8]) {
    use crate::inputs::{typed, Edit, PlanEdit, PlanEdits};
    use hexapod_servo::testing::FirstStep;
    use hexapod_servo::ServoCore;
    use std::sync::OnceLock;

    static START: OnceLock<(FirstStep, serde_json::Value, hexapod_model::Screws)> = OnceLock::new();
    let (start, plan_json, screws) = START.get_or_init(|| {
        let start = FirstStep::shipped();
        let json = serde_json::to_value(&start.plan).expect("the fixture serializes");
        let screws = start.screws();
        (start, json, screws)
    });
    let mut json = plan_json.clone();
    let mut numbers = Vec::new();
    numbers_of(&mut json, &mut numbers);
    let count = numbers.len();
    let Ok(PlanEdits(edits)) = typed::<PlanEdits>(data) else {
        return;
    };
    for PlanEdit { edit, index, value } in edits {
        let number = &mut *numbers[usize::from(index) % count];
        let old = number.as_f64().unwrap_or(0.0);
        let new = match edit {
            Edit::Set => value,
            Edit::Scale => old * value,
            Edit::Shift => old + value,
        };
        // Only what JSON can carry reaches the servo (the decoder takes JSON).
        let Some(new) = serde_json::Number::from_f64(new) else {
            return;
        };
        *number = serde_json::Value::Number(new);
    }
    drop(numbers);
    // Well-typed: a number where an integer belongs is a decoding error, not a plan.
    let Ok(plan) = serde_json::from_value::<hexapod_model::messages::StepPlan>(json) else {
        return;
    };
    let robot = &start.robot;
    let kinematics = &start.kinematics;
    let mut servo = ServoCore::new(
        kinematics.clone(),
        robot.touchdown.clone(),
        robot.drives.cycle_hz,
        *screws,
        start.body,
        0,
    );
    if servo.accept_plan(&plan).is_err() {
        return;
    }
    let dt_s = 1.0 / robot.drives.cycle_hz;
    let (lo, hi) = (kinematics.leg.screw_min_m, kinematics.leg.screw_max_m);
    let v_max = kinematics.screw_max_speed_m_s;
    let a_max = kinematics.screw_max_accel_m_s2;
    let mut last = *screws;
    let mut rate = [[0.0f64; 3]; 6];
    let currents = [[0.0; 3]; 6];
    for cycle in 0..(3.0 * robot.drives.cycle_hz) as usize {
        let Ok(commands) = servo.cycle(&currents, &last) else {
            return;
        };
        for i in 0..6 {
            for s in 0..3 {
                let c = commands[i][s];
                assert!(
                    (lo[s]..=hi[s]).contains(&c),
                    "cycle {cycle}: leg {} L{} commanded {c} m outside [{}, {}]",
                    i + 1,
                    s + 1,
                    lo[s],
                    hi[s]
                );
                let r = (c - last[i][s]) / dt_s;
                assert!(
                    r.abs() <= v_max * (1.0 + 1e-9),
                    "cycle {cycle}: leg {} L{} at {r} m/s",
                    i + 1,
                    s + 1
                );
                let a = (r - rate[i][s]) / dt_s;
                assert!(
                    a.abs() <= a_max * (1.0 + 1e-6) + 1e-9 / dt_s / dt_s,
                    "cycle {cycle}: leg {} L{} at {a} m/s2",
                    i + 1,
                    s + 1
                );
                rate[i][s] = r;
            }
        }
        last = commands;
        if servo.phase() != hexapod_model::messages::StepPhase::Moving {
            return;
        }
    }
}

/// Every number in a JSON value, depth first.
fn numbers_of<'a>(value: &'a mut serde_json::Value, out: &mut Vec<&'a mut serde_json::Value>) {
    match value {
        serde_json::Value::Number(_) => out.push(value),
        serde_json::Value::Array(items) => items.iter_mut().for_each(|v| numbers_of(v, out)),
        serde_json::Value::Object(fields) => fields.values_mut().for_each(|v| numbers_of(v, out)),
        _ => {}
    }
}

/// The servo's loop, the master of 18 simulated drives on six buses, fed arbitrary frames
/// during a planned step: brought up and standing on flat ground, given the fixture plan, then
/// run millisecond by millisecond with the input's frames delivered to it beside the drives'
/// own (forged position and current feedback, statuswords, SDO answers, EMCYs, heartbeats, NMT).
/// The input ([`crate::inputs::LoopInput`]) says where in the step it starts (at 0-5 s, a
/// second apart), then is a stream of events: a frame delivered from bus `bus % 6`, or a wait
/// `k` that lets `k % 32` milliseconds pass (0.5 s of them at most).
/// Whatever it receives, nothing panics and every target the loop sends a drive is within that
/// screw's bounds; the loop may fault and quick-stop, and then sends no target at all. 0.2 s
/// more are run after the input, then it ends.
pub fn servo_loop(data: &[u8]) {
    use crate::inputs::{typed, BusEvent, Frame, LoopInput, RoutedFrame};
    use hexapod_bridge::CanFrame;
    use hexapod_servo::testing::{DriveRig, FirstStep};

    thread_local! {
        // Brought up and stood up once (4 s of simulated milliseconds), given the step, and
        // kept at each second of it, each forked for an input that starts there.
        static ALONG_THE_STEP: Vec<DriveRig> = {
            let start = FirstStep::shipped();
            let mut rig = DriveRig::new(&start, |_, _| Some(0.0));
            rig.bring_up();
            let mut plan = start.plan.clone();
            plan.header.seq = 1;
            rig.servo.plan(plan);
            // What happened standing up is not this target's: its inputs are checked from here.
            rig.targets.clear();
            rig.events.clear();
            let mut kept = vec![rig.fork()];
            for _ in 0..5 {
                for _ in 0..1000 {
                    rig.tick();
                }
                let mut at = rig.fork();
                at.targets.clear();
                kept.push(at);
            }
            kept
        };
    }
    let Ok(LoopInput { start_s, events }) = typed::<LoopInput>(data) else {
        return;
    };
    let mut rig = ALONG_THE_STEP.with(|kept| kept[usize::from(start_s) % kept.len()].fork());
    let leg = &rig.kinematics.leg;
    let (lo, hi) = (leg.screw_min_m, leg.screw_max_m);
    let mut checked = 0;
    let mut check = |rig: &DriveRig| {
        for &(leg, screw, target_m) in &rig.targets[checked..] {
            assert!(
                (lo[screw]..=hi[screw]).contains(&target_m),
                "leg {} L{} sent the target {target_m} m outside [{}, {}]",
                leg + 1,
                screw + 1,
                lo[screw],
                hi[screw]
            );
        }
        checked = rig.targets.len();
    };
    let buses = rig.layout.len();
    // The input's time, then a little more: a fuzzer's long input costs no more than that.
    let input_end_ms = rig.now_ms + 500;
    for event in events.0 {
        match event {
            BusEvent::Frame(RoutedFrame {
                bus,
                frame: Frame { id, data },
            }) => {
                if let Ok(frame) = CanFrame::new(u32::from(id), &data) {
                    let now_ms = rig.now_ms;
                    rig.servo.receive(usize::from(bus) % buses, &frame, now_ms);
                }
            }
            BusEvent::Wait(op) => {
                if rig.now_ms >= input_end_ms {
                    break;
                }
                for _ in 0..op % 32 {
                    if rig.try_tick().is_err() {
                        check(&rig);
                        return;
                    }
                }
                check(&rig);
            }
        }
    }
    for _ in 0..200 {
        if rig.try_tick().is_err() {
            break;
        }
    }
    check(&rig);
}

/// A recording as `hexapod replay` and `hexapod plot` read it: the input is the file's bytes
/// (empty, truncated, corrupt, chunks that claim what they do not hold). What the reader
/// accepts holds at least one sample, in log time order, no more than the file's readable
/// messages (the views are left out, a torn end is dropped); its series (the
/// plot's) has one body position and one set of screws per time, times from zero on in order,
/// and margins only at those times. What recovery accepts is a whole MCAP file holding exactly
/// the messages it counted: the input's first ones, unchanged.
pub fn recording(data: &[u8]) {
    // Not `mcap::MessageStream` on the input: it reserves what a chunk's record claims (see
    // `mcap_read`). The recovered file, written by the recorder's writer, it reads.
    use hexapod_recording::mcap_read::Messages;
    use hexapod_recording::record::{read_samples, recover, ENCODING_KEY};
    use hexapod_recording::series::series_of;

    let path = Path::new("fuzzed.mcap");
    if let Ok(samples) = read_samples(data, path) {
        assert!(!samples.is_empty(), "a recording read with no samples");
        assert!(
            samples
                .windows(2)
                .all(|w| w[0].log_time_ns <= w[1].log_time_ns),
            "samples out of log time order"
        );
        let readable = Messages::new(data)
            .expect("the reader read it as MCAP")
            .take_while(Result::is_ok)
            .count();
        assert!(
            samples.len() <= readable,
            "{} samples from {readable} readable messages",
            samples.len()
        );
        if let Ok((series, _map)) = series_of(&samples) {
            let n = series.t_s.len();
            assert!(n > 0, "a series with no times");
            assert_eq!(series.body_m.len(), n, "body positions against times");
            assert_eq!(series.screws_m.len(), n, "screws against times");
            assert!(
                series.feet_m.is_empty() || series.feet_m.len() == n,
                "feet against times"
            );
            assert!(
                series.t_s[0] >= 0.0 && series.t_s.windows(2).all(|w| w[0] <= w[1]),
                "times out of order"
            );
            assert!(
                series.margin_m.iter().all(|(t, _)| series.t_s.contains(t)),
                "a margin at no sample's time"
            );
        }
    }
    let mut fixed = std::io::Cursor::new(Vec::new());
    let Ok(recovered) = recover(data, path, &mut fixed) else {
        return;
    };
    let fixed = fixed.into_inner();
    let again: Vec<_> = mcap::MessageStream::new(&fixed)
        .expect("a recovered file is MCAP")
        .map(|m| m.expect("a recovered file reads whole"))
        .collect();
    assert_eq!(
        again.len() as u64,
        recovered.messages,
        "recovery counted other messages than it wrote"
    );
    assert!(
        mcap::Summary::read(&fixed)
            .expect("a recovered file's summary reads")
            .is_some(),
        "a recovered file without a summary"
    );
    let original = Messages::new(data).expect("recovery read it as MCAP");
    for (theirs, ours) in original.zip(&again) {
        let theirs = theirs.expect("recovery stopped before a damaged record");
        assert_eq!(
            (
                theirs.channel.topic.as_str(),
                theirs.log_time,
                &theirs.data[..]
            ),
            (ours.channel.topic.as_str(), ours.log_time, &ours.data[..]),
            "a recovered message differs from the original"
        );
        assert_eq!(
            theirs.channel.metadata.get(ENCODING_KEY),
            ours.channel.metadata.get(ENCODING_KEY),
            "a recovered channel lost its encoding"
        );
    }
}
