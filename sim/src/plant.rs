//! The simulated drives of every bus and the world their screws move, advanced cycle by cycle
//! as the buses' SYNCs come. A drive in cyclic synchronous position mode takes one step of its
//! interpolation per SYNC; frames that piled up while the sim process was descheduled (a busy
//! machine) are therefore applied one SYNC at a time, the drives stepping one period and the
//! world being observed between consecutive SYNCs, as the real drives and robot would have
//! moved meanwhile. Applying them all at once instead would latch only the last target, jump the
//! screws by the whole stall (a following error) and touch feet down below the terrain. Pure:
//! frames and elapsed time in, frames and observations out.

use hexapod_bridge::canopen::Function;
use hexapod_bridge::simdrive::SimDrive;
use hexapod_bridge::CanFrame;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::world::{Observation, World, WorldError};
use hexapod_model::Screws;

/// The drives of one bus: each with the leg index and screw index it moves.
pub type BusDrives = Vec<(SimDrive, usize, usize)>;

/// Every bus's drives and the world.
#[derive(Debug)]
pub struct Plant {
    buses: Vec<BusDrives>,
    world: World,
    period_s: f64,
    observation: Option<Observation>,
    failure: Option<WorldError>,
    events: WorldEvents,
    replayed_cycles: u64,
    /// The drives' current noise.
    noise: ChaCha8Rng,
}

/// What the world saw happen between two truths, each leg once per observation it happened in.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct WorldEvents {
    /// Legs that touched down on an edge or a steep cell.
    pub edge_touchdowns: Vec<u8>,
    /// Legs whose foot slipped.
    pub slips: Vec<u8>,
    /// How far each foot slid, metres.
    pub slid_m: [f64; 6],
}

/// What one call of [`Plant::cycle`] sends and how many SYNC periods it replayed.
#[derive(Debug, Default)]
pub struct CycleOutput {
    /// Frames to send, per bus, in order.
    pub frames: Vec<Vec<CanFrame>>,
    /// Periods stepped for SYNCs beyond the first in this cycle.
    pub replayed: usize,
}

/// Whether `frame` is the SYNC.
pub fn is_sync(frame: &CanFrame) -> bool {
    matches!(Function::of(frame.id()), Some((Function::Sync, _)))
}

impl Plant {
    /// `buses[b]` are the drives of bus `b`; `period_s` is the SYNC period.
    pub fn new(buses: Vec<BusDrives>, world: World, period_s: f64) -> Self {
        Self {
            noise: ChaCha8Rng::seed_from_u64(world.robot().seed ^ 0xC0_11E5),
            buses,
            world,
            period_s,
            observation: None,
            failure: None,
            events: WorldEvents::default(),
            replayed_cycles: 0,
        }
    }

    pub fn world(&self) -> &World {
        &self.world
    }

    /// The latest observation of the world.
    pub fn observation(&self) -> Option<&Observation> {
        self.observation.as_ref()
    }

    /// Why the simulated robot could not go on (it fell, say); the drives still answer.
    pub fn failure(&self) -> Option<&WorldError> {
        self.failure.as_ref()
    }

    /// What the world saw happen since the last call.
    pub fn take_events(&mut self) -> WorldEvents {
        std::mem::take(&mut self.events)
    }

    /// SYNC periods replayed so far (how late the sim process has been).
    pub fn replayed_cycles(&self) -> u64 {
        self.replayed_cycles
    }

    /// The drives of bus `b`, for fault injection and inspection.
    pub fn drives_mut(&mut self, b: usize) -> &mut BusDrives {
        &mut self.buses[b]
    }

    /// Every drive's screw length, by leg and screw.
    pub fn screw_lengths(&self) -> Screws {
        let mut screws = [[0.0; 3]; 6];
        for bus in &self.buses {
            for (d, leg, s) in bus {
                screws[*leg][*s] = d.position_m();
            }
        }
        screws
    }

    /// Boot every drive: their boot-up messages, per bus.
    pub fn boot(&mut self, now_ms: u64) -> Vec<Vec<CanFrame>> {
        self.buses
            .iter_mut()
            .map(|bus| {
                bus.iter_mut()
                    .flat_map(|(d, _, _)| d.boot(now_ms))
                    .collect()
            })
            .collect()
    }

