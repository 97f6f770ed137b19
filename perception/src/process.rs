//! The `perception` process's policy without its I/O: when the map starts (at the first robot
//! state, centred on the body), when the ground under the standing feet is filled in, which
//! depth inputs (images with the newest calibration of their camera, or clouds) are fused, and
//! when a map is published (at once after each fused input, and at the configured rate when
//! they are slower). The node only decodes, publishes and keeps time.

use hexapod_model::camera::CameraMount;
use hexapod_model::config::PerceptionConfig;
use hexapod_model::messages::{
    CameraCalibration, DepthImage, ElevationMap, Header, Message, PointCloud, RobotState,
};
use nalgebra::Vector3;
use thiserror::Error;

use crate::ingest::{DepthRejection, DepthSource, Mapper};

/// How far around the standing feet the footprint prior reaches: the foothold search box and
/// the concave-corner box behind a rear foot (Table I).
const FOOTPRINT_MARGIN_M: f64 = 0.3;
/// Its variance: a centimetre, well inside the planner's limit.
const FOOTPRINT_VARIANCE_M2: f32 = 1e-4;

/// Why an input was not used.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum Refused {
    #[error("robot state at {stamp_ns} ns is out of order or not finite")]
    StalePose { stamp_ns: u64 },
    #[error("{input} {seq} dropped: no robot state yet")]
    NoStateYet { input: DepthSource, seq: u64 },
    #[error("calibration of camera `{frame}` refused: {reason}")]
    Calibration {
        frame: String,
        reason: hexapod_model::messages::Invalid,
    },
    #[error(transparent)]
    Depth(#[from] DepthRejection),
    #[error("no map: {0}")]
    MapGeometry(hexapod_model::grid::GridGeometryError),
}

/// The mapping process's state.
#[derive(Debug)]
pub struct MappingLoop {
    config: PerceptionConfig,
    /// Where the depth camera is on the body (robot.toml's `[camera]`).
    mount: CameraMount,
    /// The newest calibration of the camera.
    calibration: Option<CameraCalibration>,
    mapper: Option<Mapper>,
    seq: u64,
    /// The newest fused cloud's stamp: a map's timestamp is its data's time.
    data_stamp_ns: Option<u64>,
    /// When a map was last published, the shell's monotonic clock.
    last_publish_s: f64,
    /// Refusals so far, for the log.
    pub refused: u64,
}

impl MappingLoop {
    pub fn new(config: PerceptionConfig, mount: CameraMount) -> Self {
        Self {
            config,
            mount,
            calibration: None,
            mapper: None,
            seq: 0,
            data_stamp_ns: None,
            last_publish_s: f64::NEG_INFINITY,
            refused: 0,
        }
    }

    /// The mapper, once a robot state has started it.
    pub fn mapper(&self) -> Option<&Mapper> {
        self.mapper.as_ref()
    }

    /// Maps published so far.
    pub fn published(&self) -> u64 {
        self.seq
    }

    /// The period of the map's publication, seconds.
    pub fn publish_period_s(&self) -> f64 {
        1.0 / self.config.map.publish_hz
    }

    /// A robot state: its body pose joins the pose history; standing on six feet, the ground
    /// under the robot, which the camera cannot see, is where its feet are.
    pub fn on_state(&mut self, state: &RobotState) -> Result<(), Refused> {
        let stamp_ns = state.header.timestamp.as_nanos();
        let mapper = match &mut self.mapper {
            Some(mapper) => mapper,
            None => {
                let p = state.body_pose.position_m;
                let mapper =
                    Mapper::from_config(&self.config, p[0], p[1]).map_err(Refused::MapGeometry)?;
                self.mapper.insert(mapper)
            }
        };
        if !mapper.poses.push(stamp_ns, state.body_pose) {
            self.refused += 1;
            return Err(Refused::StalePose { stamp_ns });
        }
        if state.contacts == [true; 6] {
            let feet: Vec<Vector3<f64>> = state
                .feet_body_m
                .iter()
                .map(|f| state.body_pose.body_to_ground(&Vector3::from(*f)))
                .collect();
            mapper
                .map
                .fill_footprint(&feet, FOOTPRINT_MARGIN_M, FOOTPRINT_VARIANCE_M2, stamp_ns);
        }
        Ok(())
    }

    /// A calibration of the camera: kept for its images (another camera's is refused, as an
    /// image of that camera would be).
    pub fn on_calibration(&mut self, calibration: CameraCalibration) -> Result<(), Refused> {
        let frame = &calibration.header.frame_id;
        if *frame != self.mount.frame_id {
            self.refused += 1;
            return Err(Refused::Depth(DepthRejection::UnknownFrame {
                input: DepthSource::Image,
                seq: calibration.header.seq,
                frame: frame.clone(),
                expected: self.mount.frame_id.clone(),
            }));
        }
        if let Err(reason) = calibration.validate() {
            self.refused += 1;
            return Err(Refused::Calibration {
                frame: frame.clone(),
                reason,
            });
        }
        self.calibration = Some(calibration);
        Ok(())
    }

    /// A depth image, at `now_s`: unprojected through the camera's newest calibration and
    /// fused, and the map with it to publish at once.
    pub fn on_depth_image(
        &mut self,
        image: &DepthImage,
        now_s: f64,
    ) -> Result<ElevationMap, Refused> {
        // Both small: cloned so that the mapper may be borrowed beside them.
        let (mount, calibration) = (self.mount.clone(), self.calibration.clone());
        self.fuse((DepthSource::Image, &image.header), now_s, |mapper| {
            mapper.fuse_depth_image(image, calibration.as_ref(), &mount)
        })
    }

    /// A cloud, at `now_s`: fused, and the map with it to publish at once (the planner gets each
    /// cloud's terrain without waiting).
    pub fn on_cloud(&mut self, cloud: &PointCloud, now_s: f64) -> Result<ElevationMap, Refused> {
        self.fuse((DepthSource::Cloud, &cloud.header), now_s, |mapper| {
            mapper.fuse_cloud(cloud)
        })
    }

    /// One depth input fused by `fuse`, once a robot state has started the map (refusals
    /// counted), and the map to publish.
    fn fuse(
        &mut self,
        (input, header): (DepthSource, &Header),
        now_s: f64,
        fuse: impl FnOnce(&mut Mapper) -> Result<u64, DepthRejection>,
    ) -> Result<ElevationMap, Refused> {
        let Some(mapper) = self.mapper.as_mut() else {
            self.refused += 1;
            return Err(Refused::NoStateYet {
                input,
                seq: header.seq,
            });
        };
        if let Err(e) = fuse(mapper) {
            self.refused += 1;
            return Err(e.into());
        }
        let stamp_ns = header.timestamp.as_nanos();
        self.data_stamp_ns = Some(self.data_stamp_ns.map_or(stamp_ns, |s| s.max(stamp_ns)));
        self.seq += 1;
        self.last_publish_s = now_s;
        Ok(mapper.map.to_message(stamp_ns, self.seq))
    }

    /// The publication timer at `now_s`: a map when none went out for a period (clouds slower
    /// than `publish_hz`), stamped with its newest data, or `clock_ns` before any.
    pub fn on_tick(&mut self, now_s: f64, clock_ns: u64) -> Option<ElevationMap> {
        let mapper = self.mapper.as_ref()?;
        if now_s - self.last_publish_s < self.publish_period_s() {
            return None;
        }
        self.seq += 1;
        self.last_publish_s = now_s;
        Some(
            mapper
                .map
                .to_message(self.data_stamp_ns.unwrap_or(clock_ns), self.seq),
        )
    }
}
