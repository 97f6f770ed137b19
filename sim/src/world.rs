//! The simulated robot in its world, quasi-static (section 5 of the paper simulates the same
//! way): feet in contact stay where they touched down; the body pose is the least-squares rigid
//! fit of the stance legs' forward-kinematics feet (from the drives' actual screw lengths) to
//! their contact points; swing feet follow by forward kinematics. A foot touches down when it
//! reaches the terrain and lifts off when its leg pulls it up. The weight is shared among the
//! stance feet by static equilibrium on stiff feet (each a vertical spring, so that a foot
//! pressed past its contact carries more), which gives each screw its load through the leg
//! Jacobian, and so each drive its current.
//!
//! Every observation carries the world's own checks, independent of the planner: the stability
//! margin of the COG over the actual support polygon, collisions of the true leg geometry (shin
//! and actuators) and of the body with the terrain, foot penetration, screw bounds, and feet on
//! an edge or a steep cell.

use hexapod_model::geometry::margin_in_hull;
use hexapod_model::pose::fit_rigid;
use hexapod_model::{BodyPose, KinematicsError, LegId, LegPart, Screws, YawPitchRoll};
use hexapod_terrain::HeightField;
use nalgebra::{Matrix3, Vector2, Vector3};
use thiserror::Error;

use crate::truth::TrueRobot;

/// Standard gravity, m/s^2.
pub const GRAVITY_M_S2: f64 = 9.81;
/// A swing foot this close above the terrain (or below it) touches down.
pub const TOUCHDOWN_M: f64 = 0.0005;
/// One of four or more feet on the ground that the others would hold this far above its
/// contact point carries nothing and lifts off. Below it the foot still bears load through the
/// compliance of the foot pad, the ground and the leg (a press of a millimetre or so past a
/// touchdown does not lift a real robot off its other feet); above the touchdown band, so that
/// a foot just down does not come off again.
pub const UNLOADED_M: f64 = 0.002;
/// Vertical stiffness of a foot on the ground (pad, leg structure and ground together): a
/// millimetre per kilonewton, so the robot's weight on three feet deflects each by under a
/// millimetre.
pub const FOOT_STIFFNESS_N_PER_M: f64 = 1.0e6;
/// Horizontal stiffness of a foot on the ground (the leg's bending, the pad's shear): a foot
/// the rigid fit holds this many metres from its contact point pushes on it sideways with
/// this force per metre, 5 mm per kilonewton.
pub const FOOT_SHEAR_STIFFNESS_N_PER_M: f64 = 2.0e5;
/// Height spread under a foot beyond which it stands on an edge.
pub const EDGE_SPREAD_M: f64 = 0.02;
/// Leg segments are sampled at this spacing for collisions.
const SAMPLE_SPACING_M: f64 = 0.02;
/// Depth below the terrain tolerated before a body part counts as colliding (the terrain
/// model's own interpolation), as the planner's validation counts it.
const COLLISION_TOLERANCE_M: f64 = hexapod_model::CONTACT_TOLERANCE_M;

#[derive(Debug, Clone, PartialEq, Error)]
pub enum WorldError {
    #[error("leg {leg}: {source}")]
    Kinematics {
        leg: u8,
        #[source]
        source: KinematicsError,
    },
    #[error("only {feet} feet on the ground (legs {in_contact:?}): the robot falls")]
    Falling { feet: usize, in_contact: Vec<u8> },
    #[error("the stance feet do not fix the body pose (collinear contacts)")]
    Degenerate,
    #[error("the start pose is off the terrain")]
    OffTerrain,
}

/// What the world checked in one observation.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Checks {
    /// Each colliding part, e.g. "leg 3 shin 0.012 m into the terrain".
    pub collisions: Vec<String>,
    /// The deepest foot below the terrain, metres (zero or more).
    pub penetration_m: f64,
    /// Each screw outside its bounds, e.g. "leg 2 L1 0.688 m outside [0.691, 1.091]".
    pub screw_violations: Vec<String>,
    /// Legs that touched down this observation on an edge or a steep cell.
    pub edge_touchdowns: Vec<u8>,
    /// Legs whose foot slipped this observation: its tangential load was over μ times its
    /// normal load.
    pub slips: Vec<u8>,
    /// How far each foot's contact point slid this observation, horizontally, metres.
    pub slid_m: [f64; 6],
}

/// The world as observed after one update.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    pub body: BodyPose,
    /// World foot positions, legs 1-6.
    pub feet_m: [Vector3<f64>; 6],
    pub contacts: [bool; 6],
    /// Compressive load on each screw, newtons.
    pub screw_loads_n: Screws,
    /// Signed distance of the COG's ground projection inside the support polygon of the feet in
    /// contact (negative outside).
    pub stability_margin_m: f64,
    /// The body is held on its stand (before the stand-up): the stand carries what the feet
    /// do not, so the margin is not yet a support's.
    pub on_stand: bool,
    pub checks: Checks,
}

/// The true robot and the true terrain.
#[derive(Debug, Clone)]
pub struct World {
    robot: TrueRobot,
    terrain: HeightField,
    contacts: [Option<Vector3<f64>>; 6],
    body: BodyPose,
    /// Where the stand holds the body, until the feet carry it.
    stand: Option<BodyPose>,
}

impl World {
    /// The robot on its stand at `(x, y)` facing `yaw_rad`, on the drives' screw readings
    /// given: level, its feet clear of the ground, the one nearest it `clearance_m` above.
    /// The stand holds the body there until the feet carry its weight with the COG over them
    /// (the stand-up), whatever the ground.
    pub fn on_stand(
        robot: TrueRobot,
        terrain: HeightField,
        x: f64,
        y: f64,
        yaw_rad: f64,
        screws: &Screws,
        clearance_m: f64,
    ) -> Result<Self, WorldError> {
        let (_, low) = lowest_level_pose(&robot, &terrain, x, y, yaw_rad, screws)?;
        let stand = BodyPose::new(low.position() + Vector3::z() * clearance_m, low.orientation);
        let mut world = Self {
            robot,
            terrain,
            contacts: [None; 6],
            body: stand,
            stand: Some(stand),
        };
        world.observe(screws)?;
        Ok(world)
    }

