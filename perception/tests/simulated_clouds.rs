//! Maps built from simulated depth clouds against the true terrain (paper: 2 cm accuracy).

use hexapod_model::config::{load_file, SimConfig};
use hexapod_model::messages::{PointCloud, Time};
use hexapod_model::{BodyPose, YawPitchRoll};
use hexapod_perception::evaluate::map_errors;
use hexapod_perception::{
    CloudRejection, ElevationMap, InstructionSet, MapSettings, Mapper, NoiseModel, PoseHistory,
};
use hexapod_sim::DepthCamera;
use hexapod_terrain::{Generator, GeneratorParams, HeightField};
use nalgebra::Vector3;

const BODY_HEIGHT_M: f64 = 0.69;

fn camera(noise_m: f64) -> DepthCamera {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/sim.toml");
    let sim: SimConfig = load_file(&path).unwrap();
    let mut camera = DepthCamera::from_config(&sim.camera, 11);
    camera.depth_noise_m = noise_m;
    camera
}

fn mapper(x: f64) -> Mapper {
    let settings = MapSettings {
        cell_m: 0.025,
        cells_per_side: 120,
        mahalanobis_gate: 3.0,
        min_variance_m2: 1e-6,
    };
    Mapper::new(
        ElevationMap::new(settings, x, 0.0).unwrap(),
        PoseHistory::new(2_000_000_000),
        NoiseModel {
            sigma_at_1m_m: 0.01,
        },
    )
}

/// Walk the body from x0 to x1 (at standstill height over the local terrain), fusing `frames`
/// clouds.
fn walk(terrain: &HeightField, x0: f64, x1: f64, frames: usize, noise_m: f64) -> Mapper {
    walk_with(InstructionSet::best(), terrain, x0, x1, frames, noise_m)
}

/// [`walk`] with the per-point loop compiled for `isa`.
fn walk_with(
    isa: InstructionSet,
    terrain: &HeightField,
    x0: f64,
    x1: f64,
    frames: usize,
    noise_m: f64,
) -> Mapper {
    let camera = camera(noise_m);
    let mut mapper = mapper(x0);
    mapper.isa = isa;
    for k in 0..frames {
        let x = x0 + (x1 - x0) * k as f64 / (frames - 1).max(1) as f64;
        let ground = terrain.height_at(x, 0.0).unwrap_or(0.0);
        let body = BodyPose::new(
            Vector3::new(x, 0.0, ground + BODY_HEIGHT_M),
            YawPitchRoll::default(),
        );
        let stamp = 1_000_000_000 + k as u64 * 100_000_000;
        assert!(mapper.poses.push(stamp, body));
        let cloud = camera.render(terrain, &body, stamp, k as u64);
        mapper.fuse_cloud(&cloud).unwrap();
    }
    mapper
}

fn terrain(kind: Generator) -> HeightField {
    GeneratorParams {
        length_m: 6.0,
        width_m: 3.0,
        cell_m: 0.01,
        start_m: 1.5,
        ..GeneratorParams::default()
    }
    .generate(kind)
    .unwrap()
}

/// The vectorized versions of the per-point loop reorder no sum and fuse no multiply-add: each
/// builds the baseline's map bit for bit, with the same counts.
#[test]
fn every_instruction_set_builds_the_same_map_bit_for_bit() {
    let stairs = terrain(Generator::Stairs);
    let baseline = walk_with(InstructionSet::Baseline, &stairs, 1.0, 1.6, 4, 0.01);
    let bits = |m: &Mapper| -> Vec<(u32, u32)> {
        m.map
            .window_layers()
            .map(|(h, v)| (h.to_bits(), v.to_bits()))
            .collect()
    };
    assert!(baseline.counters.points_fused > 100_000);
    let available = InstructionSet::available();
    println!("instruction sets compared: {available:?}");
    for isa in available {
        let other = walk_with(isa, &stairs, 1.0, 1.6, 4, 0.01);
        assert_eq!(other.counters, baseline.counters, "{isa:?}: counters");
        assert!(bits(&other) == bits(&baseline), "{isa:?}: cells differ");
    }
}

