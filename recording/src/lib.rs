//! A walk's recordings and what is drawn of them, without a network: MCAP files of the stack's
//! samples, each channel with its schema ([`record`]: written with rate limits, read back for
//! replay, recovered when cut short), the Foxglove views of the stack's messages that recordings
//! and the live view share ([`views`]), and the time series a recording gives for plots
//! ([`series`]). The `hexapod` binary moves the bytes: Zenoh samples in and out, files, PNGs.

pub mod mcap_read;
pub mod record;
pub mod series;
pub mod testing;
pub mod views;

use std::path::PathBuf;

/// Why a recording could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    #[error("{}: cannot {action}: {source}", path.display())]
    Io {
        path: PathBuf,
        action: &'static str,
        source: std::io::Error,
    },
    #[error("the MCAP writer: {0}")]
    Write(#[from] mcap::McapError),
    #[error("{}: not an MCAP file: {source}", path.display())]
    NotMcap {
        path: PathBuf,
        source: mcap::McapError,
    },
    #[error("{}: a damaged record: {source}", path.display())]
    Damaged {
        path: PathBuf,
        source: mcap::McapError,
    },
    #[error("{}: no recorded samples", path.display())]
    NoSamples { path: PathBuf },
    #[error("no message to recover: {0}")]
    NothingToRecover(mcap::McapError),
    #[error("the recording has neither ground truth nor robot states to plot")]
    NothingToPlot,
}
