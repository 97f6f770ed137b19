//! The planner's view of the terrain: an axis-aligned grid of heights and variances in the ground
//! frame, NaN where unknown, built from the perception's map message (validated) or, for offline
//! tools and tests, sampled from a true terrain.

use hexapod_model::geometry::ConvexPolygon;
use hexapod_model::messages::{ElevationMap, Invalid, Message};
use hexapod_terrain::HeightField;
use nalgebra::Vector2;
use thiserror::Error;

#[derive(Debug, Clone, PartialEq, Error)]
pub enum MapError {
    #[error("elevation map rejected: {0}")]
    Invalid(#[from] Invalid),
    #[error("elevation map rejected: cell {cell_m} m at origin {origin_m:?}")]
    Geometry { cell_m: f64, origin_m: (f64, f64) },
    #[error("elevation map rejected: frame `{0}`, expected `ground`")]
    Frame(String),
    #[error("elevation map rejected: cells {0} x {1} m are not square")]
    NotSquare(f64, f64),
    #[error("elevation map is not axis-aligned in the ground frame (orientation {0:?})")]
    Rotated([f64; 4]),
    #[error("elevation map has {0} cells, expected whole rows of {1}")]
    Shape(usize, usize),
}

/// A height grid: cell `(col, row)` covers `[x0 + col c, x0 + (col + 1) c) x [y0 + row c, ...)`.
#[derive(Debug, Clone, PartialEq)]
pub struct TerrainMap {
    origin_m: (f64, f64),
    cell_m: f64,
    cols: usize,
    rows: usize,
    heights_m: Vec<f64>,
    variances_m2: Vec<f64>,
}

impl TerrainMap {
    /// A grid from row-major heights and variances (rows along y from the lower-left cell).
    pub fn new(
        origin_m: (f64, f64),
        cell_m: f64,
        cols: usize,
        heights_m: Vec<f64>,
        variances_m2: Vec<f64>,
    ) -> Result<Self, MapError> {
        if cols == 0 || heights_m.len() % cols != 0 || heights_m.len() != variances_m2.len() {
            return Err(MapError::Shape(heights_m.len(), cols));
        }
        if !(cell_m.is_finite() && cell_m > 0.0 && origin_m.0.is_finite() && origin_m.1.is_finite())
        {
            return Err(MapError::Geometry { cell_m, origin_m });
        }
        // Infinite heights are not measurements: treat them as unknown.
        let clean = |v: Vec<f64>| -> Vec<f64> {
            v.into_iter()
                .map(|h| if h.is_finite() { h } else { f64::NAN })
                .collect()
        };
        Ok(Self {
            origin_m,
            cell_m,
            cols,
            rows: heights_m.len() / cols,
            heights_m: clean(heights_m),
            variances_m2: clean(variances_m2),
        })
    }

    /// The perception's map message, validated; it must be axis-aligned in the ground frame.
    pub fn from_message(map: &ElevationMap) -> Result<Self, MapError> {
        map.validate()?;
        let grid = &map.0;
        if grid.frame_id != "ground" {
            return Err(MapError::Frame(grid.frame_id.clone()));
        }
        let q = &grid.pose.orientation;
        if (q.w.abs() - 1.0).abs() > 1e-9 {
            return Err(MapError::Rotated([q.x, q.y, q.z, q.w]));
        }
        if (grid.cell_size.x - grid.cell_size.y).abs() > 1e-12 {
            return Err(MapError::NotSquare(grid.cell_size.x, grid.cell_size.y));
        }
        let offset = |name: &str| {
            grid.fields
                .iter()
                .find(|f| f.name == name)
                .map(|f| f.offset as usize)
                .expect("validated layers")
        };
        let (h_at, v_at) = (offset("height"), offset("variance"));
        let stride = grid.cell_stride as usize;
        let read = |cell: &[u8], at: usize| {
            f64::from(f32::from_le_bytes(
                cell[at..at + 4].try_into().expect("four bytes"),
            ))
        };
        let (mut heights, mut variances) = (Vec::new(), Vec::new());
        for cell in grid.data.0.chunks_exact(stride) {
            heights.push(read(cell, h_at));
            variances.push(read(cell, v_at));
        }
        Self::new(
            (grid.pose.position.x, grid.pose.position.y),
            grid.cell_size.x,
            grid.column_count as usize,
            heights,
            variances,
        )
    }

