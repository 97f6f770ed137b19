//! Helpers of the system tests: processes of the stack started from the workspace's binaries,
//! configuration copies with patched keys, `candump` captures read back as frames, and the plan
//! of a first step. The vcan tests themselves (`vcan/*.rs`) are `#[ignore]`d in a plain
//! `cargo test`: they need vcan interfaces, can-utils and the Python CANopen stack, which
//! `tests/vcan/run` provides (on the host where it has vcan, otherwise in User-Mode Linux).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use hexapod_model::config::{load_file, PlannerConfig, RobotConfig};
use hexapod_model::messages::StepPlan;
use hexapod_model::RobotModel;
use hexapod_planner::{Planner, ReferencePath, RobotSnapshot, TerrainMap};
use hexapod_terrain::{Generator, GeneratorParams, HeightField};
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;

/// What `tests/vcan/run` hands the vcan tests, from the environment.
#[derive(Debug, Clone)]
pub struct VcanEnv {
    /// can-utils `candump`.
    pub candump: PathBuf,
    /// The Python with `python-can` and `canopen`.
    pub python: PathBuf,
    /// The control cycle rate to run at, where the harness lowers it (User-Mode Linux runs
    /// every system call through ptrace, about 20 us each, so seven processes cannot keep a
    /// 1 kHz cycle there); `None` keeps robot.toml's.
    pub cycle_hz: Option<f64>,
    /// The drives' heartbeat period where the harness lengthens it (a process in User-Mode
    /// Linux can be descheduled for 150 ms); `None` keeps robot.toml's. The time-out stays
    /// robot.toml's number of periods.
    pub heartbeat_ms: Option<u16>,
    /// The servo's time-out for one SDO of the bring-up where the harness lengthens it (the
    /// whole guest stalls at times); `None` keeps robot.toml's.
    pub sdo_timeout_ms: Option<u16>,
    /// The drives' following-error window where the harness widens it (a drive process
    /// descheduled for 50 ms at full screw speed lags 5 mm); `None` keeps robot.toml's.
    pub following_window_m: Option<f64>,
    /// Whether this is User-Mode Linux (for the figures printed).
    pub under_uml: bool,
}

impl VcanEnv {
    /// The environment, or a panic that says how to run these tests.
    pub fn get() -> Self {
        let var = |name: &str| {
            std::env::var_os(name).unwrap_or_else(|| {
                panic!("{name} is not set: run the vcan suite through tests/vcan/run")
            })
        };
        for i in 0..6 {
            let iface = format!("/sys/class/net/vcan{i}");
            assert!(
                Path::new(&iface).exists(),
                "{iface} is missing: run the vcan suite through tests/vcan/run"
            );
        }
        fn number<T: std::str::FromStr>(name: &str) -> Option<T> {
            std::env::var(name).ok().filter(|v| !v.is_empty()).map(|v| {
                v.parse()
                    .unwrap_or_else(|_| panic!("{name}={v}: not a number"))
            })
        }
        Self {
            candump: PathBuf::from(var("HEXAPOD_VCAN_CANDUMP")),
            python: PathBuf::from(var("HEXAPOD_VCAN_PYTHON")),
            cycle_hz: number("HEXAPOD_VCAN_CYCLE_HZ"),
            heartbeat_ms: number("HEXAPOD_VCAN_HEARTBEAT_MS"),
            sdo_timeout_ms: number("HEXAPOD_VCAN_SDO_TIMEOUT_MS"),
            following_window_m: number("HEXAPOD_VCAN_FOLLOWING_WINDOW_M"),
            under_uml: std::env::var_os("HEXAPOD_VCAN_UML").is_some(),
        }
    }
}

/// A workspace binary (`cargo build --workspace --bins` puts them beside the test's deps dir).
pub fn binary(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("target/<profile>/deps");
    let path = dir.join(name);
    assert!(
        path.exists(),
        "{} is missing: build the workspace's binaries (cargo build --workspace --bins)",
        path.display()
    );
    path
}

