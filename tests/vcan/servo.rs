//! On the kernel's SocketCAN (vcan0..vcan5, one bus per leg): six `simdrive` processes and
//! `hexapod-servo`, with the bus captured by can-utils `candump` and every claim checked on the
//! captured frames: bring-up from NMT to Operation enabled on all 18 drives, a planned step
//! tracked, COB-IDs, rates and payloads, the bus load against the computed figure, quick stop on
//! an EMCY and on a lost heartbeat, and no out-of-bounds target ever on the bus.
//!
//! Run through `tests/vcan/run` (ignored by a plain `cargo test`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use hexapod_bridge::busload::{bus_loads, frame_bits, DriveTraffic};
use hexapod_bridge::canopen::NodeId;
use hexapod_bridge::cia402::controlword;
use hexapod_bridge::master::DriveSetup;
use hexapod_bridge::socketcan_transport::SocketCanTransport;
use hexapod_bridge::transport::CanTransport;
use hexapod_model::config::{load_file, RobotConfig};
use hexapod_model::keys::{Keys, Topic};
use hexapod_model::messages::{RobotState, ServoStatus, StepPhase, StepPlan, Time};
use hexapod_node::hub::HubArgs;
use hexapod_node::{decode_sample, MessagePublisher};
use hexapod_system_tests::{
    binary, first_step_plan, patched_config, Capture, LoggedFrame, Process, VcanEnv,
};
use nix::sys::signal::Signal;
use zenoh::handlers::{RingChannel, RingChannelHandler};
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;

const INTERFACES: [&str; 6] = ["vcan0", "vcan1", "vcan2", "vcan3", "vcan4", "vcan5"];

/// Every drive's boot-up (NMT 0x700 + node id, one byte 0x00) on its leg's bus. The drives
/// are powered before the master, as on the robot: the servo starts once all have booted.
/// (Starting the six debug `simdrive`s through User-Mode Linux's hostfs on a cold page cache
/// took 3-6 s, at times past the servo's 10 s boot wait, which belongs to real drives.)
struct BootUps {
    buses: Vec<(SocketCanTransport, Vec<u8>)>,
}

impl BootUps {
    /// Listening on every leg's bus, before the drives start.
    fn listen(robot: &RobotConfig) -> Self {
        let buses = robot
            .legs
            .iter()
            .map(|leg| {
                let bus = SocketCanTransport::open(&leg.can_interface)
                    .unwrap_or_else(|e| panic!("listening for boot-ups: {e}"));
                (bus, leg.node_ids.to_vec())
            })
            .collect();
        Self { buses }
    }

    /// Until every drive has booted, or panic naming those that have not.
    fn wait(mut self, timeout: Duration) {
        let until = Instant::now() + timeout;
        while Instant::now() < until {
            for (bus, waiting) in &mut self.buses {
                while let Ok(Some(r)) = bus.recv(Duration::from_millis(5)) {
                    let (id, data) = (r.frame.id(), r.frame.data());
                    if (0x701..=0x77F).contains(&id) && data == [0x00] {
                        waiting.retain(|n| u16::from(*n) != id - 0x700);
                    }
                }
            }
            if self.buses.iter().all(|(_, waiting)| waiting.is_empty()) {
                return;
            }
        }
        let missing: Vec<String> = self
            .buses
            .iter()
            .filter(|(_, waiting)| !waiting.is_empty())
            .map(|(bus, waiting)| format!("{}: nodes {waiting:?}", bus.interface()))
            .collect();
        panic!("no boot-up within {timeout:?} from {}", missing.join(", "));
    }
}

/// The stack on vcan: drives per leg, the servo, and a Zenoh session watching it.
struct Stack {
    drives: Vec<Process>,
    servo: Process,
    robot: RobotConfig,
    config_dir: PathBuf,
    session: zenoh::Session,
    states: Subscriber<RingChannelHandler<Sample>>,
    statuses: Subscriber<RingChannelHandler<Sample>>,
    plans: MessagePublisher<StepPlan>,
    cycle_hz: f64,
}

