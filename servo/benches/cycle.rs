//! Compute time of one control cycle for 18 drives (target: under 50 us): interpolation,
//! inverse kinematics of six legs, bounds, touchdown detection, and the 18 RPDO frames plus six
//! SYNCs, beside a baseline in the same run (the inverse kinematics of six legs alone).

use std::hint::black_box;
use std::path::Path;

use criterion::{criterion_group, criterion_main, Criterion};
use hexapod_bridge::canopen::{sync_frame, NodeId};
use hexapod_bridge::cia402::controlword;
use hexapod_bridge::master::command_frame;
use hexapod_bridge::units::Scaling;
use hexapod_model::config::{load_file, PlannerConfig, RobotConfig};
use hexapod_model::{LegId, RobotModel};
use hexapod_planner::{Planner, ReferencePath, RobotSnapshot, TerrainMap};
use hexapod_servo::ServoCore;
use hexapod_terrain::{Generator, GeneratorParams};

fn cycle(c: &mut Criterion) {
    let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../config"));
    let robot: RobotConfig = load_file(&dir.join("robot.toml")).unwrap();
    let planner_config: PlannerConfig = load_file(&dir.join("planner.toml")).unwrap();
    let model = RobotModel::from_config(&robot).unwrap();
    let terrain = GeneratorParams::default()
        .generate(Generator::Flat)
        .unwrap();
    let map = TerrainMap::from_height_field(&terrain, (1.0, 0.0), 4.0, 0.025).unwrap();
    let state = RobotSnapshot::standstill(&model, &map, 1.0, 0.0, 0.0, 0).unwrap();
    let mut planner = Planner::new(model.clone(), planner_config);
    let plan = planner
        .plan_step(&state, &map, &ReferencePath::Heading { yaw_rad: 0.0 })
        .unwrap()
        .step_plan(0, 0, 0);
    let screws = LegId::all()
        .map(|l| {
            model
                .screws_from_ground(l, &state.body, &state.feet_m[l.index()])
                .unwrap()
        })
        .collect::<Vec<_>>();
    let screws: [[f64; 3]; 6] = std::array::from_fn(|i| screws[i]);
    let fresh = ServoCore::new(
        model.clone(),
        robot.touchdown.clone(),
        robot.drives.cycle_hz,
        screws,
        state.body,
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
                        .screws_from_ground(l, black_box(&state.body), &state.feet_m[l.index()])
                        .unwrap()
                })
                .fold(0.0, |a, s| a + s[0])
        })
    });
    g.finish();
}

criterion_group!(benches, cycle);
criterion_main!(benches);
