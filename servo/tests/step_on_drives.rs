//! The servo process's real loop ([`ServoLoop`]) driving 18 simulated CiA 402 drives, one bus
//! per leg, frames exchanged every millisecond: bring-up, a planned step tracked within
//! tolerance, early and late touchdown, and each safety check (screw bounds, the SYNC-answer
//! gate, heartbeat loss, EMCY, the quick stop) by a test that fails when the check is removed.

use std::path::Path;
use std::sync::OnceLock;

use hexapod_bridge::canopen::{Emcy, Function, NodeId};
use hexapod_bridge::cia402::State;
use hexapod_model::config::{load_file, RobotConfig};
use hexapod_model::messages::{Header, OperatorCommand, OperatorVerb, Time, GROUND_FRAME};
use hexapod_model::messages::{StepPhase, StepPlan};
use hexapod_model::trajectory::StepTrajectory;
use hexapod_model::{LegId, RobotKinematics, YawPitchRoll};
use hexapod_servo::testing::{Delivery, DriveRig, FirstStep};
use hexapod_servo::{OperatorInput, Outbox, PlanRejected, ServoCore, ServoEvent, ServoFault};
use hexapod_terrain::HeightField;

fn config_dir() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../config"))
}

fn robot_config() -> &'static RobotConfig {
    static C: OnceLock<RobotConfig> = OnceLock::new();
    C.get_or_init(|| load_file(&config_dir().join("robot.toml")).unwrap())
}

fn model() -> &'static RobotKinematics {
    static M: OnceLock<RobotKinematics> = OnceLock::new();
    M.get_or_init(|| RobotKinematics::from_config(robot_config()))
}

/// The robot standing on flat ground and its plan for step 0.
fn planned_step() -> (FirstStep, StepPlan) {
    let start = FirstStep::shipped();
    let mut plan = start.plan.clone();
    plan.header.seq = 1;
    (start, plan)
}

fn flat(height: impl Fn(f64, f64) -> f64) -> HeightField {
    HeightField::from_fn(-1.0, -2.0, 0.01, 500, 400, height).unwrap()
}

/// The rig's ground: a terrain's heights.
fn heights(field: HeightField) -> impl Fn(f64, f64) -> Option<f64> + 'static {
    move |x, y| field.height_at(x, y)
}

/// The servo's loop running on drives brought up on flat ground, and the plan for step 0.
fn on_flat_ground() -> (DriveRig, StepPlan) {
    let ground = flat(|_, _| 0.0);
    let (robot, plan) = planned_step();
    let mut rig = DriveRig::new(&robot, heights(ground));
    rig.bring_up();
    (rig, plan)
}

fn step_limit_ms(plan: &StepPlan) -> u64 {
    (plan.segment_durations_s.iter().sum::<f64>() * 1000.0) as u64 + 5000
}

#[test]
fn a_planned_step_is_tracked_and_ends_on_its_footholds() {
    let (mut rig, plan) = on_flat_ground();
    // A plan for another step is refused, and named.
    let mut wrong = plan.clone();
    wrong.step_index = 3;
    rig.servo.plan(wrong);
    rig.tick();
    assert!(
        matches!(
            rig.refusals()[..],
            [PlanRejected::WrongStep {
                expected: 0,
                got: 3
            }]
        ),
        "{:?}",
        rig.refusals()
    );
    rig.servo.plan(plan.clone());
    let mut worst = 0.0f64;
    let mut ended = false;
    for k in 0..step_limit_ms(&plan) {
        // The planner republishes its plan until it sees the step start: the same plan again
        // mid-step is a repeat, not a refusal.
        if k == 50 {
            rig.servo.plan(plan.clone());
        }
        rig.tick();
        let (commands, screws) = (*rig.core().commands_m(), rig.measured());
        for i in 0..6 {
            for s in 0..3 {
                worst = worst.max((commands[i][s] - screws[i][s]).abs());
            }
        }
        if rig.core().step_index() == 1 {
            ended = true;
            break;
        }
    }
    assert!(ended, "the step did not end");
    assert!(worst < 0.002, "tracking error {worst} m");
    assert!(rig
        .events
        .iter()
        .any(|e| matches!(e, ServoEvent::PlanAccepted { step_index: 0 })));
    // The step's end is published with the screws it ended on.
    let complete = rig.events_of(|e| match e {
        ServoEvent::StepComplete(c) => Some(c),
        _ => None,
    })[0]
        .clone();
    assert_eq!(complete.step_index, 0);
    // The step ends with the drives at their commands: the next plan starts from the
    // configuration the robot holds.
    let held = rig.measured();
    for (i, (held, commanded)) in held.iter().zip(rig.core().commands_m()).enumerate() {
        for (s, (h, c)) in held.iter().zip(commanded).enumerate() {
            let off = (h - c).abs();
            assert!(
                off <= 2e-4,
                "leg {} L{}: {off} m from its command",
                i + 1,
                s + 1
            );
            assert!((complete.screws_m[i][s] - h).abs() <= 1e-3);
        }
    }
    assert!(rig.emcy.is_empty(), "{:?}", rig.emcy);
    assert!(rig.faults().is_empty(), "{:?}", rig.faults());
    assert!(rig
        .events
        .iter()
        .any(|e| matches!(e, ServoEvent::PlanRepeated { step_index: 0 })));
    // The status counts the three plans received, of them the one refused and the one repeated.
    let last = rig
        .events_of(|e| match e {
            ServoEvent::Status(s) => Some(s),
            _ => None,
        })
        .last()
        .map(|s| (s.plans_received, s.plans_refused, s.plans_repeated));
    assert_eq!(last, Some((3, 1, 1)));
    // The swing feet stand on their footholds.
    let end = rig.core().planned_body();
    for leg in [1u8, 3, 5] {
        let leg = LegId::new(leg).unwrap();
        let foot = end.body_to_ground(
            &model()
                .foot_body_from_screws(leg, &held[leg.index()])
                .unwrap(),
        );
        let planned = nalgebra::Vector3::from(plan.configurations[3].feet_m[leg.index()]);
        assert!(
            (foot - planned).norm() < 0.005,
            "leg {}: {foot} vs {planned}",
            leg.number()
        );
    }
    // The robot state comes at 100 Hz, numbered as published, with the step's progress and
    // the odometry's body near the plan's (the drives trail by a little).
    for _ in 0..10 {
        rig.tick();
    }
    // From the stand-up's end, where the rig's clock starts again at 1 s.
    let stood_up = rig
        .events
        .iter()
        .position(|e| matches!(e, ServoEvent::StoodUp { .. }))
        .expect("stood up");
    let states: Vec<_> = rig.events[stood_up..]
        .iter()
        .filter_map(|e| match e {
            ServoEvent::State(s) => Some(s),
            _ => None,
        })
        .collect();
    assert!(states.len() > 100, "{} states", states.len());
    for w in states.windows(2) {
        assert_eq!(w[1].header.seq, w[0].header.seq + 1);
        let period_ns = w[1].header.timestamp.as_nanos() - w[0].header.timestamp.as_nanos();
        assert_eq!(
            period_ns, 10_000_000,
            "states {} and {}",
            w[0].header.seq, w[1].header.seq
        );
    }
    let last = states.last().unwrap();
    assert_eq!(last.step_index, 1);
    let odometry_off_m = (last.body_pose.position() - end.position()).norm();
    assert!(
        odometry_off_m < 0.005,
        "odometry {odometry_off_m} m off the plan"
    );
}

