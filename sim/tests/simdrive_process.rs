//! The `simdrive` binary on the Zenoh virtual bus, brought up by the bridge's master from another
//! process; and asked for SocketCAN where there is none, it says so instead of falling back.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use hexapod_bridge::canopen::NodeId;
use hexapod_bridge::master::{BringUp, DriveSetup};
use hexapod_bridge::transport::CanTransport;
use hexapod_model::keys::Keys;
use hexapod_node::hub::HubArgs;
use hexapod_node::testing::{shipped_config, KillOnDrop};
use hexapod_node::virtual_can::VirtualCanTransport;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_simdrive_process_is_brought_up_over_the_virtual_bus() {
    let robot_id = format!("sd{}", std::process::id());
    let hub = HubArgs::loopback().open(&shipped_config()).await.unwrap();
    let endpoint = hub.endpoint().to_string();
    let session = hub.session;
    let child = Command::new(env!("CARGO_BIN_EXE_simdrive"))
        .args(["--config-dir", shipped_config().to_str().unwrap()])
        .args(["--connect", &endpoint])
        .args([
            "--robot-id",
            &robot_id,
            "--leg",
            "2",
            "--transport",
            "virtual",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let _child = KillOnDrop(child);
    let keys = Keys::new(&robot_id).unwrap();
    tokio::task::spawn_blocking(move || {
        let mut bus = VirtualCanTransport::open(&session, &keys, "vcan1").unwrap();
        let setups: Vec<DriveSetup> = [1u8, 2, 3]
            .iter()
            .map(|n| DriveSetup {
                node: NodeId::new(*n).unwrap(),
                heartbeat_ms: 50,
                master_heartbeat: None,
                limits_counts: [0, i32::MAX],
                following_window_counts: 131_072,
            })
            .collect();
        // The drives may not be listening yet: start the bring-up again until it gets going.
        let started = Instant::now();
        let begin = || Instant::now().duration_since(started).as_millis() as u64;
        let (mut bring_up, mut out) = BringUp::start(setups.clone(), begin(), 200, 2000);
        loop {
            assert!(
                started.elapsed() < Duration::from_secs(20),
                "no bring-up in 20 s"
            );
            for f in &out {
                bus.send(f).unwrap();
            }
            let mut received = Vec::new();
            let cycle_end = Instant::now() + Duration::from_millis(2);
            while let Some(r) = bus
                .recv(cycle_end.saturating_duration_since(Instant::now()))
                .unwrap()
            {
                received.push(r.frame);
            }
            match bring_up.poll(&received, begin()) {
                Ok(frames) => out = frames,
                Err(e) => {
                    // Only the very first SDO may go unanswered, before the process is up.
                    assert!(started.elapsed() < Duration::from_secs(15), "{e}");
                    (bring_up, out) = BringUp::start(setups.clone(), begin(), 200, 2000);
                }
            }
            if bring_up.done() {
                break;
            }
        }
        for n in 1..=3 {
            let f = bring_up.feedback(NodeId::new(n).unwrap()).unwrap();
            assert_eq!(
                f.state(),
                Some(hexapod_bridge::cia402::State::OperationEnabled)
            );
            assert!(f.position_counts.unwrap() > 0);
        }
    })
    .await
    .unwrap();
}

#[test]
fn socketcan_asked_for_where_there_is_none_is_refused_by_name() {
    let out = Command::new(env!("CARGO_BIN_EXE_simdrive"))
        .args(["--config-dir", shipped_config().to_str().unwrap()])
        .args(["--interface", "nocan7", "--nodes", "1,2,3"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("CAN interface nocan7") && stderr.contains("--transport virtual"),
        "{stderr}"
    );
}
