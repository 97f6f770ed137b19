//! `perception.toml`: the robot-centric elevation map and its fusion of depth points.

use serde::{Deserialize, Serialize};

use super::{KeyPath, Problems, Validate};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PerceptionConfig {
    /// What the map is made from. Absent: the depth camera's images.
    #[serde(default)]
    pub input: InputConfig,
    pub map: MapConfig,
    pub fusion: FusionConfig,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InputConfig {
    #[serde(default)]
    pub depth: DepthInput,
}

/// Which depth data perception fuses (one of them, so that a camera publishing both for
/// viewing is not fused twice).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DepthInput {
    /// The depth camera's images (`sensors/depth/image`), unprojected through its calibration
    /// (`sensors/depth/calibration`) and placed by robot.toml's camera mount.
    #[default]
    Image,
    /// Point clouds (`sensors/depth/points`), placed by each cloud's own pose.
    Points,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MapConfig {
    /// Cell edge (0.025 m in the paper).
    pub cell_size_m: f64,
    /// Edge of the square map around the body.
    pub size_m: f64,
    /// Rate at which the map is published.
    pub publish_hz: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FusionConfig {
    /// Depth noise standard deviation at 1 m range.
    pub depth_sigma_at_1m_m: f64,
    /// Points whose Mahalanobis distance to the cell exceeds this are outliers.
    pub mahalanobis_gate: f64,
    /// Floor of a cell's variance, so that a cell never becomes immovable.
    pub min_variance_m2: f64,
    /// How long body poses are kept for interpolating a cloud's pose.
    pub pose_history_s: f64,
}

impl Validate for PerceptionConfig {
    fn validate(&self, p: &mut Problems) {
        let at = KeyPath::root().key("map");
        p.positive(at.key("cell_size_m"), self.map.cell_size_m);
        p.positive(at.key("size_m"), self.map.size_m);
        p.positive(at.key("publish_hz"), self.map.publish_hz);
        if self.map.cell_size_m > 0.0 && self.map.size_m < 2.0 * self.map.cell_size_m {
            p.push(at.key("size_m"), "the map must span at least two cells");
        }
        let at = KeyPath::root().key("fusion");
        p.positive(
            at.key("depth_sigma_at_1m_m"),
            self.fusion.depth_sigma_at_1m_m,
        );
        p.positive(at.key("mahalanobis_gate"), self.fusion.mahalanobis_gate);
        p.positive(at.key("min_variance_m2"), self.fusion.min_variance_m2);
        p.positive(at.key("pose_history_s"), self.fusion.pose_history_s);
    }
}
