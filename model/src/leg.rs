//! Kinematics of one 2UPS-1UP leg (section 2.1, Fig. 2), in its leg frame.
//!
//! The geometry (derived in `config/robot.toml`):
//! - The UP chain: a universal joint at the leg-frame origin (first axis along leg x, fixed to the
//!   hip; second axis along the rotated y) and a prismatic screw along the shin to the foot tip.
//!   The shin direction is therefore `d = p / |p|` and the first screw length is
//!   `L1 = |p| + up_screw_offset_m`.
//! - The universal joint fixes the shin's orientation as `R_s = Rx(alpha) Ry(beta)` (no twist about
//!   the shin: the UP chain has only three freedoms), with the shin pointing along `-z` of `R_s`.
//! - The two UPS chains: screws from universal joints `A_k` on the hip frame to spherical joints on
//!   the shin at `B_k = p + R_s e_k`, so `L_k = |B_k - A_k|` (k = 2, 3).
//!
//! The foot position `p` is the tip's contact point (the lowest point of its hemisphere when the
//! shin is vertical).

use nalgebra::{Matrix3, Vector3};
use thiserror::Error;

use crate::interval::Scalar;

/// How far up the shin from the foot tip the foot assembly reaches. It touches the ground with
/// the foot, so a shin's clearance is counted from here up.
pub const FOOT_ASSEMBLY_M: f64 = 0.06;

/// How far a part of a leg may reach into the terrain (its radius counted) before it counts as
/// touching it: the terrain's own interpolation between its samples.
pub const CONTACT_TOLERANCE_M: f64 = 0.005;

/// A part of a leg that must stay clear of the ground: a cylinder of the shin's radius about the
/// segment from `upper_m` down to `lower_m`, its last `spare_m` at the lower end left out (the
/// foot assembly).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LegPart {
    pub name: &'static str,
    pub upper_m: Vector3<f64>,
    pub lower_m: Vector3<f64>,
    pub spare_m: f64,
}

impl LegPart {
    /// The parts of a leg from its joint centres as [`LegGeometry::joint_points`] orders them (in
    /// any one frame): the shin from the hip to the foot tip, and each UPS screw from its
    /// universal joint to its spherical joint.
    pub fn of_joints(joints: &[Vector3<f64>; 6]) -> [LegPart; 3] {
        let part = |name, upper: usize, lower: usize, spare_m| LegPart {
            name,
            upper_m: joints[upper],
            lower_m: joints[lower],
            spare_m,
        };
        [
            part("shin", 0, 5, FOOT_ASSEMBLY_M),
            part("actuator 2", 1, 3, 0.0),
            part("actuator 3", 2, 4, 0.0),
        ]
    }

    /// Points on the axis from the upper end to where the spared end begins, both included, no
    /// more than `spacing_m` apart.
    pub fn axis_points(&self, spacing_m: f64) -> impl Iterator<Item = Vector3<f64>> + '_ {
        let length = (self.lower_m - self.upper_m).norm();
        let usable = (length - self.spare_m).max(0.0);
        let count = (usable / spacing_m).ceil().max(1.0) as usize;
        let step = (self.lower_m - self.upper_m) * (usable / length.max(1e-9) / count as f64);
        (0..=count).map(move |k| self.upper_m + step * k as f64)
    }
}

/// Joint centres and screw bounds of one leg. All six legs share it (the robot is symmetric and
/// each leg is symmetric about its own x-z plane).
#[derive(Debug, Clone, PartialEq)]
pub struct LegGeometry {
    /// `L1 - |p|`: how much longer the UP screw reads than the hip-to-foot distance.
    pub up_screw_offset_m: f64,
    /// Universal joints `A_2`, `A_3` of the UPS chains, leg frame.
    pub ups_hip_joints_m: [Vector3<f64>; 2],
    /// Spherical joints `e_2`, `e_3` of the UPS chains on the shin, shin frame, from the foot tip.
    pub ups_shin_joints_m: [Vector3<f64>; 2],
    /// Lower bounds of L1, L2, L3.
    pub screw_min_m: [f64; 3],
    /// Upper bounds of L1, L2, L3.
    pub screw_max_m: [f64; 3],
}

