//! The robot-centric rolling elevation map.
//!
//! A square window of `n x n` cells of edge `cell_m` over the ground plane. A cell is addressed by
//! its world index `(i, j) = (floor(x / cell), floor(y / cell))` and stored at
//! `(i mod n, j mod n)`, so moving the window with the robot only clears the rows and columns that
//! leave it: no cell is copied, and terrain seen ahead stays mapped under the rear legs.
//!
//! Each cell holds a height, its variance and the time of its last update. Points are fused by a
//! one-dimensional Kalman update. A point outside the Mahalanobis gate never moves the estimate:
//! it is evidence for another surface in the cell, accumulated as a running mean. Points far below
//! the estimate come from a surface partly hidden behind the higher one already mapped (seen past
//! an edge, or mixed pixels at a depth discontinuity) or are outliers; points far above are an
//! obstacle that appeared, a riser's face, or outliers. The cell switches to the other surface only
//! when that surface's points outnumber the estimate's, so a lone outlier or a thin riser cannot
//! drag the height while a real change takes over within a few frames. Cells never observed stay
//! NaN.

/// What happened to one fused point.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FuseOutcome {
    /// First observation of the cell.
    Initialised,
    /// Kalman update inside the gate.
    Updated,
    /// Outside the gate: counted as evidence for another surface.
    Deferred,
    /// Outside the gate, and that other surface now has the majority: the cell switched to it.
    Switched,
    /// Outside the map window.
    OutsideMap,
}

/// Settings of the map and its fusion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MapSettings {
    pub cell_m: f64,
    /// Cells along each side of the window.
    pub cells_per_side: usize,
    pub mahalanobis_gate: f64,
    pub min_variance_m2: f32,
}

/// Storage addressing of the current window (see [`ElevationMap::window_wrap`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WindowWrap {
    pub n: u32,
    offset_i: u32,
    offset_j: u32,
}

impl WindowWrap {
    #[inline]
    fn slot(&self, di: u32, dj: u32) -> usize {
        let wrap = |d: u32, offset: u32| {
            let v = d + offset;
            if v >= self.n {
                v - self.n
            } else {
                v
            }
        };
        (wrap(di, self.offset_i) + self.n * wrap(dj, self.offset_j)) as usize
    }
}

/// The rolling elevation map.
#[derive(Debug, Clone)]
pub struct ElevationMap {
    settings: MapSettings,
    /// World index of the window's lower-left cell.
    origin: (i64, i64),
    /// One struct per cell, so a fused point touches one cache line.
    cells: Vec<Cell>,
    /// In-gate points of the cloud being fused, per cell (information form), and which cells
    /// have some: one Kalman update per cell per cloud instead of one per point.
    pending: Vec<Pending>,
    touched: Vec<u32>,
}

/// Sums of the in-gate points of one cell within one cloud.
#[derive(Debug, Clone, Copy, Default)]
struct Pending {
    /// Sum of 1 / variance.
    information: f32,
    /// Sum of z / variance.
    weighted_height: f32,
    count: u16,
}

/// The state of one cell.
#[derive(Debug, Clone, Copy)]
struct Cell {
    height_m: f32,
    variance_m2: f32,
    /// Running mean of the points outside the gate (another surface).
    other_m: f32,
    /// Points supporting the estimate, and the other surface's.
    support: u16,
    other_count: u16,
    updated_ns: u64,
}

impl Cell {
    const UNSEEN: Cell = Cell {
        height_m: f32::NAN,
        variance_m2: f32::NAN,
        other_m: f32::NAN,
        support: 0,
        other_count: 0,
        updated_ns: 0,
    };
}

impl ElevationMap {
    /// An empty map centred on `(x, y)`.
    pub fn new(settings: MapSettings, centre_x_m: f64, centre_y_m: f64) -> Self {
        let n = settings.cells_per_side;
        let mut map = Self {
            settings,
            origin: (0, 0),
            cells: vec![Cell::UNSEEN; n * n],
            pending: vec![Pending::default(); n * n],
            touched: Vec::new(),
        };
        map.origin = map.window_origin_for(centre_x_m, centre_y_m);
        map
    }

