use super::*;

fn shipped(name: &str) -> (PathBuf, String) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../config")
        .join(name);
    let text = std::fs::read_to_string(&path).unwrap();
    (path, text)
}

/// Parse `name` after replacing `from` with `to` (which must occur), expecting exactly one error.
fn one_error<T: DeserializeOwned + Validate + std::fmt::Debug>(
    name: &str,
    from: &str,
    to: &str,
) -> ConfigError {
    let (path, text) = shipped(name);
    assert!(text.contains(from), "{from:?} not in {name}");
    let edited = text.replacen(from, to, 1);
    let errors = parse_str::<T>(&path, &edited).unwrap_err();
    assert_eq!(errors.0.len(), 1, "{errors}");
    errors.0.into_iter().next().unwrap()
}

fn line_of(name: &str, needle: &str) -> usize {
    let (_, text) = shipped(name);
    text.lines().position(|l| l.contains(needle)).unwrap() + 1
}

#[test]
fn the_shipped_configuration_is_valid() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
    let set = ConfigSet::load(&dir).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(set.robot.legs.len(), 6);
    assert_eq!(set.perception.map.cell_size_m, 0.025);
    assert_eq!(set.planner.program.stability_margin_m, 0.125);
}

#[test]
fn a_negative_cell_size_names_file_key_and_line() {
    let e = one_error::<PerceptionConfig>(
        PERCEPTION_FILE,
        "cell_size_m = 0.025",
        "cell_size_m = -0.025",
    );
    assert!(e.file.ends_with("perception.toml"));
    assert_eq!(e.key.as_deref(), Some("map.cell_size_m"));
    assert_eq!(e.line, Some(line_of(PERCEPTION_FILE, "cell_size_m")));
    assert!(e.message.contains("positive"), "{e}");
    let shown = e.to_string();
    assert!(
        shown.contains("perception.toml:") && shown.contains("map.cell_size_m"),
        "{shown}"
    );
}

#[test]
fn screw_min_not_below_max_is_refused() {
    let e = one_error::<RobotConfig>(
        ROBOT_FILE,
        "screw_min_m = [0.691, 0.713, 0.713]",
        "screw_min_m = [0.691, 1.2, 0.713]",
    );
    assert_eq!(e.key.as_deref(), Some("leg.screw_max_m[1]"));
    assert!(e.message.contains("min < max"), "{e}");
    assert_eq!(e.line, Some(line_of(ROBOT_FILE, "screw_max_m")));
}

#[test]
fn five_legs_are_refused() {
    let (path, text) = shipped(ROBOT_FILE);
    let cut = text.rfind("[[legs]]").unwrap();
    let errors = parse_str::<RobotConfig>(&path, &text[..cut]).unwrap_err();
    assert_eq!(errors.0.len(), 1, "{errors}");
    let e = &errors.0[0];
    assert_eq!(e.key.as_deref(), Some("legs"));
    assert!(e.message.contains("six legs, found 5"), "{e}");
}

#[test]
fn a_hip_off_the_symmetric_layout_is_refused() {
    let e = one_error::<RobotConfig>(
        ROBOT_FILE,
        "hip_position_m = [0.640, -0.240, -0.10]",
        "hip_position_m = [0.650, -0.240, -0.10]",
    );
    assert_eq!(e.key.as_deref(), Some("legs[5].hip_position_m"));
    assert!(e.message.contains("mirror leg 1"), "{e}");
    assert_eq!(e.line, Some(line_of(ROBOT_FILE, "[0.640, -0.240, -0.10]")));
    let e = one_error::<RobotConfig>(ROBOT_FILE, "hip_yaw_deg = -90.0", "hip_yaw_deg = -80.0");
    assert_eq!(e.key.as_deref(), Some("legs[4].hip_yaw_deg"));
}

#[test]
fn an_unknown_key_is_refused_with_its_line() {
    let e = one_error::<PlannerConfig>(
        PLANNER_FILE,
        "period_s = 6.0",
        "period_s = 6.0\nperoid_s = 6.0",
    );
    assert!(e.message.contains("unknown field `peroid_s`"), "{e}");
    assert_eq!(e.line, Some(line_of(PLANNER_FILE, "period_s") + 1));
}

