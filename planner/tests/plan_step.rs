//! Whole steps planned on generated terrains, checked against the robot model directly (not
//! through the program's own rows).

use std::path::Path;
use std::sync::OnceLock;

use hexapod_model::config::{load_file, PlannerConfig, RobotConfig};
use hexapod_model::geometry::triangle_margin_m;
use hexapod_model::{LegId, RobotModel};
use hexapod_planner::{PlanError, Planner, ReferencePath, RobotSnapshot, TerrainMap};
use hexapod_terrain::{Generator, GeneratorParams, HeightField};
use nalgebra::Vector3;

fn config_dir() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../config"))
}

fn model() -> &'static RobotModel {
    static MODEL: OnceLock<RobotModel> = OnceLock::new();
    MODEL.get_or_init(|| {
        let config: RobotConfig = load_file(&config_dir().join("robot.toml")).unwrap();
        RobotModel::from_config(&config).unwrap()
    })
}

fn planner() -> Planner {
    let config: PlannerConfig = load_file(&config_dir().join("planner.toml")).unwrap();
    Planner::new(model().clone(), config)
}

fn terrain(kind: Generator, start_m: f64) -> HeightField {
    GeneratorParams {
        length_m: 6.0,
        start_m,
        ..GeneratorParams::default()
    }
    .generate(kind)
    .unwrap()
}

fn true_map(terrain: &HeightField, x: f64) -> TerrainMap {
    TerrainMap::from_height_field(terrain, (x, 0.0), 4.0, 0.025).unwrap()
}

const AHEAD: ReferencePath = ReferencePath::Heading { yaw_rad: 0.0 };

/// Check a plan's featured configurations against the model: stability, WS_convex and the
/// true screw bounds, independently of the program's rows.
fn check_featured(planner: &Planner, outcome: &hexapod_planner::StepOutcome) {
    let m = model();
    let d_stab = planner.config.program.stability_margin_m;
    let margin = planner.config.program.workspace_margin_m;
    let t = &outcome.trajectory;
    let stance: Vec<LegId> = LegId::all()
        .filter(|l| !outcome.swing.contains(l))
        .collect();
    for j in 1..=3 {
        let c = &t.configurations[j];
        let orientations = if j == 3 {
            vec![t.end_orientation]
        } else {
            vec![t.start_orientation, t.end_orientation]
        };
        for o in orientations {
            let cog = c.body_m + o.rotation() * m.body.cog_offset_m;
            let corners = [0, 1, 2].map(|k| c.feet_m[stance[k].index()]);
            let s = triangle_margin_m(&corners, &cog);
            assert!(s >= d_stab - 1e-6, "Cf{j}: stability margin {s}");
            if j == 3 {
                let next = [0, 1, 2].map(|k| c.feet_m[outcome.swing[k].index()]);
                let s = triangle_margin_m(&next, &cog);
                assert!(s >= d_stab - 1e-6, "Cf3 next triangle: margin {s}");
            }
            for leg in LegId::all() {
                let q = m
                    .leg_frame_map(leg, &o)
                    .apply(&c.feet_m[leg.index()], &c.body_m);
                let k = m.workspace.margin_m(&q);
                assert!(
                    k >= margin - 1e-6,
                    "Cf{j} leg {}: kinematic margin {k}",
                    leg.number()
                );
                let screws = m.screws_from_leg(&q).unwrap();
                assert!(m.leg.screws_in_bounds(&screws));
            }
        }
    }
    // Stance feet stay; swing feet end on their footholds.
    for leg in &stance {
        for c in &t.configurations {
            assert_eq!(
                c.feet_m[leg.index()],
                t.configurations[0].feet_m[leg.index()]
            );
        }
    }
    for (k, leg) in outcome.swing.iter().enumerate() {
        assert_eq!(
            t.configurations[3].feet_m[leg.index()],
            outcome.footholds_m[k]
        );
    }
}

#[test]
fn a_step_on_flat_ground_advances_and_passes_every_check() {
    let mut planner = planner();
    let ground = terrain(Generator::Flat, 2.0);
    let map = true_map(&ground, 1.0);
    let robot = RobotSnapshot::standstill(model(), &map, 1.0, 0.0, 0.0, 0).unwrap();
    let outcome = planner.plan_step(&robot, &map, &AHEAD).unwrap();
    check_featured(&planner, &outcome);
    // Legs 1, 3, 5 swing first; the body moves forward, the feet land ahead.
    assert_eq!(outcome.swing.map(|l| l.number()), [1, 3, 5]);
    let t = &outcome.trajectory;
    let advance = t.configurations[3].body_m.x - t.configurations[0].body_m.x;
    assert!(advance > 0.05, "body advanced {advance} m");
    for (k, leg) in outcome.swing.iter().enumerate() {
        let moved = outcome.footholds_m[k].x - robot.feet_m[leg.index()].x;
        assert!(moved > 0.1, "leg {} moved {moved} m", leg.number());
    }
    // Swing feet clear the ground by the clearance at the top of the step.
    for (k, leg) in outcome.swing.iter().enumerate() {
        let top = outcome.solution.waypoints_m[k][0].z;
        assert!(
            top >= planner.config.terrain_reference.clearance_m - 1e-6,
            "leg {} {top}",
            leg.number()
        );
    }
    // D_stab itself, at every millisecond.
    assert!(outcome.validation.min_stability_margin_m >= planner.config.program.stability_margin_m);
    assert!(t.duration_s() >= planner.config.step.period_s - 1e-9);
    let plan = outcome.step_plan(5, 1, 0);
    hexapod_model::messages::Message::validate(&plan).unwrap();
}

