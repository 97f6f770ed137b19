//! Sim: the simulated world, depth camera, IMU and drives (issues 3 and 6).
