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

use hexapod_model::grid::{GridGeometry, GridGeometryError};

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

/// Sensor-frame points to window grid units: `(u, v, z) = A p + b`, with `u`, `v` in cells
/// from the window's lower-left corner (small numbers, so f32 stays exact to well under a cell)
/// and `z` in metres. Valid until the window moves (see [`ElevationMap::grid_transform`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridTransform {
    a: [[f32; 3]; 3],
    b: [f32; 3],
    n: u32,
    offset_i: u32,
    offset_j: u32,
}

/// What became of the points of one block (see [`ElevationMap::fuse_block`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BlockOutcome {
    /// Initialised, updated or switched a cell.
    pub fused: u64,
    /// Outside the gate: evidence for another surface.
    pub deferred: u64,
    pub outside_map: u64,
    /// NaN or infinite coordinates.
    pub invalid: u64,
}

/// A pending count as a support count, which saturates.
fn saturate_u16(count: u32) -> u16 {
    u16::try_from(count).unwrap_or(u16::MAX)
}

/// Most points fused per block: the staging arrays stay in L1.
pub const BLOCK_POINTS: usize = 256;

/// The rolling elevation map.
#[derive(Debug, Clone)]
pub struct ElevationMap {
    settings: MapSettings,
    /// The world's cells (cell `(0, 0)` at the ground origin), which the window moves over.
    world: GridGeometry,
    /// World index of the window's lower-left cell.
    origin: (i64, i64),
    /// One 32-byte struct per cell, aligned, so a fused point touches one cache line.
    cells: Vec<Cell>,
    /// Time of each cell's last update (kept apart: written once per cell per cloud).
    updated_ns: Vec<u64>,
    /// Whether a cloud's batch is being fused (not yet committed), and its stamp.
    batch_open: bool,
    batch_stamp_ns: u64,
}

/// The state of one cell, with the in-gate points of the cloud being fused in information form:
/// one Kalman update per cell per cloud instead of one per point.
#[derive(Debug, Clone, Copy)]
#[repr(C, align(32))]
struct Cell {
    height_m: f32,
    variance_m2: f32,
    /// Running mean of the points outside the gate (another surface).
    other_m: f32,
    /// Sum of 1 / variance of the pending points.
    pending_information: f32,
    /// Sum of z / variance of the pending points.
    pending_weighted_height: f32,
    /// Points pending (u32: fewer than 2^32 points in any cloud, so the count never wraps).
    pending_count: u32,
    /// Points supporting the estimate, and the other surface's.
    support: u16,
    other_count: u16,
    /// Changed other than by pending points in the cloud being fused. The commit scans the
    /// window for these and for the cells with pending points, so the common path stores no
    /// flag and keeps no list.
    touched: bool,
}

impl Cell {
    /// Add an in-gate point (its information `weight` = 1 / variance, and `weight * z`) to the
    /// pending sums.
    #[inline(always)]
    fn add_pending(&mut self, weight: f32, weighted_height: f32) {
        self.pending_information += weight;
        self.pending_weighted_height += weighted_height;
        self.pending_count += 1;
    }

    const UNSEEN: Cell = Cell {
        height_m: f32::NAN,
        variance_m2: f32::NAN,
        other_m: f32::NAN,
        pending_information: 0.0,
        pending_weighted_height: 0.0,
        support: 0,
        other_count: 0,
        pending_count: 0,
        touched: false,
    };
}

impl ElevationMap {
    /// An empty map centred on `(x, y)`; refused for a cell size that makes no grid.
    pub fn new(
        settings: MapSettings,
        centre_x_m: f64,
        centre_y_m: f64,
    ) -> Result<Self, GridGeometryError> {
        let n = settings.cells_per_side;
        let mut map = Self {
            settings,
            world: GridGeometry::new((0.0, 0.0), settings.cell_m)?,
            origin: (0, 0),
            cells: vec![Cell::UNSEEN; n * n],
            updated_ns: vec![0; n * n],
            batch_open: false,
            batch_stamp_ns: 0,
        };
        map.origin = map.window_origin_for(centre_x_m, centre_y_m);
        Ok(map)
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
        let half = (self.settings.cells_per_side / 2) as i64;
        let (i, j) = self.world_index(x, y);
        (i.saturating_sub(half), j.saturating_sub(half))
    }

