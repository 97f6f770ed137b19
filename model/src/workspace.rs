//! The leg workspace and its convex subset WS_convex (Fig. 4), the kinematic margin and the
//! RCMKM foot position (section 3.2).
//!
//! WS_convex is the ball `|p| <= L1_max - c1` (the convex lower boundary from the UP screw's
//! maximum travel: a second-order cone), the affine upper boundary `z <= -(L1_min - c1)` (which
//! implies `|p| >= L1_min - c1`), and side half-spaces cut where the UPS screws' bounds bite.
//!
//! The side half-spaces are found by peeling on a grid of step `h`. Soundness between grid points
//! comes from a Lipschitz argument: every grid point inside WS_convex relaxed by `h*sqrt(3)/2` is
//! checked with the UPS screw bounds tightened by `lip * h*sqrt(3)/2` (`lip` the largest gradient
//! norm of L2, L3 seen on the grid, with a safety factor), so any point of WS_convex is within
//! `h*sqrt(3)/2` of a checked grid point and its screws cannot be out of bounds. The L1 bounds
//! hold exactly by construction of the ball and the top plane.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use nalgebra::Vector3;
use thiserror::Error;

use crate::leg::LegGeometry;

/// A half-space `normal . p <= offset_m` with a unit normal, leg frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HalfSpace {
    pub normal: Vector3<f64>,
    pub offset_m: f64,
}

impl HalfSpace {
    /// Signed distance inside the half-space (negative outside).
    pub fn slack_m(&self, p: &Vector3<f64>) -> f64 {
        self.offset_m - self.normal.dot(p)
    }
}

/// Settings of the WS_convex construction.
#[derive(Debug, Clone, PartialEq)]
pub struct WorkspaceSettings {
    /// Grid step of the peeling and of the volume estimate.
    pub grid_step_m: f64,
    /// Azimuths of the candidate side faces (around leg z).
    pub face_azimuths: usize,
    /// Elevations (radians) of the candidate side-face normals.
    pub face_elevations_rad: Vec<f64>,
}

impl Default for WorkspaceSettings {
    fn default() -> Self {
        Self {
            grid_step_m: 0.01,
            face_azimuths: 16,
            face_elevations_rad: vec![-0.8, -0.4, 0.0, 0.4, 0.8],
        }
    }
}

/// WS_convex of one leg, in its leg frame, with figures of how much of the true workspace it keeps.
#[derive(Debug, Clone, PartialEq)]
pub struct ConvexWorkspace {
    /// Radius of the ball centred at the hip: `L1_max - c1`.
    pub ball_radius_m: f64,
    /// The top plane first, then the side faces that the UPS bounds needed.
    pub half_spaces: Vec<HalfSpace>,
    /// Volume of the true workspace (all screws in bounds), estimated on the grid.
    pub true_volume_m3: f64,
    /// Volume of WS_convex, estimated on the same grid.
    pub convex_volume_m3: f64,
    /// Tightening applied to the UPS screw bounds on the grid (the Lipschitz term).
    pub grid_tightening_m: f64,
}

/// Why WS_convex or its centre could not be computed.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum WorkspaceError {
    #[error("leg geometry leaves no convex workspace: {0}")]
    Empty(String),
    #[error("Chebyshev centre program failed: {0}")]
    Solver(String),
}

