//! Every message type of the stack and its wire encoding.
//!
//! Two wire forms ([`Wire`]). Bulk data (the depth cloud, the elevation and cost maps) travels as
//! protobuf in Foxglove's own schemas (`foxglove.PointCloud`, `foxglove.Grid`, from the official
//! `foxglove` crate: Zenoh encoding `application/protobuf;<schema>`), so that Foxglove and any
//! protobuf reader decode it natively; everything small (state, plans, status, commands) is JSON
//! (`application/json;<schema>`) with a JSON Schema per type from schemars. Every message has a
//! JSON view as well (its serde form: bulk arrays packed little-endian and base64-encoded in
//! Foxglove's layouts), which `hexapod echo` prints and files hold. Every message carries one
//! [`Header`]: `timestamp` (`{sec, nsec}`, nanosecond resolution), `seq` and `frame_id`, nested as
//! `header` in JSON except in Foxglove's layouts, whose root holds them; Foxglove's schemas have
//! no `seq`, so it travels beside the payload (the sample's attachment). Decoding checks the
//! schema name, the payload's shape and every invariant ([`Message::validate`]): a bad message is
//! an error, never a panic.

use base64::Engine;
use schemars::JsonSchema;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::pose::{BodyPose, YawPitchRoll};
use crate::stats::Percentiles;

/// Why a received message was refused.
#[derive(Debug, Error)]
pub enum MessageError {
    #[error("schema `{got}` where `{expected}` was expected")]
    UnknownSchema { expected: &'static str, got: String },
    #[error("`{0}` is not a schema of this stack")]
    NotASchema(String),
    #[error("`{schema}` travels as {expected}, not {got}")]
    WrongWire {
        schema: String,
        expected: &'static str,
        got: String,
    },
    #[error("malformed {schema} JSON: {source}")]
    Json {
        schema: &'static str,
        source: serde_json::Error,
    },
    #[error("malformed {schema} protobuf: {reason}")]
    Protobuf {
        schema: &'static str,
        reason: String,
    },
    #[error("invalid {schema}: {reason}")]
    Invalid {
        schema: &'static str,
        #[source]
        reason: Invalid,
    },
}

/// Which invariant a message breaks that its type does not express, naming the field.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum Invalid {
    #[error("{field}[{index}] is not finite ({value})")]
    NotFinite {
        field: String,
        index: usize,
        value: f64,
    },
    #[error("{0} is not finite")]
    NotFiniteValue(&'static str),
    #[error("{field}.nsec {nsec} is not below 1000000000")]
    Nanoseconds { field: &'static str, nsec: u32 },
    #[error("frame_id `{0}` must be non-empty printable ASCII")]
    FrameId(String),
    #[error("field `{field}` has unsupported numeric type {numeric_type}")]
    NumericType { field: String, numeric_type: i32 },
    #[error("`{0}` is missing")]
    Missing(&'static str),
    #[error("field `{field}` at offset {offset} overruns the stride {stride}")]
    Overrun {
        field: String,
        offset: u32,
        stride: u32,
    },
    #[error("no float32 field `{0}`")]
    MissingField(String),
    #[error(
        "data has {bytes} bytes, header says {elements} elements x {stride} bytes = {expected}"
    )]
    DataLength {
        bytes: usize,
        elements: usize,
        stride: u32,
        expected: usize,
    },
    #[error("pose orientation is not a unit quaternion (norm {0})")]
    NotUnitQuaternion(f64),
    #[error("cell_size must be positive, got {0} x {1}")]
    CellSize(f64, f64),
    #[error("row_stride {row_stride} != column_count {column_count} x cell_stride {cell_stride}")]
    RowStride {
        row_stride: u32,
        column_count: u32,
        cell_stride: u32,
    },
    #[error("data has {bytes} bytes, not whole rows of {row_stride}")]
    PartialRows { bytes: usize, row_stride: u32 },
    #[error("swing legs {0:?} are not a tripod")]
    NotATripod([u8; 3]),
    #[error("segment duration {0} must be positive")]
    SegmentDuration(f64),
    #[error("{field}: leg {leg} does not exist: legs are 1-6")]
    NoSuchLeg { field: &'static str, leg: u8 },
    #[error("leg {leg}: {candidates} candidates but {costs} costs")]
    Candidates {
        leg: u8,
        candidates: usize,
        costs: usize,
    },
    #[error("leg {0}: profile distance not finite")]
    ProfileDistance(u8),
    #[error("{what}: {detail}")]
    OutOfRange { what: &'static str, detail: String },
    #[error("issued_by: at most {max} printable characters, got {got}")]
    IssuedBy { max: usize, got: usize },
    #[error("encoding `{got}` where `{expected}` was expected")]
    Encoding { got: String, expected: &'static str },
    #[error("an image of {width} x {height} pixels has none")]
    EmptyImage { width: u32, height: u32 },
    #[error("step {step} is shorter than a row of {width} pixels of {pixel_bytes} bytes")]
    Step {
        step: u32,
        width: u32,
        pixel_bytes: u32,
    },
    #[error("data has {bytes} bytes, {height} rows of {step} are {expected}")]
    ImageLength {
        bytes: usize,
        step: u32,
        height: u32,
        expected: usize,
    },
    #[error("{field} has {got} values, not {expected}")]
    Length {
        field: &'static str,
        expected: usize,
        got: usize,
    },
}

/// A timestamp as foxglove writes it.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Default, Serialize, Deserialize, JsonSchema,
)]
#[serde(deny_unknown_fields)]
pub struct Time {
    pub sec: u32,
    pub nsec: u32,
}

impl Time {
    pub fn from_nanos(nanos: u64) -> Self {
        Self {
            sec: (nanos / 1_000_000_000) as u32,
            nsec: (nanos % 1_000_000_000) as u32,
        }
    }

    pub fn as_nanos(&self) -> u64 {
        u64::from(self.sec) * 1_000_000_000 + u64::from(self.nsec)
    }

    /// `nsec` is below a second, as Foxglove's and protobuf's timestamps require: a stamp of
    /// 1 s and 3.7e9 ns would read as 4.7 s in one tool and be carried to 4 s 0.7e9 in another.
    pub fn validate(&self, field: &'static str) -> Result<(), Invalid> {
        if self.nsec >= 1_000_000_000 {
            return Err(Invalid::Nanoseconds {
                field,
                nsec: self.nsec,
            });
        }
        Ok(())
    }
}

/// How a message type travels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wire {
    /// JSON, with the type's JSON Schema.
    Json,
    /// Protobuf in a Foxglove schema (its `FileDescriptorSet` from the `foxglove` crate).
    Protobuf,
}

impl Wire {
    /// The MIME type of the Zenoh encoding.
    pub fn mime(self) -> &'static str {
        match self {
            Wire::Json => "application/json",
            Wire::Protobuf => "application/protobuf",
        }
    }