#[test]
fn a_wrong_type_is_refused_with_its_key() {
    let e = one_error::<SimConfig>(SIM_FILE, "width_px = 320", "width_px = \"wide\"");
    assert_eq!(e.key.as_deref(), Some("camera.width_px"));
    assert_eq!(e.line, Some(line_of(SIM_FILE, "width_px")));
}

#[test]
fn a_duplicate_node_id_on_one_bus_is_refused() {
    let (path, text) = shipped(ROBOT_FILE);
    let edited = text.replacen("can_interface = \"vcan1\"", "can_interface = \"vcan0\"", 1);
    let errors = parse_str::<RobotConfig>(&path, &edited).unwrap_err();
    assert_eq!(errors.0.len(), 3, "{errors}");
    assert_eq!(errors.0[0].key.as_deref(), Some("legs[1].node_ids[0]"));
    assert!(errors.0[0].message.contains("already drives L1 of leg 1"));
}

#[test]
fn a_missing_file_is_named() {
    let dir = std::env::temp_dir().join(format!("hexapod-config-missing-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let errors = ConfigSet::load(&dir).unwrap_err();
    let files: Vec<_> = errors
        .0
        .iter()
        .map(|e| e.file.file_name().unwrap().to_owned())
        .collect();
    for name in [
        ROBOT_FILE,
        PLANNER_FILE,
        PERCEPTION_FILE,
        SIM_FILE,
        ZENOH_FILE,
        HUB_FILE,
        DEPLOY_FILE,
    ] {
        assert!(
            files.iter().any(|f| f == name),
            "{name} not reported: {errors}"
        );
    }
    assert!(errors
        .0
        .iter()
        .all(|e| e.message.starts_with("cannot read the file")));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_toml_syntax_error_gives_its_line() {
    let (path, text) = shipped(PLANNER_FILE);
    let edited = text.replacen("clearance_m = 0.05", "clearance_m = = 0.05", 1);
    let errors = parse_str::<PlannerConfig>(&path, &edited).unwrap_err();
    assert_eq!(errors.0[0].line, Some(line_of(PLANNER_FILE, "clearance_m")));
}

#[test]
fn a_written_set_loads_back_equal_with_its_changes() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
    let mut set = ConfigSet::load(&dir).unwrap();
    set.robot.drives.cycle_hz = 125.0;
    set.sim.time_scale = 2.5;
    let out = std::env::temp_dir().join(format!("hexapod-config-write-{}", std::process::id()));
    let written = set.write_to(&out).unwrap();
    let _ = std::fs::remove_dir_all(&out);
    assert_eq!(written.robot, set.robot);
    assert_eq!(written.planner, set.planner);
    assert_eq!(written.perception, set.perception);
    assert_eq!(written.sim, set.sim);
    assert_eq!(written.robot.drives.cycle_hz, 125.0);
    // A change that breaks a rule is refused when the copy loads back, naming the key.
    set.robot.drives.cycle_hz = -1.0;
    let out = std::env::temp_dir().join(format!("hexapod-config-bad-{}", std::process::id()));
    let refused = set.write_to(&out).unwrap_err().to_string();
    let _ = std::fs::remove_dir_all(&out);
    assert!(refused.contains("cycle_hz"), "{refused}");
}

#[test]
fn a_recording_limit_must_name_a_topic_and_a_positive_rate() {
    let e = one_error::<RecordConfig>(
        RECORD_FILE,
        "\"sensors/depth/image\" = 2.0",
        "\"sensors/depth/imag\" = 2.0",
    );
    assert!(
        e.message.contains("not a topic") && e.message.contains("sensors/depth/image"),
        "{e}"
    );
    let e = one_error::<RecordConfig>(
        RECORD_FILE,
        "\"perception/elevation_map\" = 2.0",
        "\"perception/elevation_map\" = -1.0",
    );
    assert!(e.message.contains("positive"), "{e}");
    let (path, text) = shipped(RECORD_FILE);
    let config = parse_str::<RecordConfig>(&path, &text).unwrap();
    assert_eq!(
        config.max_rate_hz(crate::keys::Topic::DepthImage),
        Some(2.0)
    );
    assert_eq!(config.max_rate_hz(crate::keys::Topic::RobotState), None);
}