/// The repository's `config/`.
pub fn shipped_config() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../config")
}

/// A copy of the shipped configuration in a fresh directory with `(file, from, to)` text
/// replacements, each of which must match (so a moved key fails loudly, not silently).
pub fn patched_config(tag: &str, replacements: &[(&str, &str, &str)]) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("hexapod-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("config dir");
    for entry in std::fs::read_dir(shipped_config()).expect("config/") {
        let path = entry.expect("config entry").path();
        std::fs::copy(&path, dir.join(path.file_name().expect("name"))).expect("copy");
    }
    for (file, from, to) in replacements {
        let path = dir.join(file);
        let text = std::fs::read_to_string(&path).expect("config file");
        assert!(text.contains(from), "{file} no longer contains {from:?}");
        std::fs::write(&path, text.replacen(from, to, 1)).expect("write config");
    }
    dir
}

/// A child process killed (SIGKILL) and reaped when dropped.
pub struct Process {
    child: Child,
    name: String,
}

impl Process {
    pub fn spawn(name: &str, command: &mut Command) -> Self {
        let child = command
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {name}: {e}"));
        Self {
            child,
            name: name.to_string(),
        }
    }

    pub fn signal(&self, signal: Signal) {
        kill(Pid::from_raw(self.child.id() as i32), signal)
            .unwrap_or_else(|e| panic!("{}: {signal}: {e}", self.name));
    }

    /// Its piped standard output (once).
    pub fn stdout(&mut self) -> Option<std::process::ChildStdout> {
        self.child.stdout.take()
    }