impl ConvexWorkspace {
    /// Build WS_convex for a leg geometry.
    pub fn build(leg: &LegGeometry, settings: &WorkspaceSettings) -> Result<Self, WorkspaceError> {
        let radius = leg.screw_max_m[0] - leg.up_screw_offset_m;
        let top = -(leg.screw_min_m[0] - leg.up_screw_offset_m);
        if radius <= 0.0 || top >= 0.0 || -top >= radius {
            return Err(WorkspaceError::Empty(format!(
                "UP screw bounds give hip distances {:.3}..{:.3} m",
                -top, radius
            )));
        }
        let h = settings.grid_step_m;
        let slack = h * 3f64.sqrt() / 2.0;
        let centre = Vector3::new(0.0, 0.0, (top - radius) / 2.0);

        let mut faces = vec![HalfSpace {
            normal: Vector3::z(),
            offset_m: top,
        }];
        for &elevation in &settings.face_elevations_rad {
            for a in 0..settings.face_azimuths {
                let azimuth = a as f64 * std::f64::consts::TAU / settings.face_azimuths as f64;
                faces.push(HalfSpace {
                    normal: Vector3::new(
                        azimuth.cos() * elevation.cos(),
                        azimuth.sin() * elevation.cos(),
                        elevation.sin(),
                    ),
                    offset_m: f64::INFINITY,
                });
            }
        }

        // Every grid point of the relaxed ball-and-top region, with its UPS screws and gradients.
        let n_xy = ((radius + slack) / h).ceil() as i64;
        let n_z_low = ((radius + slack) / h).ceil() as i64;
        let n_z_high = ((top + slack) / h).floor() as i64;
        struct Sample {
            p: Vector3<f64>,
            ups_m: Option<[f64; 2]>,
            exact_ok: bool,
        }
        let mut samples = Vec::new();
        let mut max_gradient: f64 = 0.0;
        for iz in -n_z_low..=n_z_high {
            for iy in -n_xy..=n_xy {
                for ix in -n_xy..=n_xy {
                    let p = Vector3::new(ix as f64 * h, iy as f64 * h, iz as f64 * h);
                    if p.norm() > radius + slack || p.z > top + slack {
                        continue;
                    }
                    let (ups_m, exact_ok) = match leg.inverse_with_jacobian(&p) {
                        Ok((s, j)) => {
                            max_gradient = max_gradient.max(j.row(1).norm()).max(j.row(2).norm());
                            (Some([s[1], s[2]]), leg.screws_in_bounds(&s))
                        }
                        Err(_) => (None, false),
                    };
                    samples.push(Sample { p, ups_m, exact_ok });
                }
            }
        }
        let tightening = 1.25 * max_gradient * slack;
        let ups_ok = |ups: &Option<[f64; 2]>| match ups {
            Some(s) => (0..2).all(|k| {
                s[k] >= leg.screw_min_m[k + 1] + tightening
                    && s[k] <= leg.screw_max_m[k + 1] - tightening
            }),
            None => false,
        };

        // Peel: the violator nearest the centre first (its cut is the most forced), each excluded by
        // the candidate face that removes the fewest good points (counted on a coarser subsample).
        let relaxed_contains = |faces: &[HalfSpace], p: &Vector3<f64>| {
            p.norm() <= radius + slack && faces.iter().all(|f| f.slack_m(p) >= -slack)
        };
        let mut violators: Vec<&Sample> = samples.iter().filter(|s| !ups_ok(&s.ups_m)).collect();
        violators.sort_by(|a, b| (a.p - centre).norm().total_cmp(&(b.p - centre).norm()));
        let stride = (0.03 / h).round().max(1.0) as i64;
        let on_subgrid = |p: &Vector3<f64>| {
            let idx = |v: f64| ((v / h).round() as i64).rem_euclid(stride) == 0;
            idx(p.x) && idx(p.y) && idx(p.z)
        };
        let good: Vec<Vector3<f64>> = samples
            .iter()
            .filter(|s| ups_ok(&s.ups_m) && on_subgrid(&s.p))
            .map(|s| s.p)
            .collect();
        for v in violators {
            if !relaxed_contains(&faces, &v.p) {
                continue;
            }
            let inside: Vec<&Vector3<f64>> = good
                .iter()
                .filter(|q| relaxed_contains(&faces, q))
                .collect();
            let (best, offset, _) = faces
                .iter()
                .enumerate()
                .map(|(i, f)| {
                    let offset = f.normal.dot(&v.p) - slack - 1e-9;
                    let loss = inside.iter().filter(|q| f.normal.dot(q) > offset).count();
                    (i, offset, loss)
                })
                .min_by_key(|&(_, _, loss)| loss)
                .expect("faces is never empty");
            faces[best].offset_m = faces[best].offset_m.min(offset);
        }
        faces.retain(|f| f.offset_m < radius);

        let cell = h * h * h;
        let true_volume_m3 = samples.iter().filter(|s| s.exact_ok).count() as f64 * cell;
        let mut workspace = Self {
            ball_radius_m: radius,
            half_spaces: faces,
            true_volume_m3,
            convex_volume_m3: 0.0,
            grid_tightening_m: tightening,
        };
        workspace.convex_volume_m3 =
            samples.iter().filter(|s| workspace.contains(&s.p)).count() as f64 * cell;
        if workspace.convex_volume_m3 <= 0.0 {
            return Err(WorkspaceError::Empty(
                "the UPS screw bounds cut away the whole ball".into(),
            ));
        }
        Ok(workspace)
    }

