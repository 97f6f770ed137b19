//! Across hosts: three network namespaces joined by veth links stand for a robot's computer
//! (`robot`: the hub, servo, perception and the simulated hardware), a second computer
//! (`compute`: the planner, joining the robot's hub over mutual TLS) and an operator's laptop
//! (`operator`: the tools). Every process is the release binary, as deployed, started with
//! `ip netns exec`. Ignored by a plain `cargo test` (root, minutes); `tests/deploy/run` runs them.

use std::io::BufRead;
use std::path::PathBuf;
use std::process::{Child, Command, Output, Stdio};
use std::sync::mpsc::{channel, Receiver};
use std::time::{Duration, Instant};

use hexapod_system_tests::{binary, patched_config};
use serde_json::Value;

const ROBOT_ID: &str = "r1";
/// The hub's port in the robot's namespace.
const HUB_PORT: u16 = 7447;

/// The namespaces, their links and addresses: robot 10.203.1.1 toward compute 10.203.1.2, robot
/// 10.203.2.1 toward the operator 10.203.2.2. Dropped: every process in them killed, the
/// namespaces deleted (and checked gone).
struct Hosts {
    tag: String,
    /// `tls` (mutual TLS under access control, as deployed) or `tcp` (the benchmarks' baseline).
    scheme: &'static str,
    dir: PathBuf,
    config: PathBuf,
    children: Vec<(String, Child)>,
}

/// The first address of link `k` on the robot's side.
fn robot_address(link: u8) -> String {
    format!("10.203.{link}.1")
}

fn ip(args: &[&str]) {
    let status = Command::new("ip").args(args).status().expect("ip runs");
    assert!(status.success(), "ip {}", args.join(" "));
}

impl Hosts {
    fn new(tag: &str) -> Self {
        Self::over(tag, "tls")
    }

    fn over(tag: &str, scheme: &'static str) -> Self {
        let tag = format!("hx{}{tag}", std::process::id() % 10_000);
        let hosts = Self {
            scheme,
            dir: std::env::temp_dir().join(format!("hexapod-deploy-{tag}")),
            config: patched_config(
                &format!("deploy-{tag}"),
                &[
                    // The virtual bus across processes at what two cores carry (as hexapod sim).
                    ("robot.toml", "cycle_hz = 1000.0", "cycle_hz = 250.0"),
                    ("robot.toml", "heartbeat_ms = 50", "heartbeat_ms = 150"),
                ],
            ),
            tag,
            children: Vec::new(),
        };
        for host in ["robot", "compute", "operator"] {
            ip(&["netns", "add", &hosts.ns(host)]);
            ip(&["-n", &hosts.ns(host), "link", "set", "lo", "up"]);
        }
        for (link, peer) in [(1u8, "compute"), (2, "operator")] {
            let (a, b) = (hosts.veth(link, 'r'), hosts.veth(link, 'p'));
            ip(&[
                "link",
                "add",
                &a,
                "netns",
                &hosts.ns("robot"),
                "type",
                "veth",
                "peer",
                "name",
                &b,
                "netns",
                &hosts.ns(peer),
            ]);
            for (ns, dev, address) in [
                ("robot", &a, robot_address(link)),
                (peer, &b, format!("10.203.{link}.2")),
            ] {
                let ns = hosts.ns(ns);
                ip(&[
                    "-n",
                    &ns,
                    "addr",
                    "add",
                    &format!("{address}/24"),
                    "dev",
                    dev,
                ]);
                ip(&["-n", &ns, "link", "set", dev, "up"]);
            }
        }
        let certs = Command::new(binary("hexapod"))
            .args(["certs", "init"])
            .arg(hosts.certs())
            .args(["--robot", ROBOT_ID])
            .args(["--host", &robot_address(1), "--host", &robot_address(2)])
            .output()
            .unwrap();
        assert!(certs.status.success(), "{certs:?}");
        hosts
    }

    fn ns(&self, host: &str) -> String {
        format!("{}-{host}", self.tag)
    }

    fn veth(&self, link: u8, side: char) -> String {
        format!("{}l{link}{side}", self.tag)
    }

    fn certs(&self) -> PathBuf {
        self.dir.join("certs")
    }

    /// The hub as another host dials it: over link 1 from compute, 2 from the operator.
    fn hub_from(&self, host: &str) -> String {
        let link = if host == "compute" { 1 } else { 2 };
        format!("{}/{}:{HUB_PORT}", self.scheme, robot_address(link))
    }

