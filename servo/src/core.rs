//! The per-cycle servo logic: accept a plan for the expected step, interpolate it, turn each
//! leg's planned foot into screw lengths (eqs. 2-4), never command a length outside the screw
//! bounds, and handle touchdown: a swing leg loaded early in its descent decelerates at the
//! maximum deceleration to a stop; one not loaded at the end of its descent is extended further
//! down, up to a limit. A stopped foot is drawn back up to where its load began, so the press
//! past the touchdown does not lift the robot off its other feet. The step ends when all three
//! swing legs have stopped there. A plan starts
//! from the robot state it was made from, a few millimetres from the commands at most (the
//! drives trail, the state is a moment old); that difference is blended out over the lift, so
//! the drives never see a jump in their targets (a following error, or worse, on a real drive).

// Legs and screws index several parallel arrays at once (commands, rates, measurements).
#![allow(clippy::needless_range_loop)]

use hexapod_bridge::canopen::NmtState;
use hexapod_bridge::master::HeartbeatLost;
use hexapod_bridge::units::UnitError;
use hexapod_model::config::TouchdownConfig;
use hexapod_model::messages::{Invalid, Message, StepPhase, StepPlan};
use hexapod_model::trajectory::StepTrajectory;
use hexapod_model::{BodyPose, KinematicsError, LegId, RobotKinematics, Screws};
use nalgebra::Vector3;
use thiserror::Error;

use crate::touchdown::{Recent, TouchdownDetector};

/// Why the servo stopped: the caller quick-stops every drive and publishes it.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ServoFault {
    #[error("leg {leg}: planned foot position has no inverse kinematics: {reason}")]
    Kinematics { leg: u8, reason: String },
    #[error(
        "leg {leg} screw L{screw}: command {length_m:.4} m outside [{min_m}, {max_m}] refused"
    )]
    OutOfBounds {
        leg: u8,
        screw: usize,
        length_m: f64,
        min_m: f64,
        max_m: f64,
    },
    #[error(
        "leg {leg} screw L{screw}: command at {speed_m_s:.4} m/s, over the screw's {max_m_s} m/s, refused"
    )]
    TooFast {
        leg: u8,
        screw: usize,
        speed_m_s: f64,
        max_m_s: f64,
    },
    #[error(
        "leg {leg} screw L{screw}: the screw's {max_m_s2} m/s^2 acceleration holds its command {lag_m:.4} m off the plan, over the {max_lag_m} m allowed, refused"
    )]
    TooAbrupt {
        leg: u8,
        screw: usize,
        lag_m: f64,
        max_lag_m: f64,
        max_m_s2: f64,
    },
    #[error("leg {leg} found no ground within {max_extension_m} m below its foothold")]
    NoGround { leg: u8, max_extension_m: f64 },
    #[error("standing up: leg {leg} found no ground within {reach_m:.3} m below its foot")]
    GroundOutOfReach { leg: u8, reach_m: f64 },
    #[error("standing up: {stage} would put leg {leg} screw L{screw} {by_m:.3} m past its bound (with the margin): the ground under the feet is too uneven to stand on")]
    StanceOutOfReach {
        /// What the body was about to do: lift off its stand, or level.
        stage: &'static str,
        leg: u8,
        screw: usize,
        by_m: f64,
    },
    #[error("standing up: the feet do not fix a stance (collinear)")]
    DegenerateStance,
    #[error("bus {interface} node {node}: EMCY 0x{error_code:04X}")]
    Emcy {
        interface: String,
        node: u8,
        error_code: u16,
    },
    #[error("bus {interface} node {node}: in Fault")]
    DriveFault { interface: String, node: u8 },
    #[error("bus {interface}: {source}")]
    Heartbeat {
        interface: String,
        #[source]
        source: HeartbeatLost,
    },
    #[error("bus {interface} node {node}: its heartbeat says {state:?}, not Operational")]
    NotOperational {
        interface: String,
        node: u8,
        state: NmtState,
    },
    #[error("bus {interface}: {detail}")]
    Bus { interface: String, detail: String },
    #[error("stopped by the operator {issued_by}")]
    OperatorStop { issued_by: String },
    #[error("leg {leg} screw L{screw}: command has no drive target: {source}")]
    Counts {
        leg: u8,
        screw: usize,
        #[source]
        source: UnitError,
    },
}

