//! Interoperation with a CANopen stack written elsewhere, on vcan: the Python `canopen` package
//! as an independent CiA 402 master bringing up and commanding our simulated drive, and as an
//! independent slave (a LocalNode from our drive's EDS) brought up and commanded by our bridge.
//!
//! Run through `tests/vcan/run` (ignored by a plain `cargo test`).

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use hexapod_bridge::canopen::{sync_frame, NmtState, NodeId};
use hexapod_bridge::cia402::{controlword, State};
use hexapod_bridge::frame::CanFrame;
use hexapod_bridge::master::{command_frame, BringUp, DriveFeedback, DriveSetup, HeartbeatMonitor};
use hexapod_bridge::socketcan_transport::SocketCanTransport;
use hexapod_bridge::transport::CanTransport;
use hexapod_system_tests::{binary, shipped_config, Process, VcanEnv};
use nix::sys::signal::Signal;
use serde_json::Value;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn eds() -> PathBuf {
    repo().join("bridge/eds/hexapod-simdrive.eds")
}

fn plant_hz(env: &VcanEnv) -> String {
    format!("{}", env.cycle_hz.unwrap_or(1000.0))
}

#[test]
#[ignore = "needs vcan0..vcan5: run tests/vcan/run"]
fn python_canopen_as_master_brings_up_and_commands_our_drive() {
    let env = VcanEnv::get();
    let mut cmd = Command::new(binary("simdrive"));
    cmd.args(["--config-dir", shipped_config().to_str().unwrap()])
        .args([
            "--interface",
            "vcan0",
            "--nodes",
            "5",
            "--transport",
            "socketcan",
        ])
        .args(["--plant-hz", &plant_hz(&env)])
        .stdout(Stdio::null())
        .stderr(Stdio::null());
    let _drive = Process::spawn("simdrive", &mut cmd);
    std::thread::sleep(Duration::from_millis(500));
    let out = Command::new(&env.python)
        .arg(repo().join("tests/vcan/interop/master.py"))
        .args([
            "--interface",
            "vcan0",
            "--node",
            "5",
            "--move-counts",
            "2000",
        ])
        .arg("--eds")
        .arg(eds())
        .output()
        .expect("run the Python master");
    let stdout = String::from_utf8_lossy(&out.stdout);
    println!("{stdout}");
    let report: Value =
        serde_json::from_str(stdout.lines().last().unwrap_or("{}")).unwrap_or_else(|e| {
            panic!(
                "no report ({e}); stderr: {}",
                String::from_utf8_lossy(&out.stderr)
            )
        });
    assert_eq!(report.get("error"), None, "the master failed: {report}");
    assert!(out.status.success(), "{report}");
    // Identity and profile, as the EDS and CiA 402 give them.
    assert_eq!(report["device_type"], 0x0002_0192);
    assert_eq!(report["vendor_id"], 0);
    assert_eq!(report["supported_modes"], 0x80, "CSP only");
    // CiA 301 abort codes: write to a read-only object, an object that does not exist.
    assert_eq!(report["write_read_only_abort"], 0x0601_0002);
    assert_eq!(report["missing_object_abort"], 0x0602_0000);
    assert_eq!(report["mode_display"], 8, "Cyclic Synchronous Position");
    // The mapping canopen wrote, read back from our drive.
    assert_eq!(
        report["mapping_read_back"],
        serde_json::json!([
            0x6040_0010u32,
            0x607A_0020u32,
            0x6041_0010u32,
            0x6064_0020u32
        ])
    );
    assert_eq!(report["heartbeat_state"], "OPERATIONAL");
    assert_eq!(
        report["states"],
        serde_json::json!(["READY TO SWITCH ON", "SWITCHED ON", "OPERATION ENABLED"])
    );
    assert_eq!(report["final_counts"], report["target_counts"], "{report}");
    assert_eq!(report["disabled_state"], "SWITCH ON DISABLED");
}

/// Frames from `bus` until `window` has passed.
fn drain(bus: &mut SocketCanTransport, window: Duration) -> Vec<CanFrame> {
    let until = Instant::now() + window;
    let mut frames = Vec::new();
    loop {
        let left = until.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return frames;
        }
        match bus.recv(left) {
            Ok(Some(r)) => frames.push(r.frame),
            Ok(None) => return frames,
            Err(e) => panic!("vcan1: {e}"),
        }
    }
}