    /// The MCAP message encoding (and, as `jsonschema` or `protobuf`, the schema encoding).
    pub fn mcap_message_encoding(self) -> &'static str {
        match self {
            Wire::Json => "json",
            Wire::Protobuf => "protobuf",
        }
    }

    /// The wire form a Zenoh encoding's MIME type names.
    pub fn of_mime(mime: &str) -> Option<Self> {
        match mime {
            "application/json" => Some(Wire::Json),
            "application/protobuf" => Some(Wire::Protobuf),
            _ => None,
        }
    }
}

/// A message type with a schema name, a wire form and invariants.
pub trait Message: Serialize + DeserializeOwned + JsonSchema {
    /// Schema name, also the Zenoh encoding's schema and the MCAP schema name.
    const SCHEMA: &'static str;
    /// How it travels.
    const WIRE: Wire = Wire::Json;

    fn header(&self) -> &Header;

    /// Checks every invariant of the payload the type does not express (lengths, finiteness,
    /// ranges); [`decode`] checks the header's.
    fn validate(&self) -> Result<(), Invalid>;

    /// The payload on the wire.
    fn to_wire(&self) -> Vec<u8> {
        encode_json(self)
    }

    /// Parses a payload, not yet validated. `seq` is the envelope's number where the wire form
    /// has no field for it (Foxglove's schemas): carried beside the payload, `None` when not.
    fn from_wire(bytes: &[u8], seq: Option<u64>) -> Result<Self, MessageError> {
        let _ = seq;
        parse_json(bytes)
    }

    /// The schema a recording carries for the type: its encoding (`jsonschema`, `protobuf`)
    /// and its data (a JSON Schema, a protobuf `FileDescriptorSet`).
    fn recording_schema() -> (&'static str, std::borrow::Cow<'static, [u8]>) {
        let schema = serde_json::to_vec(&json_schema::<Self>()).expect("schemas serialize");
        ("jsonschema", schema.into())
    }

    /// The envelope's `seq` as the wire form leaves it to travel beside the payload (see
    /// [`Message::from_wire`]); `None` when the payload holds it.
    fn seq_beside_payload(&self) -> Option<u64> {
        match Self::WIRE {
            Wire::Json => None,
            Wire::Protobuf => Some(self.header().seq),
        }
    }
}

/// The Zenoh encoding string of a message type.
pub fn encoding<T: Message>() -> String {
    format!("{};{}", T::WIRE.mime(), T::SCHEMA)
}

/// Encode a message in its wire form.
pub fn encode<T: Message>(message: &T) -> Vec<u8> {
    message.to_wire()
}

/// Encode a message's JSON view (what files hold and `hexapod echo` prints).
pub fn encode_json<T: Message>(message: &T) -> Vec<u8> {
    serde_json::to_vec(message).expect("message types serialize infallibly")
}

fn parse_json<T: Message>(bytes: &[u8]) -> Result<T, MessageError> {
    serde_json::from_slice(bytes).map_err(|source| MessageError::Json {
        schema: T::SCHEMA,
        source,
    })
}

fn validated<T: Message>(message: T) -> Result<T, MessageError> {
    message
        .header()
        .validate()
        .and_then(|()| message.validate())
        .map_err(|reason| MessageError::Invalid {
            schema: T::SCHEMA,
            reason,
        })?;
    Ok(message)
}

fn check_schema<T: Message>(schema: Option<&str>) -> Result<(), MessageError> {
    match schema {
        Some(got) if got != T::SCHEMA => Err(MessageError::UnknownSchema {
            expected: T::SCHEMA,
            got: got.to_owned(),
        }),
        _ => Ok(()),
    }
}

/// Decode and validate a payload in its wire form; `schema` is the name the sender declared
/// (`None`: not declared).
pub fn decode<T: Message>(bytes: &[u8], schema: Option<&str>) -> Result<T, MessageError> {
    decode_with_seq(bytes, schema, None)
}

/// [`decode`], with the envelope's `seq` that travelled beside the payload, if any.
pub fn decode_with_seq<T: Message>(
    bytes: &[u8],
    schema: Option<&str>,
    seq: Option<u64>,
) -> Result<T, MessageError> {
    check_schema::<T>(schema)?;
    validated(T::from_wire(bytes, seq)?)
}

/// Decode and validate a message's JSON view (a file written by [`encode_json`]).
pub fn decode_json<T: Message>(bytes: &[u8]) -> Result<T, MessageError> {
    validated(parse_json(bytes)?)
}

/// The JSON Schema of a message type.
pub fn json_schema<T: Message>() -> serde_json::Value {
    serde_json::to_value(schemars::schema_for!(T)).expect("schemas serialize")
}

fn finite(name: &str, values: &[f64]) -> Result<(), Invalid> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(Invalid::NotFinite {
            field: name.to_owned(),
            index,
            value: values[index],
        }),
        None => Ok(()),
    }
}

/// The ground (world) frame: z up, fixed to the terrain.
pub const GROUND_FRAME: &str = "ground";
/// The body frame: origin at the body centre, x forward, z up.
pub const BODY_FRAME: &str = "body";

/// Every message's envelope, apart from its payload: when it was made (the time of the data it
/// holds), its number in its stream, and the frame its coordinates are in.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Header {
    pub timestamp: Time,
    pub seq: u64,
    pub frame_id: String,
}

impl Header {
    pub fn new(timestamp: Time, seq: u64, frame_id: impl Into<String>) -> Self {
        Self {
            timestamp,
            seq,
            frame_id: frame_id.into(),
        }
    }

    /// A frame id is printable ASCII without spaces, as a key-expression chunk and a Foxglove
    /// frame name must be; the stamp's nanoseconds are below a second.
    pub fn validate(&self) -> Result<(), Invalid> {
        self.timestamp.validate("header.timestamp")?;
        let frame_id = &self.frame_id;
        if frame_id.is_empty() || !frame_id.bytes().all(|b| b.is_ascii_graphic()) {
            return Err(Invalid::FrameId(frame_id.to_owned()));
        }
        Ok(())
    }
}

/// foxglove.PackedElementField numeric types used here.
pub const FLOAT32: u8 = 7;
pub const FLOAT64: u8 = 8;

/// One packed field, as foxglove.PackedElementField.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PackedElementField {
    pub name: String,
    pub offset: u32,
    /// foxglove NumericType: 7 float32, 8 float64.
    #[serde(rename = "type")]
    pub numeric_type: u8,
}

impl PackedElementField {
    /// A little-endian float32 field at `offset` bytes into each element.
    pub fn float32(name: &str, offset: u32) -> Self {
        Self {
            name: name.to_owned(),
            offset,
            numeric_type: FLOAT32,
        }
    }