/// Why a plan was not taken.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PlanRejected {
    #[error("plan for step {got}, expected step {expected}")]
    WrongStep { expected: u64, got: u64 },
    #[error("a plan arrived while {0:?}")]
    Busy(StepPhase),
    #[error("plan rejected: {0}")]
    Invalid(#[source] Invalid),
    #[error("plan rejected: leg {leg}: {source}")]
    Kinematics {
        leg: u8,
        #[source]
        source: KinematicsError,
    },
    #[error("plan swings legs {got:?}, step {step} swings {expected:?}")]
    WrongTripod {
        step: u64,
        got: [u8; 3],
        expected: [u8; 3],
    },
    #[error("plan for step {step} is {age_s:.2} s old, past the {max_age_s} s a plan may be")]
    TooOld {
        step: u64,
        age_s: f64,
        max_age_s: f64,
    },
    #[error("plan for step {step} is stamped {ahead_s:.2} s in the future (over {max_age_s} s): are the hosts' clocks synchronised?")]
    FromTheFuture {
        step: u64,
        ahead_s: f64,
        max_age_s: f64,
    },
    #[error("plan does not start from the present configuration: leg {leg} screw L{screw} is off by {error_m:.4} m")]
    NotFromHere { leg: u8, screw: usize, error_m: f64 },
}

/// A plan being executed.
#[derive(Debug, Clone)]
struct Active {
    trajectory: StepTrajectory,
    swing: [LegId; 3],
    t_s: f64,
    /// Start of the descent segment.
    descent_s: f64,
    touched: [bool; 3],
    stopped: [bool; 3],
    /// Where each stopped swing foot stands, ground frame: held there while the body moves on.
    planted_m: [Vector3<f64>; 3],
    /// Where each swing foot was when its load began, ground frame: the stopped foot is drawn
    /// back up to it, so that the press past the touchdown (the debounce and the deceleration,
    /// millimetres) does not stay in the ground and lift the robot off its other feet.
    contact_m: [Option<Vector3<f64>>; 3],
    /// Each swing leg's measured screws over the last cycles before touchdown, with the
    /// planned body they were measured under (newest last).
    fed_back: [Recent<(BodyPose, [f64; 3])>; 3],
    extension_m: [f64; 3],
    /// Each swing foot's speed in its extension past the plan and its draw-back to where its
    /// load began: ramped at the approach deceleration, up and down, so neither starts or
    /// ends with a jump in the screws' speeds.
    extension_m_s: [f64; 3],
    draw_back_m_s: [f64; 3],
    /// When the swing feet had all settled, plan time: the drives get until
    /// [`SETTLE_TIMEOUT_S`] after it to reach their commands.
    settled_at_s: Option<f64>,
    /// The commands less the plan's start (within [`START_TOLERANCE_M`]), blended out over
    /// `blend_s`: the drives join the plan without a jump.
    start_offset_m: Screws,
    blend_s: f64,
    /// Plan seconds per second: below 1 while a swing foot approaches its foothold (see
    /// [`Active::approach_rate`]).
    clock_rate: f64,
    /// The planned feet at `t_s`, ground frame: this cycle's sample, the next cycle's "now".
    feet_at_t_m: [Vector3<f64>; 6],
}

impl Active {
    /// How much of the start offset is left at `t_s`: from 1 to 0 with zero slope at both
    /// ends (smoothstep), so the blend adds no step in speed.
    fn offset_weight(&self) -> f64 {
        1.0 - smoothstep(self.t_s / self.blend_s)
    }

