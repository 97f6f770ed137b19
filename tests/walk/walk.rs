//! End to end: `hexapod sim` walks the whole stack (sim, servo, perception, planner as separate
//! processes over Zenoh) over the paper's terrains, and the checks come from the simulator's own
//! measurements in the report. Ignored by a plain `cargo test` (minutes each, and the MCAP check
//! needs the Python reader); `tests/walk/run` builds the release binaries, provisions the
//! reader and runs them.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use hexapod_model::config::{load_file, PlannerConfig, RobotConfig};
use hexapod_system_tests::{binary, shipped_config};
use serde_json::Value;

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("hexapod-walk-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// Run `hexapod sim` to its end; the report and the progress lines.
fn walk(terrain: &str, extra: &[&str]) -> (Value, String, Option<i32>) {
    let report = scratch(&format!("{terrain}.json"));
    let output = Command::new(binary("hexapod"))
        .args(["sim", "--hub-listen", "tcp/127.0.0.1:0", "--config-dir"])
        .arg(shipped_config())
        .args(["--terrain", terrain, "--report"])
        .arg(&report)
        .args(extra)
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .output()
        .expect("hexapod sim runs");
    let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
    let text = std::fs::read_to_string(&report)
        .unwrap_or_else(|e| panic!("no report ({e}); stderr:\n{stderr}"));
    (
        serde_json::from_str(&text).unwrap(),
        stderr,
        output.status.code(),
    )
}

/// D_stab (eq. 16), planner.toml's `program.stability_margin_m`: the least margin the paper
/// plans for, and so the least the walks may measure.
fn d_stab_m() -> f64 {
    let planner: PlannerConfig = load_file(&shipped_config().join("planner.toml")).unwrap();
    planner.program.stability_margin_m
}

/// The paper's claims for a walk (section 5): the goal reached in at least six steps with the
/// sim-measured margin at D_stab or more throughout (never a dip below it), no touchdown on an
/// edge, no foot slipped, nothing in the terrain, every screw in its bounds.
fn assert_safe_walk(report: &Value, stderr: &str, code: Option<i32>) {
    assert_safe_walk_of(report, stderr, code, 2.5, 6);
}

/// The sim-measured margin and every plan's validated margin at D_stab or more (the planner
/// validates D_stab itself at each of its milliseconds), no dip below it, no touchdown on an
/// edge, nothing in the terrain, every screw in its bounds, and none of `also_zero` either.
fn assert_margins_held(report: &Value, context: &str, also_zero: &[&str]) {
    let margin = report["min_stability_margin_m"].as_f64().unwrap();
    assert!(margin >= d_stab_m(), "margin {margin}: {context}");
    let planned = report["min_planned_margin_m"].as_f64().unwrap();
    assert!(planned >= d_stab_m(), "planned margin {planned}: {context}");
    let counts = [
        "margin_dips",
        "edge_touchdowns",
        "collisions",
        "penetrations",
        "screw_violations",
    ];
    for count in counts.iter().chain(also_zero) {
        assert_eq!(report[*count], 0, "{count}: {context}");
    }
}

/// As [`assert_safe_walk`], for a walk of more than `min_distance_m` in `min_steps` or more.
fn assert_safe_walk_of(
    report: &Value,
    stderr: &str,
    code: Option<i32>,
    min_distance_m: f64,
    min_steps: u64,
) {
    // The stderr first: it names what went wrong, and a long context is cut at its end.
    let context = format!("stderr:\n{stderr}\nreport {report}");
    assert_eq!(code, Some(0), "{context}");
    assert_eq!(report["reached_goal"], true, "{context}");
    assert!(report["failure"].is_null(), "{context}");
    let steps = report["steps"].as_u64().unwrap();
    assert!(steps >= min_steps, "{steps} steps: {context}");
    assert_margins_held(report, &context, &["slips"]);
    // The sim's screw ranges against the configured bounds, independently of its own check.
    let robot: RobotConfig = load_file(&shipped_config().join("robot.toml")).unwrap();
    let (lo, hi) = (robot.leg.screw_min_m, robot.leg.screw_max_m);
    let ranges = report["screw_range_m"].as_array().unwrap();
    assert_eq!(ranges.len(), 6);
    for (leg, screws) in ranges.iter().enumerate() {
        for (k, range) in screws.as_array().unwrap().iter().enumerate() {
            let (min, max) = (range[0].as_f64().unwrap(), range[1].as_f64().unwrap());
            assert!(
                min >= lo[k] - 1e-9 && max <= hi[k] + 1e-9 && min < max,
                "leg {} L{}: {min}..{max} outside {}..{}",
                leg + 1,
                k + 1,
                lo[k],
                hi[k]
            );
        }
    }
    assert!(
        report["distance_m"].as_f64().unwrap() > min_distance_m,
        "{context}"
    );
    assert!(report["plan_ms"]["p50"].as_f64().unwrap() > 0.0);
    // The in-loop figures: every process's CPU share (of one core; two cores in all), the
    // perception latency of the maps (a cloud takes at least its render), the speed.
    let cpu = report["cpu_share"].as_object().unwrap();
    for name in [
        "hexapod-sim",
        "hexapod-servo",
        "hexapod-perception",
        "hexapod-planner",
        "hexapod",
    ] {
        let share = cpu[name].as_f64().unwrap();
        assert!(share > 0.0 && share <= 2.0, "{name} CPU share {share}");
    }
    // The servo's control cycles over the whole run: their work inside the period at the
    // median, its percentiles in order.
    let cycle = &report["servo_cycle_time_us"];
    let at = |q: &str| cycle[q].as_f64().unwrap();
    let period_us = 1e6 / report["cycle_hz"].as_f64().unwrap();
    assert!(
        cycle["count"].as_u64().unwrap() > 0
            && at("p50") > 0.0
            && at("p50") <= at("p99")
            && at("p99") <= at("max")
            && at("p50") < period_us,
        "servo cycle time {cycle}"
    );
    let latency = &report["perception_latency_ms"];
    let (p50, max) = (
        latency["p50"].as_f64().unwrap(),
        latency["max"].as_f64().unwrap(),
    );
    assert!(p50 > 0.0 && p50 <= max, "perception latency {latency}");
    // Its stages, from perception's status: every frame fused took its camera time (the
    // rendering) and more on its way to the map, which the total holds.
    let stages = &report["perception_stages_ms"];
    assert!(stages["inputs_fused"].as_u64().unwrap() > 0, "{stages}");
    let stage = |name: &str, q: &str| stages[name][q].as_f64().unwrap();
    for name in [
        "camera",
        "transport",
        "decode",
        "pose_wait",
        "fuse",
        "publish",
    ] {
        assert!(
            stage(name, "p50") >= 0.0 && stage(name, "p50") <= stage(name, "max"),
            "{name}: {stages}"
        );
    }
    assert!(
        stage("camera", "p50") > 0.0 && stage("fuse", "p50") > 0.0,
        "{stages}"
    );
    assert!(
        stage("exposure_to_map", "p50") >= stage("camera", "p50"),
        "{stages}"
    );
    let speed = report["speed_m_s"].as_f64().unwrap();
    let expected = report["distance_m"].as_f64().unwrap() / report["duration_s"].as_f64().unwrap();
    assert!((speed - expected).abs() < 1e-9 && speed > 0.0);
}

fn python() -> PathBuf {
    PathBuf::from(
        std::env::var("HEXAPOD_PYTHON").expect(
            "HEXAPOD_PYTHON: a Python with the mcap package (tests/walk/run provisions one)",
        ),
    )
}

/// What one of the independent Python readers (`tests/walk/SCRIPT`) prints, as JSON.
fn python_reads(script: &str, args: &[&str]) -> Value {
    let output = Command::new(python())
        .arg(
            Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("walk")
                .join(script),
        )
        .args(args)
        .output()
        .expect("python runs");
    assert!(
        output.status.success(),
        "{script} failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    serde_json::from_slice(&output.stdout).unwrap()
}

/// The recording as the independent reader sees it.
fn read_recording(path: &Path) -> Value {
    python_reads("read_mcap.py", &[path.to_str().unwrap()])
}

#[test]
#[ignore = "minutes of walking; run by tests/walk/run"]
fn the_stack_crosses_clustered_obstacles_and_the_recording_reads_back() {
    let recording = scratch("obstacles.mcap");
    let record = recording.to_str().unwrap();
    let (report, stderr, code) = walk("obstacles", &["--record", record]);
    assert_safe_walk(&report, &stderr, code);
    assert_eq!(report["terrain"], "obstacles");

    let read = read_recording(&recording);
    // A walk's recording is over a gigabyte: keep it only when the reader failed.
    let _ = std::fs::remove_file(&recording);
    let channels = read["channels"].as_object().unwrap();
    let schema_of = |suffix: &str| -> (&str, &Value) {
        let (topic, channel) = channels
            .iter()
            .find(|(topic, _)| topic.ends_with(suffix))
            .unwrap_or_else(|| panic!("no channel {suffix} in {:?}", channels.keys()));
        (topic.as_str(), channel)
    };
    let expected = [
        ("sensors/depth/image", "foxglove.RawImage"),
        ("sensors/depth/calibration", "foxglove.CameraCalibration"),
        ("sensors/imu", "hexapod.Imu"),
        ("perception/elevation_map", "foxglove.Grid"),
        ("perception/status", "hexapod.PerceptionStatus"),
        ("planner/step_plan", "hexapod.StepPlan"),
        ("planner/debug/cost_map", "foxglove.Grid"),
        ("planner/debug/footholds", "hexapod.Footholds"),
        ("planner/debug/terrain_profiles", "hexapod.TerrainProfiles"),
        ("planner/status", "hexapod.PlannerStatus"),
        ("servo/state", "hexapod.RobotState"),
        ("servo/status", "hexapod.ServoStatus"),
        ("servo/step_complete", "hexapod.StepComplete"),
        ("sim/truth", "hexapod.SimTruth"),
        ("/tf", "foxglove.FrameTransform"),
        ("/scene/robot", "foxglove.SceneUpdate"),
        ("/scene/plan", "foxglove.SceneUpdate"),
        ("/scene/support", "foxglove.SceneUpdate"),
        ("/scene/footholds", "foxglove.SceneUpdate"),
        ("/scene/profiles", "foxglove.SceneUpdate"),
    ];
    assert_eq!(channels.len(), expected.len(), "{:?}", channels.keys());
    let steps = report["steps"].as_u64().unwrap();
    for (suffix, schema) in expected {
        let (topic, channel) = schema_of(suffix);
        assert_eq!(channel["schema"], schema, "{topic}");
        // The bulk keys travel as Foxglove's protobuf and the views are written so, decoded by
        // the reader both by Foxglove's published classes and by the recording's own
        // descriptor set; the rest is JSON.
        let (schema_encoding, message_encoding, mime) = if schema.starts_with("foxglove.") {
            ("protobuf", "protobuf", "application/protobuf")
        } else {
            ("jsonschema", "json", "application/json")
        };
        assert_eq!(channel["schema_encoding"], schema_encoding, "{topic}");
        assert_eq!(channel["message_encoding"], message_encoding, "{topic}");
        assert_eq!(channel["json_errors"], 0, "{topic}");
        assert_eq!(channel["protobuf_errors"], 0, "{topic}");
        assert!(channel["messages"].as_u64().unwrap() > 0, "{topic}");
        if !suffix.starts_with('/') {
            // Raw channels keep the Zenoh encoding that replay publishes again.
            let encoding = channel["metadata"]["zenoh_encoding"].as_str().unwrap();
            assert_eq!(encoding, format!("{mime};{schema}"), "{topic}");
        }
    }
    // One plan and one completion per step; the map and the depth images at record.toml's
    // 2 Hz over the walk (sent at 10 Hz).
    let duration_s = report["duration_s"].as_f64().unwrap();
    assert!(
        schema_of("servo/step_complete").1["messages"]
            .as_u64()
            .unwrap()
            >= steps
    );
    for suffix in ["perception/elevation_map", "sensors/depth/image"] {
        let channel = schema_of(suffix).1;
        let kept = channel["messages"].as_u64().unwrap() as f64;
        let span_s = channel["last_s"].as_f64().unwrap() - channel["first_s"].as_f64().unwrap();
        assert!(
            span_s > 0.9 * duration_s
                && (1.5 * span_s..=2.0 * span_s + 1.0).contains(&kept)
                && channel["min_gap_s"].as_f64().unwrap() > 0.3,
            "{suffix}: {kept} over {span_s} s of the {duration_s} s walk: {channel}"
        );
    }
    // The depth image as Foxglove's class decodes it: every field of foxglove.RawImage there,
    // and the camera's 320 x 240 pixels of 2 bytes.
    let (_, image) = schema_of("sensors/depth/image");
    let fields: Vec<&str> = image["first_fields"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f.as_str().unwrap())
        .collect();
    assert_eq!(
        fields,
        [
            "data",
            "encoding",
            "frame_id",
            "height",
            "step",
            "timestamp",
            "width"
        ]
    );
    assert_eq!(image["first_data_bytes"], 320 * 240 * 2);
    assert!(read["chunks"].as_u64().unwrap() > 1);
    let total: u64 = channels
        .values()
        .map(|c| c["messages"].as_u64().unwrap())
        .sum();
    assert_eq!(read["statistics_messages"].as_u64().unwrap(), total);
}

#[test]
#[ignore = "minutes of walking; run by tests/walk/run"]
fn the_stack_climbs_the_paper_stairs() {
    let (report, stderr, code) = walk("stairs", &[]);
    assert_safe_walk(&report, &stderr, code);
}

#[test]
#[ignore = "minutes of walking; run by tests/walk/run"]
fn the_stack_stands_up_on_rough_ground_and_walks_over_it() {
    // Off the rough terrain's level start pad, at (2.5, 0.3): the ground under the six RCMKM
    // feet spans 4.2 cm there (the robot could not be placed standing here before the
    // stand-up). It starts on its stand, the nearest foot 3 cm above the ground.
    let (report, stderr, code) = walk("rough", &["--start", "2.5,0.3,0"]);
    assert_safe_walk(&report, &stderr, code);
    // The stand let go once the feet carried the robot: not before the nearest foot had reached
    // down the stand's 3 cm at the extension speed (1.5 s), and by the end of the lift (the
    // furthest foot 7.2 cm down, 3.6 s, and the 1 cm lift), within seconds of the bring-up.
    let stood_up_s = report["stood_up_s"].as_f64().unwrap();
    assert!(
        (1.5..10.0).contains(&stood_up_s),
        "stood up after {stood_up_s} s: {stderr}"
    );
}

#[test]
#[ignore = "six walks; run by tests/walk/run"]
fn a_seeded_suite_of_six_terrains_is_walked_by_a_robot_that_is_not_its_model() {
    // The gated subset of `hexapod suite`: one terrain of each family, 2 m each, with the
    // paper's error levels in the true robot. The summary must say what each run's own report
    // says. Five families must succeed; the occluded ridge must succeed or fail safely: in one
    // run of two its step 5 program was infeasible at every attempt (open work, issue 18).
    let out = scratch("suite");
    let output = Command::new(binary("hexapod"))
        .args(["suite", "--config-dir"])
        .arg(shipped_config())
        .args(["--count", "6", "--seed", "1", "--truth", "paper"])
        .args(["--goal-distance", "2.0", "--out"])
        .arg(&out)
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .output()
        .expect("hexapod suite runs");
    let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
    let text = std::fs::read_to_string(out.join("summary.json"))
        .unwrap_or_else(|e| panic!("no summary ({e}); stderr:\n{stderr}"));
    let summary: Value = serde_json::from_str(&text).unwrap();
    let context = format!("summary {summary:#}\nstderr:\n{stderr}");
    let runs = summary["runs"].as_array().unwrap();
    let all_succeeded = runs.iter().all(|r| r["success"] == true);
    // The suite exits 0 exactly when every run succeeded, 2 when one did not.
    let code = if all_succeeded { 0 } else { 2 };
    assert_eq!(output.status.code(), Some(code), "{context}");
    assert_eq!(summary["totals"]["unsafe_failures"], 0, "{context}");
    let families: Vec<&str> = runs.iter().map(|r| r["family"].as_str().unwrap()).collect();
    assert_eq!(
        families,
        [
            "stairs",
            "obstacles",
            "rough-hills",
            "slope",
            "mixture",
            "occluded"
        ],
        "{context}"
    );
    for (k, run) in runs.iter().enumerate() {
        let name = format!("{k:02}-{}", families[k]);
        let report: Value = serde_json::from_str(
            &std::fs::read_to_string(out.join("runs").join(format!("{name}.json"))).unwrap(),
        )
        .unwrap();
        let context = format!("{name}: report {report:#}");
        assert_eq!(report["truth"]["preset"], "paper", "{context}");
        assert!(out.join("terrains").join(format!("{name}.asc")).is_file());
        for key in ["steps", "distance_m", "min_stability_margin_m", "slips"] {
            assert_eq!(run[key], report[key], "{name} {key}: {context}");
        }
        if families[k] == "occluded" && run["success"] != true {
            // Stopped standing on six feet, the margin never below D_stab, saying why.
            assert_eq!(run["failed_safely"], true, "{context}");
            assert_eq!(
                report["final_contacts"],
                Value::from(vec![true; 6]),
                "{context}"
            );
            assert!(report["failure"].is_string(), "{context}");
            assert_margins_held(&report, &context, &[]);
            eprintln!("{name}: failed safely: {}", report["failure"]);
            continue;
        }
        assert_eq!(run["success"], true, "{context}");
        assert_eq!(report["reached_goal"], true, "{context}");
        // The true robot's feet may slip (they are counted); nothing else may give.
        assert_margins_held(&report, &context, &[]);
        assert!(
            report["distance_m"].as_f64().unwrap() > 2.0 - 0.15 - 0.05,
            "{context}"
        );
        let slid_m: Vec<f64> = report["slid_m"]
            .as_array()
            .unwrap()
            .iter()
            .map(|d| d.as_f64().unwrap())
            .collect();
        assert_eq!(slid_m.len(), 6, "{context}");
        assert!(slid_m.iter().all(|d| *d >= 0.0), "{context}");
        let total_m = run["slid_m"].as_f64().unwrap();
        assert!(
            (total_m - slid_m.iter().sum::<f64>()).abs() < 1e-12,
            "{context}"
        );
    }
}

#[test]
#[ignore = "a walk of its own; run by tests/walk/run"]
fn a_walk_at_twice_the_wall_clock_keeps_every_process_in_step() {
    // Every process on the simulated clock: the clouds' stamps must match the poses', the
    // drives' heartbeats the servo's time-outs, the plans' durations the servo's cycles. Half
    // the cycle rate, so the loops do the wall-clock work of a normal walk.
    let started = Instant::now();
    let (report, stderr, code) = walk(
        "flat",
        &[
            "--time-scale",
            "2",
            "--cycle-hz",
            "125",
            "--goal-distance",
            "1.2",
            "--max-steps",
            "16",
        ],
    );
    let test_wall_s = started.elapsed().as_secs_f64();
    // The stderr first: it names what went wrong, and a long context is cut at its end.
    let context = format!("stderr:\n{stderr}\nreport {report}");
    assert_eq!(code, Some(0), "{context}");
    assert_eq!(report["reached_goal"], true, "{context}");
    assert_eq!(report["time_scale"], 2.0);
    let (sim_s, wall_s) = (
        report["duration_s"].as_f64().unwrap(),
        report["wall_s"].as_f64().unwrap(),
    );
    assert!((sim_s - 2.0 * wall_s).abs() < 1e-6 * sim_s, "{context}");
    // The walk took the test less wall time than it took the robot.
    assert!(
        test_wall_s < 0.75 * sim_s,
        "{test_wall_s} s of wall time for {sim_s} s simulated"
    );
    assert!(
        report["min_stability_margin_m"].as_f64().unwrap() >= d_stab_m(),
        "{context}"
    );
    for count in ["collisions", "penetrations", "screw_violations"] {
        assert_eq!(report[count], 0, "{count}: {context}");
    }
}

/// A `hexapod sim` running, its progress lines read on a thread.
struct Launched {
    launcher: std::process::Child,
    lines: std::sync::mpsc::Receiver<String>,
    reader: std::thread::JoinHandle<String>,
    report: PathBuf,
}

impl Launched {
    fn start(terrain: &str, extra: &[&str]) -> Self {
        let report = scratch(&format!("{terrain}-launched.json"));
        // A free port of its own; under --secure a TLS one.
        let listen = if extra.contains(&"--secure") {
            "tls/127.0.0.1:0"
        } else {
            "tcp/127.0.0.1:0"
        };
        let mut launcher = Command::new(binary("hexapod"))
            .args(["sim", "--hub-listen", listen, "--config-dir"])
            .arg(shipped_config())
            .args(["--terrain", terrain, "--report"])
            .arg(&report)
            .args(extra)
            .env("RUST_LOG", "info")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let stderr = launcher.stderr.take().unwrap();
        let (tx, lines) = std::sync::mpsc::channel::<String>();
        let reader = std::thread::spawn(move || {
            use std::io::BufRead;
            let mut all = String::new();
            for line in std::io::BufReader::new(stderr)
                .lines()
                .map_while(Result::ok)
            {
                let _ = tx.send(line.clone());
                all.push_str(&line);
                all.push('\n');
            }
            all
        });
        Self {
            launcher,
            lines,
            reader,
            report,
        }
    }

    /// Wait for a progress line starting with `prefix`; the line.
    fn wait_for(&self, prefix: &str, within: Duration) -> String {
        let deadline = Instant::now() + within;
        loop {
            let line = self
                .lines
                .recv_timeout(deadline.saturating_duration_since(Instant::now()))
                .unwrap_or_else(|_| panic!("no line `{prefix}` within {within:?}"));
            if line.starts_with(prefix) {
                return line;
            }
        }
    }

    /// The progress lines that came meanwhile.
    fn lines_so_far(&self) -> Vec<String> {
        self.lines.try_iter().collect()
    }

    /// Wait for the first line; the hub's endpoint from it (`... on tcp/...:PORT,`) and the
    /// run's certificates (`; certificates in DIR`), if any.
    fn hub_endpoint(&self) -> (String, Option<PathBuf>) {
        let line = self.wait_for("sim: ", Duration::from_secs(60));
        let at = line.find(" on t").expect("the endpoint on the first line") + 4;
        let endpoint = line[at..].split([',', ' ']).next().unwrap().to_string();
        let certs = line
            .split_once("; certificates in ")
            .map(|(_, dir)| PathBuf::from(dir.trim()));
        (endpoint, certs)
    }

    /// SIGKILL the run's one process named `name`.
    fn kill(&self, name: &str) {
        let pids = children_named(self.launcher.id(), name);
        assert_eq!(pids.len(), 1, "one {name} under the launcher: {pids:?}");
        nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(pids[0] as i32),
            nix::sys::signal::Signal::SIGKILL,
        )
        .unwrap();
    }

    /// Wait for the launcher; its exit code, the report and the whole log. No process of the
    /// run may be left.
    fn finish(mut self) -> (Option<i32>, Value, String) {
        let status = self.launcher.wait().unwrap();
        let log = self.reader.join().unwrap();
        let text = std::fs::read_to_string(&self.report)
            .unwrap_or_else(|e| panic!("no report ({e}):\n{log}"));
        std::thread::sleep(Duration::from_millis(500));
        for name in [
            "hexapod-sim",
            "hexapod-servo",
            "hexapod-perception",
            "hexapod-planner",
        ] {
            assert!(
                children_named(self.launcher.id(), name).is_empty(),
                "{name} outlived the launcher:\n{log}"
            );
        }
        (status.code(), serde_json::from_str(&text).unwrap(), log)
    }
}

#[test]
#[ignore = "a walk of its own; run by tests/walk/run"]
fn the_planner_and_the_perception_killed_mid_walk_are_restarted_and_the_walk_reaches_its_goal() {
    let run = Launched::start("flat", &[]);
    run.wait_for("step   0:", Duration::from_secs(180));
    // Mid-step: the next plan is being executed now; the servo finishes it alone.
    std::thread::sleep(Duration::from_secs(2));
    run.kill("hexapod-planner");
    run.wait_for("step   3:", Duration::from_secs(120));
    std::thread::sleep(Duration::from_secs(1));
    run.kill("hexapod-perception");
    let (code, report, log) = run.finish();
    assert_safe_walk(&report, &log, code);
    assert_eq!(report["restarts"]["hexapod-planner"], 1, "{log}");
    assert_eq!(report["restarts"]["hexapod-perception"], 1, "{log}");
    for name in ["hexapod-planner", "hexapod-perception"] {
        assert!(
            log.contains(&format!(
                "sim: {name} exited (signal: 9): restarting in 0.5 s"
            )),
            "{log}"
        );
    }
    // The servo held the robot between the steps: no step was lost or taken twice.
    let steps: Vec<u64> = log
        .lines()
        .filter_map(|l| {
            l.strip_prefix("step ")?
                .split(':')
                .next()?
                .trim()
                .parse()
                .ok()
        })
        .collect();
    assert_eq!(steps, (0..steps.len() as u64).collect::<Vec<_>>(), "{log}");
}

#[test]
#[ignore = "a walk of its own; run by tests/walk/run"]
fn the_servo_killed_ends_the_run_and_every_drive_stops_by_itself() {
    let run = Launched::start("flat", &[]);
    run.wait_for("step   0:", Duration::from_secs(180));
    std::thread::sleep(Duration::from_secs(2));
    run.kill("hexapod-servo");
    let (code, report, log) = run.finish();
    assert_ne!(code, Some(0), "the walk must fail:\n{log}");
    let failure = report["failure"].as_str().unwrap_or_default();
    assert!(
        failure.contains("hexapod-servo exited (signal: 9)"),
        "failure {failure:?}:\n{log}"
    );
    assert_eq!(report["restarts"]["hexapod-servo"], 0);
    // With nobody to command them, each of the 18 drives noticed its master's heartbeat gone
    // and ran its fault reaction (the simulated hardware's log), and the robot stood.
    let reactions = log
        .lines()
        .filter(|l| l.contains("EMCY 0x8130 (the master's heartbeat is lost)"))
        .count();
    assert_eq!(reactions, 18, "{log}");
    assert!(report["min_stability_margin_m"].as_f64().unwrap() >= d_stab_m());
    assert_eq!(report["collisions"], 0);
}

#[test]
#[ignore = "a walk of its own; run by tests/walk/run"]
fn sigterm_to_the_launcher_stops_the_servo_first_and_leaves_nothing_running() {
    let run = Launched::start("flat", &[]);
    run.wait_for("step   0:", Duration::from_secs(180));
    std::thread::sleep(Duration::from_secs(2));
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(run.launcher.id() as i32),
        nix::sys::signal::Signal::SIGTERM,
    )
    .unwrap();
    let (code, report, log) = run.finish();
    // 128 + 15, as a shell reports a process ended by SIGTERM.
    assert_eq!(code, Some(143), "{log}");
    assert_eq!(report["failure"], "stopped by SIGTERM");
    // The servo first, its drives quick-stopped, then the rest; the hardware last.
    let stopping: Vec<&str> = log
        .lines()
        .filter_map(|l| l.strip_prefix("sim: stopping "))
        .collect();
    assert_eq!(
        stopping,
        [
            "hexapod-servo",
            "hexapod-planner",
            "hexapod-perception",
            "hexapod-sim"
        ],
        "{log}"
    );
    assert!(log.contains("drives quick-stopped: holding"), "{log}");
    assert!(report["min_stability_margin_m"].as_f64().unwrap() >= d_stab_m());
}

