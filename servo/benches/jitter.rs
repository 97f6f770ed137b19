//! The control loop on absolute deadlines for a minute (`cargo bench -p hexapod-servo --bench
//! jitter [-- --seconds S]`): each 1 ms cycle runs the servo core, builds the 18 RPDOs and six
//! SYNCs, and feeds them to 18 simulated drives in process. Reports the compute time per cycle,
//! the wake-up lateness (jitter), deadline misses, and the frames per cycle per bus against the
//! bus time they need at 1 Mbit/s.

use std::time::{Duration, Instant};

use hexapod_bridge::busload::{bus_loads, DriveTraffic};
use hexapod_bridge::canopen::{sync_frame, NodeId};
use hexapod_bridge::cia402::controlword;
use hexapod_bridge::master::command_frame;
use hexapod_bridge::simdrive::{DriveSettings, SimDrive};
use hexapod_bridge::units::Scaling;
use hexapod_model::messages::StepPhase;
use hexapod_model::LegId;
use hexapod_servo::testing::FirstStep;
use hexapod_servo::ServoCore;

fn percentiles(name: &str, unit: &str, mut v: Vec<f64>) {
    v.sort_by(f64::total_cmp);
    let q = |p: f64| v[((v.len() - 1) as f64 * p) as usize];
    println!(
        "{name:<22} p50 {:8.1} {unit}  p99 {:8.1} {unit}  p99.9 {:8.1} {unit}  max {:8.1} {unit}",
        q(0.5),
        q(0.99),
        q(0.999),
        q(1.0)
    );
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let quick = !args.iter().any(|a| a == "--bench");
    let seconds: f64 = args
        .iter()
        .position(|a| a == "--seconds")
        .and_then(|k| args.get(k + 1))
        .map_or(if quick { 0.5 } else { 60.0 }, |s| {
            s.parse().expect("seconds")
        });
    // `--rt-priority N` (and `--cpu N`): the loop under SCHED_FIFO, pinned, where permitted.
    let number = |flag: &str| {
        args.iter()
            .position(|a| a == flag)
            .and_then(|k| args.get(k + 1))
            .map(|v| v.parse().expect("a number"))
    };
    let (rt_priority, cpu): (Option<i32>, Option<usize>) = (
        number("--rt-priority"),
        number("--cpu").map(|c: i32| c as usize),
    );
    if rt_priority.is_some() || cpu.is_some() {
        hexapod_node::process::init_tracing();
        hexapod_node::process::apply_realtime("bench loop", rt_priority, cpu);
    }
    let FirstStep {
        robot,
        kinematics: model,
        body,
        feet_m,
        plan,
    } = FirstStep::shipped();
    let screws: [[f64; 3]; 6] = std::array::from_fn(|i| {
        let leg = LegId::from_index(i);
        model.screws_from_ground(leg, &body, &feet_m[i]).unwrap()
    });
    let scaling = Scaling {
        metres_per_count: robot.drives.metres_per_count,
    };
    let fresh = ServoCore::new(
        model.clone(),
        robot.touchdown.clone(),
        robot.drives.cycle_hz,
        screws,
        body,
        0,
    );
    let mut drives: Vec<Vec<SimDrive>> = (0..6)
        .map(|i| {
            (0..3)
                .map(|s| {
                    let mut d = SimDrive::new(DriveSettings::of_robot(
                        &robot,
                        NodeId::new(robot.legs[i].node_ids[s]).unwrap(),
                        screws[i][s],
                    ));
                    d.boot(0);
                    d
                })
                .collect()
        })
        .collect();
    let mut servo = fresh.clone();
    servo.accept_plan(&plan).unwrap();

    let period = Duration::from_secs_f64(1.0 / robot.drives.cycle_hz);
    let cycles = (seconds * robot.drives.cycle_hz) as usize;
    let (mut compute_us, mut late_us) = (Vec::with_capacity(cycles), Vec::with_capacity(cycles));
    let mut frames_per_bus = [0usize; 6];
    let mut misses = 0u64;
    let start = Instant::now();
    let mut deadline = start + period;
    for k in 0..cycles {
        let woke = Instant::now();
        if k > 0 {
            late_us.push(
                woke.saturating_duration_since(deadline - period)
                    .as_secs_f64()
                    * 1e6,
            );
        }
        if servo.phase() != StepPhase::Moving {
            servo = fresh.clone();
            servo.accept_plan(&plan).unwrap();
        }
        // The drives as commanded (the bench times the cycle, not the tracking).
        let measured = *servo.commands_m();
        let commands = servo.cycle(&[[0.0; 3]; 6], &measured).unwrap();
        for (i, bus) in drives.iter_mut().enumerate() {
            let mut frames = Vec::with_capacity(4);
            for (s, d) in bus.iter().enumerate() {
                let target = scaling.counts(commands[i][s]).unwrap();
                frames.push(command_frame(
                    d.node(),
                    controlword::ENABLE_OPERATION,
                    target,
                ));
            }
            frames.push(sync_frame());
            let mut replies = 0;
            for d in bus.iter_mut() {
                for f in &frames {
                    replies += d.on_frame(f, k as u64).len();
                }
            }
            frames_per_bus[i] = frames.len() + replies;
        }
        compute_us.push(woke.elapsed().as_secs_f64() * 1e6);
        let now = Instant::now();
        if now > deadline {
            misses += 1;
            if now > deadline + period {
                deadline = now;
            }
        } else {
            std::thread::sleep(deadline - now);
        }
        deadline += period;
    }
    let elapsed = start.elapsed().as_secs_f64();
    println!(
        "{cycles} cycles at {} Hz in {elapsed:.2} s (drift {:+.1} ms)",
        robot.drives.cycle_hz,
        (elapsed - seconds) * 1e3
    );
    percentiles("cycle compute", "us", compute_us);
    percentiles("wake-up lateness", "us", late_us);
    println!("deadline misses        {misses} of {cycles}");
    // The drives are not in Operation enabled here, so only the commands and SYNC count on the
    // wire; the enabled drives' two TPDOs are added from the layout.
    let traffic = DriveTraffic {
        rpdo_bytes: vec![6],
        tpdo_bytes: vec![6],
    };
    let layout: Vec<(String, DriveTraffic)> = robot
        .legs
        .iter()
        .flat_map(|l| (0..3).map(|_| (l.can_interface.clone(), traffic.clone())))
        .collect();
    let loads = bus_loads(&layout, robot.drives.bitrate_bps, robot.drives.cycle_hz);
    for (bus, load) in loads.iter().enumerate() {
        println!(
            "bus {}: {} frames per cycle sent here ({} on the wire with TPDOs): {:.0} us of {:.0} us ({:.1}%)",
            load.interface,
            frames_per_bus[bus],
            load.frames_per_cycle,
            load.busy_us,
            load.cycle_us,
            load.load * 100.0
        );
    }
}
