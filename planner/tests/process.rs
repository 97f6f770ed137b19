//! Cross-process: the `hexapod-planner` binary turns a robot state and an elevation map
//! published over Zenoh into a step plan, and answers a status query.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use hexapod_model::config::{load_file, RobotConfig};
use hexapod_model::keys::{Keys, Topic};
use hexapod_model::messages::{
    self, ElevationMap, Message, PlannerState, PlannerStatus, RobotState, StepPlan,
};
use hexapod_model::RobotModel;
use hexapod_node::hub::HubArgs;
use hexapod_node::testing::{shipped_config, KillOnDrop};
use hexapod_node::{decode_sample, MessagePublisher};
use hexapod_planner::{RobotSnapshot, TerrainMap};
use hexapod_terrain::{Generator, GeneratorParams};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_state_and_a_map_over_zenoh_come_back_as_a_step_plan() {
    let robot_id = format!("pp{}", std::process::id());
    let hub = HubArgs::loopback().open(&shipped_config()).await.unwrap();
    let endpoint = hub.endpoint().to_string();
    let session = hub.session;
    let _child = KillOnDrop(
        Command::new(env!("CARGO_BIN_EXE_hexapod-planner"))
            .args(["--config-dir", shipped_config().to_str().unwrap()])
            .args(["--connect", &endpoint])
            .args(["--robot-id", &robot_id, "--goal", "5,0"])
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap(),
    );
    let keys = Keys::new(&robot_id).unwrap();
    let plans = session
        .declare_subscriber(keys.topic(Topic::StepPlan))
        .await
        .unwrap();
    let maps = MessagePublisher::<ElevationMap>::declare(&session, keys.topic(Topic::ElevationMap))
        .await
        .unwrap();
    let states = MessagePublisher::<RobotState>::declare(&session, keys.topic(Topic::RobotState))
        .await
        .unwrap();

    let robot: RobotConfig = load_file(&shipped_config().join("robot.toml")).unwrap();
    let model = RobotModel::from_config(&robot).unwrap();
    let terrain = GeneratorParams {
        length_m: 6.0,
        start_m: 2.0,
        ..GeneratorParams::default()
    }
    .generate(Generator::Stairs)
    .unwrap();
    let map = TerrainMap::from_height_field(&terrain, (1.0, 0.0), 4.0, 0.025).unwrap();
    let state = RobotSnapshot::standstill(&model, &map, 1.0, 0.0, 0.0, 0)
        .unwrap()
        .to_state(&model)
        .unwrap();

    let started = Instant::now();
    let plan = loop {
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "no plan within 30 s"
        );
        // Puts are best effort: keep both coming until a plan arrives.
        maps.put(&map.to_message(1, 1)).await.unwrap();
        states.put(&state).await.unwrap();
        if let Ok(Ok(sample)) =
            tokio::time::timeout(Duration::from_millis(500), plans.recv_async()).await
        {
            break decode_sample::<StepPlan>(&sample).unwrap();
        }
    };
    plan.validate().unwrap();
    assert_eq!(plan.step_index, 0);
    assert_eq!(plan.swing_legs, [1, 3, 5]);
    // The plan starts from the state it was given.
    for (i, foot) in plan.configurations[0].feet_m.iter().enumerate() {
        let expected = state
            .body_pose
            .body_to_ground(&nalgebra::Vector3::from(state.feet_body_m[i]));
        assert!((nalgebra::Vector3::from(*foot) - expected).norm() < 1e-9);
    }
    assert!(plan.min_stability_margin_m >= 0.12);

    // The status, by query: planned, with the configuration.
    let replies = session.get(keys.topic(Topic::PlannerStatus)).await.unwrap();
    let reply = tokio::time::timeout(Duration::from_secs(5), replies.recv_async())
        .await
        .expect("a reply")
        .unwrap();
    let sample = reply.result().expect("a sample");
    let status: PlannerStatus = decode_sample(sample).unwrap();
    assert_eq!(status.state, PlannerState::Planned);
    assert_eq!(status.plan.as_ref().map(|p| p.step_index), Some(0));
    assert_eq!(status.config.step.period_s, 6.0);
    assert_eq!(status.goal_m, Some([5.0, 0.0]));
    let _ = messages::encode(&status);
    session.close().await.unwrap();
}
