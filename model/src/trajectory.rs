//! The step's trajectories (section 4.2, eqs. 23-24): three straight segments (ascent,
//! horizontal, descent) between the four featured configurations, each traversed with the
//! sinusoidal time law of eq. (23) (zero velocity at every waypoint), and the body orientation
//! interpolated over the whole step by eq. (24). Shared by the planner (which times and checks
//! it), the servo (which runs it) and the displays (which draw it); the segment durations are
//! the planner's (`hexapod_planner::timing`).

use crate::YawPitchRoll;
use nalgebra::Vector3;

/// One featured configuration Cf_j: body position and the six foot positions, ground frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Configuration {
    pub body_m: Vector3<f64>,
    pub feet_m: [Vector3<f64>; 6],
}

/// A configuration at time `t` within the step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    pub t_s: f64,
    pub body_m: Vector3<f64>,
    pub orientation: YawPitchRoll,
    pub feet_m: [Vector3<f64>; 6],
}

/// The whole step: Cf0..Cf3, the start and end orientations and the segment durations.
#[derive(Debug, Clone, PartialEq)]
pub struct StepTrajectory {
    pub configurations: [Configuration; 4],
    pub start_orientation: YawPitchRoll,
    pub end_orientation: YawPitchRoll,
    pub durations_s: [f64; 3],
}

/// `b - a` on angles, the short way round (for yaw across +-pi).
#[inline]
pub fn angle_change(a: f64, b: f64) -> f64 {
    (b - a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

/// `a + (b - a) w` on angles, the short way round.
#[inline]
pub fn lerp_angle(a: f64, b: f64, w: f64) -> f64 {
    a + angle_change(a, b) * w
}

/// The weight of the end point at phase `t / T` under eq. (23)/(24): `(1 - cos(pi t / T)) / 2`.
#[inline]
pub fn sinusoid_weight(t_s: f64, period_s: f64) -> f64 {
    let phase = (t_s / period_s).clamp(0.0, 1.0);
    (1.0 - (phase * std::f64::consts::PI).cos()) / 2.0
}

/// Orientation at weight `w` between two (eq. 24, in yaw-pitch-roll space).
#[inline]
pub fn interpolate_orientation(a: &YawPitchRoll, b: &YawPitchRoll, w: f64) -> YawPitchRoll {
    YawPitchRoll::new(
        lerp_angle(a.yaw_rad, b.yaw_rad, w),
        a.pitch_rad + (b.pitch_rad - a.pitch_rad) * w,
        a.roll_rad + (b.roll_rad - a.roll_rad) * w,
    )
}

impl StepTrajectory {
    #[inline]
    pub fn duration_s(&self) -> f64 {
        self.durations_s.iter().sum()
    }

    /// The trajectory of a step-plan message (the servo runs it; displays draw it).
    pub fn from_plan(plan: &crate::messages::StepPlan) -> Self {
        Self {
            configurations: plan.configurations.clone().map(|c| Configuration {
                body_m: Vector3::from(c.body_m),
                feet_m: c.feet_m.map(Vector3::from),
            }),
            start_orientation: plan.start_orientation,
            end_orientation: plan.end_orientation,
            durations_s: plan.segment_durations_s,
        }
    }

    /// The configuration at time `t` (clamped to the step).
    #[inline]
    pub fn sample(&self, t_s: f64) -> Sample {
        let total = self.duration_s();
        let t = t_s.clamp(0.0, total);
        let mut start = 0.0;
        let mut k = 0;
        while k < 2 && t > start + self.durations_s[k] {
            start += self.durations_s[k];
            k += 1;
        }
        let w = sinusoid_weight(t - start, self.durations_s[k]);
        let (a, b) = (&self.configurations[k], &self.configurations[k + 1]);
        let mix = |p: &Vector3<f64>, q: &Vector3<f64>| p + (q - p) * w;
        Sample {
            t_s: t,
            body_m: mix(&a.body_m, &b.body_m),
            orientation: interpolate_orientation(
                &self.start_orientation,
                &self.end_orientation,
                sinusoid_weight(t, total),
            ),
            feet_m: std::array::from_fn(|i| mix(&a.feet_m[i], &b.feet_m[i])),
        }
    }

    /// Samples every `dt_s` from 0 to the end, the end included.
    pub fn samples(&self, dt_s: f64) -> impl Iterator<Item = Sample> + '_ {
        let total = self.duration_s();
        let n = (total / dt_s).ceil() as usize;
        (0..=n).map(move |k| self.sample((k as f64 * dt_s).min(total)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn trajectory() -> StepTrajectory {
        let c = |x: f64, z: f64| Configuration {
            body_m: Vector3::new(x, 0.0, 0.7),
            feet_m: [Vector3::new(x, 0.0, z); 6],
        };
        StepTrajectory {
            configurations: [c(0.0, 0.0), c(0.1, 0.2), c(0.4, 0.2), c(0.5, 0.0)],
            start_orientation: YawPitchRoll::new(3.0, 0.0, 0.0),
            end_orientation: YawPitchRoll::new(-3.0, 0.1, 0.0),
            durations_s: [1.0, 2.0, 1.0],
        }
    }

    #[test]
    fn waypoints_are_reached_at_the_segment_ends_with_zero_velocity() {
        let t = trajectory();
        for (k, time) in [0.0, 1.0, 3.0, 4.0].into_iter().enumerate() {
            let s = t.sample(time);
            assert!((s.feet_m[0] - t.configurations[k].feet_m[0]).norm() < 1e-12);
            // Central difference of position: velocity zero at every waypoint.
            let h = 1e-6;
            let (a, b) = (t.sample(time - h), t.sample(time + h));
            let speed = (b.feet_m[0] - a.feet_m[0]).norm() / (2.0 * h);
            assert!(speed < 1e-5, "speed {speed} at {time}");
        }
        // Half way through the horizontal segment: half way between Cf1 and Cf2 (eq. 23).
        assert!((t.sample(2.0).feet_m[0].x - 0.25).abs() < 1e-12);
        // Each segment is straight: every sample of segment 1 lies on the line Cf0-Cf1.
        for k in 0..=100 {
            let p = t.sample(k as f64 / 100.0).feet_m[0];
            assert!((p.z - 2.0 * p.x).abs() < 1e-12);
        }
    }

    #[test]
    fn orientation_follows_eq_24_the_short_way_round() {
        let t = trajectory();
        let mid = t.sample(2.0).orientation;
        // From yaw 3.0 to -3.0 the short way crosses pi: half way is pi (or -pi).
        assert!(
            (mid.yaw_rad.abs() - std::f64::consts::PI).abs() < 1e-12,
            "{mid:?}"
        );
        assert!((mid.pitch_rad - 0.05).abs() < 1e-12);
        assert!((t.sample(4.0).orientation.pitch_rad - 0.1).abs() < 1e-12);
        assert_eq!(t.samples(0.001).count(), 4001);
    }
}