#[test]
fn the_loop_stands_up_onto_ground_below_its_feet_before_it_takes_a_plan() {
    // The robot held on its stand with every foot 2 cm above flat ground.
    let (robot, plan) = planned_step();
    let mut rig = DriveRig::new(&robot, heights(flat(|_, _| -0.02)));
    rig.bring_up_buses();
    let stand = rig.servo.body().unwrap();
    assert_eq!(rig.servo.phase(), Some(StepPhase::StandingUp));
    rig.servo.plan(plan);
    rig.tick();
    assert!(
        matches!(
            rig.refusals()[..],
            [PlanRejected::Busy(StepPhase::StandingUp)]
        ),
        "{:?}",
        rig.refusals()
    );
    for _ in 0..10_000 {
        if rig.servo.phase() == Some(StepPhase::Holding) {
            break;
        }
        rig.tick();
    }
    assert_eq!(
        rig.servo.phase(),
        Some(StepPhase::Holding),
        "{:?}",
        rig.faults()
    );
    for _ in 0..50 {
        rig.tick();
    }
    // Each foot found the ground 2 cm down (the rig loads a foot from a millimetre above it),
    // within the debounce's travel.
    let reaches: Vec<(u8, f64)> = rig
        .events
        .iter()
        .filter_map(|e| match e {
            ServoEvent::StandUp(hexapod_servo::StandUpEvent::Touched { leg, reach_m }) => {
                Some((*leg, *reach_m))
            }
            _ => None,
        })
        .collect();
    assert_eq!(reaches.len(), 6, "{reaches:?}");
    for (leg, reach_m) in &reaches {
        assert!(
            (0.019..0.0205).contains(reach_m),
            "leg {leg} reached {reach_m} m"
        );
    }
    // The state said so meanwhile, and the walk's core starts with the body levelled over
    // the feet: 2 cm lower than the stand held it, level.
    let phases: Vec<StepPhase> = rig
        .events
        .iter()
        .filter_map(|e| match e {
            ServoEvent::State(s) => Some(s.phase),
            _ => None,
        })
        .collect();
    assert!(phases.len() > 100, "{} states", phases.len());
    let standing_up = phases
        .iter()
        .take_while(|p| **p == StepPhase::StandingUp)
        .count();
    assert!(
        standing_up > 100 && standing_up < phases.len(),
        "{standing_up} of {} states standing up",
        phases.len()
    );
    assert!(phases[standing_up..]
        .iter()
        .all(|p| *p == StepPhase::Holding));
    let body = rig.core().planned_body();
    let drop_m = stand.position().z - body.position().z;
    assert!(
        (drop_m - 0.02).abs() < 0.001,
        "the body came down {drop_m} m"
    );
    assert!(body.orientation.roll_rad.abs() < 1e-3 && body.orientation.pitch_rad.abs() < 1e-3);
    assert!(rig.faults().is_empty(), "{:?}", rig.faults());
}