    pub fn settings(&self) -> &MapSettings {
        &self.settings
    }

    pub fn cells_per_side(&self) -> usize {
        self.settings.cells_per_side
    }

    /// World index of the window's lower-left cell.
    pub fn origin_index(&self) -> (i64, i64) {
        self.origin
    }

    /// Ground-frame corner of the window's lower-left cell.
    pub fn origin_m(&self) -> (f64, f64) {
        let c = self.settings.cell_m;
        (self.origin.0 as f64 * c, self.origin.1 as f64 * c)
    }

    fn window_origin_for(&self, x: f64, y: f64) -> (i64, i64) {
        let c = self.settings.cell_m;
        let half = (self.settings.cells_per_side / 2) as i64;
        ((x / c).floor() as i64 - half, (y / c).floor() as i64 - half)
    }

    /// World index of the cell holding `(x, y)`.
    pub fn world_index(&self, x: f64, y: f64) -> (i64, i64) {
        let c = self.settings.cell_m;
        ((x / c).floor() as i64, (y / c).floor() as i64)
    }

    #[inline]
    fn slot(&self, i: i64, j: i64) -> Option<usize> {
        let n = self.settings.cells_per_side as i64;
        let (di, dj) = (i - self.origin.0, j - self.origin.1);
        if di < 0 || dj < 0 || di >= n || dj >= n {
            return None;
        }
        Some((i.rem_euclid(n) + n * j.rem_euclid(n)) as usize)
    }

    /// Move the window to be centred on `(x, y)`, clearing only the cells that leave it.
    pub fn recentre(&mut self, x: f64, y: f64) {
        let new_origin = self.window_origin_for(x, y);
        let n = self.settings.cells_per_side as i64;
        let (old_i, old_j) = self.origin;
        let (new_i, new_j) = new_origin;
        if (new_i - old_i).abs() >= n || (new_j - old_j).abs() >= n {
            self.cells.fill(Cell::UNSEEN);
            self.origin = new_origin;
            return;
        }
        // Pending sums never outlive a cloud, so moving cannot strand any.
        debug_assert!(self.touched.is_empty());
        // Columns (world i) in the old window but not the new one share storage with the new
        // columns entering: clear them.
        let leaving_i: Vec<i64> = if new_i > old_i {
            (old_i..new_i).collect()
        } else {
            (new_i + n..old_i + n).collect()
        };
        let leaving_j: Vec<i64> = if new_j > old_j {
            (old_j..new_j).collect()
        } else {
            (new_j + n..old_j + n).collect()
        };
        let nu = n as usize;
        for i in leaving_i {
            let col = i.rem_euclid(n) as usize;
            for row in 0..nu {
                self.clear(col + nu * row);
            }
        }
        for j in leaving_j {
            let row = j.rem_euclid(n) as usize;
            for col in 0..nu {
                self.clear(col + nu * row);
            }
        }
        self.origin = new_origin;
    }

    fn clear(&mut self, slot: usize) {
        self.cells[slot] = Cell::UNSEEN;
    }

    /// Fuse one ground-frame point with measurement variance `variance_m2`.
    #[inline]
    pub fn fuse(&mut self, x: f64, y: f64, z: f64, variance_m2: f32, stamp_ns: u64) -> FuseOutcome {
        let (i, j) = self.world_index(x, y);
        match self.slot(i, j) {
            Some(slot) => self.fuse_slot(slot, z as f32, variance_m2, stamp_ns),
            None => FuseOutcome::OutsideMap,
        }
    }

    /// What the hot loop needs to address window cells without divisions: the storage offsets
    /// of the window's lower-left cell.
    pub fn window_wrap(&self) -> WindowWrap {
        let n = self.settings.cells_per_side as i64;
        WindowWrap {
            n: n as u32,
            offset_i: self.origin.0.rem_euclid(n) as u32,
            offset_j: self.origin.1.rem_euclid(n) as u32,
        }
    }

