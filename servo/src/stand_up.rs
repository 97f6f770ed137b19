//! The stand-up before the first step: the robot held level on its stand over uneven ground,
//! its feet not all touching, stands up on its six feet and levels its body to them.
//!
//! 1. **Reach.** Every leg extends its foot straight down at the touchdown extension speed
//!    until its load shows (the walk's force estimation, the same debounce), brakes to a stop
//!    and draws back to where the load began, so that no foot carries more than its touch
//!    while the others still reach. A leg that reaches `max_reach_m` without ground is
//!    refused, naming it.
//! 2. **Lift.** With all six down, the six feet press down together by `lift_m`, lifting the
//!    body off its stand onto them.
//! 3. **Level.** The body moves to the rigid fit of the standing stance (the RCMKM footprint)
//!    to the six contacts, the fit the planner makes of its footholds (eq. 25): level with
//!    the ground under the feet, at the standstill height above it. Checked first against
//!    every screw bound with a margin; a stance out of reach is refused, naming the leg and
//!    by how much.
//! 4. **Ready.** The walk's servo core takes over from the levelled stance, step 0.
//!
//! Pure: the measured screws and currents go in, commands (every one within its bounds and
//! speeds) and the stage come out.

// Legs and screws index several parallel arrays at once.
#![allow(clippy::needless_range_loop)]

use hexapod_model::config::{StandUpConfig, TouchdownConfig};
use hexapod_model::pose::fit_rigid;
use hexapod_model::trajectory::lerp_angle;
use hexapod_model::{BodyPose, LegId, RobotKinematics, Screws, YawPitchRoll};
use nalgebra::Vector3;

use crate::core::{checked_commands, debounce_cycles, smoothstep, ServoFault};
use crate::touchdown::TouchdownDetector;

/// Where the stand-up is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StandUpStage {
    Reaching,
    Lifting,
    Levelling,
    Ready,
}

/// Something that happened in a cycle, for the log.
#[derive(Debug, Clone, PartialEq)]
pub enum StandUpEvent {
    /// A leg's load showed; it began this far down, where the foot comes to rest.
    Touched { leg: u8, reach_m: f64 },
    /// All six feet down and stopped; the body is lifted off its stand.
    Lifting,
    /// Off the stand; the body moves to the levelled stance, this far and tilted this much.
    Levelling {
        raise_m: f64,
        roll_rad: f64,
        pitch_rad: f64,
    },
    /// Levelled: the walk can start.
    Ready,
}

/// One leg reaching for the ground.
#[derive(Debug, Clone, Copy, Default)]
struct Reach {
    reach_m: f64,
    speed_m_s: f64,
    touched: bool,
    /// How far down the foot's load began: where it comes to rest.
    onset_m: f64,
    stopped: bool,
}

/// A move of the body over the six fixed feet, smoothstepped.
#[derive(Debug, Clone, Copy)]
struct BodyMove {
    from: BodyPose,
    to: BodyPose,
    t_s: f64,
    duration_s: f64,
}

impl BodyMove {
    fn at(&self) -> BodyPose {
        let w = smoothstep(self.t_s / self.duration_s);
        let (a, b) = (self.from.orientation, self.to.orientation);
        BodyPose::new(
            self.from.position() + (self.to.position() - self.from.position()) * w,
            YawPitchRoll::new(
                lerp_angle(a.yaw_rad, b.yaw_rad, w),
                lerp_angle(a.pitch_rad, b.pitch_rad, w),
                lerp_angle(a.roll_rad, b.roll_rad, w),
            ),
        )
    }

    fn done(&self) -> bool {
        self.t_s >= self.duration_s
    }
}

