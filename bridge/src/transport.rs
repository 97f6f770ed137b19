//! CAN transports behind one small trait, so the protocol and the servo loop run the same over
//! SocketCAN, a virtual bus between processes, or an in-process bus in tests. Each transport
//! says what it is; none is ever chosen silently in place of another.

use std::sync::mpsc::{channel, Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use thiserror::Error;

use crate::frame::CanFrame;

/// Which kind of transport carries a bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TransportKind {
    /// The kernel's SocketCAN (vcan or a real controller).
    SocketCan,
    /// Frames between processes on one machine over Zenoh.
    Virtual,
    /// Frames between threads of one process (tests).
    InProcess,
}

impl std::fmt::Display for TransportKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            TransportKind::SocketCan => "socketcan",
            TransportKind::Virtual => "virtual",
            TransportKind::InProcess => "in-process",
        })
    }
}

/// A frame as received, with the receive time where the transport gives one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Received {
    pub frame: CanFrame,
    pub timestamp_ns: Option<u64>,
}

#[derive(Debug, Error)]
pub enum TransportError {
    #[error("{interface}: {source}")]
    Io {
        interface: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{interface}: the bus is closed")]
    Closed { interface: String },
    #[error("{interface}: bus error: {detail}")]
    Bus { interface: String, detail: String },
}

/// One endpoint on a CAN bus.
pub trait CanTransport: Send {
    fn interface(&self) -> &str;
    fn kind(&self) -> TransportKind;
    fn send(&mut self, frame: &CanFrame) -> Result<(), TransportError>;
    /// Send `frames` in order, as one burst where the transport can carry one (the virtual
    /// bus: one message instead of one per frame); a CAN bus sends them one by one.
    fn send_burst(&mut self, frames: &[CanFrame]) -> Result<(), TransportError> {
        frames.iter().try_for_each(|f| self.send(f))
    }
    /// The next frame from another endpoint, waiting at most `timeout` (`None`: none came).
    fn recv(&mut self, timeout: Duration) -> Result<Option<Received>, TransportError>;
}

/// The endpoints of an in-process bus: id and where its frames go.
type Endpoints = Arc<Mutex<Vec<(usize, Sender<CanFrame>)>>>;

/// A broadcast bus inside one process: every frame sent reaches every other endpoint, in order,
/// as on a CAN bus (an endpoint does not receive its own frames).
#[derive(Debug, Clone, Default)]
pub struct InProcessBus {
    name: String,
    endpoints: Endpoints,
}

impl InProcessBus {
    pub fn new(name: &str) -> Self {
        Self {
            name: name.to_string(),
            endpoints: Arc::default(),
        }
    }

    /// A new endpoint on the bus.
    pub fn endpoint(&self) -> InProcessEndpoint {
        let (tx, rx) = channel();
        let mut endpoints = self.endpoints.lock().expect("bus lock");
        let id = endpoints.len();
        endpoints.push((id, tx));
        InProcessEndpoint {
            id,
            bus: self.clone(),
            rx,
        }
    }
}

/// An endpoint of an [`InProcessBus`].
#[derive(Debug)]
pub struct InProcessEndpoint {
    id: usize,
    bus: InProcessBus,
    rx: Receiver<CanFrame>,
}

impl CanTransport for InProcessEndpoint {
    fn interface(&self) -> &str {
        &self.bus.name
    }

    fn kind(&self) -> TransportKind {
        TransportKind::InProcess
    }

    fn send(&mut self, frame: &CanFrame) -> Result<(), TransportError> {
        let mut endpoints = self.bus.endpoints.lock().expect("bus lock");
        // Endpoints that were dropped leave the bus.
        endpoints.retain(|(id, tx)| *id == self.id || tx.send(*frame).is_ok());
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Received>, TransportError> {
        match self.rx.recv_timeout(timeout) {
            Ok(frame) => Ok(Some(Received {
                frame,
                timestamp_ns: None,
            })),
            Err(RecvTimeoutError::Timeout) => Ok(None),
            Err(RecvTimeoutError::Disconnected) => Err(TransportError::Closed {
                interface: self.bus.name.clone(),
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_reach_every_other_endpoint_in_order() {
        let bus = InProcessBus::new("bus0");
        let (mut a, mut b, mut c) = (bus.endpoint(), bus.endpoint(), bus.endpoint());
        let f1 = CanFrame::new(0x181, &[1]).unwrap();
        let f2 = CanFrame::new(0x080, &[]).unwrap();
        a.send(&f1).unwrap();
        a.send(&f2).unwrap();
        let short = Duration::from_millis(10);
        for e in [&mut b, &mut c] {
            assert_eq!(e.recv(short).unwrap().map(|r| r.frame), Some(f1));
            assert_eq!(e.recv(short).unwrap().map(|r| r.frame), Some(f2));
            assert_eq!(e.recv(short).unwrap(), None);
        }
        assert_eq!(a.recv(short).unwrap(), None, "no echo of its own frames");
        assert_eq!(
            (a.interface(), a.kind().to_string()),
            ("bus0", "in-process".into())
        );
        // A dropped endpoint leaves the bus without breaking it.
        drop(c);
        b.send(&f1).unwrap();
        assert_eq!(a.recv(short).unwrap().map(|r| r.frame), Some(f1));
    }
}
