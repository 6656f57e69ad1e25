//! The emulator as a protocol node, sans-IO: the DAQ state machine ([`crate::daq`]) over the
//! two SRV02 servos ([`crate::plant::ServoPlant`]), speaking the native protocol
//! ([`crate::profile::NativeWire`]).

use crate::config::{EmulatorConfig, EmulatorConfigError};
use crate::daq::DaqNode;
use crate::plant::{Plant, ServoPlant};
use crate::profile::NativeWire;
use crate::servo::Axis;

pub use crate::daq::DaqEvent;

/// The pantograph's DAQ emulator.
pub type EmulatorNode = DaqNode<ServoPlant, NativeWire>;

impl EmulatorNode {
    /// The emulator of a configuration, validated.
    pub fn new(cfg: EmulatorConfig) -> Result<Self, EmulatorConfigError> {
        let plant = ServoPlant::new(&cfg)?;
        native_node(&cfg, plant)
    }

    pub fn axes(&self) -> &[Axis; 2] {
        self.plant().axes()
    }
}

/// The emulator of `cfg` (validated) over `plant`, speaking the native protocol.
pub fn native_node<P: Plant>(
    cfg: &EmulatorConfig,
    plant: P,
) -> Result<DaqNode<P, NativeWire>, EmulatorConfigError> {
    cfg.validate()?;
    Ok(DaqNode::of_config(cfg, plant, NativeWire::new(&cfg.faults)))
}
