//! The master side of a bus: the drive bring-up sequence (NMT pre-operational, SDO configuration,
//! NMT start, the CiA 402 state machine to Operation enabled) with time-outs, and heartbeat
//! consumption. Pure: frames received and the time go in, frames to send come out.

use std::collections::BTreeMap;

use thiserror::Error;

use crate::canopen::pdo::{
    sign_extend, MappingEntry, PdoConfig, PdoKind, EVENT_DRIVEN, SYNCHRONOUS_EVERY_SYNC,
};
use crate::canopen::sdo::{Address, Outcome, Request, SdoError, Transaction};
use crate::canopen::{sync_frame, Function, NmtCommand, NmtState, NodeId};
use crate::cia402::{command_towards_enabled, object as od, State};
use crate::frame::CanFrame;

/// The master's heartbeat, as a drive is told to watch it: whose, and how long it may be
/// missing before the drive's fault reaction.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MasterHeartbeat {
    pub node: NodeId,
    pub timeout_ms: u16,
}

impl MasterHeartbeat {
    /// The value of 0x1016 sub 1.
    pub fn consumer_entry(&self) -> u32 {
        (u32::from(self.node.get()) << 16) | u32::from(self.timeout_ms)
    }
}

/// How one drive is set up.
#[derive(Debug, Clone, PartialEq)]
pub struct DriveSetup {
    pub node: NodeId,
    pub heartbeat_ms: u16,
    /// The master's heartbeat the drive is to watch.
    pub master_heartbeat: Option<MasterHeartbeat>,
    /// Software position limits, counts.
    pub limits_counts: [i32; 2],
    pub following_window_counts: u32,
}

/// The PDO layout of every drive: RPDO1 controlword + target (6 bytes, every SYNC), TPDO1
/// position + current (6 bytes, every SYNC), TPDO2 statusword (2 bytes, on change). Cyclic
/// traffic per drive is two 6-byte frames: one bus per leg at 1 kHz is 74.5% loaded.
pub fn pdo_layout() -> [PdoConfig; 3] {
    [
        PdoConfig {
            kind: PdoKind::Rpdo(1),
            transmission_type: SYNCHRONOUS_EVERY_SYNC,
            entries: vec![
                MappingEntry::new(od::CONTROLWORD, 0, 16),
                MappingEntry::new(od::TARGET_POSITION, 0, 32),
            ],
        },
        PdoConfig {
            kind: PdoKind::Tpdo(1),
            transmission_type: SYNCHRONOUS_EVERY_SYNC,
            entries: vec![
                MappingEntry::new(od::POSITION_ACTUAL, 0, 32),
                MappingEntry::new(od::CURRENT_ACTUAL, 0, 16),
            ],
        },
        PdoConfig {
            kind: PdoKind::Tpdo(2),
            transmission_type: EVENT_DRIVEN,
            entries: vec![MappingEntry::new(od::STATUSWORD, 0, 16)],
        },
    ]
}

impl DriveSetup {
    /// Every SDO write of the configuration, in order.
    pub fn configuration(&self) -> Vec<Request> {
        let at = |index, subindex| Address { index, subindex };
        let mut writes = vec![
            Request::Download {
                at: at(od::MODES_OF_OPERATION, 0),
                data: vec![od::CYCLIC_SYNCHRONOUS_POSITION as u8],
            },
            Request::Download {
                at: at(od::SOFTWARE_POSITION_LIMIT, 1),
                data: self.limits_counts[0].to_le_bytes().to_vec(),
            },
            Request::Download {
                at: at(od::SOFTWARE_POSITION_LIMIT, 2),
                data: self.limits_counts[1].to_le_bytes().to_vec(),
            },
            Request::Download {
                at: at(od::FOLLOWING_ERROR_WINDOW, 0),
                data: self.following_window_counts.to_le_bytes().to_vec(),
            },
        ];
        for pdo in pdo_layout() {
            writes.extend(pdo.configuration_writes(self.node));
        }
        writes.push(Request::Download {
            at: at(od::HEARTBEAT_PRODUCER_MS, 0),
            data: self.heartbeat_ms.to_le_bytes().to_vec(),
        });
        if let Some(master) = self.master_heartbeat {
            writes.push(Request::Download {
                at: at(od::CONSUMER_HEARTBEAT_TIME, 1),
                data: master.consumer_entry().to_le_bytes().to_vec(),
            });
        }
        writes
    }
}

