//! CiA 402 (IEC 61800-7-201): the drive's power state machine driven by the controlword and
//! reported in the statusword, the commands a master sends to bring a drive to Operation enabled,
//! and the object indices used here.

/// Object indices of CiA 402 and CiA 301 used by the bridge.
pub mod object {
    pub const DEVICE_TYPE: u16 = 0x1000;
    pub const ERROR_REGISTER: u16 = 0x1001;
    pub const HEARTBEAT_PRODUCER_MS: u16 = 0x1017;
    /// Consumer heartbeat time (CiA 301): sub 1 is the producer's node id (bits 16-23) and
    /// its time-out in ms (bits 0-15); zero in either turns the watch off.
    pub const CONSUMER_HEARTBEAT_TIME: u16 = 0x1016;
    /// Identity object (CiA 301, mandatory): sub 1 is the vendor id.
    pub const IDENTITY: u16 = 0x1018;
    /// The simulated drive's vendor id (none assigned: zero, as in its EDS).
    pub const VENDOR_ID: u32 = 0;
    pub const CONTROLWORD: u16 = 0x6040;
    pub const STATUSWORD: u16 = 0x6041;
    pub const MODES_OF_OPERATION: u16 = 0x6060;
    pub const MODES_OF_OPERATION_DISPLAY: u16 = 0x6061;
    pub const POSITION_ACTUAL: u16 = 0x6064;
    pub const FOLLOWING_ERROR_WINDOW: u16 = 0x6065;
    pub const TORQUE_ACTUAL: u16 = 0x6077;
    pub const CURRENT_ACTUAL: u16 = 0x6078;
    pub const TARGET_POSITION: u16 = 0x607A;
    /// Sub 1 minimum, sub 2 maximum.
    pub const SOFTWARE_POSITION_LIMIT: u16 = 0x607D;
    /// Supported drive modes (bit 7: Cyclic Synchronous Position).
    pub const SUPPORTED_DRIVE_MODES: u16 = 0x6502;
    pub const SUPPORTS_CSP: u32 = 1 << 7;
    /// Modes of operation value of cyclic synchronous position.
    pub const CYCLIC_SYNCHRONOUS_POSITION: i8 = 8;
    /// Device type of a servo drive (CiA 402) profile.
    pub const DEVICE_TYPE_SERVO: u32 = 0x0002_0192;
}

/// Controlword commands (bits 0-3 and 7).
pub mod controlword {
    pub const DISABLE_VOLTAGE: u16 = 0x0000;
    pub const QUICK_STOP: u16 = 0x0002;
    pub const SHUTDOWN: u16 = 0x0006;
    pub const SWITCH_ON: u16 = 0x0007;
    /// The same bits as switch on: from Operation enabled it disables operation.
    pub const DISABLE_OPERATION: u16 = 0x0007;
    pub const ENABLE_OPERATION: u16 = 0x000F;
    /// Acts on its rising edge.
    pub const FAULT_RESET: u16 = 0x0080;
}

/// Statusword bits besides the state.
pub mod statusword {
    pub const VOLTAGE_ENABLED: u16 = 1 << 4;
    pub const WARNING: u16 = 1 << 7;
    pub const REMOTE: u16 = 1 << 9;
    pub const TARGET_REACHED: u16 = 1 << 10;
    pub const INTERNAL_LIMIT: u16 = 1 << 11;
    /// In cyclic synchronous position: the drive follows the command value.
    pub const FOLLOWS_COMMAND: u16 = 1 << 12;
    pub const FOLLOWING_ERROR: u16 = 1 << 13;
}

/// The states of the power state machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum State {
    NotReadyToSwitchOn,
    SwitchOnDisabled,
    ReadyToSwitchOn,
    SwitchedOn,
    OperationEnabled,
    QuickStopActive,
    FaultReactionActive,
    Fault,
}

