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

/// The payload of a burst of frames from `sender_id`.
pub fn encode(sender_id: u64, frames: &[CanFrame]) -> Vec<u8> {
    let mut out = Vec::with_capacity(8 + frames.iter().map(|f| 3 + f.len()).sum::<usize>());
    out.extend(sender_id.to_le_bytes());
    for frame in frames {
        out.extend(frame.id().to_le_bytes());
        out.push(frame.len() as u8);
        out.extend(frame.data());
    }
    out
}

/// The frames of a payload, with their sender; `None` if it is not a valid burst (no frame, a
/// frame cut short, more than 8 data bytes, an identifier over 11 bits): a message from the
/// network is used whole or not at all.
pub fn decode(payload: &[u8]) -> Option<(u64, Vec<CanFrame>)> {
    let sender = u64::from_le_bytes(payload.get(..8)?.try_into().ok()?);
    let mut rest = &payload[8..];
    let mut frames = Vec::new();
    while !rest.is_empty() {
        let (&[lo, hi, len], tail) = rest.split_first_chunk::<3>()?;
        let data = tail.get(..usize::from(len))?;
        frames.push(CanFrame::new(u32::from(u16::from_le_bytes([lo, hi])), data).ok()?);
        rest = &tail[usize::from(len)..];
    }
    (!frames.is_empty()).then_some((sender, frames))
}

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
            let timestamp_ns = sample
                .timestamp()
                .map(|t| t.get_time().to_duration().as_nanos() as u64);
            self.pending
                .extend(frames.into_iter().map(|frame| Received {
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
    fn bursts_round_trip_and_garbage_is_refused() {
        let sdo = CanFrame::new(0x602, &[0x40, 0x60, 0x60, 0, 0, 0, 0, 0]).unwrap();
        let sync = CanFrame::new(0x080, &[]).unwrap();
        let p = encode(42, &[sdo, sync]);
        // 8 sender bytes, then 2 + 1 + 8 for the SDO and 2 + 1 for the SYNC.
        assert_eq!(p.len(), 22);
        assert_eq!(&p[8..11], &[0x02, 0x06, 8]);
        assert_eq!(&p[19..22], &[0x80, 0x00, 0]);
        assert_eq!(decode(&p), Some((42, vec![sdo, sync])));
        assert_eq!(decode(&encode(7, &[sync])), Some((7, vec![sync])));
        assert_eq!(decode(&p[..7]), None, "no whole sender id");
        assert_eq!(decode(&p[..8]), None, "no frame");
        assert_eq!(decode(&p[..18]), None, "the SDO cut short");
        assert_eq!(decode(&p[..20]), None, "the SYNC's header cut short");
        let mut trailing = p.clone();
        trailing.push(0);
        assert_eq!(decode(&trailing), None, "a byte after the last frame");
        let mut too_long = p.clone();
        too_long[10] = 9;
        assert_eq!(decode(&too_long), None, "nine data bytes");
        let mut bad_id = p;
        bad_id[9] = 0x08;
        assert_eq!(decode(&bad_id), None, "identifier over 11 bits");
    }
}
