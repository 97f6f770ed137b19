//! Maps built from the simulated depth camera's images (and, where said, its clouds) against
//! the true terrain (paper: 2 cm accuracy).

use hexapod_model::config::ConfigSet;
use hexapod_model::messages::{DepthImage, PointCloud, Time};
use hexapod_model::{BodyPose, YawPitchRoll};
use hexapod_perception::evaluate::map_errors;
use hexapod_perception::{
    DepthRejection, ElevationMap, InstructionSet, MapSettings, Mapper, NoiseModel, PoseHistory,
};
use hexapod_sim::camera::DepthFrame;
use hexapod_sim::DepthCamera;
use hexapod_terrain::{Generator, GeneratorParams, HeightField};
use nalgebra::Vector3;

const BODY_HEIGHT_M: f64 = 0.69;

fn camera(noise_m: f64) -> DepthCamera {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
    let set = ConfigSet::load(&path).unwrap();
    let mut camera = DepthCamera::from_config(&set.sim.camera, &set.robot.camera, 11);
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
/// depth images.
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
        let frame = camera.render(terrain, &body, stamp, k as u64);
        let calibration = camera.calibration(&frame);
        mapper
            .fuse_depth_image(&camera.image(&frame), Some(&calibration), &camera.mount)
            .unwrap();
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

/// A mapper with the body standing on flat ground from 1 us to 2 us, the camera, and a frame
/// of it at 1.5 us.
fn one_frame_on_flat_ground() -> (Mapper, DepthCamera, DepthFrame) {
    let camera = camera(0.01);
    let mut m = mapper(1.0);
    let body = BodyPose::new(
        Vector3::new(1.0, 0.0, BODY_HEIGHT_M),
        YawPitchRoll::default(),
    );
    m.poses.push(1_000, body);
    m.poses.push(2_000, body);
    let frame = camera.render(&terrain(Generator::Flat), &body, 1_500, 1);
    (m, camera, frame)
}

#[test]
fn bad_clouds_are_rejected_and_counted() {
    let (mut m, camera, frame) = one_frame_on_flat_ground();
    let good = camera.cloud(&frame);

    let mut late = good.clone();
    late.header.timestamp = Time::from_nanos(9_000);
    assert!(matches!(
        m.fuse_cloud(&late),
        Err(DepthRejection::NoPose { .. })
    ));
    let mut framed = good.clone();
    framed.header.frame_id = "map".into();
    assert!(matches!(
        m.fuse_cloud(&framed),
        Err(DepthRejection::UnknownFrame { .. })
    ));
    let mut short = good.clone();
    short.data.0.truncate(12 * 10);
    assert!(matches!(
        m.fuse_cloud(&short),
        Err(DepthRejection::Invalid { .. })
    ));
    let mut empty: PointCloud = good.clone();
    empty.width = 0;
    empty.data.0.clear();
    assert!(matches!(
        m.fuse_cloud(&empty),
        Err(DepthRejection::Empty { .. })
    ));
    let mut nan = good.clone();
    for (k, chunk) in nan.data.0.chunks_exact_mut(4).enumerate() {
        let v = if k % 2 == 0 { f32::NAN } else { f32::INFINITY };
        chunk.copy_from_slice(&v.to_le_bytes());
    }
    assert!(matches!(
        m.fuse_cloud(&nan),
        Err(DepthRejection::Empty { .. })
    ));
    assert_eq!(m.map.observed_cells(), 0, "a refused cloud changed the map");
    let c = m.counters;
    assert_eq!(
        (
            c.depth_without_pose,
            c.depth_unknown_frame,
            c.depth_invalid,
            c.depth_empty
        ),
        (1, 1, 1, 2)
    );
    assert_eq!(c.points_invalid, u64::from(good.width * good.height));
    assert!(m.fuse_cloud(&good).unwrap() > 1000);
    assert_eq!(m.counters.depth_fused, 1);
}

#[test]
fn bad_depth_images_are_rejected_and_counted() {
    let (mut m, camera, frame) = one_frame_on_flat_ground();
    let (good, calibration) = (camera.image(&frame), camera.calibration(&frame));
    let fuse = |m: &mut Mapper, image: &DepthImage| {
        m.fuse_depth_image(image, Some(&calibration), &camera.mount)
    };

    let mut late = good.clone();
    late.header.timestamp = Time::from_nanos(9_000);
    assert!(matches!(
        fuse(&mut m, &late),
        Err(DepthRejection::NoPose { .. })
    ));
    let mut framed = good.clone();
    framed.header.frame_id = "body".into();
    let e = fuse(&mut m, &framed).unwrap_err().to_string();
    assert!(
        e.contains("depth image 1: unknown frame `body` (expected `depth_camera`)"),
        "{e}"
    );
    let mut rgb = good.clone();
    rgb.encoding = "rgb8".into();
    assert!(matches!(
        fuse(&mut m, &rgb),
        Err(DepthRejection::Invalid { .. })
    ));
    let mut short = good.clone();
    short.data.0.truncate(100);
    assert!(matches!(
        fuse(&mut m, &short),
        Err(DepthRejection::Invalid { .. })
    ));
    let nothing = DepthImage::from_depths_mm(good.header.clone(), 320, 240, [0; 320 * 240]);
    assert!(matches!(
        fuse(&mut m, &nothing),
        Err(DepthRejection::Empty { .. })
    ));
    assert!(matches!(
        m.fuse_depth_image(&good, None, &camera.mount),
        Err(DepthRejection::NoCalibration { .. })
    ));
    assert_eq!(m.map.observed_cells(), 0, "a refused image changed the map");
    let c = m.counters;
    assert_eq!(
        (
            c.depth_without_pose,
            c.depth_unknown_frame,
            c.depth_invalid,
            c.depth_empty,
            c.depth_uncalibrated
        ),
        (1, 1, 2, 1, 1)
    );
    // Every pixel of the empty image counted invalid, none fused.
    assert_eq!(c.points_invalid, 320 * 240);
    assert!(fuse(&mut m, &good).unwrap() > 1000);
    assert_eq!(m.counters.depth_fused, 1);
}
