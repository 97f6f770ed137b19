//! Exact ray casting against the bilinear surface of a height field.
//!
//! The ray's ground track is walked patch by patch (a patch spans four neighbouring cell
//! centres), Amanatides-Woo style. Within a patch the bilinear height is
//! `h = h00 + a fu + b fv + d fu fv` and the ray is linear in t, so `ray_z(t) - h(t)` is a
//! quadratic whose smallest root in the patch's t-interval is the hit. Blocks of
//! [`BLOCK`] x [`BLOCK`] patches that the ray passes wholly above their highest corner are
//! crossed in one step: the bilinear surface never rises above its corners, so the hit is the
//! same as walking every patch, found in far fewer steps over steps and obstacles.

use nalgebra::Vector3;

use crate::HeightField;

/// A ray hit: distance along the (unit or not) direction, and the point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Ray parameter: `point = origin + t * direction`.
    pub t: f64,
    pub point: Vector3<f64>,
}

/// Patches per block side of the ray's coarse walk.
pub(crate) const BLOCK: usize = 8;

/// The highest known corner of each block of patches (`BLOCK` x `BLOCK`; the last row and
/// column of blocks may be smaller), row-major from the south; NEG_INFINITY without data.
pub(crate) fn block_maxima(cols: usize, rows: usize, heights_m: &[f64]) -> Vec<f64> {
    let (blocks_c, blocks_r) = ((cols - 1).div_ceil(BLOCK), (rows - 1).div_ceil(BLOCK));
    let mut maxima = vec![f64::NEG_INFINITY; blocks_c * blocks_r];
    // A cell is a corner of the patches on both sides of it: of up to four blocks.
    for r in 0..rows {
        let block_rows = [r.saturating_sub(1) / BLOCK, r.min(rows - 2) / BLOCK];
        for c in 0..cols {
            let h = heights_m[r * cols + c];
            if h.is_nan() {
                continue;
            }
            let block_cols = [c.saturating_sub(1) / BLOCK, c.min(cols - 2) / BLOCK];
            for br in block_rows {
                for bc in block_cols {
                    let m = &mut maxima[br * blocks_c + bc];
                    *m = m.max(h);
                }
            }
        }
    }
    maxima
}

/// Smallest root of `a t^2 + b t + c` in `[lo, hi]`.
fn smallest_root(a: f64, b: f64, c: f64, lo: f64, hi: f64) -> Option<f64> {
    const EPS: f64 = 1e-12;
    let in_range = |t: f64| (t >= lo - EPS && t <= hi + EPS).then_some(t.clamp(lo, hi));
    let scale = a.abs().max(b.abs()).max(c.abs()).max(1.0);
    if a.abs() <= 1e-14 * scale {
        if b.abs() <= 1e-300 {
            return None;
        }
        return in_range(-c / b);
    }
    let disc = b * b - 4.0 * a * c;
    if disc < 0.0 {
        return None;
    }
    // Numerically stable pair of roots.
    let q = -0.5 * (b + b.signum() * disc.sqrt());
    let (r1, r2) = if q == 0.0 { (0.0, 0.0) } else { (q / a, c / q) };
    let (first, second) = if r1 <= r2 { (r1, r2) } else { (r2, r1) };
    in_range(first).or_else(|| in_range(second))
}

impl HeightField {
    /// The first intersection of the ray `origin + t * direction`, `0 <= t <= max_t`, with the
    /// terrain surface, or `None` (no hit, outside the grid, or only cells without data).
    pub fn raycast(
        &self,
        origin: &Vector3<f64>,
        direction: &Vector3<f64>,
        max_t: f64,
    ) -> Option<Hit> {
        self.cast(origin, direction, max_t, true)
    }

    /// [`Self::raycast`] walking every patch under the ray, never a block at once: the
    /// reference the block walk is tested and benchmarked against.
    pub fn raycast_every_patch(
        &self,
        origin: &Vector3<f64>,
        direction: &Vector3<f64>,
        max_t: f64,
    ) -> Option<Hit> {
        self.cast(origin, direction, max_t, false)
    }

