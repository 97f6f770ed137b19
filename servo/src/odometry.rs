//! Leg odometry: the body pose from the measured screw lengths and the places where the feet in
//! contact stand. A foot's contact point is fixed in the ground frame at its touchdown and
//! dropped when it lifts; every cycle the body pose is the least-squares rigid fit (eq. 25's
//! fit) of the contact legs' forward-kinematics feet to their contact points.
//!
//! The plan's body is not the robot's: a swing leg that touches down early is pressed on for
//! the detector's debounce and its deceleration, which lifts and tilts a stiff robot by a few
//! millimetres a step, and the drives trail their commands. Planning and mapping from the
//! planned body would carry that error on from step to step. The contact point is taken where
//! the load began (the detector reports how many cycles ago), not where it was confirmed, so
//! the press after the touchdown is not counted into the ground.

use hexapod_model::pose::fit_rigid;
use hexapod_model::{BodyPose, KinematicsError, LegId, RobotKinematics, Screws, YawPitchRoll};
use nalgebra::{Rotation3, Vector3};
use thiserror::Error;

use crate::touchdown::Recent;

/// Time constant of the IMU's levelling of the estimate, seconds: long against the IMU's noise
/// (a few milliradians a sample), short against the tilt the legs' estimate picks up in a step.
pub const TILT_TIME_CONSTANT_S: f64 = 2.0;

/// Cycles of foot positions kept per leg: the longest load onset that can be looked back to.
pub const HISTORY_CYCLES: usize = 64;

#[derive(Debug, Clone, PartialEq, Error)]
pub enum OdometryError {
    #[error("leg {leg}: measured screws have no foot position: {source}")]
    Kinematics {
        leg: u8,
        #[source]
        source: KinematicsError,
    },
    #[error("only {0} feet in contact: the body pose is not fixed by the legs")]
    TooFewContacts(usize),
    #[error("the feet in contact are collinear: the body pose is not fixed by the legs")]
    Degenerate,
}

impl From<(LegId, KinematicsError)> for OdometryError {
    fn from((leg, source): (LegId, KinematicsError)) -> Self {
        Self::Kinematics {
            leg: leg.number(),
            source,
        }
    }
}

/// The body pose estimate of the servo.
#[derive(Debug, Clone)]
pub struct LegOdometry {
    model: RobotKinematics,
    body: BodyPose,
    contacts_m: [Option<Vector3<f64>>; 6],
    /// Every leg's ground-frame foot over the last [`HISTORY_CYCLES`] cycles.
    history: Recent<[Vector3<f64>; 6]>,
}

impl LegOdometry {
    /// The robot at `body` on the measured screws, every foot in contact where it stands.
    pub fn standing(
        model: RobotKinematics,
        body: BodyPose,
        screws_m: &Screws,
    ) -> Result<Self, OdometryError> {
        let feet = model
            .feet_body_from_screws(screws_m)?
            .map(|f| body.body_to_ground(&f));
        Ok(Self {
            model,
            body,
            contacts_m: feet.map(Some),
            history: {
                let mut history = Recent::new(HISTORY_CYCLES);
                history.push(feet);
                history
            },
        })
    }

    /// The body pose as of the last update.
    pub fn body(&self) -> BodyPose {
        self.body
    }

    /// Where each foot in contact stands, ground frame.
    pub fn contacts_m(&self) -> &[Option<Vector3<f64>>; 6] {
        &self.contacts_m
    }

