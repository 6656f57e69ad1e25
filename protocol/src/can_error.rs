//! CAN error frames decoded into their classes, sans-IO: the SocketCAN edge hands over the
//! error frame's class bits (its ID without `CAN_ERR_FLAG`) and its eight data bytes, as
//! linux/can/error.h lays them out.

use alloc::vec;
use alloc::vec::Vec;
use serde::{Deserialize, Serialize};

/// Error class bits of an error frame's ID (linux/can/error.h).
pub mod bits {
    pub const TX_TIMEOUT: u32 = 0x001;
    pub const LOST_ARBITRATION: u32 = 0x002;
    pub const CONTROLLER: u32 = 0x004;
    pub const PROTOCOL: u32 = 0x008;
    pub const TRANSCEIVER: u32 = 0x010;
    pub const NO_ACK: u32 = 0x020;
    pub const BUS_OFF: u32 = 0x040;
    pub const BUS_ERROR: u32 = 0x080;
    pub const RESTARTED: u32 = 0x100;
    /// data[6] and data[7] hold the TX and RX error counters.
    pub const COUNTERS: u32 = 0x200;

    /// data[1] of a controller error (`CAN_ERR_CRTL_*`).
    pub const CRTL_RX_OVERFLOW: u8 = 0x01;
    pub const CRTL_TX_OVERFLOW: u8 = 0x02;
    pub const CRTL_RX_WARNING: u8 = 0x04;
    pub const CRTL_TX_WARNING: u8 = 0x08;
    pub const CRTL_RX_PASSIVE: u8 = 0x10;
    pub const CRTL_TX_PASSIVE: u8 = 0x20;
    /// Back to error-active.
    pub const CRTL_ACTIVE: u8 = 0x40;

    /// data[2] of a protocol error (`CAN_ERR_PROT_*`): the kind of violation.
    pub const PROT_BIT: u8 = 0x01;
    pub const PROT_FORM: u8 = 0x02;
    pub const PROT_STUFF: u8 = 0x04;
}

/// What an error frame says, one class per fact (a frame may carry several).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ErrorClass {
    /// A controller's error counter reached the warning level (96).
    ErrorWarning,
    /// A counter reached 128: the controller may only send passive error flags.
    ErrorPassive,
    /// The controller is back to error-active.
    ErrorActive,
    /// The transmit error counter passed 255: the controller left the bus.
    BusOff,
    /// The controller was restarted after a bus-off.
    Restarted,
    /// A frame was not acknowledged: nobody else on the bus (or a wrong bit rate).
    NoAck,
    LostArbitration,
    /// Other controller problems: receive or transmit buffer overflow, unspecified.
    Controller,
    /// A protocol violation: bit, form or stuff error, and where in the frame.
    Protocol,
    TxTimeout,
    Transceiver,
    BusError,
}

impl ErrorClass {
    pub const ALL: [ErrorClass; 12] = [
        Self::ErrorWarning,
        Self::ErrorPassive,
        Self::ErrorActive,
        Self::BusOff,
        Self::Restarted,
        Self::NoAck,
        Self::LostArbitration,
        Self::Controller,
        Self::Protocol,
        Self::TxTimeout,
        Self::Transceiver,
        Self::BusError,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Self::ErrorWarning => "error-warning",
            Self::ErrorPassive => "error-passive",
            Self::ErrorActive => "error-active",
            Self::BusOff => "bus-off",
            Self::Restarted => "restarted",
            Self::NoAck => "no-ack",
            Self::LostArbitration => "lost-arbitration",
            Self::Controller => "controller",
            Self::Protocol => "protocol",
            Self::TxTimeout => "tx-timeout",
            Self::Transceiver => "transceiver",
            Self::BusError => "bus-error",
        }
    }

    /// Whether the controller is error-passive after an error frame of `classes`, from
    /// `passive` before it: it becomes passive on error-passive, and stops being so on
    /// error-active, a restart, or a warning without passive (its counters came back below
    /// 128).
    pub fn passive_after(passive: bool, classes: &[ErrorClass]) -> bool {
        let has = |c| classes.contains(&c);
        if has(Self::ErrorPassive) {
            true
        } else if has(Self::ErrorActive) || has(Self::Restarted) || has(Self::ErrorWarning) {
            false
        } else {
            passive
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|c| c.name() == name)
    }

    /// The error frame a driver sends for this class alone: its class bits and data, as
    /// linux/can/error.h has them (the controller's classes both directions at once).
    pub fn frame(self) -> (u32, [u8; 8]) {
        let mut data = [0u8; 8];
        let id = match self {
            Self::ErrorWarning => {
                data[1] = bits::CRTL_RX_WARNING | bits::CRTL_TX_WARNING;
                bits::CONTROLLER
            }
            Self::ErrorPassive => {
                data[1] = bits::CRTL_RX_PASSIVE | bits::CRTL_TX_PASSIVE;
                bits::CONTROLLER
            }
            Self::ErrorActive => {
                data[1] = bits::CRTL_ACTIVE;
                bits::CONTROLLER
            }
            Self::Controller => {
                data[1] = bits::CRTL_RX_OVERFLOW;
                bits::CONTROLLER
            }
            Self::Protocol => {
                data[2] = bits::PROT_STUFF;
                bits::PROTOCOL
            }
            Self::BusOff => bits::BUS_OFF,
            Self::Restarted => bits::RESTARTED,
            Self::NoAck => bits::NO_ACK,
            Self::LostArbitration => bits::LOST_ARBITRATION,
            Self::TxTimeout => bits::TX_TIMEOUT,
            Self::Transceiver => bits::TRANSCEIVER,
            Self::BusError => bits::BUS_ERROR,
        };
        (id, data)
    }
}

