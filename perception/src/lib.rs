//! Perception: point clouds and body poses into the robot-centric elevation map (issue 3).
