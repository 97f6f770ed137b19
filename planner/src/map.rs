//! The planner's view of the terrain: an axis-aligned grid of heights and variances in the ground
//! frame, NaN where unknown, built from the perception's map message (validated) or, for offline
//! tools and tests, sampled from a true terrain.

use hexapod_model::geometry::ConvexPolygon;
use hexapod_model::grid::{Cell, CellBox, GridGeometry};
use hexapod_model::messages::{ElevationMap, Grid, Header, Invalid, Message, Time, GROUND_FRAME};
use hexapod_terrain::HeightField;
use nalgebra::{Vector2, Vector3};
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
    #[error("elevation map rejected: no float32 `height` and `variance` layers")]
    Layers,
    #[error("elevation map has {0} cells, expected whole rows of {1}")]
    Shape(usize, usize),
}

/// What [`TerrainMap::lower_cells_under_balls`] did.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct BallCarving {
    /// Cells lowered, and the most any was.
    pub lowered: usize,
    pub deepest_m: f64,
    /// Cells mapped too far into the ball to be lowered, and the furthest.
    pub left: usize,
    pub deepest_left_m: f64,
}

/// A height grid: cell `(col, row)` covers `[x0 + col c, x0 + (col + 1) c) x [y0 + row c, ...)`
/// (the stack's one [`GridGeometry`]); `cols` x `rows` cells of it are known or unknown, the
/// rest off the grid.
#[derive(Debug, Clone, PartialEq)]
pub struct TerrainMap {
    geometry: GridGeometry,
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
        let geometry = GridGeometry::new(origin_m, cell_m)
            .map_err(|_| MapError::Geometry { cell_m, origin_m })?;
        // Infinite heights are not measurements: treat them as unknown.
        let clean = |v: Vec<f64>| -> Vec<f64> {
            v.into_iter()
                .map(|h| if h.is_finite() { h } else { f64::NAN })
                .collect()
        };
        Ok(Self {
            geometry,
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
        if grid.header.frame_id != GROUND_FRAME {
            return Err(MapError::Frame(grid.header.frame_id.clone()));
        }
        let q = &grid.pose.orientation;
        if (q.w.abs() - 1.0).abs() > 1e-9 {
            return Err(MapError::Rotated([q.x, q.y, q.z, q.w]));
        }
        if (grid.cell_size.x - grid.cell_size.y).abs() > 1e-12 {
            return Err(MapError::NotSquare(grid.cell_size.x, grid.cell_size.y));
        }
        let cells = grid.cells(["height", "variance"]).ok_or(MapError::Layers)?;
        Self::from_cells(
            grid.origin_m(),
            grid.cell_size.x,
            grid.column_count as usize,
            cells.map(|[h, v]| (h, v)),
        )
    }

    /// A map from `(height, variance)` cells, row by row (the perception's window in process,
    /// without packing it into a message).
    pub fn from_cells(
        origin_m: (f64, f64),
        cell_m: f64,
        cols: usize,
        cells: impl IntoIterator<Item = (f32, f32)>,
    ) -> Result<Self, MapError> {
        let (heights, variances) = cells
            .into_iter()
            .map(|(h, v)| (f64::from(h), f64::from(v)))
            .unzip();
        Self::new(origin_m, cell_m, cols, heights, variances)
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
        let geometry = GridGeometry::new(origin, cell_m).map_err(|_| MapError::Geometry {
            cell_m,
            origin_m: origin,
        })?;
        let heights = CellBox::spanning((0, 0), (n as i64 - 1, n as i64 - 1))
            .map(|cell| {
                let (x, y) = geometry.cell_centre_m(cell);
                terrain.height_at(x, y).unwrap_or(f64::NAN)
            })
            .collect::<Vec<_>>();
        let variances = heights
            .iter()
            .map(|h| if h.is_nan() { f64::NAN } else { 0.0 })
            .collect();
        Self::new(origin, cell_m, n, heights, variances)
    }

    /// As an elevation map message (the one the perception publishes).
    pub fn to_message(&self, stamp_ns: u64, seq: u64) -> ElevationMap {
        ElevationMap(Grid::pack(
            Header::new(Time::from_nanos(stamp_ns), seq, GROUND_FRAME),
            self.origin_m(),
            self.cell_m(),
            self.cols as u32,
            ["height", "variance"],
            self.heights_m
                .iter()
                .zip(&self.variances_m2)
                .map(|(h, v)| [*h as f32, *v as f32]),
        ))
    }

    pub fn geometry(&self) -> &GridGeometry {
        &self.geometry
    }

    pub fn cell_m(&self) -> f64 {
        self.geometry.cell_m()
    }

    pub fn cols(&self) -> usize {
        self.cols
    }

    pub fn rows(&self) -> usize {
        self.rows
    }

    pub fn origin_m(&self) -> (f64, f64) {
        self.geometry.origin_m()
    }

    /// The cell holding `(x, y)` (possibly off the grid).
    #[inline]
    pub fn index_of(&self, x: f64, y: f64) -> (i64, i64) {
        self.geometry.index_of(x, y)
    }

    pub fn cell_centre_m(&self, col: i64, row: i64) -> (f64, f64) {
        self.geometry.cell_centre_m((col, row))
    }

    #[inline]
    fn slot(&self, col: i64, row: i64) -> Option<usize> {
        (col >= 0 && row >= 0 && (col as usize) < self.cols && (row as usize) < self.rows)
            .then(|| row as usize * self.cols + col as usize)
    }

    /// Lowers the cells under balls of the robot to the balls' undersides where they are
    /// mapped higher, by at most `max_lowering_m`. Under a ball, the cell holding its centre
    /// is held `radius_m` below the centre, every other cell whose centre lies within
    /// `radius_m` of it across the ground the ball's surface above that centre. The robot is
    /// there, so the ground, a height over each point, is below it. A cell mapped further into
    /// the balls than `max_lowering_m` is left as it is: that is not the map's error but ground
    /// the robot cannot be in. Unknown cells stay unknown.
    pub fn lower_cells_under_balls(
        &mut self,
        centres_m: impl IntoIterator<Item = Vector3<f64>>,
        radius_m: f64,
        max_lowering_m: f64,
    ) -> BallCarving {
        // Each cell's lowest underside over all the balls, then each cell once.
        let mut undersides: std::collections::BTreeMap<usize, f64> = Default::default();
        for centre in centres_m {
            let holding = self.index_of(centre.x, centre.y);
            for (col, row) in self.geometry.cells_in_disc((centre.x, centre.y), radius_m) {
                let underside = if (col, row) == holding {
                    centre.z - radius_m
                } else {
                    let (cx, cy) = self.cell_centre_m(col, row);
                    let across2 = (cx - centre.x).powi(2) + (cy - centre.y).powi(2);
                    centre.z - (radius_m * radius_m - across2).max(0.0).sqrt()
                };
                if let Some(i) = self.slot(col, row) {
                    let lowest = undersides.entry(i).or_insert(underside);
                    *lowest = lowest.min(underside);
                }
            }
        }
        let mut carving = BallCarving::default();
        for (i, underside) in undersides {
            let into_m = self.heights_m[i] - underside;
            if into_m > max_lowering_m {
                carving.left += 1;
                carving.deepest_left_m = carving.deepest_left_m.max(into_m);
            } else if into_m > 0.0 {
                carving.lowered += 1;
                carving.deepest_m = carving.deepest_m.max(into_m);
                self.heights_m[i] = underside;
            }
        }
        carving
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
        let region = self.geometry.cells_in_box((x0, y0), (x1, y1));
        let (cols, rows) = region.size();
        if cols > max_cells || rows > max_cells {
            return Err((x0, y0));
        }
        self.max_height_of(region)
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
        self.max_height_of(self.geometry.cells_near_hull(&hull, points, radius_m))
    }

    /// The highest known cell within `radius_m` of `(x, y)`; `None` when none is known.
    pub fn max_known_height_in_disc(&self, x: f64, y: f64, radius_m: f64) -> Option<f64> {
        self.max_known_height_of(self.geometry.cells_in_disc((x, y), radius_m))
    }

    fn max_known_height_of(&self, cells: impl Iterator<Item = Cell>) -> Option<f64> {
        let best = cells
            .filter_map(|cell| self.height(cell.0, cell.1))
            .fold(f64::NEG_INFINITY, f64::max);
        best.is_finite().then_some(best)
    }

    /// Highest cell whose centre lies within `radius_m` of `(x, y)` (the cell holding the point
    /// always counts). `Err` with the first unknown cell's centre if any cell there is unknown.
    pub fn max_height_in_disc(&self, x: f64, y: f64, radius_m: f64) -> Result<f64, (f64, f64)> {
        self.max_height_of(self.geometry.cells_in_disc((x, y), radius_m))
    }

    /// Highest of `cells` (minus infinity for none), or the first unknown one's centre. A fold,
    /// so that the regions run as plain loops; an unknown cell is rare, so the rest is scanned.
    #[inline]
    fn max_height_of(&self, cells: impl Iterator<Item = Cell>) -> Result<f64, (f64, f64)> {
        let (best, unknown) =
            cells.fold((f64::NEG_INFINITY, None), |(best, unknown), cell| {
                match (unknown, self.height(cell.0, cell.1)) {
                    (None, Some(h)) => (best.max(h), None),
                    (None, None) => (best, Some(cell)),
                    (first, _) => (best, first),
                }
            });
        match unknown {
            Some((col, row)) => Err(self.cell_centre_m(col, row)),
            None => Ok(best),
        }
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
    fn a_ball_lowers_the_cells_under_it_to_its_underside_and_no_others() {
        // 0.1 m cells at 1 m, cell (3, 3) unknown, cell (4, 2) at 0.5 m; a ball of radius
        // 0.15 m centred at 1.1 m over cell (2, 2)'s centre (0.25, 0.25), 0.02 m off it in x.
        let mut heights = vec![1.0; 100];
        heights[3 * 10 + 3] = f64::NAN;
        heights[2 * 10 + 4] = 0.5;
        let mut map = TerrainMap::new((0.0, 0.0), 0.1, 10, heights, vec![0.0; 100]).unwrap();
        let ball = Vector3::new(0.27, 0.25, 1.1);
        let carving = map.lower_cells_under_balls([ball], 0.15, 0.06);
        // The cell holding the centre: 0.15 below it.
        assert!((map.height(2, 2).unwrap() - 0.95).abs() < 1e-12);
        // (1, 2), 0.12 across: 1.1 - sqrt(0.15^2 - 0.12^2) = 1.1 - 0.09 = 1.01, so not lowered.
        assert_eq!(map.height(1, 2), Some(1.0));
        // (3, 2), 0.08 across: 1.1 - sqrt(0.0225 - 0.0064) = 0.97311...
        let expected = 1.1 - (0.0225f64 - 0.0064).sqrt();
        assert!((map.height(3, 2).unwrap() - expected).abs() < 1e-12);
        // (2, 1) and (2, 3), 0.02 and 0.1 across: 0.9513 and 0.9882 below 1 m.
        let at = |dx: f64, dy: f64| 1.1 - (0.0225f64 - dx * dx - dy * dy).sqrt();
        assert!((map.height(2, 1).unwrap() - at(0.02, 0.1)).abs() < 1e-12);
        assert!((map.height(2, 3).unwrap() - at(0.02, 0.1)).abs() < 1e-12);
        // (3, 3), 0.08 and 0.1 across, is unknown and stays so; (4, 2), 0.18 across, is off
        // the ball; under (3, 1), as far across as (3, 3), the ball's underside is above 1 m:
        // 1.1 - sqrt(0.0225 - 0.0164) = 1.0219.
        assert_eq!(map.height(3, 3), None);
        assert_eq!(map.height(4, 2), Some(0.5));
        assert_eq!(map.height(3, 1), Some(1.0));
        // (2, 2), (3, 2), (2, 1), (2, 3): four cells, (2, 2) the deepest by 0.05.
        assert_eq!((carving.lowered, carving.left), (4, 0));
        assert!((carving.deepest_m - 0.05).abs() < 1e-12);
        // Carved already: nothing more.
        let again = map.clone();
        assert_eq!(
            map.lower_cells_under_balls([ball], 0.15, 0.06),
            BallCarving::default()
        );
        assert_eq!(format!("{map:?}"), format!("{again:?}")); // NaN is not equal to itself
    }

    #[test]
    fn a_cell_mapped_deeper_into_the_ball_than_the_map_errs_is_left_as_it_is() {
        // 2 cm cells at 1 m; a ball of radius 0.1 m centred 1.06 m over cell (7, 7)'s centre:
        // 4 cm into it there, 3.8 cm at the next cells in x and y (2 cm across), less further
        // out. Allowed 3.9 cm, every cell under it but the centre's is lowered to its surface.
        let mut map =
            TerrainMap::new((0.0, 0.0), 0.02, 15, vec![1.0; 225], vec![0.0; 225]).unwrap();
        let (cx, cy) = map.cell_centre_m(7, 7);
        let carving = map.lower_cells_under_balls([Vector3::new(cx, cy, 1.06)], 0.1, 0.039);
        assert_eq!(map.height(7, 7), Some(1.0));
        let mut lowered = 0;
        for col in 0..15i64 {
            for row in 0..15i64 {
                let across2 = (0.02 * (col - 7) as f64).powi(2) + (0.02 * (row - 7) as f64).powi(2);
                let surface = 1.06 - (0.01 - across2).max(0.0).sqrt();
                let h = map.height(col, row).unwrap();
                if (col, row) != (7, 7) && across2 <= 0.01 + 1e-12 && surface < 1.0 {
                    assert!((h - surface).abs() < 1e-12, "({col}, {row}): {h}");
                    lowered += 1;
                } else {
                    assert_eq!(h, 1.0, "({col}, {row})");
                }
            }
        }
        assert!(lowered >= 8, "{lowered}");
        assert_eq!((carving.lowered, carving.left), (lowered, 1));
        assert!((carving.deepest_left_m - 0.04).abs() < 1e-12);
        // The deepest lowered: the next cells in x and y, 1 m less 1.06 m less 0.0980 m.
        assert!((carving.deepest_m - ((0.0096f64).sqrt() - 0.06)).abs() < 1e-12);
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
