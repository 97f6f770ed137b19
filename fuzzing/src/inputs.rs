//! The typed inputs of the frame-stream and plan targets, made from the fuzzer's bytes by
//! `arbitrary`: a bus's frames and the time between them, a plan's edits. Their byte layouts
//! are the ones the committed seeds were written in (`arbitrary`'s integers are little-endian,
//! its floats their bits), so a seed still means what its name says: a frame is `0`, then its
//! header (`[bus,] id_lo, id_hi, len`) and `len % 9` data bytes; any other byte lets time pass.

use arbitrary::{Arbitrary, Result, Unstructured};

/// A classic CAN frame: an 11-bit identifier and up to 8 bytes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frame {
    pub id: u16,
    pub data: Vec<u8>,
}

#[derive(Arbitrary)]
struct FrameHead {
    id: u16,
    len: u8,
}

impl<'a> Arbitrary<'a> for Frame {
    fn arbitrary(u: &mut Unstructured<'a>) -> Result<Self> {
        let head = FrameHead::arbitrary(u)?;
        let len = usize::from(head.len % 9).min(u.len());
        Ok(Self {
            id: head.id & 0x7ff,
            data: u.bytes(len)?.to_vec(),
        })
    }

    fn size_hint(_depth: usize) -> (usize, Option<usize>) {
        (3, Some(11))
    }
}

/// A frame and the bus it comes from (its index, taken modulo the buses there are).
#[derive(Debug, Clone, PartialEq, Eq, Arbitrary)]
pub struct RoutedFrame {
    pub bus: u8,
    pub frame: Frame,
}

/// One event of a bus: a frame arrives, or time passes (the byte, which each target scales).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BusEvent<F> {
    Frame(F),
    Wait(u8),
}

/// A stream of bus events: all of the input, up to a frame cut short.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BusEvents<F>(pub Vec<BusEvent<F>>);

impl<'a, F: Arbitrary<'a>> Arbitrary<'a> for BusEvents<F> {
    fn arbitrary(u: &mut Unstructured<'a>) -> Result<Self> {
        let mut events = Vec::new();
        // Not `arbitrary_iter`: an empty `Unstructured` yields zeros, not an end.
        while !u.is_empty() {
            events.push(match u8::arbitrary(u)? {
                // A frame's header needs its bytes: one cut short ends the stream.
                0 if u.len() < F::size_hint(0).0 => break,
                0 => BusEvent::Frame(F::arbitrary(u)?),
                k => BusEvent::Wait(k),
            });
        }
        Ok(Self(events))
    }

    fn arbitrary_take_rest(mut u: Unstructured<'a>) -> Result<Self> {
        Self::arbitrary(&mut u)
    }
}

/// The servo loop target's input: where in the step it starts (seconds, modulo the points
/// kept), then its events.
#[derive(Debug, Clone, PartialEq, Eq, Arbitrary)]
pub struct LoopInput {
    pub start_s: u8,
    pub events: BusEvents<RoutedFrame>,
}

/// How an edit changes a number of the plan.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Edit {
    Set,
    Scale,
    Shift,
}

impl<'a> Arbitrary<'a> for Edit {
    fn arbitrary(u: &mut Unstructured<'a>) -> Result<Self> {
        Ok([Edit::Set, Edit::Scale, Edit::Shift][usize::from(u.arbitrary::<u8>()? % 3)])
    }

    fn size_hint(_depth: usize) -> (usize, Option<usize>) {
        (1, Some(1))
    }
}

/// One edit of a plan: which of its numbers (depth first, modulo their count), how, by what.
#[derive(Debug, Clone, Copy, PartialEq, Arbitrary)]
pub struct PlanEdit {
    pub edit: Edit,
    pub index: u16,
    pub value: f64,
}

/// A plan's edits: as many whole ones as the input holds.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanEdits(pub Vec<PlanEdit>);

impl<'a> Arbitrary<'a> for PlanEdits {
    fn arbitrary(u: &mut Unstructured<'a>) -> Result<Self> {
        let size = PlanEdit::size_hint(0).0;
        let mut edits = Vec::new();
        while u.len() >= size {
            edits.push(PlanEdit::arbitrary(u)?);
        }
        Ok(Self(edits))
    }

