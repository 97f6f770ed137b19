//! The depth camera's geometry: where it is on the body (its extrinsics, robot.toml `[camera]`)
//! and its pinhole intrinsics (what its calibration message carries). Both in the optical frame
//! of Foxglove and ROS: x right in the image, y down, z along the optical axis; pixel (u, v)
//! counts columns from the left and rows from the top, its centre at integer coordinates.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use thiserror::Error;

use crate::config::CameraMountConfig;
use crate::messages::{CameraCalibration, Header};

/// The optical frame in a camera frame with x forward, y left, z up (the body's axes before
/// the mount's pitch): image right is -y, image down is -z, the optical axis is x.
fn optical_in_forward_frame() -> Matrix3<f64> {
    Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0)
}

/// The camera's pose on the body.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraMount {
    /// The optical frame's name, as the camera's messages give it.
    pub frame_id: String,
    /// The optical centre in the body frame.
    pub position_m: Vector3<f64>,
    /// The optical axis's tilt below the body x axis.
    pub pitch_rad: f64,
}

impl CameraMount {
    pub fn from_config(config: &CameraMountConfig) -> Self {
        Self {
            frame_id: config.frame_id.clone(),
            position_m: Vector3::from(config.position_m),
            pitch_rad: config.pitch_deg.to_radians(),
        }
    }

    /// Rotates optical-frame vectors into the body frame.
    pub fn optical_to_body(&self) -> Matrix3<f64> {
        Rotation3::from_axis_angle(&Vector3::y_axis(), self.pitch_rad).into_inner()
            * optical_in_forward_frame()
    }

    /// The optical frame's orientation in the body frame, as a quaternion.
    pub fn orientation(&self) -> UnitQuaternion<f64> {
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
            self.optical_to_body(),
        ))
    }
}

/// Why a calibration cannot unproject a depth image.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum Uncalibrated {
    #[error("K[0] is 0: the camera says it is uncalibrated")]
    NoIntrinsics,
    #[error("distortion model `{model}` with non-zero coefficients {d:?}: only an undistorted (rectified) depth image can be unprojected")]
    Distorted { model: String, d: Vec<f64> },
    #[error("K is not a pinhole matrix [fx 0 cx; 0 fy cy; 0 0 1]: {k:?}")]
    NotPinhole { k: [f64; 9] },
}

/// A pinhole camera without distortion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pinhole {
    pub width_px: u32,
    pub height_px: u32,
    pub fx_px: f64,
    pub fy_px: f64,
    pub cx_px: f64,
    pub cy_px: f64,
}

impl Pinhole {
    /// The camera whose image spans `horizontal_fov_rad` x `vertical_fov_rad` edge to edge,
    /// centred on the optical axis.
    pub fn from_fov(
        width_px: u32,
        height_px: u32,
        horizontal_fov_rad: f64,
        vertical_fov_rad: f64,
    ) -> Self {
        let (w, h) = (f64::from(width_px), f64::from(height_px));
        Self {
            width_px,
            height_px,
            fx_px: w / (2.0 * (horizontal_fov_rad / 2.0).tan()),
            fy_px: h / (2.0 * (vertical_fov_rad / 2.0).tan()),
            // Pixel centres at integer coordinates: the image's centre is between them.
            cx_px: (w - 1.0) / 2.0,
            cy_px: (h - 1.0) / 2.0,
        }
    }

    /// The optical-frame ray through pixel (u, v), scaled to unit depth (its z is 1): a pixel
    /// of depth d sees the point d times it.
    pub fn ray(&self, u: u32, v: u32) -> Vector3<f64> {
        Vector3::new(
            (f64::from(u) - self.cx_px) / self.fx_px,
            (f64::from(v) - self.cy_px) / self.fy_px,
            1.0,
        )
    }

    /// The intrinsics a calibration gives, where they describe an undistorted pinhole.
    pub fn from_calibration(c: &CameraCalibration) -> Result<Self, Uncalibrated> {
        let k = c.k;
        if k[0] == 0.0 {
            return Err(Uncalibrated::NoIntrinsics);
        }
        if !(k[0] > 0.0 && k[4] > 0.0) || [k[1], k[3], k[6], k[7]] != [0.0; 4] || k[8] != 1.0 {
            return Err(Uncalibrated::NotPinhole { k });
        }
        if c.d.iter().any(|d| *d != 0.0) {
            return Err(Uncalibrated::Distorted {
                model: c.distortion_model.clone(),
                d: c.d.clone(),
            });
        }
        Ok(Self {
            width_px: c.width,
            height_px: c.height,
            fx_px: k[0],
            fy_px: k[4],
            cx_px: k[2],
            cy_px: k[5],
        })
    }