    /// The walk of [`Self::raycast`], with or without crossing high-clear blocks at once.
    fn cast(
        &self,
        origin: &Vector3<f64>,
        direction: &Vector3<f64>,
        max_t: f64,
        skip_blocks: bool,
    ) -> Option<Hit> {
        let cell = self.cell_m;
        let (u0, v0) = self.grid_coords(origin.x, origin.y);
        let (du, dv) = (direction.x / cell, direction.y / cell);
        let (max_u, max_v) = ((self.cols - 1) as f64, (self.rows - 1) as f64);

        // Clip the ray's track to the grid's rectangle [0, max_u] x [0, max_v].
        let (mut t_enter, mut t_exit) = (0.0f64, max_t);
        for (p, d, hi) in [(u0, du, max_u), (v0, dv, max_v)] {
            if d.abs() < 1e-300 {
                if p < 0.0 || p > hi {
                    return None;
                }
            } else {
                let (ta, tb) = ((0.0 - p) / d, (hi - p) / d);
                t_enter = t_enter.max(ta.min(tb));
                t_exit = t_exit.min(ta.max(tb));
            }
        }
        // Nothing can be hit above the highest cell: start where the ray comes down to it.
        if origin.z > self.max_height_m {
            if direction.z >= 0.0 {
                return None;
            }
            t_enter = t_enter.max((self.max_height_m - origin.z) / direction.z);
        }
        if t_enter > t_exit {
            return None;
        }

        // Walk the patches.
        let start_u = u0 + du * t_enter;
        let start_v = v0 + dv * t_enter;
        let (mut c, mut r) = self.patch(start_u.clamp(0.0, max_u), start_v.clamp(0.0, max_v))?;
        let step_c: i64 = if du > 0.0 { 1 } else { -1 };
        let step_r: i64 = if dv > 0.0 { 1 } else { -1 };
        let next_boundary = |index: usize, step: i64, p: f64, d: f64| -> f64 {
            if d.abs() < 1e-300 {
                return f64::INFINITY;
            }
            let boundary = if step > 0 {
                index as f64 + 1.0
            } else {
                index as f64
            };
            (boundary - p) / d
        };
        let blocks_c = (self.cols - 1).div_ceil(BLOCK);
        // The last patch of a block along an axis, the way the ray goes.
        let block_edge = |index: usize, step: i64, patches: usize| -> usize {
            let block = index / BLOCK;
            if step > 0 {
                ((block + 1) * BLOCK).min(patches) - 1
            } else {
                block * BLOCK
            }
        };
        // The patch range of a block along an axis.
        let block_range = |index: usize, patches: usize| -> (usize, usize) {
            let block = index / BLOCK;
            (block * BLOCK, ((block + 1) * BLOCK).min(patches) - 1)
        };
        // The next patch index along an axis of `cells` cells, `None` off the grid.
        let advance = |index: usize, step: i64, cells: usize| -> Option<usize> {
            let next = index as i64 + step;
            (0..=cells as i64 - 2)
                .contains(&next)
                .then_some(next as usize)
        };
        // A block found low enough to walk is walked to its end unless the ray rises (it
        // can then pass over what is left of it).
        let mut walking_block = None;
        let mut t = t_enter;
        loop {
            let block = (c / BLOCK, r / BLOCK);
            if skip_blocks && (walking_block != Some(block) || direction.z > 0.0) {
                let edge_c = block_edge(c, step_c, self.cols - 1);
                let edge_r = block_edge(r, step_r, self.rows - 1);
                let t_block_c = next_boundary(edge_c, step_c, u0, du);
                let t_block_r = next_boundary(edge_r, step_r, v0, dv);
                let t_block = t_block_c.min(t_block_r).min(t_exit);
                let z_min = (origin.z + direction.z * t).min(origin.z + direction.z * t_block);
                let highest = self.block_max_m[block.1 * blocks_c + block.0];
                if z_min > highest {
                    if t_block >= t_exit {
                        return None;
                    }
                    t = t_block;
                    // Into the next block across the face the ray leaves by; along the other
                    // axis it is still within this block's range.
                    if t_block_c <= t_block_r {
                        c = advance(edge_c, step_c, self.cols)?;
                        let (lo, hi) = block_range(r, self.rows - 1);
                        r = ((v0 + dv * t).floor().max(0.0) as usize).clamp(lo, hi);
                    } else {
                        r = advance(edge_r, step_r, self.rows)?;
                        let (lo, hi) = block_range(c, self.cols - 1);
                        c = ((u0 + du * t).floor().max(0.0) as usize).clamp(lo, hi);
                    }
                    continue;
                }
                walking_block = Some(block);
            }
            let t_next_c = next_boundary(c, step_c, u0, du);
            let t_next_r = next_boundary(r, step_r, v0, dv);
            let t_leave = t_next_c.min(t_next_r).min(t_exit);
            if let Some(hit) =
                self.intersect_patch(c, r, origin, direction, u0, v0, du, dv, t, t_leave)
            {
                return Some(hit);
            }
            if t_leave >= t_exit {
                return None;
            }
            t = t_leave;
            if t_next_c <= t_next_r {
                c = advance(c, step_c, self.cols)?;
            } else {
                r = advance(r, step_r, self.rows)?;
            }
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn intersect_patch(
        &self,
        c: usize,
        r: usize,
        origin: &Vector3<f64>,
        direction: &Vector3<f64>,
        u0: f64,
        v0: f64,
        du: f64,
        dv: f64,
        t_lo: f64,
        t_hi: f64,
    ) -> Option<Hit> {
        let [h00, h10, h01, h11] = self.corners(c, r);
        if [h00, h10, h01, h11].iter().any(|h| h.is_nan()) {
            return None;
        }
        // Quick reject: the ray stays above the patch's highest corner.
        let z_lo = origin.z + direction.z * t_lo;
        let z_hi = origin.z + direction.z * t_hi;
        if z_lo.min(z_hi) > h00.max(h10).max(h01).max(h11) {
            return None;
        }
        let (a, b, d) = (h10 - h00, h01 - h00, h00 - h10 - h01 + h11);
        let (pu, pv) = (u0 - c as f64, v0 - r as f64);
        // f(t) = ray_z(t) - h(fu(t), fv(t)), fu = pu + du t, fv = pv + dv t.
        let qa = -d * du * dv;
        let qb = direction.z - a * du - b * dv - d * (pu * dv + pv * du);
        let qc = origin.z - h00 - a * pu - b * pv - d * pu * pv;
        let t = smallest_root(qa, qb, qc, t_lo, t_hi)?;
        Some(Hit {
            t,
            point: origin + direction * t,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A terrain of blocks and steps, with some cells without data, on a 0.02 m grid: 70 x 50
    /// cells, so several blocks along each axis and partial blocks at the far edges.
    fn blocky(seed: u64) -> HeightField {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let bumps: Vec<(f64, f64, f64, f64)> = (0..6)
            .map(|_| {
                (
                    rng.random_range(0.0..1.4),
                    rng.random_range(0.0..1.0),
                    rng.random_range(0.05..0.3),
                    rng.random_range(0.0..0.25),
                )
            })
            .collect();
        let holes: Vec<(usize, usize)> = (0..8)
            .map(|_| (rng.random_range(0..70), rng.random_range(0..50)))
            .collect();
        let mut heights = Vec::new();
        for r in 0..50 {
            for c in 0..70 {
                let (x, y) = (c as f64 * 0.02, r as f64 * 0.02);
                let h = 0.15 * (x / 0.35).floor()
                    + bumps
                        .iter()
                        .filter(|(bx, by, size, _)| {
                            (x - bx).abs() < *size && (y - by).abs() < *size
                        })
                        .map(|b| b.3)
                        .fold(0.0, f64::max);
                heights.push(if holes.contains(&(c, r)) { f64::NAN } else { h });
            }
        }
        HeightField::new(0.0, 0.0, 0.02, 70, 50, heights).unwrap()
    }

    #[test]
    fn each_block_holds_the_highest_known_corner_of_its_patches() {
        let t = blocky(3);
        let blocks_c = (t.cols - 1).div_ceil(BLOCK);
        let mut expected = vec![f64::NEG_INFINITY; t.block_max_m.len()];
        for r in 0..t.rows - 1 {
            for c in 0..t.cols - 1 {
                for h in t.corners(c, r) {
                    if !h.is_nan() {
                        let m = &mut expected[(r / BLOCK) * blocks_c + c / BLOCK];
                        *m = m.max(h);
                    }
                }
            }
        }
        // 69 x 49 patches in blocks of 8: 9 x 7 blocks, the last of each row and column short.
        assert_eq!(BLOCK, 8);
        assert_eq!(t.block_max_m.len(), 63);
        assert_eq!(t.block_max_m, expected);
    }

    proptest! {
        /// Crossing blocks at once finds exactly the hit of the patch-by-patch walk.
        #[test]
        fn skipping_high_clear_blocks_finds_the_same_hit(
            seed in 0u64..20,
            x in -0.3f64..1.7, y in -0.3f64..1.3, z in -0.1f64..1.5,
            yaw in -3.2f64..3.2, pitch in -1.55f64..1.2,
        ) {
            let t = blocky(seed);
            let origin = Vector3::new(x, y, z);
            let direction = Vector3::new(
                pitch.cos() * yaw.cos(),
                pitch.cos() * yaw.sin(),
                pitch.sin(),
            );
            let fast = t.cast(&origin, &direction, 3.0, true);
            let plain = t.cast(&origin, &direction, 3.0, false);
            match (fast, plain) {
                (None, None) => {}
                (Some(a), Some(b)) => prop_assert!((a.t - b.t).abs() < 1e-9, "{a:?} vs {b:?}"),
                other => prop_assert!(false, "{other:?}"),
            }
        }
    }

    #[test]
    fn a_vertical_ray_lands_on_the_bilinear_height() {
        let t = HeightField::new(0.0, 0.0, 1.0, 2, 2, vec![0.0, 1.0, 1.0, 0.0]).unwrap();
        let hit = t
            .raycast(
                &Vector3::new(0.25, 0.25, 5.0),
                &Vector3::new(0.0, 0.0, -1.0),
                10.0,
            )
            .unwrap();
        assert!((hit.point.z - 0.375).abs() < 1e-12);
        assert!((hit.t - (5.0 - 0.375)).abs() < 1e-12);
    }

    #[test]
    fn an_oblique_ray_hits_a_step_face_at_the_computed_point() {
        // Flat at 0 for x < 1, 0.2 beyond, on a 0.1 m grid: the riser is the patch x in [0.9, 1.0].
        let t = HeightField::from_fn(
            0.0,
            -1.0,
            0.1,
            31,
            21,
            |x, _| {
                if x < 0.95 {
                    0.0
                } else {
                    0.2
                }
            },
        )
        .unwrap();
        // A horizontal ray at z = 0.1 towards +x meets the riser where 0.2 * (x - 0.9) / 0.1 = 0.1.
        let hit = t
            .raycast(
                &Vector3::new(0.2, 0.0, 0.1),
                &Vector3::new(1.0, 0.0, 0.0),
                5.0,
            )
            .unwrap();
        assert!((hit.point.x - 0.95).abs() < 1e-12, "{hit:?}");
        // Above the step top nothing is hit.
        assert!(t
            .raycast(
                &Vector3::new(0.2, 0.0, 0.25),
                &Vector3::new(1.0, 0.0, 0.0),
                5.0
            )
            .is_none());
    }

    #[test]
    fn rays_outside_the_grid_or_too_short_miss() {
        let t = HeightField::from_fn(0.0, 0.0, 0.1, 11, 11, |_, _| 0.0).unwrap();
        let down = Vector3::new(0.0, 0.0, -1.0);
        assert!(t
            .raycast(&Vector3::new(2.0, 0.5, 1.0), &down, 5.0)
            .is_none());
        assert!(t
            .raycast(&Vector3::new(0.5, 0.5, 1.0), &down, 0.5)
            .is_none());
        assert!(t
            .raycast(&Vector3::new(0.5, 0.5, 1.0), &down, 1.5)
            .is_some());
        // Entering the grid from outside.
        let hit = t
            .raycast(
                &Vector3::new(-1.0, 0.5, 1.0),
                &Vector3::new(1.0, 0.0, -0.5),
                10.0,
            )
            .unwrap();
        assert!((hit.point.x - 1.0).abs() < 1e-12 && hit.point.z.abs() < 1e-12);
    }
}