#[test]
fn a_sequence_of_steps_climbs_the_paper_stairs() {
    let mut planner = planner();
    let stairs = terrain(Generator::Stairs, 1.6);
    let mut x = 1.0;
    let map = true_map(&stairs, x);
    let mut robot = RobotSnapshot::standstill(model(), &map, x, 0.0, 0.0, 0).unwrap();
    let start_z = robot.body.position_m[2];
    for step in 0..10 {
        let map = true_map(&stairs, x);
        let outcome = planner
            .plan_step(&robot, &map, &AHEAD)
            .unwrap_or_else(|e| panic!("step {step} at x = {x:.2}: {e}"));
        check_featured(&planner, &outcome);
        // The next step starts where this one ended, with the end orientation.
        let end = outcome.trajectory.configurations[3];
        robot.feet_m = end.feet_m;
        robot.body = hexapod_model::BodyPose::new(end.body_m, outcome.trajectory.end_orientation);
        robot.step_index += 1;
        x = end.body_m.x;
        assert!(
            outcome.solution.reused_solver || step == 0,
            "step {step} rebuilt the solver"
        );
    }
    assert!(x > 2.0, "ten steps reached only x = {x}");
    assert!(
        robot.body.position_m[2] > start_z + 0.1,
        "the body did not climb"
    );
}

#[test]
fn the_goal_is_reached_within_its_tolerance_and_not_before() {
    let mut planner = planner();
    let ground = terrain(Generator::Flat, 2.0);
    let map = true_map(&ground, 1.0);
    let robot = RobotSnapshot::standstill(model(), &map, 1.0, 0.0, 0.0, 0).unwrap();
    let tolerance = planner.config.step.goal_tolerance_m;
    let goal_at = |x: f64| ReferencePath::Waypoints {
        points_m: vec![[robot.body.position_m[0], 0.0], [x, 0.0]],
    };
    let at = robot.body.position_m[0];
    // Just inside the tolerance: nothing to do.
    let near = planner.plan_step(&robot, &map, &goal_at(at + tolerance * 0.9));
    assert!(matches!(near, Err(PlanError::GoalReached)), "{near:?}");
    // Just outside it: a step towards the goal, and no further than it.
    let far = planner
        .plan_step(&robot, &map, &goal_at(at + tolerance * 1.5))
        .unwrap();
    let end_x = far.trajectory.configurations[3].body_m.x;
    assert!(
        end_x > at && end_x <= at + tolerance * 1.5 + 0.02,
        "{at} -> {end_x}"
    );
}

#[test]
fn a_wall_leaves_no_foothold_and_says_where() {
    let mut planner = planner();
    // A 1 m wall from x = 1.7: every search box ahead is on its face or its top edge... and
    // the top is out of reach, so no plan exists.
    let wall = HeightField::from_fn(0.0, -1.5, 0.025, 320, 120, |x, _| {
        if x >= 1.62 {
            1.0
        } else {
            0.0
        }
    })
    .unwrap();
    let map = true_map(&wall, 1.0);
    let robot = RobotSnapshot::standstill(model(), &map, 1.0, 0.0, 0.0, 0).unwrap();
    match planner.plan_step(&robot, &map, &AHEAD) {
        Err(PlanError::NoFoothold { .. }) | Err(PlanError::Exhausted(_)) => {}
        other => panic!("expected no plan, got {other:?}"),
    }
}

#[test]
fn a_gap_wider_than_the_reach_gives_no_foothold() {
    let mut planner = planner();
    // Unknown (NaN) ground from x = 1.75 to 3.0: nothing to stand on within reach.
    let gap = HeightField::from_fn(0.0, -1.5, 0.025, 320, 120, |x, _| {
        if (1.75..3.0).contains(&x) {
            f64::NAN
        } else {
            0.0
        }
    })
    .unwrap();
    let map = true_map(&gap, 1.0);
    let robot = RobotSnapshot::standstill(model(), &map, 1.0, 0.0, 0.0, 0).unwrap();
    match planner.plan_step(&robot, &map, &AHEAD) {
        Err(PlanError::NoFoothold { leg, x_m, .. }) => {
            assert!([1, 3, 5].contains(&leg));
            assert!(x_m > 1.0, "{x_m}");
        }
        other => panic!("expected NoFoothold, got {other:?}"),
    }
}

