//! Prints the figures of the configured leg design: WS_convex, RCMKM and the standstill envelope.
//! `cargo run --release -p hexapod-model --example leg_design [config/robot.toml]`

use hexapod_model::config::{load_file, RobotConfig};
use hexapod_model::{LegId, RobotModel};
use nalgebra::Vector3;

fn main() {
    let path = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "config/robot.toml".into());
    let config: RobotConfig = match load_file(path.as_ref()) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(1);
        }
    };
    let t = std::time::Instant::now();
    let model = RobotModel::from_config(&config).expect("model");
    println!("build {:.1} ms", t.elapsed().as_secs_f64() * 1e3);
    let ws = &model.workspace;
    println!(
        "ball {:.3} m, {} half-spaces, true {:.4} m3, convex {:.4} m3, fraction {:.3}, tightening {:.4} m",
        ws.ball_radius_m,
        ws.half_spaces.len(),
        ws.true_volume_m3,
        ws.convex_volume_m3,
        ws.volume_fraction(),
        ws.grid_tightening_m
    );
    for f in &ws.half_spaces {
        println!(
            "  n {:+.3} {:+.3} {:+.3}  b {:+.3}",
            f.normal.x, f.normal.y, f.normal.z, f.offset_m
        );
    }
    let c = model.rcmkm_leg_m;
    println!(
        "RCMKM leg {:+.3} {:+.3} {:+.3} margin {:.3} screws {:?}",
        c.x,
        c.y,
        c.z,
        model.rcmkm_margin_m,
        model
            .leg
            .inverse(&c)
            .unwrap()
            .map(|v| (v * 1000.0).round() / 1000.0)
    );
    let mut lo = Vector3::repeat(f64::INFINITY);
    let mut hi = Vector3::repeat(f64::NEG_INFINITY);
    for leg in LegId::all() {
        let pts = model.joint_points_body(leg, &c).unwrap();
        for p in pts {
            lo = lo.inf(&p);
            hi = hi.sup(&p);
        }
        let f = model.rcmkm_body_m(leg);
        println!("{leg} foot body {:+.3} {:+.3} {:+.3}", f.x, f.y, f.z);
    }
    let b = &model.body;
    lo = lo.inf(&Vector3::new(
        -b.length_m / 2.0,
        -b.width_m / 2.0,
        -b.height_m / 2.0,
    ));
    hi = hi.sup(&Vector3::new(
        b.length_m / 2.0,
        b.width_m / 2.0,
        b.height_m / 2.0,
    ));
    let r = model.foot_tip_diameter_m / 2.0;
    println!(
        "envelope {:.3} x {:.3} x {:.3} m (feet at z {:.3})",
        hi.x - lo.x + 2.0 * r,
        hi.y - lo.y + 2.0 * r,
        hi.z - lo.z,
        lo.z
    );
    // Footholds for stairs and obstacles: RCMKM +- s/2 along body x, dz in {-0.15, 0, 0.15, 0.2}.
    for leg in [LegId::new(1).unwrap(), LegId::new(2).unwrap()] {
        for s in [0.25, 0.35] {
            for dz in [-0.15, 0.0, 0.15, 0.2] {
                for sign in [-1.0, 1.0] {
                    let foot_b = model.rcmkm_body_m(leg) + Vector3::new(sign * s / 2.0, 0.0, dz);
                    let foot_l = model.hip(leg).body_to_leg(&foot_b);
                    let m = model.kinematic_margin_m(&foot_l);
                    let ok = model.leg.in_workspace(&foot_l);
                    if m < 0.0 || !ok {
                        println!(
                            "  {leg} s {s} dz {dz:+} x {:+}: margin {m:+.3} true-ws {ok}",
                            sign * s / 2.0
                        );
                    }
                }
            }
        }
    }
}