    /// Fuse a point at window cell `(di, dj)` (from the lower-left cell, addressed through
    /// `wrap`) like [`Self::fuse`], except that a point inside the gate is only
    /// accumulated: [`Self::commit_batch`] applies the accumulated points of each cell as one
    /// Kalman update (equal to the sequential updates, since all are gated against the estimate
    /// held before the batch). Out-of-gate points and first observations act at once.
    #[inline]
    pub fn accumulate_window(
        &mut self,
        wrap: &WindowWrap,
        di: u32,
        dj: u32,
        z: f32,
        variance_m2: f32,
        stamp_ns: u64,
    ) -> FuseOutcome {
        let slot = wrap.slot(di, dj);
        let min_variance = self.settings.min_variance_m2;
        let gate = self.settings.mahalanobis_gate as f32;
        let variance_m2 = variance_m2.max(min_variance);
        let cell = &mut self.cells[slot];
        cell.updated_ns = stamp_ns;
        if cell.height_m.is_nan() {
            cell.height_m = z;
            cell.variance_m2 = variance_m2;
            cell.support = 1;
            return FuseOutcome::Initialised;
        }
        let innovation = z - cell.height_m;
        let pending = &mut self.pending[slot];
        if innovation * innovation <= gate * gate * (cell.variance_m2 + variance_m2) {
            if pending.count == 0 {
                self.touched.push(slot as u32);
            }
            let w = 1.0 / variance_m2;
            pending.information += w;
            pending.weighted_height += w * z;
            pending.count = pending.count.saturating_add(1);
            return FuseOutcome::Updated;
        }
        let support = cell.support.saturating_add(pending.count);
        let outcome = Self::defer(cell, z, variance_m2, gate, support);
        if outcome == FuseOutcome::Switched {
            // The accumulated points belonged to the surface just replaced.
            *pending = Pending::default();
        }
        outcome
    }

    /// Apply every cell's accumulated points (see [`Self::accumulate_window`]).
    pub fn commit_batch(&mut self) {
        let min_variance = self.settings.min_variance_m2;
        let mut touched = std::mem::take(&mut self.touched);
        for &slot in &touched {
            let slot = slot as usize;
            let p = std::mem::take(&mut self.pending[slot]);
            if p.count == 0 {
                continue;
            }
            let cell = &mut self.cells[slot];
            let prior = 1.0 / cell.variance_m2;
            let variance = 1.0 / (prior + p.information);
            cell.height_m = variance * (cell.height_m * prior + p.weighted_height);
            cell.variance_m2 = variance.max(min_variance);
            cell.support = cell.support.saturating_add(p.count);
        }
        touched.clear();
        self.touched = touched;
    }

    /// A point outside the gate: evidence for another surface, which takes the cell over once
    /// its points outnumber the `support` of the estimate.
    #[inline]
    fn defer(cell: &mut Cell, z: f32, variance_m2: f32, gate: f32, support: u16) -> FuseOutcome {
        let (other, count) = (cell.other_m, cell.other_count);
        // Its running mean restarts when the point does not belong to it either.
        let belongs = count > 0 && (z - other).powi(2) <= gate * gate * 2.0 * variance_m2;
        let (other, count) = if belongs {
            let count = count.saturating_add(1);
            (other + (z - other) / f32::from(count), count)
        } else {
            (z, 1)
        };
        if count > support {
            cell.height_m = other;
            cell.variance_m2 = variance_m2 / f32::from(count);
            cell.support = count;
            cell.other_m = f32::NAN;
            cell.other_count = 0;
            return FuseOutcome::Switched;
        }
        cell.other_m = other;
        cell.other_count = count;
        FuseOutcome::Deferred
    }

    #[inline]
    fn fuse_slot(&mut self, slot: usize, z: f32, variance_m2: f32, stamp_ns: u64) -> FuseOutcome {
        let min_variance = self.settings.min_variance_m2;
        let gate = self.settings.mahalanobis_gate as f32;
        let cell = &mut self.cells[slot];
        let variance_m2 = variance_m2.max(min_variance);
        cell.updated_ns = stamp_ns;
        let h = cell.height_m;
        if h.is_nan() {
            cell.height_m = z;
            cell.variance_m2 = variance_m2;
            cell.support = 1;
            return FuseOutcome::Initialised;
        }
        let var = cell.variance_m2;
        let innovation = z - h;
        if innovation * innovation > gate * gate * (var + variance_m2) {
            let support = cell.support;
            return Self::defer(cell, z, variance_m2, gate, support);
        }
        let gain = var / (var + variance_m2);
        cell.height_m = h + gain * innovation;
        cell.variance_m2 = ((1.0 - gain) * var).max(min_variance);
        cell.support = cell.support.saturating_add(1);
        FuseOutcome::Updated
    }