#[test]
#[ignore = "a walk of its own; run by tests/walk/run"]
fn sigkill_to_the_launcher_still_leaves_nothing_running() {
    let mut run = Launched::start("flat", &[]);
    run.wait_for("step   0:", Duration::from_secs(180));
    let launcher = run.launcher.id();
    let names = [
        "hexapod-sim",
        "hexapod-servo",
        "hexapod-perception",
        "hexapod-planner",
    ];
    for name in names {
        assert_eq!(children_named(launcher, name).len(), 1, "{name} running");
    }
    // A SIGKILL is not handled: each process hears of it from the kernel (SIGTERM at its
    // parent's death) and stops as on the launcher's SIGTERM.
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(launcher as i32),
        nix::sys::signal::Signal::SIGKILL,
    )
    .unwrap();
    let _ = run.launcher.wait();
    let killed = Instant::now();
    let deadline = killed + Duration::from_secs(20);
    let left = || -> Vec<&str> {
        names
            .into_iter()
            .filter(|name| !children_named(launcher, name).is_empty())
            .collect()
    };
    while Instant::now() < deadline && !left().is_empty() {
        std::thread::sleep(Duration::from_millis(100));
    }
    let orphans = left();
    // Not left behind by the test either.
    for name in &orphans {
        for pid in children_named(launcher, name) {
            let _ = nix::sys::signal::kill(
                nix::unistd::Pid::from_raw(pid as i32),
                nix::sys::signal::Signal::SIGKILL,
            );
        }
    }
    assert!(
        orphans.is_empty(),
        "outlived the launcher's SIGKILL by 20 s: {orphans:?}"
    );
    eprintln!(
        "launcher SIGKILLed: its last process gone {:.2} s after",
        killed.elapsed().as_secs_f64()
    );
}

