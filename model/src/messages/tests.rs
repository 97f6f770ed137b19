use super::*;

fn cloud(width: u32, height: u32) -> PointCloud {
    let points = (width * height) as usize;
    let mut values = Vec::with_capacity(points * 3);
    for i in 0..points {
        values.extend([i as f32 * 0.01, -0.5, if i == 1 { f32::NAN } else { 0.1 }]);
    }
    PointCloud {
        header: Header::new(Time::from_nanos(1_500_000_123), 7, "camera"),
        pose: Pose::identity(),
        width,
        height,
        point_stride: 12,
        fields: PackedElementField::float32_fields(&["x", "y", "z"]),
        data: pack_f32(values),
    }
}

fn map(columns: u32, rows: u32) -> ElevationMap {
    let cells = (columns * rows) as usize;
    ElevationMap(Grid {
        header: Header::new(Time::from_nanos(42), 1, GROUND_FRAME),
        pose: Pose::identity(),
        column_count: columns,
        cell_size: Vector2Msg { x: 0.025, y: 0.025 },
        row_stride: columns * 8,
        cell_stride: 8,
        fields: PackedElementField::float32_fields(&["height", "variance"]),
        data: pack_f32((0..cells).flat_map(|i| [i as f32, f32::NAN])),
    })
}

#[test]
fn time_keeps_nanoseconds() {
    let t = Time::from_nanos(1_500_000_123);
    assert_eq!((t.sec, t.nsec), (1, 500_000_123));
    assert_eq!(t.as_nanos(), 1_500_000_123);
}

#[test]
fn a_cloud_round_trips_with_its_nan_pixel() {
    let c = cloud(4, 3);
    let bytes = encode(&c);
    let text = String::from_utf8(bytes.clone()).unwrap();
    // Packed data travels as base64, timestamps as {sec, nsec}.
    assert!(
        text.contains("\"data\":\"") && text.contains("\"sec\":1"),
        "{text}"
    );
    let back: PointCloud = decode(&bytes, Some("hexapod.PointCloud")).unwrap();
    assert_eq!(back.data.0.len(), 4 * 3 * 12);
    // The NaN pixel stays NaN (bit-exact packing), the others are exact.
    let z1 = f32::from_le_bytes(back.data.0[12 + 8..12 + 12].try_into().unwrap());
    assert!(z1.is_nan());
    assert_eq!(back.header.timestamp, c.header.timestamp);
    assert_eq!(back.fields, c.fields);
}

#[test]
fn a_cloud_whose_data_does_not_match_its_header_is_refused() {
    let mut c = cloud(4, 3);
    c.height = 4;
    let err = decode::<PointCloud>(&encode(&c), None).unwrap_err();
    assert!(err.to_string().contains("header says 16 elements"), "{err}");
    let mut c = cloud(2, 2);
    c.fields[2].offset = 10;
    let err = decode::<PointCloud>(&encode(&c), None).unwrap_err();
    assert!(err.to_string().contains("overruns"), "{err}");
}

#[test]
fn a_map_round_trips_and_checks_its_strides() {
    let m = map(5, 4);
    let back: ElevationMap = decode(&encode(&m), Some(ElevationMap::SCHEMA)).unwrap();
    assert_eq!(back.0.data.0.len(), 5 * 4 * 8);
    let mut bad = map(5, 4);
    bad.0.row_stride = 32;
    assert!(decode::<ElevationMap>(&encode(&bad), None).is_err());
    let mut bad = map(5, 4);
    bad.0.data.0.truncate(5 * 4 * 8 - 8);
    let err = decode::<ElevationMap>(&encode(&bad), None).unwrap_err();
    assert!(err.to_string().contains("not whole rows"), "{err}");
    let mut bad = map(5, 4);
    bad.0.fields.remove(1);
    let err = decode::<ElevationMap>(&encode(&bad), None).unwrap_err();
    assert!(
        err.to_string().contains("no float32 field `variance`"),
        "{err}"
    );
}

