//! The map as the published message (foxglove.Grid layout, layers `height` and `variance`).

use hexapod_model::config::PerceptionConfig;
use hexapod_model::grid::GridGeometryError;
use hexapod_model::messages::{self, Grid, Header, Time};

use crate::ingest::{Mapper, NoiseModel};
use crate::map::{ElevationMap, MapSettings};
use crate::pose_history::PoseHistory;

/// The frame the map is published in.
pub use hexapod_model::messages::GROUND_FRAME as MAP_FRAME;

impl Mapper {
    /// A mapper with the settings of `perception.toml`, its window centred on `(x, y)`.
    pub fn from_config(
        config: &PerceptionConfig,
        centre_x_m: f64,
        centre_y_m: f64,
    ) -> Result<Self, GridGeometryError> {
        let cells_per_side = (config.map.size_m / config.map.cell_size_m).ceil() as usize;
        let settings = MapSettings {
            cell_m: config.map.cell_size_m,
            cells_per_side,
            mahalanobis_gate: config.fusion.mahalanobis_gate,
            min_variance_m2: config.fusion.min_variance_m2 as f32,
        };
        Ok(Mapper::new(
            ElevationMap::new(settings, centre_x_m, centre_y_m)?,
            PoseHistory::new((config.fusion.pose_history_s * 1e9) as u64),
            NoiseModel {
                sigma_at_1m_m: config.fusion.depth_sigma_at_1m_m,
            },
        ))
    }
}

impl ElevationMap {
    /// The window as an elevation map message: rows along y from the lower-left cell,
    /// NaN where unseen.
    pub fn to_message(&self, stamp_ns: u64, seq: u64) -> messages::ElevationMap {
        messages::ElevationMap(Grid::pack(
            Header::new(Time::from_nanos(stamp_ns), seq, MAP_FRAME),
            self.origin_m(),
            self.settings().cell_m,
            self.cells_per_side() as u32,
            ["height", "variance"],
            self.window_layers().map(|(h, v)| [h, v]),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hexapod_model::messages::Message;

    #[test]
    fn the_message_puts_each_cell_where_foxglove_reads_it() {
        let settings = MapSettings {
            cell_m: 0.5,
            cells_per_side: 4,
            mahalanobis_gate: 3.0,
            min_variance_m2: 1e-6,
        };
        let mut map = ElevationMap::new(settings, 0.0, 0.0).unwrap();
        // Window cells i, j in -2..2; origin corner (-1, -1). Cell (1, -2) is column 3, row 0.
        map.fuse(0.75, -0.75, 0.3, 1e-4, 7);
        let msg = map.to_message(7, 1);
        msg.validate().unwrap();
        assert_eq!((msg.0.pose.position.x, msg.0.pose.position.y), (-1.0, -1.0));
        let floats: Vec<f32> = msg
            .0
            .data
            .0
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
            .collect();
        assert_eq!(floats.len(), 4 * 4 * 2);
        let at = |col: usize, row: usize| floats[(row * 4 + col) * 2];
        assert!((at(3, 0) - 0.3).abs() < 1e-6);
        assert_eq!(floats.iter().filter(|v| !v.is_nan()).count(), 2);
    }
}
