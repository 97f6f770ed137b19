//! The terrain under each swing foot, read once per step from the map along the foot's
//! advancing plane.

use super::*;

/// The terrain under a swing foot along its advancing plane, binned: the highest mapped cell
/// within the foot's radius of any point of each bin (`None`: unknown there).
pub(super) struct FootStrip {
    bin_m: f64,
    max_height_m: Vec<Result<f64, (f64, f64)>>,
}

impl FootStrip {
    pub(super) fn new(map: &TerrainMap, profile: &TerrainProfile, foot_radius_m: f64) -> Self {
        let bin_m = map.cell_m() / 2.0;
        let bins = (profile.length_m / bin_m).ceil() as usize + 1;
        let max_height_m = (0..bins)
            .map(|k| {
                let p = profile.start_m + profile.direction * ((k as f64 + 0.5) * bin_m);
                map.max_height_in_disc(p.x, p.y, foot_radius_m + bin_m / 2.0)
            })
            .collect();
        Self {
            bin_m,
            max_height_m,
        }
    }

    pub(super) fn bin(&self, s: f64) -> usize {
        ((s / self.bin_m).floor().max(0.0) as usize).min(self.max_height_m.len() - 1)
    }

    pub(super) fn at(&self, s: f64) -> Result<f64, (f64, f64)> {
        self.max_height_m[self.bin(s)]
    }

    /// The highest of [`Self::at`] over `s0 <= s <= s1`.
    pub(super) fn max_over(&self, s0: f64, s1: f64) -> Result<f64, (f64, f64)> {
        self.max_height_m[self.bin(s0)..=self.bin(s1)]
            .iter()
            .try_fold(f64::NEG_INFINITY, |a, h| h.map(|h| a.max(h)))
    }
}
