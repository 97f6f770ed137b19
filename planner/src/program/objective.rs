//! The objective of eq. (22): the squared lengths of the body's and the swing feet's polylines,
//! the body weighted `omega_body`, the legs `omega_leg` (the stance feet do not move); plus the
//! end body's squared distance from the eq. (25) fit to the feet after the step, weighted
//! `omega_fit`.
//!
//! Eq. (22) alone moves the body only as far as the stability and workspace constraints push
//! it. Over a stride the feet reaching ahead do that, but as the path ends they stop reaching
//! and the body is left behind its feet, steps after steps, short of a goal it never reaches;
//! it also rides at the back of the workspace throughout. The fit term brings it over the
//! footprint of largest kinematic margin, the position eq. (25) gives with the orientation the
//! program already uses.

use super::affine::AffinePoint;
use super::{ProgramInput, ProgramSettings, VARIABLES};

/// `1/2 x' P x + q' x + constant` with `P` dense upper-triangular (small: 27 x 27).
#[derive(Debug, Clone, PartialEq)]
pub struct Quadratic {
    pub p: Vec<[f64; VARIABLES]>,
    pub q: Vec<f64>,
    pub constant: f64,
}

impl Quadratic {
    fn new() -> Self {
        Self {
            p: vec![[0.0; VARIABLES]; VARIABLES],
            q: vec![0.0; VARIABLES],
            constant: 0.0,
        }
    }

    /// Add `w |a - b|^2`.
    fn add_squared_distance(&mut self, w: f64, a: &AffinePoint, b: &AffinePoint) {
        for k in 0..3 {
            let e = a.0[k].combine(1.0, &b.0[k], -1.0);
            // w (t.x + c)^2 = x'(w t t')x + 2 w c t.x + w c^2, so P += 2 w t t', q += 2 w c t.
            for &(u, cu) in &e.terms {
                for &(v, cv) in &e.terms {
                    self.p[u][v] += 2.0 * w * cu * cv;
                }
                self.q[u] += 2.0 * w * e.constant * cu;
            }
            self.constant += w * e.constant * e.constant;
        }
    }

    /// Value at `x`.
    pub fn eval(&self, x: &[f64]) -> f64 {
        let mut v = self.constant;
        for u in 0..VARIABLES {
            v += self.q[u] * x[u];
            for w in 0..VARIABLES {
                v += 0.5 * self.p[u][w] * x[u] * x[w];
            }
        }
        v
    }
}

/// Eq. (22).
pub fn objective(input: &ProgramInput, settings: &ProgramSettings) -> Quadratic {
    let mut quadratic = Quadratic::new();
    for j in 0..3 {
        quadratic.add_squared_distance(settings.omega_body, &input.body(j + 1), &input.body(j));
        for leg in input.swing {
            quadratic.add_squared_distance(
                settings.omega_leg,
                &input.foot(leg, j + 1),
                &input.foot(leg, j),
            );
        }
    }
    quadratic.add_squared_distance(
        settings.omega_fit,
        &input.body(3),
        &AffinePoint::constant(&input.fitted_body_m),
    );
    quadratic
}
