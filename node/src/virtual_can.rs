//! A virtual CAN bus for hosts without SocketCAN: frames between processes on one machine over
//! Zenoh, one key per bus (`hexapod/<id>/can/<interface>`), with the semantics of a broadcast
//! bus (every other endpoint receives every frame, in order from each sender; no endpoint hears
//! itself). It says it is virtual ([`TransportKind::Virtual`]), so it is never mistaken for
//! SocketCAN.
//!
//! Payload: the sender's endpoint id (u64 LE), the identifier (u16 LE), then the data bytes.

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
        })
    }
}

/// The payload of a frame.
pub fn encode(sender_id: u64, frame: &CanFrame) -> Vec<u8> {
    let mut out = Vec::with_capacity(10 + frame.len());
    out.extend(sender_id.to_le_bytes());
    out.extend(frame.id().to_le_bytes());
    out.extend(frame.data());
    out
}

/// A frame from a payload, with its sender; `None` if it is not a valid frame.
pub fn decode(payload: &[u8]) -> Option<(u64, CanFrame)> {
    if payload.len() < 10 {
        return None;
    }
    let sender = u64::from_le_bytes(payload[..8].try_into().ok()?);
    let id = u16::from_le_bytes([payload[8], payload[9]]);
    CanFrame::new(u32::from(id), &payload[10..])
        .ok()
        .map(|f| (sender, f))
}

impl CanTransport for VirtualCanTransport {
    fn interface(&self) -> &str {
        &self.interface
    }

    fn kind(&self) -> TransportKind {
        TransportKind::Virtual
    }

    fn send(&mut self, frame: &CanFrame) -> Result<(), TransportError> {
        self.publisher
            .put(encode(self.sender_id, frame))
            .wait()
            .map_err(|e| TransportError::Bus {
                interface: self.interface.clone(),
                detail: e.to_string(),
            })
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Received>, TransportError> {
        let deadline = std::time::Instant::now() + timeout;
        loop {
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
            // Frames that do not decode, and our own, are not on the bus for us.
            let Some((sender, frame)) = decode(&sample.payload().to_bytes()) else {
                continue;
            };
            if sender == self.sender_id {
                continue;
            }
            let timestamp_ns = sample
                .timestamp()
                .map(|t| t.get_time().to_duration().as_nanos() as u64);
            return Ok(Some(Received {
                frame,
                timestamp_ns,
            }));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn payloads_round_trip_and_garbage_is_refused() {
        let f = CanFrame::new(0x602, &[0x40, 0x60, 0x60, 0, 0, 0, 0, 0]).unwrap();
        let p = encode(42, &f);
        assert_eq!(p.len(), 18);
        assert_eq!(decode(&p), Some((42, f)));
        assert_eq!(decode(&p[..9]), None);
        let mut too_long = p.clone();
        too_long.push(0);
        assert_eq!(decode(&too_long), None, "nine data bytes");
        let mut bad_id = p;
        bad_id[9] = 0x08;
        assert_eq!(decode(&bad_id), None, "identifier over 11 bits");
    }
}
