//! Cross-process: six `simdrive` processes (one bus per leg) and `hexapod-servo` on the Zenoh
//! virtual bus; a plan published over Zenoh is executed and the robot state reports the step.
//!
//! Standalone drives have no ground: they are given a constant load, so each swing leg is
//! "loaded" as soon as its descent begins and stops there (the early-touchdown path). Tracking
//! and touchdown on real ground are tested in `step_on_drives.rs` and by the simulated robot.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use hexapod_model::config::ConfigSet;
use hexapod_model::keys::{Keys, Topic};
use hexapod_model::messages::{RobotState, ServoStatus, StepComplete, StepPhase, StepPlan};
use hexapod_node::hub::HubArgs;
use hexapod_node::testing::{shipped_config, KillOnDrop};
use hexapod_node::{decode_sample, MessagePublisher};
use hexapod_servo::testing::FirstStep;

/// The shipped configuration with a longer heartbeat time-out and a 250 Hz cycle: seven
/// processes share two cores on the test machine, and a scheduling hiccup must not read as a
/// lost drive here (heartbeat loss has its own tests, on vcan).
fn config_dir() -> PathBuf {
    static DIR: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    DIR.get_or_init(|| {
        let mut set = ConfigSet::load(&shipped_config()).unwrap();
        set.robot.drives.heartbeat_timeout_periods = 40;
        // And 250 Hz: six buses of 1 kHz traffic over the Zenoh virtual bus besides seven
        // processes do not fit two cores (a drive process stalled for 2 s once in CI).
        set.robot.drives.cycle_hz = 250.0;
        let dir =
            std::env::temp_dir().join(format!("hexapod-servo-process-{}", std::process::id()));
        set.write_to(&dir).unwrap();
        dir
    })
    .clone()
}

/// `simdrive` is built beside this package's binary by `cargo test --workspace`.
fn simdrive() -> PathBuf {
    let path = Path::new(env!("CARGO_BIN_EXE_hexapod-servo")).with_file_name("simdrive");
    assert!(
        path.exists(),
        "{} is missing: build the workspace",
        path.display()
    );
    path
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_plan_over_zenoh_is_executed_on_drives_in_other_processes() {
    let robot_id = format!("sv{}", std::process::id());
    let hub = HubArgs::loopback().open(&config_dir()).await.unwrap();
    let endpoint = hub.endpoint().to_string();
    let session = hub.session;
    let common = |cmd: &mut Command| {
        cmd.args(["--config-dir", config_dir().to_str().unwrap()])
            .args(["--connect", &endpoint])
            .args(["--robot-id", &robot_id, "--transport", "virtual"])
            .stdout(Stdio::null())
            .stderr(Stdio::null());
    };
    let mut children = Vec::new();
    for leg in 1..=6 {
        let mut cmd = Command::new(simdrive());
        common(&mut cmd);
        cmd.args(["--leg", &leg.to_string(), "--load-force-n", "600"]);
        children.push(KillOnDrop(cmd.spawn().unwrap()));
    }
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_hexapod-servo"));
    common(&mut cmd);
    cmd.stderr(Stdio::inherit());
    children.push(KillOnDrop(cmd.spawn().unwrap()));

    let keys = Keys::new(&robot_id).unwrap();
    let states = session
        .declare_subscriber(keys.topic(Topic::RobotState))
        .await
        .unwrap();
    let statuses = session
        .declare_subscriber(keys.topic(Topic::ServoStatus))
        .await
        .unwrap();
    let completions = session
        .declare_subscriber(keys.topic(Topic::StepComplete))
        .await
        .unwrap();
    let plans = MessagePublisher::<StepPlan>::declare(&session, keys.topic(Topic::StepPlan))
        .await
        .unwrap();

    // The plan of step 0 from the standing start the servo assumes (0, 0, facing +x).
    let mut plan = FirstStep::shipped().shifted(-1.0, 0.0).plan;
    plan.header.seq = 1;
    let duration: f64 = plan.segment_durations_s.iter().sum();

    let started = Instant::now();
    let mut moved = false;
    let last = loop {
        if started.elapsed() > Duration::from_secs(40 + duration as u64) {
            let fault = statuses
                .try_recv()
                .ok()
                .flatten()
                .and_then(|s| decode_sample::<ServoStatus>(&s).ok())
                .and_then(|s| s.fault);
            panic!("the step was not executed (servo fault: {fault:?})");
        }
        let Ok(Ok(sample)) =
            tokio::time::timeout(Duration::from_millis(500), states.recv_async()).await
        else {
            continue;
        };
        let state: RobotState = decode_sample(&sample).unwrap();
        if state.step_index == 0 && state.phase == StepPhase::Holding {
            // Puts are best effort: offer the plan until the servo takes it, stamped with the
            // state as a planner stamps it (the servo takes no plan older than
            // plan_max_age_s).
            plan.header.timestamp = state.header.timestamp;
            plans.put(&plan).await.unwrap();
        }
        moved |= state.phase == StepPhase::Moving;
        if state.step_index == 1 && state.phase == StepPhase::Holding {
            break state;
        }
    };
    assert!(moved, "never seen moving");
    let sample = tokio::time::timeout(Duration::from_secs(5), completions.recv_async())
        .await
        .expect("a step-complete event")
        .unwrap();
    let complete: StepComplete = decode_sample(&sample).unwrap();
    assert_eq!(complete.step_index, 0);
    // The touchdown screws, as the state reports them (the stance drives may settle a count or
    // two after).
    for (a, b) in complete
        .screws_m
        .iter()
        .flatten()
        .zip(last.screws_m.iter().flatten())
    {
        assert!((a - b).abs() < 1e-5, "{a} vs {b}");
    }
    assert_eq!(last.contacts, [true; 6]);
    // The swing feet moved forward by the step (body frame: relative to the moved body).
    // The newest status (one a second): the early ones predate the control loop.
    let mut status = None;
    let until = Instant::now() + Duration::from_millis(2500);
    while let Ok(Ok(sample)) = tokio::time::timeout_at(until.into(), statuses.recv_async()).await {
        status = Some(decode_sample::<ServoStatus>(&sample).unwrap());
    }
    let status = status.expect("a servo status");
    assert_eq!(status.can_transport, "virtual");
    assert_eq!(status.fault, None);
    assert!(status.cycle_time_p50_us > 0.0);
    drop(children);
    session.close().await.unwrap();
}
