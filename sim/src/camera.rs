//! A Kinect-like depth camera on the body front, rendering depth frames by exact ray casting of
//! the terrain.
//!
//! The geometry is [`hexapod_model::camera`]'s: a pinhole of the configured fields of view,
//! mounted where robot.toml's `[camera]` says, in the optical frame (x right in the image, y
//! down, z along the optical axis). Each valid pixel is the terrain hit with Gaussian noise on
//! its depth (along z); a pixel with no hit within range, or dropped out, has no depth: marked
//! invalid, never faked. A frame goes out as what a real depth camera sends, a 16-bit
//! millimetre image with its calibration, and, for viewing, as a point cloud.

use hexapod_model::camera::{CameraMount, Pinhole};
use hexapod_model::config::{CameraConfig, CameraMountConfig};
use hexapod_model::messages::{
    pack_f32, CameraCalibration, DepthImage, PackedElementField, PointCloud, Pose, QuaternionMsg,
    Time, Vector3Msg,
};
use hexapod_model::messages::{Header, BODY_FRAME};
use hexapod_model::BodyPose;
use hexapod_terrain::HeightField;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// Millimetres per metre: a depth image's unit.
const MM_PER_M: f64 = 1000.0;

/// The simulated depth camera.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthCamera {
    pub pinhole: Pinhole,
    pub mount: CameraMount,
    pub depth_noise_m: f64,
    pub dropout_fraction: f64,
    pub max_range_m: f64,
    /// Base seed of the noise; each frame draws from `seed + seq`.
    pub seed: u64,
}

/// One rendered frame: each pixel's depth along the optical axis, row by row from the top of
/// the image; NaN where there is none.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthFrame {
    pub stamp_ns: u64,
    pub seq: u64,
    pub depths_m: Vec<f32>,
}

impl DepthCamera {
    pub fn from_config(camera: &CameraConfig, mount: &CameraMountConfig, seed: u64) -> Self {
        Self {
            pinhole: Pinhole::from_fov(
                camera.width_px,
                camera.height_px,
                camera.horizontal_fov_deg.to_radians(),
                camera.vertical_fov_deg.to_radians(),
            ),
            mount: CameraMount::from_config(mount),
            depth_noise_m: camera.depth_noise_m,
            dropout_fraction: camera.dropout_fraction,
            max_range_m: camera.max_range_m,
            seed,
        }
    }

