//! One whole planning step (cost map on the search windows, search, profiles, program,
//! orientation, trajectory, validation at 1 ms) and the program alone, on the paper's stairs.
//! Targets: whole step median <= 2 ms and p99 <= 5 ms, program median <= 1.5 ms. Beside them in
//! the same run: the program on a fresh solver each time (the baseline the persistent solver
//! saves on), and the validation alone, by bounds (as the planner runs it) and sample by sample
//! (its reference).

use std::hint::black_box;
use std::path::Path;
use std::time::Instant;

use criterion::{criterion_group, criterion_main, Criterion};
use hexapod_model::config::{load_file, PlannerConfig, RobotConfig};
use hexapod_model::{BodyPose, LegId, RobotModel};
use hexapod_planner::program::solver::StepProgram;
use hexapod_planner::validate::{validate, validate_every_sample};
use hexapod_planner::{Planner, ReferencePath, RobotSnapshot, TerrainMap};
use hexapod_terrain::{Generator, GeneratorParams, HeightField};

/// A planner and a state part way up the stairs whose first attempt succeeds.
fn setup() -> (
    Planner,
    RobotSnapshot,
    TerrainMap,
    ReferencePath,
    HeightField,
) {
    let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../config"));
    let robot: RobotConfig = load_file(&dir.join("robot.toml")).unwrap();
    let config: PlannerConfig = load_file(&dir.join("planner.toml")).unwrap();
    let model = RobotModel::from_config(&robot).unwrap();
    let terrain = GeneratorParams {
        length_m: 8.0,
        ..GeneratorParams::default()
    }
    .generate(Generator::Stairs)
    .unwrap();
    let mut planner = Planner::new(model.clone(), config);
    let path = ReferencePath::Waypoints {
        points_m: vec![[1.0, 0.0], [20.0, 0.0]],
    };
    let map_at =
        |x: f64, y: f64| TerrainMap::from_height_field(&terrain, (x, y), 4.0, 0.025).unwrap();
    let mut state = RobotSnapshot::standstill(&model, &map_at(1.0, 0.0), 1.0, 0.0, 0.0, 0).unwrap();
    // Walk at least four steps up, then take the first state whose step plans at the first
    // attempt (so that the figures are of one attempt, not of the retries).
    for step in 0..16 {
        let p = state.body.position();
        let map = map_at(p.x, p.y);
        let o = planner.plan_step(&state, &map, &path).unwrap();
        if step >= 4 && o.failed_attempts.is_empty() {
            println!(
                "benchmark state: step {step} at x = {:.2} m, a {:.2} m step",
                p.x, o.length_m
            );
            return (planner, state, map, path, terrain);
        }
        let end = o.trajectory.configurations[3];
        state.feet_m = end.feet_m;
        state.body = BodyPose::new(end.body_m, o.trajectory.end_orientation);
        state.step_index += 1;
    }
    panic!("no step of the first 16 up the stairs planned at the first attempt");
}

fn percentiles(name: &str, mut f: impl FnMut()) {
    let mut times: Vec<f64> = (0..400)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    times.sort_by(f64::total_cmp);
    let q = |p: f64| times[((times.len() - 1) as f64 * p) as usize];
    println!(
        "{name}: p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms (400 runs)",
        q(0.5),
        q(0.99),
        q(1.0)
    );
}

fn step(c: &mut Criterion) {
    let (mut planner, state, map, path, _) = setup();
    let input = planner.last_input.clone().unwrap();
    let outcome = planner.plan_step(&state, &map, &path).unwrap();
    let swing: Vec<(LegId, &hexapod_planner::profile::TerrainProfile)> = outcome
        .swing
        .iter()
        .copied()
        .zip(outcome.profiles.iter())
        .collect();
    let model = planner.model.clone();
    let settings = planner.program_settings.clone();
    let validation = planner.validation.clone();

    percentiles("whole step", || {
        black_box(planner.plan_step(&state, &map, &path).unwrap());
    });
    let mut program = StepProgram::new();
    let solution = program.solve(&input, &model, &settings).unwrap();
    println!(
        "program: {} variables, {} iterations, status {}",
        solution.x.len(),
        solution.iterations,
        solution.status
    );
    percentiles("program (persistent solver)", || {
        black_box(program.solve(&input, &model, &settings).unwrap());
    });

    let mut g = c.benchmark_group("planner_step");
    g.bench_function("whole_step", |b| {
        b.iter(|| planner.plan_step(black_box(&state), &map, &path).unwrap())
    });
    g.bench_function("program_persistent_solver", |b| {
        b.iter(|| program.solve(black_box(&input), &model, &settings).unwrap())
    });
    g.bench_function("baseline_program_fresh_solver", |b| {
        b.iter(|| {
            StepProgram::new()
                .solve(black_box(&input), &model, &settings)
                .unwrap()
        })
    });
    let report = validate(&outcome.trajectory, &swing, &model, &map, &validation).unwrap();
    println!(
        "validation: {} samples over {:.2} s; {:?}",
        report.samples,
        outcome.trajectory.duration_s(),
        report
    );
    type Validation = fn(
        &hexapod_model::trajectory::StepTrajectory,
        &[(LegId, &hexapod_planner::profile::TerrainProfile)],
        &RobotModel,
        &TerrainMap,
        &hexapod_planner::validate::ValidationSettings,
    ) -> Result<
        hexapod_planner::validate::ValidationReport,
        hexapod_planner::validate::ValidationError,
    >;
    let validations: [(&str, Validation); 2] = [
        ("validation_1ms", validate),
        ("baseline_validation_every_sample", validate_every_sample),
    ];
    for (name, check) in validations {
        g.bench_function(name, |b| {
            b.iter(|| {
                check(
                    black_box(&outcome.trajectory),
                    &swing,
                    &model,
                    &map,
                    &validation,
                )
                .unwrap()
            })
        });
    }
    g.finish();
}

criterion_group!(benches, step);
criterion_main!(benches);
