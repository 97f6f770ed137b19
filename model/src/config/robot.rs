//! `robot.toml`: body, leg geometry, screws, hips and the CAN layout of the drives.

use serde::{Deserialize, Serialize};

use super::{KeyPath, Problems, Validate};

/// Legs are numbered 1-6 counter-clockwise seen from above, from the left front leg:
/// 1 left front, 2 left middle, 3 left rear, 4 right rear, 5 right middle, 6 right front.
/// Tripods are {1, 3, 5} and {2, 4, 6}; leg `k` mirrors leg `7 - k` across the body x-z plane.
pub const LEG_COUNT: usize = 6;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    /// Robot id used in every key expression (`hexapod/<id>/...`).
    pub id: String,
    pub body: BodyConfig,
    pub leg: LegConfig,
    pub drives: DrivesConfig,
    pub touchdown: TouchdownConfig,
    pub stand_up: StandUpConfig,
    pub camera: CameraMountConfig,
    pub legs: Vec<HipConfig>,
}

/// Where the depth camera is on the body: its extrinsics, which perception places each depth
/// image by (its intrinsics come with the image, as the camera's calibration).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraMountConfig {
    /// The camera's optical frame, as its images and calibration name it: x right in the
    /// image, y down, z along the optical axis.
    pub frame_id: String,
    /// The optical centre in the body frame.
    pub position_m: [f64; 3],
    /// Downward tilt of the optical axis below the body x axis (the image's rows stay level).
    pub pitch_deg: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BodyConfig {
    pub length_m: f64,
    pub width_m: f64,
    pub height_m: f64,
    /// Mass of the body alone.
    pub mass_kg: f64,
    /// Mass of the whole robot, legs included.
    pub total_mass_kg: f64,
    /// Centre of gravity relative to the body's geometric centre, body frame.
    pub cog_offset_m: [f64; 3],
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LegConfig {
    /// `L1 - |p|`, see the derivation in robot.toml.
    pub up_screw_offset_m: f64,
    /// Universal joints A2, A3 of the UPS chains, leg frame.
    pub ups_hip_joints_m: [[f64; 3]; 2],
    /// Spherical joints e2, e3 of the UPS chains, shin frame, relative to the foot tip.
    pub ups_shin_joints_m: [[f64; 3]; 2],
    /// Lower bounds of L1, L2, L3.
    pub screw_min_m: [f64; 3],
    /// Upper bounds of L1, L2, L3.
    pub screw_max_m: [f64; 3],
    pub screw_max_speed_m_s: f64,
    pub screw_max_accel_m_s2: f64,
    pub foot_tip_diameter_m: f64,
    /// Radius of the shin tube, for collision models.
    pub shin_radius_m: f64,
    /// Grid step used to cut WS_convex out of the true workspace.
    pub workspace_grid_step_m: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DrivesConfig {
    /// Metres of screw travel per drive position count.
    pub metres_per_count: f64,
    /// Bit rate of every CAN bus.
    pub bitrate_bps: u32,
    /// Control cycle rate (SYNC rate).
    pub cycle_hz: f64,
    /// Heartbeat producer time of every drive.
    pub heartbeat_ms: u16,
    /// A drive silent for this many heartbeat periods is lost: quick stop on all. The drives
    /// watch the master's heartbeat (same period) with the same time-out.
    pub heartbeat_timeout_periods: u32,
    /// The master's (the servo's) node id, for its heartbeat (COB-ID 0x700 + id): no drive's.
    pub master_node_id: u8,
    /// Following-error window (0x6065) as screw travel.
    pub following_window_m: f64,
    /// How long the servo waits for a drive's answer to one SDO of its bring-up; a drive
    /// that does not answer in time has its bring-up started again while the drives boot.
    pub sdo_timeout_ms: u16,
    /// Screw load force that draws the rated motor current (1000 per mille in 0x6078).
    pub rated_force_n: f64,
    /// The oldest step plan the servo takes, by its stamp (the robot state it was planned
    /// from): an older one, or one stamped this far in the future (the hosts' clocks apart),
    /// is refused. The planner plans its step again when its plan is half this old.
    pub plan_max_age_s: f64,
}

/// Touchdown detection by indirect force estimation from the drive current (paper, section 5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TouchdownConfig {
    /// Screw current (per mille of rated) above which a swing leg bears load.
    pub current_threshold_per_mille: f64,
    /// How long the current must stay over the threshold before touchdown is declared, in
    /// seconds: whole cycles, rounded up, one at the least. A time, not a count, so that the
    /// press past the ground it costs (the descent meanwhile) is the same at any cycle rate.
    pub debounce_s: f64,
    /// How far a swing foot that has not touched down at the end of its descent is extended.
    pub max_extension_m: f64,
    /// Speed of that extension, and the fastest a swing foot may meet the ground at: within
    /// `approach_band_m` above its planned foothold the plan's clock slows so that no swing
    /// foot descends faster.
    pub extension_speed_m_s: f64,
    /// Height above the planned foothold where the ground may already be (the map's error and
    /// the body estimate's): a foot meeting it early at the plan's descent speed would press
    /// on for the debounce and its deceleration and lift the robot off its other feet.
    pub approach_band_m: f64,
    /// Deceleration of a swing foot's descent down to the approach speed at the band's top.
    pub approach_decel_m_s2: f64,
}

/// The stand-up before the first step: the robot, held on its stand, finds the ground with
/// every foot (the touchdown settings' speed and detection), lifts itself off the stand and
/// levels its body to its feet.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StandUpConfig {
    /// How far below where it starts a foot may reach for the ground.
    pub max_reach_m: f64,
    /// How far the six feet press down together once all are down: the body comes off its
    /// stand by this much less the feet's give.
    pub lift_m: f64,
    /// How far inside its bounds every screw of the stance stood on must stay.
    pub screw_margin_m: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HipConfig {
    /// Leg number 1-6 (see [`LEG_COUNT`]).
    pub number: u8,
    pub name: String,
    /// Hip (leg frame origin) in the body frame.
    pub hip_position_m: [f64; 3],
    /// Yaw of the leg frame relative to the body frame.
    pub hip_yaw_deg: f64,
    /// CAN interface that carries this leg's three drives.
    pub can_interface: String,
    /// CANopen node ids of the drives of L1, L2, L3.
    pub node_ids: [u8; 3],
}

/// Tolerance of the symmetry check on hip poses.
const SYMMETRY_TOLERANCE: f64 = 1e-6;

impl Validate for RobotConfig {
    fn validate(&self, p: &mut Problems) {
        let root = KeyPath::root();
        if !crate::keys::is_valid_chunk(&self.id) {
            p.push(
                root.key("id"),
                format!(
                    "`{}` cannot be a key-expression chunk: use letters, digits, `_` or `-`",
                    self.id
                ),
            );
        }
        self.body.validate_at(&root.key("body"), p);
        self.leg.validate_at(&root.key("leg"), p);
        self.drives.validate_at(&root.key("drives"), p);
        let at = root.key("touchdown");
        let t = &self.touchdown;
        p.positive(
            at.key("current_threshold_per_mille"),
            t.current_threshold_per_mille,
        );
        p.positive(at.key("debounce_s"), t.debounce_s);
        p.non_negative(at.key("max_extension_m"), t.max_extension_m);
        p.positive(at.key("extension_speed_m_s"), t.extension_speed_m_s);
        p.non_negative(at.key("approach_band_m"), t.approach_band_m);
        p.positive(at.key("approach_decel_m_s2"), t.approach_decel_m_s2);
        let at = root.key("stand_up");
        let u = &self.stand_up;
        p.positive(at.key("max_reach_m"), u.max_reach_m);
        p.non_negative(at.key("lift_m"), u.lift_m);
        p.non_negative(at.key("screw_margin_m"), u.screw_margin_m);
        let at = root.key("camera");
        let c = &self.camera;
        if !crate::keys::is_valid_chunk(&c.frame_id) {
            p.push(
                at.key("frame_id"),
                format!(
                    "`{}` is not a frame name: use letters, digits, `_` or `-`",
                    c.frame_id
                ),
            );
        }
        p.finite(at.key("position_m"), &c.position_m);
        p.within(at.key("pitch_deg"), c.pitch_deg, 0.0, 90.0);
        self.validate_legs(&root.key("legs"), p);
    }
}

impl BodyConfig {
    fn validate_at(&self, at: &KeyPath, p: &mut Problems) {
        p.positive(at.key("length_m"), self.length_m);
        p.positive(at.key("width_m"), self.width_m);
        p.positive(at.key("height_m"), self.height_m);
        p.positive(at.key("mass_kg"), self.mass_kg);
        p.positive(at.key("total_mass_kg"), self.total_mass_kg);
        if self.mass_kg > self.total_mass_kg {
            p.push(
                at.key("mass_kg"),
                format!(
                    "body mass {} kg exceeds the total mass {} kg",
                    self.mass_kg, self.total_mass_kg
                ),
            );
        }
        p.finite(at.key("cog_offset_m"), &self.cog_offset_m);
        if self.cog_offset_m[1].abs() > SYMMETRY_TOLERANCE {
            p.push(
                at.key("cog_offset_m"),
                "the COG must lie in the body x-z plane (y = 0): the robot is symmetric",
            );
        }
    }
}

impl LegConfig {
    fn validate_at(&self, at: &KeyPath, p: &mut Problems) {
        p.finite(at.key("up_screw_offset_m"), &[self.up_screw_offset_m]);
        for k in 0..2 {
            p.finite(
                at.key("ups_hip_joints_m").index(k),
                &self.ups_hip_joints_m[k],
            );
            p.finite(
                at.key("ups_shin_joints_m").index(k),
                &self.ups_shin_joints_m[k],
            );
        }
        // Each leg is symmetric about its own x-z plane, so that mirrored legs share one geometry.
        let [a2, a3] = self.ups_hip_joints_m;
        let [e2, e3] = self.ups_shin_joints_m;
        let mirrored = |u: [f64; 3], v: [f64; 3]| {
            (u[0] - v[0]).abs() + (u[1] + v[1]).abs() + (u[2] - v[2]).abs()
        };
        if mirrored(a2, a3) > SYMMETRY_TOLERANCE {
            p.push(
                at.key("ups_hip_joints_m"),
                "A2 and A3 must mirror each other across the leg x-z plane (same x and z, opposite y)",
            );
        }
        if mirrored(e2, e3) > SYMMETRY_TOLERANCE {
            p.push(
                at.key("ups_shin_joints_m"),
                "e2 and e3 must mirror each other across the leg x-z plane (same x and z, opposite y)",
            );
        }
        for k in 0..3 {
            let (lo, hi) = (self.screw_min_m[k], self.screw_max_m[k]);
            if !(lo.is_finite() && lo > 0.0) {
                p.push(
                    at.key("screw_min_m").index(k),
                    format!("L{} lower bound must be positive, got {lo}", k + 1),
                );
            }
            if !(hi.is_finite() && lo < hi) {
                p.push(
                    at.key("screw_max_m").index(k),
                    format!(
                        "L{} bounds must have min < max, got min {lo} and max {hi}",
                        k + 1
                    ),
                );
            }
        }
        if self.screw_min_m[0] - self.up_screw_offset_m <= 0.0 {
            p.push(
                at.key("up_screw_offset_m"),
                "the shortest L1 must leave the foot below the hip (L1 min > up_screw_offset_m)",
            );
        }
        p.positive(at.key("screw_max_speed_m_s"), self.screw_max_speed_m_s);
        p.positive(at.key("screw_max_accel_m_s2"), self.screw_max_accel_m_s2);
        p.positive(at.key("foot_tip_diameter_m"), self.foot_tip_diameter_m);
        p.positive(at.key("shin_radius_m"), self.shin_radius_m);
        p.within(
            at.key("workspace_grid_step_m"),
            self.workspace_grid_step_m,
            0.002,
            0.05,
        );
    }
}

impl DrivesConfig {
    /// How long a heartbeat may be missing before its producer counts as lost, either way.
    pub fn heartbeat_timeout_ms(&self) -> u64 {
        u64::from(self.heartbeat_ms) * u64::from(self.heartbeat_timeout_periods)
    }

    fn validate_at(&self, at: &KeyPath, p: &mut Problems) {
        p.positive(at.key("metres_per_count"), self.metres_per_count);
        if !(10_000..=1_000_000).contains(&self.bitrate_bps) {
            p.push(
                at.key("bitrate_bps"),
                format!(
                    "classic CAN runs at 10 kbit/s to 1 Mbit/s, got {} bit/s",
                    self.bitrate_bps
                ),
            );
        }
        p.within(at.key("cycle_hz"), self.cycle_hz, 1.0, 10_000.0);
        p.positive(at.key("plan_max_age_s"), self.plan_max_age_s);
        if self.heartbeat_ms == 0 {
            p.push(at.key("heartbeat_ms"), "must be at least 1 ms");
        }
        if self.sdo_timeout_ms == 0 {
            p.push(at.key("sdo_timeout_ms"), "must be at least 1 ms");
        }
        if self.heartbeat_timeout_periods < 2 {
            p.push(
                at.key("heartbeat_timeout_periods"),
                "must be at least 2 (one late heartbeat is not a loss)",
            );
        }
        if self.heartbeat_timeout_ms() > u64::from(u16::MAX) {
            p.push(
                at.key("heartbeat_timeout_periods"),
                format!(
                    "the time-out, {} ms, must fit a drive's consumer heartbeat time (at most {} ms)",
                    self.heartbeat_timeout_ms(),
                    u16::MAX
                ),
            );
        }
        if !(1..=127).contains(&self.master_node_id) {
            p.push(
                at.key("master_node_id"),
                format!("CANopen node ids are 1 to 127, got {}", self.master_node_id),
            );
        }
        p.positive(at.key("following_window_m"), self.following_window_m);
        p.positive(at.key("rated_force_n"), self.rated_force_n);
    }
}

impl RobotConfig {
    fn validate_legs(&self, at: &KeyPath, p: &mut Problems) {
        if self.legs.len() != LEG_COUNT {
            p.push(
                at.clone(),
                format!(
                    "the robot has six legs, found {} [[legs]] tables",
                    self.legs.len()
                ),
            );
            return;
        }
        for (i, leg) in self.legs.iter().enumerate() {
            let here = at.index(i);
            if usize::from(leg.number) != i + 1 {
                p.push(
                    here.key("number"),
                    format!(
                        "legs must be listed 1 to 6 in order; entry {} says {}",
                        i + 1,
                        leg.number
                    ),
                );
            }
            p.finite(here.key("hip_position_m"), &leg.hip_position_m);
            p.finite(here.key("hip_yaw_deg"), &[leg.hip_yaw_deg]);
            if leg.can_interface.is_empty() || leg.can_interface.len() > 15 {
                p.push(
                    here.key("can_interface"),
                    "must be a network interface name of 1 to 15 characters",
                );
            }
            for (k, &node) in leg.node_ids.iter().enumerate() {
                if !(1..=127).contains(&node) {
                    p.push(
                        here.key("node_ids").index(k),
                        format!("CANopen node ids are 1 to 127, got {node}"),
                    );
                }
                if node == self.drives.master_node_id {
                    p.push(
                        here.key("node_ids").index(k),
                        format!("node id {node} is the master's (drives.master_node_id)"),
                    );
                }
            }
        }
        // Left legs (1-3) on the left (y > 0), right legs mirrored.
        for i in 0..3 {
            let (left, right) = (&self.legs[i], &self.legs[LEG_COUNT - 1 - i]);
            if left.hip_position_m[1] <= 0.0 {
                p.push(
                    at.index(i).key("hip_position_m"),
                    format!("leg {} is a left leg: its hip needs y > 0", i + 1),
                );
            }
            let (l, r) = (left.hip_position_m, right.hip_position_m);
            let off = (l[0] - r[0]).abs() + (l[1] + r[1]).abs() + (l[2] - r[2]).abs();
            if off > SYMMETRY_TOLERANCE {
                p.push(
                    at.index(LEG_COUNT - 1 - i).key("hip_position_m"),
                    format!(
                        "hip of leg {} must mirror leg {} across the body x-z plane: expected [{}, {}, {}], got {:?}",
                        LEG_COUNT - i, i + 1, l[0], -l[1], l[2], r
                    ),
                );
            }
            let yaw_off = angle_difference_deg(left.hip_yaw_deg, -right.hip_yaw_deg);
            if yaw_off > SYMMETRY_TOLERANCE {
                p.push(
                    at.index(LEG_COUNT - 1 - i).key("hip_yaw_deg"),
                    format!(
                        "hip yaw of leg {} must mirror leg {}: expected {}, got {}",
                        LEG_COUNT - i,
                        i + 1,
                        -left.hip_yaw_deg,
                        right.hip_yaw_deg
                    ),
                );
            }
        }
        // Every (interface, node id) pair drives one screw only.
        let mut seen: Vec<(&str, u8, usize, usize)> = Vec::new();
        for (i, leg) in self.legs.iter().enumerate() {
            for (k, &node) in leg.node_ids.iter().enumerate() {
                if let Some(&(_, _, li, lk)) = seen
                    .iter()
                    .find(|(bus, n, _, _)| *bus == leg.can_interface && *n == node)
                {
                    p.push(
                        at.index(i).key("node_ids").index(k),
                        format!(
                            "node id {node} on {} already drives L{} of leg {}",
                            leg.can_interface,
                            lk + 1,
                            li + 1
                        ),
                    );
                }
                seen.push((&leg.can_interface, node, i, k));
            }
        }
    }
}

fn angle_difference_deg(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(360.0);
    d.min(360.0 - d)
}