    fn command(&self, host: &str, program: &str) -> Command {
        let mut command = Command::new("ip");
        command
            .args(["netns", "exec", &self.ns(host)])
            .arg(binary(program))
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null());
        command
    }

    /// Start `program args` in `host`, its stderr kept in the run's directory.
    fn spawn(&mut self, host: &str, program: &str, args: &[String]) {
        std::fs::create_dir_all(&self.dir).unwrap();
        let log = std::fs::File::create(self.dir.join(format!("{host}-{program}.log"))).unwrap();
        let child = self
            .command(host, program)
            .args(args)
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .unwrap();
        self.children.push((format!("{host}/{program}"), child));
    }

    /// The tool arguments every process and tool of `host` connects with.
    fn session_args(&self, host: &str) -> Vec<String> {
        let endpoint = if host == "robot" {
            format!("{}/127.0.0.1:{HUB_PORT}", self.scheme)
        } else {
            self.hub_from(host)
        };
        let mut args = vec![
            "--config-dir".into(),
            self.config.display().to_string(),
            "--connect".into(),
            endpoint,
        ];
        args.extend(self.certs_args());
        args
    }

    /// `--certs DIR` under TLS, nothing over plain TCP.
    fn certs_args(&self) -> Vec<String> {
        if self.scheme == "tls" {
            vec!["--certs".into(), self.certs().display().to_string()]
        } else {
            Vec::new()
        }
    }

    /// The robot (hub, servo, perception and the simulated hardware on flat ground) and the
    /// planner on the compute host.
    fn bring_up(&mut self) -> (f64, f64) {
        let terrain = hexapod_terrain::named_or_file("flat", 1, &Default::default()).unwrap();
        let (x0, _, y0, y1) = terrain.extent_m();
        let start = (x0 + 1.0, (y0 + y1) / 2.0);
        let start_arg = format!("{},{},0", start.0, start.1);
        let config = self.config.display().to_string();
        let owned = |a: &[&str]| a.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let mut robot = owned(&[
            "up",
            "--config-dir",
            &config,
            "--role",
            "robot",
            "--can",
            "virtual",
            "--start",
            &start_arg,
            "--hub-listen",
            &format!("{}/0.0.0.0:{HUB_PORT}", self.scheme),
        ]);
        robot.extend(self.certs_args());
        self.spawn("robot", "hexapod", &robot);
        let mut sim = owned(&[
            "--terrain",
            "flat",
            "--start",
            &start_arg,
            "--transport",
            "virtual",
        ]);
        sim.extend(self.session_args("robot"));
        self.spawn("robot", "hexapod-sim", &sim);
        let mut compute = owned(&[
            "up",
            "--config-dir",
            &config,
            "--role",
            "compute",
            "--connect",
            &self.hub_from("compute"),
        ]);
        compute.extend(self.certs_args());
        self.spawn("compute", "hexapod", &compute);
        start
    }

    /// Run a tool in `host` to its end.
    fn run(&self, host: &str, args: &[&str]) -> Output {
        self.command(host, "hexapod")
            .args(args)
            .args(self.session_args(host))
            .output()
            .unwrap()
    }

    /// `hexapod echo KEY` in `host`: each message's JSON, as it comes.
    fn echo(&mut self, host: &str, key: &str) -> Receiver<Value> {
        let mut child = self
            .command(host, "hexapod")
            .args(["echo", key])
            .args(self.session_args(host))
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let stdout = child.stdout.take().unwrap();
        let (tx, rx) = channel();
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(stdout)
                .lines()
                .map_while(Result::ok)
            {
                if let Ok(value) = serde_json::from_str::<Value>(&line) {
                    if tx.send(value).is_err() {
                        break;
                    }
                }
            }
        });
        self.children.push((format!("{host}/echo {key}"), child));
        rx
    }

    fn logs(&self) -> String {
        let mut all = String::new();
        for entry in std::fs::read_dir(&self.dir).into_iter().flatten().flatten() {
            let path = entry.path();
            if path.extension().is_some_and(|e| e == "log") {
                let text = std::fs::read_to_string(&path).unwrap_or_default();
                all.push_str(&format!("== {}\n{}\n", path.display(), text));
            }
        }
        all
    }

    /// The warnings and errors of every process's log.
    fn warnings(&self) -> String {
        self.logs()
            .lines()
            .filter(|l| l.starts_with("==") || l.contains("WARN") || l.contains("ERROR"))
            .collect::<Vec<_>>()
            .join("\n")
    }

    /// Processes still running in any of the namespaces.
    fn pids(&self) -> Vec<String> {
        ["robot", "compute", "operator"]
            .iter()
            .flat_map(|host| {
                let out = Command::new("ip")
                    .args(["netns", "pids", &self.ns(host)])
                    .output()
                    .map(|o| String::from_utf8_lossy(&o.stdout).into_owned())
                    .unwrap_or_default();
                out.split_whitespace()
                    .map(str::to_owned)
                    .collect::<Vec<_>>()
            })
            .collect()
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        // The launchers first, by SIGTERM: they stop their processes in order.
        for (_, child) in &mut self.children {
            let pid = nix::unistd::Pid::from_raw(child.id() as i32);
            let _ = nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGTERM);
        }
        let deadline = Instant::now() + Duration::from_secs(15);
        while Instant::now() < deadline && !self.pids().is_empty() {
            std::thread::sleep(Duration::from_millis(200));
        }
        for pid in self.pids() {
            let _ = Command::new("kill").args(["-9", &pid]).status();
        }
        for (_, child) in &mut self.children {
            let _ = child.wait();
        }
        for host in ["robot", "compute", "operator"] {
            let _ = Command::new("ip")
                .args(["netns", "del", &self.ns(host)])
                .status();
        }
        let _ = std::fs::remove_dir_all(&self.dir);
        let _ = std::fs::remove_dir_all(&self.config);
    }
}

