//! Frames and rigid transforms of section 2.1 (eqs. 2-4 and 18).
//!
//! Conventions: the ground frame G has x forward, y left, z up. The body frame B sits at the body's
//! geometric centre. Each leg frame L_i sits at its hip (the UP chain's universal joint), rotated
//! from the body frame by the hip yaw only. Body orientation is yaw-pitch-roll (Z-Y-X intrinsic):
//! `R = Rz(yaw) * Ry(pitch) * Rx(roll)`.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::interval::Scalar;

/// Body orientation as yaw-pitch-roll Euler angles (radians), eq. (24) interpolates these.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct YawPitchRoll {
    pub yaw_rad: f64,
    pub pitch_rad: f64,
    pub roll_rad: f64,
}

impl YawPitchRoll {
    pub fn new(yaw_rad: f64, pitch_rad: f64, roll_rad: f64) -> Self {
        Self {
            yaw_rad,
            pitch_rad,
            roll_rad,
        }
    }

    /// `R(psi) = Rz(yaw) Ry(pitch) Rx(roll)`: maps body-frame vectors into the ground frame.
    pub fn rotation(&self) -> Matrix3<f64> {
        Rotation3::from_euler_angles(self.roll_rad, self.pitch_rad, self.yaw_rad).into_inner()
    }

    /// The rows of [`Self::rotation`] from the sines and cosines `(s, c)` of yaw, pitch and roll
    /// in any [`Scalar`]: on intervals, enclosures of the rotation over a range of angles.
    pub fn rotation_of<T: Scalar>([(sy, cy), (sp, cp), (sr, cr)]: [(T, T); 3]) -> [[T; 3]; 3] {
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    }

    /// The yaw-pitch-roll angles of a rotation matrix (pitch in [-pi/2, pi/2]).
    pub fn from_rotation(rotation: &Matrix3<f64>) -> Self {
        let r = Rotation3::from_matrix_unchecked(*rotation);
        let (roll, pitch, yaw) = r.euler_angles();
        Self::new(yaw, pitch, roll)
    }

    pub fn quaternion(&self) -> UnitQuaternion<f64> {
        UnitQuaternion::from_euler_angles(self.roll_rad, self.pitch_rad, self.yaw_rad)
    }

    pub fn is_finite(&self) -> bool {
        self.yaw_rad.is_finite() && self.pitch_rad.is_finite() && self.roll_rad.is_finite()
    }
}

/// A body pose in the ground frame: position of the body centre and yaw-pitch-roll orientation.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct BodyPose {
    pub position_m: [f64; 3],
    pub orientation: YawPitchRoll,
}

impl BodyPose {
    pub fn new(position_m: Vector3<f64>, orientation: YawPitchRoll) -> Self {
        Self {
            position_m: position_m.into(),
            orientation,
        }
    }

    pub fn position(&self) -> Vector3<f64> {
        Vector3::from(self.position_m)
    }

    /// Ground-frame point -> body-frame point: the `^B T_G` of eq. (3).
    pub fn ground_to_body(&self, point_ground: &Vector3<f64>) -> Vector3<f64> {
        self.orientation.rotation().transpose() * (point_ground - self.position())
    }

    /// Body-frame point -> ground-frame point: the inverse of eq. (3).
    pub fn body_to_ground(&self, point_body: &Vector3<f64>) -> Vector3<f64> {
        self.orientation.rotation() * point_body + self.position()
    }

    pub fn is_finite(&self) -> bool {
        self.position_m.iter().all(|v| v.is_finite()) && self.orientation.is_finite()
    }
}

/// The pose of a hip (leg frame origin) in the body frame: `^B p_h` and the yaw `^B psi_h`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HipPose {
    pub position_m: Vector3<f64>,
    pub yaw_rad: f64,
}

impl HipPose {
    /// Rotation of the leg frame relative to the body frame.
    pub fn rotation(&self) -> Matrix3<f64> {
        Rotation3::from_axis_angle(&Vector3::z_axis(), self.yaw_rad).into_inner()
    }

    /// Body-frame point -> leg-frame point: the `^L T_B` of eq. (4).
    pub fn body_to_leg(&self, point_body: &Vector3<f64>) -> Vector3<f64> {
        self.rotation().transpose() * (point_body - self.position_m)
    }

    /// Leg-frame point -> body-frame point.
    pub fn leg_to_body(&self, point_leg: &Vector3<f64>) -> Vector3<f64> {
        self.rotation() * point_leg + self.position_m
    }
}

/// The affine map of eq. (18) at a fixed body orientation:
/// `^L p_f = matrix * (^G p_f - ^G p_b) + offset`.
///
/// With the orientation fixed it is affine in both the foot and the body position, which is what
/// lets the planner state the workspace constraint (eq. 17) as second-order cones.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LegFrameMap {
    pub matrix: Matrix3<f64>,
    pub offset_m: Vector3<f64>,
}