    /// World index of the cell holding `(x, y)`.
    pub fn world_index(&self, x: f64, y: f64) -> (i64, i64) {
        self.world.index_of(x, y)
    }

    #[inline]
    fn slot(&self, i: i64, j: i64) -> Option<usize> {
        let n = self.settings.cells_per_side as i64;
        // Checked: non-finite coordinates saturate the world index.
        let (Some(di), Some(dj)) = (i.checked_sub(self.origin.0), j.checked_sub(self.origin.1))
        else {
            return None;
        };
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
        debug_assert!(!self.batch_open);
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

    /// Fuse one ground-frame point with measurement variance `variance_m2` at once (a Kalman
    /// update inside the gate).
    pub fn fuse(&mut self, x: f64, y: f64, z: f64, variance_m2: f32, stamp_ns: u64) -> FuseOutcome {
        debug_assert!(!self.batch_open, "a batch is pending");
        let (i, j) = self.world_index(x, y);
        match self.slot(i, j) {
            Some(slot) => {
                self.updated_ns[slot] = stamp_ns;
                self.fuse_slot(slot, z as f32, variance_m2)
            }
            None => FuseOutcome::OutsideMap,
        }
    }

    /// The ground a standing robot stands on: every cell never observed within `margin_m` of
    /// the polygon of the feet in contact (ground frame) gets the plane through those feet, at
    /// `variance_m2`. A front camera never sees the ground under and behind the robot, yet the
    /// first steps need it; observed cells keep what the camera measured. Returns the cells
    /// filled.
    pub fn fill_footprint(
        &mut self,
        feet_m: &[nalgebra::Vector3<f64>],
        margin_m: f64,
        variance_m2: f32,
        stamp_ns: u64,
    ) -> usize {
        use hexapod_model::geometry::{plane_through, ConvexPolygon};
        let Some([a, b, c]) = plane_through(feet_m) else {
            return 0;
        };
        let xy: Vec<nalgebra::Vector2<f64>> = feet_m
            .iter()
            .map(|f| nalgebra::Vector2::new(f.x, f.y))
            .collect();
        // Built once: thousands of cells are tested against it.
        let polygon = ConvexPolygon::hull_of(&xy);
        let mut filled = 0;
        let world = self.world;
        for (i, j) in world.cells_near_hull(&polygon, &[], margin_m) {
            if self.cell(i, j).is_some() {
                continue;
            }
            let Some(slot) = self.slot(i, j) else {
                continue;
            };
            let (x, y) = self.cell_centre_m(i, j);
            self.updated_ns[slot] = stamp_ns;
            self.fuse_slot(slot, (a + b * x + c * y) as f32, variance_m2);
            filled += 1;
        }
        filled
    }

    /// The transform of sensor-frame points (`p_ground = rotation p + translation`) into this
    /// window's grid units, for [`Self::fuse_block`].
    pub fn grid_transform(
        &self,
        rotation: &nalgebra::Matrix3<f64>,
        translation: &nalgebra::Vector3<f64>,
    ) -> GridTransform {
        let cell = self.settings.cell_m;
        let (ox, oy) = self.origin_m();
        let scale = [1.0 / cell, 1.0 / cell, 1.0];
        let corner = [ox, oy, 0.0];
        let mut a = [[0.0f32; 3]; 3];
        let mut b = [0.0f32; 3];
        for r in 0..3 {
            for c in 0..3 {
                a[r][c] = (scale[r] * rotation[(r, c)]) as f32;
            }
            b[r] = (scale[r] * (translation[r] - corner[r])) as f32;
        }
        let n = self.settings.cells_per_side as i64;
        GridTransform {
            a,
            b,
            n: n as u32,
            offset_i: self.origin.0.rem_euclid(n) as u32,
            offset_j: self.origin.1.rem_euclid(n) as u32,
        }
    }

    /// Fuse a block of at most [`BLOCK_POINTS`] sensor-frame points (`x`, `y`, `z` and each
    /// point's measurement variance, all of one length) placed by `transform`, as one cloud's
    /// batch: points inside the gate are only accumulated until [`Self::commit_batch`], which
    /// applies each cell's points as one Kalman update (equal to the sequential updates, since all
    /// are gated against the estimate held before the batch). Out-of-gate points and first
    /// observations act at once.
    ///
    /// Two passes: a branch-free one placing every point in its cell (vectorized by the
    /// compiler), then the cell updates. Always inlined, so that it takes the instruction set
    /// of its caller's version (`ingest::fuse_points`).
    #[inline(always)]
    pub fn fuse_block(
        &mut self,
        transform: &GridTransform,
        x: &[f32],
        y: &[f32],
        z: &[f32],
        variance_m2: &[f32],
        stamp_ns: u64,
    ) -> BlockOutcome {
        let len = x.len().min(BLOCK_POINTS);
        assert!(y.len() >= len && z.len() >= len && variance_m2.len() >= len);
        let (x, y, z, variance_m2) = (&x[..len], &y[..len], &z[..len], &variance_m2[..len]);
        let mut slots = [0u32; BLOCK_POINTS];
        let mut heights = [0f32; BLOCK_POINTS];
        let mut variances = [0f32; BLOCK_POINTS];
        let mut weights = [0f32; BLOCK_POINTS];
        let mut weighted_heights = [0f32; BLOCK_POINTS];
        let min_variance = self.settings.min_variance_m2;
        let mut invalid = 0u32;
        let mut inside = 0u32;
        let [a0, a1, a2] = transform.a;
        let [b0, b1, b2] = transform.b;
        let n_i = transform.n as i32;
        let nf = transform.n as f32;
        let (offset_i, offset_j) = (transform.offset_i as i32, transform.offset_j as i32);
        for k in 0..len {
            let (px, py, pz) = (x[k], y[k], z[k]);
            let finite = px.is_finite() & py.is_finite() & pz.is_finite();
            let u = a0[0] * px + a0[1] * py + a0[2] * pz + b0;
            let v = a1[0] * px + a1[1] * py + a1[2] * pz + b1;
            heights[k] = a2[0] * px + a2[1] * py + a2[2] * pz + b2;
            variances[k] = variance_m2[k].max(min_variance);
            weights[k] = 1.0 / variances[k];
            weighted_heights[k] = weights[k] * heights[k];
            // NaN fails every comparison, so invalid points are never inside.
            let within = (u >= 0.0) & (u < nf) & (v >= 0.0) & (v < nf);
            // Integer work in i32 and the row product in f32 (exact below 2^24): both
            // vectorize on baseline x86-64, where u32 conversions and 32-bit products do not.
            let index = |d: f32, offset: i32| {
                // SAFETY: `d` is replaced by 0 unless it is within [0, n), so it is finite and
                // its truncation fits an i32: the unchecked (vectorizable) conversion is exact.
                let d: i32 = unsafe { (if within { d } else { 0.0 }).to_int_unchecked() };
                let s = d + offset;
                s - if s >= n_i { n_i } else { 0 }
            };
            let column = index(u, offset_i);
            let row = index(v, offset_j);
            // SAFETY: row and column are in [0, n), so the slot is below n^2 < 2^24: exact in
            // f32 and within i32.
            let slot: i32 = unsafe { (row as f32 * nf + column as f32).to_int_unchecked() };
            let slot = slot as u32;
            slots[k] = if within { slot } else { u32::MAX };
            invalid += u32::from(!finite);
            inside += u32::from(within);
        }
        self.batch_stamp_ns = stamp_ns;
        let mut deferred = 0u64;
        let gate = self.settings.mahalanobis_gate as f32;
        let gate2 = gate * gate;
        self.batch_open = true;
        // The cells borrowed apart from `self`, so that their length is known loop-invariant.
        let cells = &mut self.cells[..];
        for k in 0..len {
            let slot = slots[k];
            if slot == u32::MAX {
                continue;
            }
            let (z, variance_m2) = (heights[k], variances[k]);
            let cell = &mut cells[slot as usize];
            // The common case, an in-gate point of a seen cell, is added to the cell's pending
            // sums straight away: depth noise scatters neighbouring pixels over the cells on
            // either side of a boundary, so runs of one cell are short (2-3 points over the
            // stairs) and summing them first saved nothing. NaN (unseen) fails the gate.
            let innovation = z - cell.height_m;
            if innovation * innovation <= gate2 * (cell.variance_m2 + variance_m2) {
                cell.add_pending(weights[k], weighted_heights[k]);
                continue;
            }
            cell.touched = true;
            deferred +=
                u64::from(Self::outside_gate(cell, z, variance_m2, gate) == FuseOutcome::Deferred);
        }
        // Every point inside the window is fused or deferred.
        BlockOutcome {
            fused: u64::from(inside) - deferred,
            deferred,
            outside_map: (len as u64) - u64::from(invalid) - u64::from(inside),
            invalid: u64::from(invalid),
        }
    }

    /// Fuse one point at window cell `(di, dj)` (from the lower-left corner) into the batch of
    /// the cloud stamped `stamp_ns`, like [`Self::fuse_block`].
    pub fn accumulate_window(
        &mut self,
        di: u32,
        dj: u32,
        z: f32,
        variance_m2: f32,
        stamp_ns: u64,
    ) -> FuseOutcome {
        let n = self.settings.cells_per_side as i64;
        if i64::from(di) >= n || i64::from(dj) >= n {
            return FuseOutcome::OutsideMap;
        }
        let slot = self
            .slot(self.origin.0 + i64::from(di), self.origin.1 + i64::from(dj))
            .expect("inside the window");
        self.batch_stamp_ns = stamp_ns;
        self.accumulate(slot, z, variance_m2)
    }

    #[inline(always)]
    fn accumulate(&mut self, slot: usize, z: f32, variance_m2: f32) -> FuseOutcome {
        let min_variance = self.settings.min_variance_m2;
        let gate = self.settings.mahalanobis_gate as f32;
        let variance_m2 = variance_m2.max(min_variance);
        self.batch_open = true;
        let cell = &mut self.cells[slot];
        cell.touched = true;
        let innovation = z - cell.height_m;
        if innovation * innovation <= gate * gate * (cell.variance_m2 + variance_m2) {
            let w = 1.0 / variance_m2;
            cell.add_pending(w, w * z);
            return FuseOutcome::Updated;
        }
        Self::outside_gate(cell, z, variance_m2, gate)
    }

    /// A point of a batch that is not in the gate of its cell's estimate: the first observation
    /// of an unseen cell, or evidence for another surface.
    #[inline(never)]
    fn outside_gate(cell: &mut Cell, z: f32, variance_m2: f32, gate: f32) -> FuseOutcome {
        if cell.height_m.is_nan() {
            cell.height_m = z;
            cell.variance_m2 = variance_m2;
            cell.support = 1;
            return FuseOutcome::Initialised;
        }
        let support = cell
            .support
            .saturating_add(saturate_u16(cell.pending_count));
        let outcome = Self::defer(cell, z, variance_m2, gate, support);
        if outcome == FuseOutcome::Switched {
            // The accumulated points belonged to the surface just replaced.
            Self::clear_pending(cell);
        }
        outcome
    }

    fn clear_pending(cell: &mut Cell) {
        cell.pending_information = 0.0;
        cell.pending_weighted_height = 0.0;
        cell.pending_count = 0;
    }

    /// Apply every cell's accumulated points (see [`Self::fuse_block`]) and stamp the cells the
    /// batch touched.
    pub fn commit_batch(&mut self) {
        let min_variance = self.settings.min_variance_m2;
        let stamp_ns = self.batch_stamp_ns;
        for (cell, updated_ns) in self.cells.iter_mut().zip(&mut self.updated_ns) {
            if !cell.touched && cell.pending_count == 0 {
                continue;
            }
            *updated_ns = stamp_ns;
            cell.touched = false;
            if cell.pending_count > 0 {
                let prior = 1.0 / cell.variance_m2;
                let variance = 1.0 / (prior + cell.pending_information);
                cell.height_m = variance * (cell.height_m * prior + cell.pending_weighted_height);
                cell.variance_m2 = variance.max(min_variance);
                cell.support = cell
                    .support
                    .saturating_add(saturate_u16(cell.pending_count));
                Self::clear_pending(cell);
            }
        }
        self.batch_open = false;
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
    fn fuse_slot(&mut self, slot: usize, z: f32, variance_m2: f32) -> FuseOutcome {
        let min_variance = self.settings.min_variance_m2;
        let gate = self.settings.mahalanobis_gate as f32;
        let cell = &mut self.cells[slot];
        let variance_m2 = variance_m2.max(min_variance);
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
        let slot = self.slot(i, j)?;
        (!self.cells[slot].height_m.is_nan()).then_some(self.updated_ns[slot])
    }

    /// Ground-frame centre of world cell `(i, j)`.
    pub fn cell_centre_m(&self, i: i64, j: i64) -> (f64, f64) {
        self.world.cell_centre_m((i, j))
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
    fn the_footprint_prior_fills_only_unseen_cells_near_the_feet_with_their_plane() {
        // A 1 m window of 0.1 m cells centred on the origin; feet on the plane z = 0.1 + 0.2 x
        // at the corners of a 0.4 m square.
        let mut m = ElevationMap::new(settings(), 0.0, 0.0).unwrap();
        assert_eq!(m.fuse(0.05, 0.05, 0.5, 0.01, 1), FuseOutcome::Initialised);
        let feet: Vec<nalgebra::Vector3<f64>> =
            [(-0.2, -0.2), (0.2, -0.2), (0.2, 0.2), (-0.2, 0.2)]
                .iter()
                .map(|&(x, y)| nalgebra::Vector3::new(x, y, 0.1 + 0.2 * x))
                .collect();
        let filled = m.fill_footprint(&feet, 0.1, 1e-4, 7);
        // Cells whose centres lie within 0.1 m of the square [-0.2, 0.2]^2: centres at
        // -0.25..0.25 each way (6 x 6; the corner ones are 0.071 m off), less the observed one.
        assert_eq!(filled, 35);
        let (h, v) = m.cell_at(-0.25, 0.15).unwrap();
        assert!((h - (0.1 + 0.2 * -0.25)).abs() < 1e-6 && (v - 1e-4).abs() < 1e-9);
        assert_eq!(m.updated_ns(-3, 1), Some(7));
        // The camera's cell is kept; cells beyond the margin stay unknown.
        assert_eq!(m.cell_at(0.05, 0.05).unwrap().0, 0.5);
        assert_eq!(m.cell_at(0.35, 0.05), None);
        assert_eq!(m.cell_at(-0.45, -0.45), None);
        // Fewer than three feet fix no plane: nothing is invented.
        let mut empty = ElevationMap::new(settings(), 0.0, 0.0).unwrap();
        assert_eq!(empty.fill_footprint(&feet[..2], 0.1, 1e-4, 7), 0);
        assert_eq!(empty.observed_cells(), 0);
    }

    #[test]
    fn kalman_update_matches_the_hand_computation() {
        let mut m = ElevationMap::new(settings(), 0.0, 0.0).unwrap();
        assert_eq!(m.fuse(0.05, 0.05, 1.0, 0.04, 1), FuseOutcome::Initialised);
        // Second reading 1.2 with variance 0.04: gain 0.5, height 1.1, variance 0.02.
        assert_eq!(m.fuse(0.05, 0.05, 1.2, 0.04, 2), FuseOutcome::Updated);
        let (h, v) = m.cell_at(0.05, 0.05).unwrap();
        assert!((h - 1.1).abs() < 1e-6 && (v - 0.02).abs() < 1e-7);
        assert_eq!(m.updated_ns(0, 0), Some(2));
    }

    #[test]
    fn outliers_never_move_the_cell_but_a_new_surface_takes_over() {
        let mut m = ElevationMap::new(settings(), 0.0, 0.0).unwrap();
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
        let mut sequential = ElevationMap::new(settings(), 0.0, 0.0).unwrap();
        let mut batched = sequential.clone();
        let (di, dj) = (5, 5); // world cell (0, 0)
        sequential.fuse(0.05, 0.05, 0.10, 4e-4, 1);
        batched.accumulate_window(di, dj, 0.10, 4e-4, 1);
        // Inside the gate of the first estimate: a few points, then one far outlier.
        let points = [(0.12, 4e-4), (0.09, 1e-4), (0.11, 2e-4), (0.5, 1e-4)];
        for (z, r) in points {
            sequential.fuse(0.05, 0.05, z, r, 2);
            batched.accumulate_window(di, dj, z as f32, r, 2);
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
    fn a_block_places_points_like_single_fusion_and_counts_the_rest() {
        let mut single = ElevationMap::new(settings(), 0.3, -0.2).unwrap();
        single.recentre(0.31, -0.19);
        let mut block = single.clone();
        // Sensor 0.5 m up and shifted; identity rotation, so ground = sensor + t.
        let t = nalgebra::Vector3::new(0.02, -0.01, 0.5);
        let transform = block.grid_transform(&nalgebra::Matrix3::identity(), &t);
        let points = [
            (0.0, 0.0, -0.5),
            (0.011, -0.03, -0.49),
            (0.41, -0.37, -0.45),
            (-0.2, 0.3, -0.6),
            (f32::NAN, 0.0, 0.0),
            (0.0, f32::INFINITY, 0.0),
            (3.0, 0.0, -0.5),
            (0.0, -0.9, -0.5),
        ];
        let variance = 1e-4;
        let (mut x, mut y, mut z) = (vec![], vec![], vec![]);
        for &(px, py, pz) in &points {
            x.push(px);
            y.push(py);
            z.push(pz);
            single.fuse(
                f64::from(px) + t.x,
                f64::from(py) + t.y,
                f64::from(pz) + t.z,
                variance,
                7,
            );
        }
        let outcome = block.fuse_block(&transform, &x, &y, &z, &[variance; 8], 7);
        block.commit_batch();
        assert_eq!(
            outcome,
            BlockOutcome {
                fused: 4,
                deferred: 0,
                outside_map: 2,
                invalid: 2
            }
        );
        assert_eq!(block.observed_cells(), 3);
        for (i, j) in [(0, -1), (4, -4), (-2, 2)] {
            let (hs, vs) = single.cell(i, j).expect("single fusion saw it");
            let (hb, vb) = block.cell(i, j).expect("the block saw it");
            assert!(
                (hs - hb).abs() < 1e-6 && (vs - vb).abs() < 1e-9,
                "cell {i},{j}"
            );
            assert_eq!(block.updated_ns(i, j), Some(7));
        }
    }

    #[test]
    fn unseen_cells_stay_nan_and_outside_points_are_refused() {
        let mut m = ElevationMap::new(settings(), 0.0, 0.0).unwrap();
        assert_eq!(m.cell_at(0.25, -0.25), None);
        assert_eq!(m.fuse(5.0, 0.0, 0.0, 1e-4, 1), FuseOutcome::OutsideMap);
        assert_eq!(m.observed_cells(), 0);
        assert!(m.window_layers().all(|(h, v)| h.is_nan() && v.is_nan()));
    }

    #[test]
    fn moving_keeps_overlapping_cells_and_clears_the_rest() {
        let mut m = ElevationMap::new(settings(), 0.0, 0.0).unwrap();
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
