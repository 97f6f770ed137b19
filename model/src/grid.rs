//! The one geometry of the stack's square grids (the perception's elevation map, the planner's
//! terrain map, the simulator's height field): where each cell is, which cell holds a point,
//! and the cells of a region (a box, a disc, the neighbourhood of a convex hull), in the manner of
//! grid_map's iterators. Indices run past a grid's ends: what lies off a grid is its layers'
//! concern, not the geometry's.

use nalgebra::Vector2;
use thiserror::Error;

use crate::geometry::ConvexPolygon;

/// A cell's column and row (along x and y).
pub type Cell = (i64, i64);

#[derive(Debug, Clone, Copy, PartialEq, Error)]
#[error("grid of cell {cell_m} m at origin {origin_m:?}: give a positive cell and a finite origin")]
pub struct GridGeometryError {
    pub cell_m: f64,
    pub origin_m: (f64, f64),
}

/// Cell `(i, j)` covers `[x0 + i c, x0 + (i + 1) c) x [y0 + j c, y0 + (j + 1) c)`, `(x0, y0)`
/// the origin (the corner of cell `(0, 0)`) and `c` the cell size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridGeometry {
    origin_m: (f64, f64),
    cell_m: f64,
}

impl GridGeometry {
    pub fn new(origin_m: (f64, f64), cell_m: f64) -> Result<Self, GridGeometryError> {
        if !(cell_m.is_finite() && cell_m > 0.0 && origin_m.0.is_finite() && origin_m.1.is_finite())
        {
            return Err(GridGeometryError { cell_m, origin_m });
        }
        Ok(Self { origin_m, cell_m })
    }

    /// The corner of cell `(0, 0)`.
    pub fn origin_m(&self) -> (f64, f64) {
        self.origin_m
    }

    pub fn cell_m(&self) -> f64 {
        self.cell_m
    }

    /// The cell holding `(x, y)`.
    #[inline]
    pub fn index_of(&self, x: f64, y: f64) -> Cell {
        (
            floor_i64((x - self.origin_m.0) / self.cell_m),
            floor_i64((y - self.origin_m.1) / self.cell_m),
        )
    }

    #[inline]
    pub fn cell_centre_m(&self, (i, j): Cell) -> (f64, f64) {
        (
            self.origin_m.0 + (i as f64 + 0.5) * self.cell_m,
            self.origin_m.1 + (j as f64 + 0.5) * self.cell_m,
        )
    }

    /// Every cell the box `[x0, x1] x [y0, y1]` touches, row by row (rows along y, from the
    /// lowest). A box with a corner that is not finite holds no cell.
    pub fn cells_in_box(&self, (x0, y0): (f64, f64), (x1, y1): (f64, f64)) -> CellBox {
        if !(x0.is_finite() && y0.is_finite() && x1.is_finite() && y1.is_finite()) {
            return CellBox::EMPTY;
        }
        CellBox::spanning(self.index_of(x0, y0), self.index_of(x1, y1))
    }

    /// The cells whose centres lie within `radius_m` of `(x, y)`, and the cell holding it.
    pub fn cells_in_disc(
        &self,
        (x, y): (f64, f64),
        radius_m: f64,
    ) -> impl Iterator<Item = Cell> + '_ {
        let holding = self.index_of(x, y);
        let reach = (radius_m / self.cell_m).ceil() as i64 + 1;
        CellBox::spanning(
            (holding.0 - reach, holding.1 - reach),
            (holding.0 + reach, holding.1 + reach),
        )
        .filter(move |cell| {
            let (cx, cy) = self.cell_centre_m(*cell);
            *cell == holding || (cx - x).powi(2) + (cy - y).powi(2) <= radius_m * radius_m
        })
    }

    /// The cells whose centres lie within `radius_m` of the convex hull `hull` (inside it or
    /// that close to it), and the cells holding its vertices `vertices`.
    pub fn cells_near_hull<'a>(
        &'a self,
        hull: &'a ConvexPolygon,
        vertices: &'a [Vector2<f64>],
        radius_m: f64,
    ) -> impl Iterator<Item = Cell> + 'a {
        let region = match hull.bounds() {
            Some((lo, hi)) => self.cells_in_box(
                (lo.x - radius_m, lo.y - radius_m),
                (hi.x + radius_m, hi.y + radius_m),
            ),
            None => CellBox::EMPTY,
        };
        // The vertices' cells once, not once per cell of the region.
        let holding: Vec<Cell> = vertices.iter().map(|v| self.index_of(v.x, v.y)).collect();
        region.filter(move |cell| {
            let (cx, cy) = self.cell_centre_m(*cell);
            hull.distance(&Vector2::new(cx, cy)) <= radius_m || holding.contains(cell)
        })
    }
}

/// The cells of a rectangle of whole cells, row by row: an iterator.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CellBox {
    first: Cell,
    last: Cell,
    next: Cell,
}

impl CellBox {
    const EMPTY: Self = Self {
        first: (0, 0),
        last: (-1, -1),
        next: (0, 0),
    };

    /// The cells from `first` to `last` (inclusive corners).
    pub fn spanning(first: Cell, last: Cell) -> Self {
        Self {
            first,
            last,
            next: first,
        }
    }

    /// Columns and rows.
    pub fn size(&self) -> (i64, i64) {
        (
            (self.last.0 - self.first.0 + 1).max(0),
            (self.last.1 - self.first.1 + 1).max(0),
        )
    }
}

impl Iterator for CellBox {
    type Item = Cell;

    #[inline]
    fn next(&mut self) -> Option<Cell> {
        let (i, j) = self.next;
        if j > self.last.1 || self.first.0 > self.last.0 {
            return None;
        }
        self.next = if i < self.last.0 {
            (i + 1, j)
        } else {
            (self.first.0, j + 1)
        };
        Some((i, j))
    }

