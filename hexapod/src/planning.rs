//! `hexapod plan`: one step planned offline from a robot state over a terrain, with the map as
//! the perception would build it (or the true terrain, or a recorded map), the plan written as JSON, and optionally
//! the program as solved for other solvers to check.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use hexapod_model::config::ConfigSet;
use hexapod_model::messages::{self, ElevationMap, Message, RobotState};
use hexapod_model::RobotModel;
use hexapod_planner::program::solver::QpExport;
use hexapod_planner::{PlanError, Planner, ReferencePath, RobotSnapshot, TerrainMap};
use hexapod_sim::DepthCamera;
use hexapod_terrain::HeightField;
use serde_json::{json, Value};

use crate::mapping::{map_along, parse_point};

#[derive(Debug, clap::Args)]
pub struct PlanArgs {
    /// Terrain: an .asc file, or a generator name (flat, stairs, obstacles, rough, slope).
    #[arg(long)]
    pub terrain: String,
    /// Standing start X,Y,YAW (metres, metres, degrees) [default: 1 m in from the terrain's
    /// low-x edge, centred in y, facing +x].
    #[arg(long)]
    pub start: Option<String>,
    /// Plan from this robot state (a hexapod.RobotState as JSON) instead of a standing start.
    #[arg(long, conflicts_with = "start")]
    pub state: Option<PathBuf>,
    /// Walk towards X,Y [default: straight ahead].
    #[arg(long)]
    pub goal: Option<String>,
    /// Where to write the plan (a hexapod.StepPlan as JSON).
    #[arg(long, required_unless_present = "example_state")]
    pub out: Option<PathBuf>,
    /// Write the program as solved, in Clarabel's convention, as JSON.
    #[arg(long)]
    pub export_qp: Option<PathBuf>,
    /// Print the standing-start state as JSON (to edit and pass to --state) and exit.
    #[arg(long)]
    pub example_state: bool,
    /// Plan on the true terrain instead of the map the camera would build.
    #[arg(long, conflicts_with = "map")]
    pub true_map: bool,
    /// Plan on this map (an elevation map's JSON view, as `hexapod echo` prints it or a
    /// recording holds it) instead of the map the camera would build: with `--state`, a walk's
    /// step planned again from what its planner had.
    #[arg(long)]
    pub map: Option<PathBuf>,
}

/// The terrain named by `--terrain`.
pub fn terrain_from_arg(set: &ConfigSet, name: &str) -> Result<HeightField> {
    Ok(hexapod_terrain::named_or_file(
        name,
        set.sim.terrain.seed,
        &hexapod_terrain::AscLimits::configured(set.sim.terrain.max_cells),
    )?)
}

