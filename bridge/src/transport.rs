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

/// A transport error on bus `bus` of a set ([`CanBuses`]).
#[derive(Debug, Error)]
#[error("{error}")]
pub struct BusError {
    /// The bus's index in the set.
    pub bus: usize,
    #[source]
    pub error: TransportError,
}

/// A robot's CAN buses as one endpoint, as the servo and the simulated drives use them: each
/// cycle's frames for every bus go out together, as one message where the transport carries
/// one (the virtual bus), bus by bus where each bus is its own device (SocketCAN).
pub trait CanBuses: Send {
    fn kind(&self) -> TransportKind;
    /// The buses' interface names, in the set's order.
    fn interfaces(&self) -> &[String];
    /// Send `bursts[b]` on bus `b`, in order; buses past `bursts`' end get nothing. Every bus
    /// is tried: the errors are those of the buses that failed.
    fn send_bursts(&mut self, bursts: &[Vec<CanFrame>]) -> Vec<BusError>;
    /// Hand every frame received so far, from every bus, to `sink(bus, frame)`, each bus's in
    /// order. The errors are those of the buses that failed (the others are still drained).
    fn drain(&mut self, sink: &mut dyn FnMut(usize, Received)) -> Vec<BusError>;
    /// Wait at most `timeout` for a frame on bus `bus` (or on any, where the transport has one
    /// queue for all); what comes is kept for the next [`CanBuses::drain`].
    fn wait(&mut self, bus: usize, timeout: Duration) -> Result<(), BusError>;
}

/// Buses that are each their own transport (SocketCAN, in-process), as one [`CanBuses`].
pub struct EachBus {
    transports: Vec<Box<dyn CanTransport>>,
    interfaces: Vec<String>,
    /// A frame taken by [`CanBuses::wait`], handed out first by the next drain.
    held: Option<(usize, Received)>,
}

impl EachBus {
    /// The set of `transports`, in order; they should all be of one kind.
    pub fn new(transports: Vec<Box<dyn CanTransport>>) -> Self {
        let interfaces = transports
            .iter()
            .map(|t| t.interface().to_string())
            .collect();
        Self {
            transports,
            interfaces,
            held: None,
        }
    }
}

impl CanBuses for EachBus {
    fn kind(&self) -> TransportKind {
        self.transports
            .first()
            .map_or(TransportKind::InProcess, |t| t.kind())
    }

    fn interfaces(&self) -> &[String] {
        &self.interfaces
    }

    fn send_bursts(&mut self, bursts: &[Vec<CanFrame>]) -> Vec<BusError> {
        let mut errors = Vec::new();
        for (bus, (transport, burst)) in self.transports.iter_mut().zip(bursts).enumerate() {
            if burst.is_empty() {
                continue;
            }
            if let Err(error) = transport.send_burst(burst) {
                errors.push(BusError { bus, error });
            }
        }
        errors
    }

    fn drain(&mut self, sink: &mut dyn FnMut(usize, Received)) -> Vec<BusError> {
        if let Some((bus, received)) = self.held.take() {
            sink(bus, received);
        }
        let mut errors = Vec::new();
        for (bus, transport) in self.transports.iter_mut().enumerate() {
            loop {
                match transport.recv(Duration::ZERO) {
                    Ok(Some(received)) => sink(bus, received),
                    Ok(None) => break,
                    Err(error) => {
                        errors.push(BusError { bus, error });
                        break;
                    }
                }
            }
        }
        errors
    }

    fn wait(&mut self, bus: usize, timeout: Duration) -> Result<(), BusError> {
        if self.held.is_some() {
            return Ok(());
        }
        let Some(transport) = self.transports.get_mut(bus) else {
            return Ok(());
        };
        match transport.recv(timeout) {
            Ok(received) => {
                self.held = received.map(|r| (bus, r));
                Ok(())
            }
            Err(error) => Err(BusError { bus, error }),
        }
    }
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

    #[test]
    fn each_bus_sends_every_bus_its_burst_and_drains_them_all() {
        let (bus0, bus1) = (InProcessBus::new("bus0"), InProcessBus::new("bus1"));
        let (mut drive0, mut drive1) = (bus0.endpoint(), bus1.endpoint());
        let mut master = EachBus::new(vec![Box::new(bus0.endpoint()), Box::new(bus1.endpoint())]);
        assert_eq!(master.interfaces(), ["bus0", "bus1"]);
        assert_eq!(master.kind(), TransportKind::InProcess);
        let f = |id: u32, k: u8| CanFrame::new(id, &[k]).unwrap();
        let errors = master.send_bursts(&[vec![f(0x201, 1), f(0x80, 0)], vec![f(0x202, 2)]]);
        assert!(errors.is_empty());
        let short = Duration::from_millis(10);
        let got = |e: &mut InProcessEndpoint| -> Vec<CanFrame> {
            std::iter::from_fn(|| e.recv(short).unwrap().map(|r| r.frame)).collect()
        };
        assert_eq!(got(&mut drive0), [f(0x201, 1), f(0x80, 0)]);
        assert_eq!(got(&mut drive1), [f(0x202, 2)]);
        // A frame waited for on one bus comes first in the next drain, then every bus's.
        drive1.send(&f(0x182, 7)).unwrap();
        drive0.send(&f(0x181, 5)).unwrap();
        drive0.send(&f(0x181, 6)).unwrap();
        master.wait(1, short).unwrap();
        let mut drained = Vec::new();
        let errors = master.drain(&mut |bus, r| drained.push((bus, r.frame)));
        assert!(errors.is_empty());
        assert_eq!(
            drained,
            [(1, f(0x182, 7)), (0, f(0x181, 5)), (0, f(0x181, 6))]
        );
        let mut none = 0;
        let _ = master.drain(&mut |_, _| none += 1);
        master.wait(0, Duration::from_millis(1)).unwrap();
        let _ = master.drain(&mut |_, _| none += 1);
        assert_eq!(
            none, 0,
            "nothing more, and a wait that times out holds nothing"
        );
    }
}