#[test]
fn wrong_schema_malformed_json_and_nan_are_errors() {
    let err = decode::<PointCloud>(&encode(&cloud(1, 1)), Some("hexapod.Imu")).unwrap_err();
    assert!(matches!(err, MessageError::UnknownSchema { .. }));
    assert!(matches!(
        decode::<Imu>(b"{\"timestamp\":", None).unwrap_err(),
        MessageError::Json { .. }
    ));
    // NaN cannot be written as JSON at all; a null where a number belongs is a shape error.
    let imu = Imu {
        header: Header::new(Time::default(), 0, "imu"),
        orientation: YawPitchRoll::new(0.1, 0.0, 0.0),
    };
    let text = String::from_utf8(encode(&imu))
        .unwrap()
        .replace("0.1", "null");
    assert!(matches!(
        decode::<Imu>(text.as_bytes(), None),
        Err(MessageError::Json { .. })
    ));
    // Unknown fields are refused too.
    let text = String::from_utf8(encode(&imu))
        .unwrap()
        .replace("\"seq\"", "\"extra\":1,\"seq\"");
    assert!(decode::<Imu>(text.as_bytes(), None).is_err());
}

#[test]
fn a_step_plan_must_swing_a_tripod_for_positive_durations() {
    let configuration = FeaturedConfiguration {
        body_m: [0.0, 0.0, 0.7],
        feet_m: [[0.0; 3]; 6],
    };
    let mut plan = StepPlan {
        header: Header::new(Time::default(), 0, GROUND_FRAME),
        step_index: 3,
        swing_legs: [5, 1, 3],
        start_orientation: YawPitchRoll::default(),
        end_orientation: YawPitchRoll::default(),
        configurations: std::array::from_fn(|_| configuration.clone()),
        segment_durations_s: [2.0, 2.0, 2.0],
        min_stability_margin_m: 0.13,
    };
    assert!(decode::<StepPlan>(&encode(&plan), Some(StepPlan::SCHEMA)).is_ok());
    plan.swing_legs = [1, 2, 3];
    assert!(decode::<StepPlan>(&encode(&plan), None)
        .unwrap_err()
        .to_string()
        .contains("tripod"));
    plan.swing_legs = [2, 4, 6];
    plan.segment_durations_s[1] = 0.0;
    assert!(decode::<StepPlan>(&encode(&plan), None).is_err());
}

#[test]
fn schemas_name_base64_data_and_every_field() {
    let schema = json_schema::<PointCloud>();
    let text = schema.to_string();
    assert!(text.contains("\"contentEncoding\":\"base64\""), "{text}");
    for field in [
        "timestamp",
        "frame_id",
        "seq",
        "point_stride",
        "fields",
        "data",
        "pose",
    ] {
        assert!(schema["properties"].get(field).is_some(), "{field} missing");
    }
    let grid = json_schema::<ElevationMap>();
    for field in [
        "column_count",
        "cell_size",
        "row_stride",
        "cell_stride",
        "data",
    ] {
        assert!(
            grid["properties"].get(field).is_some(),
            "{field} missing from {grid}"
        );
    }
    assert_eq!(
        encoding::<RobotState>(),
        "application/json;hexapod.RobotState"
    );
}

#[test]
fn every_schema_is_registered_once_and_dispatches() {
    let names = schema_names();
    let mut unique = names.clone();
    unique.sort_unstable();
    unique.dedup();
    assert_eq!(unique.len(), names.len());
    for name in &names {
        let schema = json_schema_named(name).unwrap();
        let properties = &schema["properties"];
        let flat = ["timestamp", "seq", "frame_id"]
            .iter()
            .all(|f| properties.get(f).is_some());
        let nested = properties.get("header").is_some();
        // Foxglove's layouts keep the envelope at the root; every other message nests it.
        let foxglove = [PointCloud::SCHEMA, ElevationMap::SCHEMA, CostMap::SCHEMA].contains(name);
        assert_eq!((flat, nested), (foxglove, !foxglove), "{name}: {schema}");
    }
    let value = decode_named(PointCloud::SCHEMA, &encode(&cloud(2, 1))).unwrap();
    assert_eq!(value["width"], 2);
    assert!(matches!(
        decode_named("hexapod.Nope", b"{}"),
        Err(MessageError::NotASchema(_))
    ));
    // A valid cloud sent under the map's schema is refused by the map's checks.
    assert!(decode_named(ElevationMap::SCHEMA, &encode(&cloud(2, 1))).is_err());
    for topic in crate::keys::Topic::ALL {
        if let Some(schema) = schema_of_topic(topic) {
            assert!(names.contains(&schema));
        }
    }
}

