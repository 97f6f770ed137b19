//! The simulated drive's EDS (`bridge/eds/hexapod-simdrive.eds`, which independent CANopen
//! tools load) describes the drive as it is: every object it lists is readable by SDO with the
//! size of its data type, configuration defaults equal the drive's power-on values, and read-only
//! objects refuse writes.

use std::collections::BTreeMap;

use hexapod_bridge::canopen::sdo::{AbortCode, Address};
use hexapod_bridge::canopen::NodeId;
use hexapod_bridge::simdrive::{DriveSettings, SimDrive};

const NODE: u8 = 9;

/// Sections of an INI file: name -> key -> value.
fn sections(text: &str) -> BTreeMap<String, BTreeMap<String, String>> {
    let mut out: BTreeMap<String, BTreeMap<String, String>> = BTreeMap::new();
    let mut current = None;
    for line in text.lines().map(str::trim) {
        if line.is_empty() || line.starts_with(';') {
            continue;
        }
        if let Some(name) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
            current = Some(name.to_string());
            out.entry(name.to_string()).or_default();
        } else if let (Some(section), Some((k, v))) = (&current, line.split_once('=')) {
            out.get_mut(section)
                .unwrap()
                .insert(k.trim().to_string(), v.trim().to_string());
        } else {
            panic!("EDS line outside a section or without '=': {line:?}");
        }
    }
    out
}

fn number(text: &str) -> i64 {
    let (negative, digits) = match text.strip_prefix('-') {
        Some(d) => (true, d),
        None => (false, text),
    };
    let value = match digits
        .strip_prefix("0x")
        .or_else(|| digits.strip_prefix("0X"))
    {
        Some(hex) => i64::from_str_radix(hex, 16),
        None => digits.parse(),
    }
    .unwrap_or_else(|_| panic!("not a number: {text}"));
    if negative {
        -value
    } else {
        value
    }
}

/// Bytes and signedness of a CiA 301 data type.
fn data_type(code: i64) -> (usize, bool) {
    match code {
        0x2 => (1, true),
        0x3 => (2, true),
        0x4 => (4, true),
        0x5 => (1, false),
        0x6 => (2, false),
        0x7 => (4, false),
        _ => panic!("data type 0x{code:X} not used by this drive"),
    }
}

fn value_of(bytes: &[u8], signed: bool) -> i64 {
    let mut raw = [0u8; 8];
    raw[..bytes.len()].copy_from_slice(bytes);
    let v = u64::from_le_bytes(raw);
    let bits = 8 * bytes.len() as u32;
    if signed && bits < 64 && v >> (bits - 1) & 1 == 1 {
        (v | !0u64 << bits) as i64
    } else {
        v as i64
    }
}

/// Objects whose power-on value is a measurement or follows the plant, not a setting.
const MEASURED: [u16; 5] = [0x6041, 0x6064, 0x6077, 0x6078, 0x607A];

#[test]
fn the_eds_describes_the_simulated_drive() {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/eds/hexapod-simdrive.eds"
    ))
    .unwrap();
    let eds = sections(&text);
    let mut drive = SimDrive::new(DriveSettings {
        node: NodeId::new(NODE).unwrap(),
        metres_per_count: 1e-6,
        max_speed_m_s: 0.1,
        max_accel_m_s2: 1.0,
        initial_position_m: 0.9,
        rated_force_n: 1600.0,
    });
    let mut listed = Vec::new();
    for list in ["MandatoryObjects", "OptionalObjects"] {
        let objects = &eds[list];
        let n = number(&objects["SupportedObjects"]);
        for k in 1..=n {
            listed.push(number(&objects[&k.to_string()]) as u16);
        }
    }
    assert!(
        listed.contains(&0x1000) && listed.contains(&0x1018),
        "mandatory objects"
    );
    let mut checked = 0;
    for index in listed {
        let name = format!("{index:04X}");
        let object = eds
            .get(&name)
            .unwrap_or_else(|| panic!("[{name}] is listed but missing"));
        let subs: Vec<(u8, &BTreeMap<String, String>)> = match number(&object["ObjectType"]) {
            0x7 => vec![(0, object)],
            0x8 | 0x9 => (0..number(&object["SubNumber"]))
                .map(|s| {
                    let key = format!("{name}sub{s:X}");
                    (
                        s as u8,
                        eds.get(&key).unwrap_or_else(|| panic!("[{key}] missing")),
                    )
                })
                .collect(),
            t => panic!("[{name}]: object type 0x{t:X}"),
        };
        for (subindex, entry) in subs {
            let at = Address { index, subindex };
            let (size, signed) = data_type(number(&entry["DataType"]));
            let bytes = drive
                .read(at)
                .unwrap_or_else(|e| panic!("{at}: listed in the EDS, refused by the drive: {e}"));
            assert_eq!(bytes.len(), size, "{at}: size");
            let default = &entry["DefaultValue"];
            let expected = match default.strip_prefix("$NODEID+") {
                Some(rest) => number(rest) + i64::from(NODE),
                None => number(default),
            };
            let expected = if signed {
                expected
            } else {
                expected & ((1i64 << (8 * size)) - 1)
            };
            if !MEASURED.contains(&index) {
                assert_eq!(value_of(&bytes, signed), expected, "{at}: default value");
            }
            let access = entry["AccessType"].as_str();
            if access == "ro" || access == "const" {
                assert_eq!(
                    drive.write(at, &bytes),
                    Err(AbortCode::READ_ONLY),
                    "{at}: read-only in the EDS"
                );
            }
            checked += 1;
        }
    }
    assert!(checked > 40, "only {checked} entries checked");
}