#[test]
fn every_row_of_the_solved_program_holds_in_clarabels_own_form() {
    let mut planner = planner();
    let stairs = terrain(Generator::Stairs, 1.6);
    let map = true_map(&stairs, 1.0);
    let robot = RobotSnapshot::standstill(model(), &map, 1.0, 0.0, 0.0, 0).unwrap();
    planner.plan_step(&robot, &map, &AHEAD).unwrap();
    let (assembled, solution) = planner.program.last.as_ref().unwrap();
    let x = &solution.as_ref().unwrap().x;
    // s = b - A x from the CSC matrix, cone by cone.
    let a = &assembled.a;
    let mut s = assembled.b.clone();
    for (col, x_col) in x.iter().enumerate().take(a.n) {
        for k in a.colptr[col]..a.colptr[col + 1] {
            s[a.rowval[k]] -= a.nzval[k] * x_col;
        }
    }
    let mut row = 0;
    for cone in &assembled.cones {
        match cone {
            clarabel::solver::SupportedConeT::ZeroConeT(d) => {
                for v in &s[row..row + d] {
                    assert!(v.abs() <= 1e-6, "zero row {row}: {v}");
                }
                row += d;
            }
            clarabel::solver::SupportedConeT::NonnegativeConeT(d) => {
                for (k, v) in s[row..row + d].iter().enumerate() {
                    assert!(*v >= -1e-6, "nonnegative row {}: {v}", row + k);
                }
                row += d;
            }
            clarabel::solver::SupportedConeT::SecondOrderConeT(d) => {
                let tail = s[row + 1..row + d]
                    .iter()
                    .map(|v| v * v)
                    .sum::<f64>()
                    .sqrt();
                assert!(s[row] - tail >= -1e-6, "cone at row {row}");
                row += d;
            }
            other => panic!("unexpected cone {other:?}"),
        }
    }
    assert_eq!(row, a.m);
    // The objective reported is eq. (22) at x plus the fit term: recompute it from the
    // configurations. The fit's translation (eqs. 25-27, equal weights) carries the centroid of
    // the RCMKM footprint, turned to the end orientation, onto the centroid of the feet.
    let t = &planner.plan_step(&robot, &map, &AHEAD).unwrap().trajectory;
    let w = &planner.program_settings;
    let mut j = 0.0;
    for k in 0..3 {
        let (a, b) = (&t.configurations[k], &t.configurations[k + 1]);
        j += w.omega_body * (b.body_m - a.body_m).norm_squared();
        for leg in [0, 2, 4] {
            j += w.omega_leg * (b.feet_m[leg] - a.feet_m[leg]).norm_squared();
        }
    }
    let end = &t.configurations[3];
    let feet_centroid = end.feet_m.iter().sum::<Vector3<f64>>() / 6.0;
    let footprint_centroid = LegId::all()
        .map(|l| model().rcmkm_body_m(l))
        .sum::<Vector3<f64>>()
        / 6.0;
    let fitted = feet_centroid - t.end_orientation.rotation() * footprint_centroid;
    assert!(w.omega_fit > 0.0);
    j += w.omega_fit * (end.body_m - fitted).norm_squared();
    let reported = planner
        .program
        .last
        .as_ref()
        .unwrap()
        .1
        .as_ref()
        .unwrap()
        .objective;
    assert!(
        (reported - j).abs() < 1e-9 * j.max(1.0),
        "{reported} vs {j}"
    );
}

/// The swing legs of a planned step with their terrain profiles, as validation takes them.
fn swing_profiles(
    outcome: &hexapod_planner::StepOutcome,
) -> Vec<(LegId, &hexapod_planner::profile::TerrainProfile)> {
    outcome
        .swing
        .iter()
        .copied()
        .zip(outcome.profiles.iter())
        .collect()
}

