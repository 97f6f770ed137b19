//! A standing start and its planned first step for the servo's tests, benchmarks and fuzz
//! targets, without the planner: the shipped configuration and the plan in
//! `fixtures/first_step_on_flat.json`, which the planner's `servo_fixture` test keeps equal to
//! what the planner plans now; and [`DriveRig`], the servo's loop on 18 simulated drives. Test
//! support: it panics on a configuration or fixture that does not load.

use std::path::Path;

use hexapod_bridge::canopen::{Emcy, Function};
use hexapod_bridge::cia402::State;
use hexapod_bridge::master::pdo_layout;
use hexapod_bridge::simdrive::{DriveSettings, SimDrive};
use hexapod_bridge::units::Scaling;
use hexapod_bridge::CanFrame;
use hexapod_model::config::{load_file, RobotConfig};
use hexapod_model::messages::StepPhase;
use hexapod_model::messages::{decode, Message, StepPlan};
use hexapod_model::{BodyPose, LegId, RobotKinematics, Screws};
use nalgebra::Vector3;

use crate::{
    BusLayout, Outbox, PlanRejected, ServoCore, ServoError, ServoEvent, ServoFault, ServoLoop,
    StartPose, Tick,
};

/// The robot standing 1 m into flat ground (z = 0) facing +x, and its plan for step 0.
pub struct FirstStep {
    pub robot: RobotConfig,
    pub kinematics: RobotKinematics,
    /// The body where the plan starts.
    pub body: BodyPose,
    /// The feet where the plan starts, ground frame.
    pub feet_m: [Vector3<f64>; 6],
    pub plan: StepPlan,
}

impl FirstStep {
    /// The workspace's shipped `config/robot.toml` and the fixture plan.
    pub fn shipped() -> Self {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
        let robot: RobotConfig = load_file(&dir.join("robot.toml")).expect("robot.toml");
        let kinematics = RobotKinematics::from_config(&robot);
        let plan: StepPlan = decode(
            include_bytes!("../fixtures/first_step_on_flat.json"),
            Some(StepPlan::SCHEMA),
        )
        .expect("fixtures/first_step_on_flat.json");
        let first = &plan.configurations[0];
        Self {
            body: BodyPose::new(Vector3::from(first.body_m), plan.start_orientation),
            feet_m: first.feet_m.map(Vector3::from),
            robot,
            kinematics,
            plan,
        }
    }

    /// The same start and plan moved by `(dx_m, dy_m)` over the flat ground.
    pub fn shifted(mut self, dx_m: f64, dy_m: f64) -> Self {
        let shift = |p: &mut [f64; 3]| {
            p[0] += dx_m;
            p[1] += dy_m;
        };
        for c in &mut self.plan.configurations {
            shift(&mut c.body_m);
            c.feet_m.iter_mut().for_each(shift);
        }
        let first = &self.plan.configurations[0];
        self.body = BodyPose::new(Vector3::from(first.body_m), self.plan.start_orientation);
        self.feet_m = first.feet_m.map(Vector3::from);
        self
    }

    /// The screw lengths of the standing start.
    pub fn screws(&self) -> Screws {
        std::array::from_fn(|i| {
            self.kinematics
                .screws_from_ground(LegId::from_index(i), &self.body, &self.feet_m[i])
                .expect("the standing start is reachable")
        })
    }
}

/// Which frames from the drives reach the servo, by bus, node, function and time.
pub type Deliver = Box<dyn FnMut(usize, &CanFrame, u64) -> Delivery>;

pub enum Delivery {
    Now,
    /// Held back this many milliseconds (a loaded bus).
    After(u64),
    Never,
}