impl Stack {
    async fn start(tag: &str, env: &VcanEnv) -> Self {
        let rate = env.cycle_hz.map(|hz| format!("cycle_hz = {hz:.1}"));
        let heartbeat = env.heartbeat_ms.map(|ms| format!("heartbeat_ms = {ms}"));
        let sdo_timeout = env
            .sdo_timeout_ms
            .map(|ms| format!("sdo_timeout_ms = {ms}"));
        let mut patches = Vec::new();
        if let Some(rate) = &rate {
            patches.push(("robot.toml", "cycle_hz = 1000.0", rate.as_str()));
        }
        if let Some(heartbeat) = &heartbeat {
            patches.push(("robot.toml", "heartbeat_ms = 50", heartbeat.as_str()));
        }
        if let Some(sdo_timeout) = &sdo_timeout {
            patches.push(("robot.toml", "sdo_timeout_ms = 100", sdo_timeout.as_str()));
        }
        let window = env
            .following_window_m
            .map(|m| format!("following_window_m = {m}"));
        if let Some(window) = &window {
            patches.push(("robot.toml", "following_window_m = 0.005", window.as_str()));
        }
        let config_dir = patched_config(tag, &patches);
        let robot: RobotConfig = load_file(&config_dir.join("robot.toml")).unwrap();
        let hub = HubArgs::loopback().open(&config_dir).await.unwrap();
        let endpoint = hub.endpoint().to_string();
        let robot_id = format!("{tag}{}", std::process::id());
        let session = hub.session;
        let keys = Keys::new(&robot_id).unwrap();
        // Ring channels keep the newest samples: a full FIFO would block Zenoh's receive path
        // and so every other subscription.
        let states = session
            .declare_subscriber(keys.topic(Topic::RobotState))
            .with(RingChannel::new(64))
            .await
            .unwrap();
        let statuses = session
            .declare_subscriber(keys.topic(Topic::ServoStatus))
            .with(RingChannel::new(64))
            .await
            .unwrap();
        let plans = MessagePublisher::<StepPlan>::declare(&session, keys.topic(Topic::StepPlan))
            .await
            .unwrap();
        let dir = config_dir.to_str().unwrap().to_string();
        let boot_ups = BootUps::listen(&robot);
        let drives = (1..=6)
            .map(|leg| {
                let mut cmd = Command::new(binary("simdrive"));
                cmd.args(["--config-dir", &dir, "--leg", &leg.to_string()])
                    .args(["--transport", "socketcan", "--load-force-n", "600"])
                    .args(["--rt-priority", "70"])
                    .stdout(Stdio::null())
                    .stderr(Stdio::null());
                Process::spawn(&format!("simdrive leg {leg}"), &mut cmd)
            })
            .collect();
        boot_ups.wait(Duration::from_secs(60));
        let mut cmd = Command::new(binary("hexapod-servo"));
        // Real-time loops, as on the robot: the drives and the control thread are not
        // descheduled by this test or the Zenoh threads (refused where not permitted).
        cmd.args([
            "--config-dir",
            &dir,
            "--transport",
            "socketcan",
            "--rt-priority",
            "70",
        ])
        .args(["--connect", &endpoint])
        .args(["--robot-id", &robot_id])
        .env("RUST_LOG", "warn")
        .stdout(Stdio::null())
        .stderr(Stdio::inherit());
        let servo = Process::spawn("hexapod-servo", &mut cmd);
        let cycle_hz = robot.drives.cycle_hz;
        Self {
            drives,
            servo,
            robot,
            config_dir,
            session,
            states,
            statuses,
            plans,
            cycle_hz,
        }
    }

    /// Started, and through bring-up (holding at step 0).
    async fn standing(tag: &str, env: &VcanEnv) -> Self {
        let stack = Self::start(tag, env).await;
        stack
            .wait_for("bring-up", Duration::from_secs(60), |s| {
                s.phase == StepPhase::Holding
            })
            .await;
        stack
    }

    /// The next robot state within `timeout`.
    async fn state(&self, timeout: Duration) -> Option<RobotState> {
        match tokio::time::timeout(timeout, self.states.recv_async()).await {
            Ok(Ok(sample)) => Some(decode_sample(&sample).expect("a valid robot state")),
            _ => None,
        }
    }

    /// Wait for a state satisfying `done` (bring-up in User-Mode Linux takes seconds).
    async fn wait_for(&self, what: &str, timeout: Duration, done: impl Fn(&RobotState) -> bool) {
        let until = Instant::now() + timeout;
        while Instant::now() < until {
            if let Some(s) = self.state(Duration::from_millis(500)).await {
                if done(&s) {
                    return;
                }
            }
        }
        panic!(
            "timed out waiting for {what} (servo fault: {:?})",
            self.fault()
        );
    }

    /// The newest status's fault, if any status arrived.
    fn fault(&self) -> Option<String> {
        let mut fault = None;
        while let Ok(Some(s)) = self.statuses.try_recv() {
            fault = decode_sample::<ServoStatus>(&s).ok().and_then(|s| s.fault);
        }
        fault
    }