    /// Consecutive float32 fields from offset 0 (e.g. `x, y, z` or `height, variance`).
    pub fn float32_fields(names: &[&str]) -> Vec<Self> {
        names
            .iter()
            .enumerate()
            .map(|(i, name)| Self::float32(name, 4 * i as u32))
            .collect()
    }

    fn size(&self) -> Result<u32, Invalid> {
        match self.numeric_type {
            FLOAT32 => Ok(4),
            FLOAT64 => Ok(8),
            numeric_type => Err(Invalid::NumericType {
                field: self.name.clone(),
                numeric_type: numeric_type.into(),
            }),
        }
    }
}

/// Bytes carried as a base64 string (`contentEncoding: base64` in the schema).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PackedBytes(pub Vec<u8>);

impl Serialize for PackedBytes {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&base64::engine::general_purpose::STANDARD.encode(&self.0))
    }
}

impl<'de> Deserialize<'de> for PackedBytes {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let text = String::deserialize(d)?;
        base64::engine::general_purpose::STANDARD
            .decode(text.as_bytes())
            .map(PackedBytes)
            .map_err(serde::de::Error::custom)
    }
}

impl JsonSchema for PackedBytes {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "PackedBytes".into()
    }

    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        schemars::json_schema!({ "type": "string", "contentEncoding": "base64" })
    }
}

/// Packs `f32` values little-endian.
pub fn pack_f32(values: impl IntoIterator<Item = f32>) -> PackedBytes {
    PackedBytes(values.into_iter().flat_map(f32::to_le_bytes).collect())
}

/// Checks that packed fields fit their element stride and that the data holds whole elements.
fn check_packed(
    fields: &[PackedElementField],
    stride: u32,
    required: &[&str],
    data_len: usize,
    elements: usize,
) -> Result<(), Invalid> {
    for f in fields {
        if f.offset + f.size()? > stride {
            return Err(Invalid::Overrun {
                field: f.name.clone(),
                offset: f.offset,
                stride,
            });
        }
    }
    for name in required {
        if !fields
            .iter()
            .any(|f| f.name == *name && f.numeric_type == FLOAT32)
        {
            return Err(Invalid::MissingField((*name).to_owned()));
        }
    }
    let expected = elements * stride as usize;
    if data_len != expected {
        return Err(Invalid::DataLength {
            bytes: data_len,
            elements,
            stride,
            expected,
        });
    }
    Ok(())
}

/// A position and quaternion (foxglove.Pose).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Pose {
    pub position: Vector3Msg,
    pub orientation: QuaternionMsg,
}

#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Vector3Msg {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct QuaternionMsg {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Pose {
    pub fn identity() -> Self {
        Self {
            position: Vector3Msg::default(),
            orientation: QuaternionMsg {
                x: 0.0,
                y: 0.0,
                z: 0.0,
                w: 1.0,
            },
        }
    }

    fn validate(&self) -> Result<(), Invalid> {
        let (p, q) = (&self.position, &self.orientation);
        finite("pose", &[p.x, p.y, p.z, q.x, q.y, q.z, q.w])?;
        let norm = (q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w).sqrt();
        if (norm - 1.0).abs() > 1e-3 {
            return Err(Invalid::NotUnitQuaternion(norm));
        }
        Ok(())
    }
}

