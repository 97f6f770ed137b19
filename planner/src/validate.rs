//! Validation of a step before it is published: the trajectories sampled every millisecond and
//! every sampled configuration checked, not only the featured ones (section 4.3 admits small
//! violations between them): screw lengths within their true bounds through the inverse
//! kinematics, screw speeds and accelerations within the drives' limits, the stability margin,
//! and clearance of the swing feet and of every shin above the mapped terrain.

use hexapod_model::{LegId, RobotModel};
use nalgebra::{Matrix3, Vector3};
use thiserror::Error;

use crate::map::TerrainMap;
use crate::profile::TerrainProfile;
use crate::program::constraints::triangle_edges;
use crate::trajectory::StepTrajectory;

/// What validation checks against.
#[derive(Debug, Clone, PartialEq)]
pub struct ValidationSettings {
    pub dt_s: f64,
    /// D_stab, less `stability_tolerance_m` (orientation interpolation moves the COG slightly
    /// between the featured configurations).
    pub stability_margin_m: f64,
    pub stability_tolerance_m: f64,
    /// Radius of the foot tip (its cells must lie below the swing foot).
    pub foot_radius_m: f64,
    /// Distances along each shin from the foot tip towards the hip that must clear the terrain.
    pub shin_check_distances_m: Vec<f64>,
}

/// Why a plan failed validation (the first failure met, in time order).
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ValidationError {
    #[error("t = {t_s:.3} s: leg {leg} has no inverse kinematics ({reason})")]
    Kinematics { t_s: f64, leg: u8, reason: String },
    #[error(
        "t = {t_s:.3} s: leg {leg} screw L{screw} = {length_m:.4} m outside [{min_m}, {max_m}]"
    )]
    ScrewBounds {
        t_s: f64,
        leg: u8,
        screw: usize,
        length_m: f64,
        min_m: f64,
        max_m: f64,
    },
    #[error("t = {t_s:.3} s: leg {leg} screw L{screw} {what} {value:.4} over the limit {limit}")]
    ScrewRate {
        t_s: f64,
        leg: u8,
        screw: usize,
        what: &'static str,
        value: f64,
        limit: f64,
    },
    #[error("t = {t_s:.3} s: stability margin {margin_m:.4} m below {required_m:.4} m")]
    Stability {
        t_s: f64,
        margin_m: f64,
        required_m: f64,
    },
    #[error("t = {t_s:.3} s: leg {leg} {part} {clearance_m:.4} m below the mapped terrain at ({x_m:.3}, {y_m:.3})")]
    Collision {
        t_s: f64,
        leg: u8,
        part: &'static str,
        clearance_m: f64,
        x_m: f64,
        y_m: f64,
    },
    #[error("t = {t_s:.3} s: leg {leg} {part} over unknown terrain at ({x_m:.3}, {y_m:.3})")]
    UnknownTerrain {
        t_s: f64,
        leg: u8,
        part: &'static str,
        x_m: f64,
        y_m: f64,
    },
}

/// Figures of a valid plan.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ValidationReport {
    pub samples: usize,
    pub min_stability_margin_m: f64,
    /// Smallest distance of any screw from its bounds.
    pub min_screw_slack_m: f64,
    pub max_screw_speed_m_s: f64,
    pub min_swing_clearance_m: f64,
    /// A lower bound: shin points above all terrain near the leg are not looked up.
    pub min_shin_clearance_m: f64,
}

/// The terrain under a swing foot along its advancing plane, binned: the highest mapped cell
/// within the foot's radius of any point of each bin (`None`: unknown there).
struct FootStrip {
    bin_m: f64,
    max_height_m: Vec<Result<f64, (f64, f64)>>,
}

impl FootStrip {
    fn new(map: &TerrainMap, profile: &TerrainProfile, foot_radius_m: f64) -> Self {
        let bin_m = map.cell_m() / 2.0;
        let bins = (profile.length_m / bin_m).ceil() as usize + 1;
        let max_height_m = (0..bins)
            .map(|k| {
                let p = profile.start_m + profile.direction * ((k as f64 + 0.5) * bin_m);
                map.max_height_in_disc(p.x, p.y, foot_radius_m + bin_m / 2.0)
            })
            .collect();
        Self {
            bin_m,
            max_height_m,
        }
    }

    fn at(&self, s: f64) -> Result<f64, (f64, f64)> {
        let k = ((s / self.bin_m).floor().max(0.0) as usize).min(self.max_height_m.len() - 1);
        self.max_height_m[k]
    }
}

/// Screw lengths or rates of the six legs.
type Screws = [[f64; 3]; 6];
/// The screws and rates of the sample before a chunk.
type Carry = Option<(Screws, Option<Screws>)>;

/// `value >= bound` failed, NaN included.
fn short_of(value: f64, bound: f64) -> bool {
    value.is_nan() || value < bound
}

/// Samples checked together: the inverse kinematics and the checks of a chunk run as columns.
const CHUNK: usize = 256;

