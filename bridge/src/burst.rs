//! The virtual CAN bus's wire form: one cycle's frames from one sender for every bus it is on,
//! as one Zenoh payload. Here, apart from the transport, so that its decoder is tested and
//! fuzzed without a network.
//!
//! Layout: the sender's id (u64 LE), then one segment per bus that has frames: the interface
//! name's length (u8, 1-255) and its UTF-8 bytes, the frame count (u16 LE, at least 1), and
//! each frame's identifier (u16 LE), length (u8, 0-8) and data bytes. A bus appears at most
//! once, so that a burst has one spelling.

use thiserror::Error;

use crate::CanFrame;

/// One bus's frames in a burst.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BusFrames<'a> {
    pub interface: &'a str,
    pub frames: Vec<CanFrame>,
}

/// A decoded burst.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Burst<'a> {
    pub sender_id: u64,
    pub buses: Vec<BusFrames<'a>>,
}

/// Why frames cannot travel as a burst.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum EncodeError {
    #[error("interface name `{0}` is empty or longer than 255 bytes")]
    Interface(String),
    #[error("bus `{interface}`: {count} frames in one burst, at most {max}", max = u16::MAX)]
    TooManyFrames { interface: String, count: usize },
    #[error("bus `{0}` twice in one burst")]
    Repeated(String),
}

/// Whether `interface` can be named in a burst.
pub fn is_valid_interface(interface: &str) -> bool {
    (1..=255).contains(&interface.len())
}

/// The payload of `sender_id`'s burst: each bus's frames, in order; buses without frames are
/// left out. A payload without any segment is refused by receivers: send nothing when it
/// [`is_empty`].
pub fn encode<'a>(
    sender_id: u64,
    buses: impl IntoIterator<Item = (&'a str, &'a [CanFrame])>,
) -> Result<Vec<u8>, EncodeError> {
    let mut out = Vec::with_capacity(64);
    out.extend(sender_id.to_le_bytes());
    let mut named: Vec<&str> = Vec::new();
    for (interface, frames) in buses {
        if frames.is_empty() {
            continue;
        }
        if !is_valid_interface(interface) {
            return Err(EncodeError::Interface(interface.to_string()));
        }
        if named.contains(&interface) {
            return Err(EncodeError::Repeated(interface.to_string()));
        }
        named.push(interface);
        let count = u16::try_from(frames.len()).map_err(|_| EncodeError::TooManyFrames {
            interface: interface.to_string(),
            count: frames.len(),
        })?;
        out.push(interface.len() as u8);
        out.extend(interface.as_bytes());
        out.extend(count.to_le_bytes());
        for frame in frames {
            out.extend(frame.id().to_le_bytes());
            out.push(frame.len() as u8);
            out.extend(frame.data());
        }
    }
    Ok(out)
}

/// Whether an encoded payload carries no frame (nothing to send).
pub fn is_empty(payload: &[u8]) -> bool {
    payload.len() <= 8
}