#[test]
#[ignore = "a walk of its own; run by tests/walk/run"]
fn the_stack_walks_behind_mutual_tls_and_a_client_without_a_certificate_gets_nothing() {
    let run = Launched::start("flat", &["--secure", "--goal-distance", "1.6"]);
    let (endpoint, certs) = run.hub_endpoint();
    assert!(endpoint.starts_with("tls/127.0.0.1:"), "{endpoint}");
    let certs = certs.expect("the first line names the certificates");
    run.wait_for("step   0:", Duration::from_secs(180));
    // With the operator's certificate the hub's sessions show: every process over TLS.
    let links = |certs: Option<&Path>| {
        let mut cmd = Command::new(binary("hexapod"));
        cmd.args([
            "monitor",
            "--links",
            "--duration",
            "1.5",
            "--connect",
            &endpoint,
        ]);
        if let Some(dir) = certs {
            cmd.arg("--certs").arg(dir);
        }
        cmd.arg("--config-dir")
            .arg(shipped_config())
            .output()
            .unwrap()
    };
    let seen = links(Some(&certs));
    let table = String::from_utf8_lossy(&seen.stdout).into_owned();
    assert!(seen.status.success(), "{table}");
    for name in [
        "hexapod-servo",
        "hexapod-planner",
        "hexapod-perception",
        "hexapod-sim",
    ] {
        let row = table
            .lines()
            .rev()
            .find(|l| l.contains(name))
            .unwrap_or_else(|| panic!("no {name}:\n{table}"));
        assert!(row.contains("tls/127.0.0.1:"), "{row}");
    }
    // Without one: no session at all.
    let refused = links(None);
    assert!(!refused.status.success());
    assert!(
        String::from_utf8_lossy(&refused.stderr).contains("no hub answered"),
        "{}",
        String::from_utf8_lossy(&refused.stderr)
    );
    let (code, report, log) = run.finish();
    // 1.6 m less the goal tolerance (0.15 m) at about 0.30 m a step: 5 steps at the fewest (5
    // in one run on 4244bda, reaching the goal at 1.55 m; 6 in the runs before).
    assert_safe_walk_of(&report, &log, code, 1.4, 5);
}

