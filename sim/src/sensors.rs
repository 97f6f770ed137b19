//! The simulated robot's sensors as a core: at which control cycle each one reads (the IMU and
//! the depth camera at sim.toml's rates, the ground truth at 50 Hz; the world's contact solve,
//! and with it every screw's load and drive current, runs every cycle) and the messages they make of the plant: the IMU with its noise, the camera's frame
//! requests, the truth with the world's own checks, each numbered as published. The shell renders
//! the frames on its own thread and publishes; the times come in.

use hexapod_model::config::ConfigSet;
use hexapod_model::messages::{Header, Imu, SimTruth, Time, BODY_FRAME, GROUND_FRAME};
use hexapod_model::{BodyPose, YawPitchRoll};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use thiserror::Error;

use crate::plant::{Plant, WorldEvents};

/// The truth's publication.
pub const TRUTH_HZ: f64 = 50.0;

#[derive(Debug, Clone, PartialEq, Error)]
#[error("sim.toml imu.orientation_noise_rad {0}: give a finite standard deviation")]
pub struct SensorError(pub f64);

/// A frame for the camera to render: the body pose it sees from, its exposure time and number.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameRequest {
    pub body: BodyPose,
    pub stamp_ns: u64,
    pub seq: u64,
}

/// What the sensors read at one cycle.
#[derive(Debug, Default)]
pub struct Readings {
    pub imu: Option<Imu>,
    pub frame: Option<FrameRequest>,
    pub truth: Option<Box<SimTruth>>,
}

/// The sensors' schedule and state.
#[derive(Debug)]
pub struct Sensors {
    imu_every: u64,
    camera_every: u64,
    truth_every: u64,
    noise: Normal<f64>,
    /// The true IMU's bias on yaw, pitch and roll.
    bias_rad: [f64; 3],
    rng: ChaCha8Rng,
    imu_seq: u64,
    frame_seq: u64,
    truth_seq: u64,
}

impl Sensors {
    /// The sensors of `set` (robot.toml's cycle rate, sim.toml's IMU and camera), the IMU's
    /// noise seeded from the terrain's seed, its bias the true robot's `imu_bias_rad`.
    pub fn new(set: &ConfigSet, imu_bias_rad: [f64; 3]) -> Result<Self, SensorError> {
        let cycle_hz = set.robot.drives.cycle_hz;
        let every = |hz: f64| ((cycle_hz / hz).round() as u64).max(1);
        let sigma = set.sim.imu.orientation_noise_rad.max(0.0);
        Ok(Self {
            imu_every: every(set.sim.imu.rate_hz),
            camera_every: every(set.sim.camera.rate_hz),
            truth_every: every(TRUTH_HZ),
            noise: Normal::new(0.0, sigma).map_err(|_| SensorError(sigma))?,
            bias_rad: imu_bias_rad,
            rng: ChaCha8Rng::seed_from_u64(set.sim.terrain.seed ^ 0x1A0),
            imu_seq: 0,
            frame_seq: 0,
            truth_seq: 0,
        })
    }

    /// What the sensors read of `plant` after `cycle`, at `stamp_ns`.
    pub fn read(&mut self, plant: &mut Plant, cycle: u64, stamp_ns: u64) -> Readings {
        let truth_due = cycle % self.truth_every == 0;
        // Taken before the observation is borrowed; each reaches one truth message.
        let events = if truth_due {
            plant.take_events()
        } else {
            WorldEvents::default()
        };
        let mut readings = Readings::default();
        let Some(o) = plant.observation() else {
            return readings;
        };
        let stamp = Time::from_nanos(stamp_ns);
        if cycle % self.imu_every == 0 {
            let ypr = o.body.orientation;
            self.imu_seq += 1;
            readings.imu = Some(Imu {
                header: Header::new(stamp, self.imu_seq, BODY_FRAME),
                orientation: YawPitchRoll::new(
                    ypr.yaw_rad + self.bias_rad[0] + self.noise.sample(&mut self.rng),
                    ypr.pitch_rad + self.bias_rad[1] + self.noise.sample(&mut self.rng),
                    ypr.roll_rad + self.bias_rad[2] + self.noise.sample(&mut self.rng),
                ),
            });
        }
        if cycle % self.camera_every == 0 {
            readings.frame = Some(FrameRequest {
                body: o.body,
                stamp_ns,
                seq: self.frame_seq + 1,
            });
        }
        if truth_due {
            self.truth_seq += 1;
            readings.truth = Some(Box::new(SimTruth {
                header: Header::new(stamp, self.truth_seq, GROUND_FRAME),
                body_pose: o.body,
                feet_m: o.feet_m.map(|f| [f.x, f.y, f.z]),
                contacts: o.contacts,
                stability_margin_m: if o.stability_margin_m.is_finite() {
                    o.stability_margin_m
                } else {
                    -1.0
                },
                on_stand: o.on_stand,
                screws_m: plant.screw_lengths(),
                screw_loads_n: o.screw_loads_n,
                collisions: o.checks.collisions.clone(),
                penetration_m: o.checks.penetration_m.max(0.0),
                screw_violations: o.checks.screw_violations.clone(),
                edge_touchdowns: events.edge_touchdowns,
                slips: events.slips,
                slid_m: events.slid_m,
                failure: plant.failure().map(|e| e.to_string()),
            }));
        }
        readings
    }

    /// The camera took the last frame request (a busy camera drops it): the clouds are
    /// numbered as published.
    pub fn frame_taken(&mut self) {
        self.frame_seq += 1;
    }
}
