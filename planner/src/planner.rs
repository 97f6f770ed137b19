//! One whole step, from the robot state and the map to a validated plan: foothold search with
//! retries (shorter steps, next-best footholds), the goal orientation, the terrain references,
//! the program, the trajectories and their validation. A failure says why and where; no plan is
//! returned unless every check passed.

use hexapod_model::config::PlannerConfig;
use hexapod_model::messages::{
    FeaturedConfiguration, LegFootholds, RobotState, StepPlan, Time, Trapezoid as TrapezoidMsg,
};
use hexapod_model::messages::{Header, Invalid, Message, GROUND_FRAME};
use hexapod_model::{BodyPose, KinematicsError, LegId, LegPart, RobotModel, YawPitchRoll};
use nalgebra::{Vector2, Vector3};
use thiserror::Error;

use crate::cost::FootstepCost;
use crate::map::{BallCarving, TerrainMap};
use crate::orientation::fit_rigid;
use crate::profile::{ProfileError, TerrainProfile, Trapezoid};
use crate::program::solver::{ProgramError, Solution, StepProgram};
use crate::program::{ProgramInput, ProgramSettings, SwingReference};
use crate::search::{search_box, search_centre, step_target, ReferencePath, SearchResult};
use crate::timing::segment_durations;
use crate::validate::{validate, ValidationError, ValidationReport, ValidationSettings};
use hexapod_model::trajectory::{Configuration, StepTrajectory};

/// The robot as the planner sees it at the start of a step: all six feet on the ground.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotSnapshot {
    pub stamp_ns: u64,
    pub body: BodyPose,
    /// Ground-frame foot positions, legs 1-6.
    pub feet_m: [Vector3<f64>; 6],
    pub step_index: u64,
}

impl RobotSnapshot {
    /// From a robot state message: validated, every foot in contact.
    pub fn from_state(state: &RobotState) -> Result<Self, PlanError> {
        state.validate().map_err(PlanError::InvalidState)?;
        if let Some(k) = state.contacts.iter().position(|c| !c) {
            return Err(PlanError::NotInContact { leg: k as u8 + 1 });
        }
        Ok(Self {
            stamp_ns: state.header.timestamp.as_nanos(),
            body: state.body_pose,
            feet_m: std::array::from_fn(|i| {
                state
                    .body_pose
                    .body_to_ground(&Vector3::from(state.feet_body_m[i]))
            }),
            step_index: state.step_index,
        })
    }

    /// The robot standing at its RCMKM footprint at `(x, y)` facing `yaw`, its feet dropped onto
    /// the mapped terrain and its body at the standstill height above their mean height.
    pub fn standstill(
        model: &RobotModel,
        map: &TerrainMap,
        x_m: f64,
        y_m: f64,
        yaw_rad: f64,
        step_index: u64,
    ) -> Result<Self, PlanError> {
        let level = BodyPose::new(
            Vector3::new(x_m, y_m, 0.0),
            YawPitchRoll::new(yaw_rad, 0.0, 0.0),
        );
        let mut feet_m = [Vector3::zeros(); 6];
        for leg in LegId::all() {
            let mut foot = level.body_to_ground(&model.rcmkm_body_m(leg));
            foot.z = map
                .height_at(foot.x, foot.y)
                .ok_or_else(|| PlanError::UnknownStance {
                    leg: leg.number(),
                    x_m: foot.x,
                    y_m: foot.y,
                })?;
            feet_m[leg.index()] = foot;
        }
        let mean_z = feet_m.iter().map(|f| f.z).sum::<f64>() / 6.0;
        let body = BodyPose::new(
            Vector3::new(x_m, y_m, mean_z + model.standstill_height_m()),
            YawPitchRoll::new(yaw_rad, 0.0, 0.0),
        );
        Ok(Self {
            stamp_ns: 0,
            body,
            feet_m,
            step_index,
        })
    }

    /// As a robot state message (feet in the body frame, screws from the inverse kinematics).
    pub fn to_state(&self, model: &RobotModel) -> Result<RobotState, PlanError> {
        let mut screws_m = [[0.0; 3]; 6];
        let mut feet_body_m = [[0.0; 3]; 6];
        for leg in LegId::all() {
            let i = leg.index();
            let body = self.body.ground_to_body(&self.feet_m[i]);
            feet_body_m[i] = [body.x, body.y, body.z];
            screws_m[i] = model.screws_from_body(leg, &body).map_err(|source| {
                PlanError::StanceKinematics {
                    leg: leg.number(),
                    source,
                }
            })?;
        }
        Ok(RobotState {
            header: Header::new(Time::from_nanos(self.stamp_ns), 0, GROUND_FRAME),
            screws_m,
            feet_body_m,
            contacts: [true; 6],
            body_pose: self.body,
            step_index: self.step_index,
            phase: hexapod_model::messages::StepPhase::Holding,
        })
    }