impl core::fmt::Display for ErrorClass {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

/// The classes of an error frame, in [`ErrorClass::ALL`]'s order, each once.
pub fn classes(class_bits: u32, data: &[u8; 8]) -> Vec<ErrorClass> {
    use ErrorClass as C;
    let mut out = vec![];
    let crtl = data[1];
    if class_bits & bits::CONTROLLER != 0 {
        if crtl & (bits::CRTL_RX_WARNING | bits::CRTL_TX_WARNING) != 0 {
            out.push(C::ErrorWarning);
        }
        if crtl & (bits::CRTL_RX_PASSIVE | bits::CRTL_TX_PASSIVE) != 0 {
            out.push(C::ErrorPassive);
        }
        if crtl & bits::CRTL_ACTIVE != 0 {
            out.push(C::ErrorActive);
        }
    }
    let flag = |bit: u32, class: ErrorClass, out: &mut Vec<ErrorClass>| {
        if class_bits & bit != 0 {
            out.push(class);
        }
    };
    flag(bits::BUS_OFF, C::BusOff, &mut out);
    flag(bits::RESTARTED, C::Restarted, &mut out);
    flag(bits::NO_ACK, C::NoAck, &mut out);
    flag(bits::LOST_ARBITRATION, C::LostArbitration, &mut out);
    // Overflows, or a controller error that names none of the states.
    let states = bits::CRTL_RX_WARNING
        | bits::CRTL_TX_WARNING
        | bits::CRTL_RX_PASSIVE
        | bits::CRTL_TX_PASSIVE
        | bits::CRTL_ACTIVE;
    if class_bits & bits::CONTROLLER != 0 && (crtl & !states != 0 || crtl == 0) {
        out.push(C::Controller);
    }
    flag(bits::PROTOCOL, C::Protocol, &mut out);
    flag(bits::TX_TIMEOUT, C::TxTimeout, &mut out);
    flag(bits::TRANSCEIVER, C::Transceiver, &mut out);
    flag(bits::BUS_ERROR, C::BusError, &mut out);
    out
}

/// The error counters an error frame carries (`CAN_ERR_CNT`): (TX, RX).
pub fn counters(class_bits: u32, data: &[u8; 8]) -> Option<(u8, u8)> {
    (class_bits & bits::COUNTERS != 0).then_some((data[6], data[7]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_class_alone_decodes_to_itself() {
        for class in ErrorClass::ALL {
            let (id, data) = class.frame();
            assert_eq!(classes(id, &data), vec![class], "{class}");
            assert_eq!(ErrorClass::from_name(class.name()), Some(class));
        }
    }

    #[test]
    fn a_frame_with_several_facts_names_each() {
        // error.h: a controller going error-passive on transmit while a stuff error is
        // reported, with the counters (TX 128, RX 3).
        let mut data = [0u8; 8];
        data[1] = bits::CRTL_TX_PASSIVE;
        data[2] = bits::PROT_STUFF;
        data[6] = 128;
        data[7] = 3;
        let id = bits::CONTROLLER | bits::PROTOCOL | bits::COUNTERS;
        assert_eq!(
            classes(id, &data),
            vec![ErrorClass::ErrorPassive, ErrorClass::Protocol]
        );
        assert_eq!(counters(id, &data), Some((128, 3)));
        assert_eq!(counters(bits::BUS_OFF, &data), None);
        // A controller error without any state bit is still a controller error.
        assert_eq!(
            classes(bits::CONTROLLER, &[0; 8]),
            vec![ErrorClass::Controller]
        );
    }
}
