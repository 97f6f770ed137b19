//! The planner alone over the suite's terrains (`hexapod_terrain::suite`) on their true maps,
//! each step starting where the last one's plan ended: no perception, no servo, no true robot
//! apart from the model. What fails here is the planner's own doing.

use std::path::Path;

use hexapod_model::config::{load_file, PlannerConfig, RobotConfig};
use hexapod_model::{BodyPose, RobotModel};
use hexapod_planner::{PlanError, Planner, ReferencePath, RobotSnapshot, TerrainMap};
use hexapod_terrain::suite::case;

/// Walk case `index` of suite seed `seed`: the body's distance to the goal after each step, or
/// why it stopped short.
fn walk_case(
    model: &RobotModel,
    config: &PlannerConfig,
    seed: u64,
    index: usize,
) -> Result<Vec<f64>, String> {
    let case = case(seed, index).unwrap();
    let name = format!("{index:02} {} ({})", case.family.name(), case.description);
    let mut planner = Planner::new(model.clone(), config.clone());
    let map_at =
        |x: f64, y: f64| TerrainMap::from_height_field(&case.terrain, (x, y), 4.0, 0.025).unwrap();
    let s = case.start;
    let mut robot =
        RobotSnapshot::standstill(model, &map_at(s.x_m, s.y_m), s.x_m, s.y_m, s.yaw_rad, 0)
            .map_err(|e| format!("{name}: no start: {e}"))?;
    let goal = [
        s.x_m + s.goal_distance_m * s.yaw_rad.cos(),
        s.y_m + s.goal_distance_m * s.yaw_rad.sin(),
    ];
    let path = ReferencePath::Waypoints {
        points_m: vec![[s.x_m, s.y_m], goal],
    };
    let d_stab_m = config.program.stability_margin_m;
    let mut to_goal_m = Vec::new();
    // The launcher's "no headway" (6 steps moving the body less than 2 cm), and a step limit
    // of three times the steps a 0.15 m stride would take.
    let limit = (3.0 * s.goal_distance_m / 0.15) as usize;
    for step in 0..limit {
        let p = robot.body.position();
        let outcome = match planner.plan_step(&robot, &map_at(p.x, p.y), &path) {
            Err(PlanError::GoalReached) => return Ok(to_goal_m),
            Err(e) => return Err(format!("{name}: step {step}: {e}")),
            Ok(outcome) => outcome,
        };
        let margin = outcome.validation.min_stability_margin_m;
        assert!(
            margin >= d_stab_m,
            "{name}: step {step} planned at {margin} m"
        );
        let end = outcome.trajectory.configurations[3];
        robot.feet_m = end.feet_m;
        robot.body = BodyPose::new(end.body_m, outcome.trajectory.end_orientation);
        robot.step_index += 1;
        to_goal_m.push((end.body_m.x - goal[0]).hypot(end.body_m.y - goal[1]));
        if let [.., before, _, _, _, _, _, now] = to_goal_m[..] {
            if before - now < 0.02 {
                return Err(format!(
                    "{name}: no headway: {now:.3} m from the goal after step {step}: {to_goal_m:.3?}"
                ));
            }
        }
    }
    Err(format!("{name}: {limit} steps: {to_goal_m:.3?}"))
}

fn shipped() -> (RobotModel, PlannerConfig) {
    let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../config"));
    let robot: RobotConfig = load_file(&dir.join("robot.toml")).unwrap();
    let planner: PlannerConfig = load_file(&dir.join("planner.toml")).unwrap();
    (RobotModel::from_config(&robot).unwrap(), planner)
}

#[test]
fn the_planner_alone_walks_two_of_each_suite_family_to_the_goal() {
    // Seed 1's cases 0-11. Case 10 (rough ground over 8.7 cm stairs) is the one eq. (22) alone
    // left 0.164 m from its goal for good, the body behind feet that had nowhere further to go.
    let (model, config) = shipped();
    for index in 0..12 {
        let to_goal_m = walk_case(&model, &config, 1, index).unwrap_or_else(|e| panic!("{e}"));
        assert!(to_goal_m.len() >= 6, "case {index}: {to_goal_m:?}");
    }
}

#[test]
fn without_the_fit_term_the_body_is_left_short_of_the_goal() {
    // The same case with omega_fit 0, the paper's eq. (22) alone: the failure the term mends.
    let (model, mut config) = shipped();
    config.program.omega_fit_ratio = 0.0;
    let error = walk_case(&model, &config, 1, 10).unwrap_err();
    assert!(error.contains("no headway"), "{error}");
}

/// The planner alone over seed 1's first 60 cases: how many reach the goal, and why the others
/// stop (`cargo test -p hexapod-planner --test suite_terrains -- --ignored --nocapture`; a few
/// minutes). 58 of 60 reach (the two others, 25 and 55, obstacle fields with no feasible
/// foothold within Table I's box for a leg), and no fewer may.
#[test]
#[ignore = "a few minutes: the full tally"]
fn the_planner_alone_over_sixty_suite_cases() {
    let (model, config) = shipped();
    let mut failures = Vec::new();
    for index in 0..60 {
        match walk_case(&model, &config, 1, index) {
            Ok(to_goal_m) => println!("{index:02}: reached in {} steps", to_goal_m.len()),
            Err(e) => {
                println!("{e}");
                failures.push(e);
            }
        }
    }
    println!("{} of 60 reached", 60 - failures.len());
    assert!(failures.len() <= 2, "{failures:#?}");
}