    /// The true terrain sampled at cell centres (variance zero) over the square of side
    /// `size_m` centred on `(x, y)`; cells off the terrain are unknown.
    pub fn from_height_field(
        terrain: &HeightField,
        centre_m: (f64, f64),
        size_m: f64,
        cell_m: f64,
    ) -> Result<Self, MapError> {
        let n = (size_m / cell_m).ceil().max(1.0) as usize;
        let origin = (
            ((centre_m.0 - size_m / 2.0) / cell_m).floor() * cell_m,
            ((centre_m.1 - size_m / 2.0) / cell_m).floor() * cell_m,
        );
        let mut heights = Vec::with_capacity(n * n);
        for row in 0..n {
            for col in 0..n {
                let x = origin.0 + (col as f64 + 0.5) * cell_m;
                let y = origin.1 + (row as f64 + 0.5) * cell_m;
                heights.push(terrain.height_at(x, y).unwrap_or(f64::NAN));
            }
        }
        let variances = heights
            .iter()
            .map(|h| if h.is_nan() { f64::NAN } else { 0.0 })
            .collect();
        Self::new(origin, cell_m, n, heights, variances)
    }

    /// As a `hexapod.ElevationMap` message (the layout the perception publishes).
    pub fn to_message(&self, stamp_ns: u64, seq: u64) -> ElevationMap {
        use hexapod_model::messages::{
            pack_f32, Grid, PackedElementField, Pose, Time, Vector2Msg, Vector3Msg,
        };
        ElevationMap(Grid {
            timestamp: Time::from_nanos(stamp_ns),
            seq,
            frame_id: "ground".into(),
            pose: Pose {
                position: Vector3Msg {
                    x: self.origin_m.0,
                    y: self.origin_m.1,
                    z: 0.0,
                },
                ..Pose::identity()
            },
            column_count: self.cols as u32,
            cell_size: Vector2Msg {
                x: self.cell_m,
                y: self.cell_m,
            },
            row_stride: self.cols as u32 * 8,
            cell_stride: 8,
            fields: PackedElementField::float32_fields(&["height", "variance"]),
            data: pack_f32(
                self.heights_m
                    .iter()
                    .zip(&self.variances_m2)
                    .flat_map(|(h, v)| [*h as f32, *v as f32]),
            ),
        })
    }

    pub fn cell_m(&self) -> f64 {
        self.cell_m
    }

    pub fn cols(&self) -> usize {
        self.cols
    }

    pub fn rows(&self) -> usize {
        self.rows
    }

    pub fn origin_m(&self) -> (f64, f64) {
        self.origin_m
    }

    /// The cell holding `(x, y)` (possibly off the grid).
    #[inline]
    pub fn index_of(&self, x: f64, y: f64) -> (i64, i64) {
        (
            floor_i64((x - self.origin_m.0) / self.cell_m),
            floor_i64((y - self.origin_m.1) / self.cell_m),
        )
    }

    pub fn cell_centre_m(&self, col: i64, row: i64) -> (f64, f64) {
        (
            self.origin_m.0 + (col as f64 + 0.5) * self.cell_m,
            self.origin_m.1 + (row as f64 + 0.5) * self.cell_m,
        )
    }

    #[inline]
    fn slot(&self, col: i64, row: i64) -> Option<usize> {
        (col >= 0 && row >= 0 && (col as usize) < self.cols && (row as usize) < self.rows)
            .then(|| row as usize * self.cols + col as usize)
    }

    /// Height of a cell; `None` off the grid or unknown.
    #[inline]
    pub fn height(&self, col: i64, row: i64) -> Option<f64> {
        let h = self.heights_m[self.slot(col, row)?];
        (!h.is_nan()).then_some(h)
    }

    /// Variance of a cell; `None` off the grid or unknown.
    pub fn variance(&self, col: i64, row: i64) -> Option<f64> {
        let s = self.slot(col, row)?;
        (!self.heights_m[s].is_nan()).then_some(self.variances_m2[s])
    }

    /// Height of the cell holding `(x, y)`.
    #[inline]
    pub fn height_at(&self, x: f64, y: f64) -> Option<f64> {
        let (c, r) = self.index_of(x, y);
        self.height(c, r)
    }

    /// Highest cell holding any point of the box `[x0, x1] x [y0, y1]` (the cells
    /// [`Self::height_at`] reads there). `Err` with the first unknown cell's centre, or with the
    /// box's corner when it is not finite or spans more than `max_cells` cells a side.
    pub fn max_height_in_box(
        &self,
        x0: f64,
        y0: f64,
        x1: f64,
        y1: f64,
        max_cells: i64,
    ) -> Result<f64, (f64, f64)> {
        if !(x0.is_finite() && y0.is_finite() && x1.is_finite() && y1.is_finite()) {
            return Err((x0, y0));
        }
        let (c0, r0) = self.index_of(x0, y0);
        let (c1, r1) = self.index_of(x1, y1);
        if c1 - c0 >= max_cells || r1 - r0 >= max_cells {
            return Err((x0, y0));
        }
        let mut best = f64::NEG_INFINITY;
        for row in r0..=r1 {
            for col in c0..=c1 {
                match self.height(col, row) {
                    Some(h) => best = best.max(h),
                    None => return Err(self.cell_centre_m(col, row)),
                }
            }
        }
        Ok(best)
    }