    /// The plan clock's rate that keeps every swing foot still in the air, at its present
    /// height `h` above its planned foothold, descending no faster than the braking curve
    /// `v = sqrt(approach^2 + 2 a (h - band))` above the band and `approach` within it: the
    /// foot meets ground anywhere in the band at the approach speed at most, braked at `a`
    /// exactly (a curve `approach + sqrt(2 a (h - band))` brakes without bound at the band). The whole plan
    /// slows together (body and stance legs too), so the configurations stay the plan's.
    /// Only in the descent, where touchdown counts, and only for feet still in the air: the
    /// extra sample stays off the rest of the cycle.
    fn approach_rate(&self, td: &TouchdownConfig, dt: f64) -> f64 {
        if self.t_s < self.descent_s || self.touched.iter().all(|t| *t) {
            return 1.0;
        }
        let next = self.trajectory.sample(self.t_s + dt);
        let mut rate = 1.0f64;
        for (k, leg) in self.swing.iter().enumerate() {
            if self.touched[k] {
                continue;
            }
            let i = leg.index();
            let z_m = self.feet_at_t_m[i].z;
            let descent_m_s = (z_m - next.feet_m[i].z) / dt;
            if descent_m_s <= td.extension_speed_m_s {
                continue;
            }
            let foothold_z = self.trajectory.configurations[3].feet_m[i].z;
            let above_band_m = (z_m - foothold_z - td.approach_band_m).max(0.0);
            let allowed_m_s = (td.extension_speed_m_s.powi(2)
                + 2.0 * td.approach_decel_m_s2 * above_band_m)
                .sqrt();
            rate = rate.min(allowed_m_s / descent_m_s);
        }
        rate
    }
}

/// How fast the plan clock's rate may rise again, per second, so the screws' accelerations
/// stay near the plan's. It falls as fast as the braking curve asks, which is gradual itself.
const CLOCK_RATE_RISE_PER_S: f64 = 4.0;

/// The servo core of one robot.
#[derive(Debug, Clone)]
pub struct ServoCore {
    model: RobotKinematics,
    touchdown: TouchdownConfig,
    dt_s: f64,
    /// The touchdown debounce in cycles at this rate.
    debounce_cycles: u32,
    step_index: u64,
    phase: StepPhase,
    command_m: Screws,
    rate_m_s: Screws,
    active: Option<Active>,
    detectors: [TouchdownDetector; 6],
    contacts: [bool; 6],
    body: BodyPose,
    fault: Option<ServoFault>,
    /// The furthest the acceleration bound has held a command off the plan so far.
    peak_accel_lag_m: f64,
}

/// A drive this close to its command stands at it.
const SETTLED_M: f64 = 0.0002;
/// How long a step waits for its drives to reach their commands, seconds.
const SETTLE_TIMEOUT_S: f64 = 0.5;

/// From 0 to 1 over `u` in [0, 1] with zero slope at both ends (clamped outside).
pub(crate) fn smoothstep(u: f64) -> f64 {
    let u = u.clamp(0.0, 1.0);
    u * u * (3.0 - 2.0 * u)
}

/// A debounce time in whole cycles at `cycle_hz`: rounded up (a touchdown is never declared
/// sooner than asked), one cycle at the least.
pub(crate) fn debounce_cycles(debounce_s: f64, cycle_hz: f64) -> u32 {
    // The tolerance keeps an exact multiple (5 ms at 1 kHz) from rounding up a cycle.
    ((debounce_s * cycle_hz - 1e-9).ceil() as u32).max(1)
}

/// Swing-leg feedback kept for finding where a touchdown's load began: longer than any
/// debounce.
const FED_BACK_CYCLES: usize = 64;

/// How far the screws' acceleration limit may hold a command off what was asked before the
/// servo refuses the plan: a plan the screws can follow needs micrometres at most; one whose
/// accelerations are beyond them runs past this within a few cycles.
pub const MAX_ACCEL_LAG_M: f64 = 0.001;

/// A foot this close to where its load began is there: the draw-back's braking curve reaches
/// it only in the limit.
const DRAWN_BACK_M: f64 = 1e-6;

/// The next speed of a foot moving `remaining_m` at `speed_m_s` toward a point: up toward
/// `cruise_m_s` at `accel_m_s2`, and down by the braking curve, so that it arrives at rest.
fn ramped_speed_m_s(
    speed_m_s: f64,
    cruise_m_s: f64,
    accel_m_s2: f64,
    remaining_m: f64,
    dt_s: f64,
) -> f64 {
    let braking_m_s = (2.0 * accel_m_s2 * remaining_m).sqrt();
    (speed_m_s + accel_m_s2 * dt_s)
        .min(cruise_m_s)
        .min(braking_m_s)
        .max(0.0)
}

