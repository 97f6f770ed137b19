//! The `planner` process's policy without its I/O: when to plan (the robot holds at a new step
//! with six feet down, or a failed step meets new terrain), from which state along which
//! reference path, what to republish (the plan for the step the robot holds at, until it moves
//! on: Zenoh puts are best effort), and the status answered to queries. The node only decodes,
//! publishes and keeps time.

use hexapod_model::messages::{Header, GROUND_FRAME};
use std::time::Instant;

use hexapod_model::config::PlannerConfig;
use hexapod_model::messages::{
    CostMap, ElevationMap, Footholds, Message, OperatorGoal, PlannerState, PlannerStatus,
    RobotState, ServoStatus, StepPhase, StepPlan, TerrainProfiles, Time,
};
use hexapod_model::RobotModel;
use thiserror::Error;
use tracing::{debug, info, warn};

use crate::map::{MapError, TerrainMap};
use crate::planner::{PlanError, Planner, RobotSnapshot};
use crate::search::ReferencePath;

/// Why an input was not used.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum Refused {
    #[error(transparent)]
    Map(#[from] MapError),
    #[error("cannot plan from this state: {0}")]
    State(#[source] PlanError),
}

/// A plan and its debug layers, to publish.
#[derive(Debug, Clone)]
pub struct PlanLayers {
    pub plan: StepPlan,
    pub footholds: Footholds,
    pub profiles: TerrainProfiles,
    pub cost_map: CostMap,
}

/// The planning process's state.
pub struct PlanningLoop {
    planner: Planner,
    goal_m: Option<[f64; 2]>,
    /// The heading to arrive with, from an operator's goal.
    heading_rad: Option<f64>,
    /// The stamp of the operator goal followed: an older one (or the same, again) changes
    /// nothing.
    goal_stamp: Option<Time>,
    map: Option<TerrainMap>,
    robot: Option<RobotSnapshot>,
    holding: bool,
    path: Option<ReferencePath>,
    status: PlannerStatus,
    /// Whether the last input calls for a planning run.
    replan: bool,
    /// Plan nothing before an operator's goal (no walking straight ahead).
    await_goal: bool,
    /// The servo refuses a plan older than this (robot.toml's `plan_max_age_s`): one held for
    /// half of it is made again from the present state rather than republished.
    plan_max_age_s: Option<f64>,
    /// Maps and states refused so far.
    pub refused: u64,
}

impl PlanningLoop {
    /// Toward `goal_m`, or straight ahead from the first state.
    pub fn new(model: RobotModel, config: PlannerConfig, goal_m: Option<[f64; 2]>) -> Self {
        Self {
            planner: Planner::new(model, config.clone()),
            goal_m,
            heading_rad: None,
            goal_stamp: None,
            map: None,
            robot: None,
            holding: false,
            path: None,
            status: PlannerStatus {
                header: Header::new(Time::from_nanos(0), 0, GROUND_FRAME),
                state: PlannerState::Waiting,
                step_index: 0,
                message: "waiting for a robot state and a map".into(),
                plan_ms: 0.0,
                qp_ms: 0.0,
                attempts: 0,
                goal_m,
                plan: None,
                config,
            },
            replan: false,
            await_goal: false,
            plan_max_age_s: None,
            refused: 0,
        }
    }

    /// With no goal given, stand until an operator's: what a robot brought up (`hexapod up`)
    /// does, where walking straight ahead would surprise whoever stands in front of it.
    pub fn awaiting_an_operator_goal(mut self) -> Self {
        if self.goal_m.is_none() {
            self.await_goal = true;
            self.status.message = "waiting for an operator's goal (hexapod goal X,Y)".into();
        }
        self
    }

    /// Plans held longer than half of `max_age_s` (the servo's limit) are made again.
    pub fn refreshing_plans_older_than(mut self, max_age_s: f64) -> Self {
        self.plan_max_age_s = Some(max_age_s);
        self
    }

    /// The status, as answered to queries.
    pub fn status(&self) -> &PlannerStatus {
        &self.status
    }

    /// The reference path, once a first state has fixed it.
    pub fn path(&self) -> Option<&ReferencePath> {
        self.path.as_ref()
    }

    /// A new map. A failed step is retried on new terrain.
    pub fn on_map(&mut self, map: &ElevationMap) -> Result<(), Refused> {
        match TerrainMap::from_message(map) {
            Ok(m) => {
                self.map = Some(m);
                self.replan |= self.status.state != PlannerState::Planned;
                Ok(())
            }
            Err(e) => {
                self.refused += 1;
                Err(e.into())
            }
        }
    }

    /// A robot state. Holding at a step not planned yet (or with nothing planned) calls for a
    /// plan; the first state fixes the reference path.
    pub fn on_state(&mut self, state: &RobotState) -> Result<(), Refused> {
        self.holding = state.phase == StepPhase::Holding;
        if !self.holding {
            return Ok(());
        }
        let new_step = self
            .robot
            .as_ref()
            .is_none_or(|r| r.step_index != state.step_index);
        let snapshot = RobotSnapshot::from_state(state).map_err(|e| {
            self.refused += 1;
            Refused::State(e)
        })?;
        let (goal, heading) = (self.goal_m, self.heading_rad);
        if self.path.is_none() && (goal.is_some() || !self.await_goal) {
            let p = snapshot.body.position();
            let yaw = snapshot.body.orientation.yaw_rad;
            self.path = Some(match goal {
                Some(g) => ReferencePath::toward_heading([p.x, p.y], yaw, g, heading),
                None => ReferencePath::toward([p.x, p.y], yaw, None),
            });
        }
        self.robot = Some(snapshot);
        self.replan |= new_step
            || self.status.step_index != state.step_index
            || self.status.state == PlannerState::Waiting;
        Ok(())
    }

    /// An operator's goal, followed from the next step the robot holds at (the reference path
    /// is drawn anew from there). Taken once: an older or repeated one changes nothing, so
    /// the same goal coming back in the servo's status does not start the path again.
    /// Whether it was taken.
    pub fn on_goal(&mut self, goal: &OperatorGoal) -> bool {
        let stamp = goal.header.timestamp;
        if self.goal_stamp.is_some_and(|s| s >= stamp) {
            return false;
        }
        self.goal_stamp = Some(stamp);
        self.goal_m = Some(goal.goal_m);
        self.heading_rad = goal.heading_rad;
        self.path = None;
        self.status.goal_m = self.goal_m;
        self.status.state = PlannerState::Waiting;
        self.status.plan = None;
        self.status.message = format!(
            "new goal ({:.2}, {:.2}) from {}",
            goal.goal_m[0], goal.goal_m[1], goal.issued_by
        );
        self.replan = true;
        info!(goal_m = ?goal.goal_m, heading_rad = ?goal.heading_rad, issued_by = %goal.issued_by, "operator goal");
        true
    }

    /// The servo's status: its operator goal is the one to follow (a restarted planner learns
    /// it here).
    pub fn on_servo_status(&mut self, status: &ServoStatus) -> bool {
        status
            .operator_goal
            .as_ref()
            .is_some_and(|g| self.on_goal(g))
    }

    /// The plan to publish again at `now_ns`: the one for the step the robot holds at, unless
    /// it is half as old as the servo takes; then the step is planned again (by the next
    /// [`PlanningLoop::plan`]) from the present state, and nothing is republished.
    pub fn republish(&mut self, now_ns: u64) -> Option<&StepPlan> {
        let (plan, robot) = (self.status.plan.as_ref()?, self.robot.as_ref()?);
        if !(self.holding
            && self.status.state == PlannerState::Planned
            && plan.step_index == robot.step_index)
        {
            return None;
        }
        let age_s = now_ns.saturating_sub(plan.header.timestamp.as_nanos()) as f64 * 1e-9;
        if self.plan_max_age_s.is_some_and(|max_s| age_s > max_s / 2.0) {
            debug!(
                step = plan.step_index,
                age_s, "plan held long: planning it again"
            );
            self.replan = true;
            return None;
        }
        self.status.plan.as_ref()
    }

    /// Plan if the inputs so far call for it: `None` when they do not, else the layers to
    /// publish (when a plan was made) and then the status.
    pub fn plan(&mut self) -> Option<(Option<Box<PlanLayers>>, &PlannerStatus)> {
        if !std::mem::take(&mut self.replan) || !self.holding {
            return None;
        }
        let (Some(m), Some(r), Some(p)) = (&self.map, &self.robot, &self.path) else {
            return None;
        };
        let started = Instant::now();
        let result = self.planner.plan_step(r, m, p);
        let carved = self.planner.last_carved;
        if carved.lowered > 0 {
            // The map had the robot's own legs in it: worth knowing how often and how deep.
            info!(
                step = r.step_index,
                cells = carved.lowered,
                deepest_m = carved.deepest_m,
                "own legs carved out of the map"
            );
        }
        if carved.left > 0 {
            warn!(
                step = r.step_index,
                cells = carved.left,
                deepest_m = carved.deepest_left_m,
                "the map has ground inside the robot's own legs, deeper than its error: left in"
            );
        }
        let plan_ms = started.elapsed().as_secs_f64() * 1e3;
        let status = &mut self.status;
        status.header.seq += 1;
        status.header.timestamp = Time::from_nanos(r.stamp_ns);
        status.step_index = r.step_index;
        status.plan_ms = plan_ms;
        let mut layers = None;
        match result {
            Ok(outcome) => {
                let cost = self.planner.footstep_cost(m);
                let (plan, footholds, profiles, cost_map) =
                    outcome.messages(m, &cost, r.stamp_ns, status.header.seq, r.step_index);
                if let Err(e) = plan.validate() {
                    // Never publish what fails its own invariants.
                    status.state = PlannerState::Failed;
                    status.message = format!("plan failed its message checks: {e}");
                    status.plan = None;
                    warn!("{}", status.message);
                } else {
                    status.state = PlannerState::Planned;
                    status.qp_ms = outcome.solution.solve_time_s * 1e3;
                    status.attempts = outcome.failed_attempts.len() as u32 + 1;
                    let c = &outcome.trajectory.configurations;
                    debug!(
                        step = r.step_index,
                        swing = ?outcome.swing.map(|l| l.number()),
                        body_start_m = ?c[0].body_m.as_slice(),
                        body_end_m = ?c[3].body_m.as_slice(),
                        footholds_m = ?outcome.footholds_m.map(|f| [f.x, f.y, f.z]),
                        "plan"
                    );
                    for failure in &outcome.failed_attempts {
                        debug!(step = r.step_index, "attempt failed: {failure}");
                    }
                    if outcome.planned_margin_m < self.planner.program_settings.stability_margin_m {
                        warn!(
                            step = r.step_index,
                            planned_margin_m = outcome.planned_margin_m,
                            "planned at D_stab without the execution margin: the stance the feet \
                             landed on leaves no room for it"
                        );
                    }
                    status.message = format!(
                        "step {} of {:.2} m, margin {:.3} m, {:.1} s",
                        r.step_index,
                        outcome.length_m,
                        outcome.validation.min_stability_margin_m,
                        outcome.trajectory.duration_s()
                    );
                    info!(
                        step = r.step_index,
                        plan_ms,
                        qp_ms = status.qp_ms,
                        "{}",
                        status.message
                    );
                    status.plan = Some(plan.clone());
                    layers = Some(Box::new(PlanLayers {
                        plan,
                        footholds,
                        profiles,
                        cost_map,
                    }));
                }
            }
            Err(PlanError::GoalReached) => {
                status.state = PlannerState::GoalReached;
                status.message = "the goal is reached".into();
                status.plan = None;
                info!(step = r.step_index, "goal reached");
            }
            Err(e) => {
                status.state = PlannerState::Failed;
                status.message = e.to_string();
                status.plan = None;
                status.attempts = match &e {
                    PlanError::Exhausted(a) => a.len() as u32,
                    _ => 1,
                };
                warn!(step = r.step_index, plan_ms, "no plan: {e}");
                if let PlanError::Exhausted(attempts) = &e {
                    for failure in attempts {
                        debug!(step = r.step_index, "attempt failed: {failure}");
                    }
                }
                debug!(step = r.step_index, feet_m = ?r.feet_m, body = ?r.body, "robot state");
            }
        }
        Some((layers, &self.status))
    }
}
