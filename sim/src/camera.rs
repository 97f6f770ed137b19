//! A Kinect-like depth camera on the body front, rendering organized point clouds by exact ray
//! casting of the terrain.
//!
//! Camera frame: x along the optical axis, y left, z up; the camera is pitched down about the body
//! y axis. Pixel (u, v) runs left to right and top to bottom. Each valid pixel is the terrain hit
//! with Gaussian noise on its depth (along x); a pixel with no hit within range, or dropped out,
//! is NaN: marked invalid, never faked. The cloud is published in the `body` frame with the camera
//! pose as its `pose` (foxglove.PointCloud semantics), points in camera coordinates.

use hexapod_model::config::CameraConfig;
use hexapod_model::messages::{
    pack_f32, PackedElementField, PointCloud, Pose, QuaternionMsg, Time, Vector3Msg,
};
use hexapod_model::messages::{Header, BODY_FRAME};
use hexapod_model::BodyPose;
use hexapod_terrain::HeightField;
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// The simulated depth camera.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthCamera {
    pub width_px: u32,
    pub height_px: u32,
    pub horizontal_fov_rad: f64,
    pub vertical_fov_rad: f64,
    pub mount_position_m: Vector3<f64>,
    pub mount_pitch_rad: f64,
    pub depth_noise_m: f64,
    pub dropout_fraction: f64,
    pub max_range_m: f64,
    /// Base seed of the noise; each frame draws from `seed + seq`.
    pub seed: u64,
}

impl DepthCamera {
    pub fn from_config(config: &CameraConfig, seed: u64) -> Self {
        Self {
            width_px: config.width_px,
            height_px: config.height_px,
            horizontal_fov_rad: config.horizontal_fov_deg.to_radians(),
            vertical_fov_rad: config.vertical_fov_deg.to_radians(),
            mount_position_m: Vector3::from(config.mount_position_m),
            mount_pitch_rad: config.mount_pitch_deg.to_radians(),
            depth_noise_m: config.depth_noise_m,
            dropout_fraction: config.dropout_fraction,
            max_range_m: config.max_range_m,
            seed,
        }
    }

    /// Camera orientation in the body frame (pitched down about body y).
    pub fn mount_rotation(&self) -> Matrix3<f64> {
        Rotation3::from_axis_angle(&Vector3::y_axis(), self.mount_pitch_rad).into_inner()
    }

    /// The camera-frame ray of pixel (u, v), scaled so that its x (depth) component is 1.
    pub fn pixel_ray(&self, u: u32, v: u32) -> Vector3<f64> {
        self.pixel_ray_with(self.half_extents(), u, v)
    }

    /// Half the image plane's width and height at unit depth: tan of the half fields of view.
    fn half_extents(&self) -> (f64, f64) {
        (
            (self.horizontal_fov_rad / 2.0).tan(),
            (self.vertical_fov_rad / 2.0).tan(),
        )
    }

    /// [`Self::pixel_ray`] with the half extents worked out once per frame, not per pixel.
    fn pixel_ray_with(&self, (half_w, half_h): (f64, f64), u: u32, v: u32) -> Vector3<f64> {
        let nu = 2.0 * (f64::from(u) + 0.5) / f64::from(self.width_px) - 1.0;
        let nv = 2.0 * (f64::from(v) + 0.5) / f64::from(self.height_px) - 1.0;
        Vector3::new(1.0, -nu * half_w, -nv * half_h)
    }

    /// The camera pose in the body frame, as the cloud's `pose`.
    pub fn mount_pose(&self) -> Pose {
        let q = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), self.mount_pitch_rad);
        let p = self.mount_position_m;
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

    /// Render one organized cloud of `terrain` seen from the body pose.
    pub fn render(
        &self,
        terrain: &HeightField,
        body: &BodyPose,
        stamp_ns: u64,
        seq: u64,
    ) -> PointCloud {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed.wrapping_add(seq));
        let body_rotation = body.orientation.rotation();
        let camera_rotation = body_rotation * self.mount_rotation();
        let origin = body.body_to_ground(&self.mount_position_m);
        let mut values = Vec::with_capacity((self.width_px * self.height_px * 3) as usize);
        let half_extents = self.half_extents();
        for v in 0..self.height_px {
            for u in 0..self.width_px {
                let ray = self.pixel_ray_with(half_extents, u, v);
                // Depth is the ray parameter, since the ray's x is 1; range = depth * |ray|.
                let max_depth = self.max_range_m / ray.norm();
                let hit = terrain.raycast(&origin, &(camera_rotation * ray), max_depth);
                let noise: f64 = rng.sample(StandardNormal);
                let dropped = rng.random::<f64>() < self.dropout_fraction;
                let point = match hit {
                    Some(hit) if !dropped => {
                        let depth = hit.t + noise * self.depth_noise_m;
                        (ray * depth).cast::<f32>()
                    }
                    _ => Vector3::repeat(f32::NAN),
                };
                values.extend([point.x, point.y, point.z]);
            }
        }
        PointCloud {
            header: Header::new(Time::from_nanos(stamp_ns), seq, BODY_FRAME),
            pose: self.mount_pose(),
            width: self.width_px,
            height: self.height_px,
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

    fn camera(noise: f64, dropout: f64) -> DepthCamera {
        DepthCamera {
            width_px: 64,
            height_px: 48,
            horizontal_fov_rad: 58f64.to_radians(),
            vertical_fov_rad: 45f64.to_radians(),
            mount_position_m: Vector3::new(0.55, 0.0, 0.1),
            mount_pitch_rad: 50f64.to_radians(),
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

    #[test]
    fn a_noiseless_camera_sees_flat_ground_at_zero_height() {
        let cam = camera(0.0, 0.0);
        let body = BodyPose::new(Vector3::new(0.0, 0.0, 0.7), YawPitchRoll::default());
        let cloud = cam.render(&flat(), &body, 5, 1);
        cloud.validate().unwrap();
        let rotation = cam.mount_rotation();
        let mut xs = Vec::new();
        for p in points(&cloud) {
            assert!(p.x.is_finite(), "ground everywhere in view");
            let ground = body.body_to_ground(&(rotation * p.cast::<f64>() + cam.mount_position_m));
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
    fn noise_has_its_standard_deviation_and_dropouts_their_fraction() {
        let body = BodyPose::new(Vector3::new(0.0, 0.0, 0.7), YawPitchRoll::default());
        let clean = points(&camera(0.0, 0.0).render(&flat(), &body, 0, 1));
        let noisy = points(&camera(0.01, 0.1).render(&flat(), &body, 0, 1));
        let mut errors = Vec::new();
        let mut dropped = 0;
        for (c, n) in clean.iter().zip(&noisy) {
            if n.x.is_nan() {
                dropped += 1;
            } else {
                errors.push(f64::from(n.x - c.x));
            }
        }
        let sd = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
        assert!((sd - 0.01).abs() < 0.001, "depth noise sd {sd}");
        let fraction = dropped as f64 / clean.len() as f64;
        assert!((fraction - 0.1).abs() < 0.02, "dropout {fraction}");
    }

    #[test]
    fn pixels_that_see_nothing_are_invalid() {
        // Looking up at the sky: every pixel invalid, none faked.
        let cam = DepthCamera {
            mount_pitch_rad: -1.2,
            ..camera(0.01, 0.0)
        };
        let body = BodyPose::new(Vector3::new(0.0, 0.0, 0.7), YawPitchRoll::default());
        let cloud = cam.render(&flat(), &body, 0, 1);
        assert!(points(&cloud).iter().all(|p| p.x.is_nan()));
    }
}
