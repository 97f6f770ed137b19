//! The depth camera's messages, in Foxglove's layouts: the depth image (foxglove.RawImage,
//! `16UC1`) and its calibration (foxglove.CameraCalibration). Both are in the camera's optical
//! frame (x right in the image, y down, z along the optical axis); [`crate::camera`] has its
//! geometry.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::{finite, protobuf, Header, Invalid, Message, MessageError, PackedBytes, Time, Wire};

/// The one encoding of a depth image: unsigned 16-bit little-endian, one channel, millimetres.
pub const DEPTH_ENCODING: &str = "16UC1";

/// A depth image in the layout of foxglove.RawImage: each pixel the depth along the optical
/// axis in millimetres, 0 where the camera measured none (invalid, never faked), rows from the
/// top of the image.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(from = "DepthImageWire")]
pub struct DepthImage {
    pub header: Header,
    pub width: u32,
    pub height: u32,
    /// Always [`DEPTH_ENCODING`] once validated.
    pub encoding: String,
    /// Bytes per row (2 x `width`, or more with padding).
    pub step: u32,
    pub data: PackedBytes,
}

foxglove_envelope!(
    DepthImage,
    DepthImageWire {
        width: u32,
        height: u32,
        /// Always `16UC1`: unsigned 16-bit little-endian millimetres.
        encoding: String,
        /// Bytes per row.
        step: u32,
        data: PackedBytes,
    }
);

impl DepthImage {
    /// An unpadded image of `width` x `height` depths in millimetres, row by row from the top.
    pub fn from_depths_mm(
        header: Header,
        width: u32,
        height: u32,
        depths_mm: impl IntoIterator<Item = u16>,
    ) -> Self {
        Self {
            header,
            width,
            height,
            encoding: DEPTH_ENCODING.to_owned(),
            step: 2 * width,
            data: PackedBytes(depths_mm.into_iter().flat_map(u16::to_le_bytes).collect()),
        }
    }

    /// Each row's depths in millimetres, from the top; padding skipped. A row shorter than
    /// `width` pixels (an image that does not validate) yields what it holds.
    pub fn rows_mm(&self) -> impl Iterator<Item = impl Iterator<Item = u16> + '_> + '_ {
        let row_bytes = 2 * self.width as usize;
        let step = (self.step as usize).max(1);
        self.data.0.chunks(step).map(move |row| {
            row[..row_bytes.min(row.len())]
                .chunks_exact(2)
                .map(|b| u16::from_le_bytes([b[0], b[1]]))
        })
    }
}

impl Message for DepthImage {
    const SCHEMA: &'static str = "foxglove.RawImage";
    const WIRE: Wire = Wire::Protobuf;

    fn header(&self) -> &Header {
        &self.header
    }

    fn to_wire(&self) -> Vec<u8> {
        protobuf::encode(&protobuf::depth_image_to(self))
    }

    fn from_wire(bytes: &[u8], seq: Option<u64>) -> Result<Self, MessageError> {
        protobuf::decode(bytes)
            .and_then(|m| protobuf::depth_image_from(m, seq))
            .map_err(|e| e.named(Self::SCHEMA))
    }

    fn recording_schema() -> (&'static str, std::borrow::Cow<'static, [u8]>) {
        protobuf::schema::<foxglove::messages::RawImage>()
    }

    fn validate(&self) -> Result<(), Invalid> {
        if self.encoding != DEPTH_ENCODING {
            return Err(Invalid::Encoding {
                got: self.encoding.clone(),
                expected: DEPTH_ENCODING,
            });
        }
        if self.width == 0 || self.height == 0 {
            return Err(Invalid::EmptyImage {
                width: self.width,
                height: self.height,
            });
        }
        if u64::from(self.step) < 2 * u64::from(self.width) {
            return Err(Invalid::Step {
                step: self.step,
                width: self.width,
                pixel_bytes: 2,
            });
        }
        let expected = self.step as usize * self.height as usize;
        if self.data.0.len() != expected {
            return Err(Invalid::ImageLength {
                bytes: self.data.0.len(),
                step: self.step,
                height: self.height,
                expected,
            });
        }
        Ok(())
    }
}

/// A camera's calibration in the layout of foxglove.CameraCalibration (and ROS's CameraInfo):
/// `K` the 3 x 3 intrinsic matrix, `R` the rectification, `P` the 3 x 4 projection, all row
/// major; `D` the distortion coefficients of `distortion_model`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(from = "CameraCalibrationWire")]
pub struct CameraCalibration {
    pub header: Header,
    pub width: u32,
    pub height: u32,
    pub distortion_model: String,
    pub d: Vec<f64>,
    pub k: [f64; 9],
    pub r: [f64; 9],
    pub p: [f64; 12],
}

foxglove_envelope!(CameraCalibration, CameraCalibrationWire {
    width: u32,
    height: u32,
    distortion_model: String,
    #[serde(rename = "D")]
    d: Vec<f64>,
    #[serde(rename = "K")]
    k: [f64; 9],
    #[serde(rename = "R")]
    r: [f64; 9],
    #[serde(rename = "P")]
    p: [f64; 12],
});

/// The most distortion coefficients any of Foxglove's models has (`rational_polynomial`).
const MAX_DISTORTION_COEFFICIENTS: usize = 8;

