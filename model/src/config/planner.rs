//! `planner.toml`: foothold selection (section 3), terrain reference (4.1), the convex program
//! (4.2) and trajectories.

use serde::{Deserialize, Serialize};

use super::{KeyPath, Problems, Validate};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PlannerConfig {
    pub step: StepConfig,
    pub foothold: FootholdConfig,
    pub terrain_reference: TerrainReferenceConfig,
    pub program: ProgramConfig,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct StepConfig {
    /// Duration of one tripod step (6 s in the paper's field tests).
    pub period_s: f64,
    /// Nominal body displacement per step along the reference path.
    pub length_m: f64,
    /// Shortest step tried before reporting that no foothold exists.
    pub min_length_m: f64,
    /// How much shorter each retry is.
    pub length_decrement_m: f64,
    /// The goal counts as reached once the body is within this distance of the path's end
    /// (a tripod step moves the body by a step length at most, so it cannot land exactly there).
    pub goal_tolerance_m: f64,
    /// Most the body turns toward the path's heading in one step. A turn sweeps the feet and
    /// shins into ground the camera has not seen yet; turning a little per step lets it look
    /// there before the feet go (a whole 30 degree turn at once can put a foothold where the map
    /// stays unknown for as long as the robot stands still).
    pub max_turn_rad: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct FootholdConfig {
    /// F_threshold of eq. (10): the sum of squared elevation deviations in B_f.
    pub flatness_threshold_m2: f64,
    /// d_x of eq. (13).
    pub concavity_dx_m: f64,
    /// d_y of eq. (13).
    pub concavity_dy_m: f64,
    /// Cells whose map variance exceeds this are infeasible.
    pub max_cell_variance_m2: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TerrainReferenceConfig {
    /// Clearance m between the trapezoid and the swing-leg reference (Table II).
    pub clearance_m: f64,
    /// Spacing of the terrain profile samples along the advancing plane.
    pub profile_step_m: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ProgramConfig {
    /// D_stab of eq. (16).
    pub stability_margin_m: f64,
    /// Added to D_stab in the program (not in validation): a step executed with touchdown a
    /// few millimetres off its plan still ends above D_stab, so the next step can start.
    pub execution_margin_m: f64,
    /// omega_leg of eq. (22).
    pub omega_leg: f64,
    /// omega_body / omega_leg (10 in the paper).
    pub omega_body_ratio: f64,
    /// omega_fit / omega_leg: the weight of the end body's squared distance from the eq. (25)
    /// fit to its feet (0 is the paper's eq. 22 alone).
    pub omega_fit_ratio: f64,
    /// Kinematic margin kept inside WS_convex.
    pub workspace_margin_m: f64,
    /// Height of the shin point of the collision model above the foot tip.
    pub shin_point_height_m: f64,
}

impl Validate for PlannerConfig {
    fn validate(&self, p: &mut Problems) {
        let at = KeyPath::root().key("step");
        p.positive(at.key("period_s"), self.step.period_s);
        p.positive(at.key("length_m"), self.step.length_m);
        p.positive(at.key("min_length_m"), self.step.min_length_m);
        p.positive(at.key("length_decrement_m"), self.step.length_decrement_m);
        p.positive(at.key("goal_tolerance_m"), self.step.goal_tolerance_m);
        p.positive(at.key("max_turn_rad"), self.step.max_turn_rad);
        if self.step.min_length_m > self.step.length_m {
            p.push(
                at.key("min_length_m"),
                format!(
                    "must not exceed length_m ({} > {})",
                    self.step.min_length_m, self.step.length_m
                ),
            );
        }
        let at = KeyPath::root().key("foothold");
        p.positive(
            at.key("flatness_threshold_m2"),
            self.foothold.flatness_threshold_m2,
        );
        p.positive(at.key("concavity_dx_m"), self.foothold.concavity_dx_m);
        p.positive(at.key("concavity_dy_m"), self.foothold.concavity_dy_m);
        p.positive(
            at.key("max_cell_variance_m2"),
            self.foothold.max_cell_variance_m2,
        );
        let at = KeyPath::root().key("terrain_reference");
        p.non_negative(at.key("clearance_m"), self.terrain_reference.clearance_m);
        p.positive(
            at.key("profile_step_m"),
            self.terrain_reference.profile_step_m,
        );
        let at = KeyPath::root().key("program");
        p.non_negative(
            at.key("stability_margin_m"),
            self.program.stability_margin_m,
        );
        p.non_negative(
            at.key("execution_margin_m"),
            self.program.execution_margin_m,
        );
        p.positive(at.key("omega_leg"), self.program.omega_leg);
        p.positive(at.key("omega_body_ratio"), self.program.omega_body_ratio);
        p.non_negative(at.key("omega_fit_ratio"), self.program.omega_fit_ratio);
        p.non_negative(
            at.key("workspace_margin_m"),
            self.program.workspace_margin_m,
        );
        p.positive(
            at.key("shin_point_height_m"),
            self.program.shin_point_height_m,
        );
    }
}