/// After a test: no namespace of the run left, and no process of it.
fn assert_nothing_left(tag: &str) {
    let out = Command::new("ip").args(["netns", "list"]).output().unwrap();
    let list = String::from_utf8_lossy(&out.stdout);
    assert!(
        !list.lines().any(|l| l.starts_with(tag)),
        "namespaces left: {list}"
    );
}

/// Wait for a message of `rx` that `pick` takes, within `within`.
fn wait_for<T>(
    rx: &Receiver<Value>,
    within: Duration,
    mut pick: impl FnMut(&Value) -> Option<T>,
) -> Option<T> {
    let deadline = Instant::now() + within;
    while let Ok(value) = rx.recv_timeout(deadline.saturating_duration_since(Instant::now())) {
        if let Some(found) = pick(&value) {
            return Some(found);
        }
    }
    None
}

/// Wait for the servo's first status (it publishes one a second once its drives are up).
fn wait_for_the_servo(hosts: &mut Hosts) -> Receiver<Value> {
    let statuses = hosts.echo("operator", &format!("hexapod/{ROBOT_ID}/servo/status"));
    let up = wait_for(&statuses, Duration::from_secs(120), |v| {
        v["message"]["fault"].is_null().then_some(())
    });
    assert!(up.is_some(), "no servo status\n{}", hosts.logs());
    statuses
}

#[test]
#[ignore = "root and network namespaces; run by tests/deploy/run"]
fn the_walk_reaches_an_operators_goal_across_three_hosts_over_mutual_tls() {
    let mut hosts = Hosts::new("walk");
    let tag = hosts.tag.clone();
    let start = hosts.bring_up();
    let statuses = hosts.echo("operator", &format!("hexapod/{ROBOT_ID}/planner/status"));
    let plans = hosts.echo("operator", &format!("hexapod/{ROBOT_ID}/planner/step_plan"));
    wait_for_the_servo(&mut hosts);
    // The planner stands until it has a goal.
    std::thread::sleep(Duration::from_secs(5));
    assert!(
        plans.try_iter().next().is_none(),
        "a plan before any goal\n{}",
        hosts.logs()
    );
    let goal = format!("{},{}", start.0 + 1.2, start.1);
    let out = hosts.run("operator", &["goal", &goal]);
    assert!(
        out.status.success(),
        "hexapod goal: {out:?}\n{}",
        hosts.logs()
    );
    let reached = wait_for(&statuses, Duration::from_secs(300), |v| {
        (v["message"]["state"] == "goal_reached").then(|| v["message"]["step_index"].as_u64())
    });
    let steps = reached.flatten();
    assert!(
        steps.is_some_and(|s| s >= 3),
        "the goal was not reached: {steps:?}\n{}",
        hosts.logs()
    );
    // Every link of the hub is TLS, the compute host's among them.
    let links = hosts.run("operator", &["monitor", "--links", "--duration", "1.5"]);
    let text = String::from_utf8_lossy(&links.stdout);
    assert!(links.status.success(), "{links:?}");
    assert!(
        text.contains("hexapod-planner") && text.contains("10.203.1.2"),
        "{text}"
    );
    assert!(!text.contains("tcp/"), "a plain link: {text}");
    drop(hosts);
    assert_nothing_left(&tag);
}