/// The master's heartbeat producer (CiA 301): an Operational heartbeat every `period_ms`.
#[derive(Debug, Clone)]
pub struct HeartbeatProducer {
    node: NodeId,
    period_ms: u64,
    last_ms: Option<u64>,
}

impl HeartbeatProducer {
    pub fn new(node: NodeId, period_ms: u16) -> Self {
        Self {
            node,
            period_ms: u64::from(period_ms.max(1)),
            last_ms: None,
        }
    }

    /// The heartbeat, when one is due at `now_ms` (at once the first time).
    pub fn due(&mut self, now_ms: u64) -> Option<CanFrame> {
        if self
            .last_ms
            .is_some_and(|last| now_ms.saturating_sub(last) < self.period_ms)
        {
            return None;
        }
        self.last_ms = Some(now_ms);
        Some(NmtState::Operational.heartbeat(self.node))
    }
}

/// What is known of a drive from its PDOs.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DriveFeedback {
    pub statusword: Option<u16>,
    pub position_counts: Option<i32>,
    pub current_per_mille: Option<i16>,
}

impl DriveFeedback {
    pub fn state(&self) -> Option<State> {
        self.statusword.and_then(State::from_statusword)
    }

    /// Take in a TPDO of this drive (layout of [`pdo_layout`]).
    pub fn update(&mut self, node: NodeId, frame: &CanFrame) -> bool {
        let [_, tpdo1, tpdo2] = pdo_layout();
        if frame.id() == Function::Tpdo(1).cob_id(node) {
            if let Some(v) = tpdo1.unpack(frame.data()) {
                self.position_counts = Some(sign_extend(v[0], 32) as i32);
                self.current_per_mille = Some(sign_extend(v[1], 16) as i16);
                return true;
            }
        } else if frame.id() == Function::Tpdo(2).cob_id(node) {
            if let Some(v) = tpdo2.unpack(frame.data()) {
                self.statusword = Some(v[0] as u16);
                return true;
            }
        }
        false
    }
}

/// RPDO1 of a drive: controlword and target.
pub fn command_frame(node: NodeId, controlword: u16, target_counts: i32) -> CanFrame {
    let data = pdo_layout()[0].pack(&[u64::from(controlword), u64::from(target_counts as u32)]);
    CanFrame::new(u32::from(Function::Rpdo(1).cob_id(node)), &data).expect("6 bytes")
}

#[derive(Debug, Clone, PartialEq, Error)]
pub enum BringUpError {
    #[error("drive {node}: {source}")]
    Sdo {
        node: u8,
        #[source]
        source: SdoError,
    },
    #[error(
        "drive {node} did not reach Operation enabled within {timeout_ms} ms (last state {state})"
    )]
    NotEnabled {
        node: u8,
        timeout_ms: u64,
        state: String,
    },
    #[error("drive {node}: statusword read by SDO gave {bytes} bytes, not 2")]
    StatuswordLength { node: u8, bytes: usize },
}

#[derive(Debug, Clone, PartialEq)]
enum Phase {
    Configuring {
        next: usize,
        pending: Transaction,
    },
    Enabling {
        since_ms: u64,
        last_controlword: u16,
        /// When the statusword was last heard (TPDO or SDO).
        heard_ms: u64,
        /// An SDO read of the statusword under way.
        statusword_read: Option<Transaction>,
    },
    Enabled,
}

/// How long enabling waits for a statusword TPDO before reading the statusword by SDO: an
/// event-driven TPDO need not be sent until the statusword changes, so a drive may stay
/// silent after NMT start (or its TPDO2 may not be mapped as ours).
pub const STATUSWORD_SILENCE_MS: u64 = 100;