    /// One cycle. `contacts`: the servo's contact state of each leg; `load_onset_cycles`: for
    /// a leg whose touchdown is new, how many cycles before this one its load began (0: in this
    /// cycle). The screws are the measured ones, of this cycle's feedback.
    pub fn update(
        &mut self,
        screws_m: &Screws,
        contacts: [bool; 6],
        load_onset_cycles: [u32; 6],
    ) -> Result<BodyPose, OdometryError> {
        let feet = self.model.feet_body_from_screws(screws_m)?;
        for leg in LegId::all() {
            let i = leg.index();
            match (contacts[i], self.contacts_m[i]) {
                (false, Some(_)) => self.contacts_m[i] = None,
                (true, None) => {
                    // Where the foot was when its load began: a cycle of this one is the foot
                    // on the last estimate.
                    self.contacts_m[i] = Some(match load_onset_cycles[i] as usize {
                        0 => self.body.body_to_ground(&feet[i]),
                        ago => {
                            let feet = self.history.back(ago - 1).or(self.history.oldest());
                            feet.expect("the history starts with the standing feet")[i]
                        }
                    });
                }
                _ => {}
            }
        }
        let (body_points, ground_points): (Vec<_>, Vec<_>) = feet
            .iter()
            .zip(&self.contacts_m)
            .filter_map(|(f, c)| c.map(|c| (*f, c)))
            .unzip();
        if body_points.len() < 3 {
            return Err(OdometryError::TooFewContacts(body_points.len()));
        }
        let weights = vec![1.0; body_points.len()];
        let (rotation, position) =
            fit_rigid(&body_points, &ground_points, &weights).ok_or(OdometryError::Degenerate)?;
        self.body = BodyPose::new(position, YawPitchRoll::from_rotation(&rotation));
        let body = self.body;
        self.history.push(feet.map(|f| body.body_to_ground(&f)));
        Ok(self.body)
    }
}

