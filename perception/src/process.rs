//! The `perception` process's policy without its I/O: when the map starts (at the first robot
//! state, centred on the body), when the ground under the standing feet is filled in, which
//! depth inputs (images with the newest calibration of their camera, or clouds) are fused, and
//! when a map is published (at once after each fused input, and at the configured rate when
//! they are slower). A frame exposed after the newest robot state waits for the next one, so
//! that its body pose is interpolated, never extrapolated. The times of each stage a frame
//! passes (measured by the node) go into the status. The node only decodes, publishes, keeps
//! time and measures it.

use hexapod_model::camera::CameraMount;
use hexapod_model::config::PerceptionConfig;
use hexapod_model::messages::{
    CameraCalibration, DepthImage, ElevationMap, Header, Message, PerceptionStatus, PointCloud,
    RobotState, Time, GROUND_FRAME,
};
use hexapod_model::stats::Window;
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
    #[error(
        "{input} {seq} dropped: {input} {by} came before a robot state at or after its exposure"
    )]
    Superseded {
        input: DepthSource,
        seq: u64,
        by: u64,
    },
    #[error(
        "{input} {seq} dropped: no robot state at or after its exposure within {waited_ms:.0} ms"
    )]
    NoPoseInTime {
        input: DepthSource,
        seq: u64,
        waited_ms: f64,
    },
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
    /// A depth input exposed after the newest robot state, waiting for one.
    held: Option<Held>,
    fused: u64,
    held_for_pose: u64,
    times: StageTimes,
    status_seq: u64,
}

/// How long a depth input may wait for a robot state after its exposure: ten of the servo's
/// state periods, far more than a state takes to come.
pub const POSE_WAIT_MAX_S: f64 = 0.1;

/// Inputs whose times the status's percentiles are over: minutes of a 10 Hz camera.
const TIMED_INPUTS: usize = 4096;

/// What the shell measured of a depth input as it came: times on the stamps' clock.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Arrival {
    /// Its put by the camera (the sample's Zenoh timestamp), if it carried one.
    pub put_ns: Option<u64>,
    pub arrived_ns: u64,
    pub decode_ms: f64,
}

/// A fused depth input: the map to publish with it, and its times so far.
#[derive(Debug, Clone)]
pub struct Fused {
    pub map: ElevationMap,
    pub arrival: Arrival,
    pub pose_wait_ms: f64,
}

/// A depth input as it came.
#[derive(Debug, Clone)]
enum Depth {
    Image(DepthImage),
    Cloud(PointCloud),
}

impl Depth {
    fn header(&self) -> &Header {
        match self {
            Depth::Image(image) => &image.header,
            Depth::Cloud(cloud) => &cloud.header,
        }
    }

    fn source(&self) -> DepthSource {
        match self {
            Depth::Image(_) => DepthSource::Image,
            Depth::Cloud(_) => DepthSource::Cloud,
        }
    }
}

#[derive(Debug, Clone)]
struct Held {
    depth: Depth,
    arrival: Arrival,
    since_s: f64,
}

/// Each stage's times over the latest inputs, milliseconds.
#[derive(Debug, Clone)]
struct StageTimes {
    camera_ms: Window,
    transport_ms: Window,
    decode_ms: Window,
    pose_wait_ms: Window,
    fuse_ms: Window,
    publish_ms: Window,
    exposure_to_map_ms: Window,
}

impl Default for StageTimes {
    fn default() -> Self {
        let w = || Window::new(TIMED_INPUTS);
        Self {
            camera_ms: w(),
            transport_ms: w(),
            decode_ms: w(),
            pose_wait_ms: w(),
            fuse_ms: w(),
            publish_ms: w(),
            exposure_to_map_ms: w(),
        }
    }
}

