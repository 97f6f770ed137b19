//! Validation of a step before it is published: the trajectories sampled every millisecond and
//! every sampled configuration checked, not only the featured ones (section 4.3 admits small
//! violations between them): screw lengths within their true bounds through the inverse
//! kinematics, screw speeds and accelerations within the drives' limits, the stability margin,
//! and clearance of the swing feet and of every shin above the mapped terrain.

use hexapod_model::{LegId, RobotModel, Screws, YawPitchRoll};
use nalgebra::{Matrix3, Vector3};
use thiserror::Error;

use crate::map::TerrainMap;
use crate::profile::TerrainProfile;
use hexapod_model::geometry::triangle_edges;
use hexapod_model::interval::{Dual, Interval, Jet, Scalar};
use hexapod_model::trajectory::{angle_change, StepTrajectory};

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
    /// Samples checked: every one of the step.
    pub samples: usize,
    /// Of those, the ones computed and checked one by one (the rest passed through bounds).
    pub samples_computed: usize,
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

    fn bin(&self, s: f64) -> usize {
        ((s / self.bin_m).floor().max(0.0) as usize).min(self.max_height_m.len() - 1)
    }

    fn at(&self, s: f64) -> Result<f64, (f64, f64)> {
        self.max_height_m[self.bin(s)]
    }

    /// The highest of [`Self::at`] over `s0 <= s <= s1`.
    fn max_over(&self, s0: f64, s1: f64) -> Result<f64, (f64, f64)> {
        self.max_height_m[self.bin(s0)..=self.bin(s1)]
            .iter()
            .try_fold(f64::NEG_INFINITY, |a, h| h.map(|h| a.max(h)))
    }
}

/// The screws and rates of the sample before a chunk.
type Carry = Option<(Screws, Option<Screws>)>;

/// `value >= bound` failed, NaN included.
fn short_of(value: f64, bound: f64) -> bool {
    value.is_nan() || value < bound
}

/// `value <= limit` failed, NaN included.
fn over(value: f64, limit: f64) -> bool {
    value.is_nan() || value > limit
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
    /// When each segment starts, summed as [`StepTrajectory::sample`] sums them.
    segment_start_s: [f64; 3],
    /// Start and change of yaw (the short way round), pitch and roll over the step.
    angle_moves: [(f64, f64); 3],
}

/// One chunk of samples with their screws (columns per leg and screw).
struct Chunk {
    samples: Vec<hexapod_model::trajectory::Sample>,
    rotations: Vec<Matrix3<f64>>,
    screws: Vec<[[f64; CHUNK]; 3]>,
}

/// Samples a stretch certified by bounds spans at first, and the fewest it is split down to:
/// a stretch that its bounds do not clear at that size is checked sample by sample.
const STRETCH_SAMPLES: usize = 256;
const MIN_STRETCH_SAMPLES: usize = 24;

/// What a bound must clear each limit by: the bounds hold the trajectory computed in real
/// numbers, the samples are computed in floating point, and the two differ by rounding (about
/// 1e-15 m).
const ROUNDING_MARGIN: f64 = 1e-9;

/// How far the screws' lengths and rates at a stretch's middle, computed in floating point
/// ([`Dual`], a few dozen operations on numbers below ten), may be from the real ones: far more
/// than their rounding error (about 1e-15).
const MIDDLE_SLACK: f64 = 1e-12;

/// Sample `trajectory` every `settings.dt_s` and check every configuration. `swing` are the
/// swing legs with their terrain profiles; the other legs stand. The swing feet move in their
/// advancing planes (the program constrains them to), so the terrain under them is read from
/// each plane's strip of the map.
///
/// Every sample is checked, most of them through bounds: over a stretch of samples, interval
/// enclosures of every checked quantity (and of the screws' first and second time derivatives,
/// which bound their finite-difference speeds and accelerations by the mean value theorem)
/// that clear every limit pass every sample in it. A stretch whose bounds do not clear is split
/// in two, down to a few samples, which are checked one by one. So the result is the same as
/// [`validate_every_sample`]'s: the same first failure, in time order; a passing plan's figures
/// are bounds (the true least slack, margin and clearances are at least those reported, the true
/// highest speed at most).
pub fn validate(
    trajectory: &StepTrajectory,
    swing: &[(LegId, &TerrainProfile)],
    model: &RobotModel,
    map: &TerrainMap,
    settings: &ValidationSettings,
) -> Result<ValidationReport, ValidationError> {
    let prepared = Prepared::new(trajectory, swing, model, map, settings);
    let n = prepared.samples();
    let mut report = ValidationReport::empty(n);
    // The last samples (the final one clamped to the step's end, a shorter interval than the
    // rest) go one by one. Stretches overlap by a sample, so that every triple of consecutive
    // samples (an acceleration) lies within one.
    let tail = n.saturating_sub(MIN_STRETCH_SAMPLES);
    let mut first = 0;
    while tail > first + 1 {
        let last = (first + STRETCH_SAMPLES).min(tail);
        prepared.certify_or_split(first, last, &mut report)?;
        first = last - 1;
    }
    prepared.check_range(first, n - 1, &mut report)?;
    Ok(report)
}

/// [`validate`] by computing and checking every sample, the reference it is tested against.
/// Its figures are the samples' own.
pub fn validate_every_sample(
    trajectory: &StepTrajectory,
    swing: &[(LegId, &TerrainProfile)],
    model: &RobotModel,
    map: &TerrainMap,
    settings: &ValidationSettings,
) -> Result<ValidationReport, ValidationError> {
    let prepared = Prepared::new(trajectory, swing, model, map, settings);
    let n = prepared.samples();
    let mut report = ValidationReport::empty(n);
    prepared.check_range(0, n - 1, &mut report)?;
    Ok(report)
}

