//! The virtual CAN bus's wire form: one burst of classic frames from one sender, as one
//! Zenoh payload (the sender's id, then each frame's identifier, length and data). Here, apart
//! from the transport, so that its decoder is tested and fuzzed without a network.

use crate::CanFrame;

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
