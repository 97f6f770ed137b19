//! Servo: step plans into 1 kHz screw commands, touchdown handling, robot state (issue 5).