/// The bring-up of every drive on one bus, all drives in parallel.
#[derive(Debug, Clone)]
pub struct BringUp {
    drives: BTreeMap<NodeId, (DriveSetup, Vec<Request>, Phase, DriveFeedback)>,
    sdo_timeout_ms: u64,
    enable_timeout_ms: u64,
    started: bool,
}

impl BringUp {
    /// Start: returns the bring-up and the first frames (NMT pre-operational to each drive, and
    /// the first SDO request of each).
    pub fn start(
        setups: Vec<DriveSetup>,
        now_ms: u64,
        sdo_timeout_ms: u64,
        enable_timeout_ms: u64,
    ) -> (Self, Vec<CanFrame>) {
        let mut out = Vec::new();
        let mut drives = BTreeMap::new();
        for setup in setups {
            out.push(NmtCommand::EnterPreOperational.frame(Some(setup.node)));
            let requests = setup.configuration();
            let first = Transaction::new(setup.node, requests[0].clone(), now_ms, sdo_timeout_ms);
            out.push(first.request.frame(setup.node).expect("expedited"));
            drives.insert(
                setup.node,
                (
                    setup,
                    requests,
                    Phase::Configuring {
                        next: 1,
                        pending: first,
                    },
                    DriveFeedback::default(),
                ),
            );
        }
        (
            Self {
                drives,
                sdo_timeout_ms,
                enable_timeout_ms,
                started: false,
            },
            out,
        )
    }

    /// Whether every drive is in Operation enabled.
    pub fn done(&self) -> bool {
        self.drives.values().all(|d| d.2 == Phase::Enabled)
    }

    pub fn feedback(&self, node: NodeId) -> Option<&DriveFeedback> {
        self.drives.get(&node).map(|d| &d.3)
    }

