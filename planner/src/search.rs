//! Foothold search (section 3.2, Fig. 5, Table I): search centres from the RCMKM footprint moved
//! along the reference path, and an exhaustive search of the box around each for the least
//! footstep cost.

use hexapod_model::trajectory::angle_change;
use hexapod_model::{BodyPose, LegId, RobotModel, YawPitchRoll};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::cost::FootstepCost;
use crate::map::TerrainMap;

/// Where the robot is to go: a heading, or a polyline of waypoints (ground frame).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReferencePath {
    /// Straight on along this yaw.
    Heading { yaw_rad: f64 },
    /// Through these points in order; the robot stops at the last.
    Waypoints { points_m: Vec<[f64; 2]> },
}

/// How much of the path to a goal with a heading runs along that heading.
pub const ARRIVAL_LEAD_M: f64 = 0.5;

impl ReferencePath {
    /// From `from` (ground frame) to `goal`, or 1 km straight ahead along `yaw_rad`.
    pub fn toward(from: [f64; 2], yaw_rad: f64, goal: Option<[f64; 2]>) -> Self {
        let end = goal.unwrap_or_else(|| {
            let (s, c) = yaw_rad.sin_cos();
            [from[0] + 1000.0 * c, from[1] + 1000.0 * s]
        });
        Self::Waypoints {
            points_m: vec![from, end],
        }
    }

    /// From `from` to `goal`, arriving along `heading_rad` when given: the path's last
    /// [`ARRIVAL_LEAD_M`] runs along it (or all of it, from nearer than twice that).
    pub fn toward_heading(
        from: [f64; 2],
        yaw_rad: f64,
        goal: [f64; 2],
        heading_rad: Option<f64>,
    ) -> Self {
        let Some(h) = heading_rad else {
            return Self::toward(from, yaw_rad, Some(goal));
        };
        let distance_m = (goal[0] - from[0]).hypot(goal[1] - from[1]);
        let (s, c) = h.sin_cos();
        let mut points_m = vec![from];
        if distance_m > 2.0 * ARRIVAL_LEAD_M {
            points_m.push([goal[0] - ARRIVAL_LEAD_M * c, goal[1] - ARRIVAL_LEAD_M * s]);
        }
        points_m.push(goal);
        Self::Waypoints { points_m }
    }

    /// The point `distance_m` further along the path from the point of the path nearest to
    /// `from`, and the path's heading there. A polyline ends at its last point, so the distance
    /// achieved can be shorter (returned third).
    pub fn advance(&self, from: [f64; 2], distance_m: f64) -> ([f64; 2], f64, f64) {
        match self {
            Self::Heading { yaw_rad } => {
                let (s, c) = yaw_rad.sin_cos();
                (
                    [from[0] + distance_m * c, from[1] + distance_m * s],
                    *yaw_rad,
                    distance_m,
                )
            }
            Self::Waypoints { points_m } => advance_polyline(points_m, from, distance_m),
        }
    }
}

impl ReferencePath {
    /// How far the path goes on from the point nearest `from` (infinite for a heading).
    pub fn remaining_m(&self, from: [f64; 2]) -> f64 {
        match self {
            Self::Heading { .. } => f64::INFINITY,
            Self::Waypoints { .. } => self.advance(from, f64::INFINITY).2,
        }
    }
}