/// Why a kinematic computation has no answer.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum KinematicsError {
    #[error("foot position {0:?} is not finite")]
    NotFinite([f64; 3]),
    #[error("foot position {0:?} is at the hip or with the shin horizontal: no leg configuration")]
    Singular([f64; 3]),
    #[error(
        "forward kinematics did not converge for screws {screws_m:?} (residual {residual_m:.3e} m after {iterations} iterations)"
    )]
    NoConvergence {
        screws_m: [f64; 3],
        residual_m: f64,
        iterations: usize,
    },
}

/// Shin orientation (`R_s`) and its derivatives for a foot position.
struct ShinFrame {
    rotation: Matrix3<f64>,
    d_alpha: Matrix3<f64>,
    d_beta: Matrix3<f64>,
    grad_alpha: Vector3<f64>,
    grad_beta: Vector3<f64>,
}

/// Smallest |cos(beta)| (shin horizontal along leg x) and hip distance treated as regular.
const SINGULAR_EPS: f64 = 1e-9;

impl LegGeometry {
    /// `R_s = Rx(alpha) Ry(beta)` from the shin direction, without trigonometric calls.
    fn shin_rotation(p: &Vector3<f64>) -> Result<(Matrix3<f64>, [f64; 4], f64), KinematicsError> {
        let r = p.norm();
        let rho = (p.y * p.y + p.z * p.z).sqrt();
        if r < SINGULAR_EPS || rho < SINGULAR_EPS * r {
            return Err(KinematicsError::Singular((*p).into()));
        }
        // d = p / r = (-sin b, cos b sin a, -cos b cos a)
        let sb = -p.x / r;
        let cb = rho / r;
        let sa = p.y / rho;
        let ca = -p.z / rho;
        #[rustfmt::skip]
        let rotation = Matrix3::new(
            cb,      0.0, sb,
            sa * sb, ca,  -sa * cb,
            -ca * sb, sa, ca * cb,
        );
        Ok((rotation, [sa, ca, sb, cb], r))
    }

    fn shin_frame(p: &Vector3<f64>) -> Result<ShinFrame, KinematicsError> {
        let (rotation, [sa, ca, sb, cb], r) = Self::shin_rotation(p)?;
        let rho2 = p.y * p.y + p.z * p.z;
        let rho = rho2.sqrt();
        // alpha = atan2(y, -z), beta = atan2(-x, rho)
        let grad_alpha = Vector3::new(0.0, -p.z / rho2, p.y / rho2);
        let r2 = r * r;
        let grad_beta = Vector3::new(-rho / r2, p.x * p.y / (rho * r2), p.x * p.z / (rho * r2));
        #[rustfmt::skip]
        let d_alpha = Matrix3::new(
            0.0,      0.0, 0.0,
            ca * sb,  -sa, -ca * cb,
            sa * sb,  ca,  -sa * cb,
        );
        #[rustfmt::skip]
        let d_beta = Matrix3::new(
            -sb,      0.0, cb,
            sa * cb,  0.0, sa * sb,
            -ca * cb, 0.0, -ca * sb,
        );
        Ok(ShinFrame {
            rotation,
            d_alpha,
            d_beta,
            grad_alpha,
            grad_beta,
        })
    }

    /// Closed-form inverse kinematics, eq. (1): leg-frame foot position -> `[L1, L2, L3]`.
    pub fn inverse(&self, foot_m: &Vector3<f64>) -> Result<[f64; 3], KinematicsError> {
        if !(foot_m.x.is_finite() && foot_m.y.is_finite() && foot_m.z.is_finite()) {
            return Err(KinematicsError::NotFinite((*foot_m).into()));
        }
        let (rotation, _, r) = Self::shin_rotation(foot_m)?;
        let mut screws = [r + self.up_screw_offset_m, 0.0, 0.0];
        for k in 0..2 {
            let b = foot_m + rotation * self.ups_shin_joints_m[k];
            screws[k + 1] = (b - self.ups_hip_joints_m[k]).norm();
        }
        Ok(screws)
    }

