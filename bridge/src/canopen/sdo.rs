//! Expedited SDO (CiA 301, 7.2.4.3): 8-byte frames of command, index (u16 LE), subindex and up to
//! four data bytes; abort codes; a client transaction with a time-out (time passed in).

use thiserror::Error;

use super::{Function, NodeId};
use crate::frame::CanFrame;

/// An SDO abort code (CiA 301, table 22).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct AbortCode(pub u32);

impl AbortCode {
    pub const TIMEOUT: AbortCode = AbortCode(0x0504_0000);
    pub const COMMAND_INVALID: AbortCode = AbortCode(0x0504_0001);
    pub const UNSUPPORTED_ACCESS: AbortCode = AbortCode(0x0601_0000);
    pub const WRITE_ONLY: AbortCode = AbortCode(0x0601_0001);
    pub const READ_ONLY: AbortCode = AbortCode(0x0601_0002);
    pub const NO_OBJECT: AbortCode = AbortCode(0x0602_0000);
    pub const CANNOT_MAP: AbortCode = AbortCode(0x0604_0041);
    pub const PDO_TOO_LONG: AbortCode = AbortCode(0x0604_0042);
    pub const LENGTH_MISMATCH: AbortCode = AbortCode(0x0607_0010);
    pub const NO_SUBINDEX: AbortCode = AbortCode(0x0609_0011);
    pub const VALUE_RANGE: AbortCode = AbortCode(0x0609_0030);
    pub const GENERAL: AbortCode = AbortCode(0x0800_0000);
    pub const DEVICE_STATE: AbortCode = AbortCode(0x0800_0022);

    pub fn describe(self) -> &'static str {
        match self {
            Self::TIMEOUT => "SDO protocol timed out",
            Self::COMMAND_INVALID => "command specifier not valid",
            Self::UNSUPPORTED_ACCESS => "unsupported access to an object",
            Self::WRITE_ONLY => "attempt to read a write-only object",
            Self::READ_ONLY => "attempt to write a read-only object",
            Self::NO_OBJECT => "object does not exist",
            Self::CANNOT_MAP => "object cannot be mapped to the PDO",
            Self::PDO_TOO_LONG => "mapped objects exceed the PDO length",
            Self::LENGTH_MISMATCH => {
                "data type does not match, length of service parameter does not match"
            }
            Self::NO_SUBINDEX => "subindex does not exist",
            Self::VALUE_RANGE => "value range of parameter exceeded",
            Self::DEVICE_STATE => "data cannot be transferred in the present device state",
            _ => "general error",
        }
    }
}

impl std::fmt::Display for AbortCode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "0x{:08X} ({})", self.0, self.describe())
    }
}

/// An object address.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Address {
    pub index: u16,
    pub subindex: u8,
}

impl std::fmt::Display for Address {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "0x{:04X}:{}", self.index, self.subindex)
    }
}

/// Client to server.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Request {
    /// Expedited download (write) of 1..=4 bytes.
    Download {
        at: Address,
        data: Vec<u8>,
    },
    /// Upload (read).
    Upload {
        at: Address,
    },
    Abort {
        at: Address,
        code: AbortCode,
    },
}

/// Server to client.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Response {
    DownloadDone {
        at: Address,
    },
    /// Expedited upload of 1..=4 bytes.
    Uploaded {
        at: Address,
        data: Vec<u8>,
    },
    Abort {
        at: Address,
        code: AbortCode,
    },
}

#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum SdoError {
    #[error("node {node}: SDO {at} aborted: {code}")]
    Aborted {
        node: u8,
        at: Address,
        code: AbortCode,
    },
    #[error("node {node}: SDO {at} timed out after {timeout_ms} ms")]
    Timeout {
        node: u8,
        at: Address,
        timeout_ms: u64,
    },
    #[error("node {node}: SDO {at}: unexpected response {frame:?}")]
    Unexpected {
        node: u8,
        at: Address,
        frame: CanFrame,
    },
    #[error("SDO data of {0} bytes is not expedited (1..=4)")]
    Length(usize),
}

fn address_bytes(at: Address) -> [u8; 3] {
    let i = at.index.to_le_bytes();
    [i[0], i[1], at.subindex]
}

fn frame_with(id: u16, command: u8, at: Address, data: &[u8]) -> CanFrame {
    let a = address_bytes(at);
    let mut bytes = [command, a[0], a[1], a[2], 0, 0, 0, 0];
    bytes[4..4 + data.len()].copy_from_slice(data);
    CanFrame::new(u32::from(id), &bytes).expect("fits")
}

fn parse_frame(frame: &CanFrame) -> Option<(u8, Address, [u8; 4])> {
    let d = frame.data();
    if d.len() != 8 {
        return None;
    }
    Some((
        d[0],
        Address {
            index: u16::from_le_bytes([d[1], d[2]]),
            subindex: d[3],
        },
        [d[4], d[5], d[6], d[7]],
    ))
}

