//! The whole-body step program of section 4.2 (Table III, eqs. 16-22) as one convex program:
//! a quadratic objective, affine constraints and second-order cones, solved with Clarabel.
//!
//! Variables (27): the body positions `p_b1, p_b2, p_b3` and the waypoints `p_f1, p_f2` of each
//! of the three swing legs. `p_b0` and every `p_f0` are the current configuration, the swing
//! legs' `p_f3` the chosen footholds, the stance feet stay put; the body orientation is fixed per
//! configuration (Cf0 at the start orientation, Cf3 at the end, Cf1 and Cf2 under both:
//! section 4.3).
//!
//! Each constraint family and the objective is its own small type (as in towr), in
//! [`constraints`] and [`objective`]; [`solver`] keeps one Clarabel solver across steps.

pub mod affine;
pub mod constraints;
pub mod objective;
pub mod solver;

use hexapod_model::{LegId, YawPitchRoll};
use nalgebra::Vector3;

use crate::profile::HeightBound;
use affine::AffinePoint;

/// Number of variables.
pub const VARIABLES: usize = 27;

/// Index of the first coordinate of body position `p_bj`, `j` in 1..=3.
pub fn body_variable(j: usize) -> usize {
    debug_assert!((1..=3).contains(&j));
    3 * (j - 1)
}

/// Index of the first coordinate of waypoint `p_fw` (`w` in 1..=2) of swing slot `slot`.
pub fn waypoint_variable(slot: usize, w: usize) -> usize {
    debug_assert!(slot < 3 && (1..=2).contains(&w));
    9 + 6 * slot + 3 * (w - 1)
}

/// The terrain reference of one swing leg in the program's terms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SwingReference {
    /// Start foothold `p_f0` (origin of the advancing coordinate).
    pub start_m: Vector3<f64>,
    /// Horizontal unit vector of the advancing plane.
    pub direction: Vector3<f64>,
    pub length_m: f64,
    /// Lower bounds of the foot height in C1, C2, C3 along the plane.
    pub regions: [HeightBound; 3],
}

/// Everything the program of one step needs.
#[derive(Debug, Clone, PartialEq)]
pub struct ProgramInput {
    /// Swing legs (one tripod) in slot order; the others stand.
    pub swing: [LegId; 3],
    pub stance: [LegId; 3],
    /// `p_b0`.
    pub body_start_m: Vector3<f64>,
    /// `p_fi0` of legs 1-6.
    pub feet_start_m: [Vector3<f64>; 6],
    /// `p_f3` of each swing slot.
    pub footholds_m: [Vector3<f64>; 3],
    pub start_orientation: YawPitchRoll,
    pub end_orientation: YawPitchRoll,
    pub swing_references: [SwingReference; 3],
    /// Lowest height allowed for each leg's shin point (legs 1-6).
    pub shin_floor_m: [f64; 6],
    /// `p̃_b` of eq. (25): the body position that fits the RCMKM footprint to the feet after the
    /// step, which `p_b3` is drawn toward.
    pub fitted_body_m: Vector3<f64>,
}

/// Fixed settings of the program.
#[derive(Debug, Clone, PartialEq)]
pub struct ProgramSettings {
    /// D_stab (eq. 16).
    pub stability_margin_m: f64,
    pub omega_leg: f64,
    pub omega_body: f64,
    /// Weight of `|p_b3 - p̃_b|^2`, the body's distance at the end of the step from the eq. (25)
    /// fit to its feet.
    pub omega_fit: f64,
    /// Kept inside WS_convex (its ball and every face).
    pub workspace_margin_m: f64,
    /// Where the shin point sits on the foot-to-hip axis, as a fraction of its length at the
    /// RCMKM (the affine shin model of Fig. 8).
    pub shin_fraction: f64,
    /// How far each stance foot must still be able to rise at the step's end: the swing
    /// clearance of the next step, in which these legs swing.
    pub lift_reserve_m: f64,
}

impl ProgramInput {
    /// The swing slot of a leg, if it swings.
    pub fn slot_of(&self, leg: LegId) -> Option<usize> {
        self.swing.iter().position(|l| *l == leg)
    }

    /// The swing legs in slot order, then the stance legs: rows in this order have the same
    /// sparsity whichever tripod swings.
    pub fn legs_by_role(&self) -> impl Iterator<Item = LegId> + '_ {
        self.swing.iter().chain(self.stance.iter()).copied()
    }

    /// Orientations under which configuration `j` is constrained (section 4.3).
    pub fn orientations(&self, j: usize) -> Vec<YawPitchRoll> {
        match j {
            0 => vec![self.start_orientation],
            3 => vec![self.end_orientation],
            _ => vec![self.start_orientation, self.end_orientation],
        }
    }

    /// `p_bj` as an affine point.
    pub fn body(&self, j: usize) -> AffinePoint {
        if j == 0 {
            AffinePoint::constant(&self.body_start_m)
        } else {
            AffinePoint::variables(body_variable(j))
        }
    }

    /// `p_fij` of a leg as an affine point.
    pub fn foot(&self, leg: LegId, j: usize) -> AffinePoint {
        match (self.slot_of(leg), j) {
            (None, _) | (Some(_), 0) => AffinePoint::constant(&self.feet_start_m[leg.index()]),
            (Some(slot), 3) => AffinePoint::constant(&self.footholds_m[slot]),
            (Some(slot), w) => AffinePoint::variables(waypoint_variable(slot, w)),
        }
    }

    /// Every configuration's body and feet at the solution `x`.
    pub fn configurations(&self, x: &[f64]) -> [(Vector3<f64>, [Vector3<f64>; 6]); 4] {
        std::array::from_fn(|j| {
            (
                self.body(j).eval(x),
                std::array::from_fn(|i| self.foot(LegId::from_index(i), j).eval(x)),
            )
        })
    }
}