impl State {
    /// Every state, in the order of CiA 402's figure.
    pub const ALL: [State; 8] = [
        State::NotReadyToSwitchOn,
        State::SwitchOnDisabled,
        State::ReadyToSwitchOn,
        State::SwitchedOn,
        State::OperationEnabled,
        State::QuickStopActive,
        State::FaultReactionActive,
        State::Fault,
    ];

    /// The state a statusword reports (mask and value of CiA 402 table 30).
    pub fn from_statusword(sw: u16) -> Option<State> {
        Some(match (sw & 0x4F, sw & 0x6F) {
            (0x00, _) => State::NotReadyToSwitchOn,
            (0x40, _) => State::SwitchOnDisabled,
            (0x0F, _) => State::FaultReactionActive,
            (0x08, _) => State::Fault,
            (_, 0x21) => State::ReadyToSwitchOn,
            (_, 0x23) => State::SwitchedOn,
            (_, 0x27) => State::OperationEnabled,
            (_, 0x07) => State::QuickStopActive,
            _ => return None,
        })
    }

    /// The statusword bits of this state (bits 0-3, 5, 6; voltage-enabled where it is).
    pub fn statusword_bits(self) -> u16 {
        match self {
            State::NotReadyToSwitchOn => 0x00,
            State::SwitchOnDisabled => 0x40,
            State::ReadyToSwitchOn => 0x21,
            State::SwitchedOn => 0x23 | statusword::VOLTAGE_ENABLED,
            State::OperationEnabled => 0x27 | statusword::VOLTAGE_ENABLED,
            State::QuickStopActive => 0x07 | statusword::VOLTAGE_ENABLED,
            State::FaultReactionActive => 0x0F,
            State::Fault => 0x08,
        }
    }

    /// Whether the drive is powered and may move.
    pub fn is_enabled(self) -> bool {
        self == State::OperationEnabled
    }
}

/// The drive side: state transitions on controlwords (CiA 402 figure 31, transitions 0-16) and
/// on faults.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DriveStateMachine {
    state: State,
    last_controlword: u16,
}

impl Default for DriveStateMachine {
    fn default() -> Self {
        Self::new()
    }
}

impl DriveStateMachine {
    /// After power on: Not ready to switch on, then (transition 1) Switch on disabled once the
    /// drive has initialised ([`Self::initialised`]).
    pub fn new() -> Self {
        Self {
            state: State::NotReadyToSwitchOn,
            last_controlword: 0,
        }
    }

    pub fn state(&self) -> State {
        self.state
    }

    /// Transition 1.
    pub fn initialised(&mut self) {
        if self.state == State::NotReadyToSwitchOn {
            self.state = State::SwitchOnDisabled;
        }
    }

    /// A fault (transition 13), from any state but Fault.
    pub fn fault(&mut self) {
        if !matches!(self.state, State::Fault | State::FaultReactionActive) {
            self.state = State::FaultReactionActive;
        }
    }

    /// The fault reaction (braking to a stop) has finished (transition 14).
    pub fn fault_reaction_done(&mut self) {
        if self.state == State::FaultReactionActive {
            self.state = State::Fault;
        }
    }

    /// The quick stop has brought the drive to a stop: it disables (transition 12, quick stop
    /// option code 2).
    pub fn quick_stop_done(&mut self) {
        if self.state == State::QuickStopActive {
            self.state = State::SwitchOnDisabled;
        }
    }