#[test]
fn a_plan_older_than_the_configured_age_or_stamped_ahead_of_the_servos_clock_is_refused() {
    let (mut rig, plan) = on_flat_ground();
    let max_age_s = robot_config().drives.plan_max_age_s;
    // Standing long enough for a plan to be older than the limit without going before 1970.
    while rig.now_ms < 5_000 {
        rig.tick();
    }
    let now_ns = rig.stamp_ns();
    let stamped = |offset_s: f64| {
        let mut p = plan.clone();
        p.header.timestamp = Time::from_nanos((now_ns as f64 + offset_s * 1e9) as u64);
        p
    };
    let old = stamped(-(max_age_s + 0.5));
    let ahead = stamped(max_age_s + 0.5);
    rig.servo.plan(old);
    rig.servo.plan(ahead);
    rig.tick();
    match rig.refusals()[..] {
        [PlanRejected::TooOld {
            step: 0,
            age_s,
            max_age_s: limit,
        }, PlanRejected::FromTheFuture {
            step: 0, ahead_s, ..
        }] => {
            assert_eq!(*limit, max_age_s);
            assert!((age_s - (max_age_s + 0.5)).abs() < 1e-3, "{age_s}");
            assert!((ahead_s - (max_age_s + 0.5)).abs() < 1e-3, "{ahead_s}");
        }
        ref other => panic!("{other:?}"),
    }
    assert_eq!(rig.core().step_index(), 0);
    assert_eq!(rig.core().phase(), StepPhase::Holding);
    // The same plan a little inside the age is taken.
    rig.servo.plan(stamped(-(max_age_s - 0.1)));
    rig.tick();
    assert_eq!(rig.core().phase(), StepPhase::Moving);
    assert_eq!(rig.refusals().len(), 2);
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
    let (mut rig, plan) = on_flat_ground();
    rig.servo.plan(with_leg2_shifted(&plan, 0.02));
    rig.tick();
    match rig.refusals()[..] {
        [PlanRejected::NotFromHere {
            leg: 2, error_m, ..
        }] => assert!(*error_m > 0.005),
        ref other => panic!("a plan 20 mm off was not refused as not from here: {other:?}"),
    }
    // 3 mm off: taken, and the offset blended out with the commands never moving faster
    // than a screw can.
    let shifted = with_leg2_shifted(&plan, 0.003);
    rig.servo.plan(shifted.clone());
    let c = robot_config();
    let max_step_m = model().screw_max_speed_m_s / c.drives.cycle_hz;
    let mut last = *rig.core().commands_m();
    let mut biggest_m = 0.0f64;
    for _ in 0..step_limit_ms(&plan) {
        rig.tick();
        let commands = *rig.core().commands_m();
        for s in 0..3 {
            biggest_m = biggest_m.max((commands[1][s] - last[1][s]).abs());
        }
        last = commands;
        if rig.core().step_index() == 1 {
            break;
        }
    }
    assert_eq!(rig.core().step_index(), 1, "the step did not end");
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
            &rig.core().planned_body(),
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
    let (robot, plan) = planned_step();
    let uneven = uneven_around(&plan);
    let mut rig = DriveRig::new(&robot, heights(uneven));
    rig.bring_up();
    // Cycle by cycle: once leg 1 is on the raised ground, its commanded foot stops, is drawn
    // back up to where its load began, and then stays put in the ground frame while the body
    // finishes the step (held screws would drag it along).
    rig.servo.plan(plan.clone());
    let commanded_foot = |core: &ServoCore, leg: usize| {
        core.planned_body().body_to_ground(
            &model()
                .foot_body_from_screws(LegId::new(leg as u8).unwrap(), &core.commands_m()[leg - 1])
                .unwrap(),
        )
    };
    // After leg 1's touchdown: its commanded foot and the body, each cycle.
    let mut after_contact: Vec<(nalgebra::Vector3<f64>, nalgebra::Vector3<f64>)> = Vec::new();
    for _ in 0..20_000 {
        rig.tick();
        let core = rig.core();
        if core.step_index() == 1 {
            break;
        }
        if core.contacts()[0] {
            after_contact.push((commanded_foot(core, 1), core.planned_body().position()));
        }
    }
    assert_eq!(rig.core().step_index(), 1, "the step did not end");
    assert!(
        !after_contact.is_empty(),
        "leg 1 never touched the raised ground"
    );
    let (last_foot, last_body) = *after_contact.last().unwrap();
    let settled_at = after_contact
        .iter()
        .rposition(|(f, _)| (f - last_foot).norm() > 1e-4)
        .map_or(0, |k| k + 1);
    // Pressed on past the contact (debounce, deceleration), then drawn back.
    let deepest = after_contact
        .iter()
        .map(|(f, _)| f.z)
        .fold(f64::INFINITY, f64::min);
    assert!(
        last_foot.z - deepest > 5e-4,
        "no press to draw back: {deepest} vs {last_foot}"
    );
    // The time that takes: the debounce, the stop at the screws' deceleration from the speed
    // the foot met the ground at, and the draw-back from where it stopped at the approach
    // speed, ramped up and down at the approach deceleration; give or take 20 cycles.
    let td = &robot_config().touchdown;
    let cycle_hz = robot_config().drives.cycle_hz;
    let contact_m_s = (after_contact[1].0 - after_contact[0].0).norm() * cycle_hz;
    let stopped_at = after_contact
        .iter()
        .map(|(f, _)| *f)
        .min_by(|a, b| a.z.total_cmp(&b.z))
        .unwrap();
    let drawn_back_m = (last_foot - stopped_at).norm();
    let expected_s = td.debounce_s
        + contact_m_s / model().screw_max_accel_m_s2
        + drawn_back_m / td.extension_speed_m_s
        + td.extension_speed_m_s / td.approach_decel_m_s2;
    let expected_cycles = expected_s * cycle_hz;
    assert!(
        (settled_at as f64) < expected_cycles + 20.0,
        "settled {settled_at} cycles after the contact, expected {expected_cycles:.0} \
         (met at {contact_m_s:.3} m/s, drawn back {drawn_back_m:.4} m)"
    );
    // Held there while the body moved on.
    let moved_m = (last_body - after_contact[settled_at].1).norm();
    assert!(
        moved_m > 0.005,
        "the body moved {moved_m} m after leg 1 settled"
    );
    let screws = rig.measured();
    let end = rig.core().planned_body();
    let foot_z = |leg: u8| {
        let leg = LegId::new(leg).unwrap();
        end.body_to_ground(
            &model()
                .foot_body_from_screws(leg, &screws[leg.index()])
                .unwrap(),
        )
        .z
    };
    // Standing on the raised ground where its load began (within a cycle's travel and the
    // drives' lag), extended to the low.
    assert!((foot_z(1) - 0.03).abs() < 0.001, "leg 1 at {}", foot_z(1));
    assert!((foot_z(5) + 0.03).abs() < 0.01, "leg 5 at {}", foot_z(5));
    assert!((foot_z(3) - 0.0).abs() < 0.01, "leg 3 at {}", foot_z(3));
}

