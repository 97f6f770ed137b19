//! The bridge between the servo loop and its drives: CAN frames, CANopen (NMT, expedited SDO,
//! SYNC, PDO, heartbeat, EMCY; CiA 301 subset) and CiA 402, drive units, bus-load arithmetic,
//! and a simulated CiA 402 drive. All of it is pure: time is passed in, frames go in and out as
//! values, so the protocol runs in unit tests without a kernel CAN stack.

pub mod burst;
pub mod busload;
pub mod canopen;
pub mod cia402;
pub mod frame;
pub mod master;
pub mod simdrive;
pub mod socketcan_transport;
pub mod transport;
pub mod units;

pub use frame::{CanFrame, FrameError};
