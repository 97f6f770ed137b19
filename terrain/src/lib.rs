//! Terrain models shared by the simulator, the tests and the command line.
//!
//! Convention: x forward, y left, z up, metres. A [`HeightField`] holds one height per cell
//! centre; heights between centres are bilinear, and rays are cast exactly against that bilinear
//! surface. Cells without data are NaN and have no surface.

mod asc;
mod generate;
mod raycast;
pub mod suite;

pub use asc::{AscError, AscLimits, DEFAULT_MAX_CELLS};
pub use generate::{Generator, GeneratorParams};

use thiserror::Error;

/// Why a height field could not be built.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum TerrainError {
    #[error("generator parameter `{name}`: {reason}")]
    BadParameter { name: &'static str, reason: String },
    #[error("a terrain needs at least 2 x 2 cells, got {cols} x {rows}")]
    TooSmall { cols: usize, rows: usize },
    #[error("cell size must be positive and finite, got {0}")]
    BadCellSize(f64),
    #[error("{cols} x {rows} cells need {expected} heights, got {got}")]
    WrongLength {
        cols: usize,
        rows: usize,
        expected: usize,
        got: usize,
    },
    #[error("origin ({0}, {1}) is not finite")]
    BadOrigin(f64, f64),
    #[error("height {value} at column {col}, row {row} is infinite")]
    InfiniteHeight { col: usize, row: usize, value: f64 },
}

/// A regular grid of heights at cell centres. Row 0 is the southmost row (smallest y).
#[derive(Debug, Clone, PartialEq)]
pub struct HeightField {
    x0_m: f64,
    y0_m: f64,
    cell_m: f64,
    cols: usize,
    rows: usize,
    heights_m: Vec<f64>,
    /// Highest known height (NEG_INFINITY without data), for ray culling.
    max_height_m: f64,
    /// Highest known corner of each block of [`raycast::BLOCK`] x [`raycast::BLOCK`] patches
    /// (row-major from the south; NEG_INFINITY without data): a ray above a block's highest
    /// corner skips the block.
    block_max_m: Vec<f64>,
}

impl HeightField {
    /// `x0_m, y0_m`: centre of cell (column 0, row 0). `heights_m` row-major from the south row;
    /// NaN marks a cell without data.
    pub fn new(
        x0_m: f64,
        y0_m: f64,
        cell_m: f64,
        cols: usize,
        rows: usize,
        heights_m: Vec<f64>,
    ) -> Result<Self, TerrainError> {
        if cols < 2 || rows < 2 {
            return Err(TerrainError::TooSmall { cols, rows });
        }
        if !(cell_m.is_finite() && cell_m > 0.0) {
            return Err(TerrainError::BadCellSize(cell_m));
        }
        if !(x0_m.is_finite() && y0_m.is_finite()) {
            return Err(TerrainError::BadOrigin(x0_m, y0_m));
        }
        if heights_m.len() != cols * rows {
            return Err(TerrainError::WrongLength {
                cols,
                rows,
                expected: cols * rows,
                got: heights_m.len(),
            });
        }
        if let Some(i) = heights_m.iter().position(|h| h.is_infinite()) {
            return Err(TerrainError::InfiniteHeight {
                col: i % cols,
                row: i / cols,
                value: heights_m[i],
            });
        }
        let max_height_m = heights_m
            .iter()
            .filter(|h| !h.is_nan())
            .fold(f64::NEG_INFINITY, |a, &b| a.max(b));
        let block_max_m = raycast::block_maxima(cols, rows, &heights_m);
        Ok(Self {
            x0_m,
            y0_m,
            cell_m,
            cols,
            rows,
            heights_m,
            max_height_m,
            block_max_m,
        })
    }

    /// A field sampled from `height(x, y)` at every cell centre.
    pub fn from_fn(
        x0_m: f64,
        y0_m: f64,
        cell_m: f64,
        cols: usize,
        rows: usize,
        height: impl Fn(f64, f64) -> f64,
    ) -> Result<Self, TerrainError> {
        let mut heights = Vec::with_capacity(cols * rows);
        for r in 0..rows {
            for c in 0..cols {
                heights.push(height(x0_m + c as f64 * cell_m, y0_m + r as f64 * cell_m));
            }
        }
        Self::new(x0_m, y0_m, cell_m, cols, rows, heights)
    }

    pub fn cols(&self) -> usize {
        self.cols
    }

    pub fn rows(&self) -> usize {
        self.rows
    }

    pub fn cell_m(&self) -> f64 {
        self.cell_m
    }

