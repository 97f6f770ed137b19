//! The servo core driving 18 simulated CiA 402 drives (one bus per leg, frames exchanged every
//! millisecond): bring-up, a planned step tracked within tolerance, early and late touchdown,
//! and a drive fault leading to a quick stop of every drive.

use std::path::Path;
use std::sync::OnceLock;

use hexapod_bridge::canopen::{sync_frame, Emcy};
use hexapod_bridge::cia402::{controlword, State};
use hexapod_bridge::master::{command_frame, BringUp, DriveSetup};
use hexapod_bridge::simdrive::{DriveSettings, SimDrive};
use hexapod_bridge::units::Scaling;
use hexapod_bridge::{canopen::NodeId, CanFrame};
use hexapod_model::config::{load_file, PlannerConfig, RobotConfig};
use hexapod_model::messages::{StepPhase, StepPlan};
use hexapod_model::{LegId, RobotModel};
use hexapod_planner::{Planner, ReferencePath, RobotSnapshot, TerrainMap};
use hexapod_servo::{PlanRejected, ServoCore, ServoFault};
use hexapod_terrain::HeightField;

fn config_dir() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../config"))
}

fn robot_config() -> &'static RobotConfig {
    static C: OnceLock<RobotConfig> = OnceLock::new();
    C.get_or_init(|| load_file(&config_dir().join("robot.toml")).unwrap())
}

fn model() -> &'static RobotModel {
    static M: OnceLock<RobotModel> = OnceLock::new();
    M.get_or_init(|| RobotModel::from_config(robot_config()).unwrap())
}

/// A robot standing on `ground` with its plan for step 0.
fn planned_step(ground: &HeightField) -> (RobotSnapshot, StepPlan) {
    let planner_config: PlannerConfig = load_file(&config_dir().join("planner.toml")).unwrap();
    let mut planner = Planner::new(model().clone(), planner_config);
    let map = TerrainMap::from_height_field(ground, (1.0, 0.0), 4.0, 0.025).unwrap();
    let robot = RobotSnapshot::standstill(model(), &map, 1.0, 0.0, 0.0, 0).unwrap();
    let outcome = planner
        .plan_step(&robot, &map, &ReferencePath::Heading { yaw_rad: 0.0 })
        .unwrap();
    (robot.clone(), outcome.step_plan(0, 1, 0))
}

/// The robot's hardware: six buses of three drives, and the ground they press on.
struct Rig {
    buses: Vec<Vec<SimDrive>>,
    scaling: Scaling,
    ground: HeightField,
    now_ms: u64,
    emcy: Vec<(usize, usize, Emcy)>,
}

impl Rig {
    fn new(robot: &RobotSnapshot, ground: HeightField) -> Self {
        let c = robot_config();
        let scaling = Scaling {
            metres_per_count: c.drives.metres_per_count,
        };
        let buses = LegId::all()
            .map(|leg| {
                let i = leg.index();
                let screws = model()
                    .screws_from_ground(leg, &robot.body, &robot.feet_m[i])
                    .unwrap();
                (0..3)
                    .map(|s| {
                        SimDrive::new(DriveSettings::of_robot(
                            c,
                            NodeId::new(c.legs[i].node_ids[s]).unwrap(),
                            screws[s],
                        ))
                    })
                    .collect()
            })
            .collect();
        Self {
            buses,
            scaling,
            ground,
            now_ms: 0,
            emcy: Vec::new(),
        }
    }

    /// One millisecond: frames to each bus, the drives step; what each bus sent back.
    fn exchange(&mut self, to_buses: &[Vec<CanFrame>]) -> Vec<Vec<CanFrame>> {
        self.now_ms += 1;
        let now = self.now_ms;
        self.buses
            .iter_mut()
            .zip(to_buses)
            .enumerate()
            .map(|(b, (drives, frames))| {
                let mut out = Vec::new();
                for (s, d) in drives.iter_mut().enumerate() {
                    for f in frames {
                        out.extend(d.on_frame(f, now));
                    }
                    let sent = d.step(0.001, now);
                    for f in &sent {
                        if let Ok((_, e)) = Emcy::parse(f) {
                            self.emcy.push((b, s, e));
                        }
                    }
                    out.extend(sent);
                }
                out
            })
            .collect()
    }

