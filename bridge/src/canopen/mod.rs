//! CANopen (CiA 301 subset): COB-IDs, NMT, SYNC, heartbeat, EMCY here; expedited SDO in [`sdo`];
//! PDO mapping and packing in [`pdo`]. Frame layouts are byte-exact to CiA 301.

pub mod pdo;
pub mod sdo;

use thiserror::Error;

use crate::frame::CanFrame;

/// A CANopen node id, 1..=127.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct NodeId(u8);

#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum ProtocolError {
    #[error("node id {0} is outside 1..=127")]
    NodeId(u8),
    #[error("frame {frame:?} is not a valid {what}")]
    Malformed { what: &'static str, frame: CanFrame },
}

impl NodeId {
    pub fn new(id: u8) -> Result<Self, ProtocolError> {
        (1..=127)
            .contains(&id)
            .then_some(Self(id))
            .ok_or(ProtocolError::NodeId(id))
    }

    pub fn get(self) -> u8 {
        self.0
    }
}

/// The predefined connection set: the function codes of CiA 301.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Function {
    Nmt,
    Sync,
    Emcy,
    /// TPDO 1..=4 (from the node).
    Tpdo(u8),
    /// RPDO 1..=4 (to the node).
    Rpdo(u8),
    /// SDO server to client (response).
    SdoTx,
    /// SDO client to server (request).
    SdoRx,
    /// Heartbeat and boot-up.
    Heartbeat,
}

impl Function {
    /// The COB-ID of this function for `node` (NMT and SYNC have none per node).
    pub fn cob_id(self, node: NodeId) -> u16 {
        let n = u16::from(node.get());
        match self {
            Function::Nmt => 0x000,
            Function::Sync => 0x080,
            Function::Emcy => 0x080 + n,
            Function::Tpdo(k) => 0x080 + 0x100 * u16::from(k.clamp(1, 4)) + n,
            Function::Rpdo(k) => 0x100 + 0x100 * u16::from(k.clamp(1, 4)) + n,
            Function::SdoTx => 0x580 + n,
            Function::SdoRx => 0x600 + n,
            Function::Heartbeat => 0x700 + n,
        }
    }

    /// What a COB-ID carries, and for which node.
    pub fn of(cob_id: u16) -> Option<(Function, Option<NodeId>)> {
        let node = |n: u16| NodeId::new(n as u8).ok();
        let (base, n) = (cob_id & 0x780, cob_id & 0x07F);
        Some(match (base, n) {
            (0x000, 0) => (Function::Nmt, None),
            (0x080, 0) => (Function::Sync, None),
            (0x080, n) => (Function::Emcy, Some(node(n)?)),
            (0x180 | 0x280 | 0x380 | 0x480, n) => (
                Function::Tpdo(((base - 0x080) / 0x100) as u8),
                Some(node(n)?),
            ),
            (0x200 | 0x300 | 0x400 | 0x500, n) => (
                Function::Rpdo(((base - 0x100) / 0x100) as u8),
                Some(node(n)?),
            ),
            (0x580, n) => (Function::SdoTx, Some(node(n)?)),
            (0x600, n) => (Function::SdoRx, Some(node(n)?)),
            (0x700, n) => (Function::Heartbeat, Some(node(n)?)),
            _ => return None,
        })
    }
}

/// NMT commands (CiA 301, 7.2.8.3.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NmtCommand {
    Start = 0x01,
    Stop = 0x02,
    EnterPreOperational = 0x80,
    ResetNode = 0x81,
    ResetCommunication = 0x82,
}

impl NmtCommand {
    /// The NMT frame for `node` (`None`: every node).
    pub fn frame(self, node: Option<NodeId>) -> CanFrame {
        CanFrame::new(0x000, &[self as u8, node.map_or(0, NodeId::get)]).expect("fits")
    }

    /// The command and its target (`None`: every node) from an NMT frame.
    pub fn parse(frame: &CanFrame) -> Result<(NmtCommand, Option<NodeId>), ProtocolError> {
        let bad = || ProtocolError::Malformed {
            what: "NMT command",
            frame: *frame,
        };
        let [cmd, node] = frame.data() else {
            return Err(bad());
        };
        if frame.id() != 0 {
            return Err(bad());
        }
        let command = match cmd {
            0x01 => NmtCommand::Start,
            0x02 => NmtCommand::Stop,
            0x80 => NmtCommand::EnterPreOperational,
            0x81 => NmtCommand::ResetNode,
            0x82 => NmtCommand::ResetCommunication,
            _ => return Err(bad()),
        };
        let target = match node {
            0 => None,
            n => Some(NodeId::new(*n).map_err(|_| bad())?),
        };
        Ok((command, target))
    }
}

/// NMT states as the heartbeat reports them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NmtState {
    BootUp = 0x00,
    Stopped = 0x04,
    Operational = 0x05,
    PreOperational = 0x7F,
}

impl NmtState {
    pub fn heartbeat(self, node: NodeId) -> CanFrame {
        CanFrame::new(u32::from(Function::Heartbeat.cob_id(node)), &[self as u8]).expect("fits")
    }

    pub fn parse_heartbeat(frame: &CanFrame) -> Result<(NodeId, NmtState), ProtocolError> {
        let bad = || ProtocolError::Malformed {
            what: "heartbeat",
            frame: *frame,
        };
        let Some((Function::Heartbeat, Some(node))) = Function::of(frame.id()) else {
            return Err(bad());
        };
        // Bit 7 is the (legacy) toggle bit of node guarding: ignored.
        let state = match frame.data() {
            [b] => match b & 0x7F {
                0x00 => NmtState::BootUp,
                0x04 => NmtState::Stopped,
                0x05 => NmtState::Operational,
                0x7F => NmtState::PreOperational,
                _ => return Err(bad()),
            },
            _ => return Err(bad()),
        };
        Ok((node, state))
    }
}