    /// The closed-form inverse kinematics of many leg-frame foot positions at once, as columns
    /// (`x`, `y`, `z` in, `L1`, `L2`, `L3` out, all of one length). Branch-free, so the compiler
    /// vectorizes it: where [`Self::inverse`] would fail (a non-finite or singular position) the
    /// screws come out NaN or infinite, so a bounds check written to fail on NaN catches them.
    pub fn inverse_columns(&self, x: &[f64], y: &[f64], z: &[f64], screws: [&mut [f64]; 3]) {
        let n = x.len();
        assert!(y.len() == n && z.len() == n && screws.iter().all(|s| s.len() == n));
        let [l1, l2, l3] = screws;
        for k in 0..n {
            [l1[k], l2[k], l3[k]] = self.screw_lengths([x[k], y[k], z[k]]);
        }
    }

    /// The closed-form inverse kinematics (eq. 1) in any [`Scalar`], the one formula behind
    /// [`Self::inverse_columns`] (on `f64`: branch-free, NaN or infinite where it has no answer),
    /// the validation's bounds (on a [`crate::interval::Jet`]: enclosures of the screw lengths
    /// and their first and second time derivatives over a stretch of foot positions) and their
    /// centres (on a [`crate::interval::Dual`]: lengths and rates at an instant).
    #[inline(always)]
    pub fn screw_lengths<T: Scalar>(&self, [px, py, pz]: [T; 3]) -> [T; 3] {
        let rho = (py.square() + pz.square()).sqrt();
        let r = (px.square() + rho.square()).sqrt();
        let (inverse_r, inverse_rho) = (r.recip(), rho.recip());
        let (sb, cb) = (-(px * inverse_r), rho * inverse_r);
        let (sa, ca) = (py * inverse_rho, -(pz * inverse_rho));
        // The rows of R_s = Rx(alpha) Ry(beta), as in `shin_rotation`.
        let (sa_sb, sa_cb, ca_sb, ca_cb) = (sa * sb, sa * cb, ca * sb, ca * cb);
        let length = |e: &Vector3<f64>, a: &Vector3<f64>| {
            let bx = (px + cb.scale(e.x) + sb.scale(e.z)).offset(-a.x);
            let by = (py + sa_sb.scale(e.x) + ca.scale(e.y) - sa_cb.scale(e.z)).offset(-a.y);
            let bz = (pz - ca_sb.scale(e.x) + sa.scale(e.y) + ca_cb.scale(e.z)).offset(-a.z);
            (bx.square() + by.square() + bz.square()).sqrt()
        };
        let [e2, e3] = &self.ups_shin_joints_m;
        let [a2, a3] = &self.ups_hip_joints_m;
        [
            r.offset(self.up_screw_offset_m),
            length(e2, a2),
            length(e3, a3),
        ]
    }

    /// Screw lengths and their Jacobian `dL/dp` (rows L1, L2, L3).
    pub fn inverse_with_jacobian(
        &self,
        foot_m: &Vector3<f64>,
    ) -> Result<([f64; 3], Matrix3<f64>), KinematicsError> {
        if !(foot_m.x.is_finite() && foot_m.y.is_finite() && foot_m.z.is_finite()) {
            return Err(KinematicsError::NotFinite((*foot_m).into()));
        }
        let shin = Self::shin_frame(foot_m)?;
        let r = foot_m.norm();
        let mut screws = [r + self.up_screw_offset_m, 0.0, 0.0];
        let mut jacobian = Matrix3::zeros();
        jacobian.set_row(0, &(foot_m / r).transpose());
        for k in 0..2 {
            let e = self.ups_shin_joints_m[k];
            let strut = foot_m + shin.rotation * e - self.ups_hip_joints_m[k];
            let length = strut.norm();
            let u = strut / length;
            let row = u
                + shin.grad_alpha * u.dot(&(shin.d_alpha * e))
                + shin.grad_beta * u.dot(&(shin.d_beta * e));
            screws[k + 1] = length;
            jacobian.set_row(k + 1, &row.transpose());
        }
        Ok((screws, jacobian))
    }

