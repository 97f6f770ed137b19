//! What every process binary does at its edges: logging set up the same way, the CAN transport
//! chosen explicitly, and the exit status from the result.

use hexapod_bridge::socketcan_transport::SocketCanTransport;
use hexapod_bridge::transport::{CanTransport, TransportError};
use hexapod_model::keys::Keys;
use tracing::{info, warn};

use crate::virtual_can::VirtualCanTransport;

/// `tracing` to stderr, filtered by `RUST_LOG` (default `info`, Zenoh's own logs at `warn`).
pub fn init_tracing() {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "info,zenoh=warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
}

/// The exit status of a process: the error logged with its causes.
pub fn exit_code<E: std::fmt::Display>(result: Result<(), E>) -> std::process::ExitCode {
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// Which CAN transport a process uses: always said on the command line (default SocketCAN);
/// the virtual bus is never chosen in its place.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum TransportChoice {
    /// The kernel's SocketCAN (vcan or a real controller).
    Socketcan,
    /// The Zenoh virtual bus, for hosts without SocketCAN.
    Virtual,
}

impl TransportChoice {
    /// Open `interface` with this transport.
    pub fn open(
        self,
        session: Option<&zenoh::Session>,
        keys: &Keys,
        interface: &str,
    ) -> Result<Box<dyn CanTransport>, TransportError> {
        Ok(match self {
            TransportChoice::Socketcan => Box::new(SocketCanTransport::open(interface)?),
            TransportChoice::Virtual => {
                let session = session.ok_or_else(|| TransportError::Bus {
                    interface: interface.to_string(),
                    detail: "the virtual bus needs a Zenoh session".into(),
                })?;
                Box::new(VirtualCanTransport::open(session, keys, interface)?)
            }
        })
    }

    /// What to say when it cannot be opened.
    pub fn hint(self) -> &'static str {
        match self {
            TransportChoice::Socketcan => " (use --transport virtual where the kernel has no CAN)",
            TransportChoice::Virtual => "",
        }
    }
}

/// Real-time scheduling and CPU pinning of the calling thread, where the system permits; a
/// refusal is logged, not fatal (the loop then runs at normal priority and says so).
pub fn apply_realtime(thread: &str, priority: Option<i32>, cpu: Option<usize>) {
    if let Some(priority) = priority {
        let param = libc::sched_param {
            sched_priority: priority,
        };
        // SAFETY: `param` is a valid sched_param; pid 0 is the calling thread.
        let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
        if rc == 0 {
            info!(priority, "{thread} under SCHED_FIFO");
        } else {
            warn!(
                priority,
                "{thread}: SCHED_FIFO not permitted ({}): normal priority",
                std::io::Error::last_os_error()
            );
        }
    }
    if let Some(cpu) = cpu {
        // SAFETY: a zeroed cpu_set_t is the empty set; CPU_SET and sched_setaffinity get a
        // valid pointer to it and its size.
        let rc = unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_SET(cpu, &mut set);
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
        };
        if rc == 0 {
            info!(cpu, "{thread} pinned");
        } else {
            warn!(
                cpu,
                "{thread}: CPU pinning not permitted ({})",
                std::io::Error::last_os_error()
            );
        }
    }
}
