//! The planner process's policy ([`PlanningLoop`]) without Zenoh: when it plans, what it
//! republishes, and what its status says.

use hexapod_model::messages::{PlannerState, RobotState, StepPhase};
use hexapod_planner::process::PlanningLoop;
use hexapod_planner::testing::FlatStart;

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
    assert_eq!(planning.republish(), Some(&plan));
    // Moving: nothing to republish, nothing to plan.
    let mut moving = state.clone();
    moving.phase = StepPhase::Moving;
    planning.on_state(&moving).unwrap();
    assert_eq!(planning.republish(), None);
    assert!(planning.plan().is_none());
    // Holding at the next step: a new plan, for that step.
    let mut next = state.clone();
    next.step_index = 1;
    planning.on_state(&next).unwrap();
    let (layers, _) = planning.plan().expect("the next step is planned");
    assert_eq!(layers.unwrap().plan.step_index, 1);
    assert!(planning.republish().is_some_and(|p| p.step_index == 1));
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