/// The robot's hardware (six buses of three drives, and the ground they press on) and the
/// servo's loop, run millisecond by millisecond as the servo process runs it.
pub struct DriveRig {
    pub kinematics: RobotKinematics,
    pub servo: ServoLoop,
    pub layout: Vec<BusLayout>,
    /// The drives of each bus, in the loop's bus and node order.
    pub buses: Vec<Vec<SimDrive>>,
    pub scaling: Scaling,
    /// The ground height under a point, `None` off the ground.
    pub ground: std::rc::Rc<dyn Fn(f64, f64) -> Option<f64>>,
    pub now_ms: u64,
    pub out: Outbox,
    pub deliver: Deliver,
    /// Frames held back: (due, bus, frame).
    pub delayed: Vec<(u64, usize, CanFrame)>,
    /// Every event of the loop, in order.
    pub events: Vec<ServoEvent>,
    /// EMCYs the drives sent: (bus, drive, EMCY).
    pub emcy: Vec<(usize, usize, Emcy)>,
    /// Every target the loop sent, (leg, screw, metres).
    pub targets: Vec<(usize, usize, f64)>,
    /// When the stand-up ended, on the rig's clock.
    pub stood_up_ms: u64,
}

impl DriveRig {
    pub fn new(robot: &FirstStep, ground: impl Fn(f64, f64) -> Option<f64> + 'static) -> Self {
        let c = &robot.robot;
        let layout = BusLayout::of_robot(c).unwrap();
        let buses = layout
            .iter()
            .map(|bus| {
                bus.drives
                    .iter()
                    .map(|d| {
                        let leg = LegId::from_index(d.leg);
                        let screws = robot
                            .kinematics
                            .screws_from_ground(leg, &robot.body, &robot.feet_m[d.leg])
                            .unwrap();
                        SimDrive::new(DriveSettings::of_robot(c, d.node, screws[d.screw]))
                    })
                    .collect()
            })
            .collect();
        let start = StartPose {
            x_m: robot.body.position().x,
            y_m: robot.body.position().y,
            yaw_rad: robot.body.orientation.yaw_rad,
        };
        let servo = ServoLoop::new(
            robot.kinematics.clone(),
            c,
            layout.clone(),
            start,
            "in-process",
            0,
        )
        .unwrap();
        Self {
            kinematics: robot.kinematics.clone(),
            servo,
            layout,
            buses,
            scaling: Scaling {
                metres_per_count: c.drives.metres_per_count,
            },
            ground: std::rc::Rc::new(ground),
            now_ms: 0,
            out: Outbox::default(),
            deliver: Box::new(|_, _, _| Delivery::Now),
            delayed: Vec::new(),
            events: Vec::new(),
            emcy: Vec::new(),
            targets: Vec::new(),
            stood_up_ms: 0,
        }
    }

    /// A copy to run on from here (a fuzz target's standing start, made once): the same loop,
    /// drives, ground, clock and record, every frame delivered at once.
    pub fn fork(&self) -> Self {
        Self {
            kinematics: self.kinematics.clone(),
            servo: self.servo.clone(),
            layout: self.layout.clone(),
            buses: self.buses.clone(),
            scaling: self.scaling,
            ground: self.ground.clone(),
            now_ms: self.now_ms,
            out: Outbox::default(),
            deliver: Box::new(|_, _, _| Delivery::Now),
            delayed: self.delayed.clone(),
            events: self.events.clone(),
            emcy: self.emcy.clone(),
            targets: self.targets.clone(),
            stood_up_ms: self.stood_up_ms,
        }
    }

    /// The stamp of the next tick: the rig's clock, at 1 s (the shipped plan's stamp) when the
    /// robot has stood up, the state the plan is made from.
    pub fn stamp_ns(&self) -> u64 {
        (1_000_000_000 + self.now_ms * 1_000_000).saturating_sub(self.stood_up_ms * 1_000_000)
    }

    /// The leg and screw of drive `k` of bus `b`.
    pub fn drive_at(&self, b: usize, k: usize) -> (usize, usize) {
        let d = self.layout[b].drives[k];
        (d.leg, d.screw)
    }

    /// One millisecond: the loop's call, its frames to the drives, the drives' step, and what
    /// they sent back to the loop.
    pub fn tick(&mut self) {
        self.try_tick().expect("the loop's step");
    }