    /// Centre of cell (0, 0).
    pub fn origin_m(&self) -> (f64, f64) {
        (self.x0_m, self.y0_m)
    }

    /// `(x_min, x_max, y_min, y_max)` of the cell centres: where heights are defined.
    pub fn extent_m(&self) -> (f64, f64, f64, f64) {
        (
            self.x0_m,
            self.x0_m + (self.cols - 1) as f64 * self.cell_m,
            self.y0_m,
            self.y0_m + (self.rows - 1) as f64 * self.cell_m,
        )
    }

    /// Height of one cell centre (NaN without data).
    pub fn cell_height_m(&self, col: usize, row: usize) -> f64 {
        self.heights_m[row * self.cols + col]
    }

    pub fn heights_m(&self) -> &[f64] {
        &self.heights_m
    }

    /// `(min, max)` of the known heights, or `None` when no cell has data.
    pub fn height_range_m(&self) -> Option<(f64, f64)> {
        self.heights_m
            .iter()
            .filter(|h| !h.is_nan())
            .fold(None, |acc, &h| match acc {
                None => Some((h, h)),
                Some((lo, hi)) => Some((lo.min(h), hi.max(h))),
            })
    }

    /// Grid coordinates `(u, v)` of a point, in cells from the centre of cell (0, 0).
    fn grid_coords(&self, x: f64, y: f64) -> (f64, f64) {
        ((x - self.x0_m) / self.cell_m, (y - self.y0_m) / self.cell_m)
    }

    /// The bilinear patch `(col, row)` holding grid coordinates `(u, v)` and the corner heights
    /// `[h00, h10, h01, h11]`, or `None` outside the grid.
    fn patch(&self, u: f64, v: f64) -> Option<(usize, usize)> {
        let (max_u, max_v) = ((self.cols - 1) as f64, (self.rows - 1) as f64);
        if !(u >= 0.0 && v >= 0.0 && u <= max_u && v <= max_v) {
            return None;
        }
        let c = (u.floor() as usize).min(self.cols - 2);
        let r = (v.floor() as usize).min(self.rows - 2);
        Some((c, r))
    }

    fn corners(&self, c: usize, r: usize) -> [f64; 4] {
        [
            self.cell_height_m(c, r),
            self.cell_height_m(c + 1, r),
            self.cell_height_m(c, r + 1),
            self.cell_height_m(c + 1, r + 1),
        ]
    }

    /// Bilinear height at `(x, y)`; `None` outside the cell centres' extent or next to a cell
    /// without data.
    pub fn height_at(&self, x: f64, y: f64) -> Option<f64> {
        let (u, v) = self.grid_coords(x, y);
        let (c, r) = self.patch(u, v)?;
        let [h00, h10, h01, h11] = self.corners(c, r);
        let (fu, fv) = (u - c as f64, v - r as f64);
        let h = h00 + (h10 - h00) * fu + (h01 - h00) * fv + (h00 - h10 - h01 + h11) * fu * fv;
        (!h.is_nan()).then_some(h)
    }
}

/// A terrain a user names: a generator (`flat`, `stairs`, ...) with its default parameters
/// and `seed`, or an ESRI ASCII grid file within `limits`.
pub fn named_or_file(spec: &str, seed: u64, limits: &AscLimits) -> Result<HeightField, LoadError> {
    if let Some(kind) = Generator::from_name(spec) {
        let params = GeneratorParams {
            seed,
            ..GeneratorParams::default()
        };
        return params.generate(kind).map_err(LoadError::Generate);
    }
    read_asc_file(std::path::Path::new(spec), limits).map_err(|e| match e {
        LoadError::Read { path, reason } => LoadError::Read {
            path,
            reason: format!(
                "{reason} (not a generator either: {})",
                Generator::NAMES.join(", ")
            ),
        },
        other => other,
    })
}

