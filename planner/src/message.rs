//! The planner's outputs as messages: the step plan, and the debug layers (the footstep cost map
//! over the search windows, candidate and chosen footholds, trapezoids).

use hexapod_model::grid::CellBox;
use hexapod_model::messages::{
    CostMap, Footholds, Grid, Header, StepPlan, TerrainProfiles, Time, GROUND_FRAME,
};

use crate::cost::FootstepCost;
use crate::map::TerrainMap;
use crate::planner::StepOutcome;

/// Cells of margin around the search windows in the cost map.
const COST_MAP_MARGIN_CELLS: i64 = 4;

impl StepOutcome {
    /// All the messages of a published step.
    pub fn messages(
        &self,
        map: &TerrainMap,
        cost: &FootstepCost,
        stamp_ns: u64,
        seq: u64,
        step_index: u64,
    ) -> (StepPlan, Footholds, TerrainProfiles, CostMap) {
        let timestamp = Time::from_nanos(stamp_ns);
        let footholds = Footholds {
            header: Header::new(timestamp, seq, GROUND_FRAME),
            step_index,
            legs: self.foothold_report(),
        };
        let profiles = TerrainProfiles {
            header: Header::new(timestamp, seq, GROUND_FRAME),
            step_index,
            legs: self.trapezoid_report(),
        };
        (
            self.step_plan(stamp_ns, seq, step_index),
            footholds,
            profiles,
            self.cost_map(map, cost, stamp_ns, seq),
        )
    }

    /// J (eq. 14) over the bounding box of the three search windows: infinite where infeasible,
    /// NaN where the terrain is unknown.
    pub fn cost_map(
        &self,
        map: &TerrainMap,
        cost: &FootstepCost,
        stamp_ns: u64,
        seq: u64,
    ) -> CostMap {
        let (mut c0, mut r0, mut c1, mut r1) = (i64::MAX, i64::MAX, i64::MIN, i64::MIN);
        for s in &self.searches {
            let (c, r) = map.index_of(s.centre_m.x, s.centre_m.y);
            let b = cost.search_box;
            c0 = c0.min(c - b.x_cells);
            c1 = c1.max(c + b.x_cells);
            r0 = r0.min(r - b.y_cells);
            r1 = r1.max(r + b.y_cells);
        }
        let m = COST_MAP_MARGIN_CELLS;
        let (c0, r0, c1, r1) = (c0 - m, r0 - m, c1 + m, r1 + m);
        let region = CellBox::spanning((c0, r0), (c1, r1));
        let cols = region.size().0 as u32;
        let values = region.map(|(col, row)| {
            if map.height(col, row).is_none() {
                [f32::NAN]
            } else {
                [cost.cost(map, col, row) as f32]
            }
        });
        let (x, y) = map.cell_centre_m(c0, r0);
        let half = map.cell_m() / 2.0;
        CostMap(Grid::pack(
            Header::new(Time::from_nanos(stamp_ns), seq, GROUND_FRAME),
            (x - half, y - half),
            map.cell_m(),
            cols,
            ["cost"],
            values,
        ))
    }
}