#[test]
fn an_emcy_from_one_drive_quick_stops_every_drive() {
    let (mut rig, plan) = on_flat_ground();
    rig.servo.plan(plan);
    for _ in 0..1500 {
        rig.tick();
    }
    // Leg 4, L2: overcurrent.
    let (b, k) = (0..rig.layout.len())
        .find_map(|b| {
            let k = rig.layout[b]
                .drives
                .iter()
                .position(|d| d.leg == 3 && d.screw == 1)?;
            Some((b, k))
        })
        .unwrap();
    let node = rig.layout[b].drives[k].node.get();
    rig.buses[b][k].inject_fault(0x2310);
    let before = rig.measured();
    rig.tick();
    rig.tick();
    let interface = rig.layout[b].interface.clone();
    assert!(
        matches!(
            rig.faults()[..],
            [ServoFault::Emcy { interface: ref i, node: n, error_code: 0x2310 }]
                if *i == interface && *n == node
        ),
        "{:?}",
        rig.faults()
    );
    assert_eq!(rig.core().phase(), StepPhase::Fault);
    rig.assert_all_stopped(&before);
    // The status names the fault.
    for _ in 0..1000 {
        rig.tick();
    }
    let statuses = rig.events_of(|e| match e {
        ServoEvent::Status(s) => Some(s),
        _ => None,
    });
    let status = statuses.last().expect("a status each second");
    assert!(
        status
            .fault
            .as_deref()
            .is_some_and(|f| f.contains("EMCY 0x2310")),
        "{:?}",
        status.fault
    );
}

#[test]
fn a_drive_whose_heartbeat_stops_is_named_and_every_drive_quick_stops() {
    let (mut rig, plan) = on_flat_ground();
    rig.servo.plan(plan);
    for _ in 0..500 {
        rig.tick();
    }
    // From now on, leg 2's first drive is heard on its PDOs but its heartbeat never arrives.
    let b = (0..rig.layout.len())
        .find(|b| rig.layout[*b].drives[0].leg == 1)
        .unwrap();
    let node = rig.layout[b].drives[0].node;
    let silent_from = rig.now_ms;
    rig.deliver = Box::new(move |bus, frame, _| {
        if bus == b && frame.id() == Function::Heartbeat.cob_id(node) {
            Delivery::Never
        } else {
            Delivery::Now
        }
    });
    let c = robot_config();
    let timeout_ms =
        u64::from(c.drives.heartbeat_ms) * u64::from(c.drives.heartbeat_timeout_periods);
    let (before, faulted_at) = rig.run_until_fault(2 * timeout_ms + 1000);
    let faulted_at = faulted_at.expect("no fault for a silent heartbeat");
    // Not before the time-out (the last heartbeat came up to one period before the silence),
    // and within a heartbeat period and a cycle after it.
    let silent_ms = faulted_at - silent_from;
    assert!(
        silent_ms + u64::from(c.drives.heartbeat_ms) > timeout_ms
            && silent_ms <= timeout_ms + u64::from(c.drives.heartbeat_ms) + 2,
        "faulted {silent_ms} ms into the silence (time-out {timeout_ms} ms)"
    );
    match rig.faults()[..] {
        [ServoFault::Heartbeat { interface, source }] => {
            assert_eq!(*interface, rig.layout[b].interface);
            assert_eq!(source.node, node.get());
        }
        ref other => panic!("{other:?}"),
    }
    rig.assert_all_stopped(&before);
}

