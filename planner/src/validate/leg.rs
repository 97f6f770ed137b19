//! The legs against the map: every part of every leg (the shin from its foot assembly up to the
//! hip, and both UPS screws from their universal joints to their spherical joints, each a
//! cylinder of the shin's radius) above the mapped terrain, as the simulator checks the true leg
//! against the true ground.

use hexapod_model::{CONTACT_TOLERANCE_M, FOOT_ASSEMBLY_M};

use super::*;

/// Where a leg's parts are least clear of the map at a sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct LegClearance {
    pub(super) clearance_m: f64,
    pub(super) part: &'static str,
    pub(super) at_m: Vector3<f64>,
}

/// Why a leg's clearance could not be found.
#[derive(Debug, Clone, PartialEq)]
pub(super) enum LegCheckError {
    /// A part over an unmapped cell.
    Unknown {
        part: &'static str,
        x_m: f64,
        y_m: f64,
    },
    /// No leg configuration for the foot position.
    Kinematics(String),
}

/// The fixed geometry the leg checks need, per leg.
pub(super) struct LegReach {
    /// The UPS screws' universal joints, body frame.
    pub(super) strut_anchors_body: [[Vector3<f64>; 2]; 6],
    /// How far a spherical joint lies from the shin's axis.
    pub(super) strut_joint_offset_m: [f64; 2],
    /// How far up the shin from the foot tip the spherical joints sit.
    pub(super) strut_joint_height_m: [f64; 2],
    /// The highest known terrain under any shin point of a leg during the step (`None`: none
    /// known). A part above it passes there without looking the map up: unseen ground (the
    /// camera looks ahead, and the screws and hips are high, often over cells it has not seen)
    /// is taken to be no higher than the highest seen near it. Below it, a part over an unknown
    /// cell fails.
    pub(super) shin_ceiling: [Option<f64>; 6],
    /// The same under any point of its screws.
    pub(super) strut_ceiling: [Option<f64>; 6],
}

impl LegReach {
    pub(super) fn new(trajectory: &StepTrajectory, model: &RobotModel, map: &TerrainMap) -> Self {
        let leg = &model.leg;
        let strut_anchors_body = std::array::from_fn(|i| {
            let hip = model.hip(LegId::from_index(i));
            leg.ups_hip_joints_m.map(|a| hip.leg_to_body(&a))
        });
        let anchor_reach = leg
            .ups_hip_joints_m
            .iter()
            .fold(0.0f64, |r, a| r.max(a.norm()));
        let hip_reach = model.workspace.ball_radius_m;
        let radius = model.shin_radius_m;
        // The highest terrain within a disc about the leg's feet that holds everything a part
        // can reach: the shin lies within the workspace ball of the foot, the screws also reach
        // their universal joints.
        let ceiling = |i: usize, reach: f64| {
            let feet = trajectory.configurations.map(|c| c.feet_m[i]);
            let centre = feet.iter().sum::<Vector3<f64>>() / 4.0;
            let spread = feet
                .iter()
                .map(|f| (f - centre).xy().norm())
                .fold(0.0f64, f64::max);
            map.max_known_height_in_disc(centre.x, centre.y, spread + reach + radius)
        };
        Self {
            strut_anchors_body,
            strut_joint_offset_m: leg.ups_shin_joints_m.map(|e| e.xy().norm()),
            strut_joint_height_m: leg.ups_shin_joints_m.map(|e| e.z),
            shin_ceiling: std::array::from_fn(|i| ceiling(i, hip_reach)),
            strut_ceiling: std::array::from_fn(|i| ceiling(i, hip_reach + anchor_reach)),
        }
    }
}