/// How far a plan's Cf0 may be from the commanded screws.
const START_TOLERANCE_M: f64 = 0.005;

/// Never command outside the screws' bounds, nor faster than they go: `next` after `previous`,
/// `dt_s` apart.
pub(crate) fn checked_commands(
    model: &RobotKinematics,
    previous: &Screws,
    next: &Screws,
    dt_s: f64,
) -> Result<(), ServoFault> {
    for leg in LegId::all() {
        let i = leg.index();
        for s in 0..3 {
            let (min_m, max_m) = (model.leg.screw_min_m[s], model.leg.screw_max_m[s]);
            let length_m = next[i][s];
            if !(length_m >= min_m && length_m <= max_m) {
                return Err(ServoFault::OutOfBounds {
                    leg: leg.number(),
                    screw: s + 1,
                    length_m,
                    min_m,
                    max_m,
                });
            }
            let max_m_s = model.screw_max_speed_m_s;
            let speed_m_s = (length_m - previous[i][s]).abs() / dt_s;
            if speed_m_s > max_m_s {
                return Err(ServoFault::TooFast {
                    leg: leg.number(),
                    screw: s + 1,
                    speed_m_s,
                    max_m_s,
                });
            }
        }
    }
    Ok(())
}

impl ServoCore {
    pub fn new(
        model: RobotKinematics,
        touchdown: TouchdownConfig,
        cycle_hz: f64,
        screws_m: Screws,
        body: BodyPose,
        step_index: u64,
    ) -> Self {
        Self {
            model,
            dt_s: 1.0 / cycle_hz,
            debounce_cycles: debounce_cycles(touchdown.debounce_s, cycle_hz),
            touchdown,
            step_index,
            phase: StepPhase::Holding,
            command_m: screws_m,
            rate_m_s: [[0.0; 3]; 6],
            active: None,
            detectors: [TouchdownDetector::default(); 6],
            contacts: [true; 6],
            body,
            fault: None,
            peak_accel_lag_m: 0.0,
        }
    }

    pub fn step_index(&self) -> u64 {
        self.step_index
    }

    pub fn phase(&self) -> StepPhase {
        self.phase
    }

    pub fn contacts(&self) -> [bool; 6] {
        self.contacts
    }

    /// For each leg, how many cycles before the last one its present run of load began (zero
    /// for a leg without load): where a new touchdown really met the ground.
    pub fn load_onset_cycles(&self) -> [u32; 6] {
        self.detectors.map(|d| d.loaded_cycles().saturating_sub(1))
    }

    /// The body pose of the plan at the last cycle.
    pub fn planned_body(&self) -> BodyPose {
        self.body
    }

    /// The furthest the screws' acceleration limit has held a command off what the plan and
    /// the touchdown handling asked, so far (at most [`MAX_ACCEL_LAG_M`]).
    pub fn peak_accel_lag_m(&self) -> f64 {
        self.peak_accel_lag_m
    }

    pub fn commands_m(&self) -> &Screws {
        &self.command_m
    }

    /// A fault from outside (a drive fault, EMCY, heartbeat loss, bus error): everything stops.
    pub fn fault(&mut self, fault: ServoFault) {
        self.phase = StepPhase::Fault;
        self.active = None;
        self.fault.get_or_insert(fault);
    }

    pub fn current_fault(&self) -> Option<&ServoFault> {
        self.fault.as_ref()
    }

