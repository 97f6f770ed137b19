//! Plans a sequence of steps over a generated terrain from the true map and prints each one:
//! `cargo run -p hexapod-planner --example walk --release -- [stairs|obstacles|rough|flat|slope] [steps]`.

use std::path::Path;
use std::time::Instant;

use hexapod_model::config::{load_file, PlannerConfig, RobotConfig};
use hexapod_model::{BodyPose, RobotModel};
use hexapod_planner::{Planner, ReferencePath, RobotSnapshot, TerrainMap};
use hexapod_terrain::{Generator, GeneratorParams};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let kind = Generator::from_name(args.get(1).map_or("stairs", String::as_str)).expect("terrain");
    let steps: usize = args.get(2).map_or(12, |s| s.parse().expect("steps"));
    let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../config"));
    let robot: RobotConfig = load_file(&dir.join("robot.toml")).unwrap();
    let config: PlannerConfig = load_file(&dir.join("planner.toml")).unwrap();
    let model = RobotModel::from_config(&robot).unwrap();
    let terrain = GeneratorParams {
        length_m: 8.0,
        ..GeneratorParams::default()
    }
    .generate(kind)
    .unwrap();
    let mut planner = Planner::new(model.clone(), config);
    let map = TerrainMap::from_height_field(&terrain, (1.0, 0.0), 4.0, 0.025).unwrap();
    let mut state = RobotSnapshot::standstill(&model, &map, 1.0, 0.0, 0.0, 0).unwrap();
    let path = ReferencePath::Waypoints {
        points_m: vec![[1.0, 0.0], [20.0, 0.0]],
    };
    for step in 0..steps {
        let p = state.body.position();
        let map = TerrainMap::from_height_field(&terrain, (p.x, p.y), 4.0, 0.025).unwrap();
        let started = Instant::now();
        match planner.plan_step(&state, &map, &path) {
            Ok(o) => {
                let ms = started.elapsed().as_secs_f64() * 1e3;
                let end = o.trajectory.configurations[3];
                println!(
                    "step {step:2}: length {:.2} body ({:.3}, {:.3}, {:.3}) pitch {:+.3} margin {:.3} qp {:.2} ms ({} it) total {ms:.2} ms, T {:.1} s, {} failed attempts",
                    o.length_m,
                    end.body_m.x,
                    end.body_m.y,
                    end.body_m.z,
                    o.trajectory.end_orientation.pitch_rad,
                    o.validation.min_stability_margin_m,
                    o.solution.solve_time_s * 1e3,
                    o.solution.iterations,
                    o.trajectory.duration_s(),
                    o.failed_attempts.len()
                );
                for f in &o.failed_attempts {
                    println!("        {f}");
                }
                state.feet_m = end.feet_m;
                state.body = BodyPose::new(end.body_m, o.trajectory.end_orientation);
                state.step_index += 1;
            }
            Err(e) => {
                println!("step {step}: {e}");
                if let hexapod_planner::PlanError::Exhausted(a) = &e {
                    for f in a {
                        println!("        {f}");
                    }
                }
                break;
            }
        }
    }
}