/// For a message in a Foxglove layout (foxglove.PointCloud, foxglove.Grid): in Rust its envelope
/// is the one [`Header`]; on the wire the envelope's fields sit at the root beside the payload's,
/// where Foxglove reads `timestamp` and `frame_id`. Given the message's payload fields, this
/// writes its private wire mirror (refusing unknown fields, so decoding stays as strict as every
/// other message's), the conversion from it, a serialisation through a borrowed mirror (no copy
/// of the data), and the mirror's JSON Schema as the message's.
macro_rules! foxglove_envelope {
    ($name:ident, $wire:ident { $($(#[$doc:meta])* $field:ident: $ty:ty,)* }) => {
        /// The wire form: the envelope flat at the root, as Foxglove reads it.
        #[derive(Deserialize, JsonSchema)]
        #[serde(deny_unknown_fields)]
        struct $wire {
            timestamp: Time,
            seq: u64,
            frame_id: String,
            $($(#[$doc])* $field: $ty,)*
        }

        impl From<$wire> for $name {
            fn from(w: $wire) -> Self {
                Self {
                    header: Header::new(w.timestamp, w.seq, w.frame_id),
                    $($field: w.$field,)*
                }
            }
        }

        impl Serialize for $name {
            fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
                #[derive(Serialize)]
                struct Borrowed<'a> {
                    timestamp: &'a Time,
                    seq: u64,
                    frame_id: &'a str,
                    $($(#[$doc])* $field: &'a $ty,)*
                }
                Borrowed {
                    timestamp: &self.header.timestamp,
                    seq: self.header.seq,
                    frame_id: &self.header.frame_id,
                    $($field: &self.$field,)*
                }
                .serialize(serializer)
            }
        }

        impl JsonSchema for $name {
            fn schema_name() -> std::borrow::Cow<'static, str> {
                stringify!($name).into()
            }

            fn json_schema(generator: &mut schemars::SchemaGenerator) -> schemars::Schema {
                $wire::json_schema(generator)
            }
        }
    };
}

/// An organized depth point cloud in the layout of foxglove.PointCloud (plus `width`, `height`).
/// Invalid pixels are NaN points: marked invalid, never faked.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(from = "PointCloudWire")]
pub struct PointCloud {
    pub header: Header,
    /// Sensor origin in `frame_id`.
    pub pose: Pose,
    pub width: u32,
    pub height: u32,
    pub point_stride: u32,
    pub fields: Vec<PackedElementField>,
    pub data: PackedBytes,
}

foxglove_envelope!(PointCloud, PointCloudWire {
    /// Sensor origin in `frame_id`.
    pose: Pose,
    width: u32,
    height: u32,
    point_stride: u32,
    fields: Vec<PackedElementField>,
    data: PackedBytes,
});

impl Message for PointCloud {
    const SCHEMA: &'static str = "foxglove.PointCloud";
    const WIRE: Wire = Wire::Protobuf;

    fn header(&self) -> &Header {
        &self.header
    }

    fn to_wire(&self) -> Vec<u8> {
        protobuf::encode(&protobuf::point_cloud_to(self))
    }

    fn from_wire(bytes: &[u8], seq: Option<u64>) -> Result<Self, MessageError> {
        protobuf::decode(bytes)
            .and_then(|m| protobuf::point_cloud_from(m, seq))
            .map_err(|e| e.named(Self::SCHEMA))
    }

    fn recording_schema() -> (&'static str, std::borrow::Cow<'static, [u8]>) {
        protobuf::schema::<foxglove::messages::PointCloud>()
    }

    fn validate(&self) -> Result<(), Invalid> {
        self.pose.validate()?;
        let points = self.width as usize * self.height as usize;
        check_packed(
            &self.fields,
            self.point_stride,
            &["x", "y", "z"],
            self.data.0.len(),
            points,
        )
    }
}

/// A grid of float32 layers in the layout of foxglove.Grid: the elevation map (layers `height`,
/// `variance`) and the planner's cost map (layer `cost`). NaN cells are unknown.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(from = "GridWire")]
pub struct Grid {
    pub header: Header,
    /// Origin (corner of cell 0) and orientation of the grid in `frame_id`.
    pub pose: Pose,
    pub column_count: u32,
    pub cell_size: Vector2Msg,
    pub row_stride: u32,
    pub cell_stride: u32,
    pub fields: Vec<PackedElementField>,
    pub data: PackedBytes,
}

foxglove_envelope!(Grid, GridWire {
    /// Origin (corner of cell 0) and orientation of the grid in `frame_id`.
    pose: Pose,
    column_count: u32,
    cell_size: Vector2Msg,
    row_stride: u32,
    cell_stride: u32,
    fields: Vec<PackedElementField>,
    data: PackedBytes,
});

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Vector2Msg {
    pub x: f64,
    pub y: f64,
}

impl Grid {
    /// An axis-aligned grid of float32 layers in `header`'s frame, packed: `column_count`
    /// columns of square cells, rows along y from the lower-left cell, whose corner is
    /// `origin_m`; `cells` gives each cell's values in the order of `layers`.
    pub fn pack<const N: usize>(
        header: Header,
        origin_m: (f64, f64),
        cell_m: f64,
        column_count: u32,
        layers: [&str; N],
        cells: impl IntoIterator<Item = [f32; N]>,
    ) -> Self {
        let cell_stride = 4 * N as u32;
        Grid {
            header,
            pose: Pose {
                position: Vector3Msg {
                    x: origin_m.0,
                    y: origin_m.1,
                    z: 0.0,
                },
                ..Pose::identity()
            },
            column_count,
            cell_size: Vector2Msg {
                x: cell_m,
                y: cell_m,
            },
            row_stride: column_count * cell_stride,
            cell_stride,
            fields: PackedElementField::float32_fields(&layers),
            data: pack_f32(cells.into_iter().flatten()),
        }
    }

    /// Each cell's values of `layers`, unpacked row by row; `None` when a layer is missing or
    /// does not fit in a cell (a validated grid has the layers its schema names).
    pub fn cells<const N: usize>(
        &self,
        layers: [&str; N],
    ) -> Option<impl Iterator<Item = [f32; N]> + '_> {
        let stride = self.cell_stride as usize;
        let mut offsets = [0usize; N];
        for (at, name) in offsets.iter_mut().zip(layers) {
            *at = self.fields.iter().find(|f| f.name == name)?.offset as usize;
            if stride == 0 || *at + 4 > stride {
                return None;
            }
        }
        Some(self.data.0.chunks_exact(stride).map(move |cell| {
            offsets
                .map(|at| f32::from_le_bytes([cell[at], cell[at + 1], cell[at + 2], cell[at + 3]]))
        }))
    }

    /// The corner of the lower-left cell, in the grid's frame.
    pub fn origin_m(&self) -> (f64, f64) {
        (self.pose.position.x, self.pose.position.y)
    }

    fn validate_layers(&self, layers: &[&str]) -> Result<(), Invalid> {
        self.pose.validate()?;
        let (cx, cy) = (self.cell_size.x, self.cell_size.y);
        if !(cx.is_finite() && cx > 0.0 && cy.is_finite() && cy > 0.0) {
            return Err(Invalid::CellSize(cx, cy));
        }
        // In u64: the product of two u32 wraps, and a wrapped one can equal a small stride.
        if u64::from(self.row_stride) != u64::from(self.column_count) * u64::from(self.cell_stride)
        {
            return Err(Invalid::RowStride {
                row_stride: self.row_stride,
                column_count: self.column_count,
                cell_stride: self.cell_stride,
            });
        }
        if self.row_stride == 0 || self.data.0.len() % self.row_stride as usize != 0 {
            return Err(Invalid::PartialRows {
                bytes: self.data.0.len(),
                row_stride: self.row_stride,
            });
        }
        let cells = self.data.0.len() / self.cell_stride as usize;
        check_packed(
            &self.fields,
            self.cell_stride,
            layers,
            self.data.0.len(),
            cells,
        )
    }
}

/// A newtype over [`Grid`] whose schema is the Grid's, inline at the root (Foxglove reads the
/// fields of the root object).
macro_rules! grid_schema {
    ($name:ident) => {
        impl JsonSchema for $name {
            fn schema_name() -> std::borrow::Cow<'static, str> {
                stringify!($name).into()
            }

            fn inline_schema() -> bool {
                true
            }

            fn json_schema(generator: &mut schemars::SchemaGenerator) -> schemars::Schema {
                Grid::json_schema(generator)
            }
        }
    };
}

/// Any grid: how generic tools (`hexapod echo`, recordings) read a `foxglove.Grid` whichever
/// layers it has. The stack's grids are [`ElevationMap`] and [`CostMap`], which name theirs.
impl Message for Grid {
    const SCHEMA: &'static str = "foxglove.Grid";
    const WIRE: Wire = Wire::Protobuf;

    fn header(&self) -> &Header {
        &self.header
    }

    fn validate(&self) -> Result<(), Invalid> {
        self.validate_layers(&[])
    }

    fn to_wire(&self) -> Vec<u8> {
        protobuf::encode(&protobuf::grid_to(self))
    }

    fn from_wire(bytes: &[u8], seq: Option<u64>) -> Result<Self, MessageError> {
        protobuf::decode(bytes)
            .and_then(|m| protobuf::grid_from(m, seq))
            .map_err(|e| e.named(Self::SCHEMA))
    }

    fn recording_schema() -> (&'static str, std::borrow::Cow<'static, [u8]>) {
        protobuf::schema::<foxglove::messages::Grid>()
    }
}

/// A newtype over [`Grid`] that travels as one, naming the layers it must have.
macro_rules! grid_message {
    ($name:ident, $layers:expr) => {
        impl Message for $name {
            const SCHEMA: &'static str = Grid::SCHEMA;
            const WIRE: Wire = Wire::Protobuf;

            fn header(&self) -> &Header {
                &self.0.header
            }

            fn validate(&self) -> Result<(), Invalid> {
                self.0.validate_layers(&$layers)
            }

            fn to_wire(&self) -> Vec<u8> {
                self.0.to_wire()
            }

            fn from_wire(bytes: &[u8], seq: Option<u64>) -> Result<Self, MessageError> {
                Grid::from_wire(bytes, seq).map($name)
            }

            fn recording_schema() -> (&'static str, std::borrow::Cow<'static, [u8]>) {
                Grid::recording_schema()
            }
        }
    };
}

/// The elevation map (`perception/elevation_map`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct ElevationMap(pub Grid);

grid_schema!(ElevationMap);
grid_message!(ElevationMap, ["height", "variance"]);

/// The planner's footstep cost map (debug layer).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct CostMap(pub Grid);

grid_schema!(CostMap);
grid_message!(CostMap, ["cost"]);

/// IMU orientation (`sensors/imu`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Imu {
    pub header: Header,
    pub orientation: YawPitchRoll,
}

impl Message for Imu {
    const SCHEMA: &'static str = "hexapod.Imu";

    fn header(&self) -> &Header {
        &self.header
    }

    fn validate(&self) -> Result<(), Invalid> {
        let o = &self.orientation;
        finite("orientation", &[o.yaw_rad, o.pitch_rad, o.roll_rad])
    }
}

/// Phase of the current step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum StepPhase {
    /// Standing up from the stand before the first step: feet reaching for the ground, the
    /// body lifting and levelling. No plan is taken.
    StandingUp,
    /// Holding position: no valid plan.
    Holding,
    /// Executing a plan's trajectories.
    Moving,
    /// Extending swing legs that have not touched down.
    Extending,
    /// Drives quick-stopped after a fault.
    Fault,
}

