//! The constraint families of Table III, each its own type.

use hexapod_model::geometry::triangle_edges;
use hexapod_model::{LegId, RobotModel, YawPitchRoll};
use nalgebra::Vector3;

use super::affine::{Affine, AffinePoint, Rows};
use super::{ProgramInput, ProgramSettings};

/// A family of constraints: adds its rows.
pub trait ConstraintSet {
    fn name(&self) -> &'static str;
    fn add_rows(&self, input: &ProgramInput, rows: &mut Rows);
}

/// Eq. (16): the COG projection inside the stance triangle shrunk by D_stab at Cf1..Cf3 (Cf0 is
/// given), and at Cf3 also inside the next stance triangle (the new footholds).
pub struct Stability<'a> {
    pub model: &'a RobotModel,
    pub settings: &'a ProgramSettings,
}

impl Stability<'_> {
    fn add_triangle(&self, corners: &[Vector3<f64>; 3], cog: &AffinePoint, rows: &mut Rows) {
        for (n, a) in triangle_edges(corners) {
            // n . (cog_xy - a) - D_stab >= 0
            let row = cog.0[0]
                .combine(n.x, &cog.0[1], n.y)
                .plus(-n.dot(&a) - self.settings.stability_margin_m);
            rows.nonneg.push(row);
        }
    }
}

impl ConstraintSet for Stability<'_> {
    fn name(&self) -> &'static str {
        "stability"
    }

    fn add_rows(&self, input: &ProgramInput, rows: &mut Rows) {
        let stance = input.stance.map(|l| input.feet_start_m[l.index()]);
        for j in 1..=3 {
            for o in input.orientations(j) {
                let cog = input
                    .body(j)
                    .add_constant(&(o.rotation() * self.model.body.cog_offset_m));
                rows.labelled(&format!("stability Cf{j}"), |rows| {
                    self.add_triangle(&stance, &cog, rows)
                });
                if j == 3 {
                    rows.labelled("stability Cf3 in the new stance", |rows| {
                        self.add_triangle(&input.footholds_m, &cog, rows)
                    });
                }
            }
        }
    }
}

/// Eqs. (17)-(18): every foot of all six legs in WS_convex (less the margin) at Cf1..Cf3, through
/// the affine leg-frame map at each fixed orientation: the ball as a second-order cone, the top
/// plane and side faces as half-spaces.
pub struct Workspace<'a> {
    pub model: &'a RobotModel,
    pub settings: &'a ProgramSettings,
}

impl ConstraintSet for Workspace<'_> {
    fn name(&self) -> &'static str {
        "workspace"
    }

    fn add_rows(&self, input: &ProgramInput, rows: &mut Rows) {
        for leg in input.legs_by_role() {
            rows.labelled(&format!("workspace leg {}", leg.number()), |rows| {
                self.add_leg_rows(input, leg, rows)
            });
        }
    }
}

impl Workspace<'_> {
    fn add_leg_rows(&self, input: &ProgramInput, leg: LegId, rows: &mut Rows) {
        for j in 1..=3 {
            for o in input.orientations(j) {
                self.add_point_rows(input, leg, j, &o, &input.foot(leg, j), rows);
            }
        }
    }

    /// `foot` (ground frame) of `leg` inside WS_convex less the margin at configuration `j`
    /// under orientation `o`.
    fn add_point_rows(
        &self,
        input: &ProgramInput,
        leg: LegId,
        j: usize,
        o: &YawPitchRoll,
        foot: &AffinePoint,
        rows: &mut Rows,
    ) {
        let ws = &self.model.workspace;
        let margin = self.settings.workspace_margin_m;
        let map = self.model.leg_frame_map(leg, o);
        let q = foot
            .sub(&input.body(j))
            .transform(&map.matrix)
            .add_constant(&map.offset_m);
        for face in &ws.half_spaces {
            // offset - margin - n . q >= 0
            rows.nonneg.push(
                q.dot(&face.normal)
                    .scaled(-1.0)
                    .plus(face.offset_m - margin),
            );
        }
        let mut cone = vec![Affine::constant(ws.ball_radius_m - margin)];
        cone.extend(q.0.iter().cloned());
        rows.second_order.push(cone);
    }
}

