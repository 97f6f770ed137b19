//! Plane geometry shared by the processes: convex hulls of a few points and the signed margin
//! of a point inside one (the stability margin of a COG over its support polygon).

use nalgebra::{Vector2, Vector3};

/// Signed distance of `p` inside the convex hull of `points` (negative outside, minus infinity
/// for fewer than three points). To test many points against one polygon, build a
/// [`ConvexPolygon`] once.
pub fn margin_in_hull(p: &Vector2<f64>, points: &[Vector2<f64>]) -> f64 {
    ConvexPolygon::hull_of(points).margin(p)
}

/// Inward unit normals and corners of a support triangle's edges in the horizontal plane (any winding).
pub fn triangle_edges(corners: &[Vector3<f64>; 3]) -> [(Vector2<f64>, Vector2<f64>); 3] {
    let p = corners.map(|c| Vector2::new(c.x, c.y));
    let ccw = (p[1] - p[0]).perp(&(p[2] - p[0])) >= 0.0;
    std::array::from_fn(|k| {
        let (a, b) = if ccw {
            (p[k], p[(k + 1) % 3])
        } else {
            (p[(k + 1) % 3], p[k])
        };
        let d = b - a;
        let n = Vector2::new(-d.y, d.x) / d.norm().max(1e-12);
        (n, a)
    })
}

/// The stability margin of a point over a support triangle: the least signed distance of its
/// horizontal projection to the edges (negative outside). Inside, it equals
/// [`ConvexPolygon::margin`]; the planner's rows and checks are linear in these edges.
pub fn triangle_margin_m(corners: &[Vector3<f64>; 3], point: &Vector3<f64>) -> f64 {
    let q = Vector2::new(point.x, point.y);
    triangle_edges(corners)
        .iter()
        .map(|(n, a)| n.dot(&(q - a)))
        .fold(f64::INFINITY, f64::min)
}

/// A convex polygon, counter-clockwise, without collinear vertices.
#[derive(Debug, Clone, PartialEq)]
pub struct ConvexPolygon {
    vertices: Vec<Vector2<f64>>,
}

impl ConvexPolygon {
    /// The convex hull of `points` (Andrew's monotone chain).
    pub fn hull_of(points: &[Vector2<f64>]) -> Self {
        let mut pts: Vec<Vector2<f64>> = points.to_vec();
        pts.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
        pts.dedup();
        if pts.len() < 3 {
            return Self { vertices: pts };
        }
        fn chain<'a>(hull: &mut Vec<Vector2<f64>>, points: impl Iterator<Item = &'a Vector2<f64>>) {
            let start = hull.len();
            for p in points {
                while hull.len() >= start + 2 {
                    let (o, a) = (hull[hull.len() - 2], hull[hull.len() - 1]);
                    if (a.x - o.x) * (p.y - o.y) - (a.y - o.y) * (p.x - o.x) > 0.0 {
                        break;
                    }
                    hull.pop();
                }
                hull.push(*p);
            }
            // The last point starts the other chain.
            hull.pop();
        }
        let mut vertices = Vec::with_capacity(2 * pts.len());
        chain(&mut vertices, pts.iter());
        chain(&mut vertices, pts.iter().rev());
        Self { vertices }
    }

    /// The corners, counter-clockwise.
    pub fn vertices(&self) -> &[Vector2<f64>] {
        &self.vertices
    }

    /// Signed distance of `p` inside (negative outside: the distance to the polygon); minus
    /// infinity for a polygon of fewer than three vertices.
    pub fn margin(&self, p: &Vector2<f64>) -> f64 {
        let hull = &self.vertices;
        if hull.len() < 3 {
            return f64::NEG_INFINITY;
        }
        let mut inside = f64::INFINITY;
        let mut outside = f64::INFINITY;
        for k in 0..hull.len() {
            let (a, b) = (hull[k], hull[(k + 1) % hull.len()]);
            let edge = b - a;
            // Counter-clockwise: inside is to the left of every edge.
            let signed = (edge.x * (p.y - a.y) - edge.y * (p.x - a.x)) / edge.norm();
            inside = inside.min(signed);
            if signed < 0.0 {
                // Distance to the edge segment.
                let t = ((p - a).dot(&edge) / edge.norm_squared()).clamp(0.0, 1.0);
                outside = outside.min((p - (a + edge * t)).norm());
            }
        }
        if inside >= 0.0 {
            inside
        } else {
            -outside
        }
    }

    /// Distance of `p` from the polygon: zero inside, else to the nearest boundary point. Unlike
    /// [`Self::margin`] it is defined for a hull of one or two points (a point, a segment).
    pub fn distance(&self, p: &Vector2<f64>) -> f64 {
        match self.vertices.as_slice() {
            [] => f64::INFINITY,
            [a] => (p - a).norm(),
            [a, b] => {
                let edge = b - a;
                let t = ((p - a).dot(&edge) / edge.norm_squared()).clamp(0.0, 1.0);
                (p - (a + edge * t)).norm()
            }
            _ => (-self.margin(p)).max(0.0),
        }
    }

    /// The axis-aligned bounds `(min, max)` of the vertices; `None` for an empty polygon.
    pub fn bounds(&self) -> Option<(Vector2<f64>, Vector2<f64>)> {
        let first = *self.vertices.first()?;
        Some(
            self.vertices
                .iter()
                .fold((first, first), |(lo, hi), v| (lo.inf(v), hi.sup(v))),
        )
    }
}