impl Request {
    pub fn frame(&self, node: NodeId) -> Result<CanFrame, SdoError> {
        let id = Function::SdoRx.cob_id(node);
        Ok(match self {
            Request::Download { at, data } => {
                if !(1..=4).contains(&data.len()) {
                    return Err(SdoError::Length(data.len()));
                }
                // 0x23 / 0x27 / 0x2B / 0x2F: expedited, size indicated, n = 4 - len unused bytes.
                let command = 0x23 | (((4 - data.len()) as u8) << 2);
                frame_with(id, command, *at, data)
            }
            Request::Upload { at } => frame_with(id, 0x40, *at, &[]),
            Request::Abort { at, code } => frame_with(id, 0x80, *at, &code.0.to_le_bytes()),
        })
    }

    /// A request from its frame; `Err` with the abort code a server answers an invalid one with.
    pub fn parse(frame: &CanFrame) -> Result<Request, (Address, AbortCode)> {
        let Some((command, at, data)) = parse_frame(frame) else {
            return Err((
                Address {
                    index: 0,
                    subindex: 0,
                },
                AbortCode::COMMAND_INVALID,
            ));
        };
        match command {
            0x23 | 0x27 | 0x2B | 0x2F => {
                let len = 4 - usize::from((command >> 2) & 0x3);
                Ok(Request::Download {
                    at,
                    data: data[..len].to_vec(),
                })
            }
            0x40 => Ok(Request::Upload { at }),
            0x80 => Ok(Request::Abort {
                at,
                code: AbortCode(u32::from_le_bytes(data)),
            }),
            // Segmented and block transfers are not served: refuse them properly.
            _ => Err((at, AbortCode::COMMAND_INVALID)),
        }
    }
}

impl Response {
    pub fn frame(&self, node: NodeId) -> CanFrame {
        let id = Function::SdoTx.cob_id(node);
        match self {
            Response::DownloadDone { at } => frame_with(id, 0x60, *at, &[]),
            Response::Uploaded { at, data } => {
                let len = data.len().clamp(1, 4);
                let command = 0x43 | (((4 - len) as u8) << 2);
                frame_with(id, command, *at, &data[..len])
            }
            Response::Abort { at, code } => frame_with(id, 0x80, *at, &code.0.to_le_bytes()),
        }
    }

    pub fn parse(frame: &CanFrame) -> Option<Response> {
        let (command, at, data) = parse_frame(frame)?;
        Some(match command {
            0x60 => Response::DownloadDone { at },
            0x43 | 0x47 | 0x4B | 0x4F => {
                let len = 4 - usize::from((command >> 2) & 0x3);
                Response::Uploaded {
                    at,
                    data: data[..len].to_vec(),
                }
            }
            0x80 => Response::Abort {
                at,
                code: AbortCode(u32::from_le_bytes(data)),
            },
            _ => return None,
        })
    }
}

/// One client transaction in flight: the request sent at `sent_ms`, its answer awaited.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Transaction {
    pub node: NodeId,
    pub request: Request,
    pub sent_ms: u64,
    pub timeout_ms: u64,
}

/// What a transaction came to.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Outcome {
    Pending,
    Written,
    Read(Vec<u8>),
}

impl Transaction {
    pub fn new(node: NodeId, request: Request, now_ms: u64, timeout_ms: u64) -> Self {
        Self {
            node,
            request,
            sent_ms: now_ms,
            timeout_ms,
        }
    }

    fn at(&self) -> Address {
        match &self.request {
            Request::Download { at, .. } | Request::Upload { at } | Request::Abort { at, .. } => {
                *at
            }
        }
    }

    /// Feed a received frame (or none) at `now_ms`. Frames from other nodes or for other
    /// objects are ignored (`Pending`); past the time-out the transaction fails (the caller
    /// sends [`Transaction::abort_frame`]).
    pub fn poll(&self, frame: Option<&CanFrame>, now_ms: u64) -> Result<Outcome, SdoError> {
        let (node, at) = (self.node.get(), self.at());
        if let Some(frame) = frame {
            if frame.id() == Function::SdoTx.cob_id(self.node) {
                let response = Response::parse(frame).ok_or(SdoError::Unexpected {
                    node,
                    at,
                    frame: *frame,
                })?;
                match (&self.request, response) {
                    (_, Response::Abort { at: a, code }) if a == at => {
                        return Err(SdoError::Aborted { node, at, code })
                    }
                    (Request::Download { .. }, Response::DownloadDone { at: a }) if a == at => {
                        return Ok(Outcome::Written)
                    }
                    (Request::Upload { .. }, Response::Uploaded { at: a, data }) if a == at => {
                        return Ok(Outcome::Read(data))
                    }
                    _ => {
                        return Err(SdoError::Unexpected {
                            node,
                            at,
                            frame: *frame,
                        })
                    }
                }
            }
        }
        if now_ms.saturating_sub(self.sent_ms) >= self.timeout_ms {
            return Err(SdoError::Timeout {
                node,
                at,
                timeout_ms: self.timeout_ms,
            });
        }
        Ok(Outcome::Pending)
    }