#[test]
#[ignore = "root and network namespaces; run by tests/deploy/run"]
fn a_client_without_a_certificate_gets_no_session_from_another_host() {
    let mut hosts = Hosts::new("anon");
    let tag = hosts.tag.clone();
    hosts.bring_up();
    // The hub answers with a certificate...
    let with = hosts.run("operator", &["monitor", "--links", "--duration", "1.5"]);
    assert!(with.status.success(), "{with:?}\n{}", hosts.logs());
    // ...and refuses one that presents none: a client's configuration trusting the robot's
    // authority (so TLS itself succeeds) with no certificate of its own.
    let bare = hosts.dir.join("bare.json5");
    let ca = hosts.certs().join("ca.pem");
    std::fs::write(
        &bare,
        format!(
            "{{ mode: \"client\", connect: {{ endpoints: [\"{}\"], timeout_ms: 3000 }}, \
             scouting: {{ multicast: {{ enabled: false }} }}, \
             transport: {{ link: {{ tls: {{ root_ca_certificate: \"{}\" }} }} }} }}",
            hosts.hub_from("operator"),
            ca.display()
        ),
    )
    .unwrap();
    let out = hosts
        .command("operator", "hexapod")
        .args(["monitor", "--links", "--duration", "1.5", "--config-dir"])
        .arg(&hosts.config)
        .arg("--zenoh-config")
        .arg(&bare)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success(),
        "a client without a certificate got a session: {out:?}"
    );
    assert!(stderr.contains("hub"), "{stderr}");
    drop(hosts);
    assert_nothing_left(&tag);
}

/// Stop a tool by SIGINT (a recorder finishes its file) and wait for it.
fn interrupt(child: &mut Child) {
    let pid = nix::unistd::Pid::from_raw(child.id() as i32);
    let _ = nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGINT);
    let _ = child.wait();
}

/// The steps of the plans seen in the robot's namespace within `window`.
fn plans_within(rx: &Receiver<Value>, window: Duration) -> Vec<u64> {
    let deadline = Instant::now() + window;
    let mut steps = Vec::new();
    while let Ok(v) = rx.recv_timeout(deadline.saturating_duration_since(Instant::now())) {
        steps.extend(v["message"]["step_index"].as_u64());
    }
    steps
}

#[test]
#[ignore = "root and network namespaces; run by tests/deploy/run"]
fn plans_replayed_with_the_operators_certificate_never_reach_the_servo() {
    let mut hosts = Hosts::new("forge");
    let tag = hosts.tag.clone();
    let start = hosts.bring_up();
    let statuses = hosts.echo("operator", &format!("hexapod/{ROBOT_ID}/planner/status"));
    let servo_status = wait_for_the_servo(&mut hosts);
    // Record the first plans from the operator's laptop (the recorder's certificate).
    let recording = hosts.dir.join("plans.mcap");
    let mut recorder = hosts
        .command("operator", "hexapod")
        .args(["record", "-o"])
        .arg(&recording)
        .arg(format!("hexapod/{ROBOT_ID}/planner/step_plan"))
        .args(hosts.session_args("operator"))
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let goal = format!("{},{}", start.0 + 2.0, start.1);
    let out = hosts.run("operator", &["goal", &goal]);
    assert!(
        out.status.success(),
        "hexapod goal: {out:?}\n{}",
        hosts.logs()
    );
    let step_of = |v: &Value| {
        (v["message"]["state"] == "planned")
            .then(|| v["message"]["step_index"].as_u64())
            .flatten()
    };
    let planned = wait_for(&statuses, Duration::from_secs(240), |v| {
        step_of(v).filter(|s| *s >= 3)
    });
    assert!(planned.is_some(), "no step 3\n{}", hosts.logs());
    interrupt(&mut recorder);
    // What reaches the robot: plans on the servo's key, seen in the robot's namespace.
    let servo_side = hosts.echo("robot", &format!("hexapod/{ROBOT_ID}/planner/step_plan"));
    let counts = |within: Duration| {
        let deadline = Instant::now() + within;
        let mut last = None;
        while let Ok(v) =
            servo_status.recv_timeout(deadline.saturating_duration_since(Instant::now()))
        {
            last = Some((
                v["message"]["plans_received"].as_u64().unwrap(),
                v["message"]["plans_refused"].as_u64().unwrap(),
            ));
        }
        last.expect("servo statuses")
    };
    let (_, refused_before) = counts(Duration::from_secs(2));
    // The operator replays the old steps' plans onto the live robot: the hub drops them.
    let replay = |identity: &str| {
        let out = hosts
            .command("operator", "hexapod")
            .args(["replay"])
            .arg(&recording)
            .args(["--rate", "4", "--identity", identity])
            .args(hosts.session_args("operator"))
            .output()
            .unwrap();
        assert!(out.status.success(), "replay: {out:?}");
    };
    replay("operator");
    let seen = plans_within(&servo_side, Duration::from_secs(2));
    let (_, refused_after) = counts(Duration::from_secs(1));
    assert!(
        seen.iter().all(|s| *s >= 3),
        "old plans reached the robot: steps {seen:?}"
    );
    assert_eq!(
        refused_after,
        refused_before,
        "the servo refused plans it was sent\n{}",
        hosts.warnings()
    );
    // The walk goes on to the goal.
    let reached = wait_for(&statuses, Duration::from_secs(300), |v| {
        (v["message"]["state"] == "goal_reached").then_some(())
    });
    assert!(
        reached.is_some(),
        "the goal was not reached\n{}",
        hosts.logs()
    );
    // The same replay with the planner's certificate crosses the hub, and the servo refuses
    // every old plan by itself: the test sees what it looks for.
    replay("planner");
    let seen = plans_within(&servo_side, Duration::from_secs(2));
    let (_, refused_forged) = counts(Duration::from_secs(1));
    assert!(
        seen.iter().any(|s| *s < 3),
        "the control replay was not seen: {seen:?}"
    );
    assert!(refused_forged > refused_after, "the servo took old plans");
    drop(hosts);
    assert_nothing_left(&tag);
}