#[test]
fn validation_catches_injected_violations() {
    use hexapod_planner::validate::{validate, ValidationError};
    let mut planner = planner();
    let ground = terrain(Generator::Flat, 2.0);
    let map = true_map(&ground, 1.0);
    let robot = RobotSnapshot::standstill(model(), &map, 1.0, 0.0, 0.0, 0).unwrap();
    let outcome = planner.plan_step(&robot, &map, &AHEAD).unwrap();
    let swing = swing_profiles(&outcome);
    let check = |t: &hexapod_model::trajectory::StepTrajectory| {
        validate(t, &swing, model(), &map, &planner.validation)
    };
    check(&outcome.trajectory).unwrap();
    // The body lowered 0.3 m at Cf2, slowly: the screws leave their bounds.
    let mut t = outcome.trajectory.clone();
    t.configurations[2].body_m.z -= 0.3;
    t.durations_s = t.durations_s.map(|d| d * 10.0);
    assert!(
        matches!(check(&t), Err(ValidationError::ScrewBounds { .. })),
        "{:?}",
        check(&t)
    );
    // A swing foot's horizontal waypoint pushed 5 cm into the ground.
    let mut t = outcome.trajectory.clone();
    let leg = outcome.swing[0].index();
    t.configurations[1].feet_m[leg].z = -0.05;
    t.configurations[2].feet_m[leg].z = -0.05;
    assert!(
        matches!(
            check(&t),
            Err(ValidationError::Collision { part: "foot", .. })
                | Err(ValidationError::ScrewBounds { .. })
                | Err(ValidationError::ScrewRate { .. })
        ),
        "{:?}",
        check(&t)
    );
    // The body shifted sideways 0.12 m at Cf1 and Cf2 (slowly, so the screws keep their
    // speed limit): the COG leaves the shrunk triangle.
    let mut t = outcome.trajectory.clone();
    t.configurations[1].body_m.y += 0.12;
    t.configurations[2].body_m.y += 0.12;
    t.durations_s = t.durations_s.map(|d| d * 2.0);
    assert!(
        matches!(check(&t), Err(ValidationError::Stability { .. })),
        "{:?}",
        check(&t)
    );
    // Terrain that rose 0.15 m around a stance foot since the plan: its shin is in the ground.
    let stance_foot = outcome.trajectory.configurations[0].feet_m[LegId::from_index(1).index()];
    let raised = HeightField::from_fn(-1.0, -2.0, 0.025, 160, 160, |x, y| {
        let near = (x - stance_foot.x).hypot(y - stance_foot.y) < 0.06;
        if near {
            0.15
        } else {
            0.0
        }
    })
    .unwrap();
    let raised_map = true_map(&raised, 1.0);
    assert!(
        matches!(
            validate(
                &outcome.trajectory,
                &swing,
                model(),
                &raised_map,
                &planner.validation
            ),
            Err(ValidationError::Collision {
                part: "shin",
                leg: 2,
                ..
            })
        ),
        "{:?}",
        validate(
            &outcome.trajectory,
            &swing,
            model(),
            &raised_map,
            &planner.validation
        )
    );
    // A post under a stance leg's UPS screw, well clear of its shin, reaching 2 cm below the
    // screw's axis at its middle: the screw (its radius counted) is in it.
    let leg = LegId::from_index(1);
    let start = &outcome.trajectory.configurations[0];
    let pose = hexapod_model::BodyPose::new(start.body_m, outcome.trajectory.start_orientation);
    let joints = model()
        .joint_points_body(
            leg,
            &model()
                .hip(leg)
                .body_to_leg(&pose.ground_to_body(&start.feet_m[leg.index()])),
        )
        .unwrap()
        .map(|p| pose.body_to_ground(&p));
    let middle = (joints[1] + joints[3]) / 2.0;
    let [shin, ..] = hexapod_model::LegPart::of_joints(&joints);
    let post_radius = 0.03;
    assert!(
        shin.axis_points(0.01)
            .all(|p| (p - middle).xy().norm() > post_radius + 0.1),
        "the post would touch the shin too"
    );
    let post = HeightField::from_fn(-1.0, -2.0, 0.025, 160, 160, |x, y| {
        if (x - middle.x).hypot(y - middle.y) < post_radius {
            middle.z - 0.02
        } else {
            0.0
        }
    })
    .unwrap();
    let post_map = true_map(&post, 1.0);
    let result = validate(
        &outcome.trajectory,
        &swing,
        model(),
        &post_map,
        &planner.validation,
    );
    assert!(
        matches!(
            result,
            Err(ValidationError::Collision {
                part: "actuator 2" | "actuator 3",
                leg: 2,
                ..
            })
        ),
        "{result:?}"
    );
    // A third of the durations triples the screw speeds.
    let mut t = outcome.trajectory.clone();
    t.durations_s = t.durations_s.map(|d| d / 3.0);
    assert!(
        matches!(check(&t), Err(ValidationError::ScrewRate { .. })),
        "{:?}",
        check(&t)
    );
}

/// Plans to validate again: steps up the stairs and over the obstacles, and one on flat
/// ground, each with its swing legs, profiles and map.
fn validation_cases() -> &'static Vec<(hexapod_planner::StepOutcome, TerrainMap)> {
    static CASES: OnceLock<Vec<(hexapod_planner::StepOutcome, TerrainMap)>> = OnceLock::new();
    CASES.get_or_init(|| {
        let mut cases = vec![];
        for (kind, steps) in [
            (Generator::Stairs, 4),
            (Generator::Obstacles, 3),
            (Generator::Flat, 1),
        ] {
            let mut planner = planner();
            let ground = terrain(kind, 1.6);
            let mut robot =
                RobotSnapshot::standstill(model(), &true_map(&ground, 1.0), 1.0, 0.0, 0.0, 0)
                    .unwrap();
            for _ in 0..steps {
                let map = true_map(&ground, robot.body.position_m[0]);
                let outcome = planner.plan_step(&robot, &map, &AHEAD).unwrap();
                let end = outcome.trajectory.configurations[3];
                robot.feet_m = end.feet_m;
                robot.body =
                    hexapod_model::BodyPose::new(end.body_m, outcome.trajectory.end_orientation);
                robot.step_index += 1;
                cases.push((outcome, map));
            }
        }
        cases
    })
}

