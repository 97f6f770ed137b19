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
fn a_cloud_round_trips_as_protobuf_with_its_nan_pixel_and_its_seq_beside_it() {
    let c = cloud(4, 3);
    assert_eq!(
        encoding::<PointCloud>(),
        "application/protobuf;foxglove.PointCloud"
    );
    let bytes = encode(&c);
    // Binary: the 48 points' 576 bytes and a few dozen of envelope, not base64 in JSON.
    assert!(bytes.len() < 4 * 3 * 12 + 100, "{} bytes", bytes.len());
    let back: PointCloud = decode_with_seq(&bytes, Some("foxglove.PointCloud"), Some(7)).unwrap();
    assert_eq!(back.data.0, c.data.0, "bit-exact, the NaN pixel included");
    let z1 = f32::from_le_bytes(back.data.0[12 + 8..12 + 12].try_into().unwrap());
    assert!(z1.is_nan());
    assert_eq!(back.header, c.header);
    assert_eq!((back.fields, back.pose), (c.fields.clone(), c.pose));
    // foxglove.PointCloud is one row: the organized cloud's 4 x 3 arrives as 12 x 1.
    assert_eq!((back.width, back.height), (12, 1));
    // Without the seq beside it, the envelope's seq is 0.
    let back: PointCloud = decode(&bytes, None).unwrap();
    assert_eq!(back.header.seq, 0);
}

/// The fields of a protobuf message, read by hand (tag, wire type, the field's bytes), to check
/// what the wire holds independently of the crate that wrote it.
fn protobuf_fields(mut bytes: &[u8]) -> Vec<(u32, u8, Vec<u8>)> {
    fn varint(bytes: &mut &[u8]) -> u64 {
        let mut value = 0u64;
        for shift in (0..64).step_by(7) {
            let (byte, rest) = bytes.split_first().unwrap();
            *bytes = rest;
            value |= u64::from(byte & 0x7f) << shift;
            if byte & 0x80 == 0 {
                break;
            }
        }
        value
    }
    let mut fields = Vec::new();
    while !bytes.is_empty() {
        let key = varint(&mut bytes);
        let (tag, wire_type) = ((key >> 3) as u32, (key & 7) as u8);
        let len = match wire_type {
            0 => {
                let value = varint(&mut bytes);
                fields.push((tag, 0, value.to_le_bytes().to_vec()));
                continue;
            }
            1 => 8,
            2 => varint(&mut bytes) as usize,
            5 => 4,
            other => panic!("wire type {other}"),
        };
        let (field, rest) = bytes.split_at(len);
        fields.push((tag, wire_type, field.to_vec()));
        bytes = rest;
    }
    fields
}

#[test]
fn a_grid_on_the_wire_has_foxglove_grids_field_numbers() {
    // foxglove/Grid.proto: timestamp 1, frame_id 2, pose 3, column_count 4 (fixed32),
    // cell_size 5, row_stride 6 (fixed32), cell_stride 7 (fixed32), fields 8, data 9.
    let m = map(5, 4);
    let fields = protobuf_fields(&encode(&m));
    let field = |tag: u32| {
        let found: Vec<_> = fields.iter().filter(|f| f.0 == tag).collect();
        assert_eq!(found.len(), 1, "field {tag} once in {fields:?}");
        (found[0].1, found[0].2.clone())
    };
    assert_eq!(field(2), (2, GROUND_FRAME.as_bytes().to_vec()));
    assert_eq!(field(4), (5, 5u32.to_le_bytes().to_vec()));
    assert_eq!(field(6), (5, 40u32.to_le_bytes().to_vec()));
    assert_eq!(field(7), (5, 8u32.to_le_bytes().to_vec()));
    assert_eq!(field(9), (2, m.0.data.0.clone()));
    // The timestamp (42 ns): {sec 1, nsec 2}, sec 0 left out as protobuf leaves defaults.
    let (wire, stamp) = field(1);
    assert_eq!(wire, 2);
    assert_eq!(
        protobuf_fields(&stamp),
        [(2, 0, 42u64.to_le_bytes().to_vec())]
    );
    // Two layers, each {name 1, offset 2 (fixed32), type 3 (enum: 7 is FLOAT32)}.
    let layers: Vec<_> = fields.iter().filter(|f| f.0 == 8).collect();
    assert_eq!(layers.len(), 2);
    let variance = protobuf_fields(&layers[1].2);
    assert_eq!(variance[0], (1, 2, b"variance".to_vec()));
    assert_eq!(variance[1], (2, 5, 4u32.to_le_bytes().to_vec()));
    assert_eq!(variance[2], (3, 0, 7u64.to_le_bytes().to_vec()));
}

