//! A virtual CAN bus for hosts without SocketCAN: frames between processes on one machine over
//! Zenoh, with the semantics of broadcast buses (every other endpoint on a bus receives every
//! frame, in order from each sender; no endpoint hears itself). It says it is virtual
//! ([`TransportKind::Virtual`]), so it is never mistaken for SocketCAN.
//!
//! All of a robot's buses share one key (`hexapod/<id>/can/frames`), and an endpoint sends a
//! cycle's frames for all its buses as one message ([`hexapod_bridge::burst`]): the servo's
//! targets and SYNCs for six buses, or the six buses' answers, are one put each way per cycle,
//! not six. At 1 kHz a loaded two-core host then carries two messages a millisecond between
//! the servo and the simulated drives rather than twelve, and a cycle's frames cannot be
//! reordered or split. They go at Zenoh's real-time priority, ahead of the images and maps
//! that share the link. Shared memory is not used: a cycle's burst is a few hundred bytes, and
//! Zenoh's cost is per message, not per byte, at that size.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

pub use hexapod_bridge::burst;
use hexapod_bridge::burst::EncodeError;
use hexapod_bridge::transport::{
    BusError, CanBuses, CanTransport, Received, TransportError, TransportKind,
};
use hexapod_bridge::CanFrame;
use hexapod_model::keys::Keys;
use tracing::warn;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::sample::Sample;
use zenoh::Wait;

/// One endpoint on a robot's virtual buses: the buses it is on, by interface name.
pub struct VirtualCanBuses {
    interfaces: Vec<String>,
    sender_id: u64,
    publisher: Publisher<'static>,
    subscriber: Subscriber<FifoChannelHandler<Sample>>,
    /// Frames of received bursts not yet handed out, with their bus.
    pending: VecDeque<(usize, Received)>,
    /// Messages on the key that were not valid bursts.
    refused: u64,
}

impl VirtualCanBuses {
    /// Join the virtual buses `interfaces` of this robot through `session`.
    pub fn open(
        session: &zenoh::Session,
        keys: &Keys,
        interfaces: &[String],
    ) -> Result<Self, TransportError> {
        let all = interfaces.join(",");
        let bus_error = |detail: String| TransportError::Bus {
            interface: all.clone(),
            detail,
        };
        for (k, interface) in interfaces.iter().enumerate() {
            if !burst::is_valid_interface(interface) {
                return Err(bus_error(format!(
                    "`{interface}` is not an interface name (1-255 bytes)"
                )));
            }
            if interfaces[..k].contains(interface) {
                return Err(bus_error(format!("`{interface}` named twice")));
            }
        }
        let key = keys.virtual_can();
        let publisher = session
            .declare_publisher(key.clone())
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .priority(zenoh::qos::Priority::RealTime)
            .express(true)
            .wait()
            .map_err(|e| bus_error(e.to_string()))?;
        // Frames from other sessions only: a session's own puts would come straight back (and
        // cost as much again to receive and drop); two ends of one bus take two sessions.
        let subscriber = session
            .declare_subscriber(key)
            .allowed_origin(zenoh::sample::Locality::Remote)
            .wait()
            .map_err(|e| bus_error(e.to_string()))?;
        // Unique enough per endpoint: the session's id and a counter of this process.
        static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(1);
        let zid = session.zid().to_string();
        let hash = zid.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
            (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
        });
        let sender_id = hash ^ NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        Ok(Self {
            interfaces: interfaces.to_vec(),
            sender_id,
            publisher,
            subscriber,
            pending: VecDeque::new(),
            refused: 0,
        })
    }

    /// Messages on the buses' key that were not valid bursts, so far.
    pub fn bursts_refused(&self) -> u64 {
        self.refused
    }

    /// One message with each bus's frames; nothing when no bus has any.
    fn publish<'a>(
        &self,
        buses: impl IntoIterator<Item = (&'a str, &'a [CanFrame])>,
    ) -> Result<(), String> {
        let payload =
            burst::encode(self.sender_id, buses).map_err(|e: EncodeError| e.to_string())?;
        if burst::is_empty(&payload) {
            return Ok(());
        }
        self.publisher
            .put(payload)
            .wait()
            .map_err(|e| e.to_string())
    }

    /// The frames of one received message that are on our buses, queued.
    fn take(&mut self, sample: &Sample) {
        let payload = sample.payload().to_bytes();
        let Some(burst) = burst::decode(&payload) else {
            self.refused += 1;
            if self.refused == 1 || self.refused % 1000 == 0 {
                warn!(
                    key = %sample.key_expr(),
                    bytes = payload.len(),
                    refused = self.refused,
                    "virtual CAN: a message that is not a valid burst, dropped"
                );
            }
            return;
        };
        if burst.sender_id == self.sender_id {
            return;
        }
        let timestamp_ns = crate::put_wall_ns(sample);
        for on_bus in burst.buses {
            // Buses we are not on are not ours to hear.
            let Some(bus) = self.interfaces.iter().position(|i| i == on_bus.interface) else {
                continue;
            };
            self.pending.extend(on_bus.frames.into_iter().map(|frame| {
                (
                    bus,
                    Received {
                        frame,
                        timestamp_ns,
                    },
                )
            }));
        }
    }

    /// Wait until a message comes or `timeout` passes; what it holds for us is queued.
    fn receive(&mut self, timeout: Duration) -> Result<(), TransportError> {
        let sample = self
            .subscriber
            .recv_timeout(timeout)
            .map_err(|_| TransportError::Closed {
                interface: self.interfaces.join(","),
            })?;
        if let Some(sample) = sample {
            self.take(&sample);
        }
        Ok(())
    }

    /// Queue what has come, without waiting.
    fn receive_ready(&mut self) -> Result<(), TransportError> {
        loop {
            match self.subscriber.try_recv() {
                Ok(Some(sample)) => self.take(&sample),
                Ok(None) => return Ok(()),
                Err(_) => {
                    return Err(TransportError::Closed {
                        interface: self.interfaces.join(","),
                    })
                }
            }
        }
    }

    /// Every bus's error: the key's put or subscriber failed for all of them at once.
    fn on_every_bus(&self, detail: impl Fn(&str) -> TransportError) -> Vec<BusError> {
        self.interfaces
            .iter()
            .enumerate()
            .map(|(bus, interface)| BusError {
                bus,
                error: detail(interface),
            })
            .collect()
    }
}