impl ValidationReport {
    fn empty(samples: usize) -> Self {
        Self {
            samples,
            samples_computed: 0,
            min_stability_margin_m: f64::INFINITY,
            min_screw_slack_m: f64::INFINITY,
            max_screw_speed_m_s: 0.0,
            min_swing_clearance_m: f64::INFINITY,
            min_shin_clearance_m: f64::INFINITY,
        }
    }
}

impl<'a> Prepared<'a> {
    fn new(
        trajectory: &'a StepTrajectory,
        swing: &'a [(LegId, &'a TerrainProfile)],
        model: &'a RobotModel,
        map: &'a TerrainMap,
        settings: &'a ValidationSettings,
    ) -> Self {
        let stance: Vec<LegId> = LegId::all()
            .filter(|l| swing.iter().all(|(s, _)| s != l))
            .collect();
        let stance_corners =
            [0, 1, 2].map(|k| trajectory.configurations[0].feet_m[stance[k].index()]);
        let shin_reach = settings
            .shin_check_distances_m
            .iter()
            .fold(0.0f64, |a, d| a.max(*d));
        let (start, end) = (&trajectory.start_orientation, &trajectory.end_orientation);
        let mut segment_start_s = [0.0; 3];
        for k in 1..3 {
            segment_start_s[k] = segment_start_s[k - 1] + trajectory.durations_s[k - 1];
        }
        let mut prepared = Prepared {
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
            segment_start_s,
            angle_moves: [
                (start.yaw_rad, angle_change(start.yaw_rad, end.yaw_rad)),
                (start.pitch_rad, end.pitch_rad - start.pitch_rad),
                (start.roll_rad, end.roll_rad - start.roll_rad),
            ],
        };
        prepared.shin_clear_all_step = std::array::from_fn(|i| prepared.shin_bound_over_step(i));
        prepared
    }

    /// How many samples the step has: every `dt_s` from 0, the end included.
    fn samples(&self) -> usize {
        (self.total_s / self.settings.dt_s).ceil() as usize + 1
    }

    /// Certify samples `first..=last` by bounds, or split them in two (overlapping by a sample)
    /// and try each, in time order; a stretch too short to split is checked sample by sample.
    fn certify_or_split(
        &self,
        first: usize,
        last: usize,
        report: &mut ValidationReport,
    ) -> Result<(), ValidationError> {
        if last - first < MIN_STRETCH_SAMPLES {
            return self.check_range(first, last, report);
        }
        if self.certify(first, last, report) {
            return Ok(());
        }
        let middle = (first + last) / 2;
        self.certify_or_split(first, middle, report)?;
        self.certify_or_split(middle - 1, last, report)
    }

    /// Check samples `from..=to` one by one (rates from `from + 1`, accelerations from
    /// `from + 2`), in chunks checked as columns; a chunk with any failure is checked again
    /// sample by sample to find the first.
    fn check_range(
        &self,
        from: usize,
        to: usize,
        report: &mut ValidationReport,
    ) -> Result<(), ValidationError> {
        let dt = self.settings.dt_s;
        let mut chunk = Chunk {
            samples: Vec::with_capacity(CHUNK),
            rotations: Vec::with_capacity(CHUNK),
            screws: vec![[[0.0; CHUNK]; 3]; 6],
        };
        // The screws and rates of the sample before the chunk.
        let mut before: Carry = None;
        for chunk_start in (from..=to).step_by(CHUNK) {
            let len = CHUNK.min(to + 1 - chunk_start);
            self.fill(&mut chunk, chunk_start, len);
            let mut fast = *report;
            if !self.chunk_passes(&chunk, before, &mut fast) {
                // Find and report the first failure.
                self.check_each(&chunk, before, report)?;
            }
            *report = fast;
            report.samples_computed += len;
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
        Ok(())
    }

    /// Whether bounds over samples `first..=last` (none of them the clamped final sample) pass
    /// every check; if so their figures are merged into `report`. The stretch is cut at the
    /// segment ends, where the time law changes: each piece is bounded on its own.
    fn certify(&self, first: usize, last: usize, report: &mut ValidationReport) -> bool {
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
        // Shins.
        for (i, foot) in feet.iter().enumerate() {
            if let Some(bound) = self.shin_clear_all_step[i] {
                bounds.min_shin_clearance_m = bounds.min_shin_clearance_m.min(bound);
                continue;
            }
            let h = &self.hip_position[i];
            let axis: [Interval; 3] = std::array::from_fn(|r| {
                body[r]
                    + rotation[r][0].scale(h.x)
                    + rotation[r][1].scale(h.y)
                    + rotation[r][2].scale(h.z)
                    - foot[r]
            });
            let inverse_length = (axis[0].square() + axis[1].square() + axis[2].square())
                .sqrt()
                .recip();
            for &d in &self.settings.shin_check_distances_m {
                let p: [Interval; 3] =
                    std::array::from_fn(|r| foot[r] + (axis[r] * inverse_length).scale(d));
                if !p.iter().all(|c| c.lo.is_finite() && c.hi.is_finite()) {
                    return false;
                }
                let clearance = match self.shin_ceiling[i] {
                    Some(ceiling) if p[2].lo >= ceiling => p[2].lo - ceiling,
                    _ => match self
                        .map
                        .max_height_in_box(p[0].lo, p[1].lo, p[0].hi, p[1].hi, 16)
                    {
                        Ok(terrain) => p[2].lo - terrain,
                        Err(_) => return false,
                    },
                };
                if short_of(clearance, margin) {
                    return false;
                }
                bounds.min_shin_clearance_m = bounds.min_shin_clearance_m.min(clearance);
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
        sample: &hexapod_model::trajectory::Sample,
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
