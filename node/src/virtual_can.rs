//! A virtual CAN bus for hosts without SocketCAN: frames between processes on one machine over
//! Zenoh, one key per bus (`hexapod/<id>/can/<interface>`), with the semantics of a broadcast
//! bus (every other endpoint receives every frame, in order from each sender; no endpoint hears
//! itself). It says it is virtual ([`TransportKind::Virtual`]), so it is never mistaken for
//! SocketCAN.
//!
//! Payload: the sender's endpoint id (u64 LE), then one or more frames, each its identifier
//! (u16 LE), its length (u8, 0-8) and its data bytes. A cycle's frames for one bus (a master's
//! targets and SYNC, a drive's answers) travel as one message: a loaded host then carries a
//! few hundred messages a second per bus rather than thousands, and the frames of a burst
//! cannot be reordered or split. They go at Zenoh's real-time priority, ahead of the clouds and
//! maps that share the link.

use std::collections::VecDeque;
use std::time::Duration;

use hexapod_bridge::transport::{CanTransport, Received, TransportError, TransportKind};
use hexapod_bridge::CanFrame;
use hexapod_model::keys::Keys;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::sample::Sample;
use zenoh::Wait;

/// One endpoint on a virtual bus.
pub struct VirtualCanTransport {
    interface: String,
    sender_id: u64,
    publisher: Publisher<'static>,
    subscriber: Subscriber<FifoChannelHandler<Sample>>,
    /// Frames of a received burst not yet handed out.
    pending: VecDeque<Received>,
}

impl VirtualCanTransport {
    /// Join the virtual bus `interface` of this robot through `session`.
    pub fn open(
        session: &zenoh::Session,
        keys: &Keys,
        interface: &str,
    ) -> Result<Self, TransportError> {
        let bus_error = |detail: String| TransportError::Bus {
            interface: interface.to_string(),
            detail,
        };
        let key = keys
            .virtual_can(interface)
            .ok_or_else(|| bus_error(format!("`{interface}` cannot be a key chunk")))?;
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
            interface: interface.to_string(),
            sender_id,
            publisher,
            subscriber,
            pending: VecDeque::new(),
        })
    }
}

pub use hexapod_bridge::burst::{decode, encode};

impl CanTransport for VirtualCanTransport {
    fn interface(&self) -> &str {
        &self.interface
    }

    fn kind(&self) -> TransportKind {
        TransportKind::Virtual
    }

    fn send(&mut self, frame: &CanFrame) -> Result<(), TransportError> {
        self.send_burst(std::slice::from_ref(frame))
    }

    fn send_burst(&mut self, frames: &[CanFrame]) -> Result<(), TransportError> {
        if frames.is_empty() {
            return Ok(());
        }
        self.publisher
            .put(encode(self.sender_id, frames))
            .wait()
            .map_err(|e| TransportError::Bus {
                interface: self.interface.clone(),
                detail: e.to_string(),
            })
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Received>, TransportError> {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            if let Some(r) = self.pending.pop_front() {
                return Ok(Some(r));
            }
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            let sample =
                self.subscriber
                    .recv_timeout(left)
                    .map_err(|_| TransportError::Closed {
                        interface: self.interface.clone(),
                    })?;
            let Some(sample) = sample else {
                return Ok(None);
            };
            // Bursts that do not decode, and our own, are not on the bus for us.
            let Some((sender, frames)) = decode(&sample.payload().to_bytes()) else {
                continue;
            };
            if sender == self.sender_id {
                continue;
            }
            let timestamp_ns = crate::put_wall_ns(&sample);
            self.pending
                .extend(frames.into_iter().map(|frame| Received {
                    frame,
                    timestamp_ns,
                }));
        }
    }
}
