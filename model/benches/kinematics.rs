//! Leg kinematics timings (issue targets: IK under 200 ns per leg, FK under 5 us).
//!
//! Baselines in the same run: `hip_distance` (one vector norm, the floor of any IK) for IK, and
//! `ik_with_jacobian` (one Newton iteration's evaluation) for FK.

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use hexapod_model::config::{load_file, RobotConfig};
use hexapod_model::RobotModel;
use nalgebra::Vector3;

fn feet(model: &RobotModel) -> Vec<Vector3<f64>> {
    // A spread of WS_convex positions around the RCMKM.
    let c = model.rcmkm_leg_m;
    (0..64)
        .map(|i| {
            let t = i as f64 * 0.7;
            c + Vector3::new(0.15 * t.cos(), 0.08 * t.sin(), 0.12 * (1.3 * t).sin())
        })
        .filter(|p| model.workspace.contains(p))
        .collect()
}

fn kinematics(c: &mut Criterion) {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/robot.toml");
    let config: RobotConfig = load_file(&path).expect("robot.toml");
    let model = RobotModel::from_config(&config).expect("model");
    let feet = feet(&model);
    let screws: Vec<[f64; 3]> = feet.iter().map(|p| model.leg.inverse(p).unwrap()).collect();
    let n = feet.len() as u64;

    let mut g = c.benchmark_group("leg");
    g.throughput(criterion::Throughput::Elements(n));
    g.bench_function("baseline_hip_distance", |b| {
        b.iter(|| feet.iter().map(|p| black_box(p).norm()).sum::<f64>())
    });
    g.bench_function("ik", |b| {
        b.iter(|| {
            for p in &feet {
                black_box(model.leg.inverse(black_box(p)).unwrap());
            }
        })
    });
    g.bench_function("baseline_ik_with_jacobian", |b| {
        b.iter(|| {
            for p in &feet {
                black_box(model.leg.inverse_with_jacobian(black_box(p)).unwrap());
            }
        })
    });
    g.bench_function("fk", |b| {
        b.iter(|| {
            for s in &screws {
                black_box(model.foot_leg_from_screws(black_box(s)).unwrap());
            }
        })
    });
    g.finish();
}

criterion_group!(benches, kinematics);
criterion_main!(benches);