/// An operator command against the run's hub; its exit code and output.
fn operator(endpoint: &str, args: &[&str]) -> (Option<i32>, String) {
    let output = Command::new(binary("hexapod"))
        .args(args)
        .args(["--connect", endpoint, "--config-dir"])
        .arg(shipped_config())
        .output()
        .unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
    (output.status.code(), text)
}

fn step_lines(lines: &[String]) -> usize {
    lines.iter().filter(|l| l.starts_with("step ")).count()
}

#[test]
#[ignore = "a walk of its own; run by tests/walk/run"]
fn an_operator_pauses_resumes_and_stops_a_walk() {
    let run = Launched::start("flat", &["--goal-distance", "4"]);
    let (endpoint, _) = run.hub_endpoint();
    run.wait_for("step   0:", Duration::from_secs(180));
    let (code, said) = operator(&endpoint, &["pause"]);
    assert_eq!(code, Some(0), "{said}");
    assert!(
        said.contains("acknowledged by the servo of r1 (paused"),
        "{said}"
    );
    // The step under way finishes; none starts for ten seconds.
    std::thread::sleep(Duration::from_secs(12));
    let paused = step_lines(&run.lines_so_far());
    assert!(paused <= 1, "{paused} steps while paused");
    let (code, said) = operator(&endpoint, &["resume"]);
    assert_eq!(code, Some(0), "{said}");
    assert!(said.contains("(walking"), "{said}");
    run.wait_for("step ", Duration::from_secs(60));
    run.wait_for("step ", Duration::from_secs(60));
    let (code, said) = operator(&endpoint, &["stop"]);
    assert_eq!(code, Some(0), "{said}");
    assert!(said.contains("stopped by the operator"), "{said}");
    let (code, report, log) = run.finish();
    assert_ne!(code, Some(0), "{log}");
    let failure = report["failure"].as_str().unwrap_or_default();
    assert!(
        failure.contains("stopped by the operator"),
        "{failure}\n{log}"
    );
    assert_eq!(report["reached_goal"], false);
    assert!(report["min_stability_margin_m"].as_f64().unwrap() >= d_stab_m());
    assert_eq!(report["collisions"], 0);
}