impl LegFrameMap {
    pub fn new(hip: &HipPose, body_orientation: &YawPitchRoll) -> Self {
        let hip_rotation_t = hip.rotation().transpose();
        Self {
            matrix: hip_rotation_t * body_orientation.rotation().transpose(),
            offset_m: -(hip_rotation_t * hip.position_m),
        }
    }

    /// Leg-frame foot position from ground-frame foot and body positions.
    pub fn apply(&self, foot_ground: &Vector3<f64>, body_ground: &Vector3<f64>) -> Vector3<f64> {
        self.matrix * (foot_ground - body_ground) + self.offset_m
    }
}

/// The rotation and translation `(R, p)` minimising `sum w_i |R b_i + p - g_i|^2` (the paper's eq. 25; also the simulated robot's stance fit), or
/// `None` when the points do not fix a rotation (fewer than three, collinear, or zero weight).
pub fn fit_rigid(
    body_points: &[Vector3<f64>],
    ground_points: &[Vector3<f64>],
    weights: &[f64],
) -> Option<(Matrix3<f64>, Vector3<f64>)> {
    let n = body_points.len();
    if n < 3 || ground_points.len() != n || weights.len() != n {
        return None;
    }
    let total: f64 = weights.iter().sum();
    if total.is_nan() || total <= 0.0 {
        return None;
    }
    // Weighted centroids (eqs. 26, 27).
    let centroid = |points: &[Vector3<f64>]| {
        points
            .iter()
            .zip(weights)
            .map(|(p, w)| p * *w)
            .sum::<Vector3<f64>>()
            / total
    };
    let (cb, cg) = (centroid(body_points), centroid(ground_points));
    // Covariance S = sum w_i x_i y_i^T of the centred points; S = U Sigma V^T.
    let mut s = Matrix3::zeros();
    for ((b, g), w) in body_points.iter().zip(ground_points).zip(weights) {
        s += (b - cb) * (g - cg).transpose() * *w;
    }
    let svd = s.svd(true, true);
    let singular = svd.singular_values;
    // Rank below two: no unique rotation.
    if singular[1] <= 1e-12 * singular[0].max(1e-300) {
        return None;
    }
    let (u, v) = (svd.u?, svd.v_t?.transpose());
    // R = V diag(1, 1, det(V U^T)) U^T, so R is a rotation, never a reflection.
    let d = (v * u.transpose()).determinant().signum();
    let rotation = v * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * u.transpose();
    Some((rotation, cg - rotation * cb))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    #[test]
    fn the_rotation_from_sines_and_cosines_is_the_euler_rotation() {
        for angles in [(0.3, -0.2, 0.1), (2.9, 0.7, -1.2), (-1.0, -1.4, 3.0)] {
            let o = YawPitchRoll::new(angles.0, angles.1, angles.2);
            let rows =
                YawPitchRoll::rotation_of([o.yaw_rad, o.pitch_rad, o.roll_rad].map(f64::sin_cos));
            let r = o.rotation();
            for (i, row) in rows.iter().enumerate() {
                for (j, v) in row.iter().enumerate() {
                    assert!((v - r[(i, j)]).abs() < 1e-15, "{angles:?} ({i}, {j})");
                }
            }
        }
    }

    #[test]
    fn yaw_of_ninety_degrees_turns_x_into_y() {
        let r = YawPitchRoll::new(FRAC_PI_2, 0.0, 0.0).rotation();
        let v = r * Vector3::x();
        assert!((v - Vector3::y()).norm() < 1e-12);
    }

    #[test]
    fn pitch_tips_the_nose_down() {
        // Positive pitch about +y turns +x towards -z (right-hand rule).
        let r = YawPitchRoll::new(0.0, 0.3, 0.0).rotation();
        let v = r * Vector3::x();
        assert!((v - Vector3::new(0.3f64.cos(), 0.0, -(0.3f64.sin()))).norm() < 1e-12);
    }

    #[test]
    fn euler_angles_round_trip() {
        let psi = YawPitchRoll::new(0.7, -0.2, 0.1);
        let back = YawPitchRoll::from_rotation(&psi.rotation());
        assert!((back.yaw_rad - 0.7).abs() < 1e-12);
        assert!((back.pitch_rad + 0.2).abs() < 1e-12);
        assert!((back.roll_rad - 0.1).abs() < 1e-12);
    }

    #[test]
    fn leg_frame_map_agrees_with_the_chain_of_eqs_2_to_4() {
        let body = BodyPose::new(
            Vector3::new(1.0, -0.5, 0.8),
            YawPitchRoll::new(0.4, 0.05, -0.03),
        );
        let hip = HipPose {
            position_m: Vector3::new(0.5, 0.2, -0.05),
            yaw_rad: 0.6,
        };
        let foot = Vector3::new(1.7, 0.1, 0.02);
        let chained = hip.body_to_leg(&body.ground_to_body(&foot));
        let map = LegFrameMap::new(&hip, &body.orientation);
        assert!((map.apply(&foot, &body.position()) - chained).norm() < 1e-12);
        // And back again.
        let back = body.body_to_ground(&hip.leg_to_body(&chained));
        assert!((back - foot).norm() < 1e-12);
    }
}