    /// Row by row in two plain loops: what `for_each`, `fold` and the adaptors over them
    /// (`filter`, `map`) run, as fast as the nested loops a caller would write.
    #[inline]
    fn fold<B, F: FnMut(B, Cell) -> B>(self, init: B, mut f: F) -> B {
        let mut acc = init;
        if self.first.0 > self.last.0 {
            return acc;
        }
        let (mut i, mut j) = self.next;
        while j <= self.last.1 {
            while i <= self.last.0 {
                acc = f(acc, (i, j));
                i += 1;
            }
            i = self.first.0;
            j += 1;
        }
        acc
    }
}

/// `v.floor() as i64` without a call into libm (baseline x86-64 has no rounding instruction;
/// the planner's validation looks cells up for every millisecond of a step).
#[inline]
pub fn floor_i64(v: f64) -> i64 {
    // `as` saturates (and takes NaN to 0); so does the step down.
    let t = v as i64;
    if (t as f64) > v {
        t.saturating_sub(1)
    } else {
        t
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid() -> GridGeometry {
        GridGeometry::new((-1.0, 2.0), 0.5).unwrap()
    }

    #[test]
    fn cells_are_addressed_from_the_lower_left_corner() {
        let g = grid();
        assert_eq!(g.index_of(-0.99, 2.01), (0, 0));
        assert_eq!(g.index_of(0.74, 2.7), (3, 1));
        assert_eq!(g.index_of(-1.01, 1.99), (-1, -1));
        assert_eq!(g.cell_centre_m((1, 2)), (-0.25, 3.25));
        assert!(GridGeometry::new((0.0, 0.0), 0.0).is_err());
        assert!(GridGeometry::new((f64::NAN, 0.0), 0.1).is_err());
    }

    #[test]
    fn a_box_holds_every_cell_it_touches_row_by_row() {
        let g = grid();
        let cells: Vec<Cell> = g.cells_in_box((-0.9, 2.1), (-0.4, 2.6)).collect();
        assert_eq!(cells, [(0, 0), (1, 0), (0, 1), (1, 1)]);
        // Internal iteration (fold) visits the same cells in the same order, also part-way.
        let mut region = g.cells_in_box((-0.9, 2.1), (-0.4, 2.6));
        assert_eq!(region.next(), Some((0, 0)));
        let rest = region.fold(Vec::new(), |mut v, c| {
            v.push(c);
            v
        });
        assert_eq!(rest, [(1, 0), (0, 1), (1, 1)]);
        assert_eq!(g.cells_in_box((-0.9, 2.1), (-0.9, 2.1)).count(), 1);
        assert_eq!(g.cells_in_box((0.0, 0.0), (-1.0, 0.0)).count(), 0);
        assert_eq!(g.cells_in_box((f64::NAN, 0.0), (1.0, 1.0)).count(), 0);
        assert_eq!(CellBox::spanning((2, 3), (4, 3)).size(), (3, 1));
    }

    #[test]
    fn a_disc_holds_the_cells_whose_centres_it_covers_and_its_own() {
        let g = GridGeometry::new((0.0, 0.0), 1.0).unwrap();
        // Radius 1 around cell (5, 5)'s centre: the cell and its four edge neighbours.
        let mut cells: Vec<Cell> = g.cells_in_disc((5.5, 5.5), 1.0).collect();
        cells.sort_unstable();
        assert_eq!(cells, [(4, 5), (5, 4), (5, 5), (5, 6), (6, 5)]);
        // A radius too small to reach any centre still holds the point's cell.
        assert_eq!(
            g.cells_in_disc((5.1, 5.1), 0.1).collect::<Vec<_>>(),
            [(5, 5)]
        );
    }

    #[test]
    fn the_cells_near_a_hull_are_its_inside_its_rim_and_its_vertices() {
        let g = GridGeometry::new((0.0, 0.0), 1.0).unwrap();
        let points = [
            Vector2::new(2.0, 2.0),
            Vector2::new(6.0, 2.0),
            Vector2::new(2.0, 6.0),
        ];
        let hull = ConvexPolygon::hull_of(&points);
        let inside: Vec<Cell> = g.cells_near_hull(&hull, &[], 0.0).collect();
        // Centres (i + 0.5, j + 0.5) with i, j >= 2 and i + j + 1 <= 8.
        let expected: Vec<Cell> = (0..10)
            .flat_map(|j| (0..10).map(move |i| (i, j)))
            .filter(|&(i, j)| i >= 2 && j >= 2 && i + j < 8)
            .collect();
        assert_eq!(inside, expected);
        let rim = g.cells_near_hull(&hull, &[], 0.6).count();
        assert!(rim > inside.len());
        // A vertex's cell counts even where the hull's rim does not reach its centre.
        let with_vertices: Vec<Cell> = g.cells_near_hull(&hull, &points, 0.0).collect();
        assert!(with_vertices.contains(&(6, 2)) && !inside.contains(&(6, 2)));
    }

    #[test]
    fn the_fast_floor_is_floor() {
        for v in [-2.5, -2.0, -1e-12, 0.0, 1e-12, 0.999, 1.0, 3.7, -1e15, 1e15] {
            assert_eq!(floor_i64(v), v.floor() as i64, "{v}");
        }
        // Beyond i64 and not finite: saturated, as `as` does, never an overflow.
        for v in [f64::NEG_INFINITY, -1e30, f64::INFINITY, 1e30, f64::NAN] {
            assert_eq!(floor_i64(v), v.floor() as i64, "{v}");
        }
    }
}
