//! The bulk messages as Foxglove's protobuf schemas, through the official `foxglove` crate's
//! types (prost-generated from Foxglove's published `.proto` files, with their descriptor sets).
//!
//! The conversions are exact: every field of the stack's type has its place in Foxglove's,
//! except the envelope's `seq`, which travels beside the payload, and an organized cloud's
//! `width` x `height`, which `foxglove.PointCloud` does not have (a decoded cloud is one row).
//! Fixed-size matrices (a calibration's `K`, `R`, `P`) must have their lengths.
//! A decoded message is not yet validated; [`super::decode`] validates it.

use std::borrow::Cow;

use foxglove::messages as fg;
use foxglove::{Decode, Encode};

use super::{
    CameraCalibration, DepthImage, Grid, Header, Invalid, MessageError, PackedBytes,
    PackedElementField, PointCloud, Pose, QuaternionMsg, Time, Vector2Msg, Vector3Msg,
};

/// Why a payload did not convert, before its schema is named.
pub(super) enum Refusal {
    Protobuf(String),
    Invalid(Invalid),
}

impl From<Invalid> for Refusal {
    fn from(reason: Invalid) -> Self {
        Refusal::Invalid(reason)
    }
}

impl Refusal {
    pub(super) fn named(self, schema: &'static str) -> MessageError {
        match self {
            Refusal::Protobuf(reason) => MessageError::Protobuf { schema, reason },
            Refusal::Invalid(reason) => MessageError::Invalid { schema, reason },
        }
    }
}

pub(super) fn encode<M: Encode>(message: &M) -> Vec<u8> {
    let mut buf = Vec::with_capacity(message.encoded_len().unwrap_or(0));
    message
        .encode(&mut buf)
        .expect("a Vec grows to hold any message");
    buf
}

pub(super) fn decode<M: Decode>(bytes: &[u8]) -> Result<M, Refusal> {
    M::decode(bytes).map_err(|e| Refusal::Protobuf(e.to_string()))
}

/// A Foxglove type's schema as a recording carries it: `protobuf`, its `FileDescriptorSet`.
pub(super) fn schema<M: Encode>() -> (&'static str, Cow<'static, [u8]>) {
    let schema = M::get_schema().expect("Foxglove's types have their schemas");
    ("protobuf", schema.data)
}

fn timestamp(time: &Time) -> fg::Timestamp {
    fg::Timestamp::new(time.sec, time.nsec)
}

fn time(stamp: Option<fg::Timestamp>) -> Result<Time, Invalid> {
    let stamp = stamp.ok_or(Invalid::Missing("timestamp"))?;
    Ok(Time {
        sec: stamp.sec(),
        nsec: stamp.nsec(),
    })
}

fn pose_to(pose: &Pose) -> fg::Pose {
    let (p, q) = (&pose.position, &pose.orientation);
    fg::Pose {
        position: Some(fg::Vector3 {
            x: p.x,
            y: p.y,
            z: p.z,
        }),
        orientation: Some(fg::Quaternion {
            x: q.x,
            y: q.y,
            z: q.z,
            w: q.w,
        }),
    }
}

/// A pose must be there, whole: a default (all-zero) quaternion is no orientation.
fn pose_from(pose: Option<fg::Pose>) -> Result<Pose, Invalid> {
    let pose = pose.ok_or(Invalid::Missing("pose"))?;
    let p = pose.position.ok_or(Invalid::Missing("pose.position"))?;
    let q = pose
        .orientation
        .ok_or(Invalid::Missing("pose.orientation"))?;
    Ok(Pose {
        position: Vector3Msg {
            x: p.x,
            y: p.y,
            z: p.z,
        },
        orientation: QuaternionMsg {
            x: q.x,
            y: q.y,
            z: q.z,
            w: q.w,
        },
    })
}

fn fields_to(fields: &[PackedElementField]) -> Vec<fg::PackedElementField> {
    fields
        .iter()
        .map(|f| fg::PackedElementField {
            name: f.name.clone(),
            offset: f.offset,
            r#type: i32::from(f.numeric_type),
        })
        .collect()
}

fn fields_from(fields: Vec<fg::PackedElementField>) -> Result<Vec<PackedElementField>, Invalid> {
    fields
        .into_iter()
        .map(|f| match u8::try_from(f.r#type) {
            Ok(numeric_type) => Ok(PackedElementField {
                name: f.name,
                offset: f.offset,
                numeric_type,
            }),
            Err(_) => Err(Invalid::NumericType {
                field: f.name,
                numeric_type: f.r#type,
            }),
        })
        .collect()
}