/// The robot state (`servo/state`): legs 1-6 in order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RobotState {
    pub header: Header,
    /// Screw lengths L1, L2, L3 of each leg.
    pub screws_m: [[f64; 3]; 6],
    /// Foot positions from the forward kinematics, body frame.
    pub feet_body_m: [[f64; 3]; 6],
    pub contacts: [bool; 6],
    /// Body pose estimate in the ground frame (orientation from the IMU).
    pub body_pose: BodyPose,
    pub step_index: u64,
    pub phase: StepPhase,
}

impl Message for RobotState {
    const SCHEMA: &'static str = "hexapod.RobotState";

    fn header(&self) -> &Header {
        &self.header
    }

    fn validate(&self) -> Result<(), Invalid> {
        finite("screws_m", self.screws_m.as_flattened())?;
        finite("feet_body_m", self.feet_body_m.as_flattened())?;
        if !self.body_pose.is_finite() {
            return Err(Invalid::NotFiniteValue("body_pose"));
        }
        Ok(())
    }
}

/// One featured configuration Cf_j of a step (eq. 15 with the orientation fixed per segment).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct FeaturedConfiguration {
    /// Body position p_bj, ground frame.
    pub body_m: [f64; 3],
    /// Foot positions p_fij of legs 1-6, ground frame.
    pub feet_m: [[f64; 3]; 6],
}

/// A step plan (`planner/step_plan`): the four featured configurations Cf0..Cf3 joined by the
/// sinusoidal segments of eq. (23), the orientation interpolated by eq. (24).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct StepPlan {
    pub header: Header,
    /// The step this plan is for; servo accepts only the expected one.
    pub step_index: u64,
    /// Legs 1-6 that swing in this step (one tripod).
    pub swing_legs: [u8; 3],
    pub start_orientation: YawPitchRoll,
    pub end_orientation: YawPitchRoll,
    pub configurations: [FeaturedConfiguration; 4],
    /// Durations T1, T2, T3 of the ascent, horizontal and descent segments.
    pub segment_durations_s: [f64; 3],
    /// Smallest stability margin of the plan sampled at 1 ms.
    pub min_stability_margin_m: f64,
}

impl Message for StepPlan {
    const SCHEMA: &'static str = "hexapod.StepPlan";

    fn header(&self) -> &Header {
        &self.header
    }

    fn validate(&self) -> Result<(), Invalid> {
        let mut legs = self.swing_legs;
        legs.sort_unstable();
        if legs != [1, 3, 5] && legs != [2, 4, 6] {
            return Err(Invalid::NotATripod(self.swing_legs));
        }
        for o in [&self.start_orientation, &self.end_orientation] {
            if !o.is_finite() {
                return Err(Invalid::NotFiniteValue("orientation"));
            }
        }
        for (j, c) in self.configurations.iter().enumerate() {
            finite(&format!("configurations[{j}].body_m"), &c.body_m)?;
            finite(
                &format!("configurations[{j}].feet_m"),
                c.feet_m.as_flattened(),
            )?;
        }
        if let Some(t) = self
            .segment_durations_s
            .iter()
            .find(|t| !(t.is_finite() && **t > 0.0))
        {
            return Err(Invalid::SegmentDuration(*t));
        }
        finite("min_stability_margin_m", &[self.min_stability_margin_m])
    }
}

/// A step has ended (`servo/step_complete`): every swing leg stopped on the ground. The
/// touchdown configuration is what the next plan starts from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct StepComplete {
    pub header: Header,
    /// The step that ended.
    pub step_index: u64,
    /// Screw lengths at touchdown, legs 1-6.
    pub screws_m: [[f64; 3]; 6],
    /// Body orientation at touchdown (from the IMU).
    pub orientation: YawPitchRoll,
}

impl Message for StepComplete {
    const SCHEMA: &'static str = "hexapod.StepComplete";

    fn header(&self) -> &Header {
        &self.header
    }

    fn validate(&self) -> Result<(), Invalid> {
        finite("screws_m", self.screws_m.as_flattened())?;
        if !self.orientation.is_finite() {
            return Err(Invalid::NotFiniteValue("orientation"));
        }
        Ok(())
    }
}

/// An operator's new goal (`operator/goal`): the planner walks there from its next step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct OperatorGoal {
    pub header: Header,
    /// Where to walk, ground frame.
    pub goal_m: [f64; 2],
    /// The heading to arrive with; the path's own heading when absent.
    pub heading_rad: Option<f64>,
    /// Who sent it (`user@host`), for the acknowledgement and the logs.
    pub issued_by: String,
}

impl Message for OperatorGoal {
    const SCHEMA: &'static str = "hexapod.OperatorGoal";

    fn header(&self) -> &Header {
        &self.header
    }

    fn validate(&self) -> Result<(), Invalid> {
        issued_by(&self.issued_by)?;
        finite("goal_m", &self.goal_m)?;
        if self.goal_m.iter().any(|v| v.abs() > MAX_GOAL_M) {
            return Err(Invalid::OutOfRange {
                what: "goal_m",
                detail: format!("beyond {MAX_GOAL_M} m of the ground frame's origin"),
            });
        }
        if let Some(h) = self.heading_rad {
            finite("heading_rad", &[h])?;
        }
        Ok(())
    }
}

/// The farthest goal accepted from the ground frame's origin: a typo, not a walk.
pub const MAX_GOAL_M: f64 = 10_000.0;

/// An operator's command to the servo (`operator/pause`, `operator/resume`, `operator/stop`):
/// the key says which.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct OperatorCommand {
    pub header: Header,
    /// Who sent it (`user@host`), for the acknowledgement and the logs.
    pub issued_by: String,
}

impl Message for OperatorCommand {
    const SCHEMA: &'static str = "hexapod.OperatorCommand";

