//! Time for the stack's processes. Message stamps are nanoseconds since 1970. With a time scale
//! K (sim.toml's `time_scale`; only the simulated robot may have one other than 1), simulated
//! time runs K times as fast as the wall clock from a common origin (`time_origin_unix_ns`), so
//! that the stamps of every process agree, and every period (control cycle, heartbeats, sensor
//! rates) lasts 1/K of its simulated length in wall-clock time.

use std::time::{Duration, SystemTime, UNIX_EPOCH};

use hexapod_model::config::SimConfig;

/// Nanoseconds since 1970 by the wall clock.
pub fn wall_now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// Simulated time as a function of the wall clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Clock {
    scale: f64,
    origin_ns: u64,
}

impl Default for Clock {
    fn default() -> Self {
        Self::WALL
    }
}

impl Clock {
    /// The wall clock itself.
    pub const WALL: Clock = Clock {
        scale: 1.0,
        origin_ns: 0,
    };

    /// Simulated time `scale` times the wall clock's from `origin_ns`; `None` unless the scale
    /// is a positive number.
    pub fn scaled(scale: f64, origin_ns: u64) -> Option<Self> {
        (scale.is_finite() && scale > 0.0).then_some(Self { scale, origin_ns })
    }

    /// The clock of sim.toml (validated: its scale is positive).
    pub fn of_sim(config: &SimConfig) -> Self {
        Self::scaled(config.time_scale, config.time_origin_unix_ns).unwrap_or(Self::WALL)
    }

    pub fn scale(&self) -> f64 {
        self.scale
    }

    pub fn is_wall(&self) -> bool {
        self.scale == 1.0
    }

    /// Simulated nanoseconds at wall-clock `wall_ns`.
    pub fn at(&self, wall_ns: u64) -> u64 {
        let from_origin = wall_ns as f64 - self.origin_ns as f64;
        (self.origin_ns as f64 + from_origin * self.scale).max(0.0) as u64
    }

    /// Simulated nanoseconds now.
    pub fn now_ns(&self) -> u64 {
        if self.is_wall() {
            wall_now_ns()
        } else {
            self.at(wall_now_ns())
        }
    }

    /// How long a simulated duration lasts by the wall clock.
    pub fn wall(&self, simulated: Duration) -> Duration {
        simulated.div_f64(self.scale)
    }

    /// The simulated duration of a wall-clock one.
    pub fn simulated(&self, wall: Duration) -> Duration {
        wall.mul_f64(self.scale)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scaled_time_runs_k_times_as_fast_from_the_origin() {
        let c = Clock::scaled(4.0, 1_000).unwrap();
        assert_eq!(c.at(1_000), 1_000);
        assert_eq!(c.at(1_250), 2_000);
        assert_eq!(c.wall(Duration::from_millis(4)), Duration::from_millis(1));
        assert_eq!(
            c.simulated(Duration::from_millis(3)),
            Duration::from_millis(12)
        );
        // Two processes with the same origin agree on the stamp of the same instant.
        let other = Clock::scaled(4.0, 1_000).unwrap();
        assert_eq!(other.at(987_654_321), c.at(987_654_321));
        assert_eq!(Clock::WALL.at(123_456), 123_456);
        assert!(Clock::scaled(0.0, 0).is_none());
        assert!(Clock::scaled(f64::NAN, 0).is_none());
        assert!(Clock::scaled(-1.0, 0).is_none());
    }

    #[test]
    fn the_wall_clock_is_the_system_time() {
        let before = wall_now_ns();
        let now = Clock::WALL.now_ns();
        assert!(now >= before && now - before < 1_000_000_000);
    }
}