    fn bring_up(&mut self) {
        let c = robot_config();
        let window = (c.drives.following_window_m / c.drives.metres_per_count) as u32;
        let limits = [
            self.scaling
                .counts(c.leg.screw_min_m[0].min(c.leg.screw_min_m[1]))
                .unwrap(),
            self.scaling
                .counts(c.leg.screw_max_m[0].max(c.leg.screw_max_m[1]))
                .unwrap(),
        ];
        let mut boot: Vec<Vec<CanFrame>> = self
            .buses
            .iter_mut()
            .map(|drives| drives.iter_mut().flat_map(|d| d.boot(0)).collect())
            .collect();
        let mut bring_ups = Vec::new();
        let mut to_buses = Vec::new();
        for drives in &self.buses {
            let setups = drives
                .iter()
                .map(|d| DriveSetup {
                    node: d.node(),
                    heartbeat_ms: c.drives.heartbeat_ms,
                    limits_counts: limits,
                    following_window_counts: window,
                })
                .collect();
            let (b, frames) = BringUp::start(setups, 0, 50, 500);
            bring_ups.push(b);
            to_buses.push(frames);
        }
        for _ in 0..500 {
            let mut received = self.exchange(&to_buses);
            for (r, b) in received.iter_mut().zip(&mut boot) {
                r.append(b);
            }
            to_buses = received
                .iter()
                .zip(&mut bring_ups)
                .map(|(r, b)| b.poll(r, self.now_ms).unwrap())
                .collect();
            if bring_ups.iter().all(BringUp::done) {
                return;
            }
        }
        panic!("bring-up did not finish");
    }

    /// Screw positions and currents of every drive as the TPDOs would report them.
    fn measured(&self) -> ([[f64; 3]; 6], [[f64; 3]; 6]) {
        let mut screws = [[0.0; 3]; 6];
        let mut currents = [[0.0; 3]; 6];
        for (i, drives) in self.buses.iter().enumerate() {
            for (s, d) in drives.iter().enumerate() {
                screws[i][s] = d.position_m();
                currents[i][s] = f64::from(
                    d.read(hexapod_bridge::canopen::sdo::Address {
                        index: 0x6078,
                        subindex: 0,
                    })
                    .map(|b| i16::from_le_bytes([b[0], b[1]]))
                    .unwrap(),
                );
            }
        }
        (screws, currents)
    }

    /// The ground pushes back on every foot at or below it (a sixth of the weight each for
    /// simplicity: touchdown detection only needs the current to rise).
    fn contact(&mut self, servo: &ServoCore) {
        let (screws, _) = self.measured();
        let body = servo.planned_body();
        let weight = model().body.total_mass_kg * 9.81;
        for leg in LegId::all() {
            let i = leg.index();
            let foot =
                body.body_to_ground(&model().foot_body_from_screws(leg, &screws[i]).unwrap());
            let ground = self.ground.height_at(foot.x, foot.y).unwrap();
            let force = if foot.z <= ground + 1e-3 {
                weight / 3.0
            } else {
                0.0
            };
            for d in &mut self.buses[i] {
                d.set_load_force(force);
            }
        }
    }

    /// One servo cycle over the buses.
    fn cycle(&mut self, servo: &mut ServoCore) -> Result<[[f64; 3]; 6], ServoFault> {
        self.contact(servo);
        let (screws, currents) = self.measured();
        let commands = servo.cycle(&currents, &screws)?;
        let frames: Vec<Vec<CanFrame>> = self
            .buses
            .iter()
            .enumerate()
            .map(|(i, drives)| {
                let mut f: Vec<CanFrame> = drives
                    .iter()
                    .enumerate()
                    .map(|(s, d)| {
                        let target = self.scaling.counts(commands[i][s]).unwrap();
                        command_frame(d.node(), controlword::ENABLE_OPERATION, target)
                    })
                    .collect();
                f.push(sync_frame());
                f
            })
            .collect();
        self.exchange(&frames);
        Ok(commands)
    }
}

fn flat(height: impl Fn(f64, f64) -> f64) -> HeightField {
    HeightField::from_fn(-1.0, -2.0, 0.01, 500, 400, height).unwrap()
}

fn servo_for(robot: &RobotSnapshot, rig: &Rig) -> ServoCore {
    let (screws, _) = rig.measured();
    let c = robot_config();
    ServoCore::new(
        model().clone(),
        c.touchdown.clone(),
        c.drives.cycle_hz,
        screws,
        robot.body,
        0,
    )
}

/// Run the step to its end; the largest tracking error on the way.
fn run_step(rig: &mut Rig, servo: &mut ServoCore, plan: &StepPlan) -> f64 {
    servo.accept_plan(plan).unwrap();
    let limit = (plan.segment_durations_s.iter().sum::<f64>() * 1000.0) as u64 + 5000;
    let mut worst = 0.0f64;
    for _ in 0..limit {
        let commands = rig.cycle(servo).unwrap();
        let (screws, _) = rig.measured();
        for i in 0..6 {
            for s in 0..3 {
                worst = worst.max((commands[i][s] - screws[i][s]).abs());
            }
        }
        if servo.phase() == StepPhase::Holding {
            return worst;
        }
    }
    panic!("the step did not end");
}

