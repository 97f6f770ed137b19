//! Fusing depth into the map, from point clouds or from depth images unprojected through their
//! camera's calibration: validation, the pose at the data's timestamp, the noise model, and
//! counters of everything refused.

use std::fmt;

use hexapod_model::camera::{CameraMount, Pinhole, Uncalibrated};
use hexapod_model::messages::{
    CameraCalibration, DepthImage, Invalid, Message, PointCloud, FLOAT32,
};
use hexapod_model::BodyPose;
use nalgebra::{Matrix3, Vector3};
use thiserror::Error;

use crate::map::{BlockOutcome, ElevationMap, GridTransform, BLOCK_POINTS};
use crate::pose_history::PoseHistory;

/// The frame clouds must be expressed in (with `pose` the sensor's pose in it).
pub use hexapod_model::messages::BODY_FRAME as CLOUD_FRAME;

/// Depth noise model of a structured-light sensor: sigma grows with the square of the range.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoiseModel {
    pub sigma_at_1m_m: f64,
}

impl NoiseModel {
    /// Variance of a point at squared range `range2_m2` from the sensor (sigma never below its
    /// 1 m value).
    #[inline(always)]
    pub fn variance_m2(&self, range2_m2: f32) -> f32 {
        let sigma = self.sigma_at_1m_m as f32 * range2_m2.max(1.0);
        sigma * sigma
    }
}

/// What a depth input is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DepthSource {
    Cloud,
    Image,
}

impl fmt::Display for DepthSource {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            DepthSource::Cloud => "cloud",
            DepthSource::Image => "depth image",
        })
    }
}

/// Why a whole depth input (a cloud, a depth image) was refused.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum DepthRejection {
    #[error("{input} {seq}: invalid message: {reason}")]
    Invalid {
        input: DepthSource,
        seq: u64,
        #[source]
        reason: Invalid,
    },
    #[error("{input} {seq}: unknown frame `{frame}` (expected `{expected}`)")]
    UnknownFrame {
        input: DepthSource,
        seq: u64,
        frame: String,
        expected: String,
    },
    #[error("depth image {seq}: no calibration of camera `{frame}` yet")]
    NoCalibration { seq: u64, frame: String },
    #[error("depth image {seq}: {width} x {height} pixels, its calibration is for {calibrated_width} x {calibrated_height}")]
    CalibrationSize {
        seq: u64,
        width: u32,
        height: u32,
        calibrated_width: u32,
        calibrated_height: u32,
    },
    #[error("depth image {seq}: {reason}")]
    Uncalibrated {
        seq: u64,
        #[source]
        reason: Uncalibrated,
    },
    #[error("{input} {seq}: no valid point")]
    Empty { input: DepthSource, seq: u64 },
    #[error("{input} {seq}: no body pose at its timestamp {stamp_ns} ns")]
    NoPose {
        input: DepthSource,
        seq: u64,
        stamp_ns: u64,
    },
}

/// Counters of the mapper's work, for logs and status. A depth input is one cloud or one depth
/// image.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
    pub depth_fused: u64,
    pub depth_invalid: u64,
    pub depth_unknown_frame: u64,
    /// Depth images without a usable calibration (none yet, another size, distorted).
    pub depth_uncalibrated: u64,
    pub depth_empty: u64,
    pub depth_without_pose: u64,
    pub points_fused: u64,
    /// NaN or infinite points (invalid pixels).
    pub points_invalid: u64,
    /// Outside the gate: evidence for another surface (occluded, riser faces, outliers).
    pub points_deferred: u64,
    pub points_outside_map: u64,
}

/// The elevation mapper: map, pose history, noise model and counters.
#[derive(Debug, Clone)]
pub struct Mapper {
    pub map: ElevationMap,
    pub poses: PoseHistory,
    pub noise: NoiseModel,
    pub counters: Counters,
    /// The version of the per-point loop used ([`InstructionSet::best`] unless set).
    pub isa: InstructionSet,
    /// A depth image's points, unprojected (kept between images: no allocation per image).
    unprojected: Vec<u8>,
}

