//! CiA 402 (drives and motion control): the power state machine of a drive, on both sides.
//!
//! A drive's state is told by its statusword (0x6041) and moved by its controlword (0x6040).
//! [`Drive`] is the device's side: it takes each controlword, makes the transitions CiA 402
//! allows and ignores the ones it does not (as a drive does), raises and resets faults, and
//! reports its statusword. [`next_controlword`] is the master's side: from a drive's
//! statusword, the controlword that moves it one step toward operation enabled.
//!
//! The transitions, by their numbers in CiA 402 (the controlword commands in brackets):
//!
//! | from | to | command |
//! |---|---|---|
//! | not ready to switch on | switch on disabled | (1, automatic) |
//! | switch on disabled | ready to switch on | shutdown (2) |
//! | ready to switch on | switched on | switch on (3) |
//! | switched on | operation enabled | enable operation (4) |
//! | operation enabled | switched on | disable operation (5) |
//! | switched on, operation enabled | ready to switch on | shutdown (6, 8) |
//! | ready, switched on, operation enabled, quick stop active | switch on disabled | disable voltage (7, 9, 10, 12) |
//! | ready to switch on, switched on | switch on disabled | quick stop (7, 10) |
//! | operation enabled | quick stop active | quick stop (11) |
//! | quick stop active | switch on disabled | the stop done, quick stop option 1 to 4 (12) |
//! | quick stop active | operation enabled | enable operation, quick stop option 5 to 8 (16) |
//! | any | fault reaction active | a fault (13) |
//! | fault reaction active | fault | the reaction done (14) |
//! | fault | switch on disabled | fault reset, a rising edge of bit 7 (15) |

use crate::frame::NodeId;

/// The controlword's bits.
pub mod controlword {
    pub const SWITCH_ON: u16 = 1 << 0;
    pub const ENABLE_VOLTAGE: u16 = 1 << 1;
    /// Active low: 0 commands a quick stop.
    pub const QUICK_STOP: u16 = 1 << 2;
    pub const ENABLE_OPERATION: u16 = 1 << 3;
    pub const FAULT_RESET: u16 = 1 << 7;
    pub const HALT: u16 = 1 << 8;

    /// The commands as a master writes them.
    pub const SHUTDOWN: u16 = ENABLE_VOLTAGE | QUICK_STOP;
    pub const SWITCH_ON_CMD: u16 = SWITCH_ON | ENABLE_VOLTAGE | QUICK_STOP;
    pub const ENABLE_OPERATION_CMD: u16 = SWITCH_ON_CMD | ENABLE_OPERATION;
    pub const DISABLE_OPERATION: u16 = SWITCH_ON_CMD;
    pub const DISABLE_VOLTAGE: u16 = 0;
    pub const QUICK_STOP_CMD: u16 = ENABLE_VOLTAGE;
}

/// The statusword's bits besides the state's.
pub mod statusword {
    pub const READY_TO_SWITCH_ON: u16 = 1 << 0;
    pub const SWITCHED_ON: u16 = 1 << 1;
    pub const OPERATION_ENABLED: u16 = 1 << 2;
    pub const FAULT: u16 = 1 << 3;
    pub const VOLTAGE_ENABLED: u16 = 1 << 4;
    /// Active low: 0 while a quick stop is active.
    pub const QUICK_STOP: u16 = 1 << 5;
    pub const SWITCH_ON_DISABLED: u16 = 1 << 6;
    pub const WARNING: u16 = 1 << 7;
    /// The drive takes its controlword from the bus.
    pub const REMOTE: u16 = 1 << 9;
    pub const TARGET_REACHED: u16 = 1 << 10;
    pub const INTERNAL_LIMIT_ACTIVE: u16 = 1 << 11;
}

/// The power states of a drive.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PowerState {
    NotReadyToSwitchOn,
    SwitchOnDisabled,
    ReadyToSwitchOn,
    SwitchedOn,
    OperationEnabled,
    QuickStopActive,
    FaultReactionActive,
    Fault,
}

impl PowerState {
    pub const ALL: [Self; 8] = [
        Self::NotReadyToSwitchOn,
        Self::SwitchOnDisabled,
        Self::ReadyToSwitchOn,
        Self::SwitchedOn,
        Self::OperationEnabled,
        Self::QuickStopActive,
        Self::FaultReactionActive,
        Self::Fault,
    ];