/// What stays fixed over a step.
struct Prepared<'a> {
    trajectory: &'a StepTrajectory,
    swing: &'a [(LegId, &'a TerrainProfile)],
    model: &'a RobotModel,
    map: &'a TerrainMap,
    settings: &'a ValidationSettings,
    hip_rotation_t: [Matrix3<f64>; 6],
    hip_position: [Vector3<f64>; 6],
    edges: [(nalgebra::Vector2<f64>, nalgebra::Vector2<f64>); 3],
    strips: Vec<FootStrip>,
    shin_ceiling: [Option<f64>; 6],
    /// A lower bound on the clearance of every shin point of a leg over the whole step, where
    /// it is positive: that leg's shins need no check sample by sample.
    shin_clear_all_step: [Option<f64>; 6],
    required_margin_m: f64,
    total_s: f64,
}

/// One chunk of samples with their screws (columns per leg and screw).
struct Chunk {
    samples: Vec<crate::trajectory::Sample>,
    rotations: Vec<Matrix3<f64>>,
    screws: Vec<[[f64; CHUNK]; 3]>,
}

/// Sample `trajectory` every `settings.dt_s` and check every configuration. `swing` are the
/// swing legs with their terrain profiles; the other legs stand. The swing feet move in their
/// advancing planes (the program constrains them to), so the terrain under them is read from
/// each plane's strip of the map. Failures are reported in time order: each chunk of samples is
/// checked as columns, and a chunk with any failure is checked again sample by sample to find
/// the first.
pub fn validate(
    trajectory: &StepTrajectory,
    swing: &[(LegId, &TerrainProfile)],
    model: &RobotModel,
    map: &TerrainMap,
    settings: &ValidationSettings,
) -> Result<ValidationReport, ValidationError> {
    let stance: Vec<LegId> = LegId::all()
        .filter(|l| swing.iter().all(|(s, _)| s != l))
        .collect();
    let stance_corners = [0, 1, 2].map(|k| trajectory.configurations[0].feet_m[stance[k].index()]);
    let shin_reach = settings
        .shin_check_distances_m
        .iter()
        .fold(0.0f64, |a, d| a.max(*d));
    let prepared = Prepared {
        trajectory,
        swing,
        model,
        map,
        settings,
        hip_rotation_t: std::array::from_fn(|i| {
            model.hip(LegId::from_index(i)).rotation().transpose()
        }),
        hip_position: std::array::from_fn(|i| model.hip(LegId::from_index(i)).position_m),
        edges: triangle_edges(&stance_corners),
        strips: swing
            .iter()
            .map(|(_, profile)| FootStrip::new(map, profile, settings.foot_radius_m))
            .collect(),
        // The highest terrain any shin point of a leg can be over during the step: a shin
        // point above it needs no lookup.
        shin_ceiling: std::array::from_fn(|i| {
            let feet = trajectory.configurations.map(|c| c.feet_m[i]);
            let centre = feet.iter().sum::<Vector3<f64>>() / 4.0;
            let radius = feet
                .iter()
                .map(|f| (f - centre).xy().norm())
                .fold(0.0f64, f64::max)
                + shin_reach;
            map.max_height_in_disc(centre.x, centre.y, radius).ok()
        }),
        shin_clear_all_step: [None; 6],
        required_margin_m: settings.stability_margin_m - settings.stability_tolerance_m,
        total_s: trajectory.duration_s(),
    };
    let mut prepared = prepared;
    prepared.shin_clear_all_step = std::array::from_fn(|i| prepared.shin_bound_over_step(i));
    let mut report = ValidationReport {
        samples: 0,
        min_stability_margin_m: f64::INFINITY,
        min_screw_slack_m: f64::INFINITY,
        max_screw_speed_m_s: 0.0,
        min_swing_clearance_m: f64::INFINITY,
        min_shin_clearance_m: f64::INFINITY,
    };
    let dt = settings.dt_s;
    let n_samples = (prepared.total_s / dt).ceil() as usize + 1;
    let mut chunk = Chunk {
        samples: Vec::with_capacity(CHUNK),
        rotations: Vec::with_capacity(CHUNK),
        screws: vec![[[0.0; CHUNK]; 3]; 6],
    };
    // The screws and rates of the sample before the chunk.
    let mut before: Carry = None;
    for chunk_start in (0..n_samples).step_by(CHUNK) {
        let len = CHUNK.min(n_samples - chunk_start);
        prepared.fill(&mut chunk, chunk_start, len);
        let mut fast = report;
        if !prepared.chunk_passes(&chunk, before, &mut fast) {
            // Find and report the first failure.
            prepared.check_each(&chunk, before, &mut report)?;
        }
        report = fast;
        report.samples += len;
        let last = len - 1;
        let screws_at =
            |c: usize| std::array::from_fn(|i| [0, 1, 2].map(|k| chunk.screws[i][k][c]));
        let rate = (len >= 2 || before.is_some()).then(|| {
            let prev: [[f64; 3]; 6] = if len >= 2 {
                screws_at(last - 1)
            } else {
                before.expect("checked").0
            };
            let now = screws_at(last);
            std::array::from_fn(|i| [0, 1, 2].map(|k| (now[i][k] - prev[i][k]) / dt))
        });
        before = Some((screws_at(last), rate));
    }
    Ok(report)
}

