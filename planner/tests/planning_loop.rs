//! The planner process's policy ([`PlanningLoop`]) without Zenoh: when it plans, what it
//! republishes, and what its status says.

use hexapod_model::messages::{
    Header, OperatorGoal, PlannerState, RobotState, ServoStatus, StepPhase, Time, GROUND_FRAME,
};
use hexapod_planner::process::PlanningLoop;
use hexapod_planner::testing::FlatStart;

/// The robot state's stamp: "now" for a plan made from it.
fn now_ns(state: &RobotState) -> u64 {
    state.header.timestamp.as_nanos()
}

fn setup() -> (
    PlanningLoop,
    RobotState,
    hexapod_model::messages::ElevationMap,
) {
    let start = FlatStart::shipped();
    let state = start.state.to_state(&start.model).unwrap();
    let planning = PlanningLoop::new(start.model, start.planner, Some([4.0, 0.0]));
    (planning, state, start.map.to_message(1, 1))
}

#[test]
fn it_plans_once_per_step_held_with_a_map_and_republishes_only_that_step() {
    let (mut planning, state, map) = setup();
    assert_eq!(planning.status().state, PlannerState::Waiting);
    // A state alone, or a map alone, plans nothing.
    planning.on_state(&state).unwrap();
    assert!(planning.plan().is_none(), "planned without a map");
    planning.on_map(&map).unwrap();
    let (layers, status) = planning.plan().expect("a state and a map make a plan");
    assert_eq!(status.state, PlannerState::Planned);
    let plan = layers.expect("the plan's layers").plan;
    assert_eq!(plan.step_index, 0);
    // The path runs from the first state to the goal.
    let path = format!("{:?}", planning.path().unwrap());
    assert!(path.contains("4.0"), "{path}");
    // The same step again, and new maps, plan nothing new: it is republished instead.
    planning.on_state(&state).unwrap();
    planning.on_map(&map).unwrap();
    assert!(planning.plan().is_none(), "planned the same step twice");
    assert_eq!(planning.republish(now_ns(&state)), Some(&plan));
    // Moving: nothing to republish, nothing to plan.
    let mut moving = state.clone();
    moving.phase = StepPhase::Moving;
    planning.on_state(&moving).unwrap();
    assert_eq!(planning.republish(now_ns(&state)), None);
    assert!(planning.plan().is_none());
    // Holding at the next step: a new plan, for that step.
    let mut next = state.clone();
    next.step_index = 1;
    planning.on_state(&next).unwrap();
    let (layers, _) = planning.plan().expect("the next step is planned");
    assert_eq!(layers.unwrap().plan.step_index, 1);
    assert!(planning
        .republish(now_ns(&state))
        .is_some_and(|p| p.step_index == 1));
}

#[test]
fn bad_maps_and_states_are_refused_and_counted() {
    let (mut planning, state, map) = setup();
    let mut bad_map = map.clone();
    bad_map.0.header.frame_id = "body".into();
    assert!(planning.on_map(&bad_map).is_err());
    let mut lifted = state.clone();
    lifted.contacts[2] = false;
    let refused = planning.on_state(&lifted).unwrap_err().to_string();
    assert!(
        refused.contains("leg 3") || refused.contains("contact"),
        "{refused}"
    );
    assert_eq!(planning.refused, 2);
    assert!(planning.plan().is_none());
}

fn goal(x: f64, y: f64, heading_rad: Option<f64>, stamp_s: u64) -> OperatorGoal {
    OperatorGoal {
        header: Header::new(Time::from_nanos(stamp_s * 1_000_000_000), 1, GROUND_FRAME),
        goal_m: [x, y],
        heading_rad,
        issued_by: "ops@laptop".into(),
    }
}

#[test]
fn an_operator_goal_is_followed_from_the_next_step_held_and_taken_once() {
    let (mut planning, state, map) = setup();
    planning.on_state(&state).unwrap();
    planning.on_map(&map).unwrap();
    let (layers, _) = planning.plan().unwrap();
    let first = layers.unwrap().plan;
    // A goal to the left, arriving heading +y: the path is drawn anew from where the robot
    // holds, its last half metre along the heading.
    let heading = std::f64::consts::FRAC_PI_2;
    assert!(planning.on_goal(&goal(4.0, 1.0, Some(heading), 10)));
    assert_eq!(planning.status().state, PlannerState::Waiting);
    assert_eq!(planning.status().goal_m, Some([4.0, 1.0]));
    assert_eq!(
        planning.republish(now_ns(&state)),
        None,
        "the old goal's plan is withdrawn"
    );
    planning.on_state(&state).unwrap();
    let path = format!("{:?}", planning.path().unwrap());
    assert!(
        path.contains("[4.0, 0.5]") && path.contains("[4.0, 1.0]"),
        "{path}"
    );
    let (layers, status) = planning.plan().expect("replanned toward the new goal");
    assert_eq!(status.state, PlannerState::Planned, "{}", status.message);
    let turned = layers.unwrap().plan;
    assert_eq!(turned.step_index, 0);
    assert_ne!(turned.configurations, first.configurations);
    // The same goal again (the servo's status carries it back), or an older one: nothing.
    assert!(!planning.on_goal(&goal(4.0, 1.0, Some(heading), 10)));
    assert!(!planning.on_goal(&goal(9.0, 9.0, None, 5)));
    assert_eq!(planning.status().goal_m, Some([4.0, 1.0]));
}