/// Where the x, y, z float32 fields sit in each point.
fn xyz_offsets(cloud: &PointCloud) -> Option<[usize; 3]> {
    let find = |name: &str| {
        cloud
            .fields
            .iter()
            .find(|f| f.name == name && f.numeric_type == FLOAT32)
            .map(|f| f.offset as usize)
    };
    Some([find("x")?, find("y")?, find("z")?])
}

#[inline]
fn read_f32(data: &[u8], offset: usize) -> f32 {
    f32::from_le_bytes(data[offset..offset + 4].try_into().expect("four bytes"))
}

/// One block of a cloud's points, as columns (so the per-point arithmetic vectorizes).
struct PointBlock {
    x: [f32; BLOCK_POINTS],
    y: [f32; BLOCK_POINTS],
    z: [f32; BLOCK_POINTS],
    variance: [f32; BLOCK_POINTS],
}

impl Default for PointBlock {
    fn default() -> Self {
        Self {
            x: [0.0; BLOCK_POINTS],
            y: [0.0; BLOCK_POINTS],
            z: [0.0; BLOCK_POINTS],
            variance: [0.0; BLOCK_POINTS],
        }
    }
}

impl PointBlock {
    /// Points with x, y, z at offsets 0, 4, 8 and a constant stride; returns how many.
    #[inline(always)]
    fn read_xyz<const STRIDE: usize>(&mut self, chunk: &[u8]) -> usize {
        let mut len = 0;
        for (k, point) in chunk.chunks_exact(STRIDE).take(BLOCK_POINTS).enumerate() {
            let point: &[u8; STRIDE] = point.try_into().expect("exact chunk");
            self.x[k] = f32::from_le_bytes([point[0], point[1], point[2], point[3]]);
            self.y[k] = f32::from_le_bytes([point[4], point[5], point[6], point[7]]);
            self.z[k] = f32::from_le_bytes([point[8], point[9], point[10], point[11]]);
            len = k + 1;
        }
        len
    }

    #[inline(always)]
    fn read_with_offsets(&mut self, chunk: &[u8], stride: usize, offsets: [usize; 3]) -> usize {
        let mut len = 0;
        for (k, point) in chunk.chunks_exact(stride).take(BLOCK_POINTS).enumerate() {
            self.x[k] = read_f32(point, offsets[0]);
            self.y[k] = read_f32(point, offsets[1]);
            self.z[k] = read_f32(point, offsets[2]);
            len = k + 1;
        }
        len
    }
}

/// The instruction sets [`fuse_points`] is compiled for, chosen at run time: on x86-64 the
/// per-point arithmetic vectorizes 16 wide with AVX-512 and 8 wide with AVX2 (the baseline,
/// SSE2, is 4 wide). No version introduces a fused multiply-add or reorders a sum, so every
/// version computes the same map, bit for bit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InstructionSet {
    Baseline,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

impl InstructionSet {
    /// Every version this CPU can run, the best last.
    pub fn available() -> Vec<Self> {
        let all = [
            Self::Baseline,
            #[cfg(target_arch = "x86_64")]
            Self::Avx2,
            #[cfg(target_arch = "x86_64")]
            Self::Avx512,
        ];
        all.into_iter().filter(|s| s.is_available()).collect()
    }

    /// Whether this CPU can run the version.
    pub fn is_available(self) -> bool {
        match self {
            Self::Baseline => true,
            #[cfg(target_arch = "x86_64")]
            Self::Avx2 => std::arch::is_x86_feature_detected!("avx2"),
            #[cfg(target_arch = "x86_64")]
            Self::Avx512 => {
                std::arch::is_x86_feature_detected!("avx512f")
                    && std::arch::is_x86_feature_detected!("avx512bw")
                    && std::arch::is_x86_feature_detected!("avx512dq")
                    && std::arch::is_x86_feature_detected!("avx512vl")
            }
        }
    }

