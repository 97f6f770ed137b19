//! The `planner` process's I/O: the elevation map and the robot state in over Zenoh; the step
//! plan, the debug layers and the status out; the status and configuration answered to queries;
//! a liveliness token. All the planning lives in [`Planner`].
//!
//! A plan is made for step `k` when the robot state says it holds at step `k` with all six feet
//! down. It is published again every half second until the state moves on (Zenoh puts are best
//! effort), and a failed step is retried on each new map.

use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use hexapod_model::config::{ConfigArgs, ConfigSet};
use hexapod_model::keys::{Keys, Process, Topic};
use hexapod_model::messages::{
    self, CostMap, ElevationMap, Footholds, Message, PlannerState, PlannerStatus, RobotState,
    StepPhase, StepPlan, TerrainProfiles, Time,
};
use hexapod_model::RobotModel;
use hexapod_node::{declare_alive, decode_sample, encoding_of, JsonPublisher, SessionArgs};
use tracing::{debug, info, warn};

use crate::map::TerrainMap;
use crate::planner::{PlanError, Planner, RobotSnapshot};
use crate::search::ReferencePath;

/// Command-line arguments of the planner process.
#[derive(Debug, clap::Parser)]
#[command(
    name = "hexapod-planner",
    about = "Foothold selection and whole-body step planning"
)]
pub struct Args {
    #[command(flatten)]
    pub config: ConfigArgs,
    #[command(flatten)]
    pub session: SessionArgs,
    /// Robot id in the key expressions [default: robot.toml's id].
    #[arg(long)]
    pub robot_id: Option<String>,
    /// Walk to X,Y (ground frame, metres) [default: straight ahead from the first state].
    #[arg(long, value_parser = parse_point)]
    pub goal: Option<[f64; 2]>,
}

/// `X,Y` as two finite numbers.
pub fn parse_point(text: &str) -> std::result::Result<[f64; 2], String> {
    let (x, y) = text
        .split_once(',')
        .ok_or_else(|| format!("`{text}` is not X,Y"))?;
    let parse = |v: &str| {
        v.trim()
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("`{v}` is not a finite number"))
    };
    Ok([parse(x)?, parse(y)?])
}

/// The reference path from the robot's first pose: to the goal, or 1 km straight ahead.
pub fn reference_path(first: &RobotSnapshot, goal: Option<[f64; 2]>) -> ReferencePath {
    let p = first.body.position();
    let end = goal.unwrap_or_else(|| {
        let yaw = first.body.orientation.yaw_rad;
        [p.x + 1000.0 * yaw.cos(), p.y + 1000.0 * yaw.sin()]
    });
    ReferencePath::Waypoints {
        points_m: vec![[p.x, p.y], end],
    }
}

struct Publishers {
    plan: JsonPublisher<StepPlan>,
    footholds: JsonPublisher<Footholds>,
    profiles: JsonPublisher<TerrainProfiles>,
    cost_map: JsonPublisher<CostMap>,
    status: JsonPublisher<PlannerStatus>,
}