/// The SYNC frame (no counter).
pub fn sync_frame() -> CanFrame {
    CanFrame::new(0x080, &[]).expect("fits")
}

/// An emergency message: error code, error register (0x1001), five vendor bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Emcy {
    pub error_code: u16,
    pub error_register: u8,
    pub vendor: [u8; 5],
}

impl Emcy {
    /// Error reset / no error.
    pub const NO_ERROR: u16 = 0x0000;
    /// CiA 402: following error (dynamic position deviation too large).
    pub const FOLLOWING_ERROR: u16 = 0x8611;
    /// CiA 402: software position limit.
    pub const POSITION_LIMIT: u16 = 0x8612;
    /// Heartbeat consumer lost its producer.
    pub const HEARTBEAT: u16 = 0x8130;

    /// What an error code of this stack means, for logs.
    pub fn meaning(error_code: u16) -> &'static str {
        match error_code {
            Self::NO_ERROR => "no error",
            Self::FOLLOWING_ERROR => "following error",
            Self::POSITION_LIMIT => "software position limit",
            Self::HEARTBEAT => "the master's heartbeat is lost",
            _ => "drive fault",
        }
    }

    pub fn frame(&self, node: NodeId) -> CanFrame {
        let c = self.error_code.to_le_bytes();
        let v = self.vendor;
        CanFrame::new(
            u32::from(Function::Emcy.cob_id(node)),
            &[
                c[0],
                c[1],
                self.error_register,
                v[0],
                v[1],
                v[2],
                v[3],
                v[4],
            ],
        )
        .expect("fits")
    }

    pub fn parse(frame: &CanFrame) -> Result<(NodeId, Emcy), ProtocolError> {
        let bad = || ProtocolError::Malformed {
            what: "EMCY",
            frame: *frame,
        };
        let Some((Function::Emcy, Some(node))) = Function::of(frame.id()) else {
            return Err(bad());
        };
        let d = frame.data();
        if d.len() != 8 {
            return Err(bad());
        }
        Ok((
            node,
            Emcy {
                error_code: u16::from_le_bytes([d[0], d[1]]),
                error_register: d[2],
                vendor: [d[3], d[4], d[5], d[6], d[7]],
            },
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn n(id: u8) -> NodeId {
        NodeId::new(id).unwrap()
    }

    #[test]
    fn cob_ids_follow_the_predefined_connection_set() {
        let node = n(5);
        let ids = [
            (Function::Emcy, 0x085),
            (Function::Tpdo(1), 0x185),
            (Function::Tpdo(2), 0x285),
            (Function::Tpdo(4), 0x485),
            (Function::Rpdo(1), 0x205),
            (Function::Rpdo(4), 0x505),
            (Function::SdoTx, 0x585),
            (Function::SdoRx, 0x605),
            (Function::Heartbeat, 0x705),
        ];
        for (f, id) in ids {
            assert_eq!(f.cob_id(node), id, "{f:?}");
            assert_eq!(Function::of(id), Some((f, Some(node))), "{id:03X}");
        }
        assert_eq!(Function::of(0x000), Some((Function::Nmt, None)));
        assert_eq!(Function::of(0x080), Some((Function::Sync, None)));
        assert_eq!(
            Function::of(0x77F),
            Some((Function::Heartbeat, Some(n(127))))
        );
        assert_eq!(Function::of(0x7FF), None);
        assert_eq!(Function::of(0x001), None);
        assert!(NodeId::new(0).is_err() && NodeId::new(128).is_err());
    }

    #[test]
    fn nmt_heartbeat_sync_and_emcy_frames_are_byte_exact() {
        assert_eq!(format!("{:?}", NmtCommand::Start.frame(None)), "000#0100");
        assert_eq!(
            format!("{:?}", NmtCommand::EnterPreOperational.frame(Some(n(3)))),
            "000#8003"
        );
        assert_eq!(
            NmtCommand::parse(&NmtCommand::ResetNode.frame(Some(n(9)))).unwrap(),
            (NmtCommand::ResetNode, Some(n(9)))
        );
        assert!(NmtCommand::parse(&CanFrame::new(0, &[0x03, 0]).unwrap()).is_err());
        assert_eq!(
            format!("{:?}", NmtState::Operational.heartbeat(n(2))),
            "702#05"
        );
        assert_eq!(format!("{:?}", NmtState::BootUp.heartbeat(n(2))), "702#00");
        let hb = CanFrame::new(0x702, &[0xFF]).unwrap(); // toggle bit set, pre-operational
        assert_eq!(
            NmtState::parse_heartbeat(&hb).unwrap(),
            (n(2), NmtState::PreOperational)
        );
        assert_eq!(format!("{:?}", sync_frame()), "080#");
        let emcy = Emcy {
            error_code: Emcy::FOLLOWING_ERROR,
            error_register: 0x21,
            vendor: [1, 2, 3, 4, 5],
        };
        assert_eq!(format!("{:?}", emcy.frame(n(1))), "081#1186210102030405");
        assert_eq!(Emcy::parse(&emcy.frame(n(1))).unwrap(), (n(1), emcy));
    }
}