    /// The statusword bits that tell this state (mask, value).
    pub const fn pattern(self) -> (u16, u16) {
        match self {
            Self::NotReadyToSwitchOn => (0x4F, 0x00),
            Self::SwitchOnDisabled => (0x4F, 0x40),
            Self::ReadyToSwitchOn => (0x6F, 0x21),
            Self::SwitchedOn => (0x6F, 0x23),
            Self::OperationEnabled => (0x6F, 0x27),
            Self::QuickStopActive => (0x6F, 0x07),
            Self::FaultReactionActive => (0x4F, 0x0F),
            Self::Fault => (0x4F, 0x08),
        }
    }

    /// The state a statusword tells; `None` for a pattern CiA 402 gives no state.
    pub fn of_statusword(word: u16) -> Option<Self> {
        Self::ALL.into_iter().find(|s| {
            let (mask, value) = s.pattern();
            word & mask == value
        })
    }

    /// The state's name as CiA 402 (and Python's `canopen`) spell it.
    pub const fn name(self) -> &'static str {
        match self {
            Self::NotReadyToSwitchOn => "NOT READY TO SWITCH ON",
            Self::SwitchOnDisabled => "SWITCH ON DISABLED",
            Self::ReadyToSwitchOn => "READY TO SWITCH ON",
            Self::SwitchedOn => "SWITCHED ON",
            Self::OperationEnabled => "OPERATION ENABLED",
            Self::QuickStopActive => "QUICK STOP ACTIVE",
            Self::FaultReactionActive => "FAULT REACTION ACTIVE",
            Self::Fault => "FAULT",
        }
    }

    /// Whether the drive applies torque: operation enabled, or braking in a quick stop.
    pub const fn drives_the_motor(self) -> bool {
        matches!(self, Self::OperationEnabled | Self::QuickStopActive)
    }
}

impl std::fmt::Display for PowerState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.name().to_lowercase())
    }
}

/// What a controlword commands, decoded as CiA 402's table decodes it. Fault reset needs the
/// controlword before it (a rising edge of bit 7).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Command {
    Shutdown,
    SwitchOn,
    /// Switch on and enable operation in one word (0x0F): transition 3 then 4.
    EnableOperation,
    DisableVoltage,
    QuickStop,
    FaultReset,
}

impl Command {
    /// The command of `word`, after `previous` (for the fault reset's edge).
    pub fn of(word: u16, previous: u16) -> Self {
        use controlword::*;
        if word & FAULT_RESET != 0 && previous & FAULT_RESET == 0 {
            return Self::FaultReset;
        }
        if word & ENABLE_VOLTAGE == 0 {
            return Self::DisableVoltage;
        }
        if word & QUICK_STOP == 0 {
            return Self::QuickStop;
        }
        match (word & SWITCH_ON != 0, word & ENABLE_OPERATION != 0) {
            (false, _) => Self::Shutdown,
            (true, false) => Self::SwitchOn,
            (true, true) => Self::EnableOperation,
        }
    }
}

/// What a drive does on a quick stop (0x605A): 0 disable the drive function at once; 1 to 4
/// stop (on the slow-down ramp, the quick-stop ramp, the current limit or the voltage limit)
/// and then disable; 5 to 8 stop the same ways and stay in quick stop active.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct QuickStopOption(pub i16);

impl QuickStopOption {
    /// Quick-stop ramp, then switch on disabled: the default of most drives.
    pub const DEFAULT: Self = Self(2);

    fn disables_at_once(self) -> bool {
        self.0 == 0
    }

    fn stays_after_stop(self) -> bool {
        (5..=8).contains(&self.0)
    }
}

/// A drive's power state machine.
#[derive(Debug, Clone)]
pub struct Drive {
    state: PowerState,
    quick_stop: QuickStopOption,
    previous_controlword: u16,
    /// Set by the drive's physics: torque is being limited (statusword bit 11).
    pub internal_limit: bool,
}