fn advance_polyline(points: &[[f64; 2]], from: [f64; 2], distance_m: f64) -> ([f64; 2], f64, f64) {
    let heading = |a: [f64; 2], b: [f64; 2]| (b[1] - a[1]).atan2(b[0] - a[0]);
    match points.len() {
        0 => return (from, 0.0, 0.0),
        1 => {
            let d = ((points[0][0] - from[0]).powi(2) + (points[0][1] - from[1]).powi(2)).sqrt();
            let t = (distance_m / d.max(1e-12)).min(1.0);
            let p = [
                from[0] + t * (points[0][0] - from[0]),
                from[1] + t * (points[0][1] - from[1]),
            ];
            return (p, heading(from, points[0]), t * d);
        }
        _ => {}
    }
    // The nearest point of the polyline: segment index and parameter.
    let mut best = (f64::INFINITY, 0usize, 0.0f64);
    for k in 0..points.len() - 1 {
        let (a, b) = (points[k], points[k + 1]);
        let d = [b[0] - a[0], b[1] - a[1]];
        let len2 = d[0] * d[0] + d[1] * d[1];
        let t = if len2 > 0.0 {
            (((from[0] - a[0]) * d[0] + (from[1] - a[1]) * d[1]) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let p = [a[0] + t * d[0], a[1] + t * d[1]];
        let dist2 = (p[0] - from[0]).powi(2) + (p[1] - from[1]).powi(2);
        if dist2 < best.0 {
            best = (dist2, k, t);
        }
    }
    let (_, mut k, mut t) = best;
    let mut left = distance_m;
    // Counted up, not as `distance_m - left`, so that an infinite distance measures the rest.
    let mut travelled = 0.0;
    loop {
        let (a, b) = (points[k], points[k + 1]);
        let len = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
        let remaining = (1.0 - t) * len;
        if left <= remaining || k + 2 == points.len() {
            let step = left.min(remaining);
            let t_end = if len > 0.0 { t + step / len } else { 1.0 };
            let p = [a[0] + t_end * (b[0] - a[0]), a[1] + t_end * (b[1] - a[1])];
            return (p, heading(a, b), travelled + step);
        }
        left -= remaining;
        travelled += remaining;
        k += 1;
        t = 0.0;
    }
}

/// Where a step of a given length is expected to take the body.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepTarget {
    /// Moved along the path, turned toward its heading by at most the turn limit, height and
    /// tilt kept.
    pub end_pose: BodyPose,
    /// How far along the path (shorter than asked at the path's end).
    pub achieved_m: f64,
    /// The path's heading there: the way the body travels, which the turned body may not face.
    pub travel_yaw_rad: f64,
}

/// The body pose expected at the end of a step of `length_m` along `path` from `body`, turned
/// toward the path's heading by at most `max_turn_rad`.
pub fn step_target(
    body: &BodyPose,
    path: &ReferencePath,
    length_m: f64,
    max_turn_rad: f64,
) -> StepTarget {
    let p = body.position();
    let ([x, y], travel_yaw_rad, achieved_m) = path.advance([p.x, p.y], length_m);
    let o = body.orientation;
    let turn = angle_change(o.yaw_rad, travel_yaw_rad).clamp(-max_turn_rad, max_turn_rad);
    let end_pose = BodyPose::new(
        Vector3::new(x, y, p.z),
        YawPitchRoll::new(o.yaw_rad + turn, o.pitch_rad, o.roll_rad),
    );
    StepTarget {
        end_pose,
        achieved_m,
        travel_yaw_rad,
    }
}

/// The search centre of a swing leg (Fig. 5): its RCMKM foot position under the step's expected
/// end pose, half a step further along the way the body travels, so that over a gait cycle each
/// foot ranges about +-L/2 around its RCMKM position relative to the body.
pub fn search_centre(model: &RobotModel, leg: LegId, target: &StepTarget) -> Vector3<f64> {
    let (s, c) = target.travel_yaw_rad.sin_cos();
    let ahead = Vector3::new(c, s, 0.0) * (target.achieved_m / 2.0);
    target.end_pose.body_to_ground(&model.rcmkm_body_m(leg)) + ahead
}

/// A foothold candidate and its footstep cost.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    pub col: i64,
    pub row: i64,
    /// Cell centre and its mapped height.
    pub position_m: Vector3<f64>,
    pub cost: f64,
}

/// The result of searching one box: the feasible candidates, best first.
#[derive(Debug, Clone, PartialEq)]
pub struct SearchResult {
    pub centre_m: Vector3<f64>,
    pub candidates: Vec<Candidate>,
}

