//! The robot model against the paper's figures and the properties the planner relies on.

use std::sync::OnceLock;

use hexapod_model::config::{load_file, RobotConfig};
use hexapod_model::{BodyPose, LegId, RobotModel, YawPitchRoll};
use nalgebra::Vector3;
use proptest::prelude::*;

fn model() -> &'static RobotModel {
    static MODEL: OnceLock<RobotModel> = OnceLock::new();
    MODEL.get_or_init(|| {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/robot.toml");
        let config: RobotConfig = load_file(&path).unwrap();
        RobotModel::from_config(&config).unwrap()
    })
}

/// A point of WS_convex: a candidate in the ball's bounding box pulled towards the RCMKM until it
/// is inside (so the boundary is sampled densely), then scaled by `s`.
fn point_in_convex(u: f64, v: f64, w: f64, s: f64) -> Vector3<f64> {
    let m = model();
    let r = m.workspace.ball_radius_m;
    let candidate = Vector3::new((2.0 * u - 1.0) * r, (2.0 * v - 1.0) * r, -w * r);
    let centre = m.rcmkm_leg_m;
    let mut t = 1.0;
    while !m.workspace.contains(&(centre + (candidate - centre) * t)) {
        t *= 0.99;
    }
    centre + (candidate - centre) * t * s
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(5000))]

    #[test]
    fn every_point_of_ws_convex_has_all_screws_in_bounds(
        u in 0.0..1.0f64, v in 0.0..1.0f64, w in 0.0..1.0f64, s in 0.9..=1.0f64
    ) {
        let m = model();
        let p = point_in_convex(u, v, w, s);
        let screws = m.leg.inverse(&p).unwrap();
        prop_assert!(m.leg.screws_in_bounds(&screws), "{p:?} -> {screws:?}");
    }

    #[test]
    fn ik_then_fk_returns_the_foot_to_1e_9_m(
        u in 0.0..1.0f64, v in 0.0..1.0f64, w in 0.0..1.0f64, s in 0.0..=1.0f64
    ) {
        let m = model();
        let p = point_in_convex(u, v, w, s);
        let screws = m.leg.inverse(&p).unwrap();
        let back = m.foot_leg_from_screws(&screws).unwrap();
        prop_assert!((back - p).norm() < 1e-9, "{p:?} came back as {back:?}");
    }

    #[test]
    fn the_rcmkm_is_a_maximum_of_the_margin(
        theta in 0.0..std::f64::consts::TAU, phi in -1.5..1.5f64, step in 1e-4..0.02f64
    ) {
        let m = model();
        let d = Vector3::new(phi.cos() * theta.cos(), phi.cos() * theta.sin(), phi.sin());
        let moved = m.kinematic_margin_m(&(m.rcmkm_leg_m + d * step));
        prop_assert!(moved < m.rcmkm_margin_m, "moving by {step} m along {d:?} gave {moved}");
    }
}

#[test]
fn fk_round_trip_on_a_grid_of_the_true_workspace() {
    // Beyond WS_convex: every in-bounds grid point of the true workspace.
    let m = model();
    let mut checked = 0;
    for ix in -16..=16 {
        for iy in -16..=16 {
            for iz in 7..=16 {
                let p = Vector3::new(ix as f64 * 0.05, iy as f64 * 0.05, -(iz as f64) * 0.05);
                if !m.leg.in_workspace(&p) {
                    continue;
                }
                let back = m.foot_leg_from_screws(&m.leg.inverse(&p).unwrap()).unwrap();
                assert!((back - p).norm() < 1e-9, "{p:?} -> {back:?}");
                checked += 1;
            }
        }
    }
    assert!(checked > 500, "only {checked} points checked");
}

#[test]
fn screw_bounds_hold_exactly_at_the_convex_boundary() {
    let m = model();
    let leg = &m.leg;
    // Bottom of the ball: L1 at its maximum.
    let bottom = Vector3::new(0.0, 0.0, -m.workspace.ball_radius_m);
    let s = leg.inverse(&bottom).unwrap();
    assert!((s[0] - leg.screw_max_m[0]).abs() < 1e-12);
    assert!(leg.screws_in_bounds(&s));
    // Top plane right above the hip: L1 at its minimum.
    let top = Vector3::new(0.0, 0.0, m.workspace.half_spaces[0].offset_m);
    let s = leg.inverse(&top).unwrap();
    assert!((s[0] - leg.screw_min_m[0]).abs() < 1e-12);
    // Just beyond either: out of bounds, and outside WS_convex.
    assert!(!leg.in_workspace(&(bottom - Vector3::z() * 1e-6)));
    assert!(!leg.in_workspace(&(top + Vector3::z() * 1e-6)));
    assert!(m.workspace.contains(&(bottom + Vector3::z() * 1e-6)));
    assert!(!m.workspace.contains(&(bottom - Vector3::z() * 1e-6)));
    assert!(!m.workspace.contains(&(top + Vector3::z() * 1e-6)));
}