/// The stand-up of one robot.
#[derive(Debug, Clone)]
pub struct StandUp {
    model: RobotKinematics,
    touchdown: TouchdownConfig,
    settings: StandUpConfig,
    /// The stance it levels to, body frame: the feet as the legs hold them on the stand (the
    /// RCMKM standstill the robot is put on its stand at).
    stance_body_m: [Vector3<f64>; 6],
    dt_s: f64,
    debounce_cycles: u32,
    stage: StandUpStage,
    /// Where each foot started, body frame (the body held on its stand).
    start_body_m: [Vector3<f64>; 6],
    reach: [Reach; 6],
    detectors: [TouchdownDetector; 6],
    /// The body as the stand holds it, ground frame.
    stand: BodyPose,
    /// Where the feet stand, ground frame, once all are down.
    feet_m: [Vector3<f64>; 6],
    body_move: Option<BodyMove>,
    body: BodyPose,
    command_m: Screws,
    fault: Option<ServoFault>,
}

impl StandUp {
    /// From the screws as measured with the body held at `stand` (ground frame, as the servo
    /// counts it); the stance the legs hold there is the one it stands up on.
    pub fn new(
        model: RobotKinematics,
        touchdown: TouchdownConfig,
        settings: StandUpConfig,
        cycle_hz: f64,
        screws_m: Screws,
        stand: BodyPose,
    ) -> Result<Self, ServoFault> {
        let start_body_m =
            model
                .feet_body_from_screws(&screws_m)
                .map_err(|(leg, e)| ServoFault::Kinematics {
                    leg: leg.number(),
                    reason: e.to_string(),
                })?;
        Ok(Self {
            dt_s: 1.0 / cycle_hz,
            debounce_cycles: debounce_cycles(touchdown.debounce_s, cycle_hz),
            model,
            touchdown,
            settings,
            stance_body_m: start_body_m,
            stage: StandUpStage::Reaching,
            start_body_m,
            reach: [Reach::default(); 6],
            detectors: [TouchdownDetector::default(); 6],
            stand,
            feet_m: [Vector3::zeros(); 6],
            body_move: None,
            body: stand,
            command_m: screws_m,
            fault: None,
        })
    }

    pub fn stage(&self) -> StandUpStage {
        self.stage
    }

    /// The body pose as the stand-up moves it, ground frame.
    pub fn body(&self) -> BodyPose {
        self.body
    }

    pub fn commands_m(&self) -> &Screws {
        &self.command_m
    }

    /// Which feet have found the ground.
    pub fn contacts(&self) -> [bool; 6] {
        self.reach.map(|r| r.touched)
    }

    /// One control cycle with the feedback of the last: the screw currents (per mille of
    /// rated). Returns the commands and what happened, or the fault that stops the robot.
    pub fn cycle(
        &mut self,
        currents_per_mille: &Screws,
    ) -> Result<(Screws, Vec<StandUpEvent>), ServoFault> {
        if let Some(fault) = &self.fault {
            return Err(fault.clone());
        }
        let result = self.advance(currents_per_mille);
        if let Err(fault) = &result {
            self.fault = Some(fault.clone());
        }
        result
    }

    /// The fault that stopped the stand-up, if one did.
    pub fn current_fault(&self) -> Option<&ServoFault> {
        self.fault.as_ref()
    }

    fn advance(
        &mut self,
        currents_per_mille: &Screws,
    ) -> Result<(Screws, Vec<StandUpEvent>), ServoFault> {
        let mut events = Vec::new();
        let next = match self.stage {
            StandUpStage::Reaching => self.reach_cycle(currents_per_mille, &mut events)?,
            StandUpStage::Lifting | StandUpStage::Levelling => {
                let body_move = self.body_move.as_mut().expect("a body move while moving");
                body_move.t_s = (body_move.t_s + self.dt_s).min(body_move.duration_s);
                self.body = body_move.at();
                let done = body_move.done();
                let next = self.stance_screws(&self.body)?;
                if done {
                    self.next_stage(&mut events)?;
                }
                next
            }
            StandUpStage::Ready => self.command_m,
        };
        checked_commands(&self.model, &self.command_m, &next, self.dt_s)?;
        self.command_m = next;
        Ok((next, events))
    }