#[test]
fn a_cloud_whose_data_does_not_match_its_header_is_refused() {
    // On the wire: a partial point.
    let mut c = cloud(4, 3);
    c.data.0.truncate(4 * 3 * 12 - 4);
    let err = decode::<PointCloud>(&encode(&c), None).unwrap_err();
    assert!(err.to_string().contains("header says 11 elements"), "{err}");
    let mut c = cloud(2, 2);
    c.fields[2].offset = 10;
    let err = decode::<PointCloud>(&encode(&c), None).unwrap_err();
    assert!(err.to_string().contains("overruns"), "{err}");
    // In the process: an organized cloud whose rows do not hold its points.
    let mut c = cloud(4, 3);
    c.height = 4;
    let err = c.validate().unwrap_err();
    assert!(err.to_string().contains("header says 16 elements"), "{err}");
}

#[test]
fn protobuf_that_is_torn_or_lacks_what_a_message_needs_is_refused_by_name() {
    let bytes = encode(&map(3, 2));
    // Torn anywhere inside: a protobuf error naming the schema, never a panic.
    for cut in [1, 5, bytes.len() / 2, bytes.len() - 1] {
        match decode::<ElevationMap>(&bytes[..cut], None) {
            Err(MessageError::Protobuf { schema, .. })
            | Err(MessageError::Invalid { schema, .. }) => {
                assert_eq!(schema, "foxglove.Grid")
            }
            other => panic!("cut at {cut}: {other:?}"),
        }
    }
    // Empty: every field absent, the timestamp first.
    let err = decode::<ElevationMap>(&[], None).unwrap_err();
    assert!(err.to_string().contains("`timestamp` is missing"), "{err}");
    // A numeric type out of any range Foxglove has.
    let mut grid = protobuf::grid_to(&map(1, 1).0);
    grid.fields[0].r#type = 1 << 20;
    let err = decode::<ElevationMap>(&protobuf::encode(&grid), None).unwrap_err();
    assert!(
        err.to_string().contains("unsupported numeric type 1048576"),
        "{err}"
    );
    // No pose orientation: no default quaternion stands in for it.
    let mut grid = protobuf::grid_to(&map(1, 1).0);
    grid.pose.as_mut().unwrap().orientation = None;
    let err = decode::<ElevationMap>(&protobuf::encode(&grid), None).unwrap_err();
    assert!(err.to_string().contains("pose.orientation"), "{err}");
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
    // 2^29 + 1 columns of 8 bytes are 2^32 + 8 bytes a row: wrapped in u32, the row stride 8
    // of a one-column map (found by the messages fuzz target's corpus, replayed with overflow
    // checks). Taken, the map would claim half a billion columns over 20 cells.
    let mut bad = map(1, 20);
    bad.0.column_count = (1 << 29) + 1;
    let err = decode::<ElevationMap>(&encode(&bad), None).unwrap_err();
    assert!(
        err.to_string()
            .contains("row_stride 8 != column_count 536870913"),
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
fn a_stamp_of_a_second_or_more_in_nanoseconds_is_refused() {
    // Foxglove's Timestamp carries such nanoseconds into seconds: the stamp would not mean
    // one instant (the messages fuzz target found it in a protobuf cloud; its input is in the
    // corpus).
    let imu = |nsec| Imu {
        header: Header::new(Time { sec: 1, nsec }, 0, "imu"),
        orientation: YawPitchRoll::new(0.1, 0.0, 0.0),
    };
    assert!(decode::<Imu>(&encode(&imu(999_999_999)), None).is_ok());
    let err = decode::<Imu>(&encode(&imu(1_000_000_000)), None).unwrap_err();
    assert!(
        err.to_string()
            .contains("header.timestamp.nsec 1000000000 is not below 1000000000"),
        "{err}"
    );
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
fn json_views_name_base64_data_and_every_field() {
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
        let foxglove = name.starts_with("foxglove.");
        assert_eq!((flat, nested), (foxglove, !foxglove), "{name}: {schema}");
        let (wire, schema_encoding, data) = recording_schema_named(name).unwrap();
        assert_eq!(wire == Wire::Protobuf, foxglove, "{name}");
        assert_eq!(
            schema_encoding,
            if foxglove { "protobuf" } else { "jsonschema" }
        );
        assert!(!data.is_empty());
    }
    let value = decode_named(PointCloud::SCHEMA, &encode(&cloud(2, 1))).unwrap();
    assert_eq!(value["width"], 2);
    assert!(matches!(
        decode_named("hexapod.Nope", b"{}"),
        Err(MessageError::NotASchema(_))
    ));
    // A valid cloud sent under the map's schema is refused, naming the map's schema.
    assert!(matches!(
        decode::<ElevationMap>(&encode(&cloud(2, 1)), Some(ElevationMap::SCHEMA)),
        Err(MessageError::Protobuf { .. } | MessageError::Invalid { .. })
    ));
    // A cost map's layer is no elevation map, though both travel as foxglove.Grid.
    let cost = CostMap(Grid::pack(
        Header::new(Time::from_nanos(1), 1, GROUND_FRAME),
        (0.0, 0.0),
        0.1,
        1,
        ["cost"],
        [[0.5f32]],
    ));
    let err = decode::<ElevationMap>(&encode(&cost), Some("foxglove.Grid")).unwrap_err();
    assert!(
        err.to_string().contains("no float32 field `height`"),
        "{err}"
    );
    assert!(decode_named(Grid::SCHEMA, &encode(&cost)).is_ok());
    for topic in crate::keys::Topic::ALL {
        if let Some(schema) = schema_of_topic(topic) {
            assert!(names.contains(&schema));
        }
    }
    // By the encoding: the MIME type must be the schema's wire form.
    let imu = Imu {
        header: Header::new(Time::default(), 0, "imu"),
        orientation: YawPitchRoll::new(0.1, 0.0, 0.0),
    };
    assert!(decode_encoded(&encoding::<Imu>(), &encode(&imu), None).is_ok());
    let wrong = decode_encoded("application/protobuf;hexapod.Imu", &encode(&imu), None);
    assert!(
        matches!(wrong, Err(MessageError::WrongWire { .. })),
        "{wrong:?}"
    );
}

#[test]
fn an_older_json_cloud_is_brought_to_protobuf_and_a_broken_one_refused() {
    let c = cloud(2, 2);
    let (upgraded, wire) = upgrade_legacy("application/json;hexapod.PointCloud", &encode_json(&c))
        .unwrap()
        .unwrap();
    assert_eq!(upgraded, "application/protobuf;foxglove.PointCloud");
    let back: PointCloud = decode(&wire, Some(PointCloud::SCHEMA)).unwrap();
    assert_eq!(back.data, c.data);
    assert!(upgrade_legacy("application/json;hexapod.PointCloud", b"{}").is_err());
    assert_eq!(upgrade_legacy(&encoding::<Imu>(), b"{}").unwrap(), None);
    assert_eq!(
        upgrade_legacy("application/protobuf;foxglove.Grid", b"").unwrap(),
        None
    );
}

#[test]
fn foxglove_json_views_carry_the_header_at_the_root_and_refuse_unknown_fields() {
    let original = cloud(2, 1);
    let bytes = encode_json(&original);
    let json: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
    assert_eq!(json["timestamp"]["sec"], 1);
    assert_eq!(json["seq"], 7);
    assert_eq!(json["frame_id"], "camera");
    assert!(json.get("header").is_none());
    let back: PointCloud = decode_json(&bytes).unwrap();
    assert_eq!(back, original);
    let mut extra = json.clone();
    extra["header"] = serde_json::json!({});
    let refused = decode_json::<PointCloud>(&serde_json::to_vec(&extra).unwrap()).unwrap_err();
    assert!(refused.to_string().contains("header"), "{refused}");
    // The header's own rule holds for them too.
    let mut bad = json;
    bad["frame_id"] = "has space".into();
    let refused = decode_json::<PointCloud>(&serde_json::to_vec(&bad).unwrap()).unwrap_err();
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