    /// [`Self::tick`], the loop's error returned.
    pub fn try_tick(&mut self) -> Result<(), ServoError> {
        self.contact();
        let tick = Tick {
            drive_ms: self.now_ms,
            stamp_ns: self.stamp_ns(),
        };
        self.servo.step(tick, &mut self.out)?;
        self.events.append(&mut self.out.events);
        self.now_ms += 1;
        let now = self.now_ms;
        let rpdo1 = pdo_layout()[0].clone();
        for (b, burst) in self.out.bursts.iter().enumerate() {
            for f in burst {
                if let Some((Function::Rpdo(1), Some(node))) = Function::of(f.id()) {
                    let k = self.layout[b].drives.iter().position(|d| d.node == node);
                    if let (Some(k), Some(v)) = (k, rpdo1.unpack(f.data())) {
                        let (leg, screw) = self.drive_at(b, k);
                        if v[0] != u64::from(hexapod_bridge::cia402::controlword::QUICK_STOP) {
                            let m = self.scaling.metres(v[1] as u32 as i32);
                            self.targets.push((leg, screw, m));
                        }
                    }
                }
            }
        }
        let mut back: Vec<(usize, CanFrame)> = Vec::new();
        for (b, drives) in self.buses.iter_mut().enumerate() {
            for (k, d) in drives.iter_mut().enumerate() {
                for f in &self.out.bursts[b] {
                    back.extend(d.on_frame(f, now).into_iter().map(|f| (b, f)));
                }
                let sent = d.step(0.001, now);
                for f in &sent {
                    if let Ok((_, e)) = Emcy::parse(f) {
                        self.emcy.push((b, k, e));
                    }
                }
                back.extend(sent.into_iter().map(|f| (b, f)));
            }
        }
        for (b, f) in back {
            match (self.deliver)(b, &f, now) {
                Delivery::Now => self.servo.receive(b, &f, now),
                Delivery::After(ms) => self.delayed.push((now + ms, b, f)),
                Delivery::Never => {}
            }
        }
        let (due, later): (Vec<_>, Vec<_>) = self.delayed.drain(..).partition(|d| d.0 <= now);
        self.delayed = later;
        for (_, b, f) in due {
            self.servo.receive(b, &f, now);
        }
        Ok(())
    }

    /// One millisecond with the servo gone (killed): the drives step alone, hearing nothing.
    pub fn tick_without_servo(&mut self) {
        self.now_ms += 1;
        for (b, drives) in self.buses.iter_mut().enumerate() {
            for (k, d) in drives.iter_mut().enumerate() {
                for f in d.step(0.001, self.now_ms) {
                    if let Ok((_, e)) = Emcy::parse(&f) {
                        self.emcy.push((b, k, e));
                    }
                }
            }
        }
    }

    /// Boot the drives, bring every bus up and stand up: the loop takes plans from then on.
    pub fn bring_up(&mut self) {
        self.bring_up_buses();
        for _ in 0..20_000 {
            if self.servo.phase() == Some(StepPhase::Holding) {
                self.stood_up_ms = self.now_ms;
                return;
            }
            self.tick();
        }
        panic!("the stand-up did not finish: {:?}", self.events);
    }

    /// Boot the drives and run until the loop has brought every bus up.
    pub fn bring_up_buses(&mut self) {
        for (b, drives) in self.buses.iter_mut().enumerate() {
            for d in drives.iter_mut() {
                for f in d.boot(0) {
                    self.servo.receive(b, &f, 0);
                }
            }
        }
        for _ in 0..20_000 {
            self.tick();
            if self.servo.is_running() {
                for d in self.buses.iter().flatten() {
                    assert_eq!(
                        d.state(),
                        State::OperationEnabled,
                        "drive {}",
                        d.node().get()
                    );
                }
                return;
            }
        }
        panic!("bring-up did not finish: {:?}", self.events);
    }

