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
    let world = World::standing(model, ground, 0.0, 0.0, 0.0, &[standstill; 6]).unwrap();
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