impl Drive {
    /// A drive just powered: not ready to switch on until [`Drive::initialised`].
    pub fn new(quick_stop: QuickStopOption) -> Self {
        Self {
            state: PowerState::NotReadyToSwitchOn,
            quick_stop,
            previous_controlword: 0,
            internal_limit: false,
        }
    }

    pub fn state(&self) -> PowerState {
        self.state
    }

    pub fn set_quick_stop_option(&mut self, option: QuickStopOption) {
        self.quick_stop = option;
    }

    /// Its self-test done (transition 1).
    pub fn initialised(&mut self) {
        if self.state == PowerState::NotReadyToSwitchOn {
            self.state = PowerState::SwitchOnDisabled;
        }
    }

    /// A controlword from the master: the transition it commands from this state, if CiA 402
    /// has one; any other command is ignored. The state after it.
    pub fn on_controlword(&mut self, word: u16) -> PowerState {
        use PowerState::*;
        let command = Command::of(word, self.previous_controlword);
        self.previous_controlword = word;
        self.state = match (self.state, command) {
            (Fault, Command::FaultReset) => SwitchOnDisabled,
            (SwitchOnDisabled, Command::Shutdown) => ReadyToSwitchOn,
            (ReadyToSwitchOn, Command::SwitchOn) => SwitchedOn,
            // 0x0F from ready to switch on: 3 then 4, as drives take it.
            (ReadyToSwitchOn | SwitchedOn, Command::EnableOperation) => OperationEnabled,
            (OperationEnabled, Command::SwitchOn) => SwitchedOn,
            (SwitchedOn | OperationEnabled, Command::Shutdown) => ReadyToSwitchOn,
            (
                ReadyToSwitchOn | SwitchedOn | OperationEnabled | QuickStopActive,
                Command::DisableVoltage,
            ) => SwitchOnDisabled,
            (ReadyToSwitchOn | SwitchedOn, Command::QuickStop) => SwitchOnDisabled,
            (OperationEnabled, Command::QuickStop) if self.quick_stop.disables_at_once() => {
                SwitchOnDisabled
            }
            (OperationEnabled, Command::QuickStop) => QuickStopActive,
            (QuickStopActive, Command::EnableOperation) if self.quick_stop.stays_after_stop() => {
                OperationEnabled
            }
            (state, _) => state,
        };
        self.state
    }

    /// A controlword taken without its transition (a drive that refuses to be enabled now):
    /// it is the word a fault reset's edge is judged against next.
    pub fn hold(&mut self, word: u16) {
        self.previous_controlword = word;
    }

    /// The motor has come to rest in a quick stop: with options 1 to 4 the drive disables
    /// (transition 12).
    pub fn stopped(&mut self) {
        if self.state == PowerState::QuickStopActive && !self.quick_stop.stays_after_stop() {
            self.state = PowerState::SwitchOnDisabled;
        }
    }

    /// A fault (transition 13): the drive reacts, then is in fault until reset.
    pub fn fault(&mut self) {
        if self.state != PowerState::Fault {
            self.state = PowerState::FaultReactionActive;
        }
    }

    /// The fault reaction is done (transition 14).
    pub fn fault_reaction_done(&mut self) {
        if self.state == PowerState::FaultReactionActive {
            self.state = PowerState::Fault;
        }
    }

    /// The statusword: the state's bits, voltage enabled while the power stage is on, remote
    /// (the controlword comes from the bus), the internal limit.
    pub fn statusword(&self) -> u16 {
        use statusword::*;
        let (_, state_bits) = self.state.pattern();
        let voltage = match self.state {
            PowerState::SwitchedOn
            | PowerState::OperationEnabled
            | PowerState::QuickStopActive
            | PowerState::FaultReactionActive => VOLTAGE_ENABLED,
            _ => 0,
        };
        // Bit 5 (quick stop, active low) is part of the state for the 0x6F patterns; in the
        // others it reads 1 unless a quick stop is active.
        let quick_stop = match self.state {
            PowerState::NotReadyToSwitchOn
            | PowerState::SwitchOnDisabled
            | PowerState::FaultReactionActive
            | PowerState::Fault => QUICK_STOP,
            _ => 0,
        };
        let limit = if self.internal_limit {
            INTERNAL_LIMIT_ACTIVE
        } else {
            0
        };
        state_bits | voltage | quick_stop | REMOTE | limit
    }
}