    /// Centres `B_2`, `B_3` of the spherical joints on the shin, leg frame.
    pub fn spherical_joints(
        &self,
        foot_m: &Vector3<f64>,
    ) -> Result<[Vector3<f64>; 2], KinematicsError> {
        let (rotation, _, _) = Self::shin_rotation(foot_m)?;
        Ok(self.ups_shin_joints_m.map(|e| foot_m + rotation * e))
    }

    /// Every joint centre at a foot position, leg frame: the hip (the UP chain's universal
    /// joint, the origin), the two UPS universal joints, the two spherical joints, the foot tip.
    pub fn joint_points(
        &self,
        foot_m: &Vector3<f64>,
    ) -> Result<[Vector3<f64>; 6], KinematicsError> {
        self.inverse(foot_m)?;
        let shin = self.spherical_joints(foot_m)?;
        Ok([
            Vector3::zeros(),
            self.ups_hip_joints_m[0],
            self.ups_hip_joints_m[1],
            shin[0],
            shin[1],
            *foot_m,
        ])
    }

    /// Whether every screw length is within its bounds (inclusive).
    pub fn screws_in_bounds(&self, screws_m: &[f64; 3]) -> bool {
        (0..3).all(|k| screws_m[k] >= self.screw_min_m[k] && screws_m[k] <= self.screw_max_m[k])
    }

    /// How far the screws are inside their bounds (negative: the worst violation), metres.
    pub fn screw_bound_slack_m(&self, screws_m: &[f64; 3]) -> f64 {
        (0..3)
            .map(|k| (screws_m[k] - self.screw_min_m[k]).min(self.screw_max_m[k] - screws_m[k]))
            .fold(f64::INFINITY, f64::min)
    }

    /// Whether a leg-frame foot position is in the true workspace (every screw within bounds).
    pub fn in_workspace(&self, foot_m: &Vector3<f64>) -> bool {
        self.inverse(foot_m)
            .map(|s| self.screws_in_bounds(&s))
            .unwrap_or(false)
    }

    /// Numerical forward kinematics: Newton's method on the inverse kinematics with its Jacobian,
    /// from `initial_guess_m` (a foot position below the hip). Converges to 1e-12 m in screw length.
    pub fn forward_from(
        &self,
        screws_m: &[f64; 3],
        initial_guess_m: &Vector3<f64>,
    ) -> Result<Vector3<f64>, KinematicsError> {
        const MAX_ITERATIONS: usize = 50;
        const TOLERANCE_M: f64 = 1e-12;
        let no_convergence = |residual_m: f64, iterations: usize| KinematicsError::NoConvergence {
            screws_m: *screws_m,
            residual_m,
            iterations,
        };
        if screws_m.iter().any(|s| !s.is_finite()) {
            return Err(no_convergence(f64::NAN, 0));
        }
        let target = Vector3::from(*screws_m);
        let mut p = *initial_guess_m;
        let (s, mut jacobian) = self.inverse_with_jacobian(&p)?;
        let mut residual = Vector3::from(s) - target;
        for iteration in 1..=MAX_ITERATIONS {
            let residual_norm = residual.amax();
            if residual_norm < TOLERANCE_M {
                return Ok(p);
            }
            let step = jacobian
                .lu()
                .solve(&residual)
                .ok_or_else(|| no_convergence(residual_norm, iteration))?;
            // Backtracking keeps Newton from jumping to the mirror solution above the hip.
            let mut scale = 1.0;
            loop {
                let candidate = p - step * scale;
                match self.inverse_with_jacobian(&candidate) {
                    Ok((s, j)) if candidate.z < 0.0 => {
                        let new_residual = Vector3::from(s) - target;
                        if new_residual.amax() < residual_norm || scale < 1e-3 {
                            p = candidate;
                            residual = new_residual;
                            jacobian = j;
                            break;
                        }
                    }
                    _ if scale < 1e-3 => return Err(no_convergence(residual_norm, iteration)),
                    _ => {}
                }
                scale *= 0.5;
            }
        }
        Err(no_convergence(residual.amax(), MAX_ITERATIONS))
    }