impl Prepared<'_> {
    /// A lower bound on the clearance of every part of leg `i` over the whole step, if
    /// positive. Feet and body move linearly between the featured configurations, so their
    /// heights are bounded by the configurations'; the hip is at most `|hip offset|` below the
    /// body and the screws' universal joints at most their distance from the body's centre;
    /// the hip-foot distance is at most the radius of the workspace ball (a sample beyond it
    /// fails the screw bounds anyway), so the shin rises at least `(hip_min - foot_max) /
    /// radius` per metre, and a spherical joint lies its height up the shin and its offset from
    /// the axis.
    pub(super) fn leg_bound_over_step(&self, i: usize) -> Option<f64> {
        let reach = &self.legs;
        let (shin_ceiling, strut_ceiling) = (reach.shin_ceiling[i]?, reach.strut_ceiling[i]?);
        let c = &self.trajectory.configurations;
        let foot_z = c.map(|c| c.feet_m[i].z);
        let foot_min = foot_z.iter().fold(f64::INFINITY, |a, &b| a.min(b));
        let foot_max = foot_z.iter().fold(f64::NEG_INFINITY, |a, &b| a.max(b));
        let body_min = c.iter().map(|c| c.body_m.z).fold(f64::INFINITY, f64::min);
        let hip_min = body_min - self.hip_position[i].norm();
        let rise = (hip_min - foot_max) / self.model.workspace.ball_radius_m;
        if rise < 0.0 {
            return None;
        }
        let radius = self.model.shin_radius_m;
        let shin = foot_min + FOOT_ASSEMBLY_M * rise - radius - shin_ceiling;
        let strut = (0..2)
            .map(|k| {
                let joint =
                    foot_min + reach.strut_joint_height_m[k] * rise - reach.strut_joint_offset_m[k];
                let anchor = body_min - reach.strut_anchors_body[i][k].norm();
                joint.min(anchor) - radius - strut_ceiling
            })
            .fold(f64::INFINITY, f64::min);
        let lowest = shin.min(strut);
        (lowest > 0.0).then_some(lowest)
    }

    /// Every joint centre of leg `i` at a sample, ground frame, in
    /// [`hexapod_model::LegGeometry::joint_points`]'s order.
    fn joints_ground(
        &self,
        sample: &hexapod_model::trajectory::Sample,
        rotation: &Matrix3<f64>,
        i: usize,
    ) -> Result<[Vector3<f64>; 6], KinematicsError> {
        let foot = sample.feet_m[i];
        let foot_body = rotation.transpose() * (foot - sample.body_m);
        let foot_leg = self.hip_rotation_t[i] * (foot_body - self.hip_position[i]);
        let [b2, b3] = self.model.leg.spherical_joints(&foot_leg)?;
        let hip = self.model.hip(LegId::from_index(i));
        let to_ground = |p: &Vector3<f64>| sample.body_m + rotation * hip.leg_to_body(p);
        let [a2, a3] = self.legs.strut_anchors_body[i].map(|a| sample.body_m + rotation * a);
        Ok([
            sample.body_m + rotation * self.hip_position[i],
            a2,
            a3,
            to_ground(&b2),
            to_ground(&b3),
            foot,
        ])
    }

    /// The least clearance of leg `i`'s parts over the mapped terrain at a sample (less their
    /// radius), each point's a lower bound where it is above everything near the leg.
    pub(super) fn leg_clearance(
        &self,
        sample: &hexapod_model::trajectory::Sample,
        rotation: &Matrix3<f64>,
        i: usize,
    ) -> Result<LegClearance, LegCheckError> {
        if let Some(bound) = self.leg_clear_all_step[i] {
            return Ok(LegClearance {
                clearance_m: bound,
                part: "shin",
                at_m: sample.feet_m[i],
            });
        }
        let joints = self
            .joints_ground(sample, rotation, i)
            .map_err(|e| LegCheckError::Kinematics(e.to_string()))?;
        let radius = self.model.shin_radius_m;
        let mut least = LegClearance {
            clearance_m: f64::INFINITY,
            part: "shin",
            at_m: sample.feet_m[i],
        };
        for (k, part) in LegPart::of_joints(&joints).iter().enumerate() {
            let ceiling = if k == 0 {
                self.legs.shin_ceiling[i]
            } else {
                self.legs.strut_ceiling[i]
            };
            for p in part.axis_points(self.settings.part_spacing_m) {
                let bottom = p.z - radius;
                let clearance = match ceiling {
                    Some(ceiling) if bottom >= ceiling => bottom - ceiling,
                    _ => {
                        let terrain =
                            self.map.height_at(p.x, p.y).ok_or(LegCheckError::Unknown {
                                part: part.name,
                                x_m: p.x,
                                y_m: p.y,
                            })?;
                        bottom - terrain
                    }
                };
                // NaN counts as the least.
                if clearance.is_nan() || clearance < least.clearance_m {
                    least = LegClearance {
                        clearance_m: clearance,
                        part: part.name,
                        at_m: p,
                    };
                }
            }
        }
        Ok(least)
    }

    /// Bounds on the clearance of leg `i`'s parts over a stretch, from enclosures of its foot,
    /// the body and its rotation there: `None` when some part's bound does not clear.
    pub(super) fn leg_clearance_bound(
        &self,
        i: usize,
        foot: &[Interval; 3],
        body: &[Interval; 3],
        rotation: &[[Interval; 3]; 3],
        margin: f64,
    ) -> Option<f64> {
        if let Some(bound) = self.leg_clear_all_step[i] {
            return Some(bound);
        }
        let to_ground = |v: &Vector3<f64>| -> [Interval; 3] {
            std::array::from_fn(|r| {
                body[r]
                    + rotation[r][0].scale(v.x)
                    + rotation[r][1].scale(v.y)
                    + rotation[r][2].scale(v.z)
            })
        };
        let hip = to_ground(&self.hip_position[i]);
        let axis: [Interval; 3] = std::array::from_fn(|r| hip[r] - foot[r]);
        let length = (axis[0].square() + axis[1].square() + axis[2].square()).sqrt();
        let unit: [Interval; 3] = std::array::from_fn(|r| axis[r] * length.recip());
        let radius = self.model.shin_radius_m;
        let spacing = self.settings.part_spacing_m;
        let reach = &self.legs;
        let mut least = f64::INFINITY;
        let mut clear = |p: &[Interval; 3], ceiling: Option<f64>| -> bool {
            if !p.iter().all(|c| c.lo.is_finite() && c.hi.is_finite()) {
                return false;
            }
            let bottom = p[2].lo - radius;
            let clearance = match ceiling {
                Some(ceiling) if bottom >= ceiling => bottom - ceiling,
                _ => match self
                    .map
                    .max_height_in_box(p[0].lo, p[1].lo, p[0].hi, p[1].hi, 16)
                {
                    Ok(terrain) => bottom - terrain,
                    Err(_) => return false,
                },
            };
            least = least.min(clearance);
            !short_of(clearance, margin - CONTACT_TOLERANCE_M)
        };
        // Pieces of each axis, each enclosed whole, so that the points the samples check
        // (wherever they fall on it) are in them. The shin, from its foot assembly to the hip:
        let mut d = FOOT_ASSEMBLY_M;
        while d < length.hi {
            let piece = Interval::new(d, (d + spacing).min(length.hi));
            let p: [Interval; 3] = std::array::from_fn(|r| foot[r] + unit[r] * piece);
            if !clear(&p, reach.shin_ceiling[i]) {
                return None;
            }
            d += spacing;
        }
        // The screws: each spherical joint lies its height up the shin's axis and its offset
        // from it, in any direction.
        for k in 0..2 {
            let offset = reach.strut_joint_offset_m[k];
            let joint: [Interval; 3] = std::array::from_fn(|r| {
                let c = foot[r] + unit[r].scale(reach.strut_joint_height_m[k]);
                Interval::new(c.lo - offset, c.hi + offset)
            });
            let anchor = to_ground(&reach.strut_anchors_body[i][k]);
            let span: [Interval; 3] = std::array::from_fn(|r| joint[r] - anchor[r]);
            let longest = (0..3)
                .map(|r| span[r].magnitude().powi(2))
                .sum::<f64>()
                .sqrt();
            let count = (longest / spacing).ceil().max(1.0) as usize;
            for n in 0..count {
                let piece = Interval::new(n as f64 / count as f64, (n + 1) as f64 / count as f64);
                let p: [Interval; 3] = std::array::from_fn(|r| anchor[r] + span[r] * piece);
                if !clear(&p, reach.strut_ceiling[i]) {
                    return None;
                }
            }
        }
        Some(least)
    }
}