#[test]
#[ignore = "needs vcan0..vcan5: run tests/vcan/run"]
fn our_bridge_brings_up_and_commands_a_python_canopen_slave() {
    let env = VcanEnv::get();
    let node = NodeId::new(7).unwrap();
    let mut cmd = Command::new(&env.python);
    cmd.arg(repo().join("tests/vcan/interop/slave.py"))
        .args(["--interface", "vcan1", "--node", "7"])
        .arg("--eds")
        .arg(eds())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit());
    let mut slave = Process::spawn("slave.py", &mut cmd);
    let mut lines = BufReader::new(slave.stdout().expect("slave stdout")).lines();
    assert_eq!(
        lines.next().and_then(Result::ok).as_deref(),
        Some("ready"),
        "the slave did not start"
    );
    let mut bus = SocketCanTransport::open("vcan1").expect("vcan1");
    let start = Instant::now();
    let ms = || start.elapsed().as_millis() as u64;
    let setup = DriveSetup {
        node,
        heartbeat_ms: 100,
        master_heartbeat: None,
        limits_counts: [-100_000, 100_000],
        following_window_counts: 5_000,
    };
    // SDO round trips to a Python server (slower still in User-Mode Linux): a generous
    // time-out, which the bring-up enforces per transfer.
    let (mut bring_up, frames) = BringUp::start(vec![setup], ms(), 1_000, 10_000);
    for f in &frames {
        bus.send(f).unwrap();
    }
    let cycle = Duration::from_millis(10);
    let mut heartbeats = HeartbeatMonitor::default();
    heartbeats.watch(node, ms());
    while !bring_up.done() {
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "bring-up took over 30 s"
        );
        let received = drain(&mut bus, cycle);
        for f in &received {
            heartbeats.receive(f, ms());
        }
        let out = bring_up
            .poll(&received, ms())
            .unwrap_or_else(|e| panic!("bring-up: {e}"));
        for f in &out {
            bus.send(f).unwrap();
        }
    }
    let brought_up_s = start.elapsed().as_secs_f64();
    let mut feedback: DriveFeedback = *bring_up.feedback(node).expect("feedback");
    assert_eq!(feedback.state(), Some(State::OperationEnabled));
    let from = feedback.position_counts.expect("a position");
    // A ramp of 3000 counts over 1 s of cycles, then holding; the slave follows.
    let goal = from + 3000;
    for k in 0..200 {
        let target = from + (3000 * (k + 1) / 100).min(3000);
        bus.send(&command_frame(node, controlword::ENABLE_OPERATION, target))
            .unwrap();
        bus.send(&sync_frame()).unwrap();
        for f in drain(&mut bus, cycle) {
            feedback.update(node, &f);
            heartbeats.receive(&f, ms());
        }
        if k > 100 && feedback.position_counts == Some(goal) {
            break;
        }
    }
    assert_eq!(
        feedback.position_counts,
        Some(goal),
        "the slave did not follow"
    );
    assert_eq!(heartbeats.state(node), Some(NmtState::Operational));
    heartbeats
        .check(ms(), 3 * 100)
        .expect("the slave's heartbeat at the time we set");
    slave.signal(Signal::SIGTERM);
    let report: Value = serde_json::from_str(
        &lines
            .next()
            .and_then(Result::ok)
            .expect("the slave's report"),
    )
    .expect("JSON report");
    assert!(
        slave.wait(Duration::from_secs(5)).is_some(),
        "the slave did not exit"
    );
    println!("bring-up of the Python slave: {brought_up_s:.2} s; {report}");
    // NMT: enter pre-operational, then start.
    assert_eq!(report["nmt_commands"], serde_json::json!([0x80, 0x01]));
    assert_eq!(report["nmt_state"], "OPERATIONAL");
    // Our SDO configuration, as the slave's object dictionary holds it.
    assert_eq!(report["mode"], 8);
    assert_eq!(report["limits"], serde_json::json!([-100_000, 100_000]));
    assert_eq!(report["following_window"], 5_000);
    assert_eq!(report["heartbeat_ms"], 100);
    assert_eq!(
        report["rpdo1_mapping"],
        serde_json::json!([0x6040_0010u32, 0x607A_0020u32])
    );
    assert_eq!(
        report["tpdo1_mapping"],
        serde_json::json!([0x6064_0020u32, 0x6078_0010u32])
    );
    assert_eq!(report["tpdo2_mapping"], serde_json::json!([0x6041_0010u32]));
    // The CiA 402 sequence: shutdown, switch on, enable operation.
    assert_eq!(
        report["controlwords"],
        serde_json::json!([0x0006, 0x0007, 0x000F]),
        "{report}"
    );
    assert_eq!(report["state"], "OPERATION ENABLED");
    assert_eq!(report["position"], goal);
}