    /// Wait for a status with a fault; the fault.
    async fn wait_fault(&self, timeout: Duration) -> String {
        let until = Instant::now() + timeout;
        while Instant::now() < until {
            if let Ok(Ok(s)) =
                tokio::time::timeout(Duration::from_millis(500), self.statuses.recv_async()).await
            {
                if let Some(f) = decode_sample::<ServoStatus>(&s).unwrap().fault {
                    return f;
                }
            }
        }
        panic!("no fault reported within {timeout:?}");
    }

    /// Offer `plan` until the servo is moving (puts are best effort): once, then again each
    /// half second while the newest state still holds at the plan's step.
    async fn execute(&self, plan: &StepPlan) {
        let until = Instant::now() + Duration::from_secs(20);
        while Instant::now() < until {
            // Stamped now, as a planner stamps a plan with the state it was made from: the
            // servo takes no plan older than robot.toml's plan_max_age_s.
            let mut plan = plan.clone();
            plan.header.timestamp = Time::from_nanos(hexapod_node::clock::wall_now_ns());
            self.plans.put(&plan).await.unwrap();
            tokio::time::sleep(Duration::from_millis(500)).await;
            let mut newest = None;
            while let Ok(Some(sample)) = self.states.try_recv() {
                newest = Some(decode_sample::<RobotState>(&sample).expect("a valid state"));
            }
            if let Some(s) = newest {
                if s.phase != StepPhase::Holding || s.step_index > plan.step_index {
                    return;
                }
            }
        }
        panic!("the plan was never taken (fault: {:?})", self.fault());
    }

    /// Node ids per interface, from robot.toml.
    fn nodes(&self) -> BTreeMap<String, Vec<u8>> {
        let mut nodes: BTreeMap<String, Vec<u8>> = BTreeMap::new();
        for leg in &self.robot.legs {
            nodes
                .entry(leg.can_interface.clone())
                .or_default()
                .extend(leg.node_ids);
        }
        nodes
    }
}