/// Give the robot a goal `ahead_m` in front of its start and wait until the planner has
/// planned step `step` toward it: the robot is walking.
fn walking(hosts: &mut Hosts, start: (f64, f64), ahead_m: f64, step: u64) -> Receiver<Value> {
    let statuses = hosts.echo("operator", &format!("hexapod/{ROBOT_ID}/planner/status"));
    let goal = format!("{},{}", start.0 + ahead_m, start.1);
    let out = hosts.run("operator", &["goal", &goal]);
    assert!(
        out.status.success(),
        "hexapod goal: {out:?}\n{}",
        hosts.logs()
    );
    let planned = wait_for(&statuses, Duration::from_secs(240), |v| {
        (v["message"]["state"] == "planned"
            && v["message"]["step_index"]
                .as_u64()
                .is_some_and(|s| s >= step))
        .then_some(())
    });
    assert!(planned.is_some(), "no step {step}\n{}", hosts.logs());
    statuses
}

/// Wait for the planner's `goal_reached`: the step it was reached at.
fn goal_reached(hosts: &Hosts, statuses: &Receiver<Value>) -> u64 {
    let reached = wait_for(statuses, Duration::from_secs(300), |v| {
        (v["message"]["state"] == "goal_reached").then(|| v["message"]["step_index"].as_u64())
    });
    reached
        .flatten()
        .unwrap_or_else(|| panic!("the goal was not reached\n{}", hosts.logs()))
}

/// One bus's share of a servo burst on the virtual buses, as `hexapod echo` shows it: when it
/// arrived, whether it carries the SYNC, and the controlword of each RPDO1 in it.
struct Burst {
    received_ns: u64,
    sync: bool,
    controlwords: Vec<u16>,
}

/// The servo's bursts, bus by bus: each message on the buses' key holds one sender's frames
/// of a cycle for every bus it is on.
fn bursts_by_bus(lines: &[Value]) -> std::collections::BTreeMap<String, Vec<Burst>> {
    let mut by_bus: std::collections::BTreeMap<String, Vec<Burst>> = Default::default();
    for line in lines {
        let Some(buses) = line["can"].as_object() else {
            continue;
        };
        for (bus, frames) in buses {
            let mut burst = Burst {
                received_ns: line["received_ns"].as_u64().unwrap_or(0),
                sync: false,
                controlwords: Vec::new(),
            };
            for frame in frames.as_array().into_iter().flatten() {
                let id =
                    u16::from_str_radix(frame["id"].as_str().unwrap().trim_start_matches("0x"), 16)
                        .unwrap();
                let data = frame["data"].as_str().unwrap();
                burst.sync |= id == 0x080;
                // RPDO1 (0x200 + node): the controlword first, little-endian.
                if (0x201..=0x27F).contains(&id) && data.len() >= 4 {
                    let word = u16::from_str_radix(&data[..4], 16).unwrap();
                    burst.controlwords.push(word.swap_bytes());
                }
            }
            // The drives' answers share the key: only the servo's bursts carry RPDOs.
            if !burst.controlwords.is_empty() {
                by_bus.entry(bus.to_owned()).or_default().push(burst);
            }
        }
    }
    by_bus
}