#[test]
fn a_drive_whose_heartbeat_says_it_is_no_longer_operational_is_named_and_every_drive_quick_stops() {
    // Mid-step, leg 3's second drive is heard to reboot (a boot-up heartbeat, as after a brown
    // out): it has lost its PDO mapping and takes no target. Its heartbeats still come on time.
    let (mut rig, plan) = on_flat_ground();
    rig.servo.plan(plan);
    for _ in 0..500 {
        rig.tick();
    }
    let b = (0..rig.layout.len())
        .find(|b| rig.layout[*b].drives[1].leg == 2)
        .unwrap();
    let node = rig.layout[b].drives[1].node;
    let before = rig.measured();
    let now = rig.now_ms;
    rig.servo.receive(
        b,
        &hexapod_bridge::canopen::NmtState::BootUp.heartbeat(node),
        now,
    );
    rig.tick();
    match rig.faults()[..] {
        [ServoFault::NotOperational {
            interface,
            node: n,
            state,
        }] => {
            assert_eq!(*interface, rig.layout[b].interface);
            assert_eq!(*n, node.get());
            assert_eq!(*state, hexapod_bridge::canopen::NmtState::BootUp);
        }
        ref other => panic!("{other:?}"),
    }
    rig.assert_all_stopped(&before);
}

#[test]
fn the_drives_watch_the_servos_heartbeat_and_run_their_fault_reaction_when_it_dies() {
    let (mut rig, plan) = on_flat_ground();
    rig.servo.plan(plan);
    // The master's heartbeat on every bus, at robot.toml's period (COB-ID 0x700 + its id),
    // and the drives content with it mid-step.
    let c = robot_config();
    let master = Function::Heartbeat.cob_id(NodeId::new(c.drives.master_node_id).unwrap());
    let mut beats = vec![Vec::new(); rig.layout.len()];
    for _ in 0..1000 {
        let now = rig.now_ms;
        rig.tick();
        for (b, burst) in rig.out.bursts.iter().enumerate() {
            if burst.iter().any(|f| f.id() == master) {
                beats[b].push(now);
            }
        }
    }
    let period_ms = u64::from(c.drives.heartbeat_ms);
    for (b, at) in beats.iter().enumerate() {
        let gaps: Vec<u64> = at.windows(2).map(|w| w[1] - w[0]).collect();
        assert!(
            at.len() >= 5 && gaps.iter().all(|g| *g == period_ms),
            "bus {b}: beats at {at:?}"
        );
    }
    assert!(rig.emcy.is_empty(), "{:?}", rig.emcy);
    assert!(rig.faults().is_empty());
    // The servo is killed: nothing more from it. Every drive reacts by itself within the
    // time-out (after the last heartbeat) and a cycle, with the heartbeat EMCY, and stops.
    let last_beat_ms = beats
        .iter()
        .filter_map(|b| b.last())
        .max()
        .copied()
        .unwrap();
    let before = rig.measured();
    let timeout_ms = c.drives.heartbeat_timeout_ms();
    let mut faulted_at = vec![None; rig.buses.iter().flatten().count()];
    for _ in 0..2 * timeout_ms {
        rig.tick_without_servo();
        for (i, d) in rig.buses.iter().flatten().enumerate() {
            if d.state() == State::Fault {
                faulted_at[i].get_or_insert(rig.now_ms);
            }
        }
    }
    assert_eq!(rig.emcy.len(), 18, "{:?}", rig.emcy);
    for (_, _, e) in &rig.emcy {
        assert_eq!(e.error_code, Emcy::HEARTBEAT);
    }
    for at in faulted_at {
        let silent_ms = at.expect("a drive did not fault") - last_beat_ms;
        assert!(
            silent_ms > timeout_ms && silent_ms <= timeout_ms + 50,
            "faulted {silent_ms} ms after the last heartbeat (time-out {timeout_ms} ms)"
        );
    }
    let after = rig.measured();
    for leg in 0..6 {
        for k in 0..3 {
            let moved = (after[leg][k] - before[leg][k]).abs();
            assert!(moved < 0.006, "leg {} L{} moved {moved} m", leg + 1, k + 1);
        }
    }
}

fn operator_command(seq: u64) -> OperatorCommand {
    OperatorCommand {
        header: Header::new(Time::from_nanos(7_000_000_000 + seq), seq, GROUND_FRAME),
        issued_by: "ops@laptop".into(),
    }
}

#[test]
fn an_operator_pause_lets_the_step_finish_holds_the_next_plan_and_resume_lets_it_in() {
    let (mut rig, plan) = on_flat_ground();
    rig.servo.plan(plan.clone());
    for _ in 0..300 {
        rig.tick();
    }
    assert_eq!(rig.core().step_index(), 0, "mid-step");
    rig.servo
        .operator(OperatorInput::Pause(operator_command(1)));
    rig.tick();
    // Acknowledged at once, not at the next second's status.
    let status = rig.last_status().unwrap();
    assert!(status.paused);
    let ack = status.operator_ack.as_ref().unwrap();
    assert_eq!((ack.verb, ack.seq), (OperatorVerb::Pause, 1));
    assert_eq!(ack.issued_by, "ops@laptop");
    // The step under way finishes.
    let mut ended = false;
    for _ in 0..step_limit_ms(&plan) {
        rig.tick();
        if rig.core().step_index() == 1 {
            ended = true;
            break;
        }
    }
    assert!(ended, "a pause must let the step under way end");
    // A plan given while paused waits: not taken, not even looked at.
    let mut next = plan.clone();
    next.step_index = 3;
    next.header.timestamp = Time::from_nanos(rig.stamp_ns());
    rig.servo.plan(next);
    let events_before = rig.events.len();
    for _ in 0..1000 {
        rig.tick();
    }
    assert!(rig.refusals().is_empty(), "{:?}", rig.refusals());
    assert!(!rig.events[events_before..]
        .iter()
        .any(|e| matches!(e, ServoEvent::PlanAccepted { .. })));
    assert_eq!(rig.core().step_index(), 1);
    // Resumed, the waiting plan is looked at in the next cycle (and this one is for a step
    // other than the next: refused, named).
    rig.servo
        .operator(OperatorInput::Resume(operator_command(2)));
    rig.tick();
    assert!(!rig.last_status().unwrap().paused);
    assert!(
        matches!(
            rig.refusals()[..],
            [PlanRejected::WrongStep {
                expected: 1,
                got: 3
            }]
        ),
        "{:?}",
        rig.refusals()
    );
    assert!(rig.faults().is_empty());
}