    /// One cycle: the frames received since the last, the time; the frames to send. The first
    /// failure names its drive.
    pub fn poll(
        &mut self,
        received: &[CanFrame],
        now_ms: u64,
    ) -> Result<Vec<CanFrame>, BringUpError> {
        let mut out = Vec::new();
        for (node, (_, requests, phase, feedback)) in self.drives.iter_mut() {
            for f in received {
                feedback.update(*node, f);
            }
            if let Phase::Configuring { next, pending } = phase {
                let sdo_frames: Vec<&CanFrame> = received
                    .iter()
                    .filter(|f| f.id() == Function::SdoTx.cob_id(*node))
                    .collect();
                let mut outcome = Ok(Outcome::Pending);
                for f in &sdo_frames {
                    outcome = pending.poll(Some(f), now_ms);
                    if !matches!(outcome, Ok(Outcome::Pending)) {
                        break;
                    }
                }
                if sdo_frames.is_empty() {
                    outcome = pending.poll(None, now_ms);
                }
                match outcome {
                    Ok(Outcome::Pending) => {}
                    Ok(_) if *next < requests.len() => {
                        *pending = Transaction::new(
                            *node,
                            requests[*next].clone(),
                            now_ms,
                            self.sdo_timeout_ms,
                        );
                        out.push(pending.request.frame(*node).expect("expedited"));
                        *next += 1;
                    }
                    Ok(_) => {
                        *phase = Phase::Enabling {
                            since_ms: now_ms,
                            last_controlword: 0,
                            heard_ms: now_ms,
                            statusword_read: None,
                        }
                    }
                    Err(source) => {
                        if matches!(source, SdoError::Timeout { .. }) {
                            out.push(pending.abort_frame());
                        }
                        return Err(BringUpError::Sdo {
                            node: node.get(),
                            source,
                        });
                    }
                }
            }
        }
        let all_configured = self
            .drives
            .values()
            .all(|d| !matches!(d.2, Phase::Configuring { .. }));
        if all_configured && !self.started {
            self.started = true;
            for node in self.drives.keys() {
                out.push(NmtCommand::Start.frame(Some(*node)));
            }
            return Ok(out);
        }
        if !self.started {
            return Ok(out);
        }
        // Enabling: a SYNC for feedback, and each drive's next controlword with its present
        // position as the target (so enabling never moves it).
        out.push(sync_frame());
        let sdo_timeout_ms = self.sdo_timeout_ms;
        for (node, (_, _, phase, feedback)) in self.drives.iter_mut() {
            let Phase::Enabling {
                since_ms,
                last_controlword,
                heard_ms,
                statusword_read,
            } = phase
            else {
                continue;
            };
            let statusword_cob = Function::Tpdo(2).cob_id(*node);
            if received.iter().any(|f| f.id() == statusword_cob) {
                *heard_ms = now_ms;
            }
            if let Some(read) = statusword_read {
                let mut outcome = read.poll(None, now_ms);
                for f in received
                    .iter()
                    .filter(|f| f.id() == Function::SdoTx.cob_id(*node))
                {
                    outcome = read.poll(Some(f), now_ms);
                    if !matches!(outcome, Ok(Outcome::Pending)) {
                        break;
                    }
                }
                match outcome {
                    Ok(Outcome::Pending) => {}
                    Ok(Outcome::Read(data)) if data.len() == 2 => {
                        feedback.statusword = Some(u16::from_le_bytes([data[0], data[1]]));
                        *heard_ms = now_ms;
                        *statusword_read = None;
                    }
                    Ok(Outcome::Read(data)) => {
                        return Err(BringUpError::StatuswordLength {
                            node: node.get(),
                            bytes: data.len(),
                        })
                    }
                    Ok(Outcome::Written) => unreachable!("an upload is not a write"),
                    Err(source) => {
                        return Err(BringUpError::Sdo {
                            node: node.get(),
                            source,
                        })
                    }
                }
            } else if now_ms.saturating_sub(*heard_ms) >= STATUSWORD_SILENCE_MS {
                let read = Transaction::new(
                    *node,
                    Request::Upload {
                        at: Address {
                            index: od::STATUSWORD,
                            subindex: 0,
                        },
                    },
                    now_ms,
                    sdo_timeout_ms,
                );
                out.push(read.request.frame(*node).expect("expedited"));
                *statusword_read = Some(read);
            }
            let state = feedback.state();
            if state == Some(State::OperationEnabled) {
                *phase = Phase::Enabled;
                continue;
            }
            if now_ms.saturating_sub(*since_ms) > self.enable_timeout_ms {
                return Err(BringUpError::NotEnabled {
                    node: node.get(),
                    timeout_ms: self.enable_timeout_ms,
                    state: state.map_or("unknown".into(), |s| format!("{s:?}")),
                });
            }
            let (Some(state), Some(position)) = (state, feedback.position_counts) else {
                continue;
            };
            if let Some(cw) = command_towards_enabled(state, *last_controlword) {
                out.push(command_frame(*node, cw, position));
                *last_controlword = cw;
            }
        }
        Ok(out)
    }
}

/// Heartbeat consumer: every node must be heard within `timeout_ms` (three producer periods,
/// say) once it has been heard once, and in the state its heartbeat last gave.
#[derive(Debug, Clone, Default)]
pub struct HeartbeatMonitor {
    /// When each watched node was last heard (or began to be watched), and the state it gave.
    last: BTreeMap<NodeId, (u64, Option<NmtState>)>,
}

#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("drive {node}: no heartbeat for {silent_ms} ms")]
pub struct HeartbeatLost {
    pub node: u8,
    pub silent_ms: u64,
}

impl HeartbeatMonitor {
    pub fn watch(&mut self, node: NodeId, now_ms: u64) {
        self.last.entry(node).or_insert((now_ms, None));
    }

    pub fn receive(&mut self, frame: &CanFrame, now_ms: u64) {
        if let Ok((node, state)) = NmtState::parse_heartbeat(frame) {
            if let Some(entry) = self.last.get_mut(&node) {
                *entry = (now_ms, Some(state));
            }
        }
    }