/// The master's step: the controlword that moves a drive in `state` one transition toward
/// operation enabled, given the controlword it was sent last (a fault reset is a rising edge,
/// so one with bit 7 already set is first taken back). `None` while the drive moves by itself
/// (not ready to switch on, fault reaction active).
pub fn next_controlword(state: PowerState, last_sent: u16) -> Option<u16> {
    use controlword::*;
    Some(match state {
        PowerState::NotReadyToSwitchOn | PowerState::FaultReactionActive => return None,
        PowerState::Fault if last_sent & FAULT_RESET != 0 => DISABLE_VOLTAGE,
        PowerState::Fault => FAULT_RESET,
        PowerState::SwitchOnDisabled => SHUTDOWN,
        PowerState::ReadyToSwitchOn => SWITCH_ON_CMD,
        PowerState::SwitchedOn | PowerState::OperationEnabled => ENABLE_OPERATION_CMD,
        // Through switch on disabled, as a stopped drive is brought back.
        PowerState::QuickStopActive => DISABLE_VOLTAGE,
    })
}

/// A drive's node and what the master last knew of it, for messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DriveStatus {
    pub node: NodeId,
    pub statusword: u16,
}

impl std::fmt::Display for DriveStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match PowerState::of_statusword(self.statusword) {
            Some(s) => write!(
                f,
                "drive {:#04x}: {s} (statusword {:#06x})",
                self.node.get(),
                self.statusword
            ),
            None => write!(
                f,
                "drive {:#04x}: statusword {:#06x}, no CiA 402 state",
                self.node.get(),
                self.statusword
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::controlword::*;
    use super::PowerState::*;
    use super::*;

    fn drive_in(state: PowerState, option: i16) -> Drive {
        let mut d = Drive::new(QuickStopOption(option));
        d.initialised();
        let path: &[u16] = match state {
            NotReadyToSwitchOn => return Drive::new(QuickStopOption(option)),
            SwitchOnDisabled => &[],
            ReadyToSwitchOn => &[SHUTDOWN],
            SwitchedOn => &[SHUTDOWN, SWITCH_ON_CMD],
            OperationEnabled => &[SHUTDOWN, SWITCH_ON_CMD, ENABLE_OPERATION_CMD],
            QuickStopActive => &[
                SHUTDOWN,
                SWITCH_ON_CMD,
                ENABLE_OPERATION_CMD,
                QUICK_STOP_CMD,
            ],
            FaultReactionActive | Fault => {
                d.fault();
                if state == Fault {
                    d.fault_reaction_done();
                }
                &[]
            }
        };
        for w in path {
            d.on_controlword(*w);
        }
        assert_eq!(d.state(), state);
        d
    }

    #[test]
    fn each_state_reads_back_from_its_own_statusword() {
        for s in PowerState::ALL {
            let d = drive_in(s, 2);
            assert_eq!(PowerState::of_statusword(d.statusword()), Some(s), "{s}");
            assert_ne!(d.statusword() & statusword::REMOTE, 0);
        }
        // Bits outside the patterns do not change the state.
        assert_eq!(
            PowerState::of_statusword(0x0627 | 0x8000),
            Some(OperationEnabled)
        );
        // Ready to switch on's bits with bit 5 low: no state.
        assert_eq!(PowerState::of_statusword(0x0001), None);
    }

    /// Every transition of the table in the module's documentation, and commands a state has
    /// no transition for are ignored.
    #[test]
    fn the_controlword_makes_cia_402s_transitions_and_no_other() {
        let cases: &[(PowerState, u16, i16, PowerState)] = &[
            (SwitchOnDisabled, SHUTDOWN, 2, ReadyToSwitchOn),
            (ReadyToSwitchOn, SWITCH_ON_CMD, 2, SwitchedOn),
            (ReadyToSwitchOn, ENABLE_OPERATION_CMD, 2, OperationEnabled),
            (SwitchedOn, ENABLE_OPERATION_CMD, 2, OperationEnabled),
            (OperationEnabled, DISABLE_OPERATION, 2, SwitchedOn),
            (SwitchedOn, SHUTDOWN, 2, ReadyToSwitchOn),
            (OperationEnabled, SHUTDOWN, 2, ReadyToSwitchOn),
            (ReadyToSwitchOn, DISABLE_VOLTAGE, 2, SwitchOnDisabled),
            (SwitchedOn, DISABLE_VOLTAGE, 2, SwitchOnDisabled),
            (OperationEnabled, DISABLE_VOLTAGE, 2, SwitchOnDisabled),
            (QuickStopActive, DISABLE_VOLTAGE, 2, SwitchOnDisabled),
            (ReadyToSwitchOn, QUICK_STOP_CMD, 2, SwitchOnDisabled),
            (SwitchedOn, QUICK_STOP_CMD, 2, SwitchOnDisabled),
            (OperationEnabled, QUICK_STOP_CMD, 2, QuickStopActive),
            (OperationEnabled, QUICK_STOP_CMD, 0, SwitchOnDisabled),
            (QuickStopActive, ENABLE_OPERATION_CMD, 6, OperationEnabled),
            (QuickStopActive, ENABLE_OPERATION_CMD, 2, QuickStopActive),
            (Fault, FAULT_RESET, 2, SwitchOnDisabled),
            // Ignored: no such transition.
            (SwitchOnDisabled, SWITCH_ON_CMD, 2, SwitchOnDisabled),
            (SwitchOnDisabled, ENABLE_OPERATION_CMD, 2, SwitchOnDisabled),
            (Fault, SHUTDOWN, 2, Fault),
            (Fault, ENABLE_OPERATION_CMD, 2, Fault),
            (FaultReactionActive, FAULT_RESET, 2, FaultReactionActive),
            (NotReadyToSwitchOn, SHUTDOWN, 2, NotReadyToSwitchOn),
        ];
        for &(from, word, option, to) in cases {
            let mut d = drive_in(from, option);
            assert_eq!(
                d.on_controlword(word),
                to,
                "{from} + {word:#06x} (option {option})"
            );
        }
    }

    #[test]
    fn a_fault_reset_is_a_rising_edge_and_a_stop_ends_a_quick_stop_by_its_option() {
        let mut d = drive_in(OperationEnabled, 2);
        d.fault();
        assert_eq!(d.state(), FaultReactionActive);
        d.fault_reaction_done();
        assert_eq!(d.state(), Fault);
        d.on_controlword(FAULT_RESET);
        assert_eq!(d.state(), SwitchOnDisabled);
        // Bit 7 held high is no second reset.
        d.fault();
        d.fault_reaction_done();
        d.on_controlword(FAULT_RESET);
        assert_eq!(d.state(), Fault);
        d.on_controlword(0);
        d.on_controlword(FAULT_RESET);
        assert_eq!(d.state(), SwitchOnDisabled);
        // Options 1 to 4 disable once stopped; 5 to 8 hold the quick stop.
        for (option, after) in [
            (1, SwitchOnDisabled),
            (4, SwitchOnDisabled),
            (5, QuickStopActive),
            (8, QuickStopActive),
        ] {
            let mut d = drive_in(QuickStopActive, option);
            d.stopped();
            assert_eq!(d.state(), after, "option {option}");
        }
    }

    /// The master's steps bring a drive from any state to operation enabled, a fault reset's
    /// edge included.
    #[test]
    fn the_masters_steps_reach_operation_enabled_from_every_state() {
        for from in PowerState::ALL {
            let mut d = drive_in(from, 2);
            let mut sent = 0;
            for _ in 0..8 {
                match next_controlword(PowerState::of_statusword(d.statusword()).unwrap(), sent) {
                    Some(w) => {
                        sent = w;
                        d.on_controlword(w);
                    }
                    // The drive moves by itself.
                    None => {
                        d.initialised();
                        d.fault_reaction_done();
                    }
                }
            }
            assert_eq!(d.state(), OperationEnabled, "from {from}");
        }
        // A fault reset after a word with bit 7 set takes the bit back first.
        assert_eq!(next_controlword(Fault, FAULT_RESET), Some(DISABLE_VOLTAGE));
        assert_eq!(next_controlword(Fault, DISABLE_VOLTAGE), Some(FAULT_RESET));
    }
}