    /// The calibration message of this camera: no distortion, no rectification.
    pub fn calibration(&self, header: Header) -> CameraCalibration {
        let (fx, fy, cx, cy) = (self.fx_px, self.fy_px, self.cx_px, self.cy_px);
        CameraCalibration {
            header,
            width: self.width_px,
            height: self.height_px,
            distortion_model: "plumb_bob".to_owned(),
            d: vec![0.0; 5],
            k: [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::Time;

    fn mount(pitch_deg: f64) -> CameraMount {
        CameraMount {
            frame_id: "depth_camera".into(),
            position_m: Vector3::new(0.55, 0.0, 0.4),
            pitch_rad: pitch_deg.to_radians(),
        }
    }

    #[test]
    fn a_level_camera_looks_forward_with_image_right_to_the_robots_right() {
        let r = mount(0.0).optical_to_body();
        assert!(
            (r * Vector3::z() - Vector3::x()).norm() < 1e-12,
            "optical axis forward"
        );
        assert!(
            (r * Vector3::x() + Vector3::y()).norm() < 1e-12,
            "image right is body -y"
        );
        assert!(
            (r * Vector3::y() + Vector3::z()).norm() < 1e-12,
            "image down is body -z"
        );
    }

    #[test]
    fn a_pitched_camera_looks_down_by_its_pitch_and_its_quaternion_agrees() {
        let m = mount(58.0);
        let axis = m.optical_to_body() * Vector3::z();
        let below_rad = (-axis.z).atan2(axis.x);
        assert!((below_rad - 58f64.to_radians()).abs() < 1e-12, "{axis:?}");
        assert!(axis.y.abs() < 1e-12);
        let q = m.orientation();
        assert!((q * Vector3::z() - axis).norm() < 1e-12);
    }

    #[test]
    fn the_fields_of_view_reach_the_image_edges() {
        let (w, h) = (320, 240);
        let cam = Pinhole::from_fov(w, h, 58f64.to_radians(), 45f64.to_radians());
        // The left edge of pixel 0 is half a pixel left of its centre.
        let left = (-0.5 - cam.cx_px) / cam.fx_px;
        let right = (f64::from(w) - 0.5 - cam.cx_px) / cam.fx_px;
        assert!((left + 29f64.to_radians().tan()).abs() < 1e-12, "{left}");
        assert!((right - 29f64.to_radians().tan()).abs() < 1e-12, "{right}");
        let bottom = (f64::from(h) - 0.5 - cam.cy_px) / cam.fy_px;
        assert!((bottom - 22.5f64.to_radians().tan()).abs() < 1e-12);
        // The two central pixels straddle the axis.
        let (a, b) = (cam.ray(w / 2 - 1, 0).x, cam.ray(w / 2, 0).x);
        assert!((a + b).abs() < 1e-12 && a < 0.0);
    }

    #[test]
    fn a_calibration_carries_the_intrinsics_and_refuses_what_it_cannot_unproject() {
        let cam = Pinhole::from_fov(64, 48, 1.0, 0.8);
        let header = Header::new(Time::from_nanos(1), 0, "depth_camera");
        let calibration = cam.calibration(header);
        assert_eq!(Pinhole::from_calibration(&calibration), Ok(cam));
        let mut distorted = calibration.clone();
        distorted.d[0] = -0.1;
        assert!(matches!(
            Pinhole::from_calibration(&distorted),
            Err(Uncalibrated::Distorted { .. })
        ));
        let mut uncalibrated = calibration.clone();
        uncalibrated.k[0] = 0.0;
        assert_eq!(
            Pinhole::from_calibration(&uncalibrated),
            Err(Uncalibrated::NoIntrinsics)
        );
        let mut skewed = calibration;
        skewed.k[1] = 0.3;
        assert!(matches!(
            Pinhole::from_calibration(&skewed),
            Err(Uncalibrated::NotPinhole { .. })
        ));
    }
}