/// Read an ESRI ASCII grid file within `limits`: a file longer than any grid within them can
/// be is refused before it is read, and no more than that is ever read.
pub fn read_asc_file(path: &std::path::Path, limits: &AscLimits) -> Result<HeightField, LoadError> {
    use std::io::Read as _;
    let name = path.display().to_string();
    let read_error = |e: std::io::Error| LoadError::Read {
        path: name.clone(),
        reason: e.to_string(),
    };
    let file = std::fs::File::open(path).map_err(read_error)?;
    let max_bytes = limits.max_file_bytes();
    let too_large = |bytes: u64| LoadError::TooLarge {
        path: name.clone(),
        bytes,
        max_bytes,
        max_cells: limits.max_cells,
        source_of_cap: limits.source,
    };
    let length = file.metadata().map_err(read_error)?.len();
    if length > max_bytes {
        return Err(too_large(length));
    }
    // The file may grow after its length was read: take no more than the cap and one byte.
    let mut bytes = Vec::with_capacity(length as usize);
    file.take(max_bytes + 1)
        .read_to_end(&mut bytes)
        .map_err(read_error)?;
    if bytes.len() as u64 > max_bytes {
        return Err(too_large(bytes.len() as u64));
    }
    let text = String::from_utf8(bytes).map_err(|e| LoadError::Read {
        path: name.clone(),
        reason: format!("not UTF-8 text: {e}"),
    })?;
    HeightField::from_asc_within(&text, limits)
        .map_err(|source| LoadError::Asc { path: name, source })
}

/// Why [`named_or_file`] or [`read_asc_file`] found no terrain.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error("{0}")]
    Generate(TerrainError),
    #[error("cannot read {path}: {reason}")]
    Read { path: String, reason: String },
    #[error("{path}: {bytes} bytes is longer than a grid of the {max_cells} cells allowed ({source_of_cap}) can be ({max_bytes} bytes)")]
    TooLarge {
        path: String,
        bytes: u64,
        max_bytes: u64,
        max_cells: usize,
        source_of_cap: &'static str,
    },
    #[error("{path}:{source}")]
    Asc {
        path: String,
        #[source]
        source: AscError,
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp() -> HeightField {
        // z = 0.1 x + 0.2 y on a 0.5 m grid: bilinear reproduces a plane exactly.
        HeightField::from_fn(-1.0, -1.0, 0.5, 5, 5, |x, y| 0.1 * x + 0.2 * y).unwrap()
    }

    #[test]
    fn bilinear_heights_reproduce_a_plane_and_the_corners() {
        let t = ramp();
        assert!((t.height_at(0.3, -0.2).unwrap() - (0.03 - 0.04)).abs() < 1e-12);
        assert_eq!(t.height_at(1.0, 1.0), Some(0.1 + 0.2));
        assert_eq!(t.height_at(-1.0, -1.0), Some(-0.1 - 0.2));
        assert_eq!(t.height_at(1.01, 0.0), None);
    }

    #[test]
    fn bilinear_interpolates_a_saddle_by_hand() {
        // Corners 0, 1, 1, 0 around (0.5, 0.5): centre height 0.5, quarter point by hand.
        let t = HeightField::new(0.0, 0.0, 1.0, 2, 2, vec![0.0, 1.0, 1.0, 0.0]).unwrap();
        assert!((t.height_at(0.5, 0.5).unwrap() - 0.5).abs() < 1e-12);
        // h(0.25, 0.5) = 0 + 0.25 + 0.5 + (0 - 2) * 0.125 = 0.5
        assert!((t.height_at(0.25, 0.5).unwrap() - 0.5).abs() < 1e-12);
        // h(0.25, 0.25) = 0.25 + 0.25 - 2 * 0.0625 = 0.375
        assert!((t.height_at(0.25, 0.25).unwrap() - 0.375).abs() < 1e-12);
    }

    #[test]
    fn cells_without_data_have_no_height() {
        let mut h = vec![0.0; 9];
        h[4] = f64::NAN;
        let t = HeightField::new(0.0, 0.0, 1.0, 3, 3, h).unwrap();
        assert_eq!(t.height_at(0.5, 0.5), None);
        assert_eq!(t.height_range_m(), Some((0.0, 0.0)));
    }

    #[test]
    fn bad_shapes_are_errors() {
        assert!(matches!(
            HeightField::new(0.0, 0.0, 1.0, 1, 3, vec![0.0; 3]),
            Err(TerrainError::TooSmall { .. })
        ));
        assert!(matches!(
            HeightField::new(0.0, 0.0, -1.0, 2, 2, vec![0.0; 4]),
            Err(TerrainError::BadCellSize(_))
        ));
        assert!(matches!(
            HeightField::new(0.0, 0.0, 1.0, 2, 2, vec![0.0; 3]),
            Err(TerrainError::WrongLength { .. })
        ));
        assert!(matches!(
            HeightField::new(0.0, 0.0, 1.0, 2, 2, vec![0.0, f64::INFINITY, 0.0, 0.0]),
            Err(TerrainError::InfiniteHeight { col: 1, row: 0, .. })
        ));
    }
}
