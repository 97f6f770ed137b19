//! The `hexapod` command as a user runs it.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

fn config_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../config")
}

fn hexapod(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_hexapod"))
        .args(args)
        .env("HEXAPOD_CONFIG_DIR", config_dir())
        .output()
        .unwrap()
}

fn json(output: &Output) -> Value {
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    serde_json::from_slice(&output.stdout).unwrap()
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

#[test]
fn config_check_says_ok_for_the_shipped_files() {
    let out = hexapod(&["config", "check"]);
    assert!(out.status.success());
    assert_eq!(String::from_utf8_lossy(&out.stdout).trim(), "ok");
}

#[test]
fn config_check_names_the_bad_key() {
    let dir = std::env::temp_dir().join(format!("hexapod-cli-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for entry in std::fs::read_dir(config_dir()).unwrap() {
        let entry = entry.unwrap();
        std::fs::copy(entry.path(), dir.join(entry.file_name())).unwrap();
    }
    let perception = std::fs::read_to_string(dir.join("perception.toml")).unwrap();
    std::fs::write(
        dir.join("perception.toml"),
        perception.replace("cell_size_m = 0.025", "cell_size_m = -1.0"),
    )
    .unwrap();
    let out = hexapod(&["config", "check", "--config-dir", dir.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("perception.toml:") && err.contains("map.cell_size_m"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn ik_and_fk_agree_in_both_frames() {
    for frame in ["leg", "body"] {
        let foot = if frame == "leg" {
            "0.05,-0.02,-0.62"
        } else {
            "0.68,0.22,-0.66"
        };
        let ik = json(&hexapod(&[
            "kin", "ik", "--leg", "1", "--foot", foot, "--frame", frame,
        ]));
        assert_eq!(ik["in_bounds"], true);
        assert_eq!(ik["in_convex_workspace"], true);
        assert!(ik["margin_m"].as_f64().unwrap() > 0.0);
        let screws = floats(&ik["screws_m"]);
        let screws = format!("{},{},{}", screws[0], screws[1], screws[2]);
        let fk = json(&hexapod(&[
            "kin", "fk", "--leg", "1", "--screws", &screws, "--frame", frame,
        ]));
        let back = floats(&fk["foot_m"]);
        let expected: Vec<f64> = foot.split(',').map(|v| v.parse().unwrap()).collect();
        for k in 0..3 {
            assert!(
                (back[k] - expected[k]).abs() < 1e-6,
                "{frame}: {back:?} vs {expected:?}"
            );
        }
    }
}

#[test]
fn rcmkm_lists_six_mirrored_legs() {
    let out = json(&hexapod(&["kin", "rcmkm"]));
    let legs = out["legs"].as_array().unwrap();
    assert_eq!(legs.len(), 6);
    for (i, leg) in legs.iter().enumerate() {
        assert_eq!(leg["leg"], i as u64 + 1);
        let f = floats(&leg["foot_m"]);
        let g = floats(&legs[5 - i]["foot_m"]);
        assert!((f[0] - g[0]).abs() < 1e-6 && (f[1] + g[1]).abs() < 1e-6);
        assert!(leg["margin_m"].as_f64().unwrap() > 0.15);
    }
    // Left legs on the left.
    assert!(floats(&legs[0]["foot_m"])[1] > 0.0 && floats(&legs[5]["foot_m"])[1] < 0.0);
}

#[test]
fn a_foot_out_of_reach_is_reported_out_of_bounds() {
    let ik = json(&hexapod(&[
        "kin",
        "ik",
        "--leg",
        "2",
        "--foot",
        "0,0,-0.95",
    ]));
    assert_eq!(ik["in_bounds"], false);
    assert_eq!(ik["in_convex_workspace"], false);
    assert!(ik["margin_m"].as_f64().unwrap() < 0.0);
    let out = hexapod(&["kin", "ik", "--leg", "9", "--foot", "0,0,-0.6"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("legs are 1-6"));
}

#[test]
fn terrain_gen_writes_a_file_that_info_reads_back() {
    let dir = std::env::temp_dir().join(format!("hexapod-cli-terrain-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("stairs.asc");
    let out = hexapod(&[
        "terrain",
        "gen",
        "stairs",
        "--cell-m",
        "0.05",
        "-o",
        file.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let info = json(&hexapod(&["terrain", "info", file.to_str().unwrap()]));
    assert_eq!(info["ncols"], 161);
    assert_eq!(info["nrows"], 61);
    assert!((info["z_max_m"].as_f64().unwrap() - 0.6).abs() < 1e-9);
    assert_eq!(info["z_min_m"], 0.0);
    // A malformed file is reported with its path and line.
    let text = std::fs::read_to_string(&file).unwrap();
    let broken: String = text.lines().take(8).collect::<Vec<_>>().join("\n") + "\n1 2\n";
    std::fs::write(&file, broken).unwrap();
    let out = hexapod(&["terrain", "info", file.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("stairs.asc:line 9") && err.contains("expected 161 values"),
        "{err}"
    );
    let out = hexapod(&["terrain", "gen", "moon", "-o", file.to_str().unwrap()]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown terrain `moon`"));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_terrain_header_claiming_too_many_cells_is_refused_before_it_is_read() {
    // A header claiming 10^16 cells over one value aborted `terrain info` allocating 80 PB.
    let dir = tempdir("huge-terrain");
    let file = dir.join("huge.asc");
    std::fs::write(
        &file,
        "ncols 100000000\nnrows 100000000\nxllcorner 0\nyllcorner 0\ncellsize 1\n0\n",
    )
    .unwrap();
    let out = hexapod(&["terrain", "info", file.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("huge.asc:line 2")
            && err.contains("more than the 16777216 cells allowed (the built-in default)"),
        "{err}"
    );
    // Through the configuration: sim.toml's cap, named.
    let plan = dir.join("plan.json");
    let out = hexapod(&[
        "plan",
        "--terrain",
        file.to_str().unwrap(),
        "--out",
        plan.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("(sim.toml [terrain] max_cells)"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn map_over_generated_stairs_reports_its_errors() {
    let dir = std::env::temp_dir().join(format!("hexapod-cli-map-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let terrain = dir.join("stairs.asc");
    let out = hexapod(&[
        "terrain",
        "gen",
        "stairs",
        "--length-m",
        "5",
        "--start-m",
        "1.5",
        "-o",
        terrain.to_str().unwrap(),
    ]);
    assert!(out.status.success());
    let map = dir.join("map.json");
    let report = json(&hexapod(&[
        "map",
        "--terrain",
        terrain.to_str().unwrap(),
        "--path",
        "0.5,0:2.0,0",
        "--frames",
        "8",
        "--noise-m",
        "0.01",
        "--out",
        map.to_str().unwrap(),
    ]));
    assert!(report["rms_error_m"].as_f64().unwrap() < 0.02, "{report}");
    assert!(report["coverage"].as_f64().unwrap() > 0.1, "{report}");
    assert!(report["update_ms"]["p50"].as_f64().unwrap() > 0.0);
    let text = std::fs::read(&map).unwrap();
    let message: hexapod_model::messages::ElevationMap =
        hexapod_model::messages::decode_json(&text).unwrap();
    // perception.toml: 4 m at 0.025 m.
    assert_eq!(message.0.column_count, 160);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `s = b - A x` of an exported program, checked cone by cone from the JSON alone.
fn check_exported_program(qp: &Value) {
    let csc = |m: &Value| {
        let ints = |k: &str| -> Vec<usize> {
            m[k].as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_u64().unwrap() as usize)
                .collect()
        };
        (
            m["m"].as_u64().unwrap() as usize,
            m["n"].as_u64().unwrap() as usize,
            ints("colptr"),
            ints("rowval"),
            floats(&m["nzval"]),
        )
    };
    let (m, n, colptr, rowval, nzval) = csc(&qp["A"]);
    let x = floats(&qp["x"]);
    let b = floats(&qp["b"]);
    assert_eq!((x.len(), b.len(), colptr.len()), (n, m, n + 1));
    let mut s = b.clone();
    for col in 0..n {
        for k in colptr[col]..colptr[col + 1] {
            s[rowval[k]] -= nzval[k] * x[col];
        }
    }
    let mut row = 0;
    for cone in qp["cones"].as_array().unwrap() {
        let dim = cone["dim"].as_u64().unwrap() as usize;
        let part = &s[row..row + dim];
        match cone["type"].as_str().unwrap() {
            "zero" => assert!(part.iter().all(|v| v.abs() <= 1e-6), "zero cone at {row}"),
            "nonneg" => assert!(part.iter().all(|v| *v >= -1e-6), "nonneg cone at {row}"),
            "soc" => {
                let tail = part[1..].iter().map(|v| v * v).sum::<f64>().sqrt();
                assert!(part[0] - tail >= -1e-6, "soc at {row}");
            }
            other => panic!("cone type {other}"),
        }
        row += dim;
    }
    assert_eq!(row, m);
    // The objective 1/2 x'Px + q'x from the upper triangle of P.
    let (pm, pn, pcol, prow, pval) = csc(&qp["P"]);
    assert_eq!((pm, pn), (n, n));
    let q = floats(&qp["q"]);
    let mut objective: f64 = q.iter().zip(&x).map(|(a, b)| a * b).sum();
    for col in 0..n {
        for k in pcol[col]..pcol[col + 1] {
            let r = prow[k];
            assert!(r <= col, "P must be upper triangular");
            let factor = if r == col { 0.5 } else { 1.0 };
            objective += factor * pval[k] * x[r] * x[col];
        }
    }
    let reported = qp["objective"].as_f64().unwrap();
    assert!(
        (objective - reported).abs() <= 1e-9 * reported.abs().max(1.0),
        "{objective} vs {reported}"
    );
    assert!(qp["solve_time_s"].as_f64().unwrap() > 0.0);
}

#[test]
fn plan_writes_a_valid_step_and_the_program_as_solved() {
    let dir = tempdir("plan");
    let plan = dir.join("plan.json");
    let qp = dir.join("qp.json");
    let out = hexapod(&[
        "plan",
        "--terrain",
        "stairs",
        "--true-map",
        "--out",
        plan.to_str().unwrap(),
        "--export-qp",
        qp.to_str().unwrap(),
    ]);
    let report = json(&out);
    assert_eq!(report["status"], "planned");
    assert_eq!(report["swing_legs"], serde_json::json!([1, 3, 5]));
    // D_stab (planner.toml's 0.125 m) at every millisecond.
    assert!(report["min_stability_margin_m"].as_f64().unwrap() >= 0.125);
    let plan: hexapod_model::messages::StepPlan =
        hexapod_model::messages::decode(&std::fs::read(&plan).unwrap(), Some("hexapod.StepPlan"))
            .unwrap();
    assert_eq!(plan.step_index, 0);
    let qp: Value = serde_json::from_slice(&std::fs::read(&qp).unwrap()).unwrap();
    assert_eq!(qp["status"], "Solved");
    check_exported_program(&qp);
}

#[test]
fn plan_from_an_edited_state_and_without_a_foothold_says_why() {
    let dir = tempdir("plan-state");
    let out = hexapod(&["plan", "--terrain", "flat", "--example-state"]);
    let mut state = json(&out);
    // Step index 1: the other tripod swings.
    state["step_index"] = serde_json::json!(1);
    let state_file = dir.join("state.json");
    std::fs::write(&state_file, state.to_string()).unwrap();
    let plan = dir.join("plan.json");
    let out = hexapod(&[
        "plan",
        "--terrain",
        "flat",
        "--true-map",
        "--state",
        state_file.to_str().unwrap(),
        "--out",
        plan.to_str().unwrap(),
    ]);
    assert_eq!(json(&out)["swing_legs"], serde_json::json!([2, 4, 6]));
    // A broken state is refused with the reason.
    std::fs::write(&state_file, r#"{"seq": 1}"#).unwrap();
    let out = hexapod(&[
        "plan",
        "--terrain",
        "flat",
        "--state",
        state_file.to_str().unwrap(),
        "--out",
        plan.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("state.json"));
}

#[test]
fn plan_on_a_map_that_hexapod_map_wrote_and_refuse_one_that_is_not_a_map() {
    // A walk's step planned again offline: the map as a message, as a recording holds it.
    let dir = tempdir("plan-map");
    let terrain = dir.join("stairs.asc");
    let out = hexapod(&[
        "terrain",
        "gen",
        "stairs",
        "--out",
        terrain.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let map = dir.join("map.json");
    let out = hexapod(&[
        "map",
        "--terrain",
        terrain.to_str().unwrap(),
        "--path",
        "0.1,0:1.6,0",
        "--frames",
        "30",
        "--out",
        map.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let plan = dir.join("plan.json");
    let plan_on = |map: &Path| {
        hexapod(&[
            "plan",
            "--terrain",
            terrain.to_str().unwrap(),
            "--start",
            "1.6,0,0",
            "--map",
            map.to_str().unwrap(),
            "--out",
            plan.to_str().unwrap(),
        ])
    };
    let report = json(&plan_on(&map));
    assert_eq!(report["status"], "planned");
    assert_eq!(report["map"], map.to_str().unwrap());
    assert!(report["min_stability_margin_m"].as_f64().unwrap() >= 0.125);
    // A robot state is no map: refused, naming the file and the schema it failed.
    let state = dir.join("state.json");
    let out = hexapod(&["plan", "--terrain", "flat", "--example-state"]);
    std::fs::write(&state, json(&out).to_string()).unwrap();
    let out = plan_on(&state);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("state.json"), "{stderr}");
    assert!(stderr.contains("foxglove.Grid"), "{stderr}");
}

/// A goal 72 degrees to the left of a robot that walked in along +x: the camera saw the ground
/// ahead, not beside it.
#[test]
fn a_goal_far_to_the_side_is_turned_toward_a_little_per_step_on_ground_the_camera_saw() {
    let dir = tempdir("plan-turn");
    let plan = dir.join("plan.json");
    let turn = |config: &Path| {
        Command::new(env!("CARGO_BIN_EXE_hexapod"))
            .args([
                "plan",
                "--terrain",
                "flat",
                "--start",
                "1.4,0,0",
                "--goal",
                "1.8,1.2",
            ])
            .args(["--out", plan.to_str().unwrap(), "--config-dir"])
            .arg(config)
            .output()
            .unwrap()
    };
    let report = json(&turn(&config_dir()));
    assert_eq!(report["status"], "planned");
    assert_eq!(report["map"], "perception");
    for failure in report["failed_attempts"].as_array().unwrap() {
        let failure = failure.as_str().unwrap();
        assert!(!failure.contains("unknown terrain"), "{failure}");
    }
    let plan: Value = serde_json::from_slice(&std::fs::read(&plan).unwrap()).unwrap();
    let yaw = plan["end_orientation"]["yaw_rad"].as_f64().unwrap();
    assert!(yaw > 0.0 && yaw <= 0.2 + 1e-6, "turned {yaw} rad");
    // The whole turn in one step puts leg 1's foothold and shin where the map is unknown.
    let unlimited = dir.join("config");
    std::fs::create_dir_all(&unlimited).unwrap();
    for entry in std::fs::read_dir(config_dir()).unwrap() {
        let entry = entry.unwrap();
        std::fs::copy(entry.path(), unlimited.join(entry.file_name())).unwrap();
    }
    let planner = std::fs::read_to_string(unlimited.join("planner.toml")).unwrap();
    let planner = planner.replace("max_turn_rad = 0.20", "max_turn_rad = 3.2");
    assert!(planner.contains("max_turn_rad = 3.2"));
    std::fs::write(unlimited.join("planner.toml"), planner).unwrap();
    let out = turn(&unlimited);
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{said}");
    assert!(said.contains("no feasible foothold for leg 1"), "{said}");
    assert!(said.contains("leg 1: unknown terrain"), "{said}");
}

fn tempdir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("hexapod-cli-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn deploy_systemd_writes_a_unit_per_role_that_systemd_accepts() {
    let out_dir = tempdir("units");
    let exe = env!("CARGO_BIN_EXE_hexapod");
    let certs = tempdir("units-certs");
    let out = hexapod(&[
        "deploy",
        "systemd",
        "--out",
        out_dir.to_str().unwrap(),
        "--exe",
        exe,
        "--installed-config-dir",
        config_dir().to_str().unwrap(),
        "--certs",
        certs.to_str().unwrap(),
        "--connect",
        "tls/10.0.0.1:7447",
    ]);
    assert!(out.status.success(), "{out:?}");
    let mut units: Vec<String> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(str::to_owned)
        .collect();
    units.sort();
    let names: Vec<&str> = units
        .iter()
        .map(|u| Path::new(u).file_name().unwrap().to_str().unwrap())
        .collect();
    assert_eq!(
        names,
        [
            "hexapod-all.service",
            "hexapod-compute.service",
            "hexapod-robot.service"
        ]
    );
    let compute = std::fs::read_to_string(&units[1]).unwrap();
    assert!(
        compute.contains(&format!("ExecStart={exe} up --role compute --config-dir ")),
        "{compute}"
    );
    // systemd's own reading of them, where this machine has it.
    match Command::new("systemd-analyze")
        .arg("verify")
        .args(&units)
        .output()
    {
        Ok(verify) => assert!(
            verify.status.success() && verify.stderr.is_empty(),
            "systemd-analyze verify: {}",
            String::from_utf8_lossy(&verify.stderr)
        ),
        Err(e) => eprintln!("systemd-analyze is not here ({e}): units not verified"),
    }
    // A role that runs no hub needs the hub's endpoint.
    let out = hexapod(&[
        "deploy",
        "systemd",
        "--out",
        out_dir.to_str().unwrap(),
        "--role",
        "compute",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--connect"));
    let _ = std::fs::remove_dir_all(out_dir);
    let _ = std::fs::remove_dir_all(certs);
}

#[test]
fn an_empty_or_torn_recording_is_refused_with_a_reason_not_a_panic() {
    let dir = tempdir("empty-recording");
    let empty = dir.join("empty.mcap");
    let mut writer = mcap::Writer::new(std::io::BufWriter::new(
        std::fs::File::create(&empty).unwrap(),
    ))
    .unwrap();
    writer.finish().unwrap();
    drop(writer);
    let torn = dir.join("torn.mcap");
    let bytes = std::fs::read(&empty).unwrap();
    std::fs::write(&torn, &bytes[..bytes.len() / 2]).unwrap();
    let out_dir = dir.join("figures");
    for (file, reason) in [(&empty, "no recorded samples"), (&torn, "torn.mcap")] {
        for args in [
            vec!["replay", file.to_str().unwrap()],
            vec![
                "plot",
                file.to_str().unwrap(),
                "-o",
                out_dir.to_str().unwrap(),
            ],
        ] {
            let out = hexapod(&args);
            let err = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
            assert!(
                err.contains(reason) && !err.contains("panicked"),
                "{args:?}: {err}"
            );
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