pub(super) fn point_cloud_to(cloud: &PointCloud) -> fg::PointCloud {
    fg::PointCloud {
        timestamp: Some(timestamp(&cloud.header.timestamp)),
        frame_id: cloud.header.frame_id.clone(),
        pose: Some(pose_to(&cloud.pose)),
        point_stride: cloud.point_stride,
        fields: fields_to(&cloud.fields),
        data: cloud.data.0.clone().into(),
    }
}

pub(super) fn point_cloud_from(
    cloud: fg::PointCloud,
    seq: Option<u64>,
) -> Result<PointCloud, Refusal> {
    let data = Vec::from(cloud.data);
    // A cloud is one row of whole points; a partial point fails validation's length check.
    let width = match cloud.point_stride {
        0 => 0,
        stride => data.len() / stride as usize,
    };
    Ok(PointCloud {
        header: Header::new(time(cloud.timestamp)?, seq.unwrap_or(0), cloud.frame_id),
        pose: pose_from(cloud.pose)?,
        width: u32::try_from(width).map_err(|_| Invalid::OutOfRange {
            what: "points",
            detail: format!("{width} points, more than a u32 counts"),
        })?,
        height: 1,
        point_stride: cloud.point_stride,
        fields: fields_from(cloud.fields)?,
        data: PackedBytes(data),
    })
}

pub(super) fn grid_to(grid: &Grid) -> fg::Grid {
    fg::Grid {
        timestamp: Some(timestamp(&grid.header.timestamp)),
        frame_id: grid.header.frame_id.clone(),
        pose: Some(pose_to(&grid.pose)),
        column_count: grid.column_count,
        cell_size: Some(fg::Vector2 {
            x: grid.cell_size.x,
            y: grid.cell_size.y,
        }),
        row_stride: grid.row_stride,
        cell_stride: grid.cell_stride,
        fields: fields_to(&grid.fields),
        data: grid.data.0.clone().into(),
    }
}

pub(super) fn grid_from(grid: fg::Grid, seq: Option<u64>) -> Result<Grid, Refusal> {
    let header = Header::new(time(grid.timestamp)?, seq.unwrap_or(0), grid.frame_id);
    let pose = pose_from(grid.pose)?;
    let cell = grid.cell_size.ok_or(Invalid::Missing("cell_size"))?;
    Ok(Grid {
        header,
        pose,
        column_count: grid.column_count,
        cell_size: Vector2Msg {
            x: cell.x,
            y: cell.y,
        },
        row_stride: grid.row_stride,
        cell_stride: grid.cell_stride,
        fields: fields_from(grid.fields)?,
        data: PackedBytes(Vec::from(grid.data)),
    })
}

pub(super) fn depth_image_to(image: &DepthImage) -> fg::RawImage {
    fg::RawImage {
        timestamp: Some(timestamp(&image.header.timestamp)),
        frame_id: image.header.frame_id.clone(),
        width: image.width,
        height: image.height,
        encoding: image.encoding.clone(),
        step: image.step,
        data: image.data.0.clone().into(),
    }
}

pub(super) fn depth_image_from(
    image: fg::RawImage,
    seq: Option<u64>,
) -> Result<DepthImage, Refusal> {
    Ok(DepthImage {
        header: Header::new(time(image.timestamp)?, seq.unwrap_or(0), image.frame_id),
        width: image.width,
        height: image.height,
        encoding: image.encoding,
        step: image.step,
        data: PackedBytes(Vec::from(image.data)),
    })
}

pub(super) fn calibration_to(c: &CameraCalibration) -> fg::CameraCalibration {
    fg::CameraCalibration {
        timestamp: Some(timestamp(&c.header.timestamp)),
        frame_id: c.header.frame_id.clone(),
        width: c.width,
        height: c.height,
        distortion_model: c.distortion_model.clone(),
        d: c.d.clone(),
        k: c.k.to_vec(),
        r: c.r.to_vec(),
        p: c.p.to_vec(),
    }
}

/// A matrix of exactly `N` values, row major.
fn matrix<const N: usize>(field: &'static str, values: Vec<f64>) -> Result<[f64; N], Invalid> {
    let got = values.len();
    values.try_into().map_err(|_| Invalid::Length {
        field,
        expected: N,
        got,
    })
}

pub(super) fn calibration_from(
    c: fg::CameraCalibration,
    seq: Option<u64>,
) -> Result<CameraCalibration, Refusal> {
    Ok(CameraCalibration {
        header: Header::new(time(c.timestamp)?, seq.unwrap_or(0), c.frame_id),
        width: c.width,
        height: c.height,
        distortion_model: c.distortion_model,
        d: c.d,
        k: matrix("K", c.k)?,
        r: matrix("R", c.r)?,
        p: matrix("P", c.p)?,
    })
}