    fn arbitrary_take_rest(mut u: Unstructured<'a>) -> Result<Self> {
        Self::arbitrary(&mut u)
    }
}

/// `T` from all of `data`, as the fuzzer's typed targets take it.
pub fn typed<'a, T: Arbitrary<'a>>(data: &'a [u8]) -> Result<T> {
    T::arbitrary_take_rest(Unstructured::new(data))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn corpus(target: &str, name: &str) -> Vec<u8> {
        let path = format!("{}/corpus/{target}/{name}", env!("CARGO_MANIFEST_DIR"));
        std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"))
    }

    #[test]
    fn a_bus_stream_reads_frames_and_waits_and_ends_at_a_header_cut_short() {
        let bytes = [5, 0, 0x81, 0xf9, 3, 0xaa, 0xbb, 0xcc, 0xdd, 0, 0x01];
        let events: BusEvents<Frame> = typed(&bytes).unwrap();
        assert_eq!(
            events.0,
            [
                BusEvent::Wait(5),
                // The identifier's top five bits dropped: 0xf981 is 0x181.
                BusEvent::Frame(Frame {
                    id: 0x181,
                    data: vec![0xaa, 0xbb, 0xcc]
                }),
                BusEvent::Wait(0xdd),
            ]
        );
        // A length past 8 is taken modulo 9, and past the input, as far as the input goes.
        let events: BusEvents<Frame> = typed(&[0, 0x01, 0x02, 17, 1, 2]).unwrap();
        assert_eq!(
            events.0,
            [BusEvent::Frame(Frame {
                id: 0x201,
                data: vec![1, 2]
            })]
        );
        assert!(typed::<BusEvents<Frame>>(&[]).unwrap().0.is_empty());
    }

    #[test]
    fn a_loop_input_starts_where_its_first_byte_says_and_its_frames_name_a_bus() {
        // The committed seed: 3 s into the step, 300 ms on, then leg 1's second drive on bus 3
        // reporting a fault in its statusword (TPDO2 of node 2, 0x0008).
        let input: LoopInput = typed(&corpus("servo_loop", "tpdo2-fault")).unwrap();
        assert_eq!(input.start_s, 3);
        let waited: u32 = input
            .events
            .0
            .iter()
            .map(|e| match e {
                BusEvent::Wait(k) => u32::from(*k),
                BusEvent::Frame(_) => 0,
            })
            .sum();
        assert_eq!(waited, 9 * 0x1f + 0x15);
        assert_eq!(
            input.events.0.last(),
            Some(&BusEvent::Frame(RoutedFrame {
                bus: 3,
                frame: Frame {
                    id: 0x282,
                    data: vec![0x08, 0x00]
                }
            }))
        );
    }

    #[test]
    fn the_can_bus_seeds_still_hold_their_frames() {
        // An SDO abort (0x06020000, no such object) from node 1, between waits.
        let events: BusEvents<Frame> = typed(&corpus("can_bus", "stray_sdo_abort")).unwrap();
        let frames: Vec<&Frame> = events
            .0
            .iter()
            .filter_map(|e| match e {
                BusEvent::Frame(f) => Some(f),
                BusEvent::Wait(_) => None,
            })
            .collect();
        assert!(frames.contains(&&Frame {
            id: 0x581,
            data: vec![0x80, 0x00, 0x10, 0x00, 0x00, 0x00, 0x02, 0x06]
        }));
    }

    #[test]
    fn plan_edits_are_eleven_bytes_each_and_a_partial_one_is_dropped() {
        let mut bytes = vec![4, 0x34, 0x12];
        bytes.extend(2.5f64.to_le_bytes());
        bytes.extend([2, 7, 0]);
        bytes.extend((-1.0f64).to_le_bytes());
        bytes.extend([1, 2, 3, 4, 5]);
        let PlanEdits(edits) = typed(&bytes).unwrap();
        assert_eq!(
            edits,
            [
                PlanEdit {
                    edit: Edit::Scale,
                    index: 0x1234,
                    value: 2.5
                },
                PlanEdit {
                    edit: Edit::Shift,
                    index: 7,
                    value: -1.0
                },
            ]
        );
    }
}
