//! Sim: the robot's hardware in simulation. The depth camera is usable on its own; the terrain
//! world, IMU and drives arrive with the simulated walk.

pub mod camera;

pub use camera::DepthCamera;