    fn reach_cycle(
        &mut self,
        currents_per_mille: &Screws,
        events: &mut Vec<StandUpEvent>,
    ) -> Result<Screws, ServoFault> {
        let td = &self.touchdown;
        let dt = self.dt_s;
        let mut next = self.command_m;
        for leg in LegId::all() {
            let i = leg.index();
            let reach = &mut self.reach[i];
            if reach.stopped {
                continue;
            }
            if !reach.touched {
                reach.touched = self.detectors[i].update(
                    &currents_per_mille[i],
                    td.current_threshold_per_mille,
                    self.debounce_cycles,
                );
                if reach.touched {
                    // The load began a debounce ago.
                    reach.onset_m = reach.reach_m
                        - reach.speed_m_s * dt * f64::from(self.debounce_cycles.saturating_sub(1));
                    events.push(StandUpEvent::Touched {
                        leg: leg.number(),
                        reach_m: reach.onset_m,
                    });
                }
            }
            // Up to the extension speed while reaching, down to rest once loaded, at the
            // approach deceleration both ways; then drawn back to where the load began, as in
            // the walk. A foot left pressing on by its debounce and braking carries several
            // hundred newtons: four such lift the body off its stand before the last feet are
            // down, onto whatever support those four give.
            let a = td.approach_decel_m_s2;
            let wanted_m_s = if reach.touched {
                // Toward the onset, as fast as it can still stop there.
                let to_go_m = reach.onset_m - reach.reach_m;
                to_go_m.signum() * td.extension_speed_m_s.min((2.0 * a * to_go_m.abs()).sqrt())
            } else {
                td.extension_speed_m_s
            };
            reach.speed_m_s += (wanted_m_s - reach.speed_m_s).clamp(-a * dt, a * dt);
            reach.reach_m += reach.speed_m_s * dt;
            if reach.touched
                && (reach.onset_m - reach.reach_m).abs() <= a * dt * dt
                && reach.speed_m_s.abs() <= a * dt
            {
                reach.reach_m = reach.onset_m;
                reach.speed_m_s = 0.0;
                reach.stopped = true;
            }
            // The ground is out of reach past `max_reach_m`, or past where the leg's screws
            // (less the margin) end.
            let foot = self.start_body_m[i] - Vector3::z() * reach.reach_m;
            let screws = self.model.screws_from_body(leg, &foot).ok();
            let margin_m = self.settings.screw_margin_m;
            let within = screws.is_some_and(|screws| {
                (0..3).all(|s| {
                    screws[s] >= self.model.leg.screw_min_m[s] + margin_m
                        && screws[s] <= self.model.leg.screw_max_m[s] - margin_m
                })
            });
            match screws {
                Some(screws)
                    if within && (reach.touched || reach.reach_m <= self.settings.max_reach_m) =>
                {
                    next[i] = screws;
                }
                _ => {
                    return Err(ServoFault::GroundOutOfReach {
                        leg: leg.number(),
                        reach_m: reach.reach_m.min(self.settings.max_reach_m),
                    })
                }
            }
        }
        if self.reach.iter().all(|r| r.stopped) {
            self.next_stage(events)?;
        }
        Ok(next)
    }

    /// The screws that put the feet where they stand with the body at `body`.
    fn stance_screws(&self, body: &BodyPose) -> Result<Screws, ServoFault> {
        let mut screws = [[0.0; 3]; 6];
        for leg in LegId::all() {
            let i = leg.index();
            screws[i] = self
                .model
                .screws_from_ground(leg, body, &self.feet_m[i])
                .map_err(|e| ServoFault::Kinematics {
                    leg: leg.number(),
                    reason: e.to_string(),
                })?;
        }
        Ok(screws)
    }

    /// A body move at most as fast as the feet's extension speed on any screw.
    fn body_move_to(&self, to: BodyPose) -> Result<BodyMove, ServoFault> {
        let (from_screws, to_screws) = (self.stance_screws(&self.body)?, self.stance_screws(&to)?);
        let mut longest_m = 0.0f64;
        for i in 0..6 {
            for s in 0..3 {
                longest_m = longest_m.max((to_screws[i][s] - from_screws[i][s]).abs());
            }
        }
        // A smoothstep's peak speed is 1.5 times its mean.
        let duration_s = (1.5 * longest_m / self.touchdown.extension_speed_m_s).max(self.dt_s);
        Ok(BodyMove {
            from: self.body,
            to,
            t_s: 0.0,
            duration_s,
        })
    }

