//! PDO mapping (CiA 301, 7.4.8): entries `index << 16 | subindex << 8 | bits`, at most 64 bits per
//! classic frame, packing of mapped values little-endian, and the SDO writes that configure a PDO
//! (invalidate, clear the mapping, write the entries, set their count, validate).

use super::sdo::{Address, Request};
use super::{Function, NodeId};

/// One mapped object.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MappingEntry {
    pub at: Address,
    pub bits: u8,
}

impl MappingEntry {
    pub const fn new(index: u16, subindex: u8, bits: u8) -> Self {
        Self {
            at: Address { index, subindex },
            bits,
        }
    }

    /// The 32-bit mapping parameter.
    pub fn encode(self) -> u32 {
        (u32::from(self.at.index) << 16) | (u32::from(self.at.subindex) << 8) | u32::from(self.bits)
    }

    pub fn decode(value: u32) -> Self {
        Self::new((value >> 16) as u16, (value >> 8) as u8, value as u8)
    }
}

/// Which PDO of a node.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PdoKind {
    /// Received by the node (commands), 1..=4.
    Rpdo(u8),
    /// Transmitted by the node (feedback), 1..=4.
    Tpdo(u8),
}

impl PdoKind {
    /// Communication parameter object (0x1400 + k - 1 or 0x1800 + k - 1).
    pub fn communication_index(self) -> u16 {
        match self {
            PdoKind::Rpdo(k) => 0x1400 + u16::from(k - 1),
            PdoKind::Tpdo(k) => 0x1800 + u16::from(k - 1),
        }
    }

    /// Mapping parameter object (0x1600 + k - 1 or 0x1A00 + k - 1).
    pub fn mapping_index(self) -> u16 {
        match self {
            PdoKind::Rpdo(k) => 0x1600 + u16::from(k - 1),
            PdoKind::Tpdo(k) => 0x1A00 + u16::from(k - 1),
        }
    }

    pub fn cob_id(self, node: NodeId) -> u16 {
        match self {
            PdoKind::Rpdo(k) => Function::Rpdo(k).cob_id(node),
            PdoKind::Tpdo(k) => Function::Tpdo(k).cob_id(node),
        }
    }
}

/// Transmission type 1: synchronous, every SYNC.
pub const SYNCHRONOUS_EVERY_SYNC: u8 = 1;
/// Transmission type 0xFF: event driven (device profile).
pub const EVENT_DRIVEN: u8 = 0xFF;

/// A PDO's mapping and transmission type.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PdoConfig {
    pub kind: PdoKind,
    pub transmission_type: u8,
    pub entries: Vec<MappingEntry>,
}

impl PdoConfig {
    /// Total mapped length in bits.
    pub fn bits(&self) -> u32 {
        self.entries.iter().map(|e| u32::from(e.bits)).sum()
    }

    /// Bytes of the frame.
    pub fn bytes(&self) -> usize {
        self.bits().div_ceil(8) as usize
    }

    /// The SDO writes that set this PDO up on `node`, in order.
    pub fn configuration_writes(&self, node: NodeId) -> Vec<Request> {
        let comm = self.kind.communication_index();
        let map = self.kind.mapping_index();
        let cob = u32::from(self.kind.cob_id(node));
        let write = |index: u16, subindex: u8, data: Vec<u8>| Request::Download {
            at: Address { index, subindex },
            data,
        };
        let mut writes = vec![
            // Invalidate (bit 31) while remapping.
            write(comm, 1, (cob | 0x8000_0000).to_le_bytes().to_vec()),
            write(comm, 2, vec![self.transmission_type]),
            write(map, 0, vec![0]),
        ];
        for (k, e) in self.entries.iter().enumerate() {
            writes.push(write(map, k as u8 + 1, e.encode().to_le_bytes().to_vec()));
        }
        writes.push(write(map, 0, vec![self.entries.len() as u8]));
        writes.push(write(comm, 1, cob.to_le_bytes().to_vec()));
        writes
    }

