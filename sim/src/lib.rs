//! Sim: the robot's hardware in simulation: the depth camera, the quasi-static robot in its
//! terrain world (`world`), the true robot that differs from the model (`truth`), and the simulated drives (`simdrive` binary, `hexapod-sim`).

pub mod camera;
pub mod node;
pub mod plant;
pub mod sensors;
pub mod truth;
pub mod world;

#[cfg(test)]
pub(crate) mod test_model;

pub use camera::DepthCamera;
pub use truth::{TrueRobot, TruthError};
pub use world::{Observation, World, WorldError};

/// The simulated drives' plant clock: each step integrates the time that really passed since
/// the last, so that a late cycle does not slow the plant, capped at ten periods so that a
/// stalled process does not jump.
#[derive(Debug, Clone, Copy)]
pub struct PlantClock {
    last: std::time::Instant,
    period: std::time::Duration,
}

impl PlantClock {
    pub fn new(start: std::time::Instant, period: std::time::Duration) -> Self {
        Self {
            last: start,
            period,
        }
    }

    /// Seconds to integrate now.
    pub fn step_s(&mut self) -> f64 {
        let now = std::time::Instant::now();
        let dt = now.duration_since(self.last).min(self.period * 10);
        self.last = now;
        dt.as_secs_f64()
    }
}