    /// The robot standing at `(x, y)` facing `yaw_rad` on the drives' screw readings given:
    /// level, as low as its feet allow, every foot within a millimetre of the terrain in
    /// contact.
    pub fn standing(
        robot: TrueRobot,
        terrain: HeightField,
        x: f64,
        y: f64,
        yaw_rad: f64,
        screws: &Screws,
    ) -> Result<Self, WorldError> {
        let (feet, body) = lowest_level_pose(&robot, &terrain, x, y, yaw_rad, screws)?;
        let mut contacts = [None; 6];
        for (i, f) in feet.iter().enumerate() {
            let g = body.body_to_ground(f);
            if g.z - height(&terrain, g.x, g.y) <= TOUCHDOWN_M {
                contacts[i] = Some(g);
            }
        }
        let mut world = Self {
            robot,
            terrain,
            contacts,
            body,
            stand: None,
        };
        world.observe(screws)?;
        Ok(world)
    }

    pub fn terrain(&self) -> &HeightField {
        &self.terrain
    }

    pub fn robot(&self) -> &TrueRobot {
        &self.robot
    }

    pub fn body(&self) -> &BodyPose {
        &self.body
    }

    /// Whether the stand still holds the body.
    pub fn is_on_stand(&self) -> bool {
        self.stand.is_some()
    }

    /// Update with the drives' screw readings: contacts, body pose, loads, checks.
    pub fn observe(&mut self, screws: &Screws) -> Result<Observation, WorldError> {
        let feet = feet_body(&self.robot, screws)?;
        // The COG in the body frame moves with the legs only: once for every pose tried.
        let cog_body = self.robot.cog_body(&feet);
        if let Some(stand) = self.stand {
            if let Some(observation) = self.observe_on_stand(stand, screws, &feet, &cog_body)? {
                return Ok(observation);
            }
        }
        let mut touched = [false; 6];
        // Contacts change a few at a time; settle them against the refitted pose: touchdowns
        // count at once, and then one foot that carries nothing lifts off before the pose is
        // fitted again, as a rigid robot comes off one foot at a time (a foot pressed past its
        // contact tilts the fit, and once one foot is free the others may well be back on
        // theirs).
        for _ in 0..12 {
            self.body = self.fit(&feet, None)?;
            let mut changed = false;
            for (i, f) in feet.iter().enumerate() {
                let g = self.body.body_to_ground(f);
                let ground = height(&self.terrain, g.x, g.y);
                if self.contacts[i].is_none() && g.z - ground <= TOUCHDOWN_M {
                    self.contacts[i] = Some(Vector3::new(g.x, g.y, ground));
                    touched[i] = true;
                    changed = true;
                }
            }
            if changed {
                continue;
            }
            if let Some(i) = self.unloaded_foot(&feet, &cog_body) {
                self.contacts[i] = None;
                changed = true;
            }
            if !changed {
                break;
            }
        }
        // Feet over their friction slide, the one most over first, and the body settles on
        // them again: a foot that gave way takes the strain off the others.
        let mut slips = Vec::new();
        let mut slid_m = [0.0; 6];
        for _ in 0..20 {
            let Some((i, contact)) = self.slipping_foot(&feet, &cog_body) else {
                break;
            };
            if let Some(before) = self.contacts[i] {
                slid_m[i] += (contact - before).xy().norm();
            }
            self.contacts[i] = Some(contact);
            if !slips.contains(&(i as u8 + 1)) {
                slips.push(i as u8 + 1);
            }
            self.body = self.fit(&feet, None)?;
        }
        slips.sort_unstable();
        let body = self.body;
        let feet_m = feet.map(|f| body.body_to_ground(&f));
        let contacts = self.contacts.map(|c| c.is_some());
        let cog = body.body_to_ground(&cog_body);
        let support: Vec<Vector2<f64>> = self
            .contacts
            .iter()
            .flatten()
            .map(|c| Vector2::new(c.x, c.y))
            .collect();
        let stability_margin_m = margin_in_hull(&Vector2::new(cog.x, cog.y), &support);
        let forces_n = self.contact_forces(&feet, &cog);
        let screw_loads_n = self.screw_loads(&feet, &forces_n)?;
        let mut checks = self.check(&self.robot.true_screws(screws), &feet_m, &touched)?;
        checks.slips = slips;
        checks.slid_m = slid_m;
        Ok(Observation {
            body,
            feet_m,
            contacts,
            screw_loads_n,
            stability_margin_m,
            on_stand: false,
            checks,
        })
    }

