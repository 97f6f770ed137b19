//! A short history of body poses, interpolated at a cloud's timestamp.

use std::collections::VecDeque;

use hexapod_model::{BodyPose, YawPitchRoll};
use nalgebra::{UnitQuaternion, Vector3};

/// Body poses by time, oldest first, kept for `horizon_ns`.
#[derive(Debug, Clone)]
pub struct PoseHistory {
    horizon_ns: u64,
    poses: VecDeque<(u64, BodyPose)>,
}

impl PoseHistory {
    pub fn new(horizon_ns: u64) -> Self {
        Self {
            horizon_ns,
            poses: VecDeque::new(),
        }
    }

    /// Add a pose; out-of-order or non-finite poses are ignored (returns false).
    pub fn push(&mut self, stamp_ns: u64, pose: BodyPose) -> bool {
        if !pose.is_finite() || self.poses.back().is_some_and(|(t, _)| *t >= stamp_ns) {
            return false;
        }
        self.poses.push_back((stamp_ns, pose));
        while self
            .poses
            .front()
            .is_some_and(|(t, _)| t + self.horizon_ns < stamp_ns)
        {
            self.poses.pop_front();
        }
        true
    }

    pub fn latest(&self) -> Option<&(u64, BodyPose)> {
        self.poses.back()
    }

    /// The pose at `stamp_ns`, interpolated between the poses around it (position linearly,
    /// orientation by quaternion slerp); `None` outside the history.
    pub fn at(&self, stamp_ns: u64) -> Option<BodyPose> {
        let after = self.poses.iter().position(|(t, _)| *t >= stamp_ns)?;
        let (t1, p1) = self.poses[after];
        if t1 == stamp_ns {
            return Some(p1);
        }
        let (t0, p0) = *self.poses.get(after.checked_sub(1)?)?;
        let s = (stamp_ns - t0) as f64 / (t1 - t0) as f64;
        let position = p0.position() + (p1.position() - p0.position()) * s;
        let q: UnitQuaternion<f64> = p0
            .orientation
            .quaternion()
            .slerp(&p1.orientation.quaternion(), s);
        let (roll, pitch, yaw) = q.euler_angles();
        Some(BodyPose::new(
            Vector3::from(position),
            YawPitchRoll::new(yaw, pitch, roll),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(x: f64, yaw: f64) -> BodyPose {
        BodyPose::new(Vector3::new(x, 0.0, 0.7), YawPitchRoll::new(yaw, 0.0, 0.0))
    }

    #[test]
    fn interpolates_between_neighbours_and_refuses_outside() {
        let mut h = PoseHistory::new(1_000_000_000);
        assert!(h.push(100, pose(0.0, 0.0)));
        assert!(h.push(200, pose(1.0, 0.2)));
        let mid = h.at(150).unwrap();
        assert!((mid.position_m[0] - 0.5).abs() < 1e-12);
        assert!((mid.orientation.yaw_rad - 0.1).abs() < 1e-12);
        assert_eq!(h.at(200).unwrap(), pose(1.0, 0.2));
        assert!(h.at(99).is_none() && h.at(201).is_none());
        assert!(!h.push(150, pose(0.0, 0.0)), "out of order accepted");
    }

    #[test]
    fn old_poses_fall_out_of_the_horizon() {
        let mut h = PoseHistory::new(100);
        for t in 0..10 {
            h.push(t * 50, pose(t as f64, 0.0));
        }
        assert!(h.at(300).is_none());
        assert!(h.at(420).is_some());
    }
}