const QUICK_STOP: u16 = 0x0002;
const ENABLE_OPERATION: u16 = 0x000F;

#[test]
#[ignore = "root and network namespaces; run by tests/deploy/run"]
fn an_operators_stop_quick_stops_every_drive_within_a_cycle_of_reaching_the_servo() {
    let mut hosts = Hosts::new("stop");
    let tag = hosts.tag.clone();
    let start = hosts.bring_up();
    let servo_status = wait_for_the_servo(&mut hosts);
    walking(&mut hosts, start, 2.0, 1);
    // The six buses as the robot's computer carries them, and the truth of the drives.
    let can = hosts.echo("robot", &format!("hexapod/{ROBOT_ID}/can/*"));
    let truth = hosts.echo("robot", &format!("hexapod/{ROBOT_ID}/sim/truth"));
    std::thread::sleep(Duration::from_secs(1));
    let out = hosts.run("operator", &["stop"]);
    assert!(
        out.status.success(),
        "hexapod stop: {out:?}\n{}",
        hosts.logs()
    );
    let ns = |t: &Value| t["sec"].as_u64().unwrap() * 1_000_000_000 + t["nsec"].as_u64().unwrap();
    // The acknowledgement: the command's stamp (when it left the laptop), and the status's own,
    // the stamp of the servo's cycle that took it, the first after it arrived (the servo's
    // core tests hold it to that).
    let stopped = wait_for(&servo_status, Duration::from_secs(10), |v| {
        let m = &v["message"];
        (m["operator_ack"]["verb"] == "stop").then(|| {
            (
                ns(&m["operator_ack"]["timestamp"]),
                ns(&m["header"]["timestamp"]),
                m["fault"].as_str().unwrap_or_default().to_owned(),
            )
        })
    });
    let (sent_ns, acted_ns, fault) = stopped.expect("the stop acknowledged");
    assert!(fault.contains("stopped by the operator"), "{fault}");
    std::thread::sleep(Duration::from_secs(2));
    let lines: Vec<Value> = can.try_iter().collect();
    let buses = bursts_by_bus(&lines);
    assert_eq!(buses.len(), 6, "buses seen: {:?}", buses.keys());
    let cycle_ns = 1_000_000_000 / 250;
    let mut first_stops = Vec::new();
    for (bus, bursts) in &buses {
        let at = bursts
            .iter()
            .position(|b| b.controlwords.contains(&QUICK_STOP))
            .unwrap_or_else(|| panic!("{bus}: no quick stop"));
        let stop = &bursts[at];
        // Every drive of the bus in the same burst, with the SYNC that makes it take effect,
        // and nothing enabled after it.
        assert!(
            stop.sync && stop.controlwords.iter().all(|w| *w == QUICK_STOP),
            "{bus}: {:?}",
            stop.controlwords
        );
        assert_eq!(stop.controlwords.len(), 3, "{bus}");
        assert!(
            bursts[at..]
                .iter()
                .all(|b| !b.controlwords.contains(&ENABLE_OPERATION)),
            "{bus}: a drive enabled again after the quick stop"
        );
        // On the wire in the cycle that took the command: no cycle of the servo's went out
        // between that cycle and the quick stop (the echo's own latency given a cycle: the
        // cycle before it may reach the echo after its stamp).
        let cycles_between = bursts[..at]
            .iter()
            .filter(|b| b.sync && b.received_ns > acted_ns + cycle_ns)
            .count();
        assert_eq!(
            cycles_between, 0,
            "{bus}: {cycles_between} cycles between the servo's taking the stop and the quick stop"
        );
        assert!(
            stop.received_ns >= acted_ns,
            "{bus}: a quick stop before the stop"
        );
        first_stops.push(stop.received_ns);
    }
    // The same cycle on every bus.
    let spread_ns = first_stops.iter().max().unwrap() - first_stops.iter().min().unwrap();
    assert!(
        spread_ns < cycle_ns,
        "the quick stops spread over {spread_ns} ns"
    );
    // From the laptop to the wire: the trip through two veth links and the hub, and the
    // servo's cycle. A figure, bounded loosely (a loaded machine).
    let trip_ms = (*first_stops.iter().min().unwrap() as f64 - sent_ns as f64) / 1e6;
    eprintln!("deploy: quick stop on the wire {trip_ms:.1} ms after the operator sent it");
    assert!(trip_ms < 100.0, "the stop took {trip_ms} ms to the wire");
    // The drives stand still: their screws no longer move a second after.
    let screws: Vec<Vec<f64>> = truth
        .try_iter()
        .filter_map(|v| {
            let received = v["received_ns"].as_u64()?;
            (received > first_stops[0] + 1_000_000_000).then(|| {
                v["message"]["screws_m"]
                    .as_array()
                    .into_iter()
                    .flatten()
                    .flat_map(|leg| leg.as_array().cloned().unwrap_or_default())
                    .filter_map(|s| s.as_f64())
                    .collect()
            })
        })
        .collect();
    assert!(screws.len() >= 2, "{} truths after the stop", screws.len());
    let (first, last) = (&screws[0], &screws[screws.len() - 1]);
    assert_eq!(first.len(), 18);
    for (k, (a, b)) in first.iter().zip(last).enumerate() {
        assert!(
            (a - b).abs() < 1e-4,
            "screw {k} moved {} m after the stop",
            (a - b).abs()
        );
    }
    drop(hosts);
    assert_nothing_left(&tag);
}