    /// The body held on its stand: feet touch down where they reach the ground and lift off
    /// where they are pulled clear of it, each pressed one carrying its spring's load (the
    /// stand the rest), no foot slides. The stand lets go, and `None` is returned for the
    /// free robot's observation, once three feet or more carry the whole weight with the COG
    /// over them.
    fn observe_on_stand(
        &mut self,
        stand: BodyPose,
        screws: &Screws,
        feet: &[Vector3<f64>; 6],
        cog_body: &Vector3<f64>,
    ) -> Result<Option<Observation>, WorldError> {
        self.body = stand;
        let mut touched = [false; 6];
        let mut forces_n = [0.0; 6];
        for (i, f) in feet.iter().enumerate() {
            let g = stand.body_to_ground(f);
            match self.contacts[i] {
                None => {
                    let ground = height(&self.terrain, g.x, g.y);
                    if g.z - ground <= TOUCHDOWN_M {
                        self.contacts[i] = Some(Vector3::new(g.x, g.y, ground));
                        touched[i] = true;
                    }
                }
                Some(c) if g.z - c.z > UNLOADED_M => self.contacts[i] = None,
                Some(_) => {}
            }
            if let Some(c) = self.contacts[i] {
                forces_n[i] = FOOT_STIFFNESS_N_PER_M * (c.z - g.z).max(0.0);
            }
        }
        let cog = stand.body_to_ground(cog_body);
        let support: Vec<Vector2<f64>> = self
            .contacts
            .iter()
            .flatten()
            .map(|c| Vector2::new(c.x, c.y))
            .collect();
        let stability_margin_m = if support.len() >= 3 {
            margin_in_hull(&Vector2::new(cog.x, cog.y), &support)
        } else {
            f64::NEG_INFINITY
        };
        let weight_n = self.robot.body.total_mass_kg * GRAVITY_M_S2;
        if support.len() >= 3
            && forces_n.iter().sum::<f64>() >= weight_n
            && stability_margin_m > 0.0
        {
            self.stand = None;
            return Ok(None);
        }
        let screw_loads_n = self.screw_loads(feet, &forces_n)?;
        let feet_m = feet.map(|f| stand.body_to_ground(&f));
        let checks = self.check(&self.robot.true_screws(screws), &feet_m, &touched)?;
        Ok(Some(Observation {
            body: stand,
            feet_m,
            contacts: self.contacts.map(|c| c.is_some()),
            screw_loads_n,
            stability_margin_m,
            on_stand: true,
            checks,
        }))
    }

    /// A foot in contact that carries nothing, to lift off: the others (three at least) would
    /// hold the body with it more than [`UNLOADED_M`] above its contact point, and with the
    /// COG over their support polygon. A leg pulling its foot up so unloads it at once instead
    /// of dragging the body down onto the rest; a foot the COG needs stays, and the body tips
    /// onto it, as long as it is pulled up, until another foot comes down. Of several, the
    /// one the fit of all holds highest.
    fn unloaded_foot(&self, feet: &[Vector3<f64>; 6], cog_body: &Vector3<f64>) -> Option<usize> {
        let mut candidates: Vec<(usize, f64)> = feet
            .iter()
            .zip(&self.contacts)
            .enumerate()
            .filter_map(|(i, (f, c))| c.map(|c| (i, self.body.body_to_ground(f).z - c.z)))
            .collect();
        if candidates.len() <= 3 {
            return None;
        }
        candidates.sort_by(|a, b| b.1.total_cmp(&a.1));
        candidates.into_iter().map(|(i, _)| i).find(|&i| {
            let Ok(others) = self.fit(feet, Some(i)) else {
                // The others on a line do not hold the body.
                return false;
            };
            let contact = self.contacts[i].expect("a foot in contact");
            if others.body_to_ground(&feet[i]).z - contact.z <= UNLOADED_M {
                return false;
            }
            let cog = others.body_to_ground(cog_body);
            let support: Vec<Vector2<f64>> = (0..6)
                .filter(|k| *k != i)
                .filter_map(|k| self.contacts[k].map(|c| Vector2::new(c.x, c.y)))
                .collect();
            margin_in_hull(&Vector2::new(cog.x, cog.y), &support) > 0.0
        })
    }

    /// The rigid fit of the stance feet (body frame) to their contact points, leaving out leg
    /// index `without` if given.
    fn fit(
        &self,
        feet: &[Vector3<f64>; 6],
        without: Option<usize>,
    ) -> Result<BodyPose, WorldError> {
        let (body_points, ground_points): (Vec<_>, Vec<_>) = feet
            .iter()
            .zip(&self.contacts)
            .enumerate()
            .filter(|(i, _)| Some(*i) != without)
            .filter_map(|(_, (f, c))| c.map(|c| (*f, c)))
            .unzip();
        if body_points.len() < 3 {
            return Err(WorldError::Falling {
                feet: body_points.len(),
                in_contact: (0..6u8)
                    .filter(|i| self.contacts[usize::from(*i)].is_some())
                    .map(|i| i + 1)
                    .collect(),
            });
        }
        let weights = vec![1.0; body_points.len()];
        let (rotation, position) =
            fit_rigid(&body_points, &ground_points, &weights).ok_or(WorldError::Degenerate)?;
        Ok(BodyPose::new(
            position,
            YawPitchRoll::from_rotation(&rotation),
        ))
    }