impl Prepared<'_> {
    /// Sample the chunk and compute its screws as columns.
    fn fill(&self, chunk: &mut Chunk, start: usize, len: usize) {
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
    fn chunk_passes(&self, chunk: &Chunk, before: Carry, report: &mut ValidationReport) -> bool {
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
            let n = self.settings.shin_check_distances_m.len();
            let mut clearances = [0.0f64; 8];
            for i in 0..6 {
                match self.shin_clearances(sample, rotation, i, &mut clearances[..n.min(8)]) {
                    Ok(()) => {
                        for &c in &clearances[..n.min(8)] {
                            report.min_shin_clearance_m = report.min_shin_clearance_m.min(c);
                            ok &= c >= 0.0;
                        }
                    }
                    Err(_) => ok = false,
                }
            }
        }
        ok
    }

    fn stability_margin(&self, sample: &crate::trajectory::Sample, rotation: &Matrix3<f64>) -> f64 {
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
        sample: &crate::trajectory::Sample,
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

    /// A lower bound on the height of leg `i`'s shin points above everything near it over the
    /// whole step, if positive. Feet and body move linearly between the featured
    /// configurations, so their heights are bounded by the configurations'; the hip is at most
    /// `|hip offset|` below the body; the hip-foot distance is at most the radius of the
    /// workspace ball (a sample beyond it fails the screw bounds anyway). So the shin axis rises
    /// at least `(hip_min - foot_max) / radius` per metre.
    fn shin_bound_over_step(&self, i: usize) -> Option<f64> {
        let ceiling = self.shin_ceiling[i]?;
        let c = &self.trajectory.configurations;
        let foot_z = c.map(|c| c.feet_m[i].z);
        let foot_min = foot_z.iter().fold(f64::INFINITY, |a, &b| a.min(b));
        let foot_max = foot_z.iter().fold(f64::NEG_INFINITY, |a, &b| a.max(b));
        let body_min = c.iter().map(|c| c.body_m.z).fold(f64::INFINITY, f64::min);
        let hip_min = body_min - self.hip_position[i].norm();
        let rise = (hip_min - foot_max) / self.model.workspace.ball_radius_m;
        let d_min = self
            .settings
            .shin_check_distances_m
            .iter()
            .fold(f64::INFINITY, |a, &b| a.min(b));
        let lowest = foot_min + d_min * rise;
        (rise >= 0.0 && lowest > ceiling).then_some(lowest - ceiling)
    }

    /// Clearances of the shin points of leg `i` (at the check distances along its shin) over
    /// the mapped terrain, each a lower bound where the point is above everything near the leg;
    /// `Err` with the first unknown cell.
    fn shin_clearances(
        &self,
        sample: &crate::trajectory::Sample,
        rotation: &Matrix3<f64>,
        i: usize,
        out: &mut [f64],
    ) -> Result<(), (f64, f64)> {
        if let Some(bound) = self.shin_clear_all_step[i] {
            out.fill(bound);
            return Ok(());
        }
        let foot = sample.feet_m[i];
        let hip = sample.body_m + rotation * self.hip_position[i];
        let axis = (hip - foot).normalize();
        for (o, &d) in out.iter_mut().zip(&self.settings.shin_check_distances_m) {
            let p = foot + axis * d;
            *o = match self.shin_ceiling[i] {
                Some(ceiling) if p.z >= ceiling => p.z - ceiling,
                _ => {
                    let terrain = self.map.height_at(p.x, p.y).ok_or((p.x, p.y))?;
                    p.z - terrain
                }
            };
        }
        Ok(())
    }

    /// Every check sample by sample, in time order: the first failure.
    fn check_each(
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
            let n = self.settings.shin_check_distances_m.len().min(8);
            let mut clearances = [0.0f64; 8];
            for i in 0..6 {
                let leg = LegId::from_index(i).number();
                if let Err((x_m, y_m)) =
                    self.shin_clearances(sample, rotation, i, &mut clearances[..n])
                {
                    return Err(ValidationError::UnknownTerrain {
                        t_s,
                        leg,
                        part: "shin",
                        x_m,
                        y_m,
                    });
                }
                if let Some(&clearance) = clearances[..n].iter().find(|c| short_of(**c, 0.0)) {
                    let foot = sample.feet_m[i];
                    return Err(ValidationError::Collision {
                        t_s,
                        leg,
                        part: "shin",
                        clearance_m: clearance,
                        x_m: foot.x,
                        y_m: foot.y,
                    });
                }
            }
        }
        // The columns flagged a failure the samples do not show: only the figures differ
        // (a NaN that the sample checks treat the same way), so the chunk passes.
        let _ = report;
        Ok(())
    }
}
