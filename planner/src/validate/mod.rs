//! Validation of a step before it is published: the trajectories sampled every millisecond and
//! every sampled configuration checked, not only the featured ones (section 4.3 admits small
//! violations between them): screw lengths within their true bounds through the inverse
//! kinematics, screw speeds and accelerations within the drives' limits, the stability margin,
//! and clearance of the swing feet and of every part of every leg (the shin and both UPS screws)
//! above the mapped terrain.

use hexapod_model::{KinematicsError, LegId, LegPart, RobotModel, Screws, YawPitchRoll};
use nalgebra::{Matrix3, Vector3};
use thiserror::Error;

mod bounds;
mod leg;
mod samples;
mod strip;

use leg::LegReach;
use samples::{Carry, Chunk};
use strip::FootStrip;

use crate::map::TerrainMap;
use crate::profile::TerrainProfile;
use hexapod_model::geometry::triangle_edges;
use hexapod_model::interval::{Dual, Interval, Jet, Scalar};
use hexapod_model::trajectory::{angle_change, StepTrajectory};

/// What validation checks against.
#[derive(Debug, Clone, PartialEq)]
pub struct ValidationSettings {
    pub dt_s: f64,
    /// D_stab, held at every sample. The program plans its featured configurations with the
    /// execution margin on top, so that interpolating between them keeps D_stab itself.
    pub stability_margin_m: f64,
    /// Radius of the foot tip (its cells must lie below the swing foot).
    pub foot_radius_m: f64,
    /// Points checked along each part of a leg (the shin, the screws) are this close together.
    pub part_spacing_m: f64,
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
    #[error("t = {t_s:.3} s: leg {leg} {part} {depth:.4} m into the mapped terrain at ({x_m:.3}, {y_m:.3})", depth = -.clearance_m)]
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
    /// Of every part of every leg, less its radius. A lower bound: points above all terrain
    /// near the leg are not looked up.
    pub min_leg_clearance_m: f64,
}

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
    legs: LegReach,
    /// A lower bound on the clearance of every part of a leg over the whole step, where it is
    /// positive: that leg needs no check sample by sample.
    leg_clear_all_step: [Option<f64>; 6],
    required_margin_m: f64,
    total_s: f64,
    /// When each segment starts, summed as [`StepTrajectory::sample`] sums them.
    segment_start_s: [f64; 3],
    /// Start and change of yaw (the short way round), pitch and roll over the step.
    angle_moves: [(f64, f64); 3],
}

/// Samples a stretch certified by bounds spans at first, and the fewest it is split down to:
/// a stretch that its bounds do not clear at that size is checked sample by sample.
const STRETCH_SAMPLES: usize = 256;
const MIN_STRETCH_SAMPLES: usize = 24;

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
            min_leg_clearance_m: f64::INFINITY,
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
            legs: LegReach::new(trajectory, model, map),
            leg_clear_all_step: [None; 6],
            required_margin_m: settings.stability_margin_m,
            total_s: trajectory.duration_s(),
            segment_start_s,
            angle_moves: [
                (start.yaw_rad, angle_change(start.yaw_rad, end.yaw_rad)),
                (start.pitch_rad, end.pitch_rad - start.pitch_rad),
                (start.roll_rad, end.roll_rad - start.roll_rad),
            ],
        };
        prepared.leg_clear_all_step = std::array::from_fn(|i| prepared.leg_bound_over_step(i));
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
}