    /// The abort a client sends when it gives up.
    pub fn abort_frame(&self) -> CanFrame {
        Request::Abort {
            at: self.at(),
            code: AbortCode::TIMEOUT,
        }
        .frame(self.node)
        .expect("aborts fit")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn node() -> NodeId {
        NodeId::new(2).unwrap()
    }

    const MODE: Address = Address {
        index: 0x6060,
        subindex: 0,
    };

    #[test]
    fn expedited_frames_are_byte_exact() {
        let d = |r: &Request| format!("{:?}", r.frame(node()).unwrap());
        assert_eq!(
            d(&Request::Download {
                at: MODE,
                data: vec![8]
            }),
            "602#2F60600008000000"
        );
        let hb = Address {
            index: 0x1017,
            subindex: 0,
        };
        assert_eq!(
            d(&Request::Download {
                at: hb,
                data: vec![100, 0]
            }),
            "602#2B17100064000000"
        );
        let limit = Address {
            index: 0x607D,
            subindex: 2,
        };
        assert_eq!(
            d(&Request::Download {
                at: limit,
                data: 0x0102_0304u32.to_le_bytes().to_vec()
            }),
            "602#237D600204030201"
        );
        assert_eq!(d(&Request::Upload { at: MODE }), "602#4060600000000000");
        assert_eq!(
            format!(
                "{:?}",
                Response::Uploaded {
                    at: MODE,
                    data: vec![8]
                }
                .frame(node())
            ),
            "582#4F60600008000000"
        );
        assert_eq!(
            format!("{:?}", Response::DownloadDone { at: MODE }.frame(node())),
            "582#6060600000000000"
        );
        assert_eq!(
            format!(
                "{:?}",
                Response::Abort {
                    at: MODE,
                    code: AbortCode::NO_OBJECT
                }
                .frame(node())
            ),
            "582#8060600000000206"
        );
        assert_eq!(
            Request::Download {
                at: MODE,
                data: vec![]
            }
            .frame(node()),
            Err(SdoError::Length(0))
        );
    }

    #[test]
    fn requests_and_responses_round_trip_and_bad_commands_are_refused() {
        for data in [vec![1], vec![1, 2], vec![1, 2, 3], vec![1, 2, 3, 4]] {
            let r = Request::Download {
                at: MODE,
                data: data.clone(),
            };
            assert_eq!(Request::parse(&r.frame(node()).unwrap()), Ok(r));
            let u = Response::Uploaded { at: MODE, data };
            assert_eq!(Response::parse(&u.frame(node())), Some(u));
        }
        // A segmented download initiate (0x21) is refused with "command not valid".
        let seg = CanFrame::new(0x602, &[0x21, 0x60, 0x60, 0, 8, 0, 0, 0]).unwrap();
        assert_eq!(
            Request::parse(&seg),
            Err((MODE, AbortCode::COMMAND_INVALID))
        );
    }

    #[test]
    fn a_transaction_completes_aborts_or_times_out() {
        let t = Transaction::new(node(), Request::Upload { at: MODE }, 1000, 50);
        assert_eq!(t.poll(None, 1020), Ok(Outcome::Pending));
        // Another node's answer is not ours.
        let other = Response::Uploaded {
            at: MODE,
            data: vec![8],
        }
        .frame(NodeId::new(3).unwrap());
        assert_eq!(t.poll(Some(&other), 1020), Ok(Outcome::Pending));
        let answer = Response::Uploaded {
            at: MODE,
            data: vec![8],
        }
        .frame(node());
        assert_eq!(t.poll(Some(&answer), 1030), Ok(Outcome::Read(vec![8])));
        let abort = Response::Abort {
            at: MODE,
            code: AbortCode::NO_OBJECT,
        }
        .frame(node());
        assert!(matches!(
            t.poll(Some(&abort), 1030),
            Err(SdoError::Aborted {
                node: 2,
                code: AbortCode::NO_OBJECT,
                ..
            })
        ));
        let err = t.poll(None, 1050).unwrap_err();
        assert_eq!(
            err,
            SdoError::Timeout {
                node: 2,
                at: MODE,
                timeout_ms: 50
            }
        );
        assert_eq!(
            err.to_string(),
            "node 2: SDO 0x6060:0 timed out after 50 ms"
        );
        assert_eq!(format!("{:?}", t.abort_frame()), "602#8060600000000405");
    }
}