    fn next_stage(&mut self, events: &mut Vec<StandUpEvent>) -> Result<(), ServoFault> {
        match self.stage {
            StandUpStage::Reaching => {
                // The feet stand where they stopped, the body still on its stand.
                for i in 0..6 {
                    let foot = self.start_body_m[i] - Vector3::z() * self.reach[i].reach_m;
                    self.feet_m[i] = self.stand.body_to_ground(&foot);
                }
                let lifted = BodyPose::new(
                    self.stand.position() + Vector3::z() * self.settings.lift_m,
                    self.stand.orientation,
                );
                self.check_within_reach(&lifted, "lifting the body off its stand")?;
                self.body_move = Some(self.body_move_to(lifted)?);
                self.stage = StandUpStage::Lifting;
                events.push(StandUpEvent::Lifting);
            }
            StandUpStage::Lifting => {
                let level = self.levelled()?;
                self.body_move = Some(self.body_move_to(level)?);
                self.stage = StandUpStage::Levelling;
                events.push(StandUpEvent::Levelling {
                    raise_m: level.position().z - self.body.position().z,
                    roll_rad: level.orientation.roll_rad,
                    pitch_rad: level.orientation.pitch_rad,
                });
            }
            StandUpStage::Levelling => {
                self.body_move = None;
                self.stage = StandUpStage::Ready;
                events.push(StandUpEvent::Ready);
            }
            StandUpStage::Ready => {}
        }
        Ok(())
    }

    /// The rigid fit of the standing stance to the feet, checked against every screw bound
    /// less the margin.
    fn levelled(&self) -> Result<BodyPose, ServoFault> {
        let weights = [1.0; 6];
        let (rotation, position) = fit_rigid(&self.stance_body_m, &self.feet_m, &weights)
            .ok_or(ServoFault::DegenerateStance)?;
        let level = BodyPose::new(position, YawPitchRoll::from_rotation(&rotation));
        self.check_within_reach(&level, "levelling the body")?;
        Ok(level)
    }

