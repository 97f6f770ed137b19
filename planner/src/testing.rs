//! A standing start shared by tests, benchmarks and examples across the workspace: the shipped
//! configuration, a robot standing at the RCMKM 1 m into flat ground facing +x, and the plan of
//! its first step. Test support: it panics on a configuration that does not load.

use std::path::Path;

use hexapod_model::config::{load_file, PlannerConfig, RobotConfig};
use hexapod_model::messages::StepPlan;
use hexapod_model::RobotModel;
use hexapod_terrain::{Generator, GeneratorParams, HeightField};

use crate::{Planner, ReferencePath, RobotSnapshot, TerrainMap};

/// The robot standing on flat ground and its plan for step 0.
pub struct FlatStart {
    pub robot: RobotConfig,
    pub planner: PlannerConfig,
    pub model: RobotModel,
    pub terrain: HeightField,
    /// The true map, 4 m around the robot at 2.5 cm.
    pub map: TerrainMap,
    pub state: RobotSnapshot,
    pub plan: StepPlan,
}

impl FlatStart {
    /// From the configuration in `dir` (robot.toml, planner.toml).
    pub fn from_config_dir(dir: &Path) -> Self {
        let robot: RobotConfig = load_file(&dir.join("robot.toml")).expect("robot.toml");
        let planner: PlannerConfig = load_file(&dir.join("planner.toml")).expect("planner.toml");
        let model = RobotModel::from_config(&robot).expect("robot model");
        let terrain = GeneratorParams::default()
            .generate(Generator::Flat)
            .expect("flat terrain");
        let map = TerrainMap::from_height_field(&terrain, (1.0, 0.0), 4.0, 0.025).expect("map");
        let state = RobotSnapshot::standstill(&model, &map, 1.0, 0.0, 0.0, 0).expect("standing");
        let plan = Planner::new(model.clone(), planner.clone())
            .plan_step(&state, &map, &ReferencePath::Heading { yaw_rad: 0.0 })
            .expect("the first step on flat ground")
            .step_plan(0, 0, 0);
        Self {
            robot,
            planner,
            model,
            terrain,
            map,
            state,
            plan,
        }
    }

    /// From the workspace's shipped `config/`.
    pub fn shipped() -> Self {
        Self::from_config_dir(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../config"))
    }
}