#[test]
fn an_operator_stop_quick_stops_every_drive_in_the_next_cycle() {
    let (mut rig, plan) = on_flat_ground();
    rig.servo.plan(plan);
    for _ in 0..500 {
        rig.tick();
    }
    let before = rig.measured();
    rig.servo.operator(OperatorInput::Stop(operator_command(9)));
    rig.tick();
    match rig.faults()[..] {
        [ServoFault::OperatorStop { issued_by }] => assert_eq!(issued_by, "ops@laptop"),
        ref other => panic!("{other:?}"),
    }
    // That very cycle's bursts quick-stop all 18 drives.
    let quick_stops = rig
        .out
        .bursts
        .iter()
        .flatten()
        .filter(|f| {
            matches!(Function::of(f.id()), Some((Function::Rpdo(1), _)))
                && u16::from_le_bytes([f.data()[0], f.data()[1]])
                    == hexapod_bridge::cia402::controlword::QUICK_STOP
        })
        .count();
    assert_eq!(quick_stops, 18);
    let status = rig.last_status().unwrap();
    assert_eq!(
        status.operator_ack.as_ref().unwrap().verb,
        OperatorVerb::Stop
    );
    assert!(status
        .fault
        .as_deref()
        .unwrap()
        .contains("stopped by the operator ops@laptop"));
    rig.assert_all_stopped(&before);
}

#[test]
fn a_plan_that_would_leave_the_screw_bounds_stops_the_robot_before_any_target_leaves_them() {
    let (mut rig, plan) = on_flat_ground();
    // The swing feet lifted 0.35 m at the top of the step, slowly enough for the drives to
    // follow: the screws would have to shorten past their minimum.
    let mut high = plan.clone();
    high.segment_durations_s = [20.0, 5.0, 20.0];
    for c in &mut high.configurations[1..3] {
        for leg in high.swing_legs {
            c.feet_m[usize::from(leg) - 1][2] += 0.35;
        }
    }
    rig.servo.plan(high.clone());
    let (before, _) = rig.run_until_fault(step_limit_ms(&high));
    match rig.faults()[..] {
        [ServoFault::OutOfBounds {
            leg,
            length_m,
            min_m,
            ..
        }] => {
            assert!(plan.swing_legs.contains(leg));
            assert!(*length_m < *min_m);
        }
        ref other => panic!("no out-of-bounds fault: {other:?}"),
    }
    let (min, max) = (model().leg.screw_min_m, model().leg.screw_max_m);
    for (leg, screw, m) in &rig.targets {
        assert!(
            *m >= min[*screw] - 1e-6 && *m <= max[*screw] + 1e-6,
            "leg {} L{} target {m} m outside [{}, {}]",
            leg + 1,
            screw + 1,
            min[*screw],
            max[*screw]
        );
    }
    rig.assert_all_stopped(&before);
}

/// The shipped plan for step 0 with its segments `factor` times as long.
fn timed(plan: &StepPlan, factor: f64) -> StepPlan {
    let mut timed = plan.clone();
    for t in &mut timed.segment_durations_s {
        *t *= factor;
    }
    timed
}

/// Each screw's targets as the drives got them, in order.
fn targets_by_screw(rig: &DriveRig) -> std::collections::BTreeMap<(usize, usize), Vec<f64>> {
    let mut by_screw: std::collections::BTreeMap<_, Vec<f64>> = Default::default();
    for (leg, screw, m) in &rig.targets {
        by_screw.entry((*leg, *screw)).or_default().push(*m);
    }
    by_screw
}

#[test]
fn a_plan_faster_than_the_screws_stops_the_robot_before_any_target_outruns_them() {
    let (mut rig, plan) = on_flat_ground();
    // The shipped plan peaks at 0.083 m/s and 0.15 m/s^2: in 0.6 of its time, 0.14 m/s (over
    // the 0.1) at 0.41 m/s^2 (under the 1): well-formed, on the same footholds, too fast.
    let fast = timed(&plan, 0.6);
    rig.servo.plan(fast.clone());
    let (before, _) = rig.run_until_fault(step_limit_ms(&fast));
    let max_m_s = model().screw_max_speed_m_s;
    match rig.faults()[..] {
        [ServoFault::TooFast {
            speed_m_s,
            max_m_s: limit,
            ..
        }] => {
            assert_eq!(*limit, max_m_s);
            assert!(*speed_m_s > max_m_s);
        }
        ref other => panic!("no too-fast fault: {other:?}"),
    }
    // No target moved a screw faster than it goes: consecutive targets of one screw are at
    // most a cycle's travel apart (the rig's cycle is robot.toml's, 1 ms), give or take the
    // two counts that rounding each target to a count can add.
    let cycle_s = 1.0 / robot_config().drives.cycle_hz;
    let rounding_m_s = 2.0 * robot_config().drives.metres_per_count / cycle_s;
    for ((leg, screw), targets) in targets_by_screw(&rig) {
        for w in targets.windows(2) {
            let speed_m_s = (w[1] - w[0]).abs() / cycle_s;
            assert!(
                speed_m_s <= max_m_s + rounding_m_s,
                "leg {} L{} target moved at {speed_m_s} m/s",
                leg + 1,
                screw + 1
            );
        }
    }
    rig.assert_all_stopped(&before);
}

