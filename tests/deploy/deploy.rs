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
        let tag = format!("hx{}{tag}", std::process::id() % 10_000);
        let hosts = Self {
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
        format!("tls/{}:{HUB_PORT}", robot_address(link))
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
            format!("tls/127.0.0.1:{HUB_PORT}")
        } else {
            self.hub_from(host)
        };
        vec![
            "--config-dir".into(),
            self.config.display().to_string(),
            "--connect".into(),
            endpoint,
            "--certs".into(),
            self.certs().display().to_string(),
        ]
    }

    /// The robot (hub, servo, perception and the simulated hardware on flat ground) and the
    /// planner on the compute host.
    fn bring_up(&mut self) -> (f64, f64) {
        let terrain = hexapod_terrain::named_or_file("flat", 1).unwrap();
        let (x0, _, y0, y1) = terrain.extent_m();
        let start = (x0 + 1.0, (y0 + y1) / 2.0);
        let start_arg = format!("{},{},0", start.0, start.1);
        let config = self.config.display().to_string();
        let certs = self.certs().display().to_string();
        let owned = |a: &[&str]| a.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        self.spawn(
            "robot",
            "hexapod",
            &owned(&[
                "up",
                "--config-dir",
                &config,
                "--role",
                "robot",
                "--can",
                "virtual",
                "--start",
                &start_arg,
                "--certs",
                &certs,
                "--hub-listen",
                &format!("tls/0.0.0.0:{HUB_PORT}"),
            ]),
        );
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
        self.spawn(
            "compute",
            "hexapod",
            &owned(&[
                "up",
                "--config-dir",
                &config,
                "--role",
                "compute",
                "--connect",
                &self.hub_from("compute"),
                "--certs",
                &certs,
            ]),
        );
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
        refused_after, refused_before,
        "the servo refused plans it was sent"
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