    /// The best version this CPU can run (detected once).
    pub fn best() -> Self {
        static BEST: std::sync::OnceLock<InstructionSet> = std::sync::OnceLock::new();
        *BEST.get_or_init(|| *Self::available().last().expect("the baseline"))
    }
}

/// A cloud's points as the per-point loop reads them: `data` of points of `stride` bytes with
/// x, y, z at `offsets`, placed by `transform`, with the noise model and the cloud's stamp.
#[derive(Debug, Clone, Copy)]
pub struct CloudPoints<'a> {
    pub transform: &'a GridTransform,
    pub data: &'a [u8],
    pub stride: usize,
    pub offsets: [usize; 3],
    pub noise: NoiseModel,
    pub stamp_ns: u64,
}

/// Fuse every point into the map's batch with the version `isa` of the loop (which must be one
/// of [`InstructionSet::available`]).
pub fn fuse_points_with(
    isa: InstructionSet,
    map: &mut ElevationMap,
    points: &CloudPoints,
) -> BlockOutcome {
    assert!(isa.is_available(), "{isa:?} is not available on this CPU");
    match isa {
        InstructionSet::Baseline => fuse_points(map, points),
        // SAFETY: AVX2 was detected (asserted above).
        #[cfg(target_arch = "x86_64")]
        InstructionSet::Avx2 => unsafe { fuse_points_avx2(map, points) },
        // SAFETY: AVX-512 F, BW, DQ and VL were detected (asserted above).
        #[cfg(target_arch = "x86_64")]
        InstructionSet::Avx512 => unsafe { fuse_points_avx512(map, points) },
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,bmi1,bmi2,lzcnt,popcnt")]
unsafe fn fuse_points_avx2(map: &mut ElevationMap, points: &CloudPoints) -> BlockOutcome {
    fuse_points(map, points)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512dq,avx512vl,avx2,bmi1,bmi2,lzcnt,popcnt")]
unsafe fn fuse_points_avx512(map: &mut ElevationMap, points: &CloudPoints) -> BlockOutcome {
    fuse_points(map, points)
}

/// The loop over a cloud's blocks; always inlined, so that each version above compiles it (and
/// everything it inlines) for its own instruction set.
#[inline(always)]
fn fuse_points(map: &mut ElevationMap, points: &CloudPoints) -> BlockOutcome {
    let CloudPoints {
        transform,
        data,
        stride,
        offsets,
        noise,
        stamp_ns,
    } = *points;
    let mut total = BlockOutcome::default();
    let mut block = PointBlock::default();
    // The usual layout (x, y, z first) is read with constant offsets, so without bounds
    // checks; any other layout through its field offsets.
    let packed_xyz = offsets == [0, 4, 8];
    for chunk in data.chunks(stride * BLOCK_POINTS) {
        let len = match (packed_xyz, stride) {
            (true, 12) => block.read_xyz::<12>(chunk),
            (true, 16) => block.read_xyz::<16>(chunk),
            _ => block.read_with_offsets(chunk, stride, offsets),
        };
        for k in 0..len {
            let (x, y, z) = (block.x[k], block.y[k], block.z[k]);
            block.variance[k] = noise.variance_m2(x * x + y * y + z * z);
        }
        let outcome = map.fuse_block(
            transform,
            &block.x[..len],
            &block.y[..len],
            &block.z[..len],
            &block.variance[..len],
            stamp_ns,
        );
        total.fused += outcome.fused;
        total.deferred += outcome.deferred;
        total.outside_map += outcome.outside_map;
        total.invalid += outcome.invalid;
    }
    total
}

impl Mapper {
    pub fn new(map: ElevationMap, poses: PoseHistory, noise: NoiseModel) -> Self {
        Self {
            map,
            poses,
            noise,
            counters: Counters::default(),
            isa: InstructionSet::best(),
            unprojected: Vec::new(),
        }
    }

    /// Fuse one cloud: validated, placed by the body pose at its timestamp, then every valid
    /// point fused. The map is first recentred on the body.
    pub fn fuse_cloud(&mut self, cloud: &PointCloud) -> Result<u64, DepthRejection> {
        let input = DepthSource::Cloud;
        let seq = cloud.header.seq;
        if let Err(reason) = cloud.validate() {
            self.counters.depth_invalid += 1;
            return Err(DepthRejection::Invalid { input, seq, reason });
        }
        if cloud.header.frame_id != CLOUD_FRAME {
            self.counters.depth_unknown_frame += 1;
            return Err(DepthRejection::UnknownFrame {
                input,
                seq,
                frame: cloud.header.frame_id.clone(),
                expected: CLOUD_FRAME.to_owned(),
            });
        }
        let stamp_ns = cloud.header.timestamp.as_nanos();
        let body = self.body_at(input, seq, stamp_ns)?;
        let offsets = xyz_offsets(cloud).expect("validated clouds have x, y, z");
        let q = &cloud.pose.orientation;
        let sensor_rotation = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            q.w, q.x, q.y, q.z,
        ))
        .to_rotation_matrix()
        .into_inner();
        let p = &cloud.pose.position;
        let sensor = Placement {
            input,
            seq,
            stamp_ns,
            body,
            sensor_rotation,
            sensor_origin: Vector3::new(p.x, p.y, p.z),
        };
        self.fuse_placed(&sensor, &cloud.data.0, cloud.point_stride as usize, offsets)
    }

    /// Fuse one depth image: validated, unprojected through `calibration` (the camera's, of
    /// the image's size, undistorted), placed by the camera's `mount` on the body at the body
    /// pose of its timestamp, then every valid pixel fused as a point. The map is first
    /// recentred on the body.
    pub fn fuse_depth_image(
        &mut self,
        image: &DepthImage,
        calibration: Option<&CameraCalibration>,
        mount: &CameraMount,
    ) -> Result<u64, DepthRejection> {
        let input = DepthSource::Image;
        let seq = image.header.seq;
        if let Err(reason) = image.validate() {
            self.counters.depth_invalid += 1;
            return Err(DepthRejection::Invalid { input, seq, reason });
        }
        if image.header.frame_id != mount.frame_id {
            self.counters.depth_unknown_frame += 1;
            return Err(DepthRejection::UnknownFrame {
                input,
                seq,
                frame: image.header.frame_id.clone(),
                expected: mount.frame_id.clone(),
            });
        }
        let pinhole = match Self::pinhole_of(image, calibration) {
            Ok(pinhole) => pinhole,
            Err(e) => {
                self.counters.depth_uncalibrated += 1;
                return Err(e);
            }
        };
        let stamp_ns = image.header.timestamp.as_nanos();
        let body = self.body_at(input, seq, stamp_ns)?;
        let mut points = std::mem::take(&mut self.unprojected);
        unproject(image, &pinhole, &mut points);
        let sensor = Placement {
            input,
            seq,
            stamp_ns,
            body,
            sensor_rotation: mount.optical_to_body(),
            sensor_origin: mount.position_m,
        };
        let result = self.fuse_placed(&sensor, &points, 12, [0, 4, 8]);
        self.unprojected = points;
        result
    }

    /// The intrinsics to unproject `image` with: its camera's calibration, of its size.
    fn pinhole_of(
        image: &DepthImage,
        calibration: Option<&CameraCalibration>,
    ) -> Result<Pinhole, DepthRejection> {
        let seq = image.header.seq;
        let calibration = calibration
            .filter(|c| c.header.frame_id == image.header.frame_id)
            .ok_or_else(|| DepthRejection::NoCalibration {
                seq,
                frame: image.header.frame_id.clone(),
            })?;
        if (calibration.width, calibration.height) != (image.width, image.height) {
            return Err(DepthRejection::CalibrationSize {
                seq,
                width: image.width,
                height: image.height,
                calibrated_width: calibration.width,
                calibrated_height: calibration.height,
            });
        }
        Pinhole::from_calibration(calibration)
            .map_err(|reason| DepthRejection::Uncalibrated { seq, reason })
    }

    /// The body pose at a depth input's timestamp, counted when there is none.
    fn body_at(
        &mut self,
        input: DepthSource,
        seq: u64,
        stamp_ns: u64,
    ) -> Result<BodyPose, DepthRejection> {
        self.poses.at(stamp_ns).ok_or_else(|| {
            self.counters.depth_without_pose += 1;
            DepthRejection::NoPose {
                input,
                seq,
                stamp_ns,
            }
        })
    }

    /// Fuse points of `stride` bytes with x, y, z at `offsets`, in the sensor's frame.
    fn fuse_placed(
        &mut self,
        sensor: &Placement,
        data: &[u8],
        stride: usize,
        offsets: [usize; 3],
    ) -> Result<u64, DepthRejection> {
        let body_rotation = sensor.body.orientation.rotation();
        let body_position = sensor.body.position();
        self.map.recentre(body_position.x, body_position.y);
        // Sensor -> body (the sensor's pose on it) -> ground (the body pose): p_g = M p_s + t.
        let transform = self.map.grid_transform(
            &(body_rotation * sensor.sensor_rotation),
            &(body_rotation * sensor.sensor_origin + body_position),
        );
        let points = CloudPoints {
            transform: &transform,
            data,
            stride,
            offsets,
            noise: self.noise,
            stamp_ns: sensor.stamp_ns,
        };
        let outcome = fuse_points_with(self.isa, &mut self.map, &points);
        let fused = outcome.fused;
        let mut counters = self.counters;
        counters.points_deferred += outcome.deferred;
        counters.points_outside_map += outcome.outside_map;
        counters.points_invalid += outcome.invalid;
        self.map.commit_batch();
        if fused == 0 && counters.points_deferred == self.counters.points_deferred {
            counters.depth_empty += 1;
            self.counters = counters;
            return Err(DepthRejection::Empty {
                input: sensor.input,
                seq: sensor.seq,
            });
        }
        counters.points_fused += fused;
        counters.depth_fused += 1;
        self.counters = counters;
        Ok(fused)
    }
}

/// Where a depth input's sensor was: on the body at the body's pose of its timestamp.
struct Placement {
    input: DepthSource,
    seq: u64,
    stamp_ns: u64,
    body: BodyPose,
    /// Sensor frame to body frame.
    sensor_rotation: Matrix3<f64>,
    sensor_origin: Vector3<f64>,
}

/// A validated depth image's pixels as optical-frame points, packed x, y, z float32 (NaN where
/// the image has no depth), into `points`.
fn unproject(image: &DepthImage, pinhole: &Pinhole, points: &mut Vec<u8>) {
    points.clear();
    points.reserve(12 * image.width as usize * image.height as usize);
    // A pixel's ray at unit depth: its x depends on the column only, its y on the row.
    let x_per_m: Vec<f32> = (0..image.width)
        .map(|u| pinhole.ray(u, 0).x as f32)
        .collect();
    for (v, row) in image.rows_mm().enumerate() {
        let y_per_m = pinhole.ray(0, v as u32).y as f32;
        for (x_per_m, depth_mm) in x_per_m.iter().zip(row) {
            let point = match depth_mm {
                0 => [f32::NAN; 3],
                mm => {
                    let z = f32::from(mm) * 1e-3;
                    [x_per_m * z, y_per_m * z, z]
                }
            };
            points.extend(point.iter().flat_map(|c| c.to_le_bytes()));
        }
    }
}