#[test]
fn a_planned_step_is_tracked_and_ends_on_its_footholds() {
    let ground = flat(|_, _| 0.0);
    let (robot, plan) = planned_step(&ground);
    let mut rig = Rig::new(&robot, ground);
    rig.bring_up();
    let mut servo = servo_for(&robot, &rig);
    // A plan for another step, or not from here, is refused.
    let mut wrong = plan.clone();
    wrong.step_index = 3;
    assert!(servo.accept_plan(&wrong).is_err());
    let worst = run_step(&mut rig, &mut servo, &plan);
    assert!(worst < 0.002, "tracking error {worst} m");
    assert_eq!(servo.step_index(), 1);
    // The step ends with the drives at their commands: the next plan starts from the
    // configuration the robot holds.
    let (held, _) = rig.measured();
    for (i, (held, commanded)) in held.iter().zip(servo.commands_m()).enumerate() {
        for (s, (h, c)) in held.iter().zip(commanded).enumerate() {
            let off = (h - c).abs();
            assert!(
                off <= 2e-4,
                "leg {} L{}: {off} m from its command",
                i + 1,
                s + 1
            );
        }
    }
    assert!(rig.emcy.is_empty(), "{:?}", rig.emcy);
    // The swing feet stand on their footholds.
    let (screws, _) = rig.measured();
    let end = servo.planned_body();
    for leg in [1u8, 3, 5] {
        let leg = LegId::new(leg).unwrap();
        let foot = end.body_to_ground(
            &model()
                .foot_body_from_screws(leg, &screws[leg.index()])
                .unwrap(),
        );
        let planned = nalgebra::Vector3::from(plan.configurations[3].feet_m[leg.index()]);
        assert!(
            (foot - planned).norm() < 0.005,
            "leg {}: {foot} vs {planned}",
            leg.number()
        );
    }
}

/// The plan with stance leg 2's foot moved `dz_m` up in every configuration, as if the
/// robot state it was made from had been a little off.
fn with_leg2_shifted(plan: &StepPlan, dz_m: f64) -> StepPlan {
    let mut shifted = plan.clone();
    for c in shifted.configurations.iter_mut() {
        c.feet_m[1][2] += dz_m;
    }
    shifted
}

#[test]
fn a_plan_a_little_off_the_commands_is_joined_without_a_jump_and_one_far_off_is_refused() {
    let ground = flat(|_, _| 0.0);
    let (robot, plan) = planned_step(&ground);
    let mut rig = Rig::new(&robot, ground);
    rig.bring_up();
    let mut servo = servo_for(&robot, &rig);
    match servo.accept_plan(&with_leg2_shifted(&plan, 0.02)) {
        Err(PlanRejected::NotFromHere {
            leg: 2, error_m, ..
        }) => assert!(error_m > 0.005),
        other => panic!("a plan 20 mm off was not refused as not from here: {other:?}"),
    }
    // 3 mm off: taken, and the offset blended out with the commands never moving faster
    // than a screw can.
    let shifted = with_leg2_shifted(&plan, 0.003);
    servo.accept_plan(&shifted).unwrap();
    let c = robot_config();
    let max_step_m = model().screw_max_speed_m_s / c.drives.cycle_hz;
    let mut last = *servo.commands_m();
    let mut biggest_m = 0.0f64;
    while servo.phase() != StepPhase::Holding {
        let commands = rig.cycle(&mut servo).unwrap();
        for s in 0..3 {
            biggest_m = biggest_m.max((commands[1][s] - last[1][s]).abs());
        }
        last = commands;
    }
    assert!(
        biggest_m <= max_step_m,
        "leg 2 moved {biggest_m} m in a cycle, more than the {max_step_m} m a screw can"
    );
    assert!(rig.emcy.is_empty(), "{:?}", rig.emcy);
    // At the end leg 2 stands where the shifted plan puts it: the offset is gone.
    let end = &shifted.configurations[3];
    let planned = model()
        .screws_from_ground(
            LegId::new(2).unwrap(),
            &servo.planned_body(),
            &end.feet_m[1].into(),
        )
        .unwrap();
    for s in 0..3 {
        assert!(
            (last[1][s] - planned[s]).abs() < 1e-9,
            "L{}: {} vs {}",
            s + 1,
            last[1][s],
            planned[s]
        );
    }
}

