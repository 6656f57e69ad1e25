//! The timing model of the loop (design notes, "Time"): how SYNC paces both nodes.

use serde::{Deserialize, Serialize};

/// How the loop is clocked, the same for the controller and the emulator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// The controller sends the next SYNC as soon as a cycle is done; the emulator advances
    /// simulated time by exactly one period per SYNC: deterministic, as fast as the bus allows.
    #[default]
    Lockstep,
    /// SYNC every period from an absolute-deadline timer; simulated time follows the wall clock.
    Realtime,
}

#[cfg(feature = "alloc")]
impl core::str::FromStr for Mode {
    type Err = alloc::string::String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "lockstep" => Ok(Mode::Lockstep),
            "realtime" => Ok(Mode::Realtime),
            _ => Err(alloc::format!(
                "unknown mode '{s}': expected lockstep or realtime"
            )),
        }
    }
}