    /// Render one frame of `terrain` seen from the body pose.
    pub fn render(
        &self,
        terrain: &HeightField,
        body: &BodyPose,
        stamp_ns: u64,
        seq: u64,
    ) -> DepthFrame {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed.wrapping_add(seq));
        let rotation = body.orientation.rotation() * self.mount.optical_to_body();
        let origin = body.body_to_ground(&self.mount.position_m);
        let (width, height) = (self.pinhole.width_px, self.pinhole.height_px);
        let mut depths_m = Vec::with_capacity((width * height) as usize);
        for v in 0..height {
            for u in 0..width {
                let ray = self.pinhole.ray(u, v);
                // Depth is the ray parameter, since the ray's z is 1; range = depth * |ray|.
                let max_depth = self.max_range_m / ray.norm();
                let hit = terrain.raycast(&origin, &(rotation * ray), max_depth);
                let noise: f64 = rng.sample(StandardNormal);
                let dropped = rng.random::<f64>() < self.dropout_fraction;
                depths_m.push(match hit {
                    Some(hit) if !dropped => (hit.t + noise * self.depth_noise_m) as f32,
                    _ => f32::NAN,
                });
            }
        }
        DepthFrame {
            stamp_ns,
            seq,
            depths_m,
        }
    }

    fn header(&self, frame: &DepthFrame) -> Header {
        Header::new(
            Time::from_nanos(frame.stamp_ns),
            frame.seq,
            self.mount.frame_id.as_str(),
        )
    }

    /// The frame as the camera sends it: depths rounded to millimetres, 0 where there is none
    /// (or where noise put the surface behind the lens); beyond 65.535 m saturates.
    pub fn image(&self, frame: &DepthFrame) -> DepthImage {
        let depths_mm = frame.depths_m.iter().map(|&d| {
            let mm = (f64::from(d) * MM_PER_M).round();
            if mm >= 1.0 {
                mm.min(f64::from(u16::MAX)) as u16
            } else {
                0
            }
        });
        DepthImage::from_depths_mm(
            self.header(frame),
            self.pinhole.width_px,
            self.pinhole.height_px,
            depths_mm,
        )
    }

    /// The calibration that goes with the frame's image.
    pub fn calibration(&self, frame: &DepthFrame) -> CameraCalibration {
        self.pinhole.calibration(self.header(frame))
    }

    /// The camera's optical frame in the body frame, as a cloud's `pose`.
    pub fn mount_pose(&self) -> Pose {
        let (p, q) = (self.mount.position_m, self.mount.orientation());
        Pose {
            position: Vector3Msg {
                x: p.x,
                y: p.y,
                z: p.z,
            },
            orientation: QuaternionMsg {
                x: q.i,
                y: q.j,
                z: q.k,
                w: q.w,
            },
        }
    }

    /// The frame as an organized cloud for viewing, in the `body` frame with the optical frame
    /// as its `pose` (foxglove.PointCloud semantics): points in optical coordinates, NaN where
    /// there is no depth.
    pub fn cloud(&self, frame: &DepthFrame) -> PointCloud {
        let width = self.pinhole.width_px;
        let values = frame.depths_m.iter().enumerate().flat_map(|(i, &d)| {
            let (u, v) = (i as u32 % width, i as u32 / width);
            let point = self.pinhole.ray(u, v).cast::<f32>() * d;
            [point.x, point.y, point.z]
        });
        PointCloud {
            header: Header::new(Time::from_nanos(frame.stamp_ns), frame.seq, BODY_FRAME),
            pose: self.mount_pose(),
            width,
            height: self.pinhole.height_px,
            point_stride: 12,
            fields: PackedElementField::float32_fields(&["x", "y", "z"]),
            data: pack_f32(values),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hexapod_model::messages::Message;
    use hexapod_model::YawPitchRoll;
    use nalgebra::Vector3;

    fn camera(noise: f64, dropout: f64) -> DepthCamera {
        DepthCamera {
            pinhole: Pinhole::from_fov(64, 48, 58f64.to_radians(), 45f64.to_radians()),
            mount: CameraMount {
                frame_id: "depth_camera".into(),
                position_m: Vector3::new(0.55, 0.0, 0.1),
                pitch_rad: 50f64.to_radians(),
            },
            depth_noise_m: noise,
            dropout_fraction: dropout,
            max_range_m: 4.0,
            seed: 3,
        }
    }

    fn flat() -> HeightField {
        HeightField::from_fn(-1.0, -3.0, 0.05, 121, 121, |_, _| 0.0).unwrap()
    }

    fn points(cloud: &PointCloud) -> Vec<Vector3<f32>> {
        cloud
            .data
            .0
            .chunks_exact(12)
            .map(|c| {
                let f = |k: usize| f32::from_le_bytes(c[k..k + 4].try_into().unwrap());
                Vector3::new(f(0), f(4), f(8))
            })
            .collect()
    }

    fn level_body() -> BodyPose {
        BodyPose::new(Vector3::new(0.0, 0.0, 0.7), YawPitchRoll::default())
    }

    #[test]
    fn a_noiseless_camera_sees_flat_ground_at_zero_height() {
        let cam = camera(0.0, 0.0);
        let body = level_body();
        let cloud = cam.cloud(&cam.render(&flat(), &body, 5, 1));
        cloud.validate().unwrap();
        let rotation = cam.mount.optical_to_body();
        let mut xs = Vec::new();
        for p in points(&cloud) {
            assert!(p.x.is_finite(), "ground everywhere in view");
            let ground = body.body_to_ground(&(rotation * p.cast::<f64>() + cam.mount.position_m));
            assert!(ground.z.abs() < 1e-4, "{ground:?}");
            xs.push(ground.x);
        }
        // It looks down and ahead: about 1.5 m of ground ahead of the body front.
        let (near, far) = xs
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), &x| (a.min(x), b.max(x)));
        assert!(
            near > 0.6 && far < 2.6 && far - near > 1.0,
            "{near} .. {far}"
        );
    }

    #[test]
    fn the_image_is_the_frame_in_millimetres_and_the_top_row_sees_furthest() {
        let cam = camera(0.0, 0.0);
        let frame = cam.render(&flat(), &level_body(), 5, 9);
        let image = cam.image(&frame);
        image.validate().unwrap();
        assert_eq!((image.width, image.height, image.step), (64, 48, 128));
        assert_eq!(image.header.frame_id, "depth_camera");
        assert_eq!(image.header.seq, 9);
        let rows: Vec<Vec<u16>> = image.rows_mm().map(Iterator::collect).collect();
        for (row, depths) in rows.iter().zip(frame.depths_m.chunks(64)) {
            for (mm, m) in row.iter().zip(depths) {
                assert!((f64::from(*mm) - f64::from(*m) * 1e3).abs() <= 0.5);
            }
        }
        // Looking down at level ground, the top of the image is further than its bottom.
        assert!(
            rows[0][32] > rows[47][32],
            "{} {}",
            rows[0][32],
            rows[47][32]
        );
        // And the calibration is the camera's.
        let calibration = cam.calibration(&frame);
        assert_eq!(Pinhole::from_calibration(&calibration), Ok(cam.pinhole));
        assert_eq!(calibration.header, image.header);
    }

    #[test]
    fn noise_has_its_standard_deviation_and_dropouts_their_fraction() {
        let body = level_body();
        let clean = camera(0.0, 0.0).render(&flat(), &body, 0, 1).depths_m;
        let noisy = camera(0.01, 0.1).render(&flat(), &body, 0, 1).depths_m;
        let mut errors = Vec::new();
        let mut dropped = 0;
        for (c, n) in clean.iter().zip(&noisy) {
            if n.is_nan() {
                dropped += 1;
            } else {
                errors.push(f64::from(n - c));
            }
        }
        let sd = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
        assert!((sd - 0.01).abs() < 0.001, "depth noise sd {sd}");
        let fraction = dropped as f64 / clean.len() as f64;
        assert!((fraction - 0.1).abs() < 0.02, "dropout {fraction}");
        // A dropped pixel is 0 mm in the image, NaN in the cloud.
        let cam = camera(0.01, 0.1);
        let frame = cam.render(&flat(), &body, 0, 1);
        let image = cam.image(&frame);
        let zeros = image.rows_mm().flatten().filter(|d| *d == 0).count();
        assert_eq!(zeros, dropped);
        let nans = points(&cam.cloud(&frame))
            .iter()
            .filter(|p| p.x.is_nan())
            .count();
        assert_eq!(nans, dropped);
    }

    #[test]
    fn pixels_that_see_nothing_are_invalid() {
        // Looking up at the sky: every pixel invalid, none faked.
        let mut cam = camera(0.01, 0.0);
        cam.mount.pitch_rad = -1.2;
        let frame = cam.render(&flat(), &level_body(), 0, 1);
        assert!(frame.depths_m.iter().all(|d| d.is_nan()));
        assert!(cam.image(&frame).rows_mm().flatten().all(|d| d == 0));
    }
}