#[test]
fn a_plan_more_abrupt_than_the_screws_stops_the_robot_before_any_target_changes_speed_faster() {
    let (mut rig, plan) = on_flat_ground();
    // In a tenth of its time the plan's accelerations are a hundred times its own, 15 m/s^2:
    // held to the screws' 1 m/s^2, the commands fall behind, a millimetre within a few cycles,
    // and the plan is refused before its speed (ten times, rising from rest) can be too fast.
    let abrupt = timed(&plan, 0.1);
    rig.servo.plan(abrupt.clone());
    let (before, _) = rig.run_until_fault(step_limit_ms(&abrupt));
    let a_max = model().screw_max_accel_m_s2;
    let bound_m_s2 = match rig.faults()[..] {
        [ServoFault::TooAbrupt {
            lag_m,
            max_lag_m,
            max_m_s2,
            ..
        }] => {
            assert_eq!(*max_m_s2, a_max);
            assert!(*lag_m > *max_lag_m);
            assert!(*max_lag_m <= 0.001, "{max_lag_m} m");
            a_max
        }
        ref other => panic!("no too-abrupt fault: {other:?}"),
    };
    // No target changed a screw's speed faster than the screw accelerates, give or take the
    // four counts per cycle squared that rounding three targets to counts can add.
    let cycle_s = 1.0 / robot_config().drives.cycle_hz;
    let rounding_m_s2 = 4.0 * robot_config().drives.metres_per_count / cycle_s.powi(2);
    let by_screw = targets_by_screw(&rig);
    assert!(
        by_screw.len() == 18 && by_screw.values().all(|t| t.len() > 2),
        "targets before the fault: {by_screw:?}"
    );
    for ((leg, screw), targets) in by_screw {
        for w in targets.windows(3) {
            let accel_m_s2 = (w[2] - 2.0 * w[1] + w[0]).abs() / cycle_s.powi(2);
            assert!(
                accel_m_s2 <= bound_m_s2 + rounding_m_s2,
                "leg {} L{} target accelerated at {accel_m_s2} m/s^2",
                leg + 1,
                screw + 1
            );
        }
    }
    rig.assert_all_stopped(&before);
}

#[test]
fn the_plan_waits_for_every_drive_to_answer_the_sync_of_its_last_commands() {
    let (mut rig, plan) = on_flat_ground();
    rig.servo.plan(plan);
    for _ in 0..1000 {
        rig.tick();
    }
    // For 50 ms one bus delivers its drives' answers 5 ms late.
    let b = 2;
    let (from, until) = (rig.now_ms, rig.now_ms + 50);
    rig.deliver = Box::new(move |bus, frame, now| {
        let tpdo1 = matches!(Function::of(frame.id()), Some((Function::Tpdo(1), _)));
        if bus == b && tpdo1 && (from..until).contains(&now) {
            Delivery::After(5)
        } else {
            Delivery::Now
        }
    });
    // Each cycle: whether new commands went out, against whether every answer to the last
    // new commands' SYNC had come.
    let mut moved = Vec::new();
    let mut last = *rig.core().commands_m();
    for _ in 0..100 {
        rig.tick();
        let commands = *rig.core().commands_m();
        moved.push(commands != last);
        last = commands;
    }
    let held = moved.iter().filter(|m| !**m).count();
    // Answers 5 ms late: the commands move once in every 6 cycles or so while the delay
    // lasts, then every cycle again.
    assert!(
        held >= 35,
        "only {held} of 100 cycles held for late answers"
    );
    assert!(
        moved[60..].iter().all(|m| *m),
        "the plan did not move on once the answers were on time: {moved:?}"
    );
    assert_eq!(rig.core().phase(), StepPhase::Moving);
    assert!(rig.faults().is_empty(), "{:?}", rig.faults());
}

#[test]
fn the_odometry_is_levelled_toward_the_imu_with_its_time_constant() {
    let (mut rig, _) = on_flat_ground();
    // The IMU says the body is rolled 0.05 rad; the legs say level. Over one time constant
    // (2 s) the estimate goes 1 - 1/e of the way.
    let roll_rad = 0.05;
    rig.servo.imu(YawPitchRoll::new(0.0, 0.0, roll_rad));
    let start = rig.servo.body().unwrap().orientation.roll_rad;
    assert!(start.abs() < 1e-3);
    for _ in 0..2000 {
        rig.tick();
    }
    let roll = rig.servo.body().unwrap().orientation.roll_rad;
    let expected = roll_rad * (1.0 - (-1.0f64).exp());
    assert!(
        (roll - expected).abs() < 0.1 * expected,
        "roll {roll} rad after 2 s, expected {expected}"
    );
}