#[test]
fn a_restarted_planner_takes_up_the_operator_goal_from_the_servos_status() {
    let (mut planning, state, _) = setup();
    let mut status = ServoStatus {
        header: Header::new(Time::from_nanos(1), 1, GROUND_FRAME),
        cycle_hz: 1000.0,
        cycle_time_p50_us: 4.0,
        cycle_time_max_us: 9.0,
        run_cycle_time_us: Default::default(),
        deadline_misses: 0,
        can_transport: "virtual".into(),
        fault: None,
        paused: false,
        operator_ack: None,
        operator_goal: None,
        plans_received: 0,
        plans_refused: 0,
        plans_repeated: 0,
        peak_accel_lag_m: 0.0,
        plan_latency_p50_ms: 0.0,
        plan_latency_p99_ms: 0.0,
        plan_latencies: 0,
    };
    assert!(!planning.on_servo_status(&status), "no goal to take");
    assert_eq!(
        planning.status().goal_m,
        Some([4.0, 0.0]),
        "the command line's"
    );
    status.operator_goal = Some(goal(-2.0, 1.0, None, 20));
    assert!(planning.on_servo_status(&status));
    assert_eq!(planning.status().goal_m, Some([-2.0, 1.0]));
    planning.on_state(&state).unwrap();
    let path = format!("{:?}", planning.path().unwrap());
    assert!(path.contains("[-2.0, 1.0]"), "{path}");
    // Every later status carries the same goal: taken once.
    assert!(!planning.on_servo_status(&status));
}

#[test]
fn a_planner_awaiting_a_goal_stands_until_an_operator_gives_one() {
    let start = FlatStart::shipped();
    let state = start.state.to_state(&start.model).unwrap();
    let map = start.map.to_message(1, 1);
    let mut planning =
        PlanningLoop::new(start.model, start.planner, None).awaiting_an_operator_goal();
    planning.on_state(&state).unwrap();
    planning.on_map(&map).unwrap();
    assert!(planning.plan().is_none(), "walked off with no goal");
    assert!(planning.path().is_none());
    assert!(
        planning.status().message.contains("hexapod goal"),
        "{}",
        planning.status().message
    );
    assert!(planning.on_goal(&goal(2.0, 0.0, None, 3)));
    planning.on_state(&state).unwrap();
    let (layers, status) = planning.plan().expect("planned once a goal came");
    assert_eq!(status.state, PlannerState::Planned, "{}", status.message);
    assert_eq!(layers.unwrap().plan.step_index, 0);
}

#[test]
fn a_plan_held_half_as_long_as_the_servo_takes_is_made_again_from_the_present_state() {
    let (planning, state, map) = setup();
    let mut planning = planning.refreshing_plans_older_than(2.0);
    planning.on_state(&state).unwrap();
    planning.on_map(&map).unwrap();
    let (layers, _) = planning.plan().unwrap();
    let first = layers.unwrap().plan;
    let made_ns = now_ns(&state);
    // Republished while under a second old (half the servo's two)...
    assert_eq!(planning.republish(made_ns + 900_000_000), Some(&first));
    assert!(planning.plan().is_none());
    // ...and planned again from the latest state once over it.
    let mut later = state.clone();
    later.header.timestamp = Time::from_nanos(made_ns + 1_100_000_000);
    later.header.seq += 110;
    planning.on_state(&later).unwrap();
    assert_eq!(planning.republish(made_ns + 1_100_000_000), None);
    let (layers, status) = planning.plan().expect("planned again");
    assert_eq!(status.state, PlannerState::Planned);
    let again = layers.unwrap().plan;
    assert_eq!(again.step_index, first.step_index);
    assert_eq!(again.header.timestamp, later.header.timestamp);
    assert_eq!(
        again.configurations, first.configurations,
        "the same robot, the same plan"
    );
    assert_eq!(
        planning.republish(made_ns + 1_200_000_000),
        Some(&again),
        "the new plan is young"
    );
}