impl Message for CameraCalibration {
    const SCHEMA: &'static str = "foxglove.CameraCalibration";
    const WIRE: Wire = Wire::Protobuf;

    fn header(&self) -> &Header {
        &self.header
    }

    fn to_wire(&self) -> Vec<u8> {
        protobuf::encode(&protobuf::calibration_to(self))
    }

    fn from_wire(bytes: &[u8], seq: Option<u64>) -> Result<Self, MessageError> {
        protobuf::decode(bytes)
            .and_then(|m| protobuf::calibration_from(m, seq))
            .map_err(|e| e.named(Self::SCHEMA))
    }

    fn recording_schema() -> (&'static str, std::borrow::Cow<'static, [u8]>) {
        protobuf::schema::<foxglove::messages::CameraCalibration>()
    }

    fn validate(&self) -> Result<(), Invalid> {
        if self.width == 0 || self.height == 0 {
            return Err(Invalid::EmptyImage {
                width: self.width,
                height: self.height,
            });
        }
        if self.d.len() > MAX_DISTORTION_COEFFICIENTS {
            return Err(Invalid::Length {
                field: "D",
                expected: MAX_DISTORTION_COEFFICIENTS,
                got: self.d.len(),
            });
        }
        finite("D", &self.d)?;
        finite("K", &self.k)?;
        finite("R", &self.r)?;
        finite("P", &self.p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Pinhole;
    use crate::messages::{decode, decode_with_seq, encode, encode_json};

    fn image() -> DepthImage {
        let header = Header::new(Time::from_nanos(1_500_000_000), 42, "depth_camera");
        DepthImage::from_depths_mm(header, 3, 2, [0, 1000, 65535, 7, 8, 9])
    }

    #[test]
    fn a_depth_image_round_trips_with_its_invalid_pixel_and_seq() {
        let image = image();
        image.validate().unwrap();
        let back: DepthImage =
            decode_with_seq(&encode(&image), Some(DepthImage::SCHEMA), Some(42)).unwrap();
        assert_eq!(back, image);
        let rows: Vec<Vec<u16>> = back.rows_mm().map(Iterator::collect).collect();
        assert_eq!(rows, vec![vec![0, 1000, 65535], vec![7, 8, 9]]);
        // The JSON view is Foxglove's layout.
        let json: serde_json::Value = serde_json::from_slice(&encode_json(&image)).unwrap();
        assert_eq!(json["encoding"], "16UC1");
        assert_eq!(json["step"], 6);
        assert_eq!(json["frame_id"], "depth_camera");
    }

    #[test]
    fn padded_rows_skip_their_padding() {
        let mut image = image();
        image.step = 8;
        image.data = PackedBytes(
            [[0u16, 1000, 65535, 0xdead], [7, 8, 9, 0xbeef]]
                .iter()
                .flatten()
                .flat_map(|d| d.to_le_bytes())
                .collect(),
        );
        image.validate().unwrap();
        let rows: Vec<Vec<u16>> = image.rows_mm().map(Iterator::collect).collect();
        assert_eq!(rows, vec![vec![0, 1000, 65535], vec![7, 8, 9]]);
    }

    #[test]
    fn an_image_that_is_not_16_bit_depth_or_does_not_hold_its_rows_is_refused_by_name() {
        let refused = |image: DepthImage| {
            decode::<DepthImage>(&encode(&image), None)
                .unwrap_err()
                .to_string()
        };
        let e = refused(DepthImage {
            encoding: "rgb8".into(),
            ..image()
        });
        assert!(e.contains("encoding `rgb8`") && e.contains("16UC1"), "{e}");
        let e = refused(DepthImage { step: 5, ..image() });
        assert!(e.contains("step 5"), "{e}");
        let mut short = image();
        short.data.0.pop();
        let e = refused(short);
        assert!(e.contains("11 bytes") && e.contains("12"), "{e}");
        let e = refused(DepthImage {
            height: 0,
            data: PackedBytes(Vec::new()),
            ..image()
        });
        assert!(e.contains("3 x 0"), "{e}");
    }

    #[test]
    fn a_calibration_round_trips_in_foxglove_layout_and_its_lengths_are_checked() {
        let header = Header::new(Time::from_nanos(5), 3, "depth_camera");
        let calibration = Pinhole::from_fov(320, 240, 1.0, 0.8).calibration(header);
        let back: CameraCalibration = decode_with_seq(
            &encode(&calibration),
            Some(CameraCalibration::SCHEMA),
            Some(3),
        )
        .unwrap();
        assert_eq!(back, calibration);
        let json: serde_json::Value = serde_json::from_slice(&encode_json(&calibration)).unwrap();
        assert_eq!(json["K"][8], 1.0);
        assert_eq!(json["P"].as_array().unwrap().len(), 12);
        assert_eq!(json["distortion_model"], "plumb_bob");
        // A K of eight values is refused, naming K.
        let mut wire = protobuf::calibration_to(&calibration);
        wire.k.pop();
        let e = decode::<CameraCalibration>(&protobuf::encode(&wire), None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("K has 8 values, not 9"), "{e}");
        let mut nan = calibration.clone();
        nan.p[3] = f64::NAN;
        let e = decode::<CameraCalibration>(&encode(&nan), None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("P[3]"), "{e}");
    }
}