/// The process ids in `host` of `program`.
fn pids_of(hosts: &Hosts, host: &str, program: &str) -> Vec<i32> {
    let out = Command::new("ip")
        .args(["netns", "pids", &hosts.ns(host)])
        .output()
        .unwrap();
    String::from_utf8_lossy(&out.stdout)
        .split_whitespace()
        .filter_map(|p| p.parse::<i32>().ok())
        .filter(|p| {
            std::fs::read_to_string(format!("/proc/{p}/comm"))
                .is_ok_and(|c| c.trim() == program.chars().take(15).collect::<String>())
        })
        .collect()
}

#[test]
#[ignore = "root and network namespaces; run by tests/deploy/run"]
fn the_planner_killed_on_the_compute_host_is_restarted_and_the_walk_reaches_its_goal() {
    let mut hosts = Hosts::new("kill");
    let tag = hosts.tag.clone();
    let start = hosts.bring_up();
    wait_for_the_servo(&mut hosts);
    let statuses = walking(&mut hosts, start, 1.2, 1);
    let planners = pids_of(&hosts, "compute", "hexapod-planner");
    assert_eq!(planners.len(), 1, "{planners:?}");
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(planners[0]),
        nix::sys::signal::Signal::SIGKILL,
    )
    .unwrap();
    let steps = goal_reached(&hosts, &statuses);
    assert!(steps >= 3, "reached at step {steps}");
    let again = pids_of(&hosts, "compute", "hexapod-planner");
    assert!(
        again.len() == 1 && again[0] != planners[0],
        "planner {planners:?}, now {again:?}"
    );
    let log = std::fs::read_to_string(hosts.dir.join("compute-hexapod.log")).unwrap();
    assert!(
        log.contains("hexapod-planner exited") && log.contains("restarting"),
        "{log}"
    );
    drop(hosts);
    assert_nothing_left(&tag);
}

#[test]
#[ignore = "root and network namespaces; run by tests/deploy/run"]
fn the_robot_compute_link_down_for_two_seconds_and_up_again_the_walk_goes_on() {
    let mut hosts = Hosts::new("link");
    let tag = hosts.tag.clone();
    let start = hosts.bring_up();
    wait_for_the_servo(&mut hosts);
    let statuses = walking(&mut hosts, start, 1.5, 1);
    let planner = pids_of(&hosts, "compute", "hexapod-planner");
    let dev = hosts.veth(1, 'r');
    let robot = hosts.ns("robot");
    ip(&["-n", &robot, "link", "set", &dev, "down"]);
    std::thread::sleep(Duration::from_secs(2));
    ip(&["-n", &robot, "link", "set", &dev, "up"]);
    let steps = goal_reached(&hosts, &statuses);
    assert!(steps >= 3, "reached at step {steps}");
    // The planner is the one it was (no restart needed), still linked over TLS.
    assert_eq!(pids_of(&hosts, "compute", "hexapod-planner"), planner);
    let links = hosts.run("operator", &["monitor", "--links", "--duration", "1.5"]);
    let text = String::from_utf8_lossy(&links.stdout);
    assert!(
        text.contains("hexapod-planner") && text.contains("10.203.1.2"),
        "{text}"
    );
    drop(hosts);
    assert_nothing_left(&tag);
}

