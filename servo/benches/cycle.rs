//! Compute time of one control cycle for 18 drives (target: under 50 us): interpolation,
//! inverse kinematics of six legs, bounds, touchdown detection, and the 18 RPDO frames plus six
//! SYNCs, beside a baseline in the same run (the inverse kinematics of six legs alone); and the
//! servo process's whole cycle (`ServoLoop::step`: the 18 drives' answers taken in, the gate,
//! heartbeats, the core's cycle, the frames, the leg odometry and the state).

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use hexapod_bridge::canopen::{sync_frame, Function, NmtState, NodeId};
use hexapod_bridge::cia402::controlword;
use hexapod_bridge::master::{command_frame, pdo_layout};
use hexapod_bridge::simdrive::{DriveSettings, SimDrive};
use hexapod_bridge::units::Scaling;
use hexapod_bridge::CanFrame;
use hexapod_model::LegId;
use hexapod_servo::testing::FirstStep;
use hexapod_servo::{BusLayout, Outbox, ServoCore, ServoLoop, StartPose, Tick};

/// The loop's time at `ms` milliseconds.
fn tick(ms: u64) -> Tick {
    Tick {
        drive_ms: ms,
        stamp_ns: ms * 1_000_000,
    }
}

fn cycle(c: &mut Criterion) {
    let FirstStep {
        robot,
        kinematics: model,
        body,
        feet_m,
        plan,
    } = FirstStep::shipped();
    let screws = LegId::all()
        .map(|l| {
            model
                .screws_from_ground(l, &body, &feet_m[l.index()])
                .unwrap()
        })
        .collect::<Vec<_>>();
    let screws: [[f64; 3]; 6] = std::array::from_fn(|i| screws[i]);
    let fresh = ServoCore::new(
        model.clone(),
        robot.touchdown.clone(),
        robot.drives.cycle_hz,
        screws,
        body,
        0,
    );
    let mut servo = fresh.clone();
    servo.accept_plan(&plan).unwrap();
    let scaling = Scaling {
        metres_per_count: robot.drives.metres_per_count,
    };
    let nodes: Vec<[NodeId; 3]> = robot
        .legs
        .iter()
        .map(|l| l.node_ids.map(|n| NodeId::new(n).unwrap()))
        .collect();
    let currents = [[0.0; 3]; 6];
    let mut g = c.benchmark_group("servo_cycle_18_drives");
    g.bench_function("cycle_and_frames", |b| {
        b.iter(|| {
            // Restart the step when it ends so every iteration is a moving cycle.
            if servo.phase() != hexapod_model::messages::StepPhase::Moving {
                servo = fresh.clone();
                servo.accept_plan(&plan).unwrap();
            }
            // The drives as commanded (the bench times the cycle, not the tracking).
            let measured = *servo.commands_m();
            let commands = servo
                .cycle(black_box(&currents), black_box(&measured))
                .unwrap();
            let mut frames = Vec::with_capacity(24);
            for (i, leg) in nodes.iter().enumerate() {
                for (s, node) in leg.iter().enumerate() {
                    let target = scaling.counts(commands[i][s]).unwrap();
                    frames.push(command_frame(*node, controlword::ENABLE_OPERATION, target));
                }
                frames.push(sync_frame());
            }
            frames
        })
    });
    g.bench_function("baseline_six_leg_ik", |b| {
        b.iter(|| {
            LegId::all()
                .map(|l| {
                    model
                        .screws_from_ground(l, black_box(&body), &feet_m[l.index()])
                        .unwrap()
                })
                .fold(0.0, |a, s| a + s[0])
        })
    });
    // The whole loop, brought up against simulated drives; each iteration takes in the 18
    // answers to the last cycle's SYNC (the commanded positions) and runs one cycle.
    let layout = BusLayout::of_robot(&robot).unwrap();
    let start = StartPose {
        x_m: body.position().x,
        y_m: body.position().y,
        yaw_rad: 0.0,
    };
    let mut servo =
        ServoLoop::new(model.clone(), &robot, layout.clone(), start, "bench", 0).unwrap();
    let mut drives: Vec<Vec<SimDrive>> = layout
        .iter()
        .map(|bus| {
            bus.drives
                .iter()
                .map(|d| {
                    SimDrive::new(DriveSettings::of_robot(
                        &robot,
                        d.node,
                        screws[d.leg][d.screw],
                    ))
                })
                .collect()
        })
        .collect();
    let mut out = Outbox::default();
    let mut now_ms = 0u64;
    for (b, bus) in drives.iter_mut().enumerate() {
        for d in bus.iter_mut() {
            for f in d.boot(0) {
                servo.receive(b, &f, 0);
            }
        }
    }
    while !servo.is_running() {
        servo.step(tick(now_ms), &mut out).unwrap();
        now_ms += 1;
        for (b, bus) in drives.iter_mut().enumerate() {
            for d in bus.iter_mut() {
                let mut back: Vec<CanFrame> = Vec::new();
                for f in &out.bursts[b] {
                    back.extend(d.on_frame(f, now_ms));
                }
                back.extend(d.step(0.001, now_ms));
                for f in back {
                    servo.receive(b, &f, now_ms);
                }
            }
        }
        assert!(now_ms < 60_000, "bring-up did not finish");
    }
    servo.plan(plan.clone());
    let tpdo1 = pdo_layout()[1].clone();
    let answers = |servo: &ServoLoop| -> Vec<(usize, CanFrame)> {
        let commands = servo.core().unwrap().commands_m();
        let mut frames = Vec::with_capacity(18);
        for (b, bus) in layout.iter().enumerate() {
            for d in &bus.drives {
                let counts = scaling.counts(commands[d.leg][d.screw]).unwrap();
                let data = tpdo1.pack(&[u64::from(counts as u32), 0]);
                let id = u32::from(Function::Tpdo(1).cob_id(d.node));
                frames.push((b, CanFrame::new(id, &data).unwrap()));
            }
        }
        frames
    };
    servo.step(tick(now_ms), &mut out).unwrap();
    let (fresh_loop, fresh_ms) = (servo.clone(), now_ms);
    let heartbeats: Vec<(usize, CanFrame)> = layout
        .iter()
        .enumerate()
        .flat_map(|(b, bus)| {
            bus.drives
                .iter()
                .map(move |d| (b, NmtState::Operational.heartbeat(d.node)))
        })
        .collect();
    g.bench_function("servo_loop_step", |b| {
        b.iter(|| {
            if servo.core().unwrap().phase() != hexapod_model::messages::StepPhase::Moving {
                servo = fresh_loop.clone();
                now_ms = fresh_ms;
            }
            now_ms += 1;
            for (bus, f) in answers(&servo) {
                servo.receive(bus, &f, now_ms);
            }
            // The drives' heartbeats, at robot.toml's period or more often.
            if now_ms % 50 == 0 {
                for (bus, f) in &heartbeats {
                    servo.receive(*bus, f, now_ms);
                }
            }
            servo.step(black_box(tick(now_ms)), &mut out).unwrap();
            out.bursts.len()
        })
    });
    g.finish();
}

criterion_group!(benches, cycle);
criterion_main!(benches);