impl SearchResult {
    pub fn best(&self) -> Option<&Candidate> {
        self.candidates.first()
    }
}

/// Exhaustive search of the Table I box around `centre` (ground x-y): every cell's J; the
/// infeasible ones (infinite J) are left out, the rest sorted by cost, ties broken by distance
/// to the centre.
pub fn search_box(map: &TerrainMap, cost: &FootstepCost, centre: &Vector3<f64>) -> SearchResult {
    let (c0, r0) = map.index_of(centre.x, centre.y);
    let mut candidates: Vec<(Candidate, f64)> = cost
        .search_box
        .offsets()
        .filter_map(|(i, j)| {
            let (col, row) = (c0 + i, r0 + j);
            let j_cost = cost.cost(map, col, row);
            if !j_cost.is_finite() {
                return None;
            }
            let (x, y) = map.cell_centre_m(col, row);
            let z = map.height(col, row)?;
            let d2 = (x - centre.x).powi(2) + (y - centre.y).powi(2);
            Some((
                Candidate {
                    col,
                    row,
                    position_m: Vector3::new(x, y, z),
                    cost: j_cost,
                },
                d2,
            ))
        })
        .collect();
    candidates.sort_by(|a, b| a.0.cost.total_cmp(&b.0.cost).then(a.1.total_cmp(&b.1)));
    SearchResult {
        centre_m: *centre,
        candidates: candidates.into_iter().map(|(c, _)| c).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_goal_with_a_heading_is_approached_along_it() {
        use std::f64::consts::FRAC_PI_2;
        let path = ReferencePath::toward_heading([0.0, 0.0], 0.0, [2.0, 2.0], Some(FRAC_PI_2));
        let ReferencePath::Waypoints { points_m } = &path else {
            panic!("{path:?}")
        };
        assert_eq!(points_m[..], [[0.0, 0.0], [2.0, 1.5], [2.0, 2.0]]);
        // On the last half metre the path heads +y.
        let (_, yaw, _) = path.advance([2.0, 1.6], 0.1);
        assert!((yaw - FRAC_PI_2).abs() < 1e-12, "{yaw}");
        // From nearer than a metre the goal is walked to straight; without a heading, too.
        for near in [
            ReferencePath::toward_heading([0.0, 0.0], 0.0, [0.8, 0.0], Some(1.0)),
            ReferencePath::toward_heading([0.0, 0.0], 0.0, [3.0, 0.0], None),
        ] {
            assert!(
                matches!(&near, ReferencePath::Waypoints { points_m } if points_m.len() == 2),
                "{near:?}"
            );
        }
    }

    #[test]
    fn a_step_turns_toward_the_path_by_the_limit_and_travels_along_it() {
        // Facing +x at the origin, a goal 30 degrees to the left, across the +-pi seam too.
        let body = BodyPose::new(
            Vector3::new(0.0, 0.0, 0.7),
            YawPitchRoll::new(0.0, 0.0, 0.0),
        );
        let goal = [
            3.0 * 30f64.to_radians().cos(),
            3.0 * 30f64.to_radians().sin(),
        ];
        let path = ReferencePath::toward([0.0, 0.0], 0.0, Some(goal));
        let target = step_target(&body, &path, 0.3, 0.2);
        assert!((target.end_pose.orientation.yaw_rad - 0.2).abs() < 1e-12);
        assert!((target.travel_yaw_rad - 30f64.to_radians()).abs() < 1e-12);
        let p = target.end_pose.position();
        assert!(
            (p.x.hypot(p.y) - 0.3).abs() < 1e-12
                && (p.y.atan2(p.x) - 30f64.to_radians()).abs() < 1e-12
        );
        assert_eq!(p.z, 0.7);
        // Within the limit the body faces the path; the other way round, the short way.
        let wide = step_target(&body, &path, 0.3, 1.0);
        assert!((wide.end_pose.orientation.yaw_rad - 30f64.to_radians()).abs() < 1e-12);
        let behind = BodyPose::new(Vector3::zeros(), YawPitchRoll::new(3.0, 0.0, 0.0));
        let west = ReferencePath::Heading { yaw_rad: -3.0 };
        let turned = step_target(&behind, &west, 0.3, 0.2)
            .end_pose
            .orientation
            .yaw_rad;
        assert!((turned - (3.0 + 0.2)).abs() < 1e-12, "{turned}");
        // The search centre is half the step further along the travel, not the facing.
        let model = crate::testing::FlatStart::shipped().model;
        let leg = LegId::all().next().unwrap();
        let centre = search_centre(&model, leg, &target);
        let under = target.end_pose.body_to_ground(&model.rcmkm_body_m(leg));
        let ahead = centre - under;
        assert!((ahead.norm() - 0.15).abs() < 1e-12);
        assert!((ahead.y.atan2(ahead.x) - 30f64.to_radians()).abs() < 1e-12);
    }

    #[test]
    fn a_heading_moves_straight_on() {
        let path = ReferencePath::Heading {
            yaw_rad: std::f64::consts::FRAC_PI_2,
        };
        let (p, yaw, d) = path.advance([1.0, 2.0], 0.3);
        assert!((p[0] - 1.0).abs() < 1e-12 && (p[1] - 2.3).abs() < 1e-12);
        assert_eq!((yaw, d), (std::f64::consts::FRAC_PI_2, 0.3));
    }

    #[test]
    fn a_polyline_is_followed_round_its_corners_and_ends_at_its_last_point() {
        let path = ReferencePath::Waypoints {
            points_m: vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]],
        };
        // From beside the first segment at x = 0.8: 0.2 to the corner, then 0.3 up.
        let (p, yaw, d) = path.advance([0.8, -0.1], 0.5);
        assert!(
            (p[0] - 1.0).abs() < 1e-12 && (p[1] - 0.3).abs() < 1e-12,
            "{p:?}"
        );
        assert!((yaw - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert!((d - 0.5).abs() < 1e-12);
        // Near the end only what is left is achieved.
        let (p, _, d) = path.advance([1.0, 0.9], 0.5);
        assert!(
            (p[1] - 1.0).abs() < 1e-12 && (d - 0.1).abs() < 1e-12,
            "{p:?} {d}"
        );
        // What is left: 0.2 to the corner and 1.0 up; a heading never ends.
        assert!((path.remaining_m([0.8, -0.1]) - 1.2).abs() < 1e-12);
        let heading = ReferencePath::Heading { yaw_rad: 0.0 };
        assert_eq!(heading.remaining_m([0.0, 0.0]), f64::INFINITY);
    }

    #[test]
    fn the_search_returns_only_feasible_cells_best_first() {
        // Flat ground with a 0.1 m block at columns >= 12: cells near the block pay the
        // concavity cost, cells on the block's edge are not flat.
        let n = 30i64;
        let heights = (0..n * n)
            .map(|k| if k % n >= 12 { 0.1 } else { 0.0 })
            .collect();
        let map = TerrainMap::new((0.0, 0.0), 0.025, n as usize, heights, vec![1e-6; 900]).unwrap();
        let cost = FootstepCost::new(0.05, 0.15, 0.05, 0.0025, 0.0009, 0.025);
        let centre = Vector3::new(11.5 * 0.025, 15.5 * 0.025, 0.0);
        let result = search_box(&map, &cost, &centre);
        assert!(!result.candidates.is_empty());
        for c in &result.candidates {
            assert!(cost.cost(&map, c.col, c.row).is_finite());
            assert_eq!(c.cost, cost.cost(&map, c.col, c.row));
        }
        assert!(result.candidates.windows(2).all(|w| w[0].cost <= w[1].cost));
        // The best is on the block (no higher neighbour) and away from its edge.
        let best = result.best().unwrap();
        assert_eq!(best.cost, 0.0);
        assert!(best.col >= 14, "{best:?}");
        assert!((best.position_m.z - 0.1).abs() < 1e-12);
    }
}
