//! The footstep cost of section 3.1: flatness (eqs. 7-9), feasibility (eq. 10), the concave-corner
//! cost (eqs. 11-13) and their sum J (eq. 14), with the box sizes of Table I.

use crate::map::TerrainMap;

/// Half-sizes of a box of grid cells (eq. 8): `[x-, x+, y-, y+]` with `x- = x+`, `y- = y+`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BoxHalfSize {
    pub x_cells: i64,
    pub y_cells: i64,
}

impl BoxHalfSize {
    /// `[ceil(dx / r), ceil(dy / r)]`, with a tolerance so that 0.05 / 0.025 is 2, not 3.
    pub fn from_lengths(dx_m: f64, dy_m: f64, resolution_m: f64) -> Self {
        let cells = |d: f64| ((d / resolution_m) - 1e-9).ceil().max(0.0) as i64;
        Self {
            x_cells: cells(dx_m),
            y_cells: cells(dy_m),
        }
    }

    /// Every offset `(i, j)` of the box.
    pub fn offsets(self) -> impl Iterator<Item = (i64, i64)> {
        (-self.y_cells..=self.y_cells)
            .flat_map(move |j| (-self.x_cells..=self.x_cells).map(move |i| (i, j)))
    }
}

/// Settings of the footstep cost on a grid of resolution `r` (Table I).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FootstepCost {
    /// B_f: `ceil(d_f / r)` each way (eq. 9), `d_f` the foot-tip diameter.
    pub flatness_box: BoxHalfSize,
    /// B_c: `ceil(d_x / r)`, `ceil(d_y / r)` (eq. 13).
    pub concavity_box: BoxHalfSize,
    /// The foothold search box: `ceil(d_x / 2r)`, `ceil(d_y / 2r)` (Table I).
    pub search_box: BoxHalfSize,
    /// F_threshold (eq. 10).
    pub flatness_threshold_m2: f64,
    /// Cells less certain than this are infeasible.
    pub max_cell_variance_m2: f64,
}

/// The terms of J at one cell.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CostTerms {
    pub flatness_m2: f64,
    pub concavity: f64,
    /// J (eq. 14): infinite when infeasible.
    pub total: f64,
}

impl FootstepCost {
    pub fn new(
        foot_tip_diameter_m: f64,
        concavity_dx_m: f64,
        concavity_dy_m: f64,
        flatness_threshold_m2: f64,
        max_cell_variance_m2: f64,
        resolution_m: f64,
    ) -> Self {
        Self {
            flatness_box: BoxHalfSize::from_lengths(
                foot_tip_diameter_m,
                foot_tip_diameter_m,
                resolution_m,
            ),
            concavity_box: BoxHalfSize::from_lengths(concavity_dx_m, concavity_dy_m, resolution_m),
            search_box: BoxHalfSize::from_lengths(
                concavity_dx_m / 2.0,
                concavity_dy_m / 2.0,
                resolution_m,
            ),
            flatness_threshold_m2,
            max_cell_variance_m2,
        }
    }

    /// F (eq. 7): the sum of squared deviations from the mean over B_f; `None` if a cell of the
    /// box is unknown or too uncertain.
    pub fn flatness_m2(&self, map: &TerrainMap, col: i64, row: i64) -> Option<f64> {
        let mut heights = [0.0f64; 256];
        let mut n = 0;
        let mut sum = 0.0;
        for (i, j) in self.flatness_box.offsets() {
            let h = map.height(col + i, row + j)?;
            if map.variance(col + i, row + j)? > self.max_cell_variance_m2 {
                return None;
            }
            if n < heights.len() {
                heights[n] = h;
            }
            n += 1;
            sum += h;
        }
        if n > heights.len() {
            // A box this large is not a foot: fall back to a second pass.
            let mean = sum / n as f64;
            return Some(
                self.flatness_box
                    .offsets()
                    .map(|(i, j)| (map.height(col + i, row + j).unwrap_or(mean) - mean).powi(2))
                    .sum(),
            );
        }
        let mean = sum / n as f64;
        Some(heights[..n].iter().map(|h| (h - mean).powi(2)).sum())
    }

    /// The concave-corner cost (eqs. 11-12): the sum over B_c of `(z0 - z)^2 / (i^2 + j^2)` for
    /// the cells higher than the candidate; `None` if a cell of the box is unknown.
    pub fn concavity(&self, map: &TerrainMap, col: i64, row: i64) -> Option<f64> {
        let z0 = map.height(col, row)?;
        let mut cost = 0.0;
        for (i, j) in self.concavity_box.offsets() {
            let z = map.height(col + i, row + j)?;
            if (i, j) != (0, 0) && z > z0 {
                cost += (z0 - z).powi(2) / (i * i + j * j) as f64;
            }
        }
        Some(cost)
    }