#[test]
fn early_and_late_touchdown_stop_and_extend_the_swing_legs() {
    let ground = flat(|_, _| 0.0);
    let (robot, plan) = planned_step(&ground);
    let foothold = |leg: usize| nalgebra::Vector3::from(plan.configurations[3].feet_m[leg - 1]);
    let (early, late) = (foothold(1), foothold(5));
    // Around leg 1's foothold the ground is 3 cm higher; around leg 5's, 3 cm lower.
    let uneven = flat(move |x, y| {
        if (x - early.x).hypot(y - early.y) < 0.12 {
            0.03
        } else if (x - late.x).hypot(y - late.y) < 0.12 {
            -0.03
        } else {
            0.0
        }
    });
    let mut rig = Rig::new(&robot, uneven);
    rig.bring_up();
    let mut servo = servo_for(&robot, &rig);
    // Cycle by cycle: once leg 1 is on the raised ground, its commanded foot stops, is drawn
    // back up to where its load began, and then stays put in the ground frame while the body
    // finishes the step (held screws would drag it along).
    servo.accept_plan(&plan).unwrap();
    let commanded_foot = |servo: &ServoCore, leg: usize| {
        servo.planned_body().body_to_ground(
            &model()
                .foot_body_from_screws(LegId::new(leg as u8).unwrap(), &servo.commands_m()[leg - 1])
                .unwrap(),
        )
    };
    // After leg 1's touchdown: its commanded foot and the body, each cycle.
    let mut after_contact: Vec<(nalgebra::Vector3<f64>, nalgebra::Vector3<f64>)> = Vec::new();
    for _ in 0..20_000 {
        rig.cycle(&mut servo).unwrap();
        if servo.phase() == StepPhase::Holding {
            break;
        }
        if servo.contacts()[0] {
            after_contact.push((commanded_foot(&servo, 1), servo.planned_body().position()));
        }
    }
    assert_eq!(servo.phase(), StepPhase::Holding, "the step did not end");
    assert!(
        !after_contact.is_empty(),
        "leg 1 never touched the raised ground"
    );
    let (last_foot, last_body) = *after_contact.last().unwrap();
    let settled_at = after_contact
        .iter()
        .rposition(|(f, _)| (f - last_foot).norm() > 1e-4)
        .map_or(0, |k| k + 1);
    // Pressed on past the contact (debounce, deceleration), then drawn back within 0.3 s.
    let deepest = after_contact
        .iter()
        .map(|(f, _)| f.z)
        .fold(f64::INFINITY, f64::min);
    assert!(
        last_foot.z - deepest > 5e-4,
        "no press to draw back: {deepest} vs {last_foot}"
    );
    assert!(
        settled_at < 300,
        "settled {settled_at} cycles after the contact"
    );
    // Held there while the body moved on.
    let moved_m = (last_body - after_contact[settled_at].1).norm();
    assert!(
        moved_m > 0.005,
        "the body moved {moved_m} m after leg 1 settled"
    );
    let (screws, _) = rig.measured();
    let end = servo.planned_body();
    let foot = |leg: u8| {
        let leg = LegId::new(leg).unwrap();
        end.body_to_ground(
            &model()
                .foot_body_from_screws(leg, &screws[leg.index()])
                .unwrap(),
        )
    };
    let foot_z = |leg: u8| foot(leg).z;
    // Standing on the raised ground where its load began (within a cycle's travel and the
    // drives' lag), extended to the low.
    assert!((foot_z(1) - 0.03).abs() < 0.001, "leg 1 at {}", foot_z(1));
    assert!((foot_z(5) + 0.03).abs() < 0.01, "leg 5 at {}", foot_z(5));
    assert!((foot_z(3) - 0.0).abs() < 0.01, "leg 3 at {}", foot_z(3));
}