/// Validation by bounds against validation sample by sample: the same first failure, or both
/// pass with the bounds' figures no better than the samples' own.
fn assert_validations_agree(
    outcome: &hexapod_planner::StepOutcome,
    trajectory: &hexapod_model::trajectory::StepTrajectory,
    map: &TerrainMap,
) -> Result<Option<hexapod_planner::validate::ValidationReport>, String> {
    use hexapod_planner::validate::{validate, validate_every_sample};
    let planner = planner();
    let swing = swing_profiles(outcome);
    let bounds = validate(trajectory, &swing, model(), map, &planner.validation);
    let samples = validate_every_sample(trajectory, &swing, model(), map, &planner.validation);
    match (bounds, samples) {
        (Err(a), Err(b)) if a == b => Ok(None),
        (Ok(a), Ok(b)) => {
            let tol = 1e-12;
            let no_better = a.samples == b.samples
                && a.min_stability_margin_m <= b.min_stability_margin_m + tol
                && a.min_screw_slack_m <= b.min_screw_slack_m + tol
                && a.max_screw_speed_m_s >= b.max_screw_speed_m_s - tol
                && a.min_swing_clearance_m <= b.min_swing_clearance_m + tol
                && a.min_leg_clearance_m <= true_leg_clearance(trajectory, map) + tol;
            if no_better {
                Ok(Some(a))
            } else {
                Err(format!("bounds {a:?} better than the samples' {b:?}"))
            }
        }
        (a, b) => Err(format!("by bounds {a:?}, sample by sample {b:?}")),
    }
}

/// The least clearance over the map of any part of any leg (its radius taken off) at any
/// sample, from the model's joint centres, looked up cell by cell (both validations report
/// lower bounds of it, reached in different ways).
fn true_leg_clearance(
    trajectory: &hexapod_model::trajectory::StepTrajectory,
    map: &TerrainMap,
) -> f64 {
    let planner = planner();
    let mut least = f64::INFINITY;
    for sample in trajectory.samples(planner.validation.dt_s) {
        let pose = hexapod_model::BodyPose::new(sample.body_m, sample.orientation);
        for leg in LegId::all() {
            let foot_leg = model()
                .hip(leg)
                .body_to_leg(&pose.ground_to_body(&sample.feet_m[leg.index()]));
            let joints = model()
                .joint_points_body(leg, &foot_leg)
                .unwrap()
                .map(|p| pose.body_to_ground(&p));
            for part in hexapod_model::LegPart::of_joints(&joints) {
                for p in part.axis_points(planner.validation.part_spacing_m) {
                    if let Some(h) = map.height_at(p.x, p.y) {
                        least = least.min(p.z - model().shin_radius_m - h);
                    }
                }
            }
        }
    }
    least
}

#[test]
fn validation_by_bounds_passes_planned_steps_computing_few_samples() {
    for (k, (outcome, map)) in validation_cases().iter().enumerate() {
        let report = assert_validations_agree(outcome, &outcome.trajectory, map)
            .unwrap_or_else(|e| panic!("case {k}: {e}"))
            .unwrap_or_else(|| panic!("case {k}: a planned step failed validation"));
        assert!(
            report.samples_computed * 10 < report.samples,
            "case {k}: {} of {} samples computed one by one",
            report.samples_computed,
            report.samples
        );
    }
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(128))]
    /// Planned steps with a waypoint of the body or of a foot moved and the segments retimed,
    /// from harmless changes to ones that break every kind of check: validation by bounds
    /// decides each exactly as checking every sample does.
    #[test]
    fn validation_by_bounds_agrees_with_checking_every_sample(
        case in 0usize..8,
        waypoint in 1usize..3,
        part in 0usize..7,
        shift in proptest::array::uniform3(-0.12f64..0.12),
        timing in proptest::array::uniform3(0.6f64..2.5),
    ) {
        let (outcome, map) = &validation_cases()[case % validation_cases().len()];
        let mut trajectory = outcome.trajectory.clone();
        let c = &mut trajectory.configurations[waypoint];
        let point = if part == 6 { &mut c.body_m } else { &mut c.feet_m[part] };
        *point += nalgebra::Vector3::from(shift);
        for (d, f) in trajectory.durations_s.iter_mut().zip(timing) {
            *d *= f;
        }
        if let Err(e) = assert_validations_agree(outcome, &trajectory, map) {
            proptest::prop_assert!(false, "{}", e);
        }
    }
}