    /// One cycle of the sim: `received[b]` are the frames bus `b` delivered since the last
    /// cycle, in order; `elapsed_s` the time since the last cycle. Frames are applied up to
    /// each SYNC; between two SYNCs the bus's drives step one period and the world is
    /// observed. The time left after the replayed periods is stepped at the end, and the world
    /// observed then when `observe` is set.
    pub fn cycle(
        &mut self,
        received: &[Vec<CanFrame>],
        now_ms: u64,
        elapsed_s: f64,
        observe: bool,
    ) -> CycleOutput {
        let n_buses = self.buses.len();
        let mut out = CycleOutput {
            frames: vec![Vec::new(); n_buses],
            replayed: 0,
        };
        // Each bus's frames split after every SYNC.
        let segments: Vec<Vec<&[CanFrame]>> = received
            .iter()
            .map(|frames| frames.split_inclusive(is_sync).collect())
            .collect();
        let rounds = segments.iter().map(Vec::len).max().unwrap_or(0);
        let mut replayed_s = vec![0.0; n_buses];
        for j in 0..rounds {
            // Between two SYNCs of a bus, its drives step a period: before a segment that
            // ends in a SYNC when a SYNC closed the one before.
            let mut stepped = false;
            for (b, bus) in self.buses.iter_mut().enumerate() {
                let ends_in_sync = |k: usize| {
                    segments[b]
                        .get(k)
                        .and_then(|s| s.last())
                        .is_some_and(is_sync)
                };
                if j > 0 && ends_in_sync(j - 1) && ends_in_sync(j) {
                    for (d, _, _) in bus.iter_mut() {
                        out.frames[b].extend(d.step(self.period_s, now_ms));
                    }
                    replayed_s[b] += self.period_s;
                    stepped = true;
                }
            }
            if stepped {
                out.replayed += 1;
                self.observe_world();
            }
            for (b, bus) in self.buses.iter_mut().enumerate() {
                for frame in segments[b].get(j).copied().unwrap_or_default() {
                    for (d, _, _) in bus.iter_mut() {
                        out.frames[b].extend(d.on_frame(frame, now_ms));
                    }
                }
            }
        }
        self.replayed_cycles += out.replayed as u64;
        for (b, bus) in self.buses.iter_mut().enumerate() {
            let dt_s = (elapsed_s - replayed_s[b]).max(0.0);
            for (d, _, _) in bus.iter_mut() {
                out.frames[b].extend(d.step(dt_s, now_ms));
            }
        }
        if observe {
            self.observe_world();
        }
        out
    }

    /// Observe the world at the present screw lengths and give each drive its screw's load,
    /// as the true robot's drive reads it (with its offset, its screw's friction against the
    /// motion and noise). After a failure the world stands still.
    fn observe_world(&mut self) {
        if self.failure.is_some() {
            return;
        }
        match self.world.observe(&self.screw_lengths()) {
            Ok(o) => {
                let errors = self.world.robot().drive_errors;
                for bus in self.buses.iter_mut() {
                    for (d, leg, s) in bus.iter_mut() {
                        let e = errors[*leg][*s];
                        let v = d.velocity_m_s();
                        // The motor pushes the screw out against its load and its friction.
                        let friction_n = if v.abs() > 1e-6 {
                            e.friction_n * v.signum()
                        } else {
                            0.0
                        };
                        let noise_n = if e.noise_n > 0.0 {
                            let z: f64 = StandardNormal.sample(&mut self.noise);
                            e.noise_n * z
                        } else {
                            0.0
                        };
                        d.set_load_force(
                            o.screw_loads_n[*leg][*s] + friction_n + e.offset_n + noise_n,
                        );
                    }
                }
                self.events
                    .edge_touchdowns
                    .extend(&o.checks.edge_touchdowns);
                self.events.slips.extend(&o.checks.slips);
                for (total, slid) in self.events.slid_m.iter_mut().zip(o.checks.slid_m) {
                    *total += slid;
                }
                self.observation = Some(o);
            }
            Err(e) => self.failure = Some(e),
        }
    }
}
