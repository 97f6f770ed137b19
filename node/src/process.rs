//! What every process binary does at its edges: logging set up the same way, the CAN transport
//! chosen explicitly, and the exit status from the result.

use hexapod_bridge::socketcan_transport::SocketCanTransport;
use hexapod_bridge::transport::{CanBuses, CanTransport, EachBus, TransportError};
use hexapod_model::keys::Keys;
use tracing::{info, warn};

use crate::virtual_can::{VirtualCanBuses, VirtualCanTransport};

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

/// `N` comma-separated finite numbers, as the form `shape` (e.g. `X,Y`) says: the one parser of
/// every command line's points and poses.
pub fn parse_numbers<const N: usize>(text: &str, shape: &str) -> Result<[f64; N], String> {
    let parts: Vec<&str> = text.split(',').collect();
    if parts.len() != N {
        return Err(format!("`{text}` is not {shape}"));
    }
    let mut out = [0.0; N];
    for (o, v) in out.iter_mut().zip(parts) {
        *o = v
            .trim()
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("`{v}` in `{text}` is not a finite number"))?;
    }
    Ok(out)
}

/// `X,Y` as two finite numbers.
pub fn parse_point(text: &str) -> Result<[f64; 2], String> {
    parse_numbers(text, "X,Y")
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

    /// Open a robot's buses `interfaces` as one endpoint: on the virtual bus, one message per
    /// direction per cycle for all of them.
    pub fn open_buses(
        self,
        session: Option<&zenoh::Session>,
        keys: &Keys,
        interfaces: &[String],
    ) -> Result<Box<dyn CanBuses>, TransportError> {
        Ok(match self {
            TransportChoice::Socketcan => {
                let mut each: Vec<Box<dyn CanTransport>> = Vec::with_capacity(interfaces.len());
                for interface in interfaces {
                    each.push(Box::new(SocketCanTransport::open(interface)?));
                }
                Box::new(EachBus::new(each))
            }
            TransportChoice::Virtual => {
                let session = session.ok_or_else(|| TransportError::Bus {
                    interface: interfaces.join(","),
                    detail: "the virtual bus needs a Zenoh session".into(),
                })?;
                Box::new(VirtualCanBuses::open(session, keys, interfaces)?)
            }
        })
    }

    /// The buses `interfaces` named, with [`TransportChoice::hint`]: the context of a failure to
    /// open them.
    pub fn naming(self, interfaces: &[String]) -> String {
        format!("CAN interfaces {}{}", interfaces.join(", "), self.hint())
    }

    /// What to say when it cannot be opened.
    pub fn hint(self) -> &'static str {
        match self {
            TransportChoice::Socketcan => " (use --transport virtual where the kernel has no CAN)",
            TransportChoice::Virtual => "",
        }
    }
}

/// Lower the calling thread's scheduling priority to `nice` (0-19), for background work in a
/// process whose other threads keep time; a refusal is logged, not fatal. Linux nice values
/// are per thread: threads the caller starts afterwards inherit it, its siblings do not.
pub fn lower_priority(thread: &str, nice: i32) {
    // SAFETY: gettid has no preconditions; setpriority gets plain integers.
    let rc = unsafe {
        let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
        libc::setpriority(libc::PRIO_PROCESS, tid, nice.clamp(0, 19))
    };
    if rc != 0 {
        warn!(
            nice,
            "{thread}: lowering the priority was refused ({})",
            std::io::Error::last_os_error()
        );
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The nice value of the calling thread.
    fn own_nice() -> i32 {
        // SAFETY: as in `lower_priority`. errno is cleared first: -1 is a valid nice value.
        unsafe {
            *libc::__errno_location() = 0;
            let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
            libc::getpriority(libc::PRIO_PROCESS, tid)
        }
    }

    #[test]
    fn a_lowered_thread_is_nicer_and_its_siblings_are_not() {
        let before = own_nice();
        let (lowered, child) = std::thread::spawn(move || {
            lower_priority("test thread", 7);
            let lowered = own_nice();
            // Threads it starts inherit the value.
            (lowered, std::thread::spawn(own_nice).join().unwrap())
        })
        .join()
        .unwrap();
        // Raising priority back needs privilege, so a thread already at 7 or above stays.
        assert_eq!(lowered, before.max(7));
        assert_eq!(child, lowered);
        assert_eq!(
            own_nice(),
            before,
            "the calling thread's sibling is untouched"
        );
    }
}