/// The stance the robot stands on is where its feet landed. Landed a little inward, around the
/// COG, so that it holds the COG 0.130 m inside: over D_stab (0.125 m), under D_stab and the
/// 1 cm execution margin. The step is still planned, at D_stab itself, and the 1 ms validation
/// holds D_stab.
#[test]
fn a_stance_landed_too_tight_for_the_execution_margin_is_planned_at_d_stab() {
    let mut planner = planner();
    let ground = terrain(Generator::Flat, 2.0);
    let map = true_map(&ground, 1.0);
    let mut robot = RobotSnapshot::standstill(model(), &map, 1.0, 0.0, 0.0, 0).unwrap();
    let swing = robot.swing_legs();
    let stance: Vec<usize> = (0..6)
        .filter(|i| !swing.iter().any(|l| l.index() == *i))
        .collect();
    let corners =
        |feet: &[nalgebra::Vector3<f64>; 6]| [feet[stance[0]], feet[stance[1]], feet[stance[2]]];
    let cog = robot.body.body_to_ground(&model().body.cog_offset_m);
    let margin = triangle_margin_m(&corners(&robot.feet_m), &cog);
    let scale = 0.130 / margin;
    assert!(
        scale < 1.0,
        "the standstill holds the COG {margin} m inside"
    );
    for &i in &stance {
        let f = robot.feet_m[i];
        let moved = cog + (f - cog) * scale;
        robot.feet_m[i] = nalgebra::Vector3::new(moved.x, moved.y, f.z);
    }
    assert!((triangle_margin_m(&corners(&robot.feet_m), &cog) - 0.130).abs() < 1e-9);
    let outcome = planner.plan_step(&robot, &map, &AHEAD).unwrap();
    let d_stab = planner.config.program.stability_margin_m;
    assert!(
        outcome.validation.min_stability_margin_m >= d_stab,
        "{}",
        outcome.validation.min_stability_margin_m
    );
    // Planned at D_stab, after the first pass, with the execution margin, found every attempt
    // infeasible.
    let cushion = planner.config.program.execution_margin_m;
    assert_eq!(
        outcome.planned_margin_m, d_stab,
        "{:?}",
        outcome.failed_attempts
    );
    let first_pass = planner.step_lengths().len() * 2;
    assert!(outcome.failed_attempts.len() >= first_pass);
    // Each says why: the solver's certificate rests first on the stance triangle at a
    // configuration of the step, which the landing drew too tight.
    for failure in &outcome.failed_attempts[..first_pass] {
        let text = failure.to_string();
        assert!(text.contains("infeasible"), "{text}");
        assert!(
            text.contains("its certificate rests on stability Cf"),
            "{text}"
        );
    }
    // The margin is put back for the next step: from the standstill, with the cushion.
    let standstill = RobotSnapshot::standstill(model(), &map, 1.0, 0.0, 0.0, 0).unwrap();
    let next = planner.plan_step(&standstill, &map, &AHEAD).unwrap();
    assert_eq!(next.planned_margin_m, d_stab + cushion);
}

#[test]
fn a_step_whose_shin_would_enter_a_riser_is_refused_by_the_whole_leg_checks() {
    // From standstill at 1.3 m on the paper's stairs the front feet (legs 1 and 6) stand on the
    // first tread 2.5 cm before the next 0.15 m riser. The program holds one point 0.30 m up
    // each shin above its floor; swinging leg 1 up the riser, its shin lower down goes into the
    // riser's face, which the validation, checking the whole shin with its radius, refuses.
    let mut planner = planner();
    let stairs = terrain(Generator::Stairs, 1.6);
    let map = true_map(&stairs, 1.3);
    let robot = RobotSnapshot::standstill(model(), &map, 1.3, 0.0, 0.0, 0).unwrap();
    let foot = robot.feet_m[LegId::new(1).unwrap().index()];
    let riser_x = foot.x + 0.025;
    assert!(map.height_at(riser_x + 0.005, foot.y).unwrap() > foot.z + 0.14);
    // The shin's side, 4 cm from its axis, would be in the riser: the map is not carved there,
    // it is no map error.
    let (_, carving) = planner.carve_own_legs(&robot, &map);
    assert!(carving.left > 0, "{carving:?}");
    assert!(carving.deepest_left_m > 0.1, "{carving:?}");
    match planner.plan_step(&robot, &map, &AHEAD) {
        Err(PlanError::Exhausted(failures)) => {
            let mut refused = 0;
            for f in &failures {
                let text = f.to_string();
                if text.contains("validation") {
                    assert!(
                        text.contains("leg 1 shin") && text.contains("into the mapped terrain"),
                        "{text}"
                    );
                    refused += 1;
                } else {
                    assert!(text.contains("infeasible"), "{text}");
                }
            }
            assert!(refused > 0, "{failures:?}");
        }
        other => panic!("expected no plan, got {other:?}"),
    }
}

/// The obstacle walk's robot holding before `step`, as its recording has it (body pose, feet in
/// the body frame), moved up onto the true terrain: the servo's frame there lies 2.8 cm below it,
/// where the perceived map lies too.
fn recorded_obstacle_walk_state(step: u64) -> (RobotSnapshot, TerrainMap) {
    let (position, orientation, feet_body) = match step {
        6 => (
            [2.298335, 0.061101, 0.699128],
            [0.000383, -0.086241, -0.104338],
            [
                [0.598513, 0.256690, -0.759580],
                [0.026200, 0.376020, -0.696933],
                [-0.571852, 0.221785, -0.661654],
                [-0.546961, -0.225702, -0.710599],
                [-0.049075, -0.345815, -0.766497],
                [0.615968, -0.236529, -0.611214],
            ],
        ),
        7 => (
            [2.485561, 0.041266, 0.699379],
            [-0.043679, -0.082971, -0.108150],
            [
                [0.858307, 0.221679, -0.781807],
                [-0.172043, 0.391567, -0.677735],
                [-0.438200, 0.203284, -0.675579],
                [-0.718488, -0.234270, -0.699976],
                [0.211293, -0.384420, -0.793724],
                [0.443017, -0.195485, -0.591355],
            ],
        ),
        _ => unreachable!("recorded: steps 6 and 7"),
    };
    let ground = hexapod_terrain::named_or_file("obstacles", 1, &Default::default()).unwrap();
    let map = TerrainMap::from_height_field(&ground, (position[0], 0.0), 4.0, 0.025).unwrap();
    let mut robot = RobotSnapshot::standstill(model(), &map, position[0], 0.0, 0.0, 0).unwrap();
    let [yaw, pitch, roll] = orientation;
    let body = hexapod_model::BodyPose::new(
        Vector3::from(position) + Vector3::new(0.0, 0.0, 0.0282),
        hexapod_model::YawPitchRoll::new(yaw, pitch, roll),
    );
    robot.body = body;
    robot.feet_m = feet_body.map(|f| body.body_to_ground(&Vector3::from(f)));
    robot.step_index = step;
    (robot, map)
}