    /// Tick until the loop faults, for at most `limit_ms`: the screws measured in the tick
    /// before the fault (where the quick stop began) and the time of the fault.
    pub fn run_until_fault(&mut self, limit_ms: u64) -> ([[f64; 3]; 6], Option<u64>) {
        let mut before = self.measured();
        for _ in 0..limit_ms {
            before = self.measured();
            self.tick();
            if !self.faults().is_empty() {
                return (before, Some(self.now_ms));
            }
        }
        (before, None)
    }

    pub fn core(&self) -> &ServoCore {
        self.servo.core().expect("running")
    }

    /// Screw positions of every drive, legs by screws.
    pub fn measured(&self) -> [[f64; 3]; 6] {
        let mut screws = [[0.0; 3]; 6];
        for (b, drives) in self.buses.iter().enumerate() {
            for (k, d) in drives.iter().enumerate() {
                let (leg, screw) = self.drive_at(b, k);
                screws[leg][screw] = d.position_m();
            }
        }
        screws
    }

    /// The ground pushes back on every foot at or below it (a third of the weight each for
    /// simplicity: touchdown detection only needs the current to rise).
    pub fn contact(&mut self) {
        let Some(body) = self.servo.core().map(ServoCore::planned_body) else {
            return;
        };
        let screws = self.measured();
        let weight = self.kinematics.body.total_mass_kg * 9.81;
        for (b, drives) in self.buses.iter_mut().enumerate() {
            for (drive, at) in drives.iter_mut().zip(&self.layout[b].drives) {
                let leg = at.leg;
                let l = LegId::from_index(leg);
                let foot = self.kinematics.foot_body_from_screws(l, &screws[leg]);
                let ground = foot.as_ref().ok().and_then(|f| {
                    let f = body.body_to_ground(f);
                    (self.ground)(f.x, f.y).map(|g| (f.z, g))
                });
                let Some((foot_z, ground)) = ground else {
                    drive.set_load_force(0.0);
                    continue;
                };
                let force = if foot_z <= ground + 1e-3 {
                    weight / 3.0
                } else {
                    0.0
                };
                drive.set_load_force(force);
            }
        }
    }

    /// What `pick` takes of the loop's events so far.
    pub fn events_of<'a, T>(
        &'a self,
        pick: impl Fn(&'a ServoEvent) -> Option<&'a T>,
    ) -> Vec<&'a T> {
        self.events.iter().filter_map(pick).collect()
    }

    pub fn faults(&self) -> Vec<&ServoFault> {
        self.events_of(|e| match e {
            ServoEvent::QuickStop(f) => Some(f),
            _ => None,
        })
    }

    pub fn refusals(&self) -> Vec<&PlanRejected> {
        self.events_of(|e| match e {
            ServoEvent::PlanRefused(r) => Some(r),
            _ => None,
        })
    }

    /// Every drive quick-stopped (or faulted) and braked within the deceleration distance of
    /// 0.1 m/s at 1 m/s^2 (5 mm) of where it stood at `before`.
    pub fn assert_all_stopped(&mut self, before: &[[f64; 3]; 6]) {
        for _ in 0..500 {
            self.tick();
        }
        let now = self.measured();
        for (b, drives) in self.buses.iter().enumerate() {
            for (k, d) in drives.iter().enumerate() {
                assert!(
                    matches!(d.state(), State::SwitchOnDisabled | State::Fault),
                    "bus {} drive {} is {:?}",
                    self.layout[b].interface,
                    d.node().get(),
                    d.state()
                );
                let (leg, screw) = self.drive_at(b, k);
                let moved = (now[leg][screw] - before[leg][screw]).abs();
                assert!(
                    moved < 0.006,
                    "leg {} L{} moved {moved} m",
                    leg + 1,
                    screw + 1
                );
            }
        }
    }

    /// The newest status the loop published.
    pub fn last_status(&self) -> Option<&hexapod_model::messages::ServoStatus> {
        self.events_of(|e| match e {
            ServoEvent::Status(s) => Some(s),
            _ => None,
        })
        .last()
        .copied()
    }
}