    /// Vertical contact forces balancing the weight (none pulling), legs 1-6.
    ///
    /// Four or more feet are statically indeterminate; each foot is taken as a vertical spring
    /// of [`FOOT_STIFFNESS_N_PER_M`] deflected by how far the fitted pose holds it below its
    /// contact point (`d`, negative above it), and the body as sinking and tilting on them
    /// until they balance the weight: `F = k d + A^T lambda` with `A F = W (1, x_c, y_c)`
    /// (rows 1, x, y of the feet). A foot pressed past its touchdown so carries more than the
    /// others, as on a real robot (with `d = 0` this is the least-norm distribution, which
    /// gave a pressed foot no more load than a resting one, so that a landing foot could press
    /// on undetected until it had tipped the robot off another). Three feet carry what statics
    /// alone gives them. A foot that would pull is dropped and the rest solved again.
    fn contact_forces(&self, feet: &[Vector3<f64>; 6], cog: &Vector3<f64>) -> [f64; 6] {
        let weight_n = self.robot.body.total_mass_kg * GRAVITY_M_S2;
        let mut active: Vec<usize> = (0..6).filter(|i| self.contacts[*i].is_some()).collect();
        let mut forces = [0.0; 6];
        // Each foot's spring force at the fitted pose, once: the active set only drops feet.
        let spring_n: [f64; 6] = std::array::from_fn(|i| {
            self.contacts[i].map_or(0.0, |c| {
                FOOT_STIFFNESS_N_PER_M * (c.z - self.body.body_to_ground(&feet[i]).z)
            })
        });
        while !active.is_empty() {
            let n = active.len();
            let a = nalgebra::DMatrix::from_fn(3, n, |r, k| {
                let c = self.contacts[active[k]].expect("active contact");
                [1.0, c.x, c.y][r]
            });
            let spring = nalgebra::DVector::from_iterator(n, active.iter().map(|&i| spring_n[i]));
            let b = nalgebra::DVector::from_vec(vec![weight_n, weight_n * cog.x, weight_n * cog.y]);
            let solution = (&a * a.transpose())
                .pseudo_inverse(1e-12)
                .map(|inv| &spring + a.transpose() * inv * (&b - &a * &spring))
                .unwrap_or_else(|_| nalgebra::DVector::from_element(n, weight_n / n as f64));
            // The foot pulling hardest goes first.
            let pulling = (0..n)
                .filter(|k| solution[*k] < 0.0)
                .min_by(|x, y| solution[*x].total_cmp(&solution[*y]));
            if let Some(k) = pulling {
                active.remove(k);
                continue;
            }
            for (k, i) in active.iter().enumerate() {
                forces[*i] = solution[k];
            }
            break;
        }
        forces
    }

    /// Coulomb friction at the feet, quasi-statically: a foot in contact that the fitted pose
    /// holds a distance `r` from its contact point pushes on it sideways with the shear
    /// stiffness times `r`; over `mu N` it slides along `r` until the force is `mu N`. The foot
    /// most over its friction, and its contact point after the slide.
    fn slipping_foot(
        &self,
        feet: &[Vector3<f64>; 6],
        cog_body: &Vector3<f64>,
    ) -> Option<(usize, Vector3<f64>)> {
        let mu = self.robot.friction_coefficient;
        if !mu.is_finite() {
            return None;
        }
        let cog = self.body.body_to_ground(cog_body);
        let forces_n = self.contact_forces(feet, &cog);
        let mut worst: Option<(f64, usize, Vector3<f64>)> = None;
        for i in 0..6 {
            let Some(contact) = self.contacts[i] else {
                continue;
            };
            let foot = self.body.body_to_ground(&feet[i]);
            let r = Vector2::new(foot.x - contact.x, foot.y - contact.y);
            let shear_n = FOOT_SHEAR_STIFFNESS_N_PER_M * r.norm();
            let hold_n = mu * forces_n[i].max(0.0);
            // A micrometre's shear is the fit's rounding, not a slip.
            if shear_n <= hold_n + FOOT_SHEAR_STIFFNESS_N_PER_M * 1e-6 {
                continue;
            }
            let over = shear_n / hold_n.max(1e-9);
            let slide = r * (1.0 - hold_n / shear_n);
            let (x, y) = (contact.x + slide.x, contact.y + slide.y);
            let z = height(&self.terrain, x, y);
            if z.is_finite() && worst.is_none_or(|(o, _, _)| over > o) {
                worst = Some((over, i, Vector3::new(x, y, z)));
            }
        }
        worst.map(|(_, i, c)| (i, c))
    }

    /// Contact forces mapped to screw loads by each leg's Jacobian: `F = J^T tau` for foot
    /// force `F` and screw forces `tau`.
    fn screw_loads(
        &self,
        feet: &[Vector3<f64>; 6],
        forces: &[f64; 6],
    ) -> Result<Screws, WorldError> {
        let mut loads = [[0.0; 3]; 6];
        for leg in LegId::all() {
            let i = leg.index();
            if forces[i] == 0.0 {
                continue;
            }
            let hip = self.robot.hip(leg);
            let jacobian =
                self.robot
                    .jacobian(leg, &feet[i])
                    .map_err(|source| WorldError::Kinematics {
                        leg: leg.number(),
                        source,
                    })?;
            // The ground pushes the foot up; in the leg frame.
            let to_leg: Matrix3<f64> =
                (self.body.orientation.rotation() * hip.rotation()).transpose();
            let force_leg = to_leg * Vector3::new(0.0, 0.0, forces[i]);
            if let Some(tau) = jacobian.transpose().lu().solve(&force_leg) {
                // Pushing the foot towards the hip compresses the screws.
                loads[i] = [-tau.x, -tau.y, -tau.z];
            }
        }
        Ok(loads)
    }

