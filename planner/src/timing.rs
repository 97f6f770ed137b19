//! Step timing (section 4.2): the segment durations of a step, from the step period split by
//! segment length and stretched where the screw speed and acceleration limits need it.

use hexapod_model::trajectory::Configuration;
use hexapod_model::{LegId, RobotModel, YawPitchRoll};

/// Segment durations: the period split in proportion to each segment's length (the largest
/// displacement of any foot or the body in it), then each stretched until the screws' peak speed
/// and acceleration under the sinusoidal law stay within `safety` of their limits. A segment is
/// never shorter than `min_segment_s`.
///
/// Under eq. (23) a coordinate moving by `d` in time `T` peaks at speed `pi d / 2T` and
/// acceleration `pi^2 d / 2T^2`; the screw changes are taken from the inverse kinematics at the
/// segment's end configurations (the screw path is nearly straight over one segment; the 1 ms
/// validation checks the true speeds).
#[allow(clippy::too_many_arguments)]
pub fn segment_durations(
    model: &RobotModel,
    configurations: &[Configuration; 4],
    start_orientation: &YawPitchRoll,
    end_orientation: &YawPitchRoll,
    period_s: f64,
    min_segment_s: f64,
    safety: f64,
) -> [f64; 3] {
    let mut lengths = [0.0f64; 3];
    let mut screw_change = [0.0f64; 3];
    for k in 0..3 {
        let (a, b) = (&configurations[k], &configurations[k + 1]);
        lengths[k] = (b.body_m - a.body_m).norm();
        for i in 0..6 {
            lengths[k] = lengths[k].max((b.feet_m[i] - a.feet_m[i]).norm());
        }
        // Orientation at the segment ends, as eq. (24) will have it (by length fractions).
        for leg in LegId::all() {
            let i = leg.index();
            let foot_leg = |c: &Configuration, o: &YawPitchRoll| {
                model.leg_frame_map(leg, o).apply(&c.feet_m[i], &c.body_m)
            };
            for o in [start_orientation, end_orientation] {
                let (Ok(sa), Ok(sb)) = (
                    model.screws_from_leg(&foot_leg(a, o)),
                    model.screws_from_leg(&foot_leg(b, o)),
                ) else {
                    continue;
                };
                for axis in 0..3 {
                    screw_change[k] = screw_change[k].max((sb[axis] - sa[axis]).abs());
                }
            }
        }
    }
    let total: f64 = lengths.iter().sum();
    let pi = std::f64::consts::PI;
    std::array::from_fn(|k| {
        let share = if total > 0.0 {
            period_s * lengths[k] / total
        } else {
            period_s / 3.0
        };
        let v = model.screw_max_speed_m_s * safety;
        let a = model.screw_max_accel_m_s2 * safety;
        let d = screw_change[k];
        let for_speed = pi * d / (2.0 * v);
        let for_accel = (pi * pi * d / (2.0 * a)).sqrt();
        share.max(for_speed).max(for_accel).max(min_segment_s)
    })
}