/// Run until SIGINT or SIGTERM.
pub async fn run(args: Args) -> Result<()> {
    let set = ConfigSet::load(&args.config.config_dir).map_err(anyhow::Error::new)?;
    let keys = Keys::new(args.robot_id.as_deref().unwrap_or(&set.robot.id))?;
    let model = RobotModel::from_config(&set.robot).context("robot model")?;
    let mut planner = Planner::new(model, set.planner.clone());
    let session = args.session.open(&set.dir).await?;
    info!(
        map = %keys.topic(Topic::ElevationMap),
        state = %keys.topic(Topic::RobotState),
        plan = %keys.topic(Topic::StepPlan),
        "planner started"
    );
    let _alive = declare_alive(&session, &keys, Process::Planner).await?;
    let zenoh_err = |e: zenoh::Error| anyhow::anyhow!("{e}");
    let maps = session
        .declare_subscriber(keys.topic(Topic::ElevationMap))
        .await
        .map_err(zenoh_err)?;
    let states = session
        .declare_subscriber(keys.topic(Topic::RobotState))
        .await
        .map_err(zenoh_err)?;
    let queries = session
        .declare_queryable(keys.topic(Topic::PlannerStatus))
        .await
        .map_err(zenoh_err)?;
    let out = Publishers {
        plan: JsonPublisher::declare(&session, keys.topic(Topic::StepPlan)).await?,
        footholds: JsonPublisher::declare(&session, keys.topic(Topic::Footholds)).await?,
        profiles: JsonPublisher::declare(&session, keys.topic(Topic::TerrainProfiles)).await?,
        cost_map: JsonPublisher::declare(&session, keys.topic(Topic::CostMap)).await?,
        status: JsonPublisher::declare(&session, keys.topic(Topic::PlannerStatus)).await?,
    };

    let mut map: Option<TerrainMap> = None;
    let mut robot: Option<RobotSnapshot> = None;
    let mut holding = false;
    let mut path: Option<ReferencePath> = None;
    let mut status = PlannerStatus {
        timestamp: Time::from_nanos(0),
        seq: 0,
        frame_id: "ground".into(),
        state: PlannerState::Waiting,
        step_index: 0,
        message: "waiting for a robot state and a map".into(),
        plan_ms: 0.0,
        qp_ms: 0.0,
        attempts: 0,
        goal_m: args.goal,
        plan: None,
        config: set.planner.clone(),
    };
    let (mut bad_maps, mut bad_states) = (0u64, 0u64);
    let mut republish = tokio::time::interval(Duration::from_millis(500));
    let mut terminate = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .context("SIGTERM handler")?;
    loop {
        let mut replan = false;
        tokio::select! {
            sample = maps.recv_async() => {
                let Ok(sample) = sample else { break };
                match decode_sample::<ElevationMap>(&sample)
                    .map_err(|e| e.to_string())
                    .and_then(|m| TerrainMap::from_message(&m).map_err(|e| e.to_string()))
                {
                    Ok(m) => {
                        map = Some(m);
                        // A failed step is retried on new terrain.
                        replan = status.state != PlannerState::Planned;
                    }
                    Err(e) => {
                        bad_maps += 1;
                        warn!(count = bad_maps, "elevation map refused: {e}");
                    }
                }
            }
            sample = states.recv_async() => {
                let Ok(sample) = sample else { break };
                match decode_sample::<RobotState>(&sample) {
                    Ok(state) => {
                        holding = state.phase == StepPhase::Holding;
                        let new_step = robot.as_ref().is_none_or(|r| r.step_index != state.step_index);
                        if holding {
                            match RobotSnapshot::from_state(&state) {
                                Ok(snapshot) => {
                                    path.get_or_insert_with(|| reference_path(&snapshot, args.goal));
                                    robot = Some(snapshot);
                                    replan = new_step || status.step_index != state.step_index
                                        || status.state == PlannerState::Waiting;
                                }
                                Err(e) => {
                                    bad_states += 1;
                                    warn!(count = bad_states, "cannot plan from this state: {e}");
                                }
                            }
                        }
                    }
                    Err(e) => {
                        bad_states += 1;
                        warn!(count = bad_states, "robot state refused: {e}");
                    }
                }
            }
            query = queries.recv_async() => {
                let Ok(query) = query else { break };
                let reply = query
                    .reply(query.key_expr().clone(), messages::encode(&status))
                    .encoding(encoding_of::<PlannerStatus>())
                    .await;
                if let Err(e) = reply {
                    warn!("query reply failed: {e}");
                }
            }
            _ = republish.tick() => {
                if holding && status.state == PlannerState::Planned {
                    if let (Some(plan), Some(r)) = (&status.plan, &robot) {
                        if plan.step_index == r.step_index {
                            out.plan.put(plan).await?;
                        }
                    }
                }
            }
            _ = tokio::signal::ctrl_c() => break,
            _ = terminate.recv() => break,
        }
        if !replan || !holding {
            continue;
        }
        let (Some(m), Some(r), Some(p)) = (&map, &robot, &path) else {
            continue;
        };
        let started = Instant::now();
        let result = tokio::task::block_in_place(|| planner.plan_step(r, m, p));
        let plan_ms = started.elapsed().as_secs_f64() * 1e3;
        status.seq += 1;
        status.timestamp = Time::from_nanos(r.stamp_ns);
        status.step_index = r.step_index;
        status.plan_ms = plan_ms;
        match result {
            Ok(outcome) => {
                let cost = planner.footstep_cost(m);
                let (plan, footholds, profiles, cost_map) =
                    outcome.messages(m, &cost, r.stamp_ns, status.seq, r.step_index);
                if let Err(e) = plan.validate() {
                    // Never publish what fails its own invariants.
                    status.state = PlannerState::Failed;
                    status.message = format!("plan failed its message checks: {e}");
                    warn!("{}", status.message);
                } else {
                    out.plan.put(&plan).await?;
                    out.footholds.put(&footholds).await?;
                    out.profiles.put(&profiles).await?;
                    out.cost_map.put(&cost_map).await?;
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
                    status.plan = Some(plan);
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
        out.status.put(&status).await?;
    }
    info!("planner stopping");
    session.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(())
}