#[test]
fn stairs_map_within_2_cm_rms_with_1_cm_noise() {
    let t = terrain(Generator::Stairs);
    let m = walk(&t, 0.5, 2.5, 21, 0.01);
    let e = map_errors(&m.map, |x, y| t.height_at(x, y));
    println!("stairs: {e:?} {:?}", m.counters);
    assert!(e.rms_error_m <= 0.02, "{e:?}");
    assert!(e.observed_cells > 2000, "{e:?}");
}

#[test]
fn obstacles_map_within_2_cm_rms_with_1_cm_noise() {
    let t = terrain(Generator::Obstacles);
    let m = walk(&t, 0.5, 2.5, 21, 0.01);
    let e = map_errors(&m.map, |x, y| t.height_at(x, y));
    println!("obstacles: {e:?} {:?}", m.counters);
    assert!(e.rms_error_m <= 0.02, "{e:?}");
    assert!(e.observed_cells > 2000, "{e:?}");
}

#[test]
fn a_moving_robot_keeps_what_it_saw_and_never_invents_cells() {
    let t = terrain(Generator::Stairs);
    let m = walk(&t, 0.5, 2.0, 16, 0.0);
    // The ground seen ahead at the start (x ~ 1.3 .. 1.6) is now under the body: still mapped.
    for x in [1.4, 1.5, 1.6] {
        assert!(m.map.cell_at(x, 0.0).is_some(), "cell at x = {x} forgotten");
    }
    // Beside the body, outside every frame's view, nothing was seen: unknown.
    for x in [1.0, 1.5, 2.0] {
        assert!(
            m.map.cell_at(x, 1.45).is_none(),
            "cell at ({x}, 1.45) invented"
        );
    }
    // Behind the start position the camera never looked.
    assert!(m.map.cell_at(0.0, 0.0).is_none());
}

#[test]
fn bad_clouds_are_rejected_and_counted() {
    let t = terrain(Generator::Flat);
    let camera = camera(0.01);
    let mut m = mapper(1.0);
    let body = BodyPose::new(
        Vector3::new(1.0, 0.0, BODY_HEIGHT_M),
        YawPitchRoll::default(),
    );
    m.poses.push(1_000, body);
    m.poses.push(2_000, body);
    let good = camera.render(&t, &body, 1_500, 1);

    let mut late = good.clone();
    late.header.timestamp = Time::from_nanos(9_000);
    assert!(matches!(
        m.fuse_cloud(&late),
        Err(CloudRejection::NoPose { .. })
    ));
    let mut framed = good.clone();
    framed.header.frame_id = "map".into();
    assert!(matches!(
        m.fuse_cloud(&framed),
        Err(CloudRejection::UnknownFrame { .. })
    ));
    let mut short = good.clone();
    short.data.0.truncate(12 * 10);
    assert!(matches!(
        m.fuse_cloud(&short),
        Err(CloudRejection::Invalid { .. })
    ));
    let mut empty: PointCloud = good.clone();
    empty.width = 0;
    empty.data.0.clear();
    assert!(matches!(
        m.fuse_cloud(&empty),
        Err(CloudRejection::Empty { .. })
    ));
    let mut nan = good.clone();
    for (k, chunk) in nan.data.0.chunks_exact_mut(4).enumerate() {
        let v = if k % 2 == 0 { f32::NAN } else { f32::INFINITY };
        chunk.copy_from_slice(&v.to_le_bytes());
    }
    assert!(matches!(
        m.fuse_cloud(&nan),
        Err(CloudRejection::Empty { .. })
    ));
    assert_eq!(m.map.observed_cells(), 0, "a refused cloud changed the map");
    let c = m.counters;
    assert_eq!(
        (
            c.clouds_without_pose,
            c.clouds_unknown_frame,
            c.clouds_invalid,
            c.clouds_empty
        ),
        (1, 1, 1, 2)
    );
    assert_eq!(c.points_invalid, u64::from(good.width * good.height));
    assert!(m.fuse_cloud(&good).unwrap() > 1000);
    assert_eq!(m.counters.clouds_fused, 1);
}