    /// Forward kinematics from a guess straight below the hip at the UP screw's reach.
    pub fn forward(&self, screws_m: &[f64; 3]) -> Result<Vector3<f64>, KinematicsError> {
        let reach = screws_m[0] - self.up_screw_offset_m;
        self.forward_from(screws_m, &Vector3::new(0.0, 0.0, -reach.max(0.1)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn leg() -> LegGeometry {
        crate::robot::tests::test_robot().leg.clone()
    }

    #[test]
    fn up_screw_is_hip_distance_plus_offset() {
        let leg = leg();
        let p = Vector3::new(0.1, 0.05, -0.7);
        let s = leg.inverse(&p).unwrap();
        assert!((s[0] - (p.norm() + leg.up_screw_offset_m)).abs() < 1e-15);
    }

    #[test]
    fn vertical_shin_puts_spherical_joints_straight_above_the_foot() {
        // With the shin vertical R_s = I, so B_k = p + e_k exactly.
        let leg = leg();
        let p = Vector3::new(0.0, 0.0, -0.7);
        let s = leg.inverse(&p).unwrap();
        for k in 0..2 {
            let expected = (p + leg.ups_shin_joints_m[k] - leg.ups_hip_joints_m[k]).norm();
            assert!((s[k + 1] - expected).abs() < 1e-15);
        }
    }

    #[test]
    fn column_inverse_equals_the_single_inverse_and_flags_singular_points() {
        let leg = leg();
        let points = [
            Vector3::new(0.1, 0.05, -0.7),
            Vector3::new(-0.2, -0.1, -0.55),
            Vector3::new(0.25, 0.2, -0.8),
            Vector3::new(0.3, 0.0, 0.0), // singular: shin along leg x
            Vector3::new(f64::NAN, 0.0, -0.7),
        ];
        let (x, y, z): (Vec<f64>, Vec<f64>, Vec<f64>) =
            points.iter().map(|p| (p.x, p.y, p.z)).fold(
                (vec![], vec![], vec![]),
                |(mut a, mut b, mut c), (x, y, z)| {
                    a.push(x);
                    b.push(y);
                    c.push(z);
                    (a, b, c)
                },
            );
        let mut out = [vec![0.0; 5], vec![0.0; 5], vec![0.0; 5]];
        let [o1, o2, o3] = &mut out;
        leg.inverse_columns(&x, &y, &z, [o1, o2, o3]);
        for (k, p) in points.iter().enumerate() {
            match leg.inverse(p) {
                Ok(s) => {
                    for axis in 0..3 {
                        assert!((out[axis][k] - s[axis]).abs() < 1e-12, "{p} L{}", axis + 1);
                    }
                }
                Err(_) => assert!((0..3).any(|axis| !out[axis][k].is_finite()), "{p}"),
            }
        }
    }

    #[test]
    fn jacobian_matches_central_differences() {
        let leg = leg();
        for p in [
            Vector3::new(0.12, 0.03, -0.65),
            Vector3::new(-0.1, -0.08, -0.8),
            Vector3::new(0.2, 0.1, -0.55),
        ] {
            let (_, jacobian) = leg.inverse_with_jacobian(&p).unwrap();
            let h = 1e-6;
            for axis in 0..3 {
                let mut dp = Vector3::zeros();
                dp[axis] = h;
                let plus = leg.inverse(&(p + dp)).unwrap();
                let minus = leg.inverse(&(p - dp)).unwrap();
                for k in 0..3 {
                    let numeric = (plus[k] - minus[k]) / (2.0 * h);
                    assert!(
                        (numeric - jacobian[(k, axis)]).abs() < 1e-7,
                        "dL{}/dp{axis}: {numeric} vs {}",
                        k + 1,
                        jacobian[(k, axis)]
                    );
                }
            }
        }
    }

    #[test]
    fn a_part_is_sampled_from_its_upper_end_to_its_foot_assembly() {
        let joints = [
            Vector3::zeros(),
            Vector3::new(-0.65, 0.12, 0.25),
            Vector3::new(-0.65, -0.12, 0.25),
            Vector3::new(0.1, 0.04, -0.45),
            Vector3::new(0.1, -0.04, -0.45),
            Vector3::new(0.1, 0.0, -0.7),
        ];
        let [shin, a2, a3] = LegPart::of_joints(&joints);
        assert_eq!(
            (shin.name, a2.name, a3.name),
            ("shin", "actuator 2", "actuator 3")
        );
        let points: Vec<Vector3<f64>> = shin.axis_points(0.02).collect();
        assert_eq!(points[0], joints[0]);
        // The last point is the foot assembly's length short of the foot tip, on the axis.
        let last = points.last().unwrap();
        assert!(((joints[5] - last).norm() - FOOT_ASSEMBLY_M).abs() < 1e-12);
        for pair in points.windows(2) {
            assert!((pair[1] - pair[0]).norm() <= 0.02 + 1e-12);
        }
        // A screw is sampled to its spherical joint.
        let last = a2.axis_points(0.02).last().unwrap();
        assert!((last - joints[3]).norm() < 1e-12);
    }

    #[test]
    fn singular_and_non_finite_feet_are_errors() {
        let leg = leg();
        assert!(matches!(
            leg.inverse(&Vector3::zeros()),
            Err(KinematicsError::Singular(_))
        ));
        assert!(matches!(
            leg.inverse(&Vector3::new(0.5, 0.0, 0.0)),
            Err(KinematicsError::Singular(_))
        ));
        assert!(matches!(
            leg.inverse(&Vector3::new(f64::NAN, 0.0, -0.7)),
            Err(KinematicsError::NotFinite(_))
        ));
    }

    #[test]
    fn forward_kinematics_reports_unreachable_screws() {
        let leg = leg();
        // L1 far shorter than any reachable combination with long UPS screws.
        let err = leg.forward(&[0.3, 1.6, 1.6]).unwrap_err();
        assert!(
            matches!(err, KinematicsError::NoConvergence { .. }),
            "{err}"
        );
    }

    proptest::proptest! {
        /// Along a foot path through the workspace, the screw-length jets over a time interval
        /// hold every sampled length and every finite-difference rate and acceleration, and the
        /// instant (dual) rate matches the finite difference.
        #[test]
        fn screw_jets_enclose_the_lengths_and_their_rates_along_a_path(
            start in proptest::array::uniform3(-0.15f64..0.15),
            velocity in proptest::array::uniform3(-0.2f64..0.2),
            t0 in 0.0f64..1.0,
            width in 1e-3f64..0.3,
        ) {
            use crate::interval::{Dual, Jet, Scalar};
            let leg = leg();
            let base = Vector3::new(start[0], start[1], start[2] - 0.75);
            let v = Vector3::from(velocity);
            // A curved path: p(t) = base + v t + (v.yzx) t^2 / 2.
            let curve = Vector3::new(v.y, v.z, v.x);
            let at = |t: f64| base + v * t + curve * (0.5 * t * t);
            let path = |t: Jet| -> [Jet; 3] {
                std::array::from_fn(|r| t.square().scale(0.5 * curve[r]) + t.affine(base[r], v[r]))
            };
            let t1 = t0 + width;
            let jets = leg.screw_lengths(path(Jet::time(t0, t1)));
            let h = width / 32.0;
            for k in 1..32 {
                let t = t0 + k as f64 * h;
                let [a, b, c] = [t - h, t, t + h].map(|t| leg.inverse(&at(t)).unwrap());
                let tm = Dual::time(t);
                let duals = leg.screw_lengths([0, 1, 2].map(|r| {
                    tm.square().scale(0.5 * curve[r]) + tm.affine(base[r], v[r])
                }));
                for s in 0..3 {
                    proptest::prop_assert!(jets[s].value.contains(b[s]));
                    let rate = (c[s] - a[s]) / (2.0 * h);
                    let accel = (c[s] - 2.0 * b[s] + a[s]) / (h * h);
                    let noise = 1e-14 / (h * h);
                    proptest::prop_assert!(jets[s].rate.lo - 1e-12 <= rate && rate <= jets[s].rate.hi + 1e-12);
                    proptest::prop_assert!(jets[s].accel.lo - noise <= accel && accel <= jets[s].accel.hi + noise);
                    proptest::prop_assert!((duals[s].value - b[s]).abs() < 1e-12);
                    proptest::prop_assert!((duals[s].rate - rate).abs() < 1e-6 + 1e-3 * rate.abs() + h);
                }
            }
        }
    }
}
