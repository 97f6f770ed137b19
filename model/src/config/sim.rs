//! `sim.toml`: the simulated world, depth camera, IMU and clock.

use serde::{Deserialize, Serialize};

use super::{KeyPath, Problems, Validate};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimConfig {
    pub terrain: TerrainConfig,
    pub camera: CameraConfig,
    pub imu: ImuConfig,
    pub stand: StandConfig,
    /// The true robot, which differs from robot.toml's model as real hardware does; only the
    /// simulator knows it. Absent: the model itself (`exact`).
    #[serde(default)]
    pub truth: TruthConfig,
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
    /// The most cells a terrain file may hold (`ncols` x `nrows`): a header claiming more is
    /// refused before anything is allocated.
    #[serde(default = "default_max_cells")]
    pub max_cells: usize,
}

/// 4096 x 4096 cells, 128 MiB of heights (the terrain crate's default too).
fn default_max_cells() -> usize {
    4096 * 4096
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
/// The simulated depth camera's image, rate and errors; robot.toml `[camera]` places it.
pub struct CameraConfig {
    pub width_px: u32,
    pub height_px: u32,
    pub horizontal_fov_deg: f64,
    pub vertical_fov_deg: f64,
    pub rate_hz: f64,
    pub depth_noise_m: f64,
    /// Fraction of pixels randomly invalid.
    pub dropout_fraction: f64,
    pub max_range_m: f64,
    /// Also publish each frame as a point cloud (`sensors/depth/points`), for viewing; the map
    /// is made from the depth image either way.
    #[serde(default)]
    pub publish_cloud: bool,
}

/// The stand the simulated robot starts on, before its stand-up.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StandConfig {
    /// How far above the ground the stand holds the foot nearest it, the body level at the
    /// RCMKM standstill: the others are as far above as the ground under them is uneven.
    pub clearance_m: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImuConfig {
    pub rate_hz: f64,
    pub orientation_noise_rad: f64,
}

/// How far the simulated robot is from robot.toml's model. Every offset is drawn once,
/// uniformly within plus or minus its bound on each axis, from `seed` mixed with the terrain's
/// seed (each terrain of a suite walks its own robot).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TruthConfig {
    pub seed: u64,
    /// Each hip, universal-joint and spherical-joint centre, per axis.
    pub joint_offset_m: f64,
    /// Each screw's zero: the true length is the drive's reading plus this.
    pub screw_zero_offset_m: f64,
    /// The body's COG, per axis.
    pub cog_offset_m: f64,
    /// Each leg's mass, at its own centre of mass and moving with it; the body carries the
    /// rest of robot.toml's total mass.
    pub leg_mass_kg: f64,
    /// Coulomb friction coefficient at the feet; `inf` for feet that never slip.
    pub friction_coefficient: f64,
    /// Each drive's current: Gaussian noise (standard deviation), a constant offset (bound)
    /// and the screw's Coulomb friction, in per mille of the rated current.
    pub current_noise_per_mille: f64,
    pub current_offset_per_mille: f64,
    pub screw_friction_per_mille: f64,
    /// The IMU's constant bias on each angle (bound); its noise is `imu.orientation_noise_rad`.
    pub imu_bias_rad: f64,
}

impl Default for TruthConfig {
    fn default() -> Self {
        Self::exact()
    }
}

/// The named truths of `--truth`.
pub const TRUTH_PRESETS: [&str; 2] = ["exact", "paper"];

impl TruthConfig {
    /// The model itself: rigid, massless legs, feet that never slip, a current that is the
    /// load.
    pub fn exact() -> Self {
        Self {
            seed: 0,
            joint_offset_m: 0.0,
            screw_zero_offset_m: 0.0,
            cog_offset_m: 0.0,
            leg_mass_kg: 0.0,
            friction_coefficient: f64::INFINITY,
            current_noise_per_mille: 0.0,
            current_offset_per_mille: 0.0,
            screw_friction_per_mille: 0.0,
            imu_bias_rad: 0.0,
        }
    }

    /// The paper's error levels (section 5: kinematic errors up to 5 mm, a rough force
    /// estimate): joints within 5 mm, screw zeros within 2 mm, the COG within 2 cm, 10 kg legs,
    /// feet on μ = 0.6, currents 10 per mille noisy, up to 20 off and 15 of screw friction, the
    /// IMU up to 0.5° off.
    pub fn paper() -> Self {
        Self {
            seed: 0,
            joint_offset_m: 0.005,
            screw_zero_offset_m: 0.002,
            cog_offset_m: 0.02,
            leg_mass_kg: 10.0,
            friction_coefficient: 0.6,
            current_noise_per_mille: 10.0,
            current_offset_per_mille: 20.0,
            screw_friction_per_mille: 15.0,
            imu_bias_rad: 0.5f64.to_radians(),
        }
    }

    /// A preset by name (one of [`TRUTH_PRESETS`]).
    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "exact" => Some(Self::exact()),
            "paper" => Some(Self::paper()),
            _ => None,
        }
    }

    /// The preset this equals, if any (seed aside).
    pub fn preset_name(&self) -> Option<&'static str> {
        TRUTH_PRESETS.into_iter().find(|name| {
            Self::preset(name).is_some_and(|p| {
                Self {
                    seed: self.seed,
                    ..p
                } == *self
            })
        })
    }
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
        if self.terrain.max_cells < 4 {
            p.push(
                root.key("terrain").key("max_cells"),
                format!(
                    "must hold a 2 x 2 grid at least, got {}",
                    self.terrain.max_cells
                ),
            );
        }
        p.non_negative(root.key("stand").key("clearance_m"), self.stand.clearance_m);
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
        let at = root.key("truth");
        let t = &self.truth;
        p.within(at.key("joint_offset_m"), t.joint_offset_m, 0.0, 0.05);
        p.within(
            at.key("screw_zero_offset_m"),
            t.screw_zero_offset_m,
            0.0,
            0.05,
        );
        p.within(at.key("cog_offset_m"), t.cog_offset_m, 0.0, 0.2);
        p.non_negative(at.key("leg_mass_kg"), t.leg_mass_kg);
        if t.friction_coefficient.is_nan() || t.friction_coefficient <= 0.0 {
            p.push(
                at.key("friction_coefficient"),
                format!(
                    "must be positive (inf for feet that never slip), got {}",
                    t.friction_coefficient
                ),
            );
        }
        p.non_negative(at.key("current_noise_per_mille"), t.current_noise_per_mille);
        p.non_negative(
            at.key("current_offset_per_mille"),
            t.current_offset_per_mille,
        );
        p.non_negative(
            at.key("screw_friction_per_mille"),
            t.screw_friction_per_mille,
        );
        p.within(at.key("imu_bias_rad"), t.imu_bias_rad, 0.0, 0.1);
        p.positive(root.key("time_scale"), self.time_scale);
    }
}