    /// Refuses a body pose over the standing feet that puts a screw past its bound less the
    /// margin, before the body moves there.
    fn check_within_reach(&self, body: &BodyPose, stage: &'static str) -> Result<(), ServoFault> {
        let margin_m = self.settings.screw_margin_m;
        let screws = self.stance_screws(body)?;
        for leg in LegId::all() {
            let i = leg.index();
            for s in 0..3 {
                let (lo, hi) = (
                    self.model.leg.screw_min_m[s] + margin_m,
                    self.model.leg.screw_max_m[s] - margin_m,
                );
                let by_m = (lo - screws[i][s]).max(screws[i][s] - hi);
                if by_m > 0.0 {
                    return Err(ServoFault::StanceOutOfReach {
                        stage,
                        leg: leg.number(),
                        screw: s + 1,
                        by_m,
                    });
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::FirstStep;

    /// The robot on its stand 5 cm above its standstill over ground of `ground_m(x, y)`, and the
    /// stand-up's settings.
    struct Rig {
        first: FirstStep,
        stand: BodyPose,
        settings: StandUpConfig,
    }

    impl Rig {
        fn new() -> Self {
            let first = FirstStep::shipped();
            let stand = BodyPose::new(
                first.body.position() + Vector3::z() * 0.05,
                first.body.orientation,
            );
            Self {
                first,
                stand,
                settings: StandUpConfig {
                    max_reach_m: 0.25,
                    lift_m: 0.02,
                    screw_margin_m: 0.005,
                },
            }
        }

        fn stand_up(&self) -> StandUp {
            StandUp::new(
                self.first.kinematics.clone(),
                self.first.robot.touchdown.clone(),
                self.settings.clone(),
                1000.0,
                self.first.screws(),
                self.stand,
            )
            .unwrap()
        }

        /// Run to Ready or a fault on `ground_m`, the body held on the stand until all six feet
        /// are down and then carried by them (where the stand-up puts it). A foot pressed into
        /// the ground loads its screws by 1000 per mille a millimetre. Every cycle's feet,
        /// ground frame, are passed to `watch`.
        fn run(
            &self,
            stand_up: &mut StandUp,
            ground_m: impl Fn(f64, f64) -> f64,
            mut watch: impl FnMut(StandUpStage, &[Vector3<f64>; 6]),
        ) -> Result<Vec<StandUpEvent>, ServoFault> {
            let k = &self.first.kinematics;
            let mut events = Vec::new();
            let mut currents = [[0.0; 3]; 6];
            for _ in 0..60_000 {
                let (screws, happened) = stand_up.cycle(&currents)?;
                events.extend(happened);
                if stand_up.stage() == StandUpStage::Ready {
                    return Ok(events);
                }
                let body = match stand_up.stage() {
                    StandUpStage::Reaching => self.stand,
                    _ => stand_up.body(),
                };
                let feet = std::array::from_fn(|i| {
                    let foot = k
                        .foot_body_from_screws(LegId::from_index(i), &screws[i])
                        .unwrap();
                    body.body_to_ground(&foot)
                });
                watch(stand_up.stage(), &feet);
                for i in 0..6 {
                    let press_mm = (ground_m(feet[i].x, feet[i].y) - feet[i].z).max(0.0) * 1e3;
                    currents[i] = [(press_mm * 1000.0).min(3000.0); 3];
                }
            }
            panic!("no Ready in 60 s: {events:?}");
        }
    }

    /// A 6 degree slope up to the left (+y, a positive roll) and 4 degrees up ahead (+x, a
    /// negative pitch: nose up), with a few centimetres of bumps under the feet.
    fn uneven(x: f64, y: f64) -> f64 {
        // About the shipped start's body centre, (1, 0).
        let x = x - 1.0;
        let bumps = 0.03 * (7.0 * x).sin() * (5.0 * y).cos();
        x * 4f64.to_radians().tan() + y * 6f64.to_radians().tan() - 0.04 + bumps
    }

    #[test]
    fn on_uneven_ground_each_foot_finds_it_and_the_body_levels_to_the_feet() {
        let rig = Rig::new();
        let mut stand_up = rig.stand_up();
        let mut down: Option<[Vector3<f64>; 6]> = None;
        let mut moved_m = 0.0f64;
        let events = rig
            .run(&mut stand_up, uneven, |stage, feet| {
                if stage == StandUpStage::Reaching {
                    return;
                }
                // Lifting and levelling move the body only: the feet stay where they came down.
                let down = down.get_or_insert(*feet);
                for i in 0..6 {
                    moved_m = moved_m.max((feet[i] - down[i]).norm());
                }
            })
            .unwrap();
        assert!(moved_m < 1e-9, "a foot moved {moved_m} m on the ground");
        let touched: Vec<u8> = events
            .iter()
            .filter_map(|e| match e {
                StandUpEvent::Touched { leg, .. } => Some(*leg),
                _ => None,
            })
            .collect();
        assert_eq!(touched.len(), 6, "{events:?}");
        assert_eq!(
            events[6..]
                .iter()
                .map(std::mem::discriminant)
                .collect::<Vec<_>>(),
            [
                StandUpEvent::Lifting,
                StandUpEvent::Levelling {
                    raise_m: 0.0,
                    roll_rad: 0.0,
                    pitch_rad: 0.0
                },
                StandUpEvent::Ready
            ]
            .iter()
            .map(std::mem::discriminant)
            .collect::<Vec<_>>()
        );
        // Each foot reached the ground under it: its load shows within the debounce and the
        // braking, a millimetre.
        let k = &rig.first.kinematics;
        let down = down.unwrap();
        for i in 0..6 {
            let start = rig.stand.body_to_ground(
                &k.foot_body_from_screws(LegId::from_index(i), &rig.first.screws()[i])
                    .unwrap(),
            );
            let ground = uneven(start.x, start.y);
            assert!(start.z > ground, "leg {} starts on the ground", i + 1);
            let pressed_m = ground - down[i].z;
            assert!(
                (0.0..0.0003).contains(&pressed_m),
                "leg {} pressed {pressed_m} m",
                i + 1
            );
        }
        // Level with the slope, at the standstill height over the feet.
        let body = stand_up.body();
        let o = body.orientation;
        assert!(
            (o.roll_rad - 6f64.to_radians()).abs() < 0.02,
            "roll {}",
            o.roll_rad
        );
        assert!(
            (o.pitch_rad + 4f64.to_radians()).abs() < 0.02,
            "pitch {}",
            o.pitch_rad
        );
        let feet_body = down.map(|f| body.ground_to_body(&f));
        let mean_height_m = feet_body.iter().map(|f| -f.z).sum::<f64>() / 6.0;
        let standstill_m = rig
            .first
            .feet_m
            .iter()
            .map(|f| -rig.first.body.ground_to_body(f).z)
            .sum::<f64>()
            / 6.0;
        assert!(
            (mean_height_m - standstill_m).abs() < 0.002,
            "{mean_height_m} vs {standstill_m}"
        );
        assert_eq!(stand_up.contacts(), [true; 6]);
    }

    #[test]
    fn ground_out_of_reach_is_refused_naming_the_leg_and_the_fault_stays() {
        let rig = Rig::new();
        let mut stand_up = rig.stand_up();
        let k = &rig.first.kinematics;
        let leg4 = rig.stand.body_to_ground(
            &k.foot_body_from_screws(LegId::from_index(3), &rig.first.screws()[3])
                .unwrap(),
        );
        // A pit 0.5 m deep under leg 4, flat ground 2 cm below the others.
        let ground = |x: f64, y: f64| {
            if (x - leg4.x).hypot(y - leg4.y) < 0.1 {
                -0.5
            } else {
                -0.02
            }
        };
        let fault = rig.run(&mut stand_up, ground, |_, _| {}).unwrap_err();
        // As far as it may go: the reach's bound or its screws' (less the margin), whichever
        // comes first, well past the 7 cm down to the others' ground.
        let ServoFault::GroundOutOfReach { leg: 4, reach_m } = fault else {
            panic!("{fault}");
        };
        assert!(reach_m > 0.15 && reach_m <= 0.25, "{reach_m}");
        assert!(fault.to_string().contains("leg 4"), "{fault}");
        assert_eq!(stand_up.cycle(&[[0.0; 3]; 6]), Err(fault));
    }

    #[test]
    fn a_stance_out_of_the_screws_reach_is_refused_before_the_body_moves() {
        let rig = Rig::new();
        let mut stand_up = rig.stand_up();
        let k = &rig.first.kinematics;
        let leg2 = rig.stand.body_to_ground(
            &k.foot_body_from_screws(LegId::from_index(1), &rig.first.screws()[1])
                .unwrap(),
        );
        // A hole 0.12 m deep under leg 2: its foot reaches the bottom 0.19 m down, within its
        // screws less the margin (0.195 m), but pressing down the 2 cm that lifts the body off
        // its stand would take screw L1 past it.
        let ground = |x: f64, y: f64| {
            if (x - leg2.x).hypot(y - leg2.y) < 0.1 {
                -0.14
            } else {
                -0.02
            }
        };
        let mut body_moved = false;
        let fault = rig
            .run(&mut stand_up, ground, |stage, _| {
                body_moved |= stage != StandUpStage::Reaching
            })
            .unwrap_err();
        let ServoFault::StanceOutOfReach {
            stage,
            leg,
            screw,
            by_m,
        } = fault
        else {
            panic!("{fault}");
        };
        assert_eq!(
            (stage, leg, screw),
            ("lifting the body off its stand", 2, 1)
        );
        // 0.19 m reached and 0.02 m pressed, over the 0.195 m the screw has: 0.015 m, less
        // what the debounce and the braking reached past the bottom.
        assert!((0.010..0.016).contains(&by_m), "{by_m}");
        assert!(!body_moved);
        assert_eq!(stand_up.body(), rig.stand);
        assert!(fault.to_string().contains("leg 2 screw L1"), "{fault}");
    }
}