/// The least-squares plane `z = a + b x + c y` through three or more points, or `None` when
/// they do not fix one (fewer than three, or collinear).
pub fn plane_through(points: &[nalgebra::Vector3<f64>]) -> Option<[f64; 3]> {
    if points.len() < 3 {
        return None;
    }
    let a = nalgebra::DMatrix::from_fn(points.len(), 3, |r, c| [1.0, points[r].x, points[r].y][c]);
    let b = nalgebra::DVector::from_iterator(points.len(), points.iter().map(|p| p.z));
    let normal = a.transpose() * &a;
    let solution = normal.lu().solve(&(a.transpose() * b))?;
    solution
        .iter()
        .all(|v| v.is_finite())
        .then(|| [solution[0], solution[1], solution[2]])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_triangle_margin_is_the_hull_margin_inside_for_either_winding() {
        let ccw = [
            Vector3::new(0.0, 0.0, 0.3),
            Vector3::new(1.0, 0.0, -0.2),
            Vector3::new(0.0, 2.0, 0.0),
        ];
        let cw = [ccw[0], ccw[2], ccw[1]];
        let hull = ConvexPolygon::hull_of(&ccw.map(|c| Vector2::new(c.x, c.y)));
        for (x, y) in [(0.2, 0.2), (0.1, 1.5), (0.45, 0.05), (0.3, 0.6)] {
            let p = Vector3::new(x, y, 5.0);
            let expected = hull.margin(&Vector2::new(x, y));
            assert!(expected > 0.0);
            for corners in [&ccw, &cw] {
                assert!((triangle_margin_m(corners, &p) - expected).abs() < 1e-12);
            }
        }
        // Outside: negative, the distance to the nearest edge's line.
        let outside = triangle_margin_m(&ccw, &Vector3::new(0.5, -0.25, 0.0));
        assert!((outside + 0.25).abs() < 1e-12, "{outside}");
    }

    #[test]
    fn hull_margins_are_distances_to_the_nearest_edge() {
        let square = [
            Vector2::new(0.0, 0.0),
            Vector2::new(1.0, 0.0),
            Vector2::new(1.0, 1.0),
            Vector2::new(0.0, 1.0),
            Vector2::new(0.5, 0.5),
        ];
        assert!((margin_in_hull(&Vector2::new(0.5, 0.5), &square) - 0.5).abs() < 1e-12);
        assert!((margin_in_hull(&Vector2::new(0.2, 0.5), &square) - 0.2).abs() < 1e-12);
        assert!((margin_in_hull(&Vector2::new(1.5, 0.5), &square) + 0.5).abs() < 1e-12);
        // Outside past a corner: the distance to the corner.
        let d = margin_in_hull(&Vector2::new(2.0, 2.0), &square);
        assert!((d + 2f64.sqrt()).abs() < 1e-12, "{d}");
        assert_eq!(
            margin_in_hull(&Vector2::new(0.0, 0.0), &square[..2]),
            f64::NEG_INFINITY
        );
    }

    #[test]
    fn distances_to_hulls_of_one_two_and_four_points() {
        let p = Vector2::new(3.0, 4.0);
        let point = ConvexPolygon::hull_of(&[Vector2::new(0.0, 0.0)]);
        assert!((point.distance(&p) - 5.0).abs() < 1e-12);
        // A segment on the x axis from 0 to 2: (3, 4) is nearest its end (2, 0).
        let segment = ConvexPolygon::hull_of(&[Vector2::new(2.0, 0.0), Vector2::new(0.0, 0.0)]);
        assert!((segment.distance(&p) - 17f64.sqrt()).abs() < 1e-12);
        assert!((segment.distance(&Vector2::new(1.0, -0.5)) - 0.5).abs() < 1e-12);
        let square = ConvexPolygon::hull_of(&[
            Vector2::new(0.0, 0.0),
            Vector2::new(1.0, 0.0),
            Vector2::new(1.0, 1.0),
            Vector2::new(0.0, 1.0),
        ]);
        assert_eq!(square.distance(&Vector2::new(0.3, 0.6)), 0.0);
        assert!((square.distance(&Vector2::new(1.0, 3.0)) - 2.0).abs() < 1e-12);
        assert_eq!(
            square.bounds(),
            Some((Vector2::new(0.0, 0.0), Vector2::new(1.0, 1.0)))
        );
        assert_eq!(ConvexPolygon::hull_of(&[]).bounds(), None);
    }

    #[test]
    fn the_plane_through_feet_is_recovered_and_collinear_feet_give_none() {
        let on = |x: f64, y: f64| nalgebra::Vector3::new(x, y, 0.1 + 0.2 * x - 0.05 * y);
        let plane =
            plane_through(&[on(0.0, 0.0), on(1.0, 0.0), on(0.0, 1.0), on(1.0, 1.0)]).unwrap();
        for (got, want) in plane.iter().zip([0.1, 0.2, -0.05]) {
            assert!((got - want).abs() < 1e-12);
        }
        assert_eq!(
            plane_through(&[on(0.0, 0.0), on(1.0, 0.0), on(2.0, 0.0)]),
            None
        );
    }
}