    /// The first watched node silent for longer than `timeout_ms`.
    pub fn check(&self, now_ms: u64, timeout_ms: u64) -> Result<(), HeartbeatLost> {
        for (node, (at, _)) in &self.last {
            let silent_ms = now_ms.saturating_sub(*at);
            if silent_ms > timeout_ms {
                return Err(HeartbeatLost {
                    node: node.get(),
                    silent_ms,
                });
            }
        }
        Ok(())
    }

    /// The first watched node whose last heartbeat gave another state than Operational: a
    /// drive that rebooted (boot-up), was stopped or fell back to pre-operational takes no
    /// PDO, whatever it is sent.
    pub fn first_not_operational(&self) -> Option<(NodeId, NmtState)> {
        self.last.iter().find_map(|(node, (_, state))| match state {
            Some(state) if *state != NmtState::Operational => Some((*node, *state)),
            _ => None,
        })
    }

    /// The state a node's last heartbeat gave (`None`: not watched, or not heard yet).
    pub fn state(&self, node: NodeId) -> Option<NmtState> {
        self.last.get(&node).and_then(|e| e.1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn node(n: u8) -> NodeId {
        NodeId::new(n).unwrap()
    }

    #[test]
    fn a_node_heard_in_another_state_than_operational_is_named_and_an_unheard_one_is_not() {
        let mut monitor = HeartbeatMonitor::default();
        monitor.watch(node(1), 0);
        monitor.watch(node(2), 0);
        // Watched, not heard yet: no state to hold against them.
        assert_eq!(monitor.first_not_operational(), None);
        assert_eq!(monitor.state(node(1)), None);
        monitor.receive(&NmtState::Operational.heartbeat(node(1)), 10);
        monitor.receive(&NmtState::Operational.heartbeat(node(2)), 10);
        assert_eq!(monitor.first_not_operational(), None);
        // Node 2 reboots; node 9, not watched, is stopped and does not count.
        monitor.receive(&NmtState::BootUp.heartbeat(node(2)), 20);
        monitor.receive(&NmtState::Stopped.heartbeat(node(9)), 20);
        assert_eq!(
            monitor.first_not_operational(),
            Some((node(2), NmtState::BootUp))
        );
        assert_eq!(monitor.check(20, 150), Ok(()));
        // Back to operational: nothing.
        monitor.receive(&NmtState::Operational.heartbeat(node(2)), 30);
        assert_eq!(monitor.first_not_operational(), None);
    }

    #[test]
    fn the_configuration_ends_by_telling_the_drive_to_watch_the_master() {
        let mut setup = DriveSetup {
            node: node(4),
            heartbeat_ms: 50,
            master_heartbeat: None,
            limits_counts: [0, 100],
            following_window_counts: 10,
        };
        let without = setup.configuration();
        setup.master_heartbeat = Some(MasterHeartbeat {
            node: node(127),
            timeout_ms: 150,
        });
        let with = setup.configuration();
        assert_eq!(with.len(), without.len() + 1);
        // Node 127 (0x7F) in bits 16-23, 150 ms (0x0096) below: little-endian on the wire.
        assert_eq!(
            with.last(),
            Some(&Request::Download {
                at: Address {
                    index: od::CONSUMER_HEARTBEAT_TIME,
                    subindex: 1
                },
                data: vec![0x96, 0x00, 0x7F, 0x00],
            })
        );
    }

    #[test]
    fn the_master_beats_at_once_and_then_every_period() {
        let mut producer = HeartbeatProducer::new(node(127), 50);
        let beats: Vec<u64> = (1000..1200)
            .filter(|now| producer.due(*now).is_some())
            .collect();
        assert_eq!(beats, [1000, 1050, 1100, 1150]);
        let frame = HeartbeatProducer::new(node(127), 50).due(0).unwrap();
        assert_eq!(format!("{frame:?}"), "77F#05");
    }
}