    /// The legs that swing in this step (tripods alternate with the step index).
    pub fn swing_legs(&self) -> [LegId; 3] {
        LegId::swinging_in_step(self.step_index)
    }

    pub fn stance_legs(&self) -> [LegId; 3] {
        LegId::standing_in_step(self.step_index)
    }
}

#[derive(Debug, Clone, PartialEq, Error)]
pub enum PlanError {
    #[error("robot state rejected: {0}")]
    InvalidState(#[source] Invalid),
    #[error("leg {leg} is not in contact: a step starts with all six feet down")]
    NotInContact { leg: u8 },
    #[error("leg {leg} would stand on unknown terrain at ({x_m:.3}, {y_m:.3})")]
    UnknownStance { leg: u8, x_m: f64, y_m: f64 },
    #[error("leg {leg}: {source}")]
    StanceKinematics {
        leg: u8,
        #[source]
        source: KinematicsError,
    },
    #[error("robot state is not finite")]
    NotFinite,
    #[error("the reference path is already at its end")]
    GoalReached,
    #[error("no feasible foothold for leg {leg} around ({x_m:.3}, {y_m:.3}) even at the shortest step {length_m:.2} m")]
    NoFoothold {
        leg: u8,
        x_m: f64,
        y_m: f64,
        length_m: f64,
    },
    #[error("no valid plan after {} attempts; last: {}", .0.len(), .0.last().map(|a| a.to_string()).unwrap_or_default())]
    Exhausted(Vec<AttemptFailure>),
}

/// How far (m) the solved body may stray horizontally from the RCMKM fit of the step's footholds
/// before the shin floors stop bounding the terrain under the shin (the validation still checks).
const SHIN_BODY_ALLOWANCE_M: f64 = 0.10;

/// Why one attempt (a step length and a choice of footholds) failed.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("step {length_m:.2} m, {choice}: {reason}")]
pub struct AttemptFailure {
    pub length_m: f64,
    pub choice: &'static str,
    pub reason: AttemptReason,
}

#[derive(Debug, Clone, PartialEq, Error)]
pub enum AttemptReason {
    #[error("no feasible foothold for leg {leg} around ({x_m:.3}, {y_m:.3})")]
    NoFoothold { leg: u8, x_m: f64, y_m: f64 },
    #[error("the goal orientation fit is degenerate")]
    Orientation,
    #[error("leg {leg}: {error}")]
    Terrain { leg: u8, error: ProfileError },
    #[error("leg {leg}: unknown terrain around ({x_m:.3}, {y_m:.3}) near its shin (foot at ({:.3}, {:.3}), hip over ({:.3}, {:.3}))", foot_m[0], foot_m[1], hip_m[0], hip_m[1])]
    ShinTerrain {
        leg: u8,
        x_m: f64,
        y_m: f64,
        foot_m: [f64; 2],
        hip_m: [f64; 2],
    },
    #[error(transparent)]
    Program(#[from] ProgramError),
    #[error("validation: {0}")]
    Validation(#[from] ValidationError),
}

/// A validated step plan and everything that went into it.
#[derive(Debug, Clone, PartialEq)]
pub struct StepOutcome {
    pub swing: [LegId; 3],
    pub length_m: f64,
    pub searches: [SearchResult; 3],
    pub footholds_m: [Vector3<f64>; 3],
    pub profiles: [TerrainProfile; 3],
    pub trapezoids: [Trapezoid; 3],
    pub solution: Solution,
    pub trajectory: StepTrajectory,
    pub validation: ValidationReport,
    /// Attempts that failed before this one.
    pub failed_attempts: Vec<AttemptFailure>,
    /// The stability margin the program planned the featured configurations at: D_stab and
    /// the execution margin, or D_stab alone when that left every attempt infeasible.
    pub planned_margin_m: f64,
}

/// The most a cell is lowered by the robot's own legs: the map's error (the paper's up to
/// 2 cm) and the state estimate's centimetre. A cell mapped deeper into a leg is not noise
/// (a riser the shin's side would be in, say) and stays.
pub const OWN_LEG_CARVE_MAX_M: f64 = 0.03;

/// The planner: model, settings and the persistent program.
pub struct Planner {
    pub model: RobotModel,
    pub config: PlannerConfig,
    pub program_settings: ProgramSettings,
    pub validation: ValidationSettings,
    pub program: StepProgram,
    /// The program input of the last attempt (for benchmarks and `--export-qp`).
    pub last_input: Option<ProgramInput>,
    /// What the last plan carved out of its map (see [`Planner::carve_own_legs`]).
    pub last_carved: BallCarving,
}

/// The shortest segment of a step.
const MIN_SEGMENT_S: f64 = 0.2;
/// Segment durations keep the screw rates this far inside their limits.
const RATE_SAFETY: f64 = 0.9;

impl Planner {
    pub fn new(model: RobotModel, config: PlannerConfig) -> Self {
        let p = &config.program;
        let shin_fraction = p.shin_point_height_m / model.rcmkm_leg_m.norm();
        let program_settings = ProgramSettings {
            stability_margin_m: p.stability_margin_m + p.execution_margin_m,
            omega_leg: p.omega_leg,
            omega_body: p.omega_leg * p.omega_body_ratio,
            omega_fit: p.omega_leg * p.omega_fit_ratio,
            workspace_margin_m: p.workspace_margin_m,
            shin_fraction,
            lift_reserve_m: config.terrain_reference.clearance_m,
        };
        let foot_radius_m = model.foot_tip_diameter_m / 2.0;
        let validation = ValidationSettings {
            dt_s: 0.001,
            stability_margin_m: p.stability_margin_m,
            foot_radius_m,
            // As the simulator checks the true leg.
            part_spacing_m: 0.02,
        };
        Self {
            model,
            config,
            program_settings,
            validation,
            program: StepProgram::new(),
            last_input: None,
            last_carved: BallCarving::default(),
        }
    }

    /// The footstep cost at a map's resolution.
    pub fn footstep_cost(&self, map: &TerrainMap) -> FootstepCost {
        let f = &self.config.foothold;
        FootstepCost::new(
            self.model.foot_tip_diameter_m,
            f.concavity_dx_m,
            f.concavity_dy_m,
            f.flatness_threshold_m2,
            f.max_cell_variance_m2,
            map.cell_m(),
        )
    }

    /// The step lengths tried, longest first.
    pub fn step_lengths(&self) -> Vec<f64> {
        let s = &self.config.step;
        let mut lengths = Vec::new();
        let mut l = s.length_m;
        while l >= s.min_length_m - 1e-9 {
            lengths.push(l);
            l -= s.length_decrement_m;
        }
        if lengths
            .last()
            .is_none_or(|last| (last - s.min_length_m).abs() > 1e-9)
        {
            lengths.push(s.min_length_m);
        }
        lengths
    }

    /// The map with the robot's own legs, as they stand now, carved out of it: every point of
    /// a leg's parts (the validation's, every `part_spacing_m`) is the centre of a ball of the
    /// shin's radius inside the part, and the cells under the balls are lowered to their
    /// undersides ([`TerrainMap::lower_cells_under_balls`]); `None` when none lies higher. The
    /// robot stands there, so the ground does not: a map a centimetre high beside a stance shin
    /// (depth noise fused near the leg, a hill's flank) otherwise fails every plan at its first
    /// sample, and the robot stands for good (the gated suite's rough hills at step 2: "t =
    /// 0.000 s: leg 4 shin 0.0154 m into the mapped terrain"). The cells beside the one under
    /// each point count too: a stance shin tilts as the body moves over its foot, and its
    /// lowest point crosses into them (the same walk, with only the cell under each point
    /// carved, failed "t = 2.132 s: leg 4 shin 0.0057 m into the mapped terrain" for good).
    /// Cells are lowered by the map's error at most ([`OWN_LEG_CARVE_MAX_M`]). A leg out of
    /// reach is left to the validation.
    pub fn carve_own_legs(
        &self,
        robot: &RobotSnapshot,
        map: &TerrainMap,
    ) -> (Option<TerrainMap>, BallCarving) {
        let mut centres = Vec::new();
        for leg in LegId::all() {
            let foot_body = robot.body.ground_to_body(&robot.feet_m[leg.index()]);
            let foot_leg = self.model.hip(leg).body_to_leg(&foot_body);
            let Ok(joints) = self.model.joint_points_body(leg, &foot_leg) else {
                continue;
            };
            let joints = joints.map(|p| robot.body.body_to_ground(&p));
            for part in LegPart::of_joints(&joints) {
                centres.extend(part.axis_points(self.validation.part_spacing_m));
            }
        }
        let mut carved = map.clone();
        let counts =
            carved.lower_cells_under_balls(centres, self.model.shin_radius_m, OWN_LEG_CARVE_MAX_M);
        ((counts.lowered > 0).then_some(carved), counts)
    }

    /// Plan the next step. The program plans D_stab plus the execution margin at the featured
    /// configurations; when that leaves every attempt infeasible, the attempts are made once
    /// more at D_stab itself (the 1 ms validation holds D_stab either way). The stance the
    /// robot stands on is where its feet landed, not where they were planned: a landing a few
    /// millimetres off can leave its triangle no point with the margin's extra centimetre, and
    /// the robot would stand there for good.
    pub fn plan_step(
        &mut self,
        robot: &RobotSnapshot,
        map: &TerrainMap,
        path: &ReferencePath,
    ) -> Result<StepOutcome, PlanError> {
        let (carved, counts) = self.carve_own_legs(robot, map);
        self.last_carved = counts;
        let map = carved.as_ref().unwrap_or(map);
        let failures = match self.plan_step_with_margin(robot, map, path) {
            Err(PlanError::Exhausted(failures))
                if failures.iter().any(|f| {
                    matches!(
                        f.reason,
                        AttemptReason::Program(ProgramError::Infeasible { .. })
                    )
                }) =>
            {
                failures
            }
            other => return other,
        };
        let planned_margin_m = self.program_settings.stability_margin_m;
        self.program_settings.stability_margin_m = self.config.program.stability_margin_m;
        let result = self.plan_step_with_margin(robot, map, path);
        self.program_settings.stability_margin_m = planned_margin_m;
        match result {
            Ok(mut outcome) => {
                let mut all = failures;
                all.append(&mut outcome.failed_attempts);
                outcome.failed_attempts = all;
                Ok(outcome)
            }
            Err(PlanError::Exhausted(mut more)) => {
                let mut all = failures;
                all.append(&mut more);
                Err(PlanError::Exhausted(all))
            }
            Err(e) => Err(e),
        }
    }

    fn plan_step_with_margin(
        &mut self,
        robot: &RobotSnapshot,
        map: &TerrainMap,
        path: &ReferencePath,
    ) -> Result<StepOutcome, PlanError> {
        if !robot.body.is_finite()
            || robot
                .feet_m
                .iter()
                .any(|f| !f.iter().all(|v| v.is_finite()))
        {
            return Err(PlanError::NotFinite);
        }
        let cost = self.footstep_cost(map);
        let swing = robot.swing_legs();
        let mut failures = Vec::new();
        let mut last_no_foothold = None;
        let body = robot.body.position();
        if path.remaining_m([body.x, body.y]) <= self.config.step.goal_tolerance_m {
            return Err(PlanError::GoalReached);
        }
        for length in self.step_lengths() {
            let target = step_target(&robot.body, path, length, self.config.step.max_turn_rad);
            let end_pose = target.end_pose;
            let searches: [SearchResult; 3] = swing.map(|leg| {
                let centre = search_centre(&self.model, leg, &target);
                search_box(map, &cost, &centre)
            });
            if let Some(k) = (0..3).find(|&k| searches[k].candidates.is_empty()) {
                let c = searches[k].centre_m;
                last_no_foothold = Some((swing[k].number(), c.x, c.y, length));
                failures.push(AttemptFailure {
                    length_m: length,
                    choice: "best footholds",
                    reason: AttemptReason::NoFoothold {
                        leg: swing[k].number(),
                        x_m: c.x,
                        y_m: c.y,
                    },
                });
                continue;
            }
            for choice in [0usize, 1] {
                let footholds: [Vector3<f64>; 3] = std::array::from_fn(|k| {
                    let c = &searches[k].candidates;
                    c[choice.min(c.len() - 1)].position_m
                });
                if choice == 1 && (0..3).all(|k| searches[k].candidates.len() < 2) {
                    break;
                }
                let label = if choice == 0 {
                    "best footholds"
                } else {
                    "next-best footholds"
                };
                match self.attempt(robot, map, swing, footholds, end_pose.orientation.yaw_rad) {
                    Ok(mut outcome) => {
                        outcome.searches = searches;
                        outcome.length_m = length;
                        outcome.failed_attempts = failures;
                        return Ok(outcome);
                    }
                    Err(reason) => failures.push(AttemptFailure {
                        length_m: length,
                        choice: label,
                        reason,
                    }),
                }
            }
        }
        if failures
            .iter()
            .all(|f| matches!(f.reason, AttemptReason::NoFoothold { .. }))
        {
            if let Some((leg, x_m, y_m, length_m)) = last_no_foothold {
                return Err(PlanError::NoFoothold {
                    leg,
                    x_m,
                    y_m,
                    length_m,
                });
            }
        }
        Err(PlanError::Exhausted(failures))
    }

    /// One attempt with chosen footholds.
    fn attempt(
        &mut self,
        robot: &RobotSnapshot,
        map: &TerrainMap,
        swing: [LegId; 3],
        footholds: [Vector3<f64>; 3],
        heading_rad: f64,
    ) -> Result<StepOutcome, AttemptReason> {
        let model = &self.model;
        let stance = robot.stance_legs();
        // Goal orientation (eqs. 25-27): RCMKM footprint onto the feet after the step.
        let mut after = robot.feet_m;
        for (k, leg) in swing.iter().enumerate() {
            after[leg.index()] = footholds[k];
        }
        let body_points: Vec<Vector3<f64>> = LegId::all().map(|l| model.rcmkm_body_m(l)).collect();
        let (rotation, fitted_body_m) =
            fit_rigid(&body_points, &after, &[1.0; 6]).ok_or(AttemptReason::Orientation)?;
        let end_orientation = YawPitchRoll::from_rotation(&rotation);
        let start_orientation = robot.body.orientation;

        // Terrain references of the swing legs (section 4.1).
        let tr = &self.config.terrain_reference;
        let foot_radius = model.foot_tip_diameter_m / 2.0;
        let mut profiles = Vec::with_capacity(3);
        let mut trapezoids = Vec::with_capacity(3);
        let mut references = Vec::with_capacity(3);
        for (k, leg) in swing.iter().enumerate() {
            let profile = TerrainProfile::sample(
                map,
                &robot.feet_m[leg.index()],
                &footholds[k],
                tr.profile_step_m,
                foot_radius + map.cell_m(),
                foot_radius,
                heading_rad,
            )
            .map_err(|error| AttemptReason::Terrain {
                leg: leg.number(),
                error,
            })?;
            let trapezoid = Trapezoid::envelope(&profile, tr.clearance_m);
            references.push(SwingReference {
                start_m: profile.start_m,
                direction: profile.direction,
                length_m: profile.length_m,
                regions: trapezoid.swing_regions(tr.clearance_m),
            });
            profiles.push(profile);
            trapezoids.push(trapezoid);
        }
        // Shin floors: the highest terrain the shin point can be over, plus the clearance. The
        // shin point is the shin fraction of the way from the foot to the hip, so it lies over
        // the hull of the foot's path and the shin points with the hip where it is now and where
        // the RCMKM fit puts it after the step, widened by the shin's radius and by how far the
        // solved body may stray from that fit. Terrain outward of the foot, where the shin never
        // goes, does not count. The 1 ms validation checks the shin itself afterwards.
        let lambda = self.program_settings.shin_fraction;
        let widening_m = model.shin_radius_m + lambda * SHIN_BODY_ALLOWANCE_M;
        let mut shin_floor_m = [0.0; 6];
        for leg in LegId::all() {
            let hip_body = model.hip(leg).position_m;
            let hip_now = robot.body.body_to_ground(&hip_body).xy();
            let hip_after = (rotation * hip_body + fitted_body_m).xy();
            let start = robot.feet_m[leg.index()].xy();
            let end = match swing.iter().position(|l| *l == leg) {
                Some(k) => footholds[k].xy(),
                None => start,
            };
            let shin_over = |foot: Vector2<f64>, hip: Vector2<f64>| foot + (hip - foot) * lambda;
            let region = [
                start,
                end,
                shin_over(start, hip_now),
                shin_over(end, hip_now),
                shin_over(start, hip_after),
                shin_over(end, hip_after),
            ];
            let floor = map
                .max_height_near_hull(&region, widening_m)
                .map_err(|(x_m, y_m)| AttemptReason::ShinTerrain {
                    leg: leg.number(),
                    x_m,
                    y_m,
                    foot_m: start.into(),
                    hip_m: hip_now.into(),
                })?;
            shin_floor_m[leg.index()] = floor + tr.clearance_m;
        }

        let input = ProgramInput {
            swing,
            stance,
            body_start_m: robot.body.position(),
            feet_start_m: robot.feet_m,
            footholds_m: footholds,
            start_orientation,
            end_orientation,
            swing_references: [references[0], references[1], references[2]],
            shin_floor_m,
            fitted_body_m,
        };
        let solution = self.program.solve(&input, model, &self.program_settings);
        self.last_input = Some(input.clone());
        let solution = solution?;
        let configurations = input
            .configurations(&solution.x)
            .map(|(body_m, feet_m)| Configuration { body_m, feet_m });
        let durations_s = segment_durations(
            model,
            &configurations,
            &start_orientation,
            &end_orientation,
            self.config.step.period_s,
            MIN_SEGMENT_S,
            RATE_SAFETY,
        );
        let trajectory = StepTrajectory {
            configurations,
            start_orientation,
            end_orientation,
            durations_s,
        };
        let profiles: [TerrainProfile; 3] = profiles.try_into().expect("one per swing leg");
        let swing_profiles: Vec<(LegId, &TerrainProfile)> =
            swing.iter().copied().zip(profiles.iter()).collect();
        let validation = validate(&trajectory, &swing_profiles, model, map, &self.validation)?;
        Ok(StepOutcome {
            swing,
            length_m: 0.0,
            searches: std::array::from_fn(|k| SearchResult {
                centre_m: footholds[k],
                candidates: Vec::new(),
            }),
            footholds_m: footholds,
            profiles,
            trapezoids: [trapezoids[0], trapezoids[1], trapezoids[2]],
            solution,
            trajectory,
            validation,
            failed_attempts: Vec::new(),
            planned_margin_m: self.program_settings.stability_margin_m,
        })
    }
}

impl StepOutcome {
    /// The plan message.
    pub fn step_plan(&self, stamp_ns: u64, seq: u64, step_index: u64) -> StepPlan {
        let t = &self.trajectory;
        let v = |p: &Vector3<f64>| [p.x, p.y, p.z];
        StepPlan {
            header: Header::new(Time::from_nanos(stamp_ns), seq, GROUND_FRAME),
            step_index,
            swing_legs: self.swing.map(|l| l.number()),
            start_orientation: t.start_orientation,
            end_orientation: t.end_orientation,
            configurations: t.configurations.map(|c| FeaturedConfiguration {
                body_m: v(&c.body_m),
                feet_m: c.feet_m.map(|f| v(&f)),
            }),
            segment_durations_s: t.durations_s,
            min_stability_margin_m: self.validation.min_stability_margin_m,
        }
    }

    /// Search centres, feasible candidates and the chosen footholds, per swing leg.
    pub fn foothold_report(&self) -> Vec<LegFootholds> {
        (0..3)
            .map(|k| {
                let s = &self.searches[k];
                LegFootholds {
                    leg: self.swing[k].number(),
                    search_centre_m: [s.centre_m.x, s.centre_m.y, s.centre_m.z],
                    candidates_m: s
                        .candidates
                        .iter()
                        .map(|c| [c.position_m.x, c.position_m.y, c.position_m.z])
                        .collect(),
                    candidate_costs: s.candidates.iter().map(|c| c.cost).collect(),
                    chosen_m: [
                        self.footholds_m[k].x,
                        self.footholds_m[k].y,
                        self.footholds_m[k].z,
                    ],
                }
            })
            .collect()
    }

    /// The Table II parameters and profiles, per swing leg.
    pub fn trapezoid_report(&self) -> Vec<TrapezoidMsg> {
        (0..3)
            .map(|k| {
                let t = &self.trapezoids[k];
                TrapezoidMsg {
                    leg: self.swing[k].number(),
                    k1: t.k1,
                    k2: t.k2,
                    h1_m: t.h1_m,
                    h2_m: t.h2_m,
                    clearance_m: t.clearance_m,
                    profile_m: self.profiles[k].samples.clone(),
                }
            })
            .collect()
    }
}
