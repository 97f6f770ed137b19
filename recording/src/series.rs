//! The time series of a recorded walk, for `hexapod plot`: the simulator's ground truth when the
//! recording has it, else the servo's robot states (a real robot); and the last elevation map,
//! for the terrain profile.

use hexapod_model::messages::{self, ElevationMap, Message, RobotState, SimTruth};
use hexapod_planner::TerrainMap;

use crate::record::Recorded;
use crate::RecordingError;

/// Time series of one walk.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Series {
    /// Seconds from the first sample.
    pub t_s: Vec<f64>,
    pub body_m: Vec<[f64; 3]>,
    /// World foot positions, legs 1-6 (empty from robot states: they carry body-frame feet).
    pub feet_m: Vec<[[f64; 3]; 6]>,
    pub screws_m: Vec<[[f64; 3]; 6]>,
    /// Stability margin over the support polygon, `(t_s, margin_m)`: ground truth only, and
    /// not while the body is held on its stand (the margin is no support's there).
    pub margin_m: Vec<(f64, f64)>,
    /// `true`: from the simulator's ground truth.
    pub truth: bool,
}

/// The series of a recording and its last elevation map.
pub fn series_of(samples: &[Recorded]) -> Result<(Series, Option<TerrainMap>), RecordingError> {
    let schema = |s: &Recorded| s.encoding.split_once(';').map(|(_, n)| n.to_owned());
    let has_truth = samples
        .iter()
        .any(|s| schema(s).as_deref() == Some(SimTruth::SCHEMA));
    let mut series = Series {
        truth: has_truth,
        ..Series::default()
    };
    let t0 = samples.first().map_or(0, |s| s.log_time_ns);
    let mut map = None;
    for sample in samples {
        let name = schema(sample);
        let t_s = sample.log_time_ns.saturating_sub(t0) as f64 / 1e9;
        match name.as_deref() {
            Some(SimTruth::SCHEMA) => {
                let Ok(truth) = messages::decode::<SimTruth>(&sample.payload, name.as_deref())
                else {
                    continue;
                };
                series.t_s.push(t_s);
                series.body_m.push(truth.body_pose.position_m);
                series.feet_m.push(truth.feet_m);
                series.screws_m.push(truth.screws_m);
                if !truth.on_stand {
                    series.margin_m.push((t_s, truth.stability_margin_m));
                }
            }
            Some(RobotState::SCHEMA) if !has_truth => {
                let Ok(state) = messages::decode::<RobotState>(&sample.payload, name.as_deref())
                else {
                    continue;
                };
                series.t_s.push(t_s);
                series.body_m.push(state.body_pose.position_m);
                series.screws_m.push(state.screws_m);
            }
            Some(ElevationMap::SCHEMA) => {
                if let Ok(m) = messages::decode::<ElevationMap>(&sample.payload, name.as_deref()) {
                    map = TerrainMap::from_message(&m).ok();
                }
            }
            _ => {}
        }
    }
    if series.t_s.is_empty() {
        return Err(RecordingError::NothingToPlot);
    }
    Ok((series, map))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_stand_is_not_in_the_margin() {
        // Truth samples on the stand (three feet down, a margin of 0.45 m that is no
        // support's), then standing free: only the free samples are margins.
        let truth = |on_stand: bool, margin_m: f64| SimTruth {
            on_stand,
            ..crate::testing::truth_with(margin_m, [true; 6], 0)
        };
        let samples: Vec<Recorded> = [(true, 0.45), (true, -1.0), (false, 0.2), (false, 0.18)]
            .iter()
            .enumerate()
            .map(|(k, &(on_stand, m))| Recorded {
                topic: "hexapod/r1/sim/truth".into(),
                encoding: format!("application/json;{}", SimTruth::SCHEMA),
                log_time_ns: k as u64 * 1_000_000_000,
                payload: messages::encode(&truth(on_stand, m)).into(),
            })
            .collect();
        let (series, _) = series_of(&samples).unwrap();
        assert_eq!(series.t_s.len(), 4);
        assert_eq!(series.margin_m, [(2.0, 0.2), (3.0, 0.18)]);
    }
}