    /// Take a plan: only for the expected step, while holding, valid, from the present
    /// configuration.
    pub fn accept_plan(&mut self, plan: &StepPlan) -> Result<(), PlanRejected> {
        if self.phase != StepPhase::Holding {
            return Err(PlanRejected::Busy(self.phase));
        }
        if plan.step_index != self.step_index {
            return Err(PlanRejected::WrongStep {
                expected: self.step_index,
                got: plan.step_index,
            });
        }
        plan.validate().map_err(PlanRejected::Invalid)?;
        let swing = LegId::swinging_in_step(self.step_index);
        let mut got = plan.swing_legs;
        got.sort_unstable();
        let expected = swing.map(|l| l.number());
        if got != expected {
            return Err(PlanRejected::WrongTripod {
                step: self.step_index,
                got: plan.swing_legs,
                expected,
            });
        }
        let trajectory = StepTrajectory::from_plan(plan);
        // Cf0 must be where the robot is: its screws within a few millimetres of the commands.
        let start = trajectory.sample(0.0);
        let body = BodyPose::new(start.body_m, start.orientation);
        let mut start_offset_m = [[0.0; 3]; 6];
        for leg in LegId::all() {
            let i = leg.index();
            let screws = self
                .model
                .screws_from_ground(leg, &body, &start.feet_m[i])
                .map_err(|source| PlanRejected::Kinematics {
                    leg: leg.number(),
                    source,
                })?;
            for k in 0..3 {
                start_offset_m[i][k] = self.command_m[i][k] - screws[k];
                let error_m = start_offset_m[i][k].abs();
                if error_m > START_TOLERANCE_M {
                    return Err(PlanRejected::NotFromHere {
                        leg: leg.number(),
                        screw: k + 1,
                        error_m,
                    });
                }
            }
        }
        let d = plan.segment_durations_s;
        let feet_at_t_m = trajectory.sample(0.0).feet_m;
        self.active = Some(Active {
            trajectory,
            swing,
            t_s: 0.0,
            descent_s: d[0] + d[1],
            touched: [false; 3],
            stopped: [false; 3],
            planted_m: [Vector3::zeros(); 3],
            contact_m: [None; 3],
            fed_back: std::array::from_fn(|_| Recent::new(FED_BACK_CYCLES)),
            extension_m: [0.0; 3],
            extension_m_s: [0.0; 3],
            draw_back_m_s: [0.0; 3],
            settled_at_s: None,
            start_offset_m,
            // Over the lift, which ends before touchdown can count.
            blend_s: d[0].clamp(self.dt_s, (d[0] + d[1]).max(self.dt_s)),
            clock_rate: 1.0,
            feet_at_t_m,
        });
        for leg in swing {
            self.detectors[leg.index()].reset();
        }
        self.phase = StepPhase::Moving;
        Ok(())
    }