/// Whether every stance foot of a step, raised by the swing clearance, is inside WS_convex less
/// the program's margin at the step's end (from the model, not the program's rows): the reach
/// the planner has to lift it with in the next step.
fn stance_feet_can_lift(
    planner: &Planner,
    stance: &[LegId],
    body: &hexapod_model::BodyPose,
    feet_m: &[Vector3<f64>; 6],
) -> Result<(), String> {
    let lift_m = planner.config.terrain_reference.clearance_m;
    for leg in stance {
        let raised = feet_m[leg.index()] + Vector3::new(0.0, 0.0, lift_m);
        let q = model()
            .leg_frame_map(*leg, &body.orientation)
            .apply(&raised, &body.position());
        let margin_m = model().workspace.margin_m(&q);
        if margin_m < planner.config.program.workspace_margin_m - 1e-6 {
            return Err(format!(
                "leg {} raised {lift_m} m is {margin_m:.4} m inside WS_convex",
                leg.number()
            ));
        }
    }
    Ok(())
}

#[test]
fn the_obstacle_walks_dead_end_is_a_stance_foot_that_cannot_lift() {
    // Where the obstacle walk stood for good before the lift reserve: holding before step 7,
    // leg 6 on a 0.2 m block with its screws near their shortest, leg 1 0.92 m ahead of the
    // body near its longest. Leg 6 swings in step 7 and cannot rise by the clearance: no
    // length and no foothold is feasible, and the solver's certificate says so.
    let mut planner = planner();
    let (robot, map) = recorded_obstacle_walk_state(7);
    let path = ReferencePath::Waypoints {
        points_m: vec![[1.0, 0.0], [5.0, 0.0]],
    };
    let error = planner
        .plan_step(&robot, &map, &path)
        .unwrap_err()
        .to_string();
    assert!(
        error.contains("infeasible")
            && error.contains("workspace leg 6")
            && error.contains("swing leg 6"),
        "{error}"
    );
    let lifted = stance_feet_can_lift(&planner, &robot.swing_legs(), &robot.body, &robot.feet_m);
    assert!(
        lifted.as_ref().is_err_and(|e| e.starts_with("leg 6")),
        "{lifted:?}"
    );
}

#[test]
fn every_step_ends_where_the_tripod_that_swings_next_can_lift_its_feet() {
    // From the obstacle walk's state before step 6 (leg 6 on the block), three steps on.
    let mut planner = planner();
    let (mut robot, map) = recorded_obstacle_walk_state(6);
    let path = ReferencePath::Waypoints {
        points_m: vec![[1.0, 0.0], [5.0, 0.0]],
    };
    for step in 6..=8 {
        let outcome = planner
            .plan_step(&robot, &map, &path)
            .unwrap_or_else(|e| panic!("step {step}: {e}"));
        check_featured(&planner, &outcome);
        let t = &outcome.trajectory;
        let end = t.configurations[3];
        let body = hexapod_model::BodyPose::new(end.body_m, t.end_orientation);
        let stance: Vec<LegId> = LegId::all()
            .filter(|l| !outcome.swing.contains(l))
            .collect();
        if let Err(e) = stance_feet_can_lift(&planner, &stance, &body, &end.feet_m) {
            panic!("step {step} ends where {e}");
        }
        robot.feet_m = end.feet_m;
        robot.body = body;
        robot.step_index += 1;
    }
}

/// Every joint centre of a leg of `robot` where it stands, ground frame.
fn joints_ground(robot: &RobotSnapshot, leg: LegId) -> [Vector3<f64>; 6] {
    let foot = robot.feet_m[leg.index()];
    let foot_leg = model()
        .hip(leg)
        .body_to_leg(&robot.body.ground_to_body(&foot));
    model()
        .joint_points_body(leg, &foot_leg)
        .unwrap()
        .map(|p| robot.body.body_to_ground(&p))
}