/// Milliseconds from `from_ns` to `to_ns`, negative when the clocks disagree.
fn ms_between(from_ns: u64, to_ns: u64) -> f64 {
    (to_ns as f64 - from_ns as f64) / 1e6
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
            held: None,
            fused: 0,
            held_for_pose: 0,
            times: StageTimes::default(),
            status_seq: 0,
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

    /// A depth image arrived at `now_s`: unprojected through the camera's newest calibration
    /// and fused, and the map with it to publish at once; held (`None`) while no robot state
    /// at or after its exposure has come.
    pub fn on_depth_image(
        &mut self,
        image: DepthImage,
        arrival: Arrival,
        now_s: f64,
    ) -> Result<Option<Fused>, Refused> {
        self.on_depth(Depth::Image(image), arrival, now_s)
    }

    /// A cloud arrived at `now_s`: fused, and the map with it to publish at once (the planner
    /// gets each frame's terrain without waiting); held as an image is.
    pub fn on_cloud(
        &mut self,
        cloud: PointCloud,
        arrival: Arrival,
        now_s: f64,
    ) -> Result<Option<Fused>, Refused> {
        self.on_depth(Depth::Cloud(cloud), arrival, now_s)
    }

    fn on_depth(
        &mut self,
        depth: Depth,
        arrival: Arrival,
        now_s: f64,
    ) -> Result<Option<Fused>, Refused> {
        let Some(mapper) = self.mapper.as_ref() else {
            self.refused += 1;
            return Err(Refused::NoStateYet {
                input: depth.source(),
                seq: depth.header().seq,
            });
        };
        let stamp_ns = depth.header().timestamp.as_nanos();
        // A frame exposed after the newest body pose is placed when a pose after it comes:
        // interpolated then, never extrapolated now.
        if mapper.poses.latest().is_some_and(|(t, _)| *t < stamp_ns) {
            let by = depth.header().seq;
            let held = Held {
                depth,
                arrival,
                since_s: now_s,
            };
            if let Some(older) = self.held.replace(held) {
                self.refused += 1;
                return Err(Refused::Superseded {
                    input: older.depth.source(),
                    seq: older.depth.header().seq,
                    by,
                });
            }
            return Ok(None);
        }
        self.fuse(depth, arrival, 0.0, now_s).map(Some)
    }

    /// The held depth input, once a robot state covers its exposure (fused, with its map), or
    /// when it has waited [`POSE_WAIT_MAX_S`] (refused); `None` while it still waits.
    pub fn release_held(&mut self, now_s: f64) -> Option<Result<Fused, Refused>> {
        let held = self.held.as_ref()?;
        let stamp_ns = held.depth.header().timestamp.as_nanos();
        let covered = self
            .mapper
            .as_ref()
            .and_then(|m| m.poses.latest())
            .is_some_and(|(t, _)| *t >= stamp_ns);
        let waited_s = now_s - held.since_s;
        if !covered && waited_s < POSE_WAIT_MAX_S {
            return None;
        }
        let held = self.held.take()?;
        if !covered {
            self.refused += 1;
            return Some(Err(Refused::NoPoseInTime {
                input: held.depth.source(),
                seq: held.depth.header().seq,
                waited_ms: waited_s * 1e3,
            }));
        }
        self.held_for_pose += 1;
        Some(self.fuse(held.depth, held.arrival, waited_s * 1e3, now_s))
    }

    /// One depth input fused, once a robot state has started the map (refusals counted), and
    /// the map to publish.
    fn fuse(
        &mut self,
        depth: Depth,
        arrival: Arrival,
        pose_wait_ms: f64,
        now_s: f64,
    ) -> Result<Fused, Refused> {
        let header = depth.header().clone();
        let Some(mapper) = self.mapper.as_mut() else {
            self.refused += 1;
            return Err(Refused::NoStateYet {
                input: depth.source(),
                seq: header.seq,
            });
        };
        let fused = match &depth {
            Depth::Image(image) => {
                mapper.fuse_depth_image(image, self.calibration.as_ref(), &self.mount)
            }
            Depth::Cloud(cloud) => mapper.fuse_cloud(cloud),
        };
        if let Err(e) = fused {
            self.refused += 1;
            return Err(e.into());
        }
        let stamp_ns = header.timestamp.as_nanos();
        self.data_stamp_ns = Some(self.data_stamp_ns.map_or(stamp_ns, |s| s.max(stamp_ns)));
        self.seq += 1;
        self.fused += 1;
        self.last_publish_s = now_s;
        Ok(Fused {
            map: mapper.map.to_message(stamp_ns, self.seq),
            arrival,
            pose_wait_ms,
        })
    }

    /// The times of a fused input once its map is out: the shell's measurements of the fuse
    /// (`fuse_ms`), of encoding and putting the map (`publish_ms`), and from the exposure to
    /// the put (`exposure_to_map_ms`).
    pub fn record(
        &mut self,
        fused: &Fused,
        fuse_ms: f64,
        publish_ms: f64,
        exposure_to_map_ms: f64,
    ) {
        let stamp_ns = fused.map.0.header.timestamp.as_nanos();
        let a = &fused.arrival;
        if let Some(put_ns) = a.put_ns {
            self.times.camera_ms.push(ms_between(stamp_ns, put_ns));
            self.times
                .transport_ms
                .push(ms_between(put_ns, a.arrived_ns));
        }
        self.times.decode_ms.push(a.decode_ms);
        self.times.pose_wait_ms.push(fused.pose_wait_ms);
        self.times.fuse_ms.push(fuse_ms);
        self.times.publish_ms.push(publish_ms);
        self.times.exposure_to_map_ms.push(exposure_to_map_ms);
    }

    /// The status, stamped `stamp_ns`.
    pub fn status(&mut self, stamp_ns: u64) -> PerceptionStatus {
        self.status_seq += 1;
        let t = &self.times;
        PerceptionStatus {
            header: Header::new(Time::from_nanos(stamp_ns), self.status_seq, GROUND_FRAME),
            inputs_fused: self.fused,
            inputs_refused: self.refused,
            inputs_held_for_pose: self.held_for_pose,
            maps_published: self.seq,
            camera_ms: t.camera_ms.percentiles(),
            transport_ms: t.transport_ms.percentiles(),
            decode_ms: t.decode_ms.percentiles(),
            pose_wait_ms: t.pose_wait_ms.percentiles(),
            fuse_ms: t.fuse_ms.percentiles(),
            publish_ms: t.publish_ms.percentiles(),
            exposure_to_map_ms: t.exposure_to_map_ms.percentiles(),
        }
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