    fn header(&self) -> &Header {
        &self.header
    }

    fn validate(&self) -> Result<(), Invalid> {
        issued_by(&self.issued_by)
    }
}

/// Who sent an operator's message: short printable text (it goes into logs).
fn issued_by(text: &str) -> Result<(), Invalid> {
    const MAX: usize = 128;
    let printable = text.chars().all(|c| !c.is_control());
    if text.chars().count() > MAX || !printable {
        return Err(Invalid::IssuedBy {
            max: MAX,
            got: text.chars().count(),
        });
    }
    Ok(())
}

/// The simulated world's ground truth (`sim/truth`), for recordings and checks: what a real
/// robot cannot measure, and the world's own checks of it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SimTruth {
    pub header: Header,
    pub body_pose: BodyPose,
    /// World foot positions `[x, y, z]`, legs 1-6.
    pub feet_m: [[f64; 3]; 6],
    /// Feet in contact, legs 1-6.
    pub contacts: [bool; 6],
    /// The COG's margin inside the actual support polygon (negative outside).
    pub stability_margin_m: f64,
    /// The body is still held on its stand (before the stand-up): the margin is not yet a
    /// support's.
    #[serde(default)]
    pub on_stand: bool,
    /// The drives' screw lengths, legs 1-6.
    pub screws_m: [[f64; 3]; 6],
    /// Compressive screw loads from the contact forces, newtons.
    pub screw_loads_n: [[f64; 3]; 6],
    /// Parts of the robot in the terrain now, e.g. "leg 3 shin 0.012 m into the terrain".
    pub collisions: Vec<String>,
    /// The deepest foot below the terrain, metres.
    pub penetration_m: f64,
    /// Screws outside their bounds now.
    pub screw_violations: Vec<String>,
    /// Legs that touched down on an edge or a steep cell since the last truth.
    pub edge_touchdowns: Vec<u8>,
    /// Legs whose foot slipped since the last truth (once per world observation it slipped
    /// in: a foot over its friction, `mu N`, slides).
    #[serde(default)]
    pub slips: Vec<u8>,
    /// How far each foot slid since the last truth, horizontally, metres (legs 1-6).
    #[serde(default)]
    pub slid_m: [f64; 6],
    /// Why the world stopped (the robot fell, left the terrain), if it did.
    pub failure: Option<String>,
}

impl Message for SimTruth {
    const SCHEMA: &'static str = "hexapod.SimTruth";

    fn header(&self) -> &Header {
        &self.header
    }

    fn validate(&self) -> Result<(), Invalid> {
        if !self.body_pose.is_finite() {
            return Err(Invalid::NotFiniteValue("body_pose"));
        }
        finite("feet_m", self.feet_m.as_flattened())?;
        finite("screws_m", self.screws_m.as_flattened())?;
        finite("screw_loads_n", self.screw_loads_n.as_flattened())?;
        finite(
            "stability_margin_m and penetration_m",
            &[self.stability_margin_m, self.penetration_m],
        )?;
        finite("slid_m", &self.slid_m)?;
        if let Some(leg) = self.slid_m.iter().position(|d| *d < 0.0) {
            return Err(Invalid::OutOfRange {
                what: "slid_m",
                detail: format!("leg {} slid a negative {} m", leg + 1, self.slid_m[leg]),
            });
        }
        for (field, legs) in [
            ("edge_touchdowns", &self.edge_touchdowns),
            ("slips", &self.slips),
        ] {
            if let Some(leg) = legs.iter().find(|l| !(1..=6).contains(*l)) {
                return Err(Invalid::NoSuchLeg { field, leg: *leg });
            }
        }
        Ok(())
    }
}

/// Servo loop health (`servo/status`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ServoStatus {
    pub header: Header,
    pub cycle_hz: f64,
    /// The control cycle's work over the last status period, microseconds.
    pub cycle_time_p50_us: f64,
    pub cycle_time_max_us: f64,
    /// ... and over the whole run (to the microsecond), with the cycles counted.
    #[serde(default)]
    pub run_cycle_time_us: Percentiles,
    pub deadline_misses: u64,
    /// CAN transport in use (`socketcan` or `virtual`).
    pub can_transport: String,
    /// A fault naming the drive, if any.
    pub fault: Option<String>,
    /// Paused by an operator: the step under way finishes, and no new one starts until
    /// resumed.
    pub paused: bool,
    /// The last operator command taken (the acknowledgement the command-line tools wait for).
    pub operator_ack: Option<OperatorAck>,
    /// The last operator goal, which a restarted planner takes up.
    pub operator_goal: Option<OperatorGoal>,
    /// Step plans taken so far, and of them those refused (another step's, one that does not
    /// start where the robot stands, ...): what reaches the servo, whoever sent it.
    pub plans_received: u64,
    pub plans_refused: u64,
    /// Of them, the plan taken last received again (the planner republishes a plan until it
    /// sees its step start): neither taken again nor refused.
    #[serde(default)]
    pub plans_repeated: u64,
    /// The furthest robot.toml's screw acceleration limit has held a command off the plan so
    /// far, metres (the servo stops the robot past a millimetre).
    pub peak_accel_lag_m: f64,
    /// From a plan's put by the planner (its Zenoh timestamp, the planner's clock) to its
    /// arrival at the servo, over the last plans received (`plan_latencies` of them).
    pub plan_latency_p50_ms: f64,
    pub plan_latency_p99_ms: f64,
    pub plan_latencies: u64,
}

/// Which operator command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum OperatorVerb {
    Goal,
    Pause,
    Resume,
    Stop,
}

/// An operator command as the servo took it: which, from whom, and the command's own header
/// stamp and number, by which its sender recognises it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct OperatorAck {
    pub verb: OperatorVerb,
    pub issued_by: String,
    pub timestamp: Time,
    pub seq: u64,
}

impl Message for ServoStatus {
    const SCHEMA: &'static str = "hexapod.ServoStatus";

    fn header(&self) -> &Header {
        &self.header
    }

    fn validate(&self) -> Result<(), Invalid> {
        finite(
            "cycle times",
            &[
                self.cycle_hz,
                self.cycle_time_p50_us,
                self.cycle_time_max_us,
                self.peak_accel_lag_m,
                self.plan_latency_p50_ms,
                self.plan_latency_p99_ms,
            ],
        )?;
        if !self.run_cycle_time_us.is_finite() {
            return Err(Invalid::NotFiniteValue("run_cycle_time_us"));
        }
        if let Some(ack) = &self.operator_ack {
            issued_by(&ack.issued_by)?;
            ack.timestamp.validate("operator_ack.timestamp")?;
        }
        if let Some(goal) = &self.operator_goal {
            goal.validate()?;
        }
        Ok(())
    }
}