    /// Whether a leg-frame foot position lies in WS_convex.
    pub fn contains(&self, p: &Vector3<f64>) -> bool {
        self.margin_m(p) >= 0.0
    }

    /// Kinematic margin: distance from `p` to the boundary of WS_convex (negative outside, where it
    /// is the largest violation of a single constraint).
    pub fn margin_m(&self, p: &Vector3<f64>) -> f64 {
        self.half_spaces
            .iter()
            .map(|f| f.slack_m(p))
            .fold(self.ball_radius_m - p.norm(), f64::min)
    }

    /// Fraction of the true workspace's volume that WS_convex keeps.
    pub fn volume_fraction(&self) -> f64 {
        self.convex_volume_m3 / self.true_volume_m3
    }

    /// The Chebyshev centre: the foot position of maximum kinematic margin (RCMKM in the leg
    /// frame), and that margin. A four-variable second-order cone program solved with Clarabel:
    /// maximise `t` subject to `|p| <= R - t` and `n_k . p + t <= b_k`.
    pub fn chebyshev_centre(&self) -> Result<(Vector3<f64>, f64), WorkspaceError> {
        let faces = self.half_spaces.len();
        let (mut rows, mut cols, mut vals) = (Vec::new(), Vec::new(), Vec::new());
        let mut b = Vec::with_capacity(faces + 4);
        // Half-spaces: n . p + t + s = b_k, s >= 0.
        for (i, f) in self.half_spaces.iter().enumerate() {
            for axis in 0..3 {
                rows.push(i);
                cols.push(axis);
                vals.push(f.normal[axis]);
            }
            rows.push(i);
            cols.push(3);
            vals.push(1.0);
            b.push(f.offset_m);
        }
        // Ball: s = (R - t, p) in the second-order cone.
        rows.push(faces);
        cols.push(3);
        vals.push(1.0);
        b.push(self.ball_radius_m);
        for axis in 0..3 {
            rows.push(faces + 1 + axis);
            cols.push(axis);
            vals.push(-1.0);
            b.push(0.0);
        }
        let a = CscMatrix::new_from_triplets(faces + 4, 4, rows, cols, vals);
        let p = CscMatrix::zeros((4, 4));
        let q = [0.0, 0.0, 0.0, -1.0];
        let cones = [
            SupportedConeT::NonnegativeConeT(faces),
            SupportedConeT::SecondOrderConeT(4),
        ];
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .tol_gap_abs(1e-10)
            .tol_gap_rel(1e-10)
            .tol_feas(1e-10)
            .build()
            .map_err(|e| WorkspaceError::Solver(e.to_string()))?;
        let mut solver = DefaultSolver::new(&p, &q, &a, &b, &cones, settings)
            .map_err(|e| WorkspaceError::Solver(e.to_string()))?;
        solver.solve();
        match solver.solution.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {}
            status => return Err(WorkspaceError::Solver(format!("status {status:?}"))),
        }
        let x = &solver.solution.x;
        let centre = Vector3::new(x[0], x[1], x[2]);
        Ok((centre, self.margin_m(&centre)))
    }
}