    /// Apply a controlword; returns the new state.
    pub fn apply(&mut self, cw: u16) -> State {
        let rising_fault_reset = cw & 0x80 != 0 && self.last_controlword & 0x80 == 0;
        self.last_controlword = cw;
        let low = cw & 0x0F;
        // Command decoding (CiA 402 table 28), bit 7 clear.
        let disable_voltage = low & 0x02 == 0;
        let quick_stop = low & 0x06 == 0x02;
        let shutdown = low & 0x07 == 0x06;
        let switch_on = low == 0x07;
        let enable_operation = low == 0x0F;
        use State::*;
        self.state = match self.state {
            Fault if rising_fault_reset => SwitchOnDisabled, // 15
            Fault | FaultReactionActive | NotReadyToSwitchOn => self.state,
            // A fault reset held high is no command for the other states.
            _ if cw & 0x80 != 0 => self.state,
            SwitchOnDisabled if shutdown => ReadyToSwitchOn, // 2
            SwitchOnDisabled => SwitchOnDisabled,
            ReadyToSwitchOn if switch_on => SwitchedOn, // 3
            ReadyToSwitchOn if enable_operation => OperationEnabled, // 3 + 4
            ReadyToSwitchOn if disable_voltage || quick_stop => SwitchOnDisabled, // 7
            ReadyToSwitchOn => ReadyToSwitchOn,
            SwitchedOn if enable_operation => OperationEnabled, // 4
            SwitchedOn if shutdown => ReadyToSwitchOn,          // 6
            SwitchedOn if disable_voltage || quick_stop => SwitchOnDisabled, // 10
            SwitchedOn => SwitchedOn,
            OperationEnabled if switch_on => SwitchedOn, // 5 (disable operation)
            OperationEnabled if shutdown => ReadyToSwitchOn, // 8
            OperationEnabled if disable_voltage => SwitchOnDisabled, // 9
            OperationEnabled if quick_stop => QuickStopActive, // 11
            OperationEnabled => OperationEnabled,
            QuickStopActive if disable_voltage => SwitchOnDisabled, // 12
            QuickStopActive => QuickStopActive,
        };
        self.state
    }
}

/// The master side: the controlword that moves a drive in `state` one transition towards
/// Operation enabled, given the controlword sent last (a fault reset needs a rising edge, so it
/// alternates with 0). `None`: wait (the drive is initialising or reacting to a fault).
pub fn command_towards_enabled(state: State, last_controlword: u16) -> Option<u16> {
    use controlword::*;
    Some(match state {
        State::NotReadyToSwitchOn | State::FaultReactionActive => return None,
        State::Fault if last_controlword & FAULT_RESET != 0 => DISABLE_VOLTAGE,
        State::Fault => FAULT_RESET,
        State::SwitchOnDisabled => SHUTDOWN,
        State::ReadyToSwitchOn => SWITCH_ON,
        State::SwitchedOn | State::OperationEnabled => ENABLE_OPERATION,
        State::QuickStopActive => DISABLE_VOLTAGE,
    })
}

#[cfg(test)]
mod tests {
    use super::controlword::*;
    use super::State::*;
    use super::*;

    fn drive_in(state: State) -> DriveStateMachine {
        let mut d = DriveStateMachine::new();
        d.initialised();
        let path: &[u16] = match state {
            SwitchOnDisabled => &[],
            ReadyToSwitchOn => &[SHUTDOWN],
            SwitchedOn => &[SHUTDOWN, SWITCH_ON],
            OperationEnabled => &[SHUTDOWN, SWITCH_ON, ENABLE_OPERATION],
            QuickStopActive => &[SHUTDOWN, SWITCH_ON, ENABLE_OPERATION, QUICK_STOP],
            _ => unreachable!(),
        };
        for cw in path {
            d.apply(*cw);
        }
        assert_eq!(d.state(), state);
        d
    }

    #[test]
    fn statuswords_decode_to_their_states_and_back() {
        for s in [
            NotReadyToSwitchOn,
            SwitchOnDisabled,
            ReadyToSwitchOn,
            SwitchedOn,
            OperationEnabled,
            QuickStopActive,
            FaultReactionActive,
            Fault,
        ] {
            // With unrelated bits set (remote, target reached, CSP following).
            let sw = s.statusword_bits() | statusword::REMOTE | statusword::TARGET_REACHED;
            assert_eq!(State::from_statusword(sw), Some(s), "{s:?} {sw:04X}");
        }
        assert_eq!(State::from_statusword(0x0637), Some(OperationEnabled));
        assert_eq!(State::from_statusword(0x0250), Some(SwitchOnDisabled));
        assert_eq!(State::from_statusword(0x0218), Some(Fault));
    }