    /// Pack values (one per entry, the low `bits` of each) little-endian.
    pub fn pack(&self, values: &[u64]) -> Vec<u8> {
        let mut out = vec![0u8; self.bytes()];
        let mut bit = 0usize;
        for (e, v) in self.entries.iter().zip(values) {
            for b in 0..usize::from(e.bits) {
                if (v >> b) & 1 == 1 {
                    out[(bit + b) / 8] |= 1 << ((bit + b) % 8);
                }
            }
            bit += usize::from(e.bits);
        }
        out
    }

    /// Unpack a frame's data into one value per entry; `None` if it is shorter than mapped.
    pub fn unpack(&self, data: &[u8]) -> Option<Vec<u64>> {
        if data.len() < self.bytes() {
            return None;
        }
        let mut bit = 0usize;
        Some(
            self.entries
                .iter()
                .map(|e| {
                    let mut v = 0u64;
                    for b in 0..usize::from(e.bits) {
                        let k = bit + b;
                        v |= u64::from((data[k / 8] >> (k % 8)) & 1) << b;
                    }
                    bit += usize::from(e.bits);
                    v
                })
                .collect(),
        )
    }
}

/// Sign-extend the low `bits` of `v`.
pub fn sign_extend(v: u64, bits: u8) -> i64 {
    let shift = 64 - u32::from(bits);
    ((v << shift) as i64) >> shift
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn rpdo() -> PdoConfig {
        PdoConfig {
            kind: PdoKind::Rpdo(1),
            transmission_type: SYNCHRONOUS_EVERY_SYNC,
            entries: vec![
                MappingEntry::new(0x6040, 0, 16),
                MappingEntry::new(0x607A, 0, 32),
            ],
        }
    }

    #[test]
    fn mapping_entries_and_indices_follow_cia_301() {
        assert_eq!(MappingEntry::new(0x607A, 0, 32).encode(), 0x607A_0020);
        assert_eq!(
            MappingEntry::decode(0x6041_0010),
            MappingEntry::new(0x6041, 0, 16)
        );
        assert_eq!(PdoKind::Rpdo(1).communication_index(), 0x1400);
        assert_eq!(PdoKind::Tpdo(2).mapping_index(), 0x1A01);
        let node = NodeId::new(3).unwrap();
        let writes = rpdo().configuration_writes(node);
        let frames: Vec<String> = writes
            .iter()
            .map(|w| format!("{:?}", w.frame(node).unwrap()))
            .collect();
        assert_eq!(
            frames,
            [
                "603#2300140103020080", // COB-ID 0x203 invalid
                "603#2F00140201000000", // synchronous
                "603#2F00160000000000", // no entries
                "603#2300160110004060", // 0x6040:0, 16 bits
                "603#2300160220007A60", // 0x607A:0, 32 bits
                "603#2F00160002000000", // two entries
                "603#2300140103020000", // valid
            ]
        );
        assert_eq!(rpdo().bytes(), 6);
    }

    #[test]
    fn packing_is_little_endian_and_signed_values_survive() {
        let p = rpdo();
        let target: i32 = -123_456;
        let data = p.pack(&[0x000F, u64::from(target as u32)]);
        assert_eq!(data, [0x0F, 0x00, 0xC0, 0x1D, 0xFE, 0xFF]);
        let back = p.unpack(&data).unwrap();
        assert_eq!(sign_extend(back[1], 32) as i32, target);
        assert_eq!(p.unpack(&data[..5]), None);
    }

    proptest! {
        #[test]
        fn pack_then_unpack_is_the_identity(
            bits in proptest::collection::vec(1u8..=32, 1..4),
            raw in proptest::collection::vec(any::<u64>(), 4),
        ) {
            let p = PdoConfig {
                kind: PdoKind::Tpdo(1),
                transmission_type: SYNCHRONOUS_EVERY_SYNC,
                entries: bits.iter().map(|b| MappingEntry::new(0x6000, 0, *b)).collect(),
            };
            let values: Vec<u64> = bits.iter().zip(&raw).map(|(b, v)| v & ((1u64 << b) - 1)).collect();
            prop_assert_eq!(p.unpack(&p.pack(&values)).unwrap(), values);
        }
    }
}