#[test]
fn ws_convex_keeps_most_of_the_true_workspace() {
    let ws = &model().workspace;
    let fraction = ws.volume_fraction();
    println!(
        "WS_convex keeps {:.1}% of the true workspace ({:.4} of {:.4} m3, {} half-spaces)",
        fraction * 100.0,
        ws.convex_volume_m3,
        ws.true_volume_m3,
        ws.half_spaces.len()
    );
    assert!(fraction > 0.7, "fraction {fraction}");
    assert!(fraction < 1.0);
}

#[test]
fn standstill_matches_the_paper() {
    let m = model();
    assert_eq!((m.body.length_m, m.body.width_m), (1.07, 0.66));
    assert_eq!((m.body.mass_kg, m.body.total_mass_kg), (200.0, 260.0));
    assert_eq!(m.leg.screw_min_m, [0.691, 0.713, 0.713]);
    assert_eq!(m.leg.screw_max_m, [1.091, 1.112, 1.112]);
    // Overall size at the RCMKM standstill: every joint centre, the body box and the foot tips.
    let mut lo = Vector3::new(-m.body.length_m, -m.body.width_m, -m.body.height_m) / 2.0;
    let mut hi = -lo;
    let tip = m.foot_tip_diameter_m / 2.0;
    for leg in LegId::all() {
        let points = m.joint_points_body(leg, &m.rcmkm_leg_m).unwrap();
        for p in &points[..5] {
            lo = lo.inf(p);
            hi = hi.sup(p);
        }
        let foot = points[5];
        lo = lo.inf(&(foot - Vector3::new(tip, tip, 0.0)));
        hi = hi.sup(&(foot + Vector3::new(tip, tip, 0.0)));
    }
    let size = hi - lo;
    println!(
        "standstill overall {:.3} x {:.3} x {:.3} m",
        size.x, size.y, size.z
    );
    for (got, paper) in [(size.x, 1.33), (size.y, 0.73), (size.z, 0.85)] {
        assert!((got - paper).abs() / paper < 0.03, "{got} vs {paper}");
    }
    for leg in LegId::all() {
        let f = m.rcmkm_body_m(leg);
        let g = m.rcmkm_body_m(leg.mirror());
        assert!(
            (f - Vector3::new(g.x, -g.y, g.z)).norm() < 1e-9,
            "{leg} not mirrored"
        );
    }
}

#[test]
fn feet_reach_the_footholds_of_stairs_and_obstacles_at_standstill_height() {
    // In a tripod step of length s each stance foot moves from +s/2 to -s/2 (body frame) around
    // its RCMKM position. Stairs of 0.15 m put feet 0.15 m above or below the body's standstill
    // level; 0.2 m obstacles put a foot 0.2 m above it. The RCMKM margin is half the L1 travel
    // (0.2 m), so a 0.2 m block straight below a hip is exactly at L1's lower bound: there the body
    // stands 1 cm higher (the planner's workspace margin), everywhere else at standstill height.
    let m = model();
    for leg in LegId::all() {
        for s in [0.25, 0.30, 0.35] {
            for dz in [-0.15, 0.0, 0.15, 0.2] {
                for x in [-s / 2.0, 0.0, s / 2.0] {
                    let raise = if dz > 0.15 { 0.01 } else { 0.0 };
                    let foot_body = m.rcmkm_body_m(leg) + Vector3::new(x, 0.0, dz - raise);
                    let foot_leg = m.hip(leg).body_to_leg(&foot_body);
                    assert!(
                        m.leg.in_workspace(&foot_leg),
                        "{leg}: step {s} m, dz {dz} m, x {x} m unreachable"
                    );
                    // Stair footholds at steps up to 0.3 m also lie in WS_convex, where the
                    // planner works.
                    if dz.abs() <= 0.15 && s <= 0.30 {
                        assert!(
                            m.workspace.contains(&foot_leg),
                            "{leg}: step {s} m, dz {dz} m, x {x} m outside WS_convex"
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn ground_frame_ik_matches_leg_frame_ik_through_eq_2() {
    let m = model();
    let body = BodyPose::new(
        Vector3::new(2.0, 1.0, 0.7),
        YawPitchRoll::new(0.3, 0.04, -0.02),
    );
    for leg in LegId::all() {
        let foot_leg = m.rcmkm_leg_m + Vector3::new(0.05, -0.03, 0.02);
        let foot_ground = body.body_to_ground(&m.hip(leg).leg_to_body(&foot_leg));
        let via_ground = m.screws_from_ground(leg, &body, &foot_ground).unwrap();
        let direct = m.screws_from_leg(&foot_leg).unwrap();
        for k in 0..3 {
            assert!((via_ground[k] - direct[k]).abs() < 1e-12);
        }
        let map = m.leg_frame_map(leg, &body.orientation);
        assert!((map.apply(&foot_ground, &body.position()) - foot_leg).norm() < 1e-12);
    }
}