/// What the planner is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum PlannerState {
    /// No robot state or map yet.
    Waiting,
    /// A valid plan for `step_index` is published.
    Planned,
    /// No valid plan for `step_index`: `message` says why; it retries on the next map.
    Failed,
    /// The reference path is at its end.
    GoalReached,
}

/// The planner's status and configuration (`planner/status`, also answered to queries).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PlannerStatus {
    pub header: Header,
    pub state: PlannerState,
    pub step_index: u64,
    /// Why the last attempt failed, or a summary of the plan.
    pub message: String,
    /// Wall time of the last planning run and of its program, milliseconds.
    pub plan_ms: f64,
    pub qp_ms: f64,
    /// Attempts (step lengths and foothold choices) the last run tried.
    pub attempts: u32,
    /// The goal of the reference path, if it has one.
    pub goal_m: Option<[f64; 2]>,
    /// The current plan.
    pub plan: Option<StepPlan>,
    /// The planner's configuration (`planner.toml`).
    pub config: crate::config::PlannerConfig,
}

impl Message for PlannerStatus {
    const SCHEMA: &'static str = "hexapod.PlannerStatus";

    fn header(&self) -> &Header {
        &self.header
    }

    fn validate(&self) -> Result<(), Invalid> {
        finite("plan_ms, qp_ms", &[self.plan_ms, self.qp_ms])?;
        if let Some(plan) = &self.plan {
            plan.validate()?;
        }
        Ok(())
    }
}

/// The mapping process's health (`perception/status`, 1 Hz, also answered to queries): what it
/// fused and refused, and where a depth input's time went on its way into a published map.
/// Times are milliseconds on the simulated clock (the wall clock outside simulation), over the
/// latest inputs fused.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PerceptionStatus {
    pub header: Header,
    /// Depth inputs (images or clouds) fused into the map, and refused (any reason) so far.
    pub inputs_fused: u64,
    pub inputs_refused: u64,
    /// Of the fused, those held until a robot state at or after their exposure came.
    pub inputs_held_for_pose: u64,
    pub maps_published: u64,
    /// From the exposure stamp to the input's put by the camera (its Zenoh timestamp): the
    /// camera's own readout (the simulator's rendering) and encoding.
    pub camera_ms: Percentiles,
    /// From the camera's put to the arrival here.
    pub transport_ms: Percentiles,
    pub decode_ms: Percentiles,
    /// Waiting for a robot state at or after the exposure (the body pose the input is placed
    /// at is interpolated, never extrapolated).
    pub pose_wait_ms: Percentiles,
    /// Unprojecting and fusing into the map.
    pub fuse_ms: Percentiles,
    /// Encoding the map and putting it.
    pub publish_ms: Percentiles,
    /// From the exposure stamp to the map holding the input put: the sum of the above.
    pub exposure_to_map_ms: Percentiles,
}

impl Message for PerceptionStatus {
    const SCHEMA: &'static str = "hexapod.PerceptionStatus";

    fn header(&self) -> &Header {
        &self.header
    }

    fn validate(&self) -> Result<(), Invalid> {
        let all = [
            self.camera_ms,
            self.transport_ms,
            self.decode_ms,
            self.pose_wait_ms,
            self.fuse_ms,
            self.publish_ms,
            self.exposure_to_map_ms,
        ];
        let values: Vec<f64> = all.iter().flat_map(|p| [p.p50, p.p99, p.max]).collect();
        finite("perception stage times", &values)
    }
}

/// Candidate and chosen footholds of a step (planner debug layer).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Footholds {
    pub header: Header,
    pub step_index: u64,
    /// One entry per swing leg.
    pub legs: Vec<LegFootholds>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct LegFootholds {
    pub leg: u8,
    /// Search centre (RCMKM moved by the estimated body displacement).
    pub search_centre_m: [f64; 3],
    /// Feasible candidates and their cost J (eq. 14).
    pub candidates_m: Vec<[f64; 3]>,
    pub candidate_costs: Vec<f64>,
    pub chosen_m: [f64; 3],
}

impl Message for Footholds {
    const SCHEMA: &'static str = "hexapod.Footholds";

    fn header(&self) -> &Header {
        &self.header
    }

    fn validate(&self) -> Result<(), Invalid> {
        for l in &self.legs {
            if !(1..=6).contains(&l.leg) {
                return Err(Invalid::NoSuchLeg {
                    field: "footholds",
                    leg: l.leg,
                });
            }
            if l.candidates_m.len() != l.candidate_costs.len() {
                return Err(Invalid::Candidates {
                    leg: l.leg,
                    candidates: l.candidates_m.len(),
                    costs: l.candidate_costs.len(),
                });
            }
            finite("candidates_m", l.candidates_m.as_flattened())?;
            finite("candidate_costs", &l.candidate_costs)?;
            finite("chosen_m", &l.chosen_m)?;
            finite("search_centre_m", &l.search_centre_m)?;
        }
        Ok(())
    }
}

/// The generalized trapezoids of a step (section 4.1, Table II), one per swing leg.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TerrainProfiles {
    pub header: Header,
    pub step_index: u64,
    pub legs: Vec<Trapezoid>,
}

/// Table II parameters plus the sampled terrain profile they envelope.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Trapezoid {
    pub leg: u8,
    /// Ascent and descent gradients K1, K2.
    pub k1: f64,
    pub k2: f64,
    /// Ascending and descending heights H1, H2.
    pub h1_m: f64,
    pub h2_m: f64,
    pub clearance_m: f64,
    /// Profile samples (distance along the advancing plane, terrain height).
    pub profile_m: Vec<[f64; 2]>,
}

impl Message for TerrainProfiles {
    const SCHEMA: &'static str = "hexapod.TerrainProfiles";

    fn header(&self) -> &Header {
        &self.header
    }

    fn validate(&self) -> Result<(), Invalid> {
        for t in &self.legs {
            finite("trapezoid", &[t.k1, t.k2, t.h1_m, t.h2_m, t.clearance_m])?;
            // Profile samples may be NaN (unknown cells) but distances may not.
            if t.profile_m.iter().any(|s| !s[0].is_finite()) {
                return Err(Invalid::ProfileDistance(t.leg));
            }
        }
        Ok(())
    }
}

/// Runs `$m!` with every message type of the stack, one per wire schema ([`ElevationMap`] and
/// [`CostMap`] travel as [`Grid`]). The order is the fuzz corpus's: a new type goes last.
macro_rules! with_message_types {
    ($m:ident) => {
        $m!(
            PointCloud,
            Grid,
            Imu,
            RobotState,
            StepPlan,
            ServoStatus,
            Footholds,
            TerrainProfiles,
            PlannerStatus,
            StepComplete,
            SimTruth,
            OperatorGoal,
            OperatorCommand,
            DepthImage,
            CameraCalibration,
            PerceptionStatus
        )
    };
}

