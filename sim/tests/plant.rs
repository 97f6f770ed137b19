//! The plant applies the frames of a late cycle SYNC by SYNC: a stalled sim process ends where
//! one that kept time would have, with no following error, and every SYNC answered.

use std::path::Path;

use hexapod_bridge::canopen::{sync_frame, Emcy, Function, NodeId};
use hexapod_bridge::cia402::controlword;
use hexapod_bridge::master::{command_frame, BringUp, DriveSetup};
use hexapod_bridge::simdrive::{DriveSettings, SimDrive};
use hexapod_bridge::units::Scaling;
use hexapod_bridge::CanFrame;
use hexapod_model::config::{load_file, RobotConfig};
use hexapod_model::{LegId, RobotModel};
use hexapod_sim::plant::Plant;
use hexapod_sim::World;
use hexapod_terrain::HeightField;

const CYCLE_HZ: f64 = 250.0;

fn config() -> RobotConfig {
    load_file(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/robot.toml")).unwrap()
}

/// The robot standing on flat ground, its 18 drives in Operation enabled.
fn plant() -> (Plant, RobotConfig) {
    plant_with(|_| {})
}

/// The same, the true robot changed by `change` from the model.
fn plant_with(change: impl FnOnce(&mut hexapod_sim::TrueRobot)) -> (Plant, RobotConfig) {
    let c = config();
    let model = RobotModel::from_config(&c).unwrap();
    let standstill = model.screws_from_leg(&model.rcmkm_leg_m).unwrap();
    let drives = LegId::all()
        .map(|leg| {
            let hip = &c.legs[leg.index()];
            hip.node_ids
                .iter()
                .enumerate()
                .map(|(s, n)| {
                    let d = SimDrive::new(DriveSettings::of_robot(
                        &c,
                        NodeId::new(*n).unwrap(),
                        standstill[s],
                    ));
                    (d, leg.index(), s)
                })
                .collect()
        })
        .collect();
    let ground = HeightField::from_fn(-2.0, -2.0, 0.025, 160, 160, |_, _| 0.0).unwrap();
    let mut robot = hexapod_sim::TrueRobot::exact(&model);
    change(&mut robot);
    let world = World::standing(robot, ground, 0.0, 0.0, 0.0, &[standstill; 6]).unwrap();
    let mut plant = Plant::new(drives, world, 1.0 / CYCLE_HZ);
    let boot = plant.boot(0);
    let window = (c.drives.following_window_m / c.drives.metres_per_count) as u32;
    let scaling = Scaling {
        metres_per_count: c.drives.metres_per_count,
    };
    let limits = [scaling.counts(0.5).unwrap(), scaling.counts(1.2).unwrap()];
    let (mut bring_ups, mut to_buses): (Vec<BringUp>, Vec<Vec<CanFrame>>) = c
        .legs
        .iter()
        .map(|hip| {
            let setups = hip
                .node_ids
                .iter()
                .map(|n| DriveSetup {
                    node: NodeId::new(*n).unwrap(),
                    heartbeat_ms: c.drives.heartbeat_ms,
                    master_heartbeat: None,
                    limits_counts: limits,
                    following_window_counts: window,
                })
                .collect();
            BringUp::start(setups, 0, 50, 500)
        })
        .unzip();
    for (to, b) in to_buses.iter_mut().zip(boot) {
        to.extend(b);
    }
    for k in 1..500u64 {
        let out = plant.cycle(&to_buses, 4 * k, 1.0 / CYCLE_HZ, true);
        to_buses = out
            .frames
            .iter()
            .zip(&mut bring_ups)
            .map(|(r, b)| b.poll(r, 4 * k).unwrap())
            .collect();
        if bring_ups.iter().all(BringUp::done) {
            return (plant, c);
        }
    }
    panic!("bring-up did not finish");
}

/// One cycle's frames for every bus: each drive's target, then the SYNC.
fn cycle_frames(c: &RobotConfig, targets_m: &[[f64; 3]; 6]) -> Vec<Vec<CanFrame>> {
    let scaling = Scaling {
        metres_per_count: c.drives.metres_per_count,
    };
    c.legs
        .iter()
        .enumerate()
        .map(|(i, hip)| {
            let mut frames: Vec<CanFrame> = hip
                .node_ids
                .iter()
                .enumerate()
                .map(|(s, n)| {
                    command_frame(
                        NodeId::new(*n).unwrap(),
                        controlword::ENABLE_OPERATION,
                        scaling.counts(targets_m[i][s]).unwrap(),
                    )
                })
                .collect();
            frames.push(sync_frame());
            frames
        })
        .collect()
}

/// Targets ramping leg 1's screws out at 80 % of their top speed for `n` cycles.
fn ramp(plant: &Plant, c: &RobotConfig, n: usize) -> Vec<[[f64; 3]; 6]> {
    let start = plant.screw_lengths();
    let per_cycle_m = 0.8 * c.leg.screw_max_speed_m_s / CYCLE_HZ;
    (1..=n)
        .map(|k| {
            let mut t = start;
            for screw in t[0].iter_mut() {
                *screw += per_cycle_m * k as f64;
            }
            t
        })
        .collect()
}

fn count(frames: &[CanFrame], f: impl Fn(&CanFrame) -> bool) -> usize {
    frames.iter().filter(|x| f(x)).count()
}

fn is_emcy(frame: &CanFrame) -> bool {
    matches!(Function::of(frame.id()), Some((Function::Emcy, Some(_))))
        && Emcy::parse(frame).is_ok_and(|(_, e)| e.error_code != Emcy::NO_ERROR)
}

fn is_tpdo1(frame: &CanFrame) -> bool {
    matches!(Function::of(frame.id()), Some((Function::Tpdo(1), Some(_))))
}

#[test]
fn a_stalled_cycle_is_replayed_sync_by_sync_and_ends_where_a_timely_one_does() {
    let (mut timely, c) = plant();
    let (mut stalled, _) = plant();
    let n = 30;
    let targets = ramp(&timely, &c, n);
    let start_m = timely.screw_lengths()[0][0];
    let mut timely_frames = Vec::new();
    for (k, t) in targets.iter().enumerate() {
        let out = timely.cycle(
            &cycle_frames(&c, t),
            2000 + 4 * k as u64,
            1.0 / CYCLE_HZ,
            true,
        );
        assert_eq!(out.replayed, 0, "one SYNC a cycle replays nothing");
        timely_frames.extend(out.frames.into_iter().flatten());
    }
    // The same 30 cycles' frames arriving at once after a 120 ms stall.
    let mut piled: Vec<Vec<CanFrame>> = vec![Vec::new(); 6];
    for t in &targets {
        for (bus, frames) in piled.iter_mut().zip(cycle_frames(&c, t)) {
            bus.extend(frames);
        }
    }
    let out = stalled.cycle(&piled, 2000 + 4 * n as u64, n as f64 / CYCLE_HZ, true);
    assert_eq!(out.replayed, n - 1);
    assert_eq!(stalled.replayed_cycles(), (n - 1) as u64);
    let stalled_frames: Vec<CanFrame> = out.frames.into_iter().flatten().collect();
    assert_eq!(count(&stalled_frames, is_emcy), 0, "no following error");
    assert_eq!(count(&timely_frames, is_emcy), 0);
    // Every SYNC answered by every drive's TPDO1, as in time.
    assert_eq!(count(&stalled_frames, is_tpdo1), 18 * n);
    assert_eq!(count(&timely_frames, is_tpdo1), 18 * n);
    // Leg 1 really moved: at most to the last latched target (29 cycles of 0.32 mm), less the
    // 3.2 mm that accelerating to 0.08 m/s at 1 m/s^2 costs, give or take the cycle of lag.
    let (a, b) = (timely.screw_lengths(), stalled.screw_lengths());
    let moved_m = a[0][0] - start_m;
    let latched_m = 0.8 * c.leg.screw_max_speed_m_s / CYCLE_HZ * (n - 1) as f64;
    assert!(
        moved_m > latched_m - 0.004 && moved_m <= latched_m,
        "moved {moved_m}, last latched target {latched_m}"
    );
    for i in 0..6 {
        for s in 0..3 {
            assert!((a[i][s] - b[i][s]).abs() < 1e-9, "leg {} L{}", i + 1, s + 1);
        }
    }
    let (oa, ob) = (
        timely.observation().unwrap(),
        stalled.observation().unwrap(),
    );
    assert!((oa.body.position() - ob.body.position()).norm() < 1e-9);
    assert_eq!(oa.contacts, ob.contacts);
}

#[test]
fn frames_after_the_last_sync_wait_for_the_next_one_without_a_replay() {
    let (mut plant, c) = plant();
    let targets = ramp(&plant, &c, 2);
    // Cycle 1's targets and SYNC, then cycle 2's targets before its SYNC.
    let mut frames = cycle_frames(&c, &targets[0]);
    for (bus, next) in frames.iter_mut().zip(cycle_frames(&c, &targets[1])) {
        bus.extend(next[..3].iter().cloned());
    }
    let before = plant.screw_lengths()[0][0];
    let out = plant.cycle(&frames, 2000, 1.0 / CYCLE_HZ, true);
    assert_eq!(out.replayed, 0);
    let flat: Vec<CanFrame> = out.frames.into_iter().flatten().collect();
    assert_eq!(count(&flat, is_tpdo1), 18);
    // Moved towards cycle 1's target only (latched at its SYNC), one period's worth.
    let moved_m = plant.screw_lengths()[0][0] - before;
    let per_cycle_m = 0.8 * c.leg.screw_max_speed_m_s / CYCLE_HZ;
    assert!(
        moved_m > 0.0 && moved_m <= per_cycle_m + 1e-9,
        "moved {moved_m}"
    );
}

#[test]
fn the_sensors_read_at_their_rates_and_number_what_they_publish() {
    use hexapod_model::config::ConfigSet;
    use hexapod_sim::sensors::Sensors;

    let (mut plant, c) = plant();
    let mut set =
        ConfigSet::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../config")).unwrap();
    set.robot.drives.cycle_hz = CYCLE_HZ;
    let mut sensors = Sensors::new(&set, [0.0; 3]).unwrap();
    let hold = cycle_frames(&c, &plant.screw_lengths());
    let (mut imu, mut truths, mut frames) = (Vec::new(), Vec::new(), Vec::new());
    // One simulated second.
    for cycle in 0..CYCLE_HZ as u64 {
        plant.cycle(&hold, 2000 + 4 * cycle, 1.0 / CYCLE_HZ, true);
        let stamp_ns = 1_000_000_000 + cycle * 4_000_000;
        let readings = sensors.read(&mut plant, cycle, stamp_ns);
        let truth_yaw = plant.observation().unwrap().body.orientation.yaw_rad;
        if let Some(m) = readings.imu {
            imu.push((m.header.seq, m.orientation.yaw_rad - truth_yaw));
        }
        if let Some(frame) = readings.frame {
            assert_eq!(frame.stamp_ns, stamp_ns);
            // A busy camera takes every other frame.
            if frames.len() % 2 == 0 {
                sensors.frame_taken();
            }
            frames.push(frame.seq);
        }
        if let Some(t) = readings.truth {
            assert_eq!(t.header.timestamp.as_nanos(), stamp_ns);
            truths.push(t.header.seq);
        }
    }
    // 50 Hz of truth at 250 Hz is every fifth cycle.
    assert_eq!(truths, (1..=50).collect::<Vec<_>>());
    // 10 Hz of frames, numbered by the frames the camera took.
    assert_eq!(frames, [1, 2, 2, 3, 3, 4, 4, 5, 5, 6]);
    // The IMU: numbered as published, within a cycle's rounding of its rate (every third
    // cycle for 100 Hz at 250 Hz), its noise of sim.toml's deviation about the truth.
    let seqs: Vec<u64> = imu.iter().map(|(s, _)| *s).collect();
    assert_eq!(seqs, (1..=seqs.len() as u64).collect::<Vec<_>>());
    let rate_hz = seqs.len() as f64;
    let cycles_per_sample = (CYCLE_HZ / set.sim.imu.rate_hz).round();
    assert!(
        (rate_hz - CYCLE_HZ / cycles_per_sample).abs() <= 1.0,
        "{rate_hz} Hz"
    );
    let sigma = set.sim.imu.orientation_noise_rad;
    let errors: Vec<f64> = imu.iter().map(|(_, e)| *e).collect();
    let mean = errors.iter().sum::<f64>() / errors.len() as f64;
    let std = (errors.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / errors.len() as f64).sqrt();
    assert!(
        mean.abs() < 3.0 * sigma / (errors.len() as f64).sqrt() + 1e-12,
        "mean {mean}"
    );
    assert!(
        (std - sigma).abs() < 0.3 * sigma,
        "deviation {std} against {sigma}"
    );
}

#[test]
fn each_drive_reads_its_load_with_the_true_robots_offset_screw_friction_and_noise() {
    // Per mille of the rated 1600 N: 100 of offset on leg 1's L1, 50 of friction on its L2,
    // 10 of noise on leg 2's L1; the model's plant beside it, on the same commands.
    let (mut exact, c) = plant();
    let (mut off, _) = plant_with(|r| {
        r.drive_errors[0][0].offset_n = 160.0;
        r.drive_errors[0][1].friction_n = 80.0;
        r.drive_errors[1][0].noise_n = 16.0;
    });
    let current = |p: &mut Plant, leg: usize, screw: usize| {
        f64::from(p.drives_mut(leg)[screw].0.current_per_mille())
    };
    let hold = cycle_frames(&c, &exact.screw_lengths());
    let mut noise = Vec::new();
    for k in 0..250u64 {
        for p in [&mut exact, &mut off] {
            p.cycle(&hold, 2000 + 4 * k, 1.0 / CYCLE_HZ, true);
        }
        assert!((current(&mut off, 0, 0) - current(&mut exact, 0, 0) - 100.0).abs() <= 1.0);
        // Standing still, the screw's friction reads nothing.
        assert_eq!(current(&mut off, 0, 1), current(&mut exact, 0, 1));
        noise.push(current(&mut off, 1, 0) - current(&mut exact, 1, 0));
    }
    let n = noise.len() as f64;
    let mean = noise.iter().sum::<f64>() / n;
    let sd = (noise.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
    // 250 draws of sd 10: the mean within 2 (three standard errors), the sd within 15 %.
    assert!(
        mean.abs() < 2.0 && (sd - 10.0).abs() < 1.5,
        "mean {mean} sd {sd}"
    );
    // Extending, the motor pushes against the friction too: 50 more while the screw moves.
    let targets = ramp(&exact, &c, 60);
    for (k, t) in targets.iter().enumerate() {
        let frames = cycle_frames(&c, t);
        for p in [&mut exact, &mut off] {
            p.cycle(&frames, 3000 + 4 * k as u64, 1.0 / CYCLE_HZ, true);
        }
        if k > 30 {
            let extra = current(&mut off, 0, 1) - current(&mut exact, 0, 1);
            assert!((extra - 50.0).abs() <= 1.0, "cycle {k}: {extra}");
        }
    }
}