    /// J (eq. 14) and its terms; infinite where infeasible (eq. 10, unknown or uncertain cells).
    pub fn terms(&self, map: &TerrainMap, col: i64, row: i64) -> CostTerms {
        let infeasible = |flatness_m2| CostTerms {
            flatness_m2,
            concavity: f64::NAN,
            total: f64::INFINITY,
        };
        let Some(flatness_m2) = self.flatness_m2(map, col, row) else {
            return infeasible(f64::NAN);
        };
        if flatness_m2 >= self.flatness_threshold_m2 {
            return infeasible(flatness_m2);
        }
        match self.concavity(map, col, row) {
            Some(concavity) => CostTerms {
                flatness_m2,
                concavity,
                total: concavity,
            },
            None => infeasible(flatness_m2),
        }
    }

    /// J at one cell.
    pub fn cost(&self, map: &TerrainMap, col: i64, row: i64) -> f64 {
        self.terms(map, col, row).total
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 21 x 21 grid at 0.025 m, flat at 0 except where `f(col, row)` says.
    fn grid(f: impl Fn(i64, i64) -> f64) -> TerrainMap {
        let n = 21;
        let heights = (0..n * n).map(|k| f(k % n, k / n)).collect();
        TerrainMap::new((0.0, 0.0), 0.025, n as usize, heights, vec![1e-6; 441]).unwrap()
    }

    fn paper_cost() -> FootstepCost {
        FootstepCost::new(0.05, 0.15, 0.05, 0.0025, 0.0009, 0.025)
    }

    #[test]
    fn box_sizes_follow_table_one() {
        let c = paper_cost();
        assert_eq!(
            c.flatness_box,
            BoxHalfSize {
                x_cells: 2,
                y_cells: 2
            }
        );
        assert_eq!(
            c.concavity_box,
            BoxHalfSize {
                x_cells: 6,
                y_cells: 2
            }
        );
        assert_eq!(
            c.search_box,
            BoxHalfSize {
                x_cells: 3,
                y_cells: 1
            }
        );
        assert_eq!(c.search_box.offsets().count(), 21);
    }

    #[test]
    fn flatness_is_the_sum_of_squared_deviations() {
        // One cell of the 5 x 5 box at 0.05 m: mean 0.002, F = 0.05^2 - 25 * 0.002^2 = 0.0024.
        let map = grid(|c, r| if (c, r) == (11, 10) { 0.05 } else { 0.0 });
        let f = paper_cost().flatness_m2(&map, 10, 10).unwrap();
        assert!((f - 0.0024).abs() < 1e-12, "{f}");
        assert!(paper_cost().cost(&map, 10, 10).is_finite());
        // Two such cells: F = 2 * 0.0025 - 25 * 0.004^2 = 0.0046 >= threshold: infeasible.
        let map = grid(|c, r| {
            if r == 10 && (c == 11 || c == 9) {
                0.05
            } else {
                0.0
            }
        });
        let f = paper_cost().flatness_m2(&map, 10, 10).unwrap();
        assert!((f - 0.0046).abs() < 1e-12, "{f}");
        assert_eq!(paper_cost().cost(&map, 10, 10), f64::INFINITY);
    }

    #[test]
    fn concavity_sums_the_higher_neighbours_over_their_squared_distance() {
        // A wall 0.2 m high from column 14 on; the candidate at column 10, row 10. B_c reaches
        // columns 4..16 and rows 8..12: the wall cells at i = 4, 5, 6, j = -2..2.
        let map = grid(|c, _| if c >= 14 { 0.2 } else { 0.0 });
        let expected: f64 = (4..=6)
            .flat_map(|i| (-2..=2).map(move |j| 0.04 / f64::from(i * i + j * j)))
            .sum();
        let c = paper_cost().concavity(&map, 10, 10).unwrap();
        assert!((c - expected).abs() < 1e-12, "{c} vs {expected}");
        // Lower neighbours cost nothing: on top of the wall's edge only the flat top counts.
        assert_eq!(paper_cost().concavity(&map, 14, 10), Some(0.0));
    }

    #[test]
    fn unknown_or_uncertain_cells_are_infeasible() {
        let map = grid(|c, r| if (c, r) == (15, 10) { f64::NAN } else { 0.0 });
        // In B_c (6 columns away) though not in B_f.
        assert_eq!(paper_cost().cost(&map, 10, 10), f64::INFINITY);
        assert!(paper_cost().cost(&map, 8, 10).is_finite());
        let mut variances = vec![1e-6; 441];
        variances[10 * 21 + 11] = 0.01;
        let heights = vec![0.0; 441];
        let map = TerrainMap::new((0.0, 0.0), 0.025, 21, heights, variances).unwrap();
        assert_eq!(paper_cost().cost(&map, 10, 10), f64::INFINITY);
        assert!(paper_cost().cost(&map, 14, 10).is_finite());
    }
}