/// Plan one step; returns the JSON summary printed on stdout.
pub fn run(set: &ConfigSet, args: &PlanArgs) -> Result<Value> {
    let terrain = terrain_from_arg(set, &args.terrain)?;
    let model = RobotModel::from_config(&set.robot).context("robot model")?;
    let (x, y, yaw) = hexapod_sim::node::start_pose(args.start.as_deref(), &terrain)?;
    let cell = set.perception.map.cell_size_m;
    let size = set.perception.map.size_m;
    let truth = TerrainMap::from_height_field(&terrain, (x, y), size, cell)?;
    let robot = match &args.state {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read {}", path.display()))?;
            let state: RobotState = messages::decode_json(text.as_bytes())
                .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
            RobotSnapshot::from_state(&state)?
        }
        None => RobotSnapshot::standstill(&model, &truth, x, y, yaw, 0)?,
    };
    if args.example_state {
        let state = robot.to_state(&model)?;
        state.validate().map_err(anyhow::Error::msg)?;
        return Ok(serde_json::from_slice(&messages::encode_json(&state))?);
    }
    let p = robot.body.position();
    let heading = robot.body.orientation.yaw_rad;
    let map = if let Some(path) = &args.map {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        let message: ElevationMap = messages::decode_json(text.as_bytes())
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        TerrainMap::from_message(&message)
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?
    } else if args.true_map {
        TerrainMap::from_height_field(&terrain, (p.x, p.y), size, cell)?
    } else {
        // The camera as the robot walked in: 3 m of approach along its heading, at its height,
        // so the ground under it was seen on the way.
        let camera =
            DepthCamera::from_config(&set.sim.camera, &set.robot.camera, set.sim.terrain.seed);
        let ground = p.z - model.standstill_height_m();
        let from = (p.x - 3.0 * heading.cos(), p.y - 3.0 * heading.sin());
        let (mapper, _) = map_along(
            set,
            &terrain,
            &camera,
            model.standstill_height_m(),
            from,
            (p.x, p.y),
            30,
            Some(ground),
        )?;
        let map = &mapper.map;
        TerrainMap::from_cells(
            map.origin_m(),
            map.settings().cell_m,
            map.cells_per_side(),
            map.window_layers(),
        )?
    };
    let goal = args.goal.as_deref().map(parse_point).transpose()?;
    let path = ReferencePath::toward([p.x, p.y], heading, goal.map(|(x, y)| [x, y]));
    let mut planner = Planner::new(model, set.planner.clone());
    let started = Instant::now();
    let result = planner.plan_step(&robot, &map, &path);
    let plan_ms = started.elapsed().as_secs_f64() * 1e3;
    if let Some(qp) = &args.export_qp {
        let Some((assembled, solution)) = &planner.program.last else {
            bail!(
                "no program was built (the step failed before it: {:?})",
                result.err()
            );
        };
        let status = match (&result, solution) {
            (_, Some(s)) => s.status.clone(),
            (Err(e), None) => format!("failed: {e}"),
            (Ok(_), None) => "unknown".into(),
        };
        let export = QpExport::new(assembled, solution.as_ref(), &status);
        std::fs::write(qp, serde_json::to_vec_pretty(&export)?)
            .with_context(|| format!("cannot write {}", qp.display()))?;
    }
    let outcome = match result {
        Ok(o) => o,
        Err(e @ (PlanError::NoFoothold { .. } | PlanError::Exhausted(_))) => {
            if let PlanError::Exhausted(attempts) = &e {
                for a in attempts {
                    eprintln!("  {a}");
                }
            }
            bail!("no plan: {e}");
        }
        Err(e) => bail!("no plan: {e}"),
    };
    let plan = outcome.step_plan(robot.stamp_ns, 0, robot.step_index);
    plan.validate().map_err(anyhow::Error::msg)?;
    let out = args.out.as_ref().expect("clap requires --out");
    std::fs::write(out, messages::encode_json(&plan))
        .with_context(|| format!("cannot write {}", out.display()))?;
    let v = &outcome.validation;
    Ok(json!({
        "status": "planned",
        "step_index": robot.step_index,
        "swing_legs": plan.swing_legs,
        "length_m": outcome.length_m,
        "feet_after_m": plan.configurations[3].feet_m,
        "duration_s": outcome.trajectory.duration_s(),
        "min_stability_margin_m": v.min_stability_margin_m,
        "min_screw_slack_m": v.min_screw_slack_m,
        "max_screw_speed_m_s": v.max_screw_speed_m_s,
        "min_swing_clearance_m": v.min_swing_clearance_m,
        "min_leg_clearance_m": v.min_leg_clearance_m,
        "samples": v.samples,
        "failed_attempts": outcome.failed_attempts.iter().map(|a| a.to_string()).collect::<Vec<_>>(),
        "plan_ms": plan_ms,
        "qp_ms": outcome.solution.solve_time_s * 1e3,
        "qp_iterations": outcome.solution.iterations,
        "map": match (&args.map, args.true_map) {
            (Some(path), _) => path.display().to_string(),
            (None, true) => "true".into(),
            (None, false) => "perception".into(),
        },
    }))
}