    /// Height and variance of the cell holding `(x, y)`; `None` outside the window or unseen.
    pub fn cell_at(&self, x: f64, y: f64) -> Option<(f32, f32)> {
        let (i, j) = self.world_index(x, y);
        self.cell(i, j)
    }

    /// Height and variance of world cell `(i, j)`; `None` outside the window or unseen.
    pub fn cell(&self, i: i64, j: i64) -> Option<(f32, f32)> {
        let cell = &self.cells[self.slot(i, j)?];
        (!cell.height_m.is_nan()).then_some((cell.height_m, cell.variance_m2))
    }

    /// Time of the last update of world cell `(i, j)`.
    pub fn updated_ns(&self, i: i64, j: i64) -> Option<u64> {
        let cell = &self.cells[self.slot(i, j)?];
        (!cell.height_m.is_nan()).then_some(cell.updated_ns)
    }

    /// Ground-frame centre of world cell `(i, j)`.
    pub fn cell_centre_m(&self, i: i64, j: i64) -> (f64, f64) {
        let c = self.settings.cell_m;
        ((i as f64 + 0.5) * c, (j as f64 + 0.5) * c)
    }

    /// Every cell of the window in row-major order from the lower-left (`row` along y), as
    /// `(height, variance)` (NaN where unseen): the layout of the published grid.
    pub fn window_layers(&self) -> impl Iterator<Item = (f32, f32)> + '_ {
        let n = self.settings.cells_per_side as i64;
        (0..n).flat_map(move |dj| {
            (0..n).map(move |di| {
                let slot = self
                    .slot(self.origin.0 + di, self.origin.1 + dj)
                    .expect("window cell");
                (self.cells[slot].height_m, self.cells[slot].variance_m2)
            })
        })
    }

    /// Number of observed cells in the window.
    pub fn observed_cells(&self) -> usize {
        self.cells.iter().filter(|c| !c.height_m.is_nan()).count()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings() -> MapSettings {
        MapSettings {
            cell_m: 0.1,
            cells_per_side: 10,
            mahalanobis_gate: 3.0,
            min_variance_m2: 1e-8,
        }
    }

    #[test]
    fn kalman_update_matches_the_hand_computation() {
        let mut m = ElevationMap::new(settings(), 0.0, 0.0);
        assert_eq!(m.fuse(0.05, 0.05, 1.0, 0.04, 1), FuseOutcome::Initialised);
        // Second reading 1.2 with variance 0.04: gain 0.5, height 1.1, variance 0.02.
        assert_eq!(m.fuse(0.05, 0.05, 1.2, 0.04, 2), FuseOutcome::Updated);
        let (h, v) = m.cell_at(0.05, 0.05).unwrap();
        assert!((h - 1.1).abs() < 1e-6 && (v - 0.02).abs() < 1e-7);
        assert_eq!(m.updated_ns(0, 0), Some(2));
    }

    #[test]
    fn outliers_never_move_the_cell_but_a_new_surface_takes_over() {
        let mut m = ElevationMap::new(settings(), 0.0, 0.0);
        for t in 0..5 {
            m.fuse(0.0, 0.0, 0.0, 1e-4, t);
        }
        // Far below and far above the gate: deferred, the height unchanged.
        assert_eq!(m.fuse(0.0, 0.0, -0.2, 1e-4, 6), FuseOutcome::Deferred);
        assert_eq!(m.fuse(0.0, 0.0, 0.2, 1e-4, 7), FuseOutcome::Deferred);
        assert_eq!(m.cell_at(0.0, 0.0).unwrap().0, 0.0);
        // A block appears: with the point above, four more block points are still outnumbered by
        // the five ground points; the sixth block point wins.
        for t in 0..4 {
            assert_eq!(m.fuse(0.0, 0.0, 0.2, 1e-4, 8 + t), FuseOutcome::Deferred);
        }
        assert_eq!(m.fuse(0.0, 0.0, 0.2, 1e-4, 20), FuseOutcome::Switched);
        let (h, v) = m.cell_at(0.0, 0.0).unwrap();
        assert!((h - 0.2).abs() < 1e-6 && (v - 1e-4 / 6.0).abs() < 1e-9);
        assert_eq!(m.updated_ns(0, 0), Some(20));
    }

    #[test]
    fn a_batch_equals_the_sequential_updates_gated_against_the_prior() {
        let mut sequential = ElevationMap::new(settings(), 0.0, 0.0);
        let mut batched = sequential.clone();
        let wrap = batched.window_wrap();
        let (di, dj) = (5, 5); // world cell (0, 0)
        sequential.fuse(0.05, 0.05, 0.10, 4e-4, 1);
        batched.accumulate_window(&wrap, di, dj, 0.10, 4e-4, 1);
        // Inside the gate of the first estimate: a few points, then one far outlier.
        let points = [(0.12, 4e-4), (0.09, 1e-4), (0.11, 2e-4), (0.5, 1e-4)];
        for (z, r) in points {
            sequential.fuse(0.05, 0.05, z, r, 2);
            batched.accumulate_window(&wrap, di, dj, z as f32, r, 2);
        }
        batched.commit_batch();
        let (hs, vs) = sequential.cell(0, 0).unwrap();
        let (hb, vb) = batched.cell(0, 0).unwrap();
        // By hand (information form): 1/v = 1/4e-4 + 1/4e-4 + 1/1e-4 + 1/2e-4 = 2e4.
        assert!((vb - 5e-5).abs() < 1e-9, "{vb}");
        let expected = 5e-5 * (0.10 / 4e-4 + 0.12 / 4e-4 + 0.09 / 1e-4 + 0.11 / 2e-4);
        assert!((hb - expected).abs() < 1e-6, "{hb} vs {expected}");
        assert!(
            (hb - hs).abs() < 1e-6 && (vb - vs).abs() < 1e-9,
            "{hb} {vb} vs {hs} {vs}"
        );
    }

    #[test]
    fn unseen_cells_stay_nan_and_outside_points_are_refused() {
        let mut m = ElevationMap::new(settings(), 0.0, 0.0);
        assert_eq!(m.cell_at(0.25, -0.25), None);
        assert_eq!(m.fuse(5.0, 0.0, 0.0, 1e-4, 1), FuseOutcome::OutsideMap);
        assert_eq!(m.observed_cells(), 0);
        assert!(m.window_layers().all(|(h, v)| h.is_nan() && v.is_nan()));
    }

    #[test]
    fn moving_keeps_overlapping_cells_and_clears_the_rest() {
        let mut m = ElevationMap::new(settings(), 0.0, 0.0);
        // Window x cells -5..5: fill every cell with its world i.
        for i in -5..5 {
            for j in -5..5 {
                let (x, y) = m.cell_centre_m(i, j);
                m.fuse(x, y, i as f64, 1e-4, 1);
            }
        }
        m.recentre(0.35, 0.0); // origin i from -5 to -2
        assert_eq!(m.origin_index(), (-2, -5));
        for i in -2..5 {
            for j in -5..5 {
                assert_eq!(m.cell(i, j).unwrap().0, i as f32, "cell {i},{j} lost");
            }
        }
        for i in 5..8 {
            assert_eq!(m.cell(i, 0), None, "new cell {i} not cleared");
        }
        assert_eq!(m.cell(-3, 0), None);
        // Back again: the cells that left are gone, not resurrected.
        m.recentre(0.0, -0.25);
        assert_eq!(m.cell(-5, 0), None);
        assert_eq!(m.cell(0, 0).unwrap().0, 0.0);
        // A jump beyond the window clears everything.
        m.recentre(100.0, 100.0);
        assert_eq!(m.observed_cells(), 0);
    }
}