    /// Highest cell whose centre lies within `radius_m` of the convex hull of `points` (the
    /// cells holding the points always count). `Err` with the first unknown cell's centre if any
    /// cell there is unknown.
    pub fn max_height_near_hull(
        &self,
        points: &[Vector2<f64>],
        radius_m: f64,
    ) -> Result<f64, (f64, f64)> {
        let hull = ConvexPolygon::hull_of(points);
        let Some((lo, hi)) = hull.bounds() else {
            return Ok(f64::NEG_INFINITY);
        };
        let (c0, r0) = self.index_of(lo.x - radius_m, lo.y - radius_m);
        let (c1, r1) = self.index_of(hi.x + radius_m, hi.y + radius_m);
        let holding: Vec<(i64, i64)> = points.iter().map(|p| self.index_of(p.x, p.y)).collect();
        let mut best = f64::NEG_INFINITY;
        for row in r0..=r1 {
            for col in c0..=c1 {
                let (cx, cy) = self.cell_centre_m(col, row);
                let near = hull.distance(&Vector2::new(cx, cy)) <= radius_m;
                if !(near || holding.contains(&(col, row))) {
                    continue;
                }
                match self.height(col, row) {
                    Some(h) => best = best.max(h),
                    None => return Err((cx, cy)),
                }
            }
        }
        Ok(best)
    }