/// CPU seconds (user and system) of each program running in `host`, by name.
fn cpu_s_by_program(hosts: &Hosts, host: &str) -> std::collections::BTreeMap<String, f64> {
    let ticks_per_s = 100.0; // USER_HZ, what /proc/<pid>/stat counts in on Linux
    let out = Command::new("ip")
        .args(["netns", "pids", &hosts.ns(host)])
        .output()
        .unwrap();
    let mut by_program = std::collections::BTreeMap::new();
    for pid in String::from_utf8_lossy(&out.stdout).split_whitespace() {
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
            continue;
        };
        // `pid (comm) state ...`: the fields after the command's closing parenthesis.
        let Some((head, rest)) = stat.rsplit_once(") ") else {
            continue;
        };
        let program = head.split_once(" (").map_or("?", |(_, c)| c).to_owned();
        let fields: Vec<&str> = rest.split_whitespace().collect();
        let (utime, stime) = (fields[11].parse::<f64>(), fields[12].parse::<f64>());
        if let (Ok(u), Ok(s)) = (utime, stime) {
            *by_program.entry(program).or_insert(0.0) += (u + s) / ticks_per_s;
        }
    }
    by_program
}

/// One walk of the three hosts over `scheme` to a goal 3 m ahead: the servo's plan latency
/// percentiles (p50, p99, count) and each program's CPU share (CPU seconds per wall second).
fn bench_walk(scheme: &'static str) -> ((f64, f64, u64), Vec<(String, f64)>) {
    let mut hosts = Hosts::over(&format!("b{scheme}"), scheme);
    let tag = hosts.tag.clone();
    let began = Instant::now();
    let start = hosts.bring_up();
    let servo_status = wait_for_the_servo(&mut hosts);
    let statuses = walking(&mut hosts, start, 3.0, 0);
    goal_reached(&hosts, &statuses);
    let wall_s = began.elapsed().as_secs_f64();
    let mut shares: Vec<(String, f64)> = Vec::new();
    for host in ["robot", "compute"] {
        for (program, cpu_s) in cpu_s_by_program(&hosts, host) {
            shares.push((format!("{host}/{program}"), cpu_s / wall_s));
        }
    }
    // The newest status: a second's wait for one more, then the last of those queued.
    std::thread::sleep(Duration::from_millis(1500));
    let newest = servo_status.try_iter().last().expect("a servo status");
    let m = &newest["message"];
    let latency = (
        m["plan_latency_p50_ms"].as_f64().unwrap(),
        m["plan_latency_p99_ms"].as_f64().unwrap(),
        m["plan_latencies"].as_u64().unwrap(),
    );
    drop(hosts);
    assert_nothing_left(&tag);
    (latency, shares)
}

/// Benchmark (tests/deploy/run --bench): the same walk over mutual TLS and over plain TCP, one
/// after the other in the same run. Prints the plan latency from the planner on the compute
/// host to the servo on the robot's, and each process's CPU share; asserts only that both
/// walks got there and measured something.
#[test]
#[ignore = "a benchmark; run by tests/deploy/run --bench"]
fn bench_plan_latency_and_cpu_over_tls_beside_tcp() {
    let (tcp_latency, tcp_cpu) = bench_walk("tcp");
    let (tls_latency, tls_cpu) = bench_walk("tls");
    assert!(tcp_latency.2 > 0 && tls_latency.2 > 0, "no plan latencies");
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!("bench: plan latency, planner (compute) to servo (robot), over the veth link");
    for (name, (p50, p99, n)) in [("tcp", tcp_latency), ("tls", tls_latency)] {
        println!("bench:   {name}: p50 {p50:.2} ms, p99 {p99:.2} ms over {n} plans");
    }
    println!("bench: CPU share (CPU s per wall s) by process, tcp beside tls");
    for (name, tcp_share) in &tcp_cpu {
        let tls_share = tls_cpu
            .iter()
            .find(|(n, _)| n == name)
            .map_or(f64::NAN, |(_, s)| *s);
        println!("bench:   {name:32} tcp {tcp_share:.3}  tls {tls_share:.3}");
    }
    let total = |c: &[(String, f64)]| c.iter().map(|(_, s)| s).sum::<f64>();
    println!(
        "bench:   {:32} tcp {:.3}  tls {:.3}",
        "all",
        total(&tcp_cpu),
        total(&tls_cpu)
    );
    println!("bench: load average at the end: {}", load.trim());
}