impl LegOdometry {
    /// Turn the estimate a share `gain` (0 to 1) of the way to the roll and pitch of a gravity
    /// reference (the IMU), keeping its yaw, which gravity does not see. The body and every
    /// contact point turn together about the body, so the next fit agrees with the turned
    /// estimate: the legs keep the estimate smooth and the IMU keeps its tilt from drifting.
    pub fn level_toward(&mut self, reference: &YawPitchRoll, gain: f64) {
        if !reference.is_finite() || gain.is_nan() || gain <= 0.0 {
            return;
        }
        let estimate = self.body.orientation;
        let target = YawPitchRoll::new(estimate.yaw_rad, reference.pitch_rad, reference.roll_rad);
        let full =
            Rotation3::from_matrix_unchecked(target.rotation() * estimate.rotation().transpose());
        let turn = full.powf(gain.min(1.0));
        let centre = self.body.position();
        for c in self.contacts_m.iter_mut().flatten() {
            *c = centre + turn * (*c - centre);
        }
        self.body = BodyPose::new(
            centre,
            YawPitchRoll::from_rotation(&(turn.matrix() * estimate.rotation())),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hexapod_model::config::ConfigSet;

    /// The shipped robot.
    fn model() -> RobotKinematics {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
        RobotKinematics::from_config(&ConfigSet::load(&dir).unwrap().robot)
    }

    /// The screws that put each foot at its ground point with the body at `body`.
    fn screws_for(model: &RobotKinematics, body: &BodyPose, feet_m: &[Vector3<f64>; 6]) -> Screws {
        std::array::from_fn(|i| {
            model
                .screws_from_ground(LegId::from_index(i), body, &feet_m[i])
                .unwrap()
        })
    }

    /// Each foot in the body frame with its screws at mid-stroke.
    fn mid_stroke_feet(model: &RobotKinematics) -> [Vector3<f64>; 6] {
        let leg = &model.leg;
        let mid: [f64; 3] =
            std::array::from_fn(|s| (leg.screw_min_m[s] + leg.screw_max_m[s]) / 2.0);
        std::array::from_fn(|i| {
            model
                .foot_body_from_screws(LegId::from_index(i), &mid)
                .unwrap()
        })
    }

    /// The body's height above flat ground with every screw at mid-stroke.
    fn standing_height_m(model: &RobotKinematics) -> f64 {
        -mid_stroke_feet(model)[0].z
    }

    fn standing() -> (RobotKinematics, BodyPose, [Vector3<f64>; 6], LegOdometry) {
        let model = model();
        let body = BodyPose::new(
            Vector3::new(1.0, 0.5, standing_height_m(&model)),
            YawPitchRoll::new(0.3, 0.0, 0.0),
        );
        let feet = mid_stroke_feet(&model).map(|f| body.body_to_ground(&f));
        let screws = screws_for(&model, &body, &feet);
        let odometry = LegOdometry::standing(model.clone(), body, &screws).unwrap();
        (model, body, feet, odometry)
    }

    fn distance(a: &BodyPose, b: &BodyPose) -> (f64, f64) {
        let turn = a.orientation.rotation() * b.orientation.rotation().transpose();
        let angle = ((turn.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos();
        ((a.position() - b.position()).norm(), angle)
    }

    #[test]
    fn a_body_moving_over_planted_feet_is_recovered_from_the_screws() {
        let (model, _, feet, mut odometry) = standing();
        let moved = BodyPose::new(
            Vector3::new(1.06, 0.47, standing_height_m(&model) + 0.03),
            YawPitchRoll::new(0.32, 0.04, -0.05),
        );
        let screws = screws_for(&model, &moved, &feet);
        let estimate = odometry.update(&screws, [true; 6], [0; 6]).unwrap();
        let (dp, da) = distance(&estimate, &moved);
        assert!(dp < 1e-9 && da < 1e-9, "{dp} m, {da} rad off");
    }

    #[test]
    fn a_touchdown_is_placed_where_the_load_began_not_where_it_was_confirmed() {
        let (model, body, feet, mut odometry) = standing();
        let swing = [0usize, 2, 4];
        let mut contacts = [true; 6];
        for i in swing {
            contacts[i] = false;
        }
        // Leg 1 comes down 2 mm a cycle, the body still: it meets the ground (its old foothold
        // 0.1 m on) at cycle 10 and is pressed on for 4 more cycles before the detector
        // confirms; the onset was those 4 cycles before.
        let ground = feet[0] + Vector3::new(0.1, 0.0, 0.0);
        let mut raised = feet;
        for cycle in 0..=14 {
            let above_m = 0.02 - 0.002 * f64::from(cycle);
            raised[0] = ground + Vector3::new(0.0, 0.0, above_m);
            let screws = screws_for(&model, &body, &raised);
            let mut now = contacts;
            let mut onset = [0; 6];
            if cycle == 14 {
                now[0] = true;
                onset[0] = 4;
            }
            let estimate = odometry.update(&screws, now, onset).unwrap();
            if cycle < 14 {
                // Three stance feet fix the body.
                let (dp, da) = distance(&estimate, &body);
                assert!(
                    dp < 1e-9 && da < 1e-9,
                    "cycle {cycle}: {dp} m, {da} rad off"
                );
            } else {
                // The foot held 8 mm below its contact lifts that side of the body.
                assert!(estimate.position().z > body.position().z + 1e-3);
            }
        }
        let contact = odometry.contacts_m()[0].expect("leg 1 in contact");
        assert!((contact - ground).norm() < 1e-9, "{contact} vs {ground}");
        // Leg 3 lifted and has no contact point until it comes down.
        assert!(odometry.contacts_m()[2].is_none());
    }

    #[test]
    fn levelling_turns_tilt_but_not_yaw_and_the_legs_agree_with_it() {
        let (model, body, feet, mut odometry) = standing();
        let screws = screws_for(&model, &body, &feet);
        // The estimate is level; the reference says pitch 0.02, roll -0.01.
        let reference = YawPitchRoll::new(1.5, 0.02, -0.01);
        for _ in 0..2000 {
            odometry.level_toward(&reference, 0.01);
            odometry.update(&screws, [true; 6], [0; 6]).unwrap();
        }
        let o = odometry.body().orientation;
        assert!((o.pitch_rad - 0.02).abs() < 1e-6, "{o:?}");
        assert!((o.roll_rad + 0.01).abs() < 1e-6, "{o:?}");
        assert!((o.yaw_rad - 0.3).abs() < 1e-3, "{o:?}");
        assert!((odometry.body().position() - body.position()).norm() < 1e-9);
        // A reference that is not finite, or no gain, leaves the estimate alone.
        let before = odometry.body();
        odometry.level_toward(&YawPitchRoll::new(0.0, f64::NAN, 0.0), 0.5);
        odometry.level_toward(&reference, 0.0);
        assert_eq!(odometry.body(), before);
    }

    #[test]
    fn fewer_than_three_contacts_keep_the_last_estimate() {
        let (model, body, feet, mut odometry) = standing();
        let screws = screws_for(&model, &body, &feet);
        let two = [true, true, false, false, false, false];
        assert_eq!(
            odometry.update(&screws, two, [0; 6]),
            Err(OdometryError::TooFewContacts(2))
        );
        assert_eq!(odometry.body(), body);
    }
}