#[test]
fn a_map_with_the_robots_own_shin_in_it_is_carved_and_the_step_is_planned() {
    // A spike of depth noise beside leg 4 at standstill, 1.5 cm above the underside of its
    // shin or a screw where it stands: the robot is there, so the ground is not, and the first 1 ms
    // sample of every plan would fail on it for good.
    let leg = LegId::from_index(3);
    let flat = terrain(Generator::Flat, 2.0);
    let robot =
        RobotSnapshot::standstill(model(), &true_map(&flat, 1.0), 1.0, 0.0, 0.0, 0).unwrap();
    let foot = robot.feet_m[leg.index()];
    let joints = joints_ground(&robot, leg);
    // The lowest point of its parts' axes 4 cm or more from the foot across the ground, clear
    // of the foot's own map cell.
    let parts = hexapod_model::LegPart::of_joints(&joints);
    let point = parts
        .iter()
        .flat_map(|part| part.axis_points(0.02).collect::<Vec<_>>())
        .filter(|p| (p.xy() - foot.xy()).norm() >= 0.04)
        .min_by(|a, b| a.z.total_cmp(&b.z))
        .unwrap();
    let spike_m = point.z - model().shin_radius_m + 0.015;
    // Over the whole map cell holding that point.
    let flat_map = true_map(&flat, 1.0);
    let (col, row) = flat_map.index_of(point.x, point.y);
    let (cx, cy) = flat_map.cell_centre_m(col, row);
    let half_m = flat_map.cell_m() / 2.0 - 1e-6;
    let spiked = HeightField::from_fn(-1.0, -2.0, 0.005, 1401, 801, |x, y| {
        if (x - cx).abs() < half_m && (y - cy).abs() < half_m {
            spike_m
        } else {
            0.0
        }
    })
    .unwrap();
    let map = true_map(&spiked, 1.0);
    assert!(map.height_at(point.x, point.y).unwrap() > spike_m - 1e-9);
    let mut planner = planner();
    let (carved, counts) = planner.carve_own_legs(&robot, &map);
    let carved = carved.expect("the spike is under the shin");
    assert!(counts.lowered >= 1, "{counts:?}");
    assert!((counts.deepest_m - 0.015).abs() < 0.005, "{counts:?}");
    // Carved to the shin's underside, nothing left to carve; the rest of the map as it was.
    assert!(planner.carve_own_legs(&robot, &carved).0.is_none());
    let far = (point.x + 0.5, point.y);
    assert_eq!(carved.height_at(far.0, far.1), map.height_at(far.0, far.1));
    let outcome = planner.plan_step(&robot, &map, &AHEAD).unwrap();
    assert_eq!(planner.last_carved, counts);
    check_featured(&planner, &outcome);
    // The same step, planned with carving undone, fails at its first sample on that shin.
    let error = hexapod_planner::validate::validate(
        &outcome.trajectory,
        &swing_profiles(&outcome),
        model(),
        &map,
        &planner.validation,
    )
    .unwrap_err()
    .to_string();
    assert!(
        error.contains("t = 0.000 s") && error.contains("leg 4 "),
        "{error}"
    );
}

#[test]
fn a_map_high_beside_the_robots_shin_is_carved_to_the_shins_surface() {
    // Depth noise 1.5 cm above the surface of leg 4's shin in the map cell beside the one under
    // the lowest point of its axis: a shin 4 cm in radius covers that cell's centre, so the
    // ground there is below the shin's surface too (a stance shin tilting over its foot crosses
    // into such a cell). Carved to the surface, not to the axis's underside.
    let leg = LegId::from_index(3);
    let flat = terrain(Generator::Flat, 2.0);
    let flat_map = true_map(&flat, 1.0);
    let robot = RobotSnapshot::standstill(model(), &flat_map, 1.0, 0.0, 0.0, 0).unwrap();
    let joints = joints_ground(&robot, leg);
    let shin = hexapod_model::LegPart::of_joints(&joints)[0];
    let lowest = shin
        .axis_points(planner().validation.part_spacing_m)
        .min_by(|a, b| a.z.total_cmp(&b.z))
        .unwrap();
    let radius = model().shin_radius_m;
    // The next cell in +y from the one holding the lowest point, its centre within the radius.
    let (col, row) = flat_map.index_of(lowest.x, lowest.y);
    let (cx, cy) = flat_map.cell_centre_m(col, row + 1);
    let across = ((cx - lowest.x).powi(2) + (cy - lowest.y).powi(2)).sqrt();
    assert!(across < radius, "{across}");
    let surface_m = lowest.z - (radius * radius - across * across).sqrt();
    let half_m = flat_map.cell_m() / 2.0 - 1e-6;
    let spiked = HeightField::from_fn(-1.0, -2.0, 0.005, 1401, 801, |x, y| {
        if (x - cx).abs() < half_m && (y - cy).abs() < half_m {
            surface_m + 0.015
        } else {
            0.0
        }
    })
    .unwrap();
    let map = true_map(&spiked, 1.0);
    // No point of the leg's axes lies over that cell: only the shin's breadth covers it.
    for part in hexapod_model::LegPart::of_joints(&joints) {
        for p in part.axis_points(planner().validation.part_spacing_m) {
            assert_ne!(map.index_of(p.x, p.y), (col, row + 1), "{p:?}");
        }
    }
    let (carved, counts) = planner().carve_own_legs(&robot, &map);
    let carved = carved.expect("the noise is under the shin");
    assert!((counts.deepest_m - 0.015).abs() < 1e-6, "{counts:?}");
    assert_eq!(counts.left, 0, "{counts:?}");
    let height = carved.height_at(cx, cy).unwrap();
    assert!((height - surface_m).abs() < 1e-6, "{height} vs {surface_m}");
}
