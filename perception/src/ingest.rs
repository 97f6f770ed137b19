//! Fusing depth clouds into the map: validation, the pose at the cloud's timestamp, the noise
//! model, and counters of everything refused.

use hexapod_model::messages::{Message, PointCloud, FLOAT32};
use nalgebra::{Matrix3, Vector3};
use thiserror::Error;

use crate::map::{ElevationMap, FuseOutcome};
use crate::pose_history::PoseHistory;

/// The frame clouds must be expressed in (with `pose` the sensor's pose in it).
pub const CLOUD_FRAME: &str = "body";

/// Depth noise model of a structured-light sensor: sigma grows with the square of the range.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoiseModel {
    pub sigma_at_1m_m: f64,
}

impl NoiseModel {
    /// Variance of a point at squared range `range2_m2` from the sensor (sigma never below its
    /// 1 m value).
    #[inline]
    pub fn variance_m2(&self, range2_m2: f32) -> f32 {
        let sigma = self.sigma_at_1m_m as f32 * range2_m2.max(1.0);
        sigma * sigma
    }
}

/// Why a whole cloud was refused.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum CloudRejection {
    #[error("cloud {seq}: invalid message: {reason}")]
    Invalid { seq: u64, reason: String },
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
    f32::from_le_bytes([
        data[offset],
        data[offset + 1],
        data[offset + 2],
        data[offset + 3],
    ])
}

impl Mapper {
    pub fn new(map: ElevationMap, poses: PoseHistory, noise: NoiseModel) -> Self {
        Self {
            map,
            poses,
            noise,
            counters: Counters::default(),
        }
    }

    /// Fuse one cloud: validated, placed by the body pose at its timestamp, then every valid
    /// point fused. The map is first recentred on the body.
    pub fn fuse_cloud(&mut self, cloud: &PointCloud) -> Result<u64, CloudRejection> {
        let seq = cloud.seq;
        if let Err(reason) = cloud.validate() {
            self.counters.clouds_invalid += 1;
            return Err(CloudRejection::Invalid { seq, reason });
        }
        if cloud.frame_id != CLOUD_FRAME {
            self.counters.clouds_unknown_frame += 1;
            return Err(CloudRejection::UnknownFrame {
                seq,
                frame: cloud.frame_id.clone(),
            });
        }
        let stamp_ns = cloud.timestamp.as_nanos();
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
        // Sensor -> ground, then into window grid units relative to the window's lower-left
        // corner (kept small, so f32 stays exact to well under a cell): u = A p + b.
        let cell = self.map.settings().cell_m;
        let (ox, oy) = self.map.origin_m();
        let rotation = body_rotation * sensor_rotation;
        let translation = body_rotation * sensor_origin + body_position - Vector3::new(ox, oy, 0.0);
        let scale = Matrix3::from_diagonal(&Vector3::new(1.0 / cell, 1.0 / cell, 1.0));
        let a: Matrix3<f32> = (scale * rotation).cast();
        let b: Vector3<f32> = (scale * translation).cast();
        let wrap = self.map.window_wrap();
        let n = wrap.n as f32;

        let stride = cloud.point_stride as usize;
        let data = &cloud.data.0;
        let mut fused = 0u64;
        let mut counters = self.counters;
        for point in data.chunks_exact(stride) {
            let p = Vector3::new(
                read_f32(point, offsets[0]),
                read_f32(point, offsets[1]),
                read_f32(point, offsets[2]),
            );
            if !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite()) {
                counters.points_invalid += 1;
                continue;
            }
            let g = a * p + b;
            if !(g.x >= 0.0 && g.x < n && g.y >= 0.0 && g.y < n) {
                counters.points_outside_map += 1;
                continue;
            }
            let variance = self.noise.variance_m2(p.norm_squared());
            match self
                .map
                .accumulate_window(&wrap, g.x as u32, g.y as u32, g.z, variance, stamp_ns)
            {
                FuseOutcome::Initialised | FuseOutcome::Updated | FuseOutcome::Switched => {
                    fused += 1
                }
                FuseOutcome::Deferred => counters.points_deferred += 1,
                FuseOutcome::OutsideMap => counters.points_outside_map += 1,
            }
        }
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