    /// Highest cell whose centre lies within `radius_m` of `(x, y)` (the cell holding the point
    /// always counts). `Err` with the first unknown cell's centre if any cell there is unknown.
    pub fn max_height_in_disc(&self, x: f64, y: f64, radius_m: f64) -> Result<f64, (f64, f64)> {
        let (c0, r0) = self.index_of(x, y);
        let reach = (radius_m / self.cell_m).ceil() as i64 + 1;
        let mut best = f64::NEG_INFINITY;
        for row in r0 - reach..=r0 + reach {
            for col in c0 - reach..=c0 + reach {
                let (cx, cy) = self.cell_centre_m(col, row);
                let inside = (cx - x).powi(2) + (cy - y).powi(2) <= radius_m * radius_m;
                if !(inside || (col, row) == (c0, r0)) {
                    continue;
                }
                match self.height(col, row) {
                    Some(h) => best = best.max(h),
                    None => return Err((cx, cy)),
                }
            }
        }
        Ok(best)
    }
}

/// `v.floor() as i64` without a call into libm (baseline x86-64 has no rounding instruction;
/// the validation looks cells up for every millisecond of a step).
#[inline]
fn floor_i64(v: f64) -> i64 {
    let t = v as i64;
    if (t as f64) > v {
        t - 1
    } else {
        t
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cells_are_addressed_from_the_lower_left_corner() {
        let heights = (0..12).map(f64::from).collect();
        let map = TerrainMap::new((-1.0, 2.0), 0.5, 4, heights, vec![0.0; 12]).unwrap();
        assert_eq!(map.rows(), 3);
        assert_eq!(map.index_of(-0.99, 2.01), (0, 0));
        assert_eq!(map.height_at(0.74, 2.7), Some(7.0)); // col 3, row 1
        assert_eq!(map.height_at(1.01, 2.0), None);
        assert_eq!(map.cell_centre_m(1, 2), (-0.25, 3.25));
        // The disc of radius 0.5 around cell (1, 1)'s centre holds (1, 1) and its 4 neighbours.
        assert_eq!(map.max_height_in_disc(-0.25, 2.75, 0.5), Ok(9.0));
    }

    #[test]
    fn the_box_query_takes_every_cell_the_box_touches_and_refuses_what_it_cannot_bound() {
        // A 10 x 10 grid of 0.1 m cells: height 1 everywhere but 5 m at cell (7, 2) and unknown
        // at (2, 8).
        let mut heights = vec![1.0; 100];
        heights[2 * 10 + 7] = 5.0;
        heights[8 * 10 + 2] = f64::NAN;
        let map = TerrainMap::new((0.0, 0.0), 0.1, 10, heights, vec![0.0; 100]).unwrap();
        // Columns 5-6 of rows 1-3 stop short of the spike; a box reaching 0.701 touches it.
        assert_eq!(map.max_height_in_box(0.5, 0.15, 0.699, 0.35, 16), Ok(1.0));
        assert_eq!(map.max_height_in_box(0.5, 0.15, 0.701, 0.35, 16), Ok(5.0));
        // A point box is its own cell.
        assert_eq!(map.max_height_in_box(0.75, 0.25, 0.75, 0.25, 16), Ok(5.0));
        // The unknown cell, off the grid, too many cells, not finite: refused.
        let (x, y) = map.max_height_in_box(0.2, 0.8, 0.3, 0.9, 16).unwrap_err();
        assert!(
            (x - 0.25).abs() < 1e-9 && (y - 0.85).abs() < 1e-9,
            "({x}, {y})"
        );
        assert!(map.max_height_in_box(0.95, 0.5, 1.05, 0.6, 16).is_err());
        assert!(map.max_height_in_box(0.0, 0.0, 0.45, 0.1, 4).is_err());
        assert!(map.max_height_in_box(0.0, 0.0, 0.35, 0.1, 4).is_ok());
        assert!(map.max_height_in_box(f64::NAN, 0.0, 0.1, 0.1, 16).is_err());
    }

    #[test]
    fn the_hull_query_takes_the_cells_near_the_hull_and_no_others() {
        // A 10 x 10 grid of 0.1 m cells: height 1 everywhere but a 5 m spike at cell (7, 2) and
        // an unknown cell at (2, 8).
        let mut heights = vec![1.0; 100];
        heights[2 * 10 + 7] = 5.0;
        heights[8 * 10 + 2] = f64::NAN;
        let map = TerrainMap::new((0.0, 0.0), 0.1, 10, heights, vec![0.0; 100]).unwrap();
        // The segment from (0.25, 0.25) to (0.55, 0.25). The spike's centre (0.75, 0.25) is 0.2 m
        // from its end, and within 0.21 m no cell off the grid is reached.
        let segment = [Vector2::new(0.25, 0.25), Vector2::new(0.55, 0.25)];
        assert_eq!(map.max_height_near_hull(&segment, 0.15), Ok(1.0));
        assert_eq!(map.max_height_near_hull(&segment, 0.21), Ok(5.0));
        // A triangle reaching up to (0.25, 0.85): the unknown cell's centre is inside.
        let triangle = [
            Vector2::new(0.05, 0.05),
            Vector2::new(0.45, 0.05),
            Vector2::new(0.25, 0.85),
        ];
        let (x, y) = map.max_height_near_hull(&triangle, 0.0).unwrap_err();
        assert!(
            (x - 0.25).abs() < 1e-9 && (y - 0.85).abs() < 1e-9,
            "({x}, {y})"
        );
        // A point off the grid: its own cell counts and is unknown.
        assert_eq!(
            map.max_height_near_hull(&[Vector2::new(1.05, 0.05)], 0.0),
            Err((1.05, 0.05))
        );
    }

    #[test]
    fn the_message_round_trips() {
        let heights = vec![0.25, f64::NAN, -1.5, 2.0, 0.0, 1.0];
        let map = TerrainMap::new((-1.0, 2.0), 0.5, 3, heights, vec![1e-4; 6]).unwrap();
        let back = TerrainMap::from_message(&map.to_message(7, 1)).unwrap();
        assert_eq!(back.origin_m(), (-1.0, 2.0));
        assert_eq!((back.cols(), back.rows()), (3, 2));
        for (c, r) in [(0, 0), (1, 0), (2, 0), (0, 1), (2, 1)] {
            assert_eq!(back.height(c, r), map.height(c, r));
        }
        assert!((back.variance(0, 0).unwrap() - 1e-4).abs() < 1e-9);
    }

    #[test]
    fn the_fast_floor_is_floor() {
        for v in [-2.5, -2.0, -1e-12, 0.0, 1e-12, 0.999, 1.0, 3.7, -1e15, 1e15] {
            assert_eq!(floor_i64(v), v.floor() as i64, "{v}");
        }
    }

    #[test]
    fn unknown_and_infinite_cells_are_unknown() {
        let heights = vec![0.0, f64::NAN, f64::INFINITY, 1.0];
        let map = TerrainMap::new((0.0, 0.0), 1.0, 2, heights, vec![0.0; 4]).unwrap();
        assert_eq!(map.height(1, 0), None);
        assert_eq!(map.height(0, 1), None);
        assert_eq!(map.variance(1, 1), Some(0.0));
        // Off the grid counts as unknown: the first cell met is below row 0.
        assert_eq!(map.max_height_in_disc(0.5, 0.5, 1.0), Err((0.5, -0.5)));
        assert_eq!(map.max_height_in_disc(1.5, 1.5, 0.4), Ok(1.0));
        assert!(TerrainMap::new((0.0, 0.0), 1.0, 3, vec![0.0; 4], vec![0.0; 4]).is_err());
    }
}