#[test]
#[ignore = "a walk of its own; run by tests/walk/run"]
fn an_operator_goal_redirects_the_walk_from_the_next_step() {
    // From (1, 0) facing +x toward (4, 0); after the first step, to (2.4, 0.6) instead.
    let run = Launched::start("flat", &["--goal-distance", "3"]);
    let (endpoint, _) = run.hub_endpoint();
    run.wait_for("step   0:", Duration::from_secs(180));
    let (code, said) = operator(&endpoint, &["goal", "2.4,0.6"]);
    assert_eq!(code, Some(0), "{said}");
    let (code, report, log) = run.finish();
    assert_eq!(code, Some(0), "{log}");
    assert_eq!(report["reached_goal"], true, "{log}");
    let body = &report["body_position_m"];
    let (x, y) = (body[0].as_f64().unwrap(), body[1].as_f64().unwrap());
    let off = (x - 2.4).hypot(y - 0.6);
    assert!(
        off <= 0.15 + 0.05,
        "ended at ({x:.2}, {y:.2}), {off:.2} m from the goal\n{log}"
    );
    assert!(report["min_stability_margin_m"].as_f64().unwrap() >= d_stab_m());
    for count in ["collisions", "penetrations", "screw_violations"] {
        assert_eq!(report[count], 0, "{count}");
    }
}

