//! The sample checks: each 1 ms sample computed and checked, in chunks whose screws are
//! computed as columns; the reference the bounds are held to, and where the bounds do not clear.

use super::leg::LegCheckError;
use super::*;
use hexapod_model::CONTACT_TOLERANCE_M;

/// The screws and rates of the sample before a chunk.
pub(super) type Carry = Option<(Screws, Option<Screws>)>;

/// One chunk of samples with their screws (columns per leg and screw).
pub(super) struct Chunk {
    pub(super) samples: Vec<hexapod_model::trajectory::Sample>,
    pub(super) rotations: Vec<Matrix3<f64>>,
    pub(super) screws: Vec<[[f64; CHUNK]; 3]>,
}

impl Prepared<'_> {
    /// Sample the chunk and compute its screws as columns.
    pub(super) fn fill(&self, chunk: &mut Chunk, start: usize, len: usize) {
        let dt = self.settings.dt_s;
        chunk.samples.clear();
        chunk.rotations.clear();
        for k in start..start + len {
            let sample = self.trajectory.sample((k as f64 * dt).min(self.total_s));
            chunk.rotations.push(sample.orientation.rotation());
            chunk.samples.push(sample);
        }
        let mut columns = [[0.0f64; CHUNK]; 3];
        for i in 0..6 {
            for (c, (sample, rotation)) in chunk.samples.iter().zip(&chunk.rotations).enumerate() {
                let foot_body = rotation.transpose() * (sample.feet_m[i] - sample.body_m);
                let foot_leg = self.hip_rotation_t[i] * (foot_body - self.hip_position[i]);
                columns[0][c] = foot_leg.x;
                columns[1][c] = foot_leg.y;
                columns[2][c] = foot_leg.z;
            }
            let [l1, l2, l3] = &mut chunk.screws[i];
            self.model.leg.inverse_columns(
                &columns[0][..len],
                &columns[1][..len],
                &columns[2][..len],
                [&mut l1[..len], &mut l2[..len], &mut l3[..len]],
            );
        }
    }

    /// The checks as columns: true when every sample of the chunk passes (the report's figures
    /// updated), false when any fails (the report is then not to be used).
    pub(super) fn chunk_passes(
        &self,
        chunk: &Chunk,
        before: Carry,
        report: &mut ValidationReport,
    ) -> bool {
        let len = chunk.samples.len();
        let model = self.model;
        let dt = self.settings.dt_s;
        let (v_max, a_max) = (model.screw_max_speed_m_s, model.screw_max_accel_m_s2);
        let inv_dt = 1.0 / dt;
        let mut ok = true;
        for i in 0..6 {
            for k in 0..3 {
                let column = &chunk.screws[i][k][..len];
                let (lo, hi) = (model.leg.screw_min_m[k], model.leg.screw_max_m[k]);
                // Four independent accumulators, so the reductions do not wait on each other;
                // NaN is flagged on its own (the comparisons below let it through).
                let mut slack = [f64::INFINITY; 4];
                let mut nan = false;
                for (j, &s) in column.iter().enumerate() {
                    let (a, b) = (s - lo, hi - s);
                    let v = if a < b { a } else { b };
                    let m = &mut slack[j % 4];
                    if v < *m {
                        *m = v;
                    }
                    nan |= s.is_nan();
                }
                let slack = slack
                    .iter()
                    .fold(f64::INFINITY, |a, &b| if b < a { b } else { a });
                ok &= !nan && slack >= 0.0;
                report.min_screw_slack_m = report.min_screw_slack_m.min(slack);
                // Rates, continuing from the sample before the chunk.
                let (prev, prev_rate) = match before {
                    Some((s, r)) => (Some(s[i][k]), r.map(|r| r[i][k])),
                    None => (None, None),
                };
                let mut rates = [0.0f64; CHUNK + 1];
                let (first, start) = match prev {
                    Some(p) => {
                        rates[0] = (column[0] - p) * inv_dt;
                        (prev_rate, 0)
                    }
                    None => (None, 1),
                };
                for j in 1..len {
                    rates[j] = (column[j] - column[j - 1]) * inv_dt;
                }
                let rates = &rates[start..len];
                let mut speed = [0.0f64; 4];
                let mut accel = [0.0f64; 4];
                for (j, r) in rates.iter().enumerate() {
                    let v = r.abs();
                    if v > speed[j % 4] {
                        speed[j % 4] = v;
                    }
                    let before = if j == 0 { first } else { Some(rates[j - 1]) };
                    if let Some(b) = before {
                        let a = ((r - b) * inv_dt).abs();
                        if a > accel[j % 4] {
                            accel[j % 4] = a;
                        }
                    }
                }
                let speed_max = speed.iter().fold(0.0f64, |a, &b| if b > a { b } else { a });
                let accel_max = accel.iter().fold(0.0f64, |a, &b| if b > a { b } else { a });
                // A NaN rate can only come from a NaN screw, flagged above.
                ok &= speed_max <= v_max && accel_max <= a_max;
                report.max_screw_speed_m_s = report.max_screw_speed_m_s.max(speed_max);
            }
        }
        for (sample, rotation) in chunk.samples.iter().zip(&chunk.rotations) {
            let t_s = sample.t_s;
            if t_s > 0.0 && t_s < self.total_s {
                let margin = self.stability_margin(sample, rotation);
                report.min_stability_margin_m = report.min_stability_margin_m.min(margin);
                ok &= margin >= self.required_margin_m;
            }
            for (k, (leg, profile)) in self.swing.iter().enumerate() {
                match self.swing_clearance(sample, *leg, profile, k) {
                    Some(Ok(c)) => {
                        report.min_swing_clearance_m = report.min_swing_clearance_m.min(c);
                        ok &= c >= 0.0;
                    }
                    Some(Err(_)) => ok = false,
                    None => {}
                }
            }
            for i in 0..6 {
                match self.leg_clearance(sample, rotation, i) {
                    Ok(least) => {
                        report.min_leg_clearance_m =
                            report.min_leg_clearance_m.min(least.clearance_m);
                        ok &= least.clearance_m >= -CONTACT_TOLERANCE_M;
                    }
                    Err(_) => ok = false,
                }
            }
        }
        ok
    }

    fn stability_margin(
        &self,
        sample: &hexapod_model::trajectory::Sample,
        rotation: &Matrix3<f64>,
    ) -> f64 {
        let cog = sample.body_m + rotation * self.model.body.cog_offset_m;
        self.edges
            .iter()
            .map(|(n, a)| n.x * (cog.x - a.x) + n.y * (cog.y - a.y))
            .fold(f64::INFINITY, f64::min)
    }

    /// Clearance of a swing foot over the mapped terrain; `None` where it stands on (or over
    /// the edge of) a foothold, `Err` with the unknown cell.
    fn swing_clearance(
        &self,
        sample: &hexapod_model::trajectory::Sample,
        leg: LegId,
        profile: &TerrainProfile,
        k: usize,
    ) -> Option<Result<f64, (f64, f64)>> {
        let foot = sample.feet_m[leg.index()];
        let s = profile.along_m(&foot);
        let r = self.settings.foot_radius_m;
        if s < r || s > profile.length_m - r {
            return None;
        }
        Some(self.strips[k].at(s).map(|terrain| foot.z - terrain))
    }

    /// Every check sample by sample, in time order: the first failure.
    pub(super) fn check_each(
        &self,
        chunk: &Chunk,
        before: Carry,
        report: &mut ValidationReport,
    ) -> Result<(), ValidationError> {
        let model = self.model;
        let dt = self.settings.dt_s;
        let (mut previous, mut previous_rate) = match before {
            Some((s, r)) => (Some(s), r),
            None => (None, None),
        };
        for (c, (sample, rotation)) in chunk.samples.iter().zip(&chunk.rotations).enumerate() {
            let t_s = sample.t_s;
            let screws: [[f64; 3]; 6] =
                std::array::from_fn(|i| [0, 1, 2].map(|k| chunk.screws[i][k][c]));
            for (i, s) in screws.iter().enumerate() {
                let leg = LegId::from_index(i).number();
                if !s.iter().all(|v| v.is_finite()) {
                    return Err(ValidationError::Kinematics {
                        t_s,
                        leg,
                        reason: "singular or non-finite leg position".into(),
                    });
                }
                for (k, &length_m) in s.iter().enumerate() {
                    let (min_m, max_m) = (model.leg.screw_min_m[k], model.leg.screw_max_m[k]);
                    if short_of(length_m, min_m) || short_of(max_m, length_m) {
                        return Err(ValidationError::ScrewBounds {
                            t_s,
                            leg,
                            screw: k + 1,
                            length_m,
                            min_m,
                            max_m,
                        });
                    }
                }
            }
            if let Some(prev) = previous {
                let rate: [[f64; 3]; 6] =
                    std::array::from_fn(|i| [0, 1, 2].map(|k| (screws[i][k] - prev[i][k]) / dt));
                for i in 0..6 {
                    for k in 0..3 {
                        let speed = rate[i][k].abs();
                        let accel =
                            previous_rate.map_or(0.0, |p| ((rate[i][k] - p[i][k]) / dt).abs());
                        let (what, value, limit) = if speed > model.screw_max_speed_m_s {
                            ("speed", speed, model.screw_max_speed_m_s)
                        } else if accel > model.screw_max_accel_m_s2 {
                            ("acceleration", accel, model.screw_max_accel_m_s2)
                        } else {
                            continue;
                        };
                        return Err(ValidationError::ScrewRate {
                            t_s,
                            leg: LegId::from_index(i).number(),
                            screw: k + 1,
                            what,
                            value,
                            limit,
                        });
                    }
                }
                previous_rate = Some(rate);
            }
            previous = Some(screws);
            if t_s > 0.0 && t_s < self.total_s {
                let margin = self.stability_margin(sample, rotation);
                if short_of(margin, self.required_margin_m) {
                    return Err(ValidationError::Stability {
                        t_s,
                        margin_m: margin,
                        required_m: self.settings.stability_margin_m,
                    });
                }
            }
            for (k, (leg, profile)) in self.swing.iter().enumerate() {
                let leg_number = leg.number();
                let foot = sample.feet_m[leg.index()];
                match self.swing_clearance(sample, *leg, profile, k) {
                    Some(Ok(clearance)) if short_of(clearance, 0.0) => {
                        return Err(ValidationError::Collision {
                            t_s,
                            leg: leg_number,
                            part: "foot",
                            clearance_m: clearance,
                            x_m: foot.x,
                            y_m: foot.y,
                        })
                    }
                    Some(Err((x_m, y_m))) => {
                        return Err(ValidationError::UnknownTerrain {
                            t_s,
                            leg: leg_number,
                            part: "foot",
                            x_m,
                            y_m,
                        })
                    }
                    _ => {}
                }
            }
            for i in 0..6 {
                let leg = LegId::from_index(i).number();
                match self.leg_clearance(sample, rotation, i) {
                    Ok(least) if short_of(least.clearance_m, -CONTACT_TOLERANCE_M) => {
                        return Err(ValidationError::Collision {
                            t_s,
                            leg,
                            part: least.part,
                            clearance_m: least.clearance_m,
                            x_m: least.at_m.x,
                            y_m: least.at_m.y,
                        })
                    }
                    Ok(_) => {}
                    Err(LegCheckError::Unknown { part, x_m, y_m }) => {
                        return Err(ValidationError::UnknownTerrain {
                            t_s,
                            leg,
                            part,
                            x_m,
                            y_m,
                        })
                    }
                    Err(LegCheckError::Kinematics(reason)) => {
                        return Err(ValidationError::Kinematics { t_s, leg, reason })
                    }
                }
            }
        }
        // The columns flagged a failure the samples do not show: only the figures differ
        // (a NaN that the sample checks treat the same way), so the chunk passes.
        let _ = report;
        Ok(())
    }
}
