//! Map accuracy against a known terrain, for tests, `hexapod map` and benchmarks.

use crate::map::ElevationMap;

/// Errors of the observed cells against the truth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MapErrors {
    pub rms_error_m: f64,
    pub max_abs_error_m: f64,
    /// Observed cells over all cells of the window.
    pub coverage: f64,
    pub observed_cells: usize,
}

/// Compare every observed cell of the window with `truth(x, y)` at the cell centre (cells where
/// the truth is unknown are skipped).
pub fn map_errors(map: &ElevationMap, truth: impl Fn(f64, f64) -> Option<f64>) -> MapErrors {
    let n = map.cells_per_side() as i64;
    let (i0, j0) = map.origin_index();
    let (mut sum2, mut max, mut count, mut observed) = (0.0, 0.0f64, 0usize, 0usize);
    for j in j0..j0 + n {
        for i in i0..i0 + n {
            let Some((h, _)) = map.cell(i, j) else {
                continue;
            };
            observed += 1;
            let (x, y) = map.cell_centre_m(i, j);
            if let Some(t) = truth(x, y) {
                let e = f64::from(h) - t;
                sum2 += e * e;
                max = max.max(e.abs());
                count += 1;
            }
        }
    }
    MapErrors {
        rms_error_m: if count > 0 {
            (sum2 / count as f64).sqrt()
        } else {
            f64::NAN
        },
        max_abs_error_m: max,
        coverage: observed as f64 / (n * n) as f64,
        observed_cells: observed,
    }
}