    /// The world's checks at the true screw lengths `screws`.
    fn check(
        &self,
        screws: &Screws,
        feet_m: &[Vector3<f64>; 6],
        touched: &[bool; 6],
    ) -> Result<Checks, WorldError> {
        let mut checks = Checks::default();
        for leg in LegId::all() {
            let i = leg.index();
            let n = leg.number();
            let leg_geometry = self.robot.leg(leg);
            for (s, &length) in screws[i].iter().enumerate() {
                let (lo, hi) = (leg_geometry.screw_min_m[s], leg_geometry.screw_max_m[s]);
                if !(lo - 1e-6..=hi + 1e-6).contains(&length) {
                    checks.screw_violations.push(format!(
                        "leg {n} L{} {length:.4} m outside [{lo}, {hi}]",
                        s + 1
                    ));
                }
            }
            let foot = feet_m[i];
            let below = height(&self.terrain, foot.x, foot.y) - foot.z;
            checks.penetration_m = checks.penetration_m.max(below);
            if touched[i] && self.spread_under(&foot) > EDGE_SPREAD_M {
                checks.edge_touchdowns.push(n);
            }
            // The true leg: the shin and the two actuators, as the true robot's joint centres
            // give them.
            let joints = self
                .robot
                .joint_points_body(leg, &self.body.ground_to_body(&foot))
                .map_err(|source| WorldError::Kinematics { leg: n, source })?
                .map(|p| self.body.body_to_ground(&p));
            let radius = self.robot.shin_radius_m;
            for part in LegPart::of_joints(&joints) {
                let depth = part
                    .axis_points(SAMPLE_SPACING_M)
                    .map(|p| height(&self.terrain, p.x, p.y) - p.z)
                    .fold(f64::NEG_INFINITY, f64::max)
                    + radius;
                if depth > COLLISION_TOLERANCE_M {
                    checks.collisions.push(format!(
                        "leg {n} {} {depth:.3} m into the terrain",
                        part.name
                    ));
                }
            }
        }
        // The body: its underside on a grid.
        let b = &self.robot.body;
        let mut deepest = f64::NEG_INFINITY;
        for u in 0..=8 {
            for v in 0..=4 {
                let p = Vector3::new(
                    (f64::from(u) / 8.0 - 0.5) * b.length_m,
                    (f64::from(v) / 4.0 - 0.5) * b.width_m,
                    -0.5 * b.height_m,
                );
                let g = self.body.body_to_ground(&p);
                deepest = deepest.max(height(&self.terrain, g.x, g.y) - g.z);
            }
        }
        if deepest > COLLISION_TOLERANCE_M {
            checks
                .collisions
                .push(format!("body {deepest:.3} m into the terrain"));
        }
        Ok(checks)
    }

    /// Height spread of the terrain under a foot tip.
    fn spread_under(&self, foot: &Vector3<f64>) -> f64 {
        let r = (0.5 * self.robot.foot_tip_diameter_m).max(0.02);
        let heights: Vec<f64> = [(0.0, 0.0), (r, 0.0), (-r, 0.0), (0.0, r), (0.0, -r)]
            .iter()
            .map(|(dx, dy)| height(&self.terrain, foot.x + dx, foot.y + dy))
            .collect();
        let max = heights.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let min = heights.iter().copied().fold(f64::INFINITY, f64::min);
        max - min
    }
}

/// The robot's feet (body frame) on the screws given, and the body level at `(x, y)` facing
/// `yaw_rad` as low as they allow: the foot nearest the terrain touches it.
fn lowest_level_pose(
    robot: &TrueRobot,
    terrain: &HeightField,
    x: f64,
    y: f64,
    yaw_rad: f64,
    screws: &Screws,
) -> Result<([Vector3<f64>; 6], BodyPose), WorldError> {
    let orientation = YawPitchRoll::new(yaw_rad, 0.0, 0.0);
    let feet = feet_body(robot, screws)?;
    let level = BodyPose::new(Vector3::new(x, y, 0.0), orientation);
    let mut z = f64::NEG_INFINITY;
    for f in &feet {
        let g = level.body_to_ground(f);
        let ground = height(terrain, g.x, g.y);
        if !ground.is_finite() {
            return Err(WorldError::OffTerrain);
        }
        z = z.max(ground - g.z);
    }
    Ok((feet, BodyPose::new(Vector3::new(x, y, z), orientation)))
}

/// Terrain height, or minus infinity off the terrain (no ground there).
fn height(terrain: &HeightField, x: f64, y: f64) -> f64 {
    terrain.height_at(x, y).unwrap_or(f64::NEG_INFINITY)
}