/// Where this test process keeps its bus captures: memory (`/dev/shm`) where there is one. In
/// the User-Mode Linux guest `/tmp` is the host's filesystem (hostfs), where each of candump's
/// flushed lines, thousands a second, is a write to the host, and a loaded host left candump
/// seconds behind.
fn capture_dir() -> PathBuf {
    let shm = Path::new("/dev/shm");
    let base = if shm.is_dir() {
        shm.to_path_buf()
    } else {
        std::env::temp_dir()
    };
    let dir = base.join(format!("hexapod-vcan-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The time of the latest of the first quick-stop commands (after `after_s`) to every drive
/// of `nodes` not on `except`.
fn last_quick_stop(
    frames: &[LoggedFrame],
    nodes: &BTreeMap<String, Vec<u8>>,
    after_s: f64,
    except: Option<&str>,
) -> f64 {
    let mut latest = f64::NEG_INFINITY;
    for (iface, ids) in nodes {
        if Some(iface.as_str()) == except {
            continue;
        }
        for n in ids {
            let stop = frames
                .iter()
                .find(|f| {
                    &f.interface == iface
                        && f.id == 0x200 + u32::from(*n)
                        && f.t_s >= after_s
                        && controlword_of(f) == controlword::QUICK_STOP
                })
                .unwrap_or_else(|| panic!("{iface} node {n}: no quick stop"));
            latest = latest.max(stop.t_s);
        }
    }
    latest
}

fn on<'a>(frames: &'a [LoggedFrame], interface: &'a str) -> impl Iterator<Item = &'a LoggedFrame> {
    frames.iter().filter(move |f| f.interface == interface)
}

fn median(mut v: Vec<f64>) -> f64 {
    assert!(!v.is_empty(), "median of nothing");
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn now_s() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
}

fn target_counts(f: &LoggedFrame) -> i32 {
    i32::from_le_bytes([f.data[2], f.data[3], f.data[4], f.data[5]])
}

fn position_counts(f: &LoggedFrame) -> i32 {
    i32::from_le_bytes([f.data[0], f.data[1], f.data[2], f.data[3]])
}

fn controlword_of(f: &LoggedFrame) -> u16 {
    u16::from_le_bytes([f.data[0], f.data[1]])
}

/// Frames between consecutive SYNCs of one bus: each window is a SYNC and everything after it
/// until the next.
fn cycles<'a>(frames: &'a [LoggedFrame], interface: &'a str) -> Vec<Vec<&'a LoggedFrame>> {
    let mut windows: Vec<Vec<&LoggedFrame>> = Vec::new();
    for f in on(frames, interface) {
        if f.id == 0x080 {
            windows.push(vec![f]);
        } else if let Some(w) = windows.last_mut() {
            w.push(f);
        }
    }
    windows.pop(); // the last may be cut by the capture's end
    windows
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs vcan0..vcan5: run tests/vcan/run"]
async fn bring_up_a_step_and_the_bus_traffic_on_vcan() {
    let env = VcanEnv::get();
    let dir = capture_dir();
    let capture = Capture::start(&env.candump, &INTERFACES, &dir.join("step.log"));
    let mut stack = Stack::start("vcanstep", &env).await;
    stack
        .wait_for("bring-up", Duration::from_secs(60), |s| {
            s.phase == StepPhase::Holding && s.step_index == 0
        })
        .await;
    let plan = first_step_plan(&stack.config_dir);
    let step_s: f64 = plan.segment_durations_s.iter().sum();
    stack.execute(&plan).await;
    stack
        .wait_for(
            "the step's end",
            Duration::from_secs(30 + step_s as u64),
            |s| s.step_index == 1 && s.phase == StepPhase::Holding,
        )
        .await;
    // A second of holding, for the rates.
    tokio::time::sleep(Duration::from_secs(1)).await;
    // The newest status (one a second).
    let mut newest = None;
    while let Ok(Some(s)) = stack.statuses.try_recv() {
        newest = Some(s);
    }
    let sample = match newest {
        Some(s) => s,
        None => stack.statuses.recv_async().await.unwrap(),
    };
    let status = decode_sample::<ServoStatus>(&sample).unwrap();
    assert_eq!(status.can_transport, "socketcan");
    assert_eq!(status.fault, None);
    let frames = capture.stop();
    assert!(stack.servo.running(), "the servo exited");
    for d in &mut stack.drives {
        assert!(d.running(), "a simdrive exited");
    }

    let c = &stack.robot.drives;
    let metres_per_count = c.metres_per_count;
    let period_s = 1.0 / stack.cycle_hz;
    let nodes = stack.nodes();
    let setup_writes = DriveSetup {
        node: NodeId::new(1).unwrap(),
        heartbeat_ms: c.heartbeat_ms,
        // As the servo configures them: the drives watch its heartbeat.
        master_heartbeat: Some(hexapod_bridge::master::MasterHeartbeat {
            node: NodeId::new(c.master_node_id).unwrap(),
            timeout_ms: c.heartbeat_timeout_ms() as u16,
        }),
        limits_counts: [0, 0],
        following_window_counts: 0,
    }
    .configuration()
    .len();
    let mut tracking_m = Vec::new();
    let mut widest_move_m: f64 = 0.0;
    let mut bits_per_cycle = Vec::new();
    let mut sync_intervals = Vec::new();
    let mut window_s = 0.0;
    let mut window_bits = 0.0;
    let mut cyclic_total_bits = 0.0;
    for (iface, ids) in &nodes {
        let bus: Vec<&LoggedFrame> = on(&frames, iface).collect();
        let mut enabled_at = 0.0f64;
        for &n in ids {
            let n32 = u32::from(n);
            // NMT: pre-operational then start, addressed to this node.
            let nmt = |cs: u8| {
                bus.iter()
                    .find(|f| f.id == 0 && f.data == [cs, n])
                    .map(|f| f.t_s)
                    .unwrap_or_else(|| panic!("{iface} node {n}: no NMT 0x{cs:02X}"))
            };
            let (pre_op, start) = (nmt(0x80), nmt(0x01));
            assert!(
                pre_op < start,
                "{iface} node {n}: start before pre-operational"
            );
            // SDO configuration: every request answered, none aborted, the configuration
            // before NMT start.
            let requests = bus.iter().filter(|f| f.id == 0x600 + n32).count();
            let responses: Vec<&&LoggedFrame> =
                bus.iter().filter(|f| f.id == 0x580 + n32).collect();
            assert!(
                requests >= setup_writes,
                "{iface} node {n}: {requests} SDO requests"
            );
            // A request sent while the drive still boots goes unanswered (the servo retries
            // its bring-up then); after the drive's first answer, every request is answered.
            let first_answer = responses
                .first()
                .unwrap_or_else(|| panic!("{iface} node {n}: no SDO answered"))
                .t_s;
            let before_boot = bus
                .iter()
                .filter(|f| f.id == 0x600 + n32 && f.t_s < first_answer)
                .count();
            assert!(
                requests - responses.len() < before_boot,
                "{iface} node {n}: {requests} SDO requests, {} answered",
                responses.len()
            );
            for r in &responses {
                assert_eq!(r.data.len(), 8, "{iface} node {n}: SDO response length");
                // Download acknowledged, or an expedited upload (a statusword read when a
                // drive's TPDO was slow); never an abort (0x80).
                assert!(
                    r.data[0] == 0x60 || r.data[0] & 0xF3 == 0x43,
                    "{iface} node {n}: SDO response {:02X?}",
                    r.data
                );
                assert!(
                    r.t_s < start || r.data[0] != 0x60,
                    "{iface} node {n}: configuration after NMT start"
                );
            }
            // CiA 402: the statusword (TPDO2) reaches Operation enabled.
            let enabled = bus
                .iter()
                .find(|f| {
                    f.id == 0x280 + n32 && f.data.len() == 2 && {
                        let sw = u16::from_le_bytes([f.data[0], f.data[1]]);
                        sw & 0x6F == 0x27
                    }
                })
                .unwrap_or_else(|| panic!("{iface} node {n}: never Operation enabled"));
            enabled_at = enabled_at.max(enabled.t_s);
            // Heartbeats: 1 byte, operational (0x05) once started, at heartbeat_ms.
            let beats: Vec<&&LoggedFrame> = bus
                .iter()
                .filter(|f| f.id == 0x700 + n32 && f.t_s > enabled.t_s)
                .collect();
            assert!(
                beats.len() > 10,
                "{iface} node {n}: {} heartbeats",
                beats.len()
            );
            assert!(
                beats.iter().all(|f| f.data == [0x05]),
                "{iface} node {n}: heartbeat"
            );
            let beat_ms = median(
                beats
                    .windows(2)
                    .map(|w| (w[1].t_s - w[0].t_s) * 1e3)
                    .collect(),
            );
            let expected_ms = f64::from(c.heartbeat_ms);
            assert!(
                (beat_ms - expected_ms).abs() <= 0.2 * expected_ms + 1e3 * period_s,
                "{iface} node {n}: heartbeat every {beat_ms:.1} ms, expected {expected_ms}"
            );
            // Tracking: CSP latches a target at each SYNC and the TPDO1 answering a SYNC
            // reports the position reached by then, so each position is compared with the
            // target latched at the SYNC before the one it answers.
            let mut target = None;
            let mut latched: Vec<Option<i32>> = Vec::new();
            let (mut lo, mut hi) = (i32::MAX, i32::MIN);
            for f in bus.iter().filter(|f| f.t_s > enabled.t_s) {
                if f.id == 0x080 {
                    latched.push(target);
                } else if f.id == 0x200 + n32 {
                    assert_eq!(f.data.len(), 6, "{iface} node {n}: RPDO1 length");
                    target = Some(target_counts(f));
                } else if f.id == 0x180 + n32 {
                    assert_eq!(f.data.len(), 6, "{iface} node {n}: TPDO1 length");
                    let position = position_counts(f);
                    let before = latched.len().checked_sub(2).and_then(|k| latched[k]);
                    if let Some(t) = before {
                        let error_m = f64::from(position - t).abs() * metres_per_count;
                        tracking_m.push(error_m);
                        lo = lo.min(t);
                        hi = hi.max(t);
                    }
                }
            }
            widest_move_m = widest_move_m.max(f64::from(hi - lo) * metres_per_count);
        }
        // Cyclic traffic once every drive is enabled: per SYNC one RPDO1 (controlword Enable
        // operation) and one TPDO1 per drive. Counted over the whole period, not per SYNC
        // window: a drive's answer to one SYNC may come after the next when its process is
        // descheduled.
        let windows = cycles(&frames, iface);
        let windows: Vec<_> = windows
            .into_iter()
            .filter(|w| w[0].t_s > enabled_at + 0.1)
            .collect();
        assert!(windows.len() > 50, "{iface}: {} cycles", windows.len());
        let syncs = windows.len() as i64;
        let cyclic: Vec<&LoggedFrame> = windows.iter().flatten().copied().collect();
        for &n in ids {
            let count = |id: u32| cyclic.iter().filter(|f| f.id == id).count() as i64;
            let (rpdos, tpdos) = (count(0x200 + u32::from(n)), count(0x180 + u32::from(n)));
            assert!(
                (rpdos - syncs).abs() <= 1 && (tpdos - syncs).abs() <= 2,
                "{iface} node {n}: {rpdos} RPDO1 and {tpdos} TPDO1 in {syncs} cycles"
            );
        }
        assert!(
            cyclic
                .iter()
                .filter(|f| (0x201..0x280).contains(&f.id))
                .all(|f| controlword_of(f) == controlword::ENABLE_OPERATION),
            "{iface}: a controlword other than Enable operation"
        );
        let cyclic_bits: u32 = cyclic
            .iter()
            .filter(|f| f.id == 0x080 || (0x181..0x280).contains(&f.id))
            .map(|f| frame_bits(f.data.len()))
            .sum();
        bits_per_cycle.push(f64::from(cyclic_bits) / syncs as f64);
        cyclic_total_bits += f64::from(cyclic_bits);
        window_bits += cyclic
            .iter()
            .map(|f| f64::from(frame_bits(f.data.len())))
            .sum::<f64>();
        window_s += windows.last().unwrap()[0].t_s - windows[0][0].t_s;
        sync_intervals.extend(windows.windows(2).map(|w| w[1][0].t_s - w[0][0].t_s));
    }
    let sync_s = median(sync_intervals);
    assert!(
        (sync_s - period_s).abs() < 0.25 * period_s,
        "SYNC every {:.2} ms, cycle {:.2} ms",
        sync_s * 1e3,
        period_s * 1e3
    );
    // Tracking: every screw within the drives' following window (where a drive itself would
    // fault), and nearly all samples within 1 mm plus one control period at full screw speed
    // (0.1 mm at 1 kHz; 2 mm at User-Mode Linux's 50 Hz, where a drive process descheduled
    // past the next SYNC answers with the position of one period earlier).
    tracking_m.sort_by(f64::total_cmp);
    let p99_tracking_m = tracking_m[tracking_m.len() * 99 / 100];
    let worst_tracking_m = *tracking_m.last().expect("tracking samples");
    let screw_max_speed_m_s = stack.robot.leg.screw_max_speed_m_s;
    let p99_limit_m = 0.001 + screw_max_speed_m_s * period_s;
    assert!(
        worst_tracking_m < c.following_window_m && p99_tracking_m < p99_limit_m,
        "screws lagged their targets by up to {worst_tracking_m} m (p99 {p99_tracking_m} m, \
         limits {} m and {p99_limit_m} m)",
        c.following_window_m
    );
    assert!(
        widest_move_m > 0.02,
        "the step moved no screw ({widest_move_m} m)"
    );

    // Bus load: the measured cyclic bits per cycle against the layout's computed figure.
    let layout: Vec<(String, DriveTraffic)> = stack
        .robot
        .legs
        .iter()
        .flat_map(|l| {
            l.node_ids.iter().map(|_| {
                (
                    l.can_interface.clone(),
                    DriveTraffic {
                        rpdo_bytes: vec![6],
                        tpdo_bytes: vec![6],
                    },
                )
            })
        })
        .collect();
    let computed = bus_loads(&layout, c.bitrate_bps, 1000.0);
    let measured_bits = median(bits_per_cycle);
    let computed_bits = f64::from(computed[0].bits_per_cycle);
    assert!(
        (measured_bits - computed_bits).abs() < 0.01 * computed_bits,
        "{measured_bits} bits per cycle on the bus, computed {computed_bits}"
    );
    let at_1khz = measured_bits * 1000.0 / f64::from(c.bitrate_bps);
    // The other traffic (heartbeats, statusword events) does not scale with the cycle rate:
    // measured per second and added.
    let other_load = (window_bits - cyclic_total_bits) / window_s / f64::from(c.bitrate_bps);
    println!(
        "vcan bus load: {measured_bits:.1} bits per cycle per bus measured (computed {}): {:.1}% \
         at 1 kHz and {} bit/s (computed {:.1}%); with heartbeats and events {:.1}% \
         (measured at {:.0} Hz); SYNC every {:.2} ms (median); tracking p99 {:.2} mm, max {:.2} mm{}",
        computed[0].bits_per_cycle,
        at_1khz * 100.0,
        c.bitrate_bps,
        computed[0].load * 100.0,
        (at_1khz + other_load) * 100.0,
        1.0 / sync_s,
        sync_s * 1e3,
        p99_tracking_m * 1e3,
        worst_tracking_m * 1e3,
        if env.under_uml {
            " (User-Mode Linux)"
        } else {
            ""
        }
    );
    drop(stack.session);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs vcan0..vcan5: run tests/vcan/run"]
async fn an_emcy_in_one_drive_quick_stops_every_drive() {
    let env = VcanEnv::get();
    let dir = capture_dir();
    let stack = Stack::standing("vcanemcy", &env).await;
    let capture = Capture::start(&env.candump, &INTERFACES, &dir.join("emcy.log"));
    // Leg 2's first drive (vcan1, its first node) faults.
    stack.drives[1].signal(Signal::SIGUSR1);
    let fault = stack.wait_fault(Duration::from_secs(10)).await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let frames = capture.stop();
    let first = stack.robot.legs[1].node_ids[0];
    assert!(
        fault.contains("vcan1") && fault.contains(&format!("node {first}")),
        "the fault names the drive: {fault}"
    );
    let emcy = frames
        .iter()
        .find(|f| f.interface == "vcan1" && f.id == 0x080 + u32::from(first))
        .expect("the EMCY on vcan1");
    assert_eq!(emcy.data.len(), 8, "EMCY length");
    assert_eq!(u16::from_le_bytes([emcy.data[0], emcy.data[1]]), 0x8611);
    let period_s = 1.0 / stack.cycle_hz;
    let latest = last_quick_stop(&frames, &stack.nodes(), emcy.t_s, None) - emcy.t_s;
    // The next cycle reacts; allow a few for scheduling in a loaded guest.
    assert!(
        latest <= 5.0 * period_s + 0.05,
        "quick stop on every drive {:.1} ms after the EMCY",
        latest * 1e3
    );
    println!(
        "EMCY to quick stop on all 18 drives: {:.1} ms",
        latest * 1e3
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs vcan0..vcan5: run tests/vcan/run"]
async fn a_killed_simdrive_is_a_lost_heartbeat_and_every_drive_stops() {
    let env = VcanEnv::get();
    let dir = capture_dir();
    let mut stack = Stack::standing("vcankill", &env).await;
    let capture = Capture::start(&env.candump, &INTERFACES, &dir.join("kill.log"));
    let killed_at = now_s();
    stack.drives[3].kill(); // leg 4: vcan3
    let fault = stack.wait_fault(Duration::from_secs(10)).await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let frames = capture.stop();
    assert!(
        fault.contains("vcan3") && fault.contains("heartbeat"),
        "the fault names the bus and the heartbeat: {fault}"
    );
    let c = &stack.robot.drives;
    let silent_s = f64::from(c.heartbeat_ms) * f64::from(c.heartbeat_timeout_periods) / 1e3;
    let last_beat = frames
        .iter()
        .filter(|f| f.interface == "vcan3" && (0x701..0x780).contains(&f.id))
        .map(|f| f.t_s)
        .fold(killed_at - f64::from(c.heartbeat_ms) / 1e3, f64::max);
    let latest = last_quick_stop(&frames, &stack.nodes(), killed_at - 1.0, Some("vcan3"));
    let after_kill = latest - killed_at;
    let period_s = 1.0 / stack.cycle_hz;
    println!(
        "simdrive killed: quick stop on the other 15 drives {:.1} ms after the kill, {:.1} ms \
         after vcan3's last heartbeat (limit {:.0} ms: {} periods of {} ms)",
        after_kill * 1e3,
        (latest - last_beat) * 1e3,
        silent_s * 1e3,
        c.heartbeat_timeout_periods,
        c.heartbeat_ms
    );
    assert!(after_kill > 0.0, "a quick stop before the kill");
    // Silent for the time-out, then the next cycle: within three heartbeat periods of the
    // drives' loss, give or take a cycle of the loop that checks.
    assert!(
        after_kill <= silent_s + 2.0 * period_s + 0.01,
        "quick stop {:.1} ms after the kill",
        after_kill * 1e3
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs vcan0..vcan5: run tests/vcan/run"]
async fn a_killed_servo_is_a_lost_master_heartbeat_and_every_drive_faults_by_itself() {
    let env = VcanEnv::get();
    let dir = capture_dir();
    let mut stack = Stack::standing("vcanmaster", &env).await;
    let capture = Capture::start(&env.candump, &INTERFACES, &dir.join("master.log"));
    tokio::time::sleep(Duration::from_millis(500)).await;
    let killed_at = now_s();
    stack.servo.kill();
    let c = stack.robot.drives.clone();
    let timeout_s = c.heartbeat_timeout_ms() as f64 / 1e3;
    tokio::time::sleep(Duration::from_secs_f64(timeout_s + 0.5)).await;
    let frames = capture.stop();
    let master_id = 0x700 + u32::from(c.master_node_id);
    let mut report = Vec::new();
    for (iface, ids) in &stack.nodes() {
        // The master's heartbeat (Operational) on this bus at its period until the kill.
        let beats: Vec<&LoggedFrame> = on(&frames, iface).filter(|f| f.id == master_id).collect();
        assert!(beats.len() >= 3, "{iface}: master heartbeats {beats:?}");
        assert!(beats.iter().all(|f| f.data == [0x05]), "{iface}: {beats:?}");
        let last_beat = beats.last().unwrap().t_s;
        assert!(
            last_beat <= killed_at + 0.01,
            "{iface}: a heartbeat after the kill"
        );
        for &n in ids {
            let emcy = on(&frames, iface)
                .find(|f| f.id == 0x080 + u32::from(n))
                .unwrap_or_else(|| panic!("{iface} node {n}: no EMCY after the servo's kill"));
            assert_eq!(
                u16::from_le_bytes([emcy.data[0], emcy.data[1]]),
                0x8130,
                "{iface} node {n}: heartbeat-lost EMCY"
            );
            let after_s = emcy.t_s - last_beat;
            // Not before the consumer time-out; within it and a few of the drive's 1 ms steps
            // (more in a loaded guest).
            assert!(
                after_s >= timeout_s - 0.002 && after_s <= timeout_s + 0.1,
                "{iface} node {n}: EMCY {:.1} ms after the last heartbeat (time-out {:.0} ms)",
                after_s * 1e3,
                timeout_s * 1e3
            );
            report.push(after_s);
        }
    }
    report.sort_by(f64::total_cmp);
    println!(
        "servo killed: all 18 drives sent EMCY 0x8130 {:.1}-{:.1} ms after the master's last \
         heartbeat (consumer time {:.0} ms)",
        report[0] * 1e3,
        report[report.len() - 1] * 1e3,
        timeout_s * 1e3
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs vcan0..vcan5: run tests/vcan/run"]
async fn an_out_of_bounds_target_never_appears_on_the_bus() {
    let env = VcanEnv::get();
    let dir = capture_dir();
    let stack = Stack::standing("vcanbounds", &env).await;
    // A plan whose first swing waypoint lifts leg 1's foot 0.3 m: its screws would leave their
    // bounds mid-lift. The plan is well formed; only the servo's own check can catch it.
    let mut plan = first_step_plan(&stack.config_dir);
    let swing = plan.swing_legs.iter().position(|l| *l == 1).unwrap_or(0);
    let leg = usize::from(plan.swing_legs[swing]) - 1;
    plan.configurations[1].feet_m[leg][2] += 0.3;
    plan.configurations[2].feet_m[leg][2] += 0.3;
    // Slowly enough for the screws to follow (else the drives' following-error check would
    // stop the robot first).
    for d in &mut plan.segment_durations_s {
        *d *= 4.0;
    }
    let capture = Capture::start(&env.candump, &INTERFACES, &dir.join("bounds.log"));
    stack.execute(&plan).await;
    let fault = stack.wait_fault(Duration::from_secs(30)).await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let frames = capture.stop();
    assert!(
        fault.contains("outside") && fault.contains(&format!("leg {}", leg + 1)),
        "the fault names the leg and the bound: {fault}"
    );
    let m = &stack.robot.leg;
    let scaling = stack.robot.drives.metres_per_count;
    let mut checked = 0;
    let mut lift_m: f64 = 0.0;
    for (i, l) in stack.robot.legs.iter().enumerate() {
        for (s, &n) in l.node_ids.iter().enumerate() {
            let (lo, hi) = (m.screw_min_m[s], m.screw_max_m[s]);
            let mut first = None;
            for f in frames
                .iter()
                .filter(|f| f.interface == l.can_interface && f.id == 0x200 + u32::from(n))
            {
                let cw = controlword_of(f);
                if cw == controlword::QUICK_STOP {
                    continue; // its target field is not used
                }
                let t = f64::from(target_counts(f)) * scaling;
                assert!(
                    (lo..=hi).contains(&t),
                    "leg {} screw {}: target {t} m outside [{lo}, {hi}] on the bus",
                    i + 1,
                    s + 1
                );
                let start = *first.get_or_insert(t);
                if i == leg {
                    lift_m = lift_m.max((t - start).abs());
                }
                checked += 1;
            }
        }
    }
    assert!(checked > 100, "only {checked} targets captured");
    // The lift was under way on the bus when the check stopped it (else this tested nothing).
    assert!(
        lift_m > 0.02,
        "leg {} screws moved only {lift_m} m",
        leg + 1
    );
}
