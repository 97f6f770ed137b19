//! A standing start and its planned first step for the servo's tests and benchmarks, without the
//! planner: the shipped configuration and the plan in `fixtures/first_step_on_flat.json`, which
//! the planner's `servo_fixture` test keeps equal to what the planner plans now. Test support: it
//! panics on a configuration or fixture that does not load.

use std::path::Path;

use hexapod_model::config::{load_file, RobotConfig};
use hexapod_model::messages::{decode, Message, StepPlan};
use hexapod_model::{BodyPose, LegId, RobotKinematics, Screws};
use nalgebra::Vector3;

/// The robot standing 1 m into flat ground (z = 0) facing +x, and its plan for step 0.
pub struct FirstStep {
    pub robot: RobotConfig,
    pub kinematics: RobotKinematics,
    /// The body where the plan starts.
    pub body: BodyPose,
    /// The feet where the plan starts, ground frame.
    pub feet_m: [Vector3<f64>; 6],
    pub plan: StepPlan,
}

impl FirstStep {
    /// The workspace's shipped `config/robot.toml` and the fixture plan.
    pub fn shipped() -> Self {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
        let robot: RobotConfig = load_file(&dir.join("robot.toml")).expect("robot.toml");
        let kinematics = RobotKinematics::from_config(&robot);
        let plan: StepPlan = decode(
            include_bytes!("../fixtures/first_step_on_flat.json"),
            Some(StepPlan::SCHEMA),
        )
        .expect("fixtures/first_step_on_flat.json");
        let first = &plan.configurations[0];
        Self {
            body: BodyPose::new(Vector3::from(first.body_m), plan.start_orientation),
            feet_m: first.feet_m.map(Vector3::from),
            robot,
            kinematics,
            plan,
        }
    }

    /// The same start and plan moved by `(dx_m, dy_m)` over the flat ground.
    pub fn shifted(mut self, dx_m: f64, dy_m: f64) -> Self {
        let shift = |p: &mut [f64; 3]| {
            p[0] += dx_m;
            p[1] += dy_m;
        };
        for c in &mut self.plan.configurations {
            shift(&mut c.body_m);
            c.feet_m.iter_mut().for_each(shift);
        }
        let first = &self.plan.configurations[0];
        self.body = BodyPose::new(Vector3::from(first.body_m), self.plan.start_orientation);
        self.feet_m = first.feet_m.map(Vector3::from);
        self
    }

    /// The screw lengths of the standing start.
    pub fn screws(&self) -> Screws {
        std::array::from_fn(|i| {
            self.kinematics
                .screws_from_ground(LegId::from_index(i), &self.body, &self.feet_m[i])
                .expect("the standing start is reachable")
        })
    }
}
