//! Certification by bounds: interval enclosures of every checked quantity over a stretch of
//! samples (the screws as Taylor jets with their time derivatives), narrowed about the
//! stretch's middle.

use super::*;

/// What a bound must clear each limit by: the bounds hold the trajectory computed in real
/// numbers, the samples are computed in floating point, and the two differ by rounding (about
/// 1e-15 m).
const ROUNDING_MARGIN: f64 = 1e-9;

/// How far the screws' lengths and rates at a stretch's middle, computed in floating point
/// ([`Dual`], a few dozen operations on numbers below ten), may be from the real ones: far more
/// than their rounding error (about 1e-15).
const MIDDLE_SLACK: f64 = 1e-12;

impl Prepared<'_> {
    /// Whether bounds over samples `first..=last` (none of them the clamped final sample) pass
    /// every check; if so their figures are merged into `report`. The stretch is cut at the
    /// segment ends, where the time law changes: each piece is bounded on its own.
    pub(super) fn certify(&self, first: usize, last: usize, report: &mut ValidationReport) -> bool {
        let dt = self.settings.dt_s;
        let (t0, t1) = (first as f64 * dt, last as f64 * dt);
        let mut bounds = *report;
        for k in 0..3 {
            let start = self.segment_start_s[k];
            let end = start + self.trajectory.durations_s[k];
            let (p0, p1) = (t0.max(start), t1.min(end));
            if p0 <= p1 && !self.certify_piece(k, p0, p1, &mut bounds) {
                return false;
            }
        }
        *report = bounds;
        true
    }

    /// Bounds over `[t0, t1]` within segment `k`: every check, figures into `bounds`.
    fn certify_piece(&self, k: usize, t0: f64, t1: f64, bounds: &mut ValidationReport) -> bool {
        let model = self.model;
        let time = Jet::time(t0, t1);
        let margin = ROUNDING_MARGIN;
        let (v_max, a_max) = (model.screw_max_speed_m_s, model.screw_max_accel_m_s2);
        let (body, rotation, feet, screws) = self.pose(k, time);
        // The screws' enclosures narrowed about the middle of the interval.
        let t_mid = 0.5 * (t0 + t1);
        let (.., screws_mid) = self.pose(k, Dual::time(t_mid));
        for i in 0..6 {
            for s in 0..3 {
                let mid = screws_mid[i][s].widened(MIDDLE_SLACK);
                let screw = screws[i][s].centred(mid, t0, t_mid, t1);
                let (lo, hi) = (model.leg.screw_min_m[s], model.leg.screw_max_m[s]);
                let slack = (screw.value.lo - lo).min(hi - screw.value.hi);
                let (speed, accel) = (screw.rate.magnitude(), screw.accel.magnitude());
                if short_of(slack, margin)
                    || over(speed, v_max - margin)
                    || over(accel, a_max - margin)
                {
                    return false;
                }
                bounds.min_screw_slack_m = bounds.min_screw_slack_m.min(slack);
                bounds.max_screw_speed_m_s = bounds.max_screw_speed_m_s.max(speed);
            }
        }
        let rotation = rotation.map(|row| row.map(|j| j.value));
        let body = body.map(|j| j.value);
        let feet = feet.map(|f| f.map(|j| j.value));
        // Stability: the COG is affine in the body position and orientation.
        let cog_offset = &model.body.cog_offset_m;
        let cog: [Interval; 2] = std::array::from_fn(|r| {
            body[r]
                + rotation[r][0].scale(cog_offset.x)
                + rotation[r][1].scale(cog_offset.y)
                + rotation[r][2].scale(cog_offset.z)
        });
        for (n, corner) in &self.edges {
            let distance =
                cog[0].offset(-corner.x).scale(n.x) + cog[1].offset(-corner.y).scale(n.y);
            if short_of(distance.lo, self.required_margin_m + margin) {
                return false;
            }
            bounds.min_stability_margin_m = bounds.min_stability_margin_m.min(distance.lo);
        }
        // Swing feet over their strips.
        for (k, (leg, profile)) in self.swing.iter().enumerate() {
            let foot = &feet[leg.index()];
            let along = (0..3).fold(Interval::ZERO, |acc, r| {
                acc + foot[r]
                    .offset(-profile.start_m[r])
                    .scale(profile.direction[r])
            });
            let r = self.settings.foot_radius_m;
            let (s0, s1) = (along.lo.max(r), along.hi.min(profile.length_m - r));
            if along.lo.is_nan() || along.hi.is_nan() || foot[2].lo.is_nan() {
                return false;
            }
            if s0 > s1 {
                continue; // on (or over the edge of) a foothold all stretch long
            }
            let Ok(terrain) = self.strips[k].max_over(s0, s1) else {
                return false;
            };
            let clearance = foot[2].lo - terrain;
            if short_of(clearance, margin) {
                return false;
            }
            bounds.min_swing_clearance_m = bounds.min_swing_clearance_m.min(clearance);
        }
        // Every part of every leg.
        for (i, foot) in feet.iter().enumerate() {
            match self.leg_clearance_bound(i, foot, &body, &rotation, margin) {
                Some(clearance) => {
                    bounds.min_leg_clearance_m = bounds.min_leg_clearance_m.min(clearance)
                }
                None => return false,
            }
        }
        true
    }

    /// The body position, its rotation, the feet (ground frame) and each leg's screws at `time`
    /// within segment `k`: enclosures over an interval ([`Jet`]), or values and rates at an
    /// instant ([`Dual`]).
    #[allow(clippy::type_complexity)]
    fn pose<T: Scalar>(
        &self,
        k: usize,
        time: T,
    ) -> ([T; 3], [[T; 3]; 3], [[T; 3]; 6], [[T; 3]; 6]) {
        use std::f64::consts::PI;
        // Eq. (23) within the segment, eq. (24) over the step: w = (1 - cos(pi t / T)) / 2.
        let weight = |t: T, period_s: f64| t.scale(PI / period_s).sin_cos().1.affine(0.5, -0.5);
        let w = weight(
            time.offset(-self.segment_start_s[k]),
            self.trajectory.durations_s[k],
        );
        let w_step = weight(time, self.total_s);
        let (a, b) = (
            &self.trajectory.configurations[k],
            &self.trajectory.configurations[k + 1],
        );
        let mix = |p: &Vector3<f64>, q: &Vector3<f64>| -> [T; 3] {
            [0, 1, 2].map(|r| w.affine(p[r], q[r] - p[r]))
        };
        let body = mix(&a.body_m, &b.body_m);
        // The angles moved by eq. (24).
        let rotation = YawPitchRoll::rotation_of(
            self.angle_moves
                .map(|(start, change)| w_step.affine(start, change).sin_cos()),
        );
        let feet: [[T; 3]; 6] = std::array::from_fn(|i| mix(&a.feet_m[i], &b.feet_m[i]));
        let screws = std::array::from_fn(|i| {
            let relative: [T; 3] = std::array::from_fn(|r| feet[i][r] - body[r]);
            // Body frame (R^T), then the leg frame.
            let foot_body: [T; 3] = std::array::from_fn(|r| {
                rotation[0][r] * relative[0]
                    + rotation[1][r] * relative[1]
                    + rotation[2][r] * relative[2]
            });
            let (h, ht) = (&self.hip_position[i], &self.hip_rotation_t[i]);
            let from_hip: [T; 3] = std::array::from_fn(|c| foot_body[c].offset(-h[c]));
            let foot_leg: [T; 3] = std::array::from_fn(|r| {
                from_hip[0].scale(ht[(r, 0)])
                    + from_hip[1].scale(ht[(r, 1)])
                    + from_hip[2].scale(ht[(r, 2)])
            });
            self.model.leg.screw_lengths(foot_leg)
        });
        (body, rotation, feet, screws)
    }
}