/// The next step's lift-off, kept possible: at Cf3 each stance foot raised by the swing
/// clearance is still inside WS_convex less the margin. The stance legs swing next, and their
/// feet must first rise at least that far above where they stand (the trapezoid's top, C2, is
/// the clearance above the highest terrain on the way). Without it a step could end with a
/// stance leg on a block, its screws near their shortest, and the other legs too extended to
/// raise the body: no later step is then feasible (the obstacle walk stood for good at step 7,
/// leg 6 on a 0.2 m block, leg 1 at full stretch).
pub struct LiftReserve<'a>(pub Workspace<'a>);

impl ConstraintSet for LiftReserve<'_> {
    fn name(&self) -> &'static str {
        "lift_reserve"
    }

    fn add_rows(&self, input: &ProgramInput, rows: &mut Rows) {
        let lift = Vector3::new(0.0, 0.0, self.0.settings.lift_reserve_m);
        for leg in input.stance {
            rows.labelled(&format!("lift reserve leg {}", leg.number()), |rows| {
                let raised = input.foot(leg, 3).add_constant(&lift);
                self.0
                    .add_point_rows(input, leg, 3, &input.end_orientation, &raised, rows);
            });
        }
    }
}

/// Eqs. (19)-(21), swing feet: each waypoint inside the collision regions of both segments it
/// ends (C1 and C2 for p_f1, C2 and C3 for p_f2), in the advancing plane, advancing in order.
pub struct SwingClearance;

impl ConstraintSet for SwingClearance {
    fn name(&self) -> &'static str {
        "swing_clearance"
    }

    fn add_rows(&self, input: &ProgramInput, rows: &mut Rows) {
        for (slot, leg) in input.swing.iter().enumerate() {
            let r = &input.swing_references[slot];
            let lateral = Vector3::new(-r.direction.y, r.direction.x, 0.0);
            let along = |w: usize| {
                input
                    .foot(*leg, w)
                    .add_constant(&-r.start_m)
                    .dot(&r.direction)
            };
            rows.labelled(&format!("swing leg {}", leg.number()), |rows| {
                for (w, regions) in [(1, [0, 1]), (2, [1, 2])] {
                    let foot = input.foot(*leg, w);
                    let s = along(w);
                    for k in regions {
                        let bound = &r.regions[k];
                        // z - (z0 + slope s) >= 0
                        rows.nonneg
                            .push(foot.z().combine(1.0, &s, -bound.slope).plus(-bound.z0_m));
                    }
                    rows.zero.push(foot.add_constant(&-r.start_m).dot(&lateral));
                }
                // 0 <= s1 <= s2 <= length
                rows.nonneg.push(along(1));
                rows.nonneg.push(along(2).combine(1.0, &along(1), -1.0));
                rows.nonneg.push(along(2).scaled(-1.0).plus(r.length_m));
            });
        }
    }
}

/// Eqs. (19)-(21), shins: the shin point of every leg (on the foot-to-hip axis, affine in the
/// body and foot positions at fixed orientation) above its floor at Cf1..Cf3.
pub struct ShinClearance<'a> {
    pub model: &'a RobotModel,
    pub settings: &'a ProgramSettings,
}

impl ConstraintSet for ShinClearance<'_> {
    fn name(&self) -> &'static str {
        "shin_clearance"
    }

    fn add_rows(&self, input: &ProgramInput, rows: &mut Rows) {
        let lambda = self.settings.shin_fraction;
        for leg in input.legs_by_role() {
            rows.labelled(&format!("shin leg {}", leg.number()), |rows| {
                for j in 1..=3 {
                    for o in input.orientations(j) {
                        let hip_offset = o.rotation() * self.model.hip(leg).position_m;
                        let hip_z = input.body(j).z().plus(hip_offset.z);
                        // (1 - lambda) z_f + lambda z_hip - floor >= 0
                        let z = input.foot(leg, j).z().combine(1.0 - lambda, &hip_z, lambda);
                        rows.nonneg.push(z.plus(-input.shin_floor_m[leg.index()]));
                    }
                }
            });
        }
    }
}

/// The shin point of a leg (see [`ShinClearance`]), ground frame.
pub fn shin_point_m(
    model: &RobotModel,
    leg: LegId,
    foot: &Vector3<f64>,
    body: &Vector3<f64>,
    orientation: &hexapod_model::YawPitchRoll,
    shin_fraction: f64,
) -> Vector3<f64> {
    let hip = body + orientation.rotation() * model.hip(leg).position_m;
    foot + (hip - foot) * shin_fraction
}
