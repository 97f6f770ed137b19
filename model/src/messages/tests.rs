use super::*;

fn cloud(width: u32, height: u32) -> PointCloud {
    let points = (width * height) as usize;
    let mut values = Vec::with_capacity(points * 3);
    for i in 0..points {
        values.extend([i as f32 * 0.01, -0.5, if i == 1 { f32::NAN } else { 0.1 }]);
    }
    PointCloud {
        timestamp: Time::from_nanos(1_500_000_123),
        seq: 7,
        frame_id: "camera".into(),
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
        timestamp: Time::from_nanos(42),
        seq: 1,
        frame_id: "ground".into(),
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
    assert_eq!(back.timestamp, c.timestamp);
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
        timestamp: Time::default(),
        seq: 0,
        frame_id: "imu".into(),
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
        timestamp: Time::default(),
        seq: 0,
        frame_id: "ground".into(),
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
        assert!(
            schema["properties"].get("timestamp").is_some(),
            "{name} has no timestamp"
        );
        assert!(
            schema["properties"].get("seq").is_some(),
            "{name} has no seq"
        );
        assert!(
            schema["properties"].get("frame_id").is_some(),
            "{name} has no frame_id"
        );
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
