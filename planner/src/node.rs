//! The `planner` process's I/O: the elevation map and the robot state in over Zenoh; the step
//! plan, the debug layers and the status out; the status and configuration answered to queries;
//! a liveliness token. The policy lives in [`PlanningLoop`], the planning in
//! [`crate::Planner`].

use std::time::Duration;

use anyhow::{Context, Result};
use hexapod_model::keys::{Process, Topic};
use hexapod_model::messages::{
    self, ElevationMap, OperatorGoal, PlannerStatus, RobotState, ServoStatus,
};
use hexapod_model::RobotModel;
use hexapod_node::clock::Clock;
use hexapod_node::{encoding_of, with_sample, Event, Node, ProcessArgs};
use tracing::{info, warn};

use crate::process::PlanningLoop;

/// Command-line arguments of the planner process.
#[derive(Debug, clap::Parser)]
#[command(
    name = "hexapod-planner",
    about = "Foothold selection and whole-body step planning"
)]
pub struct Args {
    #[command(flatten)]
    pub process: ProcessArgs,
    /// Walk to X,Y (ground frame, metres) [default: straight ahead from the first state].
    #[arg(long, value_parser = hexapod_node::process::parse_point)]
    pub goal: Option<[f64; 2]>,
    /// Without --goal, stand until an operator's goal arrives (`hexapod goal`) instead of
    /// walking straight ahead.
    #[arg(long, conflicts_with = "goal")]
    pub await_goal: bool,
}

#[derive(Debug, Clone, Copy)]
enum Input {
    Map,
    State,
    Status,
    Republish,
    Goal,
    ServoStatus,
}

/// Run until SIGINT or SIGTERM.
pub async fn run(args: Args) -> Result<()> {
    let mut node = Node::<Input>::init(&args.process, Process::Planner).await?;
    let model = RobotModel::from_config(&node.set.robot).context("robot model")?;
    let mut planning = PlanningLoop::new(model, node.set.planner.clone(), args.goal);
    if args.await_goal {
        planning = planning.awaiting_an_operator_goal();
    }
    planning = planning.refreshing_plans_older_than(node.set.robot.drives.plan_max_age_s);
    // The stamps' clock (simulated time in a simulation), for the plans' ages.
    let clock = Clock::of_sim(&node.set.sim);
    node.subscribe(Topic::ElevationMap, Input::Map).await?;
    node.subscribe(Topic::RobotState, Input::State).await?;
    node.answer(Topic::PlannerStatus, Input::Status).await?;
    node.subscribe(Topic::OperatorGoal, Input::Goal).await?;
    node.subscribe(Topic::ServoStatus, Input::ServoStatus)
        .await?;
    node.every(Duration::from_millis(500), Input::Republish);
    let plan_out = node.publisher(Topic::StepPlan).await?;
    let footholds_out = node.publisher(Topic::Footholds).await?;
    let profiles_out = node.publisher(Topic::TerrainProfiles).await?;
    let cost_map_out = node.publisher(Topic::CostMap).await?;
    let status_out = node
        .publisher::<PlannerStatus>(Topic::PlannerStatus)
        .await?;
    info!(
        map = %node.keys.topic(Topic::ElevationMap),
        state = %node.keys.topic(Topic::RobotState),
        plan = %node.keys.topic(Topic::StepPlan),
        "planner started"
    );
    loop {
        match node.next().await {
            Event::Sample(Input::Map, sample) => {
                if let Err(e) = with_sample(&sample, |m: ElevationMap| planning.on_map(&m)) {
                    warn!(count = planning.refused, "elevation map refused: {e}");
                }
            }
            Event::Sample(Input::State, sample) => {
                if let Err(e) = with_sample(&sample, |s: RobotState| planning.on_state(&s)) {
                    warn!(count = planning.refused, "robot state refused: {e}");
                }
            }
            Event::Sample(Input::Goal, sample) => {
                if let Err(e) = with_sample(&sample, |g: OperatorGoal| {
                    planning.on_goal(&g);
                    Ok::<_, std::convert::Infallible>(())
                }) {
                    planning.refused += 1;
                    warn!(count = planning.refused, "operator goal refused: {e}");
                }
            }
            Event::Sample(Input::ServoStatus, sample) => {
                if let Err(e) = with_sample(&sample, |s: ServoStatus| {
                    planning.on_servo_status(&s);
                    Ok::<_, std::convert::Infallible>(())
                }) {
                    warn!("servo status refused: {e}");
                }
            }
            Event::Query(_, query) => {
                let reply = query
                    .reply(
                        query.key_expr().clone(),
                        messages::encode(planning.status()),
                    )
                    .encoding(encoding_of::<PlannerStatus>())
                    .await;
                if let Err(e) = reply {
                    warn!("query reply failed: {e}");
                }
            }
            Event::Tick(_) => {
                if let Some(plan) = planning.republish(clock.now_ns()) {
                    plan_out.put(plan).await?;
                }
            }
            Event::Stop => break,
            Event::Sample(..) | Event::Local(()) => {}
        }
        if let Some((layers, status)) = tokio::task::block_in_place(|| planning.plan()) {
            if let Some(l) = layers {
                plan_out.put(&l.plan).await?;
                footholds_out.put(&l.footholds).await?;
                profiles_out.put(&l.profiles).await?;
                cost_map_out.put(&l.cost_map).await?;
            }
            status_out.put(status).await?;
        }
    }
    info!("planner stopping");
    node.close().await?;
    Ok(())
}