    /// Whether it is still running.
    pub fn running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    /// Wait up to `timeout` for it to exit; its exit code.
    pub fn wait(&mut self, timeout: Duration) -> Option<i32> {
        let until = Instant::now() + timeout;
        while Instant::now() < until {
            if let Ok(Some(status)) = self.child.try_wait() {
                return Some(status.code().unwrap_or(-1));
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }

    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Process {
    fn drop(&mut self) {
        self.kill();
    }
}

/// One frame of a `candump -L` log.
#[derive(Debug, Clone, PartialEq)]
pub struct LoggedFrame {
    /// Kernel receive time, seconds since the Unix epoch.
    pub t_s: f64,
    pub interface: String,
    pub id: u32,
    pub data: Vec<u8>,
}

/// Parse `candump -L` lines: `(1797174392.792947) vcan0 201#0F00666664`. Error frames and
/// remote requests are not CANopen traffic here: refused. With `-d`, candump reports frames its
/// socket dropped (`DROPCOUNT: dropped 3 CAN frames on 'vcan0' socket (total drops 3)`): a
/// capture that dropped frames cannot be counted on, so that is an error too.
pub fn parse_candump_log(text: &str) -> Result<Vec<LoggedFrame>, String> {
    let mut frames = Vec::new();
    for (n, line) in text.lines().enumerate() {
        if line.starts_with("DROPCOUNT") {
            return Err(format!("candump log line {}: {line}", n + 1));
        }
        let bad = |why: &str| format!("candump log line {}: {why}: {line:?}", n + 1);
        let mut parts = line.split_whitespace();
        let (Some(stamp), Some(interface), Some(frame), None) =
            (parts.next(), parts.next(), parts.next(), parts.next())
        else {
            return Err(bad("expected (time) interface id#data"));
        };
        let t_s: f64 = stamp
            .strip_prefix('(')
            .and_then(|s| s.strip_suffix(')'))
            .and_then(|s| s.parse().ok())
            .ok_or_else(|| bad("bad timestamp"))?;
        let (id, data) = frame.split_once('#').ok_or_else(|| bad("no #"))?;
        if id.len() != 3 {
            return Err(bad("not a standard 11-bit identifier"));
        }
        let id = u32::from_str_radix(id, 16).map_err(|_| bad("bad identifier"))?;
        if data.starts_with('R') || data.len() % 2 != 0 || data.len() > 16 {
            return Err(bad("not a classic data frame"));
        }
        let data = (0..data.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&data[i..i + 2], 16))
            .collect::<Result<Vec<u8>, _>>()
            .map_err(|_| bad("bad data"))?;
        frames.push(LoggedFrame {
            t_s,
            interface: interface.to_string(),
            id,
            data,
        });
    }
    Ok(frames)
}

/// A `candump -L` capture of some interfaces into a file.
pub struct Capture {
    process: Process,
    path: PathBuf,
    interfaces: Vec<String>,
}

/// The identifier of the marker frame that closes a capture: in the range CiA 301 restricts
/// (0x780-0x7FF), which no CANopen node acts on.
pub const CAPTURE_END_ID: u32 = 0x7FF;

impl Capture {
    /// Start candump on `interfaces`, where permitted at a real-time priority below the
    /// stack's loops and above everything else, so that it keeps up without taking their time.
    pub fn start(candump: &Path, interfaces: &[&str], path: &Path) -> Self {
        let out = std::fs::File::create(path).expect("capture file");
        let mut cmd = if Path::new("/usr/bin/chrt").exists() && nix::unistd::geteuid().is_root() {
            let mut c = Command::new("/usr/bin/chrt");
            c.args(["-f", "50"]).arg(candump);
            c
        } else {
            Command::new(candump)
        };
        // A deep socket buffer (root may exceed rmem_max) so that candump drops nothing;
        // drops reported (-d) fail the capture.
        cmd.args(["-L", "-d", "-r", "16777216"])
            .args(interfaces)
            .stdout(out)
            .stderr(Stdio::inherit());
        let capture = Self {
            process: Process::spawn("candump", &mut cmd),
            path: path.to_path_buf(),
            interfaces: interfaces.iter().map(|i| i.to_string()).collect(),
        };
        // candump opens its sockets at once; give it the moment before traffic starts.
        std::thread::sleep(Duration::from_millis(300));
        capture
    }

    /// Stop and read the frames. A marker frame is sent on every interface and candump is
    /// stopped (SIGINT) once it has logged them all; a capture still without every marker after
    /// [`CAPTURE_DRAIN_TIMEOUT`] lost frames and is refused.
    pub fn stop(mut self) -> Vec<LoggedFrame> {
        use hexapod_bridge::frame::CanFrame;
        use hexapod_bridge::socketcan_transport::SocketCanTransport;
        use hexapod_bridge::transport::CanTransport;
        let marker = CanFrame::new(CAPTURE_END_ID, b"END").expect("marker frame");
        for interface in &self.interfaces {
            let mut bus = SocketCanTransport::open(interface).expect("open for the marker");
            bus.send(&marker).expect("send the marker");
        }
        // candump flushes its output after every frame: wait until every marker is in the
        // file rather than a fixed time (a loaded host stalls User-Mode Linux for seconds).
        // The file is read on from where the last read ended: reading all of a growing capture
        // every poll competes with candump's own writes.
        use std::io::Read;
        let mut file = std::fs::File::open(&self.path).expect("capture file");
        let mut text = String::new();
        let deadline = std::time::Instant::now() + CAPTURE_DRAIN_TIMEOUT;
        while std::time::Instant::now() < deadline {
            file.read_to_string(&mut text).expect("capture file");
            if self.markers_in(&text) {
                break;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        self.process.signal(Signal::SIGINT);
        assert!(
            self.process.wait(Duration::from_secs(5)).is_some(),
            "candump did not exit on SIGINT"
        );
        file.read_to_string(&mut text).expect("capture file");
        for interface in &self.interfaces {
            assert!(
                text.contains(&Self::marker_line(interface)),
                "the capture of {interface} is incomplete (candump fell behind): no end marker \
                 {:.0} s after it was sent",
                CAPTURE_DRAIN_TIMEOUT.as_secs_f64()
            );
        }
        let mut frames = parse_candump_log(&text).unwrap_or_else(|e| panic!("{e}"));
        frames.retain(|f| f.id != CAPTURE_END_ID);
        // Read whole: the file goes (captures may be in memory); a failed one stays to look at.
        let _ = std::fs::remove_file(&self.path);
        frames
    }

    /// The end marker as `candump -L` logs it on `interface`.
    fn marker_line(interface: &str) -> String {
        format!(" {interface} 7FF#454E44")
    }

    fn markers_in(&self, text: &str) -> bool {
        self.interfaces
            .iter()
            .all(|i| text.contains(&Self::marker_line(i)))
    }
}

/// How long a capture waits for its end markers to be logged before it stops candump.
const CAPTURE_DRAIN_TIMEOUT: Duration = Duration::from_secs(30);

/// The plan of step 0 on flat ground from the standing start the servo assumes by default
/// ((0, 0), facing +x), planned by the library as the planner process would.
pub fn first_step_plan(config_dir: &Path) -> StepPlan {
    let robot: RobotConfig = load_file(&config_dir.join("robot.toml")).expect("robot.toml");
    let planner_config: PlannerConfig =
        load_file(&config_dir.join("planner.toml")).expect("planner.toml");
    let model = RobotModel::from_config(&robot).expect("robot model");
    let flat = GeneratorParams {
        length_m: 6.0,
        ..GeneratorParams::default()
    }
    .generate(Generator::Flat)
    .expect("flat terrain");
    let terrain = HeightField::from_fn(-3.0, -1.5, 0.025, 240, 120, |x, y| {
        flat.height_at(x + 3.0, y).unwrap_or(0.0)
    })
    .expect("terrain");
    let map = TerrainMap::from_height_field(&terrain, (0.0, 0.0), 4.0, 0.025).expect("map");
    let standing = RobotSnapshot::standstill(&model, &map, 0.0, 0.0, 0.0, 0).expect("standing");
    let mut planner = Planner::new(model, planner_config);
    planner
        .plan_step(&standing, &map, &ReferencePath::Heading { yaw_rad: 0.0 })
        .expect("the first step plans on flat ground")
        .step_plan(0, 1, 0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn candump_log_lines_are_read_byte_exact() {
        let log = "(1797174392.792947) vcan0 201#0F00666664010000\n\
                   (1797174392.793001) vcan3 080#\n\
                   (1797174392.800000) vcan1 701#05\n";
        let frames = parse_candump_log(log).unwrap();
        assert_eq!(frames.len(), 3);
        assert_eq!(frames[0].interface, "vcan0");
        assert_eq!(frames[0].id, 0x201);
        assert_eq!(
            frames[0].data,
            vec![0x0F, 0x00, 0x66, 0x66, 0x64, 0x01, 0x00, 0x00]
        );
        assert!((frames[0].t_s - 1_797_174_392.792_947).abs() < 1e-6);
        assert_eq!(frames[1].id, 0x080);
        assert!(frames[1].data.is_empty());
        assert_eq!(frames[2].data, vec![0x05]);
    }

    #[test]
    fn malformed_candump_lines_name_the_line() {
        for bad in [
            "(1.0) vcan0 12345678#00",
            "(1.0) vcan0 201#R",
            "(1.0) vcan0 201#0",
            "1.0 vcan0 201#00",
            "(1.0) vcan0",
            "(1.0) vcan0 201#0011223344556677889900",
            "DROPCOUNT: dropped 3 CAN frames on 'vcan0' socket (total drops 3)",
        ] {
            let e = parse_candump_log(&format!("(1.0) vcan0 080#\n{bad}\n")).unwrap_err();
            assert!(e.starts_with("candump log line 2:"), "{bad}: {e}");
        }
    }
}
