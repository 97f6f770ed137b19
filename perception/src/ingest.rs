//! Fusing depth clouds into the map: validation, the pose at the cloud's timestamp, the noise
//! model, and counters of everything refused.

use hexapod_model::messages::{Invalid, Message, PointCloud, FLOAT32};
use nalgebra::Vector3;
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

/// Why a whole cloud was refused.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum CloudRejection {
    #[error("cloud {seq}: invalid message: {reason}")]
    Invalid {
        seq: u64,
        #[source]
        reason: Invalid,
    },
    #[error("cloud {seq}: unknown frame `{frame}` (expected `{CLOUD_FRAME}`)")]
    UnknownFrame { seq: u64, frame: String },
    #[error("cloud {seq}: no valid point")]
    Empty { seq: u64 },
    #[error("cloud {seq}: no body pose at its timestamp {stamp_ns} ns")]
    NoPose { seq: u64, stamp_ns: u64 },
}

/// Counters of the mapper's work, for logs and status.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
    pub clouds_fused: u64,
    pub clouds_invalid: u64,
    pub clouds_unknown_frame: u64,
    pub clouds_empty: u64,
    pub clouds_without_pose: u64,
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
        }
    }

    /// Fuse one cloud: validated, placed by the body pose at its timestamp, then every valid
    /// point fused. The map is first recentred on the body.
    pub fn fuse_cloud(&mut self, cloud: &PointCloud) -> Result<u64, CloudRejection> {
        let seq = cloud.header.seq;
        if let Err(reason) = cloud.validate() {
            self.counters.clouds_invalid += 1;
            return Err(CloudRejection::Invalid { seq, reason });
        }
        if cloud.header.frame_id != CLOUD_FRAME {
            self.counters.clouds_unknown_frame += 1;
            return Err(CloudRejection::UnknownFrame {
                seq,
                frame: cloud.header.frame_id.clone(),
            });
        }
        let stamp_ns = cloud.header.timestamp.as_nanos();
        let Some(body) = self.poses.at(stamp_ns) else {
            self.counters.clouds_without_pose += 1;
            return Err(CloudRejection::NoPose { seq, stamp_ns });
        };
        let offsets = xyz_offsets(cloud).expect("validated clouds have x, y, z");
        // Sensor -> body (the cloud's pose) -> ground (the body pose): p_g = M p_s + t.
        let q = &cloud.pose.orientation;
        let sensor_rotation = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            q.w, q.x, q.y, q.z,
        ))
        .to_rotation_matrix()
        .into_inner();
        let sensor_origin = Vector3::new(
            cloud.pose.position.x,
            cloud.pose.position.y,
            cloud.pose.position.z,
        );
        let body_rotation = body.orientation.rotation();
        let body_position = body.position();
        self.map.recentre(body_position.x, body_position.y);
        // Sensor -> body (the cloud's pose) -> ground (the body pose).
        let transform = self.map.grid_transform(
            &(body_rotation * sensor_rotation),
            &(body_rotation * sensor_origin + body_position),
        );

        let points = CloudPoints {
            transform: &transform,
            data: &cloud.data.0,
            stride: cloud.point_stride as usize,
            offsets,
            noise: self.noise,
            stamp_ns,
        };
        let outcome = fuse_points_with(self.isa, &mut self.map, &points);
        let fused = outcome.fused;
        let mut counters = self.counters;
        counters.points_deferred += outcome.deferred;
        counters.points_outside_map += outcome.outside_map;
        counters.points_invalid += outcome.invalid;
        self.map.commit_batch();
        if fused == 0 && counters.points_deferred == self.counters.points_deferred {
            counters.clouds_empty += 1;
            self.counters = counters;
            return Err(CloudRejection::Empty { seq });
        }
        counters.points_fused += fused;
        counters.clouds_fused += 1;
        self.counters = counters;
        Ok(fused)
    }
}