/// `hexapod record` of a hub's robot states, ended by `signal` after 3 s; the recording.
fn record_and_end_by(signal: nix::sys::signal::Signal, name: &str) -> PathBuf {
    use hexapod_model::keys::{Keys, Topic};
    use hexapod_model::messages::{Header, RobotState, StepPhase, Time, GROUND_FRAME};
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let hub = runtime
        .block_on(hexapod_node::hub::HubArgs::loopback().open(&shipped_config()))
        .unwrap();
    let endpoint = hub.endpoint().to_string();
    let keys = Keys::new("rec").unwrap();
    let publisher = runtime
        .block_on(hexapod_node::MessagePublisher::<RobotState>::declare(
            &hub.session,
            keys.topic(Topic::RobotState),
        ))
        .unwrap();
    let path = scratch(name);
    let mut recorder = Command::new(binary("hexapod"))
        .args(["record", "hexapod/rec/**", "-o"])
        .arg(&path)
        .args(["--connect", &endpoint, "--config-dir"])
        .arg(shipped_config())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // 50 Hz for 3 s, from when the recorder's session is there.
    std::thread::sleep(Duration::from_secs(1));
    for seq in 0..150u64 {
        let state = RobotState {
            header: Header::new(Time::from_nanos(seq * 20_000_000), seq, GROUND_FRAME),
            screws_m: [[0.9; 3]; 6],
            feet_body_m: [[0.6, 0.2, -0.7]; 6],
            contacts: [true; 6],
            body_pose: Default::default(),
            step_index: 0,
            phase: StepPhase::Holding,
        };
        runtime.block_on(publisher.put(&state)).unwrap();
        std::thread::sleep(Duration::from_millis(20));
    }
    nix::sys::signal::kill(nix::unistd::Pid::from_raw(recorder.id() as i32), signal).unwrap();
    let status = recorder.wait().unwrap();
    if signal == nix::sys::signal::Signal::SIGKILL {
        assert!(!status.success());
    } else {
        assert!(status.success(), "{signal}: {status}");
    }
    path
}

/// How many robot states the Python reader finds in a recording.
fn states_in(recording: &Path) -> u64 {
    let read = read_recording(recording);
    read["channels"]["hexapod/rec/servo/state"]["messages"]
        .as_u64()
        .unwrap_or(0)
}

#[test]
#[ignore = "needs the Python reader; run by tests/walk/run"]
fn recordings_are_finished_on_sigint_and_sigterm_and_recovered_after_sigkill() {
    use nix::sys::signal::Signal;
    // Stopped in good order: a whole file, read by the independent reader.
    for signal in [Signal::SIGINT, Signal::SIGTERM] {
        let path = record_and_end_by(signal, &format!("{signal}.mcap"));
        let states = states_in(&path);
        println!("recording ended by {signal}: {states} of 150 states, summary read");
        assert!(states >= 140, "{signal}: {states} of 150 states");
    }
    // Killed: the file has no summary, which the reader refuses; recovered, it holds every
    // state up to the last chunk cut, at most a second (50 states) before the kill.
    let torn = record_and_end_by(Signal::SIGKILL, "killed.mcap");
    let output = Command::new(python())
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("walk/read_mcap.py"))
        .arg(&torn)
        .output()
        .unwrap();
    assert!(
        !output.status.success(),
        "a killed recorder's file read whole"
    );
    let fixed = scratch("recovered.mcap");
    let recovered = Command::new(binary("hexapod"))
        .args(["record", "--recover"])
        .arg(&torn)
        .arg(&fixed)
        .output()
        .unwrap();
    assert!(
        recovered.status.success(),
        "{}",
        String::from_utf8_lossy(&recovered.stderr)
    );
    let states = states_in(&fixed);
    println!("recording ended by SIGKILL: {states} of 150 states recovered");
    // A second of chunk age and the cutting clock's quarter-second tick: at most 62 lost.
    assert!(
        (88..=150).contains(&states),
        "{states} of 150 states recovered"
    );
}