    #[test]
    fn every_transition_of_figure_31() {
        // (from, controlword, to, transition)
        let table = [
            (SwitchOnDisabled, SHUTDOWN, ReadyToSwitchOn),     // 2
            (ReadyToSwitchOn, SWITCH_ON, SwitchedOn),          // 3
            (SwitchedOn, ENABLE_OPERATION, OperationEnabled),  // 4
            (OperationEnabled, DISABLE_OPERATION, SwitchedOn), // 5
            (SwitchedOn, SHUTDOWN, ReadyToSwitchOn),           // 6
            (ReadyToSwitchOn, DISABLE_VOLTAGE, SwitchOnDisabled), // 7
            (ReadyToSwitchOn, QUICK_STOP, SwitchOnDisabled),   // 7
            (OperationEnabled, SHUTDOWN, ReadyToSwitchOn),     // 8
            (OperationEnabled, DISABLE_VOLTAGE, SwitchOnDisabled), // 9
            (SwitchedOn, DISABLE_VOLTAGE, SwitchOnDisabled),   // 10
            (SwitchedOn, QUICK_STOP, SwitchOnDisabled),        // 10
            (OperationEnabled, QUICK_STOP, QuickStopActive),   // 11
            (QuickStopActive, DISABLE_VOLTAGE, SwitchOnDisabled), // 12
            (SwitchOnDisabled, SWITCH_ON, SwitchOnDisabled),   // no transition
            (QuickStopActive, ENABLE_OPERATION, QuickStopActive), // option code 2: no 16
        ];
        for (from, cw, to) in table {
            let mut d = drive_in(from);
            assert_eq!(d.apply(cw), to, "{from:?} + {cw:#06X}");
        }
        // 12 also when the quick stop has stopped the drive.
        let mut d = drive_in(QuickStopActive);
        d.quick_stop_done();
        assert_eq!(d.state(), SwitchOnDisabled);
    }

    #[test]
    fn a_fault_reacts_then_resets_only_on_a_rising_edge() {
        let mut d = drive_in(OperationEnabled);
        d.fault(); // 13
        assert_eq!(d.state(), FaultReactionActive);
        assert_eq!(d.apply(ENABLE_OPERATION), FaultReactionActive);
        d.fault_reaction_done(); // 14
        assert_eq!(d.state(), Fault);
        assert_eq!(d.apply(ENABLE_OPERATION), Fault);
        assert_eq!(d.apply(FAULT_RESET), SwitchOnDisabled); // 15
                                                            // Held high it does nothing more; a second fault needs a new edge.
        assert_eq!(d.apply(FAULT_RESET), SwitchOnDisabled);
        d.fault();
        d.fault_reaction_done();
        assert_eq!(d.apply(FAULT_RESET), Fault, "bit 7 was already high");
        assert_eq!(d.apply(DISABLE_VOLTAGE), Fault);
        assert_eq!(d.apply(FAULT_RESET), SwitchOnDisabled);
    }

    #[test]
    fn the_master_commands_bring_any_drive_to_operation_enabled() {
        for start in [
            SwitchOnDisabled,
            ReadyToSwitchOn,
            SwitchedOn,
            QuickStopActive,
        ] {
            let mut d = drive_in(start);
            let mut last = 0;
            for _ in 0..8 {
                if let Some(cw) = command_towards_enabled(d.state(), last) {
                    d.apply(cw);
                    last = cw;
                }
            }
            assert_eq!(d.state(), OperationEnabled, "from {start:?}");
        }
        let mut d = drive_in(OperationEnabled);
        d.fault();
        d.fault_reaction_done();
        let mut last = FAULT_RESET; // held high from before: needs the low step first
        for _ in 0..8 {
            if let Some(cw) = command_towards_enabled(d.state(), last) {
                d.apply(cw);
                last = cw;
            }
        }
        assert_eq!(d.state(), OperationEnabled);
        assert_eq!(command_towards_enabled(FaultReactionActive, 0), None);
    }
}