/// The burst in a payload; `None` if it is not a valid one (no segment, a segment without
/// frames, a bus named twice, a name that is not UTF-8, a frame cut short, more than 8 data
/// bytes, an identifier over 11 bits, bytes after the last segment): a message from the
/// network is used whole or not at all.
pub fn decode(payload: &[u8]) -> Option<Burst<'_>> {
    let (sender, mut rest) = payload.split_first_chunk::<8>()?;
    let mut buses: Vec<BusFrames<'_>> = Vec::new();
    while let Some((&name_len, tail)) = rest.split_first() {
        let (name, tail) = tail.split_at_checked(usize::from(name_len))?;
        let interface = std::str::from_utf8(name).ok()?;
        if !is_valid_interface(interface) || buses.iter().any(|b| b.interface == interface) {
            return None;
        }
        let (count, mut tail) = tail.split_first_chunk::<2>()?;
        let count = u16::from_le_bytes(*count);
        if count == 0 {
            return None;
        }
        let mut frames = Vec::with_capacity(usize::from(count));
        for _ in 0..count {
            let (&[lo, hi, len], after) = tail.split_first_chunk::<3>()?;
            let (data, after) = after.split_at_checked(usize::from(len))?;
            frames.push(CanFrame::new(u32::from(u16::from_le_bytes([lo, hi])), data).ok()?);
            tail = after;
        }
        buses.push(BusFrames { interface, frames });
        rest = tail;
    }
    (!buses.is_empty()).then_some(Burst {
        sender_id: u64::from_le_bytes(*sender),
        buses,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bursts_round_trip_and_garbage_is_refused() {
        let sdo = CanFrame::new(0x602, &[0x40, 0x60, 0x60, 0, 0, 0, 0, 0]).unwrap();
        let sync = CanFrame::new(0x080, &[]).unwrap();
        let p = encode(
            42,
            [
                ("can0", &[sdo, sync][..]),
                ("can1", &[][..]),
                ("c2", &[sync][..]),
            ],
        )
        .unwrap();
        // 8 sender bytes; can0: 1 + 4 name + 2 count, then 2 + 1 + 8 for the SDO and 2 + 1
        // for the SYNC; can1 left out; c2: 1 + 2 + 2, then 3 for the SYNC.
        assert_eq!(p.len(), 8 + 7 + 11 + 3 + 5 + 3);
        assert_eq!(&p[8..15], &[4, b'c', b'a', b'n', b'0', 2, 0]);
        assert_eq!(&p[15..18], &[0x02, 0x06, 8]);
        assert_eq!(&p[26..29], &[0x80, 0x00, 0]);
        assert_eq!(&p[29..34], &[2, b'c', b'2', 1, 0]);
        let burst = decode(&p).unwrap();
        assert_eq!(burst.sender_id, 42);
        assert_eq!(
            burst.buses,
            vec![
                BusFrames {
                    interface: "can0",
                    frames: vec![sdo, sync]
                },
                BusFrames {
                    interface: "c2",
                    frames: vec![sync]
                }
            ]
        );
        assert_eq!(decode(&p[..7]), None, "no whole sender id");
        assert_eq!(decode(&p[..8]), None, "no segment");
        assert!(is_empty(&encode(7, [("can0", &[][..])]).unwrap()));
        for cut in [9, 13, 14, 17, 25, 28, 30, 33] {
            assert_eq!(decode(&p[..cut]), None, "cut at byte {cut}");
        }
        let mut trailing = p.clone();
        trailing.push(0);
        assert_eq!(decode(&trailing), None, "a byte after the last segment");
        let mut too_long = p.clone();
        too_long[17] = 9;
        assert_eq!(decode(&too_long), None, "nine data bytes");
        let mut bad_id = p.clone();
        bad_id[16] = 0x08;
        assert_eq!(decode(&bad_id), None, "identifier over 11 bits");
        let mut no_frames = p.clone();
        no_frames.truncate(29);
        no_frames.extend([2, b'c', b'2', 0, 0]);
        assert_eq!(decode(&no_frames), None, "a segment without frames");
        let mut repeated = p.clone();
        repeated[30..32].copy_from_slice(b"ca");
        repeated[29] = 4;
        repeated.truncate(29);
        repeated.extend([4, b'c', b'a', b'n', b'0', 1, 0, 0x80, 0, 0]);
        assert_eq!(decode(&repeated), None, "a bus named twice");
        let mut not_utf8 = p;
        not_utf8[30] = 0xff;
        assert_eq!(decode(&not_utf8), None, "a name that is not UTF-8");
        assert_eq!(
            encode(1, [("a", &[sync][..]), ("a", &[sync][..])]),
            Err(EncodeError::Repeated("a".into()))
        );
        assert_eq!(
            encode(1, [("", &[sync][..])]),
            Err(EncodeError::Interface(String::new()))
        );
        let many = vec![sync; 70_000];
        assert!(matches!(
            encode(1, [("a", &many[..])]),
            Err(EncodeError::TooManyFrames { count: 70_000, .. })
        ));
    }
}