#[test]
fn stopping_quick_stops_every_drive() {
    let (mut rig, plan) = on_flat_ground();
    rig.servo.plan(plan);
    for _ in 0..1500 {
        rig.tick();
    }
    let before = rig.measured();
    let mut out = Outbox::default();
    rig.servo.stop(&mut out);
    assert!(matches!(out.events[..], [ServoEvent::Stopped { .. }]));
    let now = rig.now_ms;
    for (b, burst) in out.bursts.iter().enumerate() {
        // A quick stop for each drive, the SYNC, and each drive told to stop watching the
        // master's heartbeat.
        assert_eq!(burst.len(), 2 * rig.layout[b].drives.len() + 1);
        for d in &mut rig.buses[b] {
            for f in burst {
                d.on_frame(f, now);
            }
        }
    }
    // The loop sends nothing more, its heartbeat included; the drives brake on their own
    // and hold quick-stopped, not faulted: a stop is not the master's loss.
    rig.assert_all_stopped(&before);
    for d in rig.buses.iter().flatten() {
        assert_eq!(
            d.state(),
            State::SwitchOnDisabled,
            "drive {}",
            d.node().get()
        );
    }
    assert!(rig.emcy.is_empty(), "{:?}", rig.emcy);
}

#[test]
fn a_foot_meeting_the_ground_early_within_the_band_meets_it_at_the_approach_speed() {
    let (robot, plan) = planned_step();
    let td = &robot_config().touchdown;
    let early = nalgebra::Vector3::from(plan.configurations[3].feet_m[0]);
    // The ground 2 cm higher around leg 1's foothold: inside the approach band, where the
    // map's error puts it.
    let raised_m = 0.02;
    assert!(raised_m < td.approach_band_m);
    // Without the slow-down the foot would meet it at the plan's own speed there: several
    // times the approach speed, so the press would be several times deeper.
    let trajectory = StepTrajectory::from_plan(&plan);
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
    let mut rig = DriveRig::new(
        &robot,
        heights(flat(move |x, y| {
            if (x - early.x).hypot(y - early.y) < 0.12 {
                raised_m
            } else {
                0.0
            }
        })),
    );
    rig.bring_up();
    rig.servo.plan(plan);
    let measured_foot = |rig: &DriveRig| {
        let screws = rig.measured();
        rig.core().planned_body().body_to_ground(
            &model()
                .foot_body_from_screws(LegId::new(1).unwrap(), &screws[0])
                .unwrap(),
        )
    };
    // Leg 1's measured foot height, cycle by cycle, and when it touched down.
    let mut heights = Vec::new();
    let mut touched_at = None;
    for k in 0..40_000 {
        rig.tick();
        heights.push(measured_foot(&rig).z);
        if touched_at.is_none() && rig.core().contacts()[0] {
            touched_at = Some(k);
        }
        if rig.core().step_index() == 1 {
            break;
        }
    }
    assert_eq!(rig.core().step_index(), 1, "the step did not end");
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

/// Ground 3 cm up around leg 1's foothold and 3 cm down around leg 5's: an early touchdown
/// (above the approach band) and a late one (past the plan's end).
fn uneven_around(plan: &StepPlan) -> HeightField {
    let foothold = |leg: usize| nalgebra::Vector3::from(plan.configurations[3].feet_m[leg - 1]);
    let (early, late) = (foothold(1), foothold(5));
    flat(move |x, y| {
        if (x - early.x).hypot(y - early.y) < 0.12 {
            0.03
        } else if (x - late.x).hypot(y - late.y) < 0.12 {
            -0.03
        } else {
            0.0
        }
    })
}

#[test]
fn no_command_changes_speed_faster_than_the_screws_accelerate_touchdowns_included() {
    let (robot, plan) = planned_step();
    let a_max = model().screw_max_accel_m_s2;
    let dt = 1.0 / robot_config().drives.cycle_hz;
    for (name, ground) in [("flat", flat(|_, _| 0.0)), ("uneven", uneven_around(&plan))] {
        let mut rig = DriveRig::new(&robot, heights(ground));
        rig.bring_up();
        rig.servo.plan(plan.clone());
        let mut last = *rig.core().commands_m();
        let mut rate_m_s = [[0.0f64; 3]; 6];
        let mut worst = (0.0f64, String::new());
        for cycle in 0..20_000 {
            rig.tick();
            let core = rig.core();
            let commands = *core.commands_m();
            for i in 0..6 {
                for s in 0..3 {
                    let v = (commands[i][s] - last[i][s]) / dt;
                    let a = (v - rate_m_s[i][s]).abs() / dt;
                    if a > worst.0 {
                        worst = (a, format!("leg {} L{} cycle {cycle}", i + 1, s + 1));
                    }
                    rate_m_s[i][s] = v;
                }
            }
            last = commands;
            if core.step_index() == 1 {
                break;
            }
        }
        assert_eq!(rig.core().step_index(), 1, "{name}: the step did not end");
        assert!(rig.faults().is_empty(), "{name}: {:?}", rig.faults());
        // The plan's own accelerations (checked by the planner every millisecond) and the
        // servo's stops, draw-backs and extensions, all at the limit at most, by themselves:
        // the limit never had to hold a command back at this rate.
        assert!(
            worst.0 <= a_max * (1.0 + 1e-6),
            "{name}: {} m/s^2 at {}",
            worst.0,
            worst.1
        );
        assert_eq!(rig.core().peak_accel_lag_m(), 0.0, "{name}");
    }
}