fn feet_body(robot: &TrueRobot, screws: &Screws) -> Result<[Vector3<f64>; 6], WorldError> {
    robot
        .feet_body(screws)
        .map_err(|(leg, source)| WorldError::Kinematics {
            leg: leg.number(),
            source,
        })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_model::{model, standstill};
    use hexapod_model::RobotModel;

    fn flat() -> HeightField {
        HeightField::from_fn(-2.0, -2.0, 0.025, 160, 160, |_, _| 0.0).unwrap()
    }

    #[test]
    fn standing_on_flat_ground_all_six_feet_carry_the_weight() {
        let m = model();
        let screws = standstill(&m);
        let mut world =
            World::standing(TrueRobot::exact(&m), flat(), 0.0, 0.0, 0.0, &screws).unwrap();
        let o = world.observe(&screws).unwrap();
        assert_eq!(o.contacts, [true; 6]);
        assert!((o.body.position_m[2] - m.standstill_height_m()).abs() < 1e-6);
        for f in &o.feet_m {
            assert!(f.z.abs() < 1e-6, "foot at {f}");
        }
        // The COG over the six feet: its margin is that of the hexagon (hand check: the
        // nearest edge is the front or rear pair's, or a side pair's).
        let feet: Vec<Vector2<f64>> = o.feet_m.iter().map(|f| Vector2::new(f.x, f.y)).collect();
        let expected = margin_in_hull(&Vector2::new(0.0, 0.0), &feet);
        assert!((o.stability_margin_m - expected).abs() < 1e-6);
        assert!(o.stability_margin_m > 0.2);
        // Loads: compressive, the same on mirrored legs, and the vertical forces they balance
        // carry the weight.
        for leg in LegId::all() {
            let (a, b) = (
                o.screw_loads_n[leg.index()],
                o.screw_loads_n[leg.mirror().index()],
            );
            assert!(a[0] > 0.0, "leg {} L1 {}", leg.number(), a[0]);
            for s in 0..3 {
                assert!((a[s] - b[s]).abs() < 1e-6 * a[0].abs().max(1.0));
            }
        }
        assert!(o.checks.collisions.is_empty(), "{:?}", o.checks.collisions);
        assert!(o.checks.screw_violations.is_empty());
        assert!(o.checks.penetration_m < 1e-6);
    }

    #[test]
    fn lifting_a_tripod_leaves_three_contacts_and_the_body_in_place() {
        let m = model();
        let mut screws = standstill(&m);
        let mut world =
            World::standing(TrueRobot::exact(&m), flat(), 0.0, 0.0, 0.0, &screws).unwrap();
        let before = *world.body();
        for leg in LegId::tripod_legs(0) {
            // 5 cm up: the foot position's L1 is its distance from the hip plus the offset.
            let mut foot = m.rcmkm_leg_m;
            foot.z += 0.05;
            screws[leg.index()] = m.screws_from_leg(&foot).unwrap();
        }
        let o = world.observe(&screws).unwrap();
        let up: Vec<bool> = LegId::all().map(|l| !o.contacts[l.index()]).collect();
        let expected: Vec<bool> = LegId::all().map(|l| l.tripod() == 0).collect();
        assert_eq!(up, expected);
        assert!((o.body.position() - before.position()).norm() < 1e-9);
        for leg in LegId::tripod_legs(0) {
            assert!((o.feet_m[leg.index()].z - 0.05).abs() < 1e-6);
            assert_eq!(o.screw_loads_n[leg.index()], [0.0; 3]);
        }
        // Three legs now carry the weight: more load each than when six did.
        assert!(o.stability_margin_m > 0.0 && o.stability_margin_m < 0.3);
    }

    #[test]
    fn extending_the_stance_legs_raises_the_body() {
        let m = model();
        let mut screws = standstill(&m);
        let mut world =
            World::standing(TrueRobot::exact(&m), flat(), 0.0, 0.0, 0.0, &screws).unwrap();
        for s in &mut screws {
            let mut foot = m.rcmkm_leg_m;
            foot.z -= 0.03;
            *s = m.screws_from_leg(&foot).unwrap();
        }
        let o = world.observe(&screws).unwrap();
        assert_eq!(o.contacts, [true; 6]);
        assert!((o.body.position_m[2] - (m.standstill_height_m() + 0.03)).abs() < 1e-6);
    }

    #[test]
    fn a_tripod_lifting_slowly_comes_off_at_once_without_pressing_the_others_in() {
        // The swing of eq. (23) starts at zero speed: the legs shorten a fraction of a
        // millimetre a cycle. A leg that pulls its foot up unloads it: the body stays on the
        // other feet, none of them pressed into the ground beyond the compliance band, and
        // the foot is off within twice UNLOADED_M plus a cycle's rise.
        let m = model();
        let mut screws = standstill(&m);
        let mut world =
            World::standing(TrueRobot::exact(&m), flat(), 0.0, 0.0, 0.0, &screws).unwrap();
        let rise_m = 0.0002;
        for k in 1..=50 {
            let lift_m = rise_m * f64::from(k);
            for leg in LegId::tripod_legs(0) {
                let mut foot = m.rcmkm_leg_m;
                foot.z += lift_m;
                screws[leg.index()] = m.screws_from_leg(&foot).unwrap();
            }
            let o = world.observe(&screws).unwrap();
            for leg in LegId::tripod_legs(1) {
                let z = o.feet_m[leg.index()].z;
                // Pressed in by less than the compliance band (the rigid fit's share of the
                // lift before the feet come off), not by the lift itself.
                assert!(
                    z > -UNLOADED_M,
                    "lift {lift_m} m: stance leg {} at {z} m",
                    leg.number()
                );
            }
            if lift_m > 2.0 * UNLOADED_M + rise_m {
                for leg in LegId::tripod_legs(0) {
                    assert!(
                        !o.contacts[leg.index()],
                        "lift {lift_m} m: leg {} on",
                        leg.number()
                    );
                }
            }
        }
    }

    #[test]
    fn a_foot_the_cog_needs_stays_down_and_the_body_tips_onto_it() {
        // On legs 1, 3, 4, 5 (2 and 6 lifted): without the left front foot (leg 1) the COG
        // would be off the support of the rear and middle feet, so pulling leg 1 up does not
        // lift it: the robot pitches forward onto it instead.
        let m = model();
        let mut screws = standstill(&m);
        let mut world =
            World::standing(TrueRobot::exact(&m), flat(), 0.0, 0.0, 0.0, &screws).unwrap();
        let lifted = |screws: &mut Screws, leg: u8, up_m: f64| {
            let mut foot = m.rcmkm_leg_m;
            foot.z += up_m;
            screws[usize::from(leg - 1)] = m.screws_from_leg(&foot).unwrap();
        };
        lifted(&mut screws, 2, 0.05);
        lifted(&mut screws, 6, 0.05);
        let o = world.observe(&screws).unwrap();
        assert_eq!(o.contacts, [true, false, true, true, true, false]);
        let pitch0 = o.body.orientation.pitch_rad;
        for k in 1..=20 {
            lifted(&mut screws, 1, 0.001 * f64::from(k));
            let o = world.observe(&screws).unwrap();
            assert!(o.contacts[0], "{k} mm: leg 1 came off: {:?}", o.contacts);
            assert!(
                o.stability_margin_m > 0.0,
                "{k} mm: margin {}",
                o.stability_margin_m
            );
            assert!(
                o.feet_m[0].z.abs() < 1e-3,
                "{k} mm: leg 1 foot at {}",
                o.feet_m[0]
            );
        }
        let pitch = world.body().orientation.pitch_rad;
        assert!(pitch - pitch0 > 0.01, "pitched {} rad", pitch - pitch0);
    }

    /// The robot with tripod 0 lifted 5 cm, standing on tripod 1.
    fn on_tripod_1(m: &RobotModel) -> (World, Screws) {
        let mut screws = standstill(m);
        let mut world =
            World::standing(TrueRobot::exact(m), flat(), 0.0, 0.0, 0.0, &screws).unwrap();
        for leg in LegId::tripod_legs(0) {
            let mut foot = m.rcmkm_leg_m;
            foot.z += 0.05;
            screws[leg.index()] = m.screws_from_leg(&foot).unwrap();
        }
        world.observe(&screws).unwrap();
        (world, screws)
    }

    #[test]
    fn a_swing_foot_pressed_past_touchdown_pivots_the_robot_off_one_stance_foot() {
        let m = model();
        let pressing = LegId::tripod_legs(0)[0];
        let press = |screws: &mut Screws, below_ground_m: f64| {
            let mut foot = m.rcmkm_leg_m;
            foot.z -= below_ground_m;
            screws[pressing.index()] = m.screws_from_leg(&foot).unwrap();
        };
        // Down onto the ground and on, 1 mm a cycle, to 40 mm past it (touchdown found late):
        // the body tilts up at that corner and a stance foot comes off; never fewer than three.
        let (mut world, mut screws) = on_tripod_1(&m);
        for k in -50..=40 {
            press(&mut screws, 0.001 * f64::from(k));
            let o = world
                .observe(&screws)
                .unwrap_or_else(|e| panic!("{k} mm: {e}"));
            assert!(
                o.contacts.iter().filter(|c| **c).count() >= 3,
                "{k} mm: {:?}",
                o.contacts
            );
            if k >= 0 {
                assert!(o.contacts[pressing.index()], "{k} mm");
            }
        }
        // The same 45 mm past touchdown between two observations (a late cycle): the two stance
        // feet it lifts most are not dropped together; once the highest is off the other is
        // back on its contact.
        let (mut world, mut screws) = on_tripod_1(&m);
        press(&mut screws, 0.045);
        let o = world.observe(&screws).unwrap();
        assert_eq!(
            o.contacts.iter().filter(|c| **c).count(),
            3,
            "{:?}",
            o.contacts
        );
        assert!(o.contacts[pressing.index()]);
    }

    #[test]
    fn a_foot_pressed_past_its_contact_carries_more_the_deeper_it_presses() {
        let m = model();
        let pressing = LegId::tripod_legs(0)[0];
        let load_at = |below_ground_m: f64| {
            let (mut world, mut screws) = on_tripod_1(&m);
            let mut foot = m.rcmkm_leg_m;
            // Down onto the ground in steps (a touchdown), then pressed on.
            for k in 0..=10 {
                foot.z = m.rcmkm_leg_m.z + 0.001 * f64::from(10 - k);
                screws[pressing.index()] = m.screws_from_leg(&foot).unwrap();
                world.observe(&screws).unwrap();
            }
            foot.z = m.rcmkm_leg_m.z - below_ground_m;
            screws[pressing.index()] = m.screws_from_leg(&foot).unwrap();
            let o = world.observe(&screws).unwrap();
            assert_eq!(
                o.contacts.iter().filter(|c| **c).count(),
                4,
                "{below_ground_m} m: {:?}",
                o.contacts
            );
            o.screw_loads_n[pressing.index()]
                .iter()
                .fold(0.0f64, |a, l| a.max(l.abs()))
        };
        let loads: Vec<f64> = [0.0, 0.0002, 0.0004, 0.0006]
            .iter()
            .map(|d| load_at(*d))
            .collect();
        // Statics alone would give the same share at every press (the least-norm forces do not
        // see it); the foot's spring takes more with every tenth of a millimetre.
        for w in loads.windows(2) {
            assert!(w[1] > w[0] + 10.0, "{loads:?} N");
        }
        assert!(loads[0] > 0.0, "{loads:?} N");
    }

    #[test]
    fn a_foot_slips_when_its_shear_is_over_mu_times_its_load_and_not_otherwise() {
        // Leg 1 pushes its foot sideways while all six stand: the rigid fit of the six leaves
        // most of the push between that foot and its contact point, a shear of the shear
        // stiffness times it, against mu times the foot's load.
        let m = model();
        let screws = standstill(&m);
        let mu = 0.6;
        let pushed = |push_m: f64, friction: f64| {
            let mut robot = TrueRobot::exact(&m);
            robot.friction_coefficient = friction;
            let mut world = World::standing(robot, flat(), 0.0, 0.0, 0.0, &screws).unwrap();
            let mut s = screws;
            let mut foot = m.rcmkm_leg_m;
            foot.y += push_m;
            s[0] = m.screws_from_leg(&foot).unwrap();
            let before = world.contacts[0].unwrap();
            let o = world.observe(&s).unwrap();
            let load_n = {
                let cog = world
                    .body
                    .body_to_ground(&world.robot.cog_body(&world.robot.feet_body(&s).unwrap()));
                world.contact_forces(&world.robot.feet_body(&s).unwrap(), &cog)[0]
            };
            let r = (o.feet_m[0] - before).xy().norm();
            let after = world.contacts[0].unwrap();
            (o, r, load_n, (after - before).xy().norm(), after, world)
        };
        // A millimetre: 200 N of shear under 0.6 of some 425 N (a sixth of the weight).
        let (o, r, load_n, moved, _, _) = pushed(0.001, mu);
        assert!(o.checks.slips.is_empty(), "{:?}", o.checks.slips);
        assert_eq!(o.checks.slid_m, [0.0; 6]);
        assert!(
            FOOT_SHEAR_STIFFNESS_N_PER_M * r < mu * load_n,
            "{r} m {load_n} N"
        );
        assert_eq!(moved, 0.0);
        // A centimetre: over mu N, the foot slides towards where the leg holds it, the others
        // (strained by the push too, through the fit) keep their footing once it has given
        // way, and its shear is mu N after, within 1 % (the slide and the body's settling on
        // the feet converge together over the rounds of one observation).
        let (o, r, load_n, moved, after, mut world) = pushed(0.01, mu);
        assert_eq!(o.checks.slips, vec![1]);
        assert!(FOOT_SHEAR_STIFFNESS_N_PER_M * r > mu * load_n);
        let left_m = (o.feet_m[0] - after).xy().norm();
        assert!(
            FOOT_SHEAR_STIFFNESS_N_PER_M * left_m <= mu * load_n * 1.01,
            "left {left_m} m, load {load_n} N"
        );
        assert!(moved > 0.5 * r && moved < r, "{moved} of {r}");
        // The distance slid is the path of the slide, rounds of it in nearly one direction:
        // no shorter than where the contact ended up, and not much longer.
        let slid_m = o.checks.slid_m[0];
        assert!(
            slid_m >= moved - 1e-12 && slid_m <= 1.01 * moved,
            "{:?}, moved {moved}",
            o.checks.slid_m
        );
        assert!(o.checks.slid_m[1..].iter().all(|d| *d == 0.0));
        // Held still, it has slipped already: it does not slip again.
        let mut s = screws;
        let mut foot = m.rcmkm_leg_m;
        foot.y += 0.01;
        s[0] = m.screws_from_leg(&foot).unwrap();
        assert!(world.observe(&s).unwrap().checks.slips.is_empty());
        // Feet that never slip, as the exact truth's.
        let (o, _, _, moved, _, _) = pushed(0.01, f64::INFINITY);
        assert!(o.checks.slips.is_empty());
        assert_eq!(moved, 0.0);
    }

    #[test]
    fn standing_with_one_foot_on_a_block_is_a_fall() {
        let m = model();
        let screws = standstill(&m);
        let leg = LegId::new(1).unwrap();
        let foot = m.rcmkm_body_m(leg);
        // A 5 cm block under leg 1's foot only (the left front corner of the ground).
        let terrain = HeightField::from_fn(-2.0, -2.0, 0.01, 400, 400, |x, y| {
            if x > foot.x - 0.05 && y > foot.y - 0.05 {
                0.05
            } else {
                0.0
            }
        })
        .unwrap();
        let world = World::standing(TrueRobot::exact(&m), terrain, 0.0, 0.0, 0.0, &screws);
        // The foot on the block holds the body up: five feet float above the floor and the
        // robot stands on one foot only: it falls.
        assert!(
            matches!(world, Err(WorldError::Falling { feet: 1, .. })),
            "{world:?}"
        );
    }

    #[test]
    fn on_its_stand_the_body_stays_put_until_its_feet_carry_the_weight() {
        let m = model();
        let screws = standstill(&m);
        // A slope of 5 degrees up to the left with bumps of up to 3 cm.
        let terrain = HeightField::from_fn(-2.0, -2.0, 0.01, 400, 400, |x, y| {
            y * 5f64.to_radians().tan() + 0.03 * (6.0 * x).sin() * (4.0 * y).cos()
        })
        .unwrap();
        let mut world =
            World::on_stand(TrueRobot::exact(&m), terrain, 0.0, 0.0, 0.0, &screws, 0.03).unwrap();
        let stand = *world.body();
        // The feet as the stand holds them: clear of the ground, the nearest by 3 cm.
        let start = world.observe(&screws).unwrap();
        assert!(start.on_stand && start.contacts == [false; 6]);
        let gaps: Vec<f64> = start
            .feet_m
            .iter()
            .map(|f| f.z - height(world.terrain(), f.x, f.y))
            .collect();
        let nearest = gaps.iter().copied().fold(f64::INFINITY, f64::min);
        let furthest = gaps.iter().copied().fold(0.0, f64::max);
        assert!((nearest - 0.03).abs() < 1e-9, "{gaps:?}");
        assert!(furthest > 0.05, "uneven enough: {gaps:?}");
        // Each foot reaches straight down 0.1 mm a cycle until it touches, then all six press
        // on together.
        let feet_body = m.feet_body_from_screws(&screws).unwrap();
        let mut reach_m = [0.0f64; 6];
        let mut pressed_m = 0.0;
        let mut released = None;
        for _ in 0..2000 {
            let command: Screws = std::array::from_fn(|i| {
                let foot = feet_body[i] - Vector3::z() * reach_m[i];
                m.screws_from_body(LegId::from_index(i), &foot).unwrap()
            });
            let o = world.observe(&command).unwrap();
            if !o.on_stand {
                released = Some(o);
                break;
            }
            assert_eq!(o.body, stand, "the stand holds the body");
            for (i, loads) in o.screw_loads_n.iter().enumerate() {
                // A foot off the ground carries nothing.
                if !o.contacts[i] {
                    assert_eq!(*loads, [0.0; 3], "leg {}", i + 1);
                }
            }
            let all_down = o.contacts.iter().all(|c| *c);
            if all_down {
                pressed_m += 1e-4;
            }
            for (reach, down) in reach_m.iter_mut().zip(o.contacts) {
                if all_down || !down {
                    *reach += 1e-4;
                }
            }
        }
        let o = released.expect("the feet took the weight");
        // Let go once the six springs carry the 2550 N: a mean press of 0.43 mm past the
        // ground, from feet that touched down up to the touchdown band's 0.5 mm above it.
        assert!((0.0008..0.0011).contains(&pressed_m), "{pressed_m} m");
        assert_eq!(o.contacts, [true; 6]);
        assert!(o.stability_margin_m > 0.2, "{}", o.stability_margin_m);
        // The feet hold the body where the stand did, less their give.
        assert!((o.body.position() - stand.position()).norm() < 1e-3);
        assert!(!world.is_on_stand());
        let loads_n: f64 = o.screw_loads_n.iter().flatten().sum();
        assert!(loads_n > 0.0);
    }
}
