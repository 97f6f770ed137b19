//! Map update from one 640 x 480 cloud (target: at most 2 ms median on one core), beside a plain
//! pass over the same cloud's memory in the same run (the physical floor). `fuse_cloud` is the
//! version the mapper picks on this CPU; `fuse_cloud_<isa>` each version there is;
//! `fuse_depth_image` the same frame as the camera's depth image, unprojected first.

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use hexapod_model::camera::Pinhole;
use hexapod_model::config::ConfigSet;
use hexapod_model::{BodyPose, YawPitchRoll};
use hexapod_perception::{
    ElevationMap, InstructionSet, MapSettings, Mapper, NoiseModel, PoseHistory,
};
use hexapod_sim::DepthCamera;
use hexapod_terrain::{Generator, GeneratorParams};
use nalgebra::Vector3;

fn map_update(c: &mut Criterion) {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
    let set = ConfigSet::load(&path).unwrap();
    let mut camera = DepthCamera::from_config(&set.sim.camera, &set.robot.camera, 1);
    let fov = &set.sim.camera;
    camera.pinhole = Pinhole::from_fov(
        640,
        480,
        fov.horizontal_fov_deg.to_radians(),
        fov.vertical_fov_deg.to_radians(),
    );
    let terrain = GeneratorParams {
        start_m: 1.0,
        ..GeneratorParams::default()
    }
    .generate(Generator::Stairs)
    .unwrap();
    let body = BodyPose::new(Vector3::new(1.0, 0.0, 0.69), YawPitchRoll::default());
    let frame = camera.render(&terrain, &body, 1_000, 1);
    let cloud = camera.cloud(&frame);
    let (image, calibration) = (camera.image(&frame), camera.calibration(&frame));
    let settings = MapSettings {
        cell_m: 0.025,
        cells_per_side: 120,
        mahalanobis_gate: 3.0,
        min_variance_m2: 1e-6,
    };
    let mut mapper = Mapper::new(
        ElevationMap::new(settings, 1.0, 0.0).unwrap(),
        PoseHistory::new(1_000_000_000),
        NoiseModel {
            sigma_at_1m_m: 0.01,
        },
    );
    mapper.poses.push(0, body);
    mapper.poses.push(2_000, body);

    let mut g = c.benchmark_group("map_update_640x480");
    g.throughput(Throughput::Elements(u64::from(cloud.width * cloud.height)));
    g.bench_function("baseline_memory_pass", |b| {
        b.iter(|| {
            let data = black_box(&cloud.data.0);
            data.chunks_exact(4)
                .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .fold(0u32, u32::wrapping_add)
        })
    });
    g.bench_function("fuse_cloud", |b| {
        b.iter(|| mapper.fuse_cloud(black_box(&cloud)).unwrap())
    });
    g.bench_function("fuse_depth_image", |b| {
        b.iter(|| {
            mapper
                .fuse_depth_image(black_box(&image), Some(&calibration), &camera.mount)
                .unwrap()
        })
    });
    for isa in InstructionSet::available() {
        mapper.isa = isa;
        g.bench_function(format!("fuse_cloud_{isa:?}").to_lowercase(), |b| {
            b.iter(|| mapper.fuse_cloud(black_box(&cloud)).unwrap())
        });
    }
    g.finish();
}

criterion_group!(benches, map_update);
criterion_main!(benches);
