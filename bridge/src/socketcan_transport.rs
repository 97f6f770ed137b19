//! The kernel's SocketCAN through the `socketcan` crate: classic frames on any interface (vcan0,
//! can0, ...), error frames reported as bus errors, receive timestamps from `SO_TIMESTAMPNS`.

use std::io::ErrorKind;
use std::os::fd::AsFd;
use std::time::{Duration, Instant, UNIX_EPOCH};

use nix::errno::Errno;
use nix::poll::{ppoll, PollFd, PollFlags};
use nix::sys::time::TimeSpec;

use socketcan::{CanSocket, EmbeddedFrame, Id, Socket, SocketOptions, StandardId};

use crate::frame::CanFrame;
use crate::transport::{CanTransport, Received, TransportError, TransportKind};

/// A raw CAN socket bound to one interface.
pub struct SocketCanTransport {
    interface: String,
    socket: CanSocket,
}

impl SocketCanTransport {
    /// Open `interface`, receiving every error frame and stamping every frame.
    pub fn open(interface: &str) -> Result<Self, TransportError> {
        let io = |source| TransportError::Io {
            interface: interface.to_string(),
            source,
        };
        let socket = CanSocket::open(interface).map_err(io)?;
        socket.set_error_filter_accept_all().map_err(io)?;
        socket.set_recv_timestamp(true).map_err(io)?;
        // Reads never block; waits are ppoll(2)'s, timed by high-resolution timers. (A socket
        // read timeout counts in jiffies: on a 100 Hz kernel a "1 us" timeout waits 10 ms,
        // which broke a 1 kHz cycle reading six buses.)
        socket.set_nonblocking(true).map_err(io)?;
        Ok(Self {
            interface: interface.to_string(),
            socket,
        })
    }

    /// Wait up to `timeout` for a frame to read; false when none came.
    fn wait_readable(&self, timeout: Duration) -> Result<bool, TransportError> {
        let mut fds = [PollFd::new(self.socket.as_fd(), PollFlags::POLLIN)];
        match ppoll(&mut fds, Some(TimeSpec::from_duration(timeout)), None) {
            Ok(n) => Ok(n > 0),
            Err(Errno::EINTR) => Ok(false),
            Err(e) => Err(self.io(e.into())),
        }
    }

    fn io(&self, source: std::io::Error) -> TransportError {
        TransportError::Io {
            interface: self.interface.clone(),
            source,
        }
    }
}

impl CanTransport for SocketCanTransport {
    fn interface(&self) -> &str {
        &self.interface
    }

    fn kind(&self) -> TransportKind {
        TransportKind::SocketCan
    }

    fn send(&mut self, frame: &CanFrame) -> Result<(), TransportError> {
        let id = StandardId::new(frame.id()).expect("CanFrame ids are 11-bit");
        let f = socketcan::CanFrame::new(id, frame.data()).expect("CanFrame data fits");
        self.socket.write_frame(&f).map_err(|e| self.io(e))
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Received>, TransportError> {
        let deadline = Instant::now() + timeout;
        // Frames that are not CANopen's (extended identifiers, remote frames) are skipped, not
        // reported as an idle bus.
        loop {
            let (frame, stamp) = match self.socket.read_frame_with_timestamp() {
                Ok(x) => x,
                Err(e) if e.kind() == ErrorKind::WouldBlock => {
                    let left = deadline.saturating_duration_since(Instant::now());
                    if left.is_zero() || !self.wait_readable(left)? {
                        return Ok(None);
                    }
                    continue;
                }
                Err(e) => return Err(self.io(e)),
            };
            let timestamp_ns = stamp
                .duration_since(UNIX_EPOCH)
                .ok()
                .map(|d| d.as_nanos() as u64);
            match frame {
                socketcan::CanFrame::Data(d) => {
                    let Id::Standard(id) = d.id() else {
                        continue;
                    };
                    let frame = CanFrame::new(u32::from(id.as_raw()), d.data())
                        .expect("classic frames fit");
                    return Ok(Some(Received {
                        frame,
                        timestamp_ns,
                    }));
                }
                socketcan::CanFrame::Remote(_) => continue,
                socketcan::CanFrame::Error(e) => {
                    return Err(TransportError::Bus {
                        interface: self.interface.clone(),
                        detail: e.into_error().to_string(),
                    })
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_interface_is_named_in_the_error() {
        // No such interface exists on any host: the error names it (and says why).
        let Err(e) = SocketCanTransport::open("nocan7") else {
            panic!("opened a non-existent interface");
        };
        assert!(e.to_string().starts_with("nocan7: "), "{e}");
    }
}