#[test]
#[ignore = "a walk of its own; run by tests/walk/run"]
fn the_bulk_keys_are_foxglove_protobuf_that_python_decodes_live() {
    // One step on flat ground: the camera's depth images and calibrations and the maps stream
    // from the start, and the planner publishes its cost map with the step's plan.
    let run = Launched::start("flat", &["--goal-distance", "0.3", "--max-steps", "1"]);
    let (endpoint, _) = run.hub_endpoint();
    let seen = python_reads(
        "read_live.py",
        &[
            &endpoint,
            "120",
            "hexapod/r1/sensors/depth/image=foxglove.RawImage=5",
            "hexapod/r1/sensors/depth/calibration=foxglove.CameraCalibration=5",
            "hexapod/r1/perception/elevation_map=foxglove.Grid=5",
            "hexapod/r1/planner/debug/cost_map=foxglove.Grid=1",
            "hexapod/r1/sensors/depth/points=foxglove.PointCloud=0",
        ],
    );
    let (code, report, log) = run.finish();
    assert!(
        report["min_stability_margin_m"].as_f64().unwrap() >= d_stab_m(),
        "{log}"
    );
    let key = |suffix: &str| &seen[format!("hexapod/r1/{suffix}")];
    for (suffix, schema, count) in [
        ("sensors/depth/image", "foxglove.RawImage", 5),
        ("sensors/depth/calibration", "foxglove.CameraCalibration", 5),
        ("perception/elevation_map", "foxglove.Grid", 5),
        ("planner/debug/cost_map", "foxglove.Grid", 1),
    ] {
        let entry = key(suffix);
        assert_eq!(entry["errors"], serde_json::json!([]), "{suffix}: {entry}");
        assert!(
            entry["decoded"].as_u64().unwrap() >= count,
            "{suffix}: {entry} (exit {code:?})"
        );
        assert_eq!(
            entry["encodings"],
            serde_json::json!([format!("application/protobuf;{schema}")]),
            "{suffix}"
        );
    }
    // The point cloud is for viewing only: sim.toml does not ask for it.
    assert_eq!(
        key("sensors/depth/points")["decoded"],
        0,
        "the cloud was published"
    );
    // What Foxglove's classes read is what the stack sent: the camera's 320 x 240 image of
    // 16-bit millimetres in its optical frame, seeing the flat ground ahead (the optical axis,
    // 58 degrees down from 1.09 m up, meets it 1.285 m away; 1 % of pixels drop out);
    // the pinhole of sim.toml's 58 x 45 degrees, undistorted; perception.toml's 4 m map of
    // 0.025 m cells with its height and variance; the planner's one cost layer.
    let image = &key("sensors/depth/image")["first"];
    assert_eq!(image["frame_id"], "depth_camera");
    assert_eq!(image["encoding"], "16UC1");
    assert_eq!(
        (image["width"].as_u64(), image["height"].as_u64()),
        (Some(320), Some(240))
    );
    assert_eq!(image["step"], 640);
    assert_eq!(image["data_bytes"], 320 * 240 * 2);
    let centre_mm = image["centre_mm"].as_f64().unwrap();
    assert!((1230.0..1330.0).contains(&centre_mm), "{image}");
    let invalid = image["invalid_fraction"].as_f64().unwrap();
    assert!((0.005..0.02).contains(&invalid), "{image}");
    let calibration = &key("sensors/depth/calibration")["first"];
    assert_eq!(calibration["frame_id"], "depth_camera");
    let k: Vec<f64> = serde_json::from_value(calibration["K"].clone()).unwrap();
    let fx = 160.0 / 29f64.to_radians().tan();
    let fy = 120.0 / 22.5f64.to_radians().tan();
    let expected = [fx, 0.0, 159.5, 0.0, fy, 119.5, 0.0, 0.0, 1.0];
    assert!(
        k.iter().zip(expected).all(|(a, b)| (a - b).abs() < 1e-9),
        "K {k:?}, expected {expected:?}"
    );
    assert!(
        calibration["D"]
            .as_array()
            .unwrap()
            .iter()
            .all(|d| d.as_f64() == Some(0.0)),
        "{calibration}"
    );
    let map = &key("perception/elevation_map")["first"];
    assert_eq!(map["frame_id"], "ground");
    assert_eq!(map["column_count"], 160);
    assert_eq!(map["cell_size"], serde_json::json!([0.025, 0.025]));
    assert_eq!(
        (map["cell_stride"].as_u64(), map["row_stride"].as_u64()),
        (Some(8), Some(1280))
    );
    assert_eq!(map["data_bytes"], 160 * 160 * 8);
    assert_eq!(
        map["fields"],
        serde_json::json!([["height", 0, 7], ["variance", 4, 7]])
    );
    let cost = &key("planner/debug/cost_map")["first"];
    assert_eq!(cost["fields"], serde_json::json!([["cost", 0, 7]]));
    assert!(cost["stamp_s"].as_f64().unwrap() > 0.0);
}

/// Processes of the run `hexapod sim` (process `launcher`) started whose program is `name`:
/// the launcher sets HEXAPOD_LAUNCHER_PID in their environments (an orphan would no longer have
/// the launcher as its parent).
fn children_named(launcher: u32, name: &str) -> Vec<u32> {
    let mark = format!("HEXAPOD_LAUNCHER_PID={launcher}");
    let mut found = Vec::new();
    for entry in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let (Ok(cmdline), Ok(environ)) = (
            std::fs::read(format!("/proc/{pid}/cmdline")),
            std::fs::read(format!("/proc/{pid}/environ")),
        ) else {
            continue;
        };
        let program = cmdline.split(|b| *b == 0).next().map(|a| {
            String::from_utf8_lossy(a)
                .rsplit('/')
                .next()
                .unwrap_or("")
                .to_string()
        });
        if program.as_deref() == Some(name)
            && environ.split(|b| *b == 0).any(|v| v == mark.as_bytes())
        {
            found.push(pid);
        }
    }
    found
}

