//! One depth frame of the configured camera (config/sim.toml) over the paper's stairs, from a
//! level body before the first riser and from a body pitched 22 degrees nose-up on the treads
//! (its rays then run far before they meet a tread).
//!
//! Baseline in the same run: the same ray fan cast patch by patch
//! (`HeightField::raycast_every_patch`), the walk without crossing high-clear blocks at once.

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use hexapod_model::config::ConfigSet;
use hexapod_model::{BodyPose, YawPitchRoll};
use hexapod_sim::camera::DepthCamera;
use hexapod_terrain::{Generator, GeneratorParams, HeightField};
use nalgebra::Vector3;

/// The rays of every pixel cast patch by patch; the number of hits.
fn fan_every_patch(camera: &DepthCamera, terrain: &HeightField, body: &BodyPose) -> usize {
    let rotation = body.orientation.rotation() * camera.mount.optical_to_body();
    let origin = body.body_to_ground(&camera.mount.position_m);
    let mut hits = 0;
    for v in 0..camera.pinhole.height_px {
        for u in 0..camera.pinhole.width_px {
            let ray = camera.pinhole.ray(u, v);
            let max_depth = camera.max_range_m / ray.norm();
            hits += usize::from(
                terrain
                    .raycast_every_patch(&origin, &(rotation * ray), max_depth)
                    .is_some(),
            );
        }
    }
    hits
}

fn camera(c: &mut Criterion) {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
    let set = ConfigSet::load(&dir).expect("config");
    let camera = DepthCamera::from_config(&set.sim.camera, &set.robot.camera, 7);
    let terrain = GeneratorParams::default()
        .generate(Generator::Stairs)
        .expect("stairs");
    let poses = [
        (
            "level_before_the_stairs",
            BodyPose::new(
                Vector3::new(1.6, 0.0, 0.69),
                YawPitchRoll::new(0.0, 0.0, 0.0),
            ),
        ),
        (
            "pitched_up_on_the_treads",
            BodyPose::new(
                Vector3::new(2.3, 0.0, 0.84),
                YawPitchRoll::new(0.0, (-22.0f64).to_radians(), 0.0),
            ),
        ),
    ];
    let mut g = c.benchmark_group("depth_frame");
    g.sample_size(20);
    for (name, body) in &poses {
        g.bench_function(format!("{name}/render"), |b| {
            b.iter(|| black_box(camera.render(&terrain, black_box(body), 0, 1)))
        });
        g.bench_function(format!("{name}/baseline_every_patch"), |b| {
            b.iter(|| black_box(fan_every_patch(&camera, &terrain, black_box(body))))
        });
    }
    g.finish();
}

criterion_group!(benches, camera);
criterion_main!(benches);