/// The schema names of every message type.
pub fn schema_names() -> Vec<&'static str> {
    macro_rules! names {
        ($($t:ident),*) => { vec![$($t::SCHEMA),*] };
    }
    with_message_types!(names)
}

/// The JSON Schema of the message type called `schema`.
pub fn json_schema_named(schema: &str) -> Option<serde_json::Value> {
    macro_rules! find {
        ($($t:ident),*) => {
            match schema {
                $(s if s == $t::SCHEMA => Some(json_schema::<$t>()),)*
                _ => None,
            }
        };
    }
    with_message_types!(find)
}

/// The wire form and the recording schema (its encoding and data) of the type called `schema`.
pub fn recording_schema_named(
    schema: &str,
) -> Option<(Wire, &'static str, std::borrow::Cow<'static, [u8]>)> {
    macro_rules! find {
        ($($t:ident),*) => {
            match schema {
                $(s if s == $t::SCHEMA => {
                    let (encoding, data) = $t::recording_schema();
                    Some(($t::WIRE, encoding, data))
                })*
                _ => None,
            }
        };
    }
    with_message_types!(find)
}

/// Decode and validate a payload of any type by its schema name, as its JSON view (for generic
/// tools); `seq` as for [`decode_with_seq`].
pub fn decode_named(schema: &str, bytes: &[u8]) -> Result<serde_json::Value, MessageError> {
    decode_named_with_seq(schema, bytes, None)
}

/// [`decode_named`], with the envelope's `seq` that travelled beside the payload, if any.
pub fn decode_named_with_seq(
    schema: &str,
    bytes: &[u8],
    seq: Option<u64>,
) -> Result<serde_json::Value, MessageError> {
    dispatch_named(schema, bytes, seq, false).map(|(view, _)| view)
}

/// Decode and validate a sample of any type by its Zenoh encoding (`<mime>;<schema>`), as its
/// JSON view: the schema must be one of the stack's and the MIME type its wire form's.
pub fn decode_encoded(
    encoding: &str,
    bytes: &[u8],
    seq: Option<u64>,
) -> Result<serde_json::Value, MessageError> {
    let (mime, schema) = encoding
        .split_once(';')
        .ok_or_else(|| MessageError::NotASchema(encoding.to_owned()))?;
    let (wire, _, _) = recording_schema_named(schema)
        .ok_or_else(|| MessageError::NotASchema(schema.to_owned()))?;
    if wire.mime() != mime {
        return Err(MessageError::WrongWire {
            schema: schema.to_owned(),
            expected: wire.mime(),
            got: mime.to_owned(),
        });
    }
    decode_named_with_seq(schema, bytes, seq)
}

/// Decode and validate a payload of any type by its schema name, and encode it again: its JSON
/// view and its wire form (for checks that what decodes encodes to the same message).
pub fn reencode_named(
    schema: &str,
    bytes: &[u8],
    seq: Option<u64>,
) -> Result<(serde_json::Value, Vec<u8>), MessageError> {
    dispatch_named(schema, bytes, seq, true).map(|(view, wire)| (view, wire.unwrap_or_default()))
}

/// The JSON view of a payload decoded by its schema name, and its wire form again when asked
/// (generic tools do not pay for an encoding they drop).
fn dispatch_named(
    schema: &str,
    bytes: &[u8],
    seq: Option<u64>,
    reencode: bool,
) -> Result<(serde_json::Value, Option<Vec<u8>>), MessageError> {
    macro_rules! dispatch {
        ($($t:ident),*) => {
            match schema {
                $(s if s == $t::SCHEMA => {
                    let m: $t = decode_with_seq(bytes, Some(s), seq)?;
                    let wire = reencode.then(|| m.to_wire());
                    Ok((serde_json::to_value(&m).expect("messages serialize"), wire))
                })*
                other => Err(MessageError::NotASchema(other.to_owned())),
            }
        };
    }
    with_message_types!(dispatch)
}

/// The schemas the bulk messages had before they travelled as protobuf, when they were JSON
/// in Foxglove's layouts: the JSON view of today's types reads them.
const LEGACY_JSON_SCHEMAS: [(&str, &str); 3] = [
    ("hexapod.PointCloud", PointCloud::SCHEMA),
    ("hexapod.ElevationMap", Grid::SCHEMA),
    ("hexapod.CostMap", Grid::SCHEMA),
];

/// A sample in a wire form this stack no longer publishes, brought to today's: a bulk message
/// published as JSON (`application/json;hexapod.ElevationMap`, by recordings made before the bulk
/// data became protobuf) becomes the protobuf it is today, with its encoding. `Ok(None)`: the
/// encoding is not a legacy one; an error: it is, and the payload does not decode.
pub fn upgrade_legacy(
    encoding: &str,
    payload: &[u8],
) -> Result<Option<(String, Vec<u8>)>, MessageError> {
    let Some(("application/json", schema)) = encoding.split_once(';') else {
        return Ok(None);
    };
    let Some(&(_, today)) = LEGACY_JSON_SCHEMAS.iter().find(|(old, _)| *old == schema) else {
        return Ok(None);
    };
    let wire = if today == PointCloud::SCHEMA {
        decode_json::<PointCloud>(payload)?.to_wire()
    } else {
        decode_json::<Grid>(payload)?.to_wire()
    };
    Ok(Some((format!("{};{today}", Wire::Protobuf.mime()), wire)))
}

/// The schema of the messages published on a topic, where the topic carries one of these types.
pub fn schema_of_topic(topic: crate::keys::Topic) -> Option<&'static str> {
    use crate::keys::Topic;
    Some(match topic {
        Topic::DepthPoints => PointCloud::SCHEMA,
        Topic::DepthImage => DepthImage::SCHEMA,
        Topic::DepthCalibration => CameraCalibration::SCHEMA,
        Topic::Imu => Imu::SCHEMA,
        Topic::ElevationMap => ElevationMap::SCHEMA,
        Topic::StepPlan => StepPlan::SCHEMA,
        Topic::CostMap => CostMap::SCHEMA,
        Topic::Footholds => Footholds::SCHEMA,
        Topic::TerrainProfiles => TerrainProfiles::SCHEMA,
        Topic::RobotState => RobotState::SCHEMA,
        Topic::ServoStatus => ServoStatus::SCHEMA,
        Topic::PlannerStatus => PlannerStatus::SCHEMA,
        Topic::PerceptionStatus => PerceptionStatus::SCHEMA,
        Topic::StepComplete => StepComplete::SCHEMA,
        Topic::SimTruth => SimTruth::SCHEMA,
        Topic::OperatorGoal => OperatorGoal::SCHEMA,
        Topic::OperatorPause | Topic::OperatorResume | Topic::OperatorStop => {
            OperatorCommand::SCHEMA
        }
    })
}

mod camera;
mod protobuf;
#[cfg(test)]
mod tests;

pub use camera::{CameraCalibration, DepthImage, DEPTH_ENCODING};
