//! Support for the processes' cross-process tests and benchmarks: the shipped configuration
//! and a child process that cannot outlive its test.

use std::path::PathBuf;
use std::process::Child;

/// The workspace's shipped `config/`.
pub fn shipped_config() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../config"))
}

/// A child process killed and reaped when dropped (a failing test does not leave it running).
pub struct KillOnDrop(pub Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}
