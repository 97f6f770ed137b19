//! Bridge: CAN transports and the CANopen / CiA 402 protocol (issue 5).