impl CanBuses for VirtualCanBuses {
    fn kind(&self) -> TransportKind {
        TransportKind::Virtual
    }

    fn interfaces(&self) -> &[String] {
        &self.interfaces
    }

    fn send_bursts(&mut self, bursts: &[Vec<CanFrame>]) -> Vec<BusError> {
        let buses = self
            .interfaces
            .iter()
            .zip(bursts)
            .map(|(i, b)| (i.as_str(), b.as_slice()));
        match self.publish(buses) {
            Ok(()) => Vec::new(),
            Err(detail) => self.on_every_bus(|interface| TransportError::Bus {
                interface: interface.to_string(),
                detail: detail.clone(),
            }),
        }
    }

    fn drain(&mut self, sink: &mut dyn FnMut(usize, Received)) -> Vec<BusError> {
        let closed = self.receive_ready().is_err();
        for (bus, received) in self.pending.drain(..) {
            sink(bus, received);
        }
        match closed {
            false => Vec::new(),
            true => self.on_every_bus(|interface| TransportError::Closed {
                interface: interface.to_string(),
            }),
        }
    }

    fn wait(&mut self, bus: usize, timeout: Duration) -> Result<(), BusError> {
        // One queue for every bus: whatever comes first ends the wait.
        if !self.pending.is_empty() {
            return Ok(());
        }
        self.receive(timeout)
            .map_err(|error| BusError { bus, error })
    }
}

/// One bus of the virtual buses, for an endpoint on a single bus (a drive process).
pub struct VirtualCanTransport {
    buses: VirtualCanBuses,
}

impl VirtualCanTransport {
    /// Join the virtual bus `interface` of this robot through `session`.
    pub fn open(
        session: &zenoh::Session,
        keys: &Keys,
        interface: &str,
    ) -> Result<Self, TransportError> {
        Ok(Self {
            buses: VirtualCanBuses::open(session, keys, &[interface.to_string()])?,
        })
    }

    /// Messages on the buses' key that were not valid bursts, so far.
    pub fn bursts_refused(&self) -> u64 {
        self.buses.bursts_refused()
    }
}

impl CanTransport for VirtualCanTransport {
    fn interface(&self) -> &str {
        &self.buses.interfaces[0]
    }

    fn kind(&self) -> TransportKind {
        TransportKind::Virtual
    }

    fn send(&mut self, frame: &CanFrame) -> Result<(), TransportError> {
        self.send_burst(std::slice::from_ref(frame))
    }

    fn send_burst(&mut self, frames: &[CanFrame]) -> Result<(), TransportError> {
        let interface = self.buses.interfaces[0].as_str();
        self.buses
            .publish([(interface, frames)])
            .map_err(|detail| TransportError::Bus {
                interface: interface.to_string(),
                detail,
            })
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Received>, TransportError> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some((_, received)) = self.buses.pending.pop_front() {
                return Ok(Some(received));
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                self.buses.receive_ready()?;
                return Ok(self.buses.pending.pop_front().map(|(_, r)| r));
            }
            self.buses.receive(left)?;
        }
    }
}
