//! `sim.toml`: the simulated world, depth camera, IMU and clock.

use serde::{Deserialize, Serialize};

use super::{KeyPath, Problems, Validate};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimConfig {
    pub terrain: TerrainConfig,
    pub camera: CameraConfig,
    pub imu: ImuConfig,
    /// Simulated seconds per wall-clock second.
    pub time_scale: f64,
    /// The wall-clock instant (ns since 1970) from which simulated time runs scaled; every
    /// process of a run must share it (the launcher sets it in the run's copy).
    #[serde(default)]
    pub time_origin_unix_ns: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TerrainConfig {
    /// A generator name (`flat`, `stairs`, `obstacles`, `rough`, `slope`) or an `.asc` file path.
    pub kind: String,
    pub seed: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    pub width_px: u32,
    pub height_px: u32,
    pub horizontal_fov_deg: f64,
    pub vertical_fov_deg: f64,
    /// Camera position in the body frame.
    pub mount_position_m: [f64; 3],
    /// Downward tilt of the optical axis below the body x axis.
    pub mount_pitch_deg: f64,
    pub rate_hz: f64,
    pub depth_noise_m: f64,
    /// Fraction of pixels randomly invalid.
    pub dropout_fraction: f64,
    pub max_range_m: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImuConfig {
    pub rate_hz: f64,
    pub orientation_noise_rad: f64,
}

impl Validate for SimConfig {
    fn validate(&self, p: &mut Problems) {
        let root = KeyPath::root();
        if self.terrain.kind.is_empty() {
            p.push(
                root.key("terrain").key("kind"),
                "must name a generator or an .asc file",
            );
        }
        let at = root.key("camera");
        let c = &self.camera;
        if !(1..=640).contains(&c.width_px) {
            p.push(
                at.key("width_px"),
                format!("must be 1 to 640, got {}", c.width_px),
            );
        }
        if !(1..=480).contains(&c.height_px) {
            p.push(
                at.key("height_px"),
                format!("must be 1 to 480, got {}", c.height_px),
            );
        }
        p.within(
            at.key("horizontal_fov_deg"),
            c.horizontal_fov_deg,
            1.0,
            170.0,
        );
        p.within(at.key("vertical_fov_deg"), c.vertical_fov_deg, 1.0, 170.0);
        p.finite(at.key("mount_position_m"), &c.mount_position_m);
        p.within(at.key("mount_pitch_deg"), c.mount_pitch_deg, 0.0, 90.0);
        p.positive(at.key("rate_hz"), c.rate_hz);
        p.non_negative(at.key("depth_noise_m"), c.depth_noise_m);
        p.within(at.key("dropout_fraction"), c.dropout_fraction, 0.0, 1.0);
        p.positive(at.key("max_range_m"), c.max_range_m);
        let at = root.key("imu");
        p.positive(at.key("rate_hz"), self.imu.rate_hz);
        p.non_negative(
            at.key("orientation_noise_rad"),
            self.imu.orientation_noise_rad,
        );
        p.positive(root.key("time_scale"), self.time_scale);
    }
}