#[test]
fn a_drive_fault_quick_stops_every_drive() {
    let ground = flat(|_, _| 0.0);
    let (robot, plan) = planned_step(&ground);
    let mut rig = Rig::new(&robot, ground);
    rig.bring_up();
    let mut servo = servo_for(&robot, &rig);
    servo.accept_plan(&plan).unwrap();
    for k in 0..3000 {
        if k == 1500 {
            rig.buses[3][1].inject_fault(0x2310); // leg 4, L2: overcurrent
        }
        rig.cycle(&mut servo).unwrap();
        if let Some((bus, screw, e)) = rig.emcy.first().copied() {
            // What the servo process does on an EMCY: fault, and quick stop to every drive.
            servo.fault(ServoFault::Drive(format!(
                "leg {} L{} EMCY 0x{:04X}",
                bus + 1,
                screw + 1,
                e.error_code
            )));
            let stop: Vec<Vec<CanFrame>> = rig
                .buses
                .iter()
                .map(|drives| {
                    drives
                        .iter()
                        .map(|d| command_frame(d.node(), controlword::QUICK_STOP, 0))
                        .collect()
                })
                .collect();
            rig.exchange(&stop);
            break;
        }
    }
    assert!(matches!(
        servo.cycle(&[[0.0; 3]; 6], &rig.measured().0),
        Err(ServoFault::Drive(_))
    ));
    assert_eq!(servo.phase(), StepPhase::Fault);
    let before: Vec<f64> = rig
        .buses
        .iter()
        .flatten()
        .map(SimDrive::position_m)
        .collect();
    for _ in 0..500 {
        rig.exchange(&vec![Vec::new(); 6]);
    }
    for (k, d) in rig.buses.iter().flatten().enumerate() {
        assert!(
            matches!(d.state(), State::SwitchOnDisabled | State::Fault),
            "drive {k} is {:?}",
            d.state()
        );
        // Braked within the deceleration distance of 0.1 m/s at 1 m/s^2 (5 mm).
        assert!((d.position_m() - before[k]).abs() < 0.006);
    }
}

#[test]
fn a_foot_meeting_the_ground_early_within_the_band_meets_it_at_the_approach_speed() {
    let ground = flat(|_, _| 0.0);
    let (robot, plan) = planned_step(&ground);
    let td = &robot_config().touchdown;
    let early = nalgebra::Vector3::from(plan.configurations[3].feet_m[0]);
    // The ground 2 cm higher around leg 1's foothold: inside the approach band, where the
    // map's error puts it.
    let raised_m = 0.02;
    assert!(raised_m < td.approach_band_m);
    // Without the slow-down the foot would meet it at the plan's own speed there: several
    // times the approach speed, so the press would be several times deeper.
    let trajectory = hexapod_planner::trajectory::StepTrajectory::from_plan(&plan);
    let plan_speed_at = |height_m: f64| {
        let mut t = trajectory.duration_s();
        while trajectory.sample(t).feet_m[0].z < early.z + height_m {
            t -= 1e-3;
        }
        (trajectory.sample(t).feet_m[0].z - trajectory.sample(t + 1e-3).feet_m[0].z) / 1e-3
    };
    let unslowed_m_s = plan_speed_at(raised_m);
    assert!(
        unslowed_m_s > 2.0 * td.extension_speed_m_s,
        "the plan meets the raised ground at only {unslowed_m_s} m/s"
    );
    let mut rig = Rig::new(
        &robot,
        flat(move |x, y| {
            if (x - early.x).hypot(y - early.y) < 0.12 {
                raised_m
            } else {
                0.0
            }
        }),
    );
    rig.bring_up();
    let mut servo = servo_for(&robot, &rig);
    servo.accept_plan(&plan).unwrap();
    let measured_foot = |rig: &Rig, servo: &ServoCore| {
        let (screws, _) = rig.measured();
        servo.planned_body().body_to_ground(
            &model()
                .foot_body_from_screws(LegId::new(1).unwrap(), &screws[0])
                .unwrap(),
        )
    };
    // Leg 1's measured foot height, cycle by cycle, and when it touched down.
    let mut heights = Vec::new();
    let mut touched_at = None;
    for k in 0..40_000 {
        rig.cycle(&mut servo).unwrap();
        heights.push(measured_foot(&rig, &servo).z);
        if touched_at.is_none() && servo.contacts()[0] {
            touched_at = Some(k);
        }
        if servo.phase() == StepPhase::Holding {
            break;
        }
    }
    assert_eq!(servo.phase(), StepPhase::Holding, "the step did not end");
    let touched_at = touched_at.expect("leg 1 touched the raised ground");
    let dt = 1.0 / robot_config().drives.cycle_hz;
    // Over the last 20 ms before the touchdown was declared the foot came down at no more
    // than the approach speed (with the drives' lag, a tenth more).
    let speed_m_s = (heights[touched_at - 20] - heights[touched_at]) / (20.0 * dt);
    assert!(
        speed_m_s <= 1.1 * td.extension_speed_m_s,
        "met the ground at {speed_m_s} m/s (the plan's own {unslowed_m_s} m/s)"
    );
    // The press past where the load began (1 mm above the ground in this rig) stays under a
    // millimetre and a half: at the plan's speed it would have been v t_debounce + v^2 / 2a.
    let deepest = heights[touched_at..]
        .iter()
        .fold(f64::INFINITY, |a, &b| a.min(b));
    let press_m = raised_m + 1e-3 - deepest;
    assert!(press_m < 1.5e-3, "pressed {press_m} m past the contact");
}