    /// One control cycle with the feedback of the last: the screw currents (per mille of
    /// rated) and lengths measured. Returns the screw commands, every one within its bounds,
    /// or the fault that stops the robot.
    pub fn cycle(
        &mut self,
        currents_per_mille: &Screws,
        measured_m: &Screws,
    ) -> Result<Screws, ServoFault> {
        if let Some(f) = &self.fault {
            return Err(f.clone());
        }
        let Some(active) = self.active.as_mut() else {
            self.rate_m_s = [[0.0; 3]; 6];
            return Ok(self.command_m);
        };
        let dt = self.dt_s;
        // Whether the drives stand at the last commands (this feedback answers them).
        let at_commands = (0..6)
            .all(|i| (0..3).all(|s| (measured_m[i][s] - self.command_m[i][s]).abs() <= SETTLED_M));
        // The plan's clock, slowed near the footholds (never stopped: 5 % at the least).
        let wanted = active.approach_rate(&self.touchdown, dt).clamp(0.05, 1.0);
        active.clock_rate = wanted.min(active.clock_rate + CLOCK_RATE_RISE_PER_S * dt);
        active.t_s += dt * active.clock_rate;
        let total = active.trajectory.duration_s();
        let sample = active.trajectory.sample(active.t_s);
        active.feet_at_t_m = sample.feet_m;
        let body = BodyPose::new(sample.body_m, sample.orientation);
        let mut next = self.command_m;
        let td = &self.touchdown;
        let a_max = self.model.screw_max_accel_m_s2;
        let weight = active.offset_weight();
        let offset = active.start_offset_m;
        let ik = |leg: LegId, foot: &Vector3<f64>| {
            let mut screws = self
                .model
                .screws_from_ground(leg, &body, foot)
                .map_err(|e| ServoFault::Kinematics {
                    leg: leg.number(),
                    reason: e.to_string(),
                })?;
            for (s, o) in screws.iter_mut().zip(offset[leg.index()]) {
                *s += o * weight;
            }
            Ok(screws)
        };
        for leg in LegId::all() {
            let i = leg.index();
            let Some(k) = active.swing.iter().position(|l| *l == leg) else {
                next[i] = ik(leg, &sample.feet_m[i])?;
                continue;
            };
            if !active.touched[k] {
                // This feedback answers the last cycle's commands, made for the last body.
                active.fed_back[k].push((self.body, measured_m[i]));
            }
            // Touchdown counts from the start of the descent.
            if !active.touched[k] && active.t_s >= active.descent_s {
                active.touched[k] = self.detectors[i].update(
                    &currents_per_mille[i],
                    td.current_threshold_per_mille,
                    self.debounce_cycles,
                );
                if active.touched[k] {
                    // The feedback in which the load first showed: the position and the
                    // current come in the same frames.
                    let ago = self.detectors[i].loaded_cycles().saturating_sub(1) as usize;
                    active.contact_m[k] =
                        active.fed_back[k].back(ago).and_then(|(body, screws)| {
                            let foot = self.model.foot_body_from_screws(leg, &screws).ok()?;
                            Some(body.body_to_ground(&foot))
                        });
                }
            }
            if active.stopped[k] {
                // On the ground: the foot stays where it stopped while the body moves on (held
                // screws would drag it along with the body), drawn back to where its load
                // began at the approach speed.
                if let Some(contact) = active.contact_m[k] {
                    let back = contact - active.planted_m[k];
                    let speed_m_s = ramped_speed_m_s(
                        active.draw_back_m_s[k],
                        td.extension_speed_m_s,
                        td.approach_decel_m_s2,
                        back.norm(),
                        dt,
                    );
                    active.draw_back_m_s[k] = speed_m_s;
                    let step_m = speed_m_s * dt;
                    if back.norm() <= step_m.max(DRAWN_BACK_M) {
                        active.planted_m[k] = contact;
                        active.contact_m[k] = None;
                    } else {
                        active.planted_m[k] += back * (step_m / back.norm());
                    }
                }
                next[i] = ik(leg, &active.planted_m[k])?;
            } else if active.touched[k] {
                // Bring the foot to rest on the ground at the screws' maximum deceleration:
                // each screw toward the speed that holds the commanded foot where it is while
                // the body moves on (screws brought to rest instead would drag the foot along
                // the ground, and jump in speed once it is planted).
                let foot = self
                    .model
                    .foot_body_from_screws(leg, &self.command_m[i])
                    .map_err(|e| ServoFault::Kinematics {
                        leg: leg.number(),
                        reason: e.to_string(),
                    })?;
                let hold = ik(leg, &self.body.body_to_ground(&foot))?;
                let mut all_still = true;
                for s in 0..3 {
                    let v = self.rate_m_s[i][s];
                    let v_hold = (hold[s] - self.command_m[i][s]) / dt;
                    let change = (v_hold - v).clamp(-a_max * dt, a_max * dt);
                    next[i][s] = self.command_m[i][s] + (v + change) * dt;
                    all_still &= (v_hold - v).abs() <= a_max * dt;
                }
                if all_still {
                    let foot = self
                        .model
                        .foot_body_from_screws(leg, &next[i])
                        .map_err(|e| ServoFault::Kinematics {
                            leg: leg.number(),
                            reason: e.to_string(),
                        })?;
                    active.planted_m[k] = body.body_to_ground(&foot);
                    active.stopped[k] = true;
                }
            } else if active.t_s <= total {
                next[i] = ik(leg, &sample.feet_m[i])?;
            } else {
                // Past the plan without touchdown: extend straight down.
                active.extension_m_s[k] = (active.extension_m_s[k] + td.approach_decel_m_s2 * dt)
                    .min(td.extension_speed_m_s);
                active.extension_m[k] += active.extension_m_s[k] * dt;
                if active.extension_m[k] > td.max_extension_m {
                    let fault = ServoFault::NoGround {
                        leg: leg.number(),
                        max_extension_m: td.max_extension_m,
                    };
                    self.fault = Some(fault.clone());
                    self.phase = StepPhase::Fault;
                    return Err(fault);
                }
                let foot = sample.feet_m[i] - Vector3::z() * active.extension_m[k];
                next[i] = ik(leg, &foot)?;
            }
        }
        // No command changes its speed faster than its screw can: each is held to the
        // acceleration limit, following what was asked within MAX_ACCEL_LAG_M or stopping the
        // robot. The planner checked the plan's accelerations every millisecond, but the plan's
        // clock slows and speeds up again around touchdown (by up to about 80 % more at 250 Hz
        // in the walks, micrometres of lag), and this holds for whatever plan reaches the servo.
        for leg in LegId::all() {
            let i = leg.index();
            for s in 0..3 {
                let wanted_m_s = (next[i][s] - self.command_m[i][s]) / dt;
                let change_m_s = (wanted_m_s - self.rate_m_s[i][s]).clamp(-a_max * dt, a_max * dt);
                let held_m = self.command_m[i][s] + (self.rate_m_s[i][s] + change_m_s) * dt;
                let lag_m = (held_m - next[i][s]).abs();
                self.peak_accel_lag_m = self.peak_accel_lag_m.max(lag_m);
                if lag_m > MAX_ACCEL_LAG_M {
                    let fault = ServoFault::TooAbrupt {
                        leg: leg.number(),
                        screw: s + 1,
                        lag_m,
                        max_lag_m: MAX_ACCEL_LAG_M,
                        max_m_s2: a_max,
                    };
                    self.fault = Some(fault.clone());
                    self.phase = StepPhase::Fault;
                    return Err(fault);
                }
                next[i][s] = held_m;
            }
        }
        if let Err(fault) = checked_commands(&self.model, &self.command_m, &next, dt) {
            self.fault = Some(fault.clone());
            self.phase = StepPhase::Fault;
            return Err(fault);
        }
        for i in 0..6 {
            for s in 0..3 {
                self.rate_m_s[i][s] = (next[i][s] - self.command_m[i][s]) / dt;
            }
        }
        self.command_m = next;
        self.body = body;
        for (k, leg) in active.swing.iter().enumerate() {
            self.contacts[leg.index()] = active.touched[k];
        }
        self.phase = if active.t_s > total {
            StepPhase::Extending
        } else {
            StepPhase::Moving
        };
        // The step ends with the swing feet down where their loads began and the drives at
        // their commands, so that the state the next plan starts from is the one the robot
        // holds (a plan from trailing drives would move the stance feet by the trail over its
        // lift). Drives that do not get there (a real drive under load may keep an error) end
        // it after SETTLE_TIMEOUT_S.
        let swing_settled = (0..3).all(|k| active.stopped[k] && active.contact_m[k].is_none());
        let ended = active.t_s >= total
            && swing_settled
            && (at_commands || {
                let since = *active.settled_at_s.get_or_insert(active.t_s);
                active.t_s - since >= SETTLE_TIMEOUT_S
            });
        if ended {
            self.active = None;
            self.phase = StepPhase::Holding;
            self.step_index += 1;
            self.contacts = [true; 6];
            self.rate_m_s = [[0.0; 3]; 6];
        }
        Ok(self.command_m)
    }
}

#[cfg(test)]
mod tests {
    use super::debounce_cycles;

    #[test]
    fn the_debounce_time_is_whole_cycles_rounded_up_and_one_at_the_least() {
        assert_eq!(debounce_cycles(0.005, 1000.0), 5, "an exact multiple stays");
        assert_eq!(debounce_cycles(0.005, 250.0), 2, "1.25 cycles: 2");
        assert_eq!(debounce_cycles(0.004, 250.0), 1);
        assert_eq!(debounce_cycles(0.0001, 250.0), 1, "never under one cycle");
        assert_eq!(debounce_cycles(0.0051, 1000.0), 6);
    }
}