#[test]
#[ignore = "a walk of its own; run by tests/walk/run"]
fn the_live_view_serves_foxglove_s_schemas_to_a_websocket_client() {
    // Two steps on flat ground, `hexapod view` on the launcher's hub, and an independent
    // Foxglove WebSocket client (Python websockets) subscribed to all it advertises.
    let run = Launched::start("flat", &["--goal-distance", "0.6", "--max-steps", "2"]);
    let (endpoint, _) = run.hub_endpoint();
    let mut view = Command::new(binary("hexapod"))
        .args(["view", "--listen", "127.0.0.1:0", "--duration", "150"])
        .args(["--connect", &endpoint, "--config-dir"])
        .arg(shipped_config())
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut view_err = std::io::BufReader::new(view.stderr.take().unwrap());
    let mut first = String::new();
    std::io::BufRead::read_line(&mut view_err, &mut first).unwrap();
    let at = first
        .find("ws://")
        .unwrap_or_else(|| panic!("no address: {first}"));
    let url = first[at..].split(' ').next().unwrap().to_string();
    let seen = python_reads(
        "read_view.py",
        &[
            &url,
            "120",
            "/tf=20",
            "/scene/robot=20",
            "/scene/support=20",
            "/scene/plan=1",
            "/scene/footholds=1",
            "/scene/profiles=1",
            "hexapod/r1/perception/elevation_map=3",
            "hexapod/r1/sensors/depth/image=3",
            "hexapod/r1/planner/debug/cost_map=1",
        ],
    );
    let (code, report, log) = run.finish();
    let _ = view.kill();
    let _ = view.wait();
    // Two steps, then the step limit (exit 2) ends the walk short of its goal.
    assert_eq!(code, Some(2), "{log}");
    assert_eq!(report["steps"], 2, "{log}");
    assert_eq!(seen["server"], "hexapod r1", "{seen}");
    let channels = seen["channels"].as_object().unwrap();
    // Every channel advertised from the start: the five bulk keys and the six views, each in
    // its Foxglove protobuf schema.
    let expected = [
        ("/tf", "foxglove.FrameTransform", 20),
        ("/scene/robot", "foxglove.SceneUpdate", 20),
        ("/scene/support", "foxglove.SceneUpdate", 20),
        ("/scene/plan", "foxglove.SceneUpdate", 1),
        ("/scene/footholds", "foxglove.SceneUpdate", 1),
        ("/scene/profiles", "foxglove.SceneUpdate", 1),
        ("hexapod/r1/perception/elevation_map", "foxglove.Grid", 3),
        ("hexapod/r1/sensors/depth/image", "foxglove.RawImage", 3),
        ("hexapod/r1/planner/debug/cost_map", "foxglove.Grid", 1),
        (
            "hexapod/r1/sensors/depth/calibration",
            "foxglove.CameraCalibration",
            0,
        ),
        ("hexapod/r1/sensors/depth/points", "foxglove.PointCloud", 0),
    ];
    assert_eq!(channels.len(), expected.len(), "{seen}");
    for (topic, schema, count) in expected {
        let channel = &channels[topic];
        assert_eq!(channel["schema"], schema, "{topic}: {channel}");
        assert_eq!(channel["encoding"], "protobuf", "{topic}");
        assert_eq!(channel["schema_encoding"], "protobuf", "{topic}");
        assert_eq!(channel["errors"], 0, "{topic}: {channel}");
        assert!(
            channel["messages"].as_u64().unwrap() >= count,
            "{topic}: {channel}"
        );
    }
    // The transforms of both bodies, the estimate's and the truth's.
    let frames = &channels["/tf"]["child_frames"];
    for frame in ["body", "body_truth"] {
        assert!(
            frames.as_array().unwrap().iter().any(|f| f == frame),
            "{frames}"
        );
    }
    // The robot: its body box, one line list of six legs (12 points), six feet.
    let robot = &channels["/scene/robot"]["last"]["entities"][0];
    assert_eq!(robot["frame_id"], "body");
    assert_eq!(
        (robot["cubes"].as_u64(), robot["spheres"].as_u64()),
        (Some(1), Some(6))
    );
    assert_eq!(robot["lines"], serde_json::json!([12]));
    // The support polygon: the margin the servo's state gives, at D_stab or more as the
    // walk measured it, and green for it.
    let support = &channels["/scene/support"]["last"]["entities"][0];
    let margin: f64 = support["metadata"]["stability_margin_m"]
        .as_str()
        .unwrap()
        .parse()
        .unwrap();
    assert!(margin >= d_stab_m(), "{support}");
    assert_eq!(
        support["metadata"]["d_stab_m"],
        format!("{:.4}", d_stab_m())
    );
    assert_eq!(
        support["sphere_colours"][0],
        serde_json::json!([0.1, 0.8, 0.2])
    );
    assert!(
        report["min_stability_margin_m"].as_f64().unwrap() >= d_stab_m(),
        "{log}"
    );
    // The plan: the body's path and three swing feet's, three footholds; one foothold search
    // and one pair of profile lines (the profile and its trapezoid) per swing leg.
    let plan = &channels["/scene/plan"]["last"]["entities"][0];
    assert_eq!(plan["lines"].as_array().unwrap().len(), 4, "{plan}");
    assert_eq!(plan["spheres"], 3);
    let searches = channels["/scene/footholds"]["last"]["entities"]
        .as_array()
        .unwrap();
    assert_eq!(searches.len(), 3, "{searches:?}");
    for search in searches {
        let candidates: u64 = search["metadata"]["candidates"]
            .as_str()
            .unwrap()
            .parse()
            .unwrap();
        assert_eq!(
            search["spheres"].as_u64().unwrap(),
            candidates + 2,
            "{search}"
        );
    }
    let profiles = channels["/scene/profiles"]["last"]["entities"]
        .as_array()
        .unwrap();
    assert_eq!(profiles.len(), 3, "{profiles:?}");
    for profile in profiles {
        let lines = profile["lines"].as_array().unwrap();
        assert_eq!(lines.len(), 2, "{profile}");
        assert!(
            lines[0].as_u64().unwrap() >= 2 && lines[1] == 4,
            "{profile}"
        );
    }
    // The bulk as it travels: perception.toml's 4 m map of 0.025 m cells, the camera's image.
    let map = &channels["hexapod/r1/perception/elevation_map"]["last"];
    assert_eq!(map["column_count"], 160, "{map}");
    assert_eq!(map["fields"], serde_json::json!(["height", "variance"]));
    let image = &channels["hexapod/r1/sensors/depth/image"]["last"];
    assert_eq!(
        (
            image["width"].as_u64(),
            image["height"].as_u64(),
            image["encoding"].as_str()
        ),
        (Some(320), Some(240), Some("16UC1"))
    );
}