#[test]
fn foxglove_layouts_carry_the_header_at_the_root_and_refuse_unknown_fields() {
    let original = cloud(2, 1);
    let bytes = encode(&original);
    let json: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
    assert_eq!(json["timestamp"]["sec"], 1);
    assert_eq!(json["seq"], 7);
    assert_eq!(json["frame_id"], "camera");
    assert!(json.get("header").is_none());
    let back: PointCloud = decode(&bytes, Some(PointCloud::SCHEMA)).unwrap();
    assert_eq!(back, original);
    let mut extra = json.clone();
    extra["header"] = serde_json::json!({});
    let refused = decode::<PointCloud>(&serde_json::to_vec(&extra).unwrap(), None).unwrap_err();
    assert!(refused.to_string().contains("header"), "{refused}");
    // The header's own rule holds for them too.
    let mut bad = json;
    bad["frame_id"] = "has space".into();
    let refused = decode::<PointCloud>(&serde_json::to_vec(&bad).unwrap(), None).unwrap_err();
    assert!(matches!(
        refused,
        MessageError::Invalid {
            reason: Invalid::FrameId(_),
            ..
        }
    ));
}

#[test]
fn a_packed_grid_unpacks_to_its_cells_and_validates() {
    let cells: Vec<[f32; 2]> = (0..6).map(|k| [k as f32, f32::NAN]).collect();
    let grid = Grid::pack(
        Header::new(Time::from_nanos(5), 3, GROUND_FRAME),
        (-1.0, 2.0),
        0.5,
        3,
        ["height", "variance"],
        cells.iter().copied(),
    );
    assert_eq!(grid.origin_m(), (-1.0, 2.0));
    assert_eq!((grid.row_stride, grid.cell_stride), (24, 8));
    let map = ElevationMap(grid);
    map.validate().unwrap();
    let back: Vec<[f32; 2]> = map.0.cells(["height", "variance"]).unwrap().collect();
    assert_eq!(back.len(), 6);
    for (a, b) in back.iter().zip(&cells) {
        assert_eq!(a[0], b[0]);
        assert!(a[1].is_nan());
    }
    // Layers in another order, one layer, a layer that is not there.
    let swapped: Vec<[f32; 2]> = map.0.cells(["variance", "height"]).unwrap().collect();
    assert_eq!(swapped[4][1], 4.0);
    assert_eq!(map.0.cells(["height"]).unwrap().nth(5), Some([5.0]));
    assert!(map.0.cells(["cost"]).is_none());
}

#[test]
fn operator_messages_refuse_what_no_operator_means() {
    let goal = OperatorGoal {
        header: Header::new(Time::from_nanos(1), 1, GROUND_FRAME),
        goal_m: [3.0, -1.0],
        heading_rad: Some(0.5),
        issued_by: "ops@laptop".into(),
    };
    let back: OperatorGoal = decode(&encode(&goal), Some(OperatorGoal::SCHEMA)).unwrap();
    assert_eq!(back, goal);
    let mut far = goal.clone();
    far.goal_m[1] = 2.0e4;
    assert!(matches!(
        far.validate(),
        Err(Invalid::OutOfRange { what: "goal_m", .. })
    ));
    let mut nan = goal.clone();
    nan.heading_rad = Some(f64::NAN);
    assert!(nan.validate().is_err());
    let mut injected = goal.clone();
    injected.issued_by = "ops\n2026 ERROR forged log line".into();
    assert!(matches!(injected.validate(), Err(Invalid::IssuedBy { .. })));
    let command = OperatorCommand {
        header: Header::new(Time::from_nanos(1), 1, GROUND_FRAME),
        issued_by: "x".repeat(129),
    };
    assert!(command.validate().is_err());
    // Each operator key carries its schema.
    use crate::keys::Topic;
    assert_eq!(
        schema_of_topic(Topic::OperatorGoal),
        Some(OperatorGoal::SCHEMA)
    );
    assert_eq!(
        schema_of_topic(Topic::OperatorStop),
        Some(OperatorCommand::SCHEMA)
    );
}
