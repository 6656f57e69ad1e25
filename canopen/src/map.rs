//! The plant's CANopen device map: which node is the I/O module and which are the encoders,
//! how volts become output counts, and the heartbeat times. One source for the controller
//! (what it configures), the emulator (what it is) and the tools (`hil busload`,
//! `hil conformance`). Every field has the default of a stock plant; a map TOML names only
//! what differs:
//!
//! ```toml
//! master_node = 1
//! master_heartbeat_ms = 10
//!
//! [io_module]
//! node = 0x10
//! outputs = [1, 2]          # 0x6411 sub-indices driving amplifiers 1 and 2
//! full_scale_volts = 10.0   # counts ±full_scale_counts are ±full_scale_volts
//! full_scale_counts = 32767
//! heartbeat_ms = 100        # its producer time (0x1017)
//! master_timeout_ms = 50    # its consumer time for the master's heartbeat (0x1016)
//!
//! [[encoders]]
//! node = 0x11
//! [[encoders]]
//! node = 0x12
//! ```

use crate::configure::Role;
use crate::frame::{cob, FrameError, NodeId};
use serde::{Deserialize, Serialize};

/// The whole plant as the controller sees it on CANopen.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DeviceMap {
    /// The controller's own node-ID: its heartbeat is 0x700 + this.
    pub master_node: u8,
    /// The controller's heartbeat producer time, ms.
    pub master_heartbeat_ms: u16,
    pub io_module: IoModule,
    /// One per servo, joint 1 first.
    pub encoders: Vec<Encoder>,
}

/// The CiA 401 I/O module whose analogue outputs drive the amplifiers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IoModule {
    pub node: u8,
    /// Sub-indices of 0x6411 for amplifiers 1 and 2.
    pub outputs: [u8; 2],
    pub full_scale_volts: f64,
    pub full_scale_counts: i16,
    /// Producer heartbeat time (0x1017), ms.
    pub heartbeat_ms: u16,
    /// Consumer heartbeat time for the master (0x1016), ms: outputs to their error value when
    /// the master is silent this long.
    pub master_timeout_ms: u16,
}

/// A CiA 406 rotary encoder on one servo.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Encoder {
    pub node: u8,
    /// Measuring units per revolution (0x6001).
    pub units_per_revolution: u32,
    /// Producer heartbeat time (0x1017), ms.
    pub heartbeat_ms: u16,
}

impl Default for DeviceMap {
    fn default() -> Self {
        Self {
            master_node: 0x01,
            master_heartbeat_ms: 10,
            io_module: IoModule::default(),
            encoders: vec![Encoder::at(0x11), Encoder::at(0x12)],
        }
    }
}

impl Default for IoModule {
    fn default() -> Self {
        Self {
            node: 0x10,
            outputs: [1, 2],
            full_scale_volts: 10.0,
            full_scale_counts: 32767,
            heartbeat_ms: 100,
            master_timeout_ms: 50,
        }
    }
}

impl Encoder {
    fn at(node: u8) -> Self {
        Self {
            node,
            ..Self::default()
        }
    }
}

impl Default for Encoder {
    fn default() -> Self {
        Self {
            node: 0x11,
            units_per_revolution: 4096,
            heartbeat_ms: 100,
        }
    }
}

/// A device map that cannot describe this plant.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MapError {
    #[error("device map: {0}")]
    Toml(String),
    #[error("device map: {field} = {value}: {source}")]
    Node {
        field: String,
        value: u8,
        source: FrameError,
    },
    #[error("device map: node 0x{node:02X} is both {first} and {second}")]
    DuplicateNode {
        node: u8,
        first: String,
        second: String,
    },
    #[error("device map: {count} encoders; the pantograph has 2 servos, one encoder each")]
    EncoderCount { count: usize },
    #[error("device map: {field} = {value}: {reason}")]
    Value {
        field: String,
        value: String,
        reason: &'static str,
    },
}

impl DeviceMap {
    /// A map from TOML text (fields left out keep their defaults), checked.
    pub fn from_toml(text: &str) -> Result<Self, MapError> {
        let map: Self = toml::from_str(text).map_err(|e| MapError::Toml(e.message().into()))?;
        map.validate()?;
        Ok(map)
    }

    /// Node-IDs valid and distinct, two encoders, scalings and times that make sense.
    pub fn validate(&self) -> Result<(), MapError> {
        let mut seen: Vec<(u8, String)> = Vec::new();
        let mut node = |field: String, value: u8| -> Result<(), MapError> {
            NodeId::new(value).map_err(|source| MapError::Node {
                field: field.clone(),
                value,
                source,
            })?;
            if let Some((_, first)) = seen.iter().find(|(n, _)| *n == value) {
                return Err(MapError::DuplicateNode {
                    node: value,
                    first: first.clone(),
                    second: field,
                });
            }
            seen.push((value, field));
            Ok(())
        };
        node("master_node".into(), self.master_node)?;
        node("io_module.node".into(), self.io_module.node)?;
        if self.encoders.len() != 2 {
            return Err(MapError::EncoderCount {
                count: self.encoders.len(),
            });
        }
        for (i, e) in self.encoders.iter().enumerate() {
            node(format!("encoders[{i}].node"), e.node)?;
        }
        let value = |field: &str, value: String, reason| {
            Err(MapError::Value {
                field: field.into(),
                value,
                reason,
            })
        };
        let io = &self.io_module;
        if io.outputs[0] == io.outputs[1] || io.outputs.contains(&0) {
            return value(
                "io_module.outputs",
                format!("{:?}", io.outputs),
                "two distinct sub-indices of 0x6411, from 1",
            );
        }
        if !(io.full_scale_volts.is_finite() && io.full_scale_volts > 0.0) {
            return value(
                "io_module.full_scale_volts",
                io.full_scale_volts.to_string(),
                "must be a positive number of volts",
            );
        }
        if io.full_scale_counts <= 0 {
            return value(
                "io_module.full_scale_counts",
                io.full_scale_counts.to_string(),
                "must be positive",
            );
        }
        if self.master_heartbeat_ms == 0 {
            return value(
                "master_heartbeat_ms",
                "0".into(),
                "the I/O module watches the master's heartbeat: it must be sent",
            );
        }
        if io.master_timeout_ms <= self.master_heartbeat_ms {
            return value(
                "io_module.master_timeout_ms",
                io.master_timeout_ms.to_string(),
                "must be longer than master_heartbeat_ms, or the outputs drop while the master lives",
            );
        }
        // The controller consumes every node's heartbeat: a node must send one.
        if io.heartbeat_ms == 0 {
            return value(
                "io_module.heartbeat_ms",
                "0".into(),
                "the controller watches every node's heartbeat: it must be sent",
            );
        }
        for (i, e) in self.encoders.iter().enumerate() {
            if e.heartbeat_ms == 0 {
                return value(
                    &format!("encoders[{i}].heartbeat_ms"),
                    "0".into(),
                    "the controller watches every node's heartbeat: it must be sent",
                );
            }
            if e.units_per_revolution == 0 {
                return value(
                    &format!("encoders[{i}].units_per_revolution"),
                    "0".into(),
                    "must be positive",
                );
            }
        }
        Ok(())
    }

    /// The output counts for `volts`: rounded to the nearest count, clamped to full scale.
    pub fn volts_to_counts(&self, volts: f64) -> i16 {
        let io = &self.io_module;
        let fs = f64::from(io.full_scale_counts);
        (volts / io.full_scale_volts * fs).round().clamp(-fs, fs) as i16
    }

    /// The volts an output of `counts` applies.
    pub fn counts_to_volts(&self, counts: i16) -> f64 {
        let io = &self.io_module;
        f64::from(counts) * io.full_scale_volts / f64::from(io.full_scale_counts)
    }

    /// The volts the amplifiers see for `volts`: the outputs' quantisation.
    pub fn quantise(&self, volts: f64) -> f64 {
        self.counts_to_volts(self.volts_to_counts(volts))
    }

    pub fn io_node(&self) -> NodeId {
        NodeId::new(self.io_module.node).expect("validated")
    }

    pub fn encoder_nodes(&self) -> [NodeId; 2] {
        [0, 1].map(|i| NodeId::new(self.encoders[i].node).expect("validated"))
    }

    /// Every device, the I/O module first, with its role.
    pub fn devices(&self) -> Vec<(NodeId, Role)> {
        let [e1, e2] = self.encoder_nodes();
        vec![
            (self.io_node(), Role::IoModule),
            (e1, Role::Encoder(1)),
            (e2, Role::Encoder(2)),
        ]
    }

    /// The producer heartbeat time (0x1017) of the device of `role`, ms.
    pub fn heartbeat_ms(&self, role: Role) -> u16 {
        match role {
            Role::IoModule => self.io_module.heartbeat_ms,
            Role::Encoder(j) => self.encoders[usize::from(j) - 1].heartbeat_ms,
            Role::Drive(_) => unreachable!("a device map of I/O module and encoders has no drives"),
        }
    }

    /// The CAN IDs a master hears: each device's EMCY, SDO answers and heartbeat, and the
    /// encoders' TPDO1s; sorted.
    pub fn master_receive_ids(&self) -> Vec<u16> {
        let mut ids = vec![];
        for (node, _) in self.devices() {
            let n = u16::from(node.get());
            ids.extend([cob::EMCY + n, cob::SDO_TX + n, cob::HEARTBEAT + n]);
        }
        ids.extend(
            self.encoder_nodes()
                .map(|e| cob::TPDO[0] + u16::from(e.get())),
        );
        ids.sort_unstable();
        ids
    }

    pub fn master(&self) -> NodeId {
        NodeId::new(self.master_node).expect("validated")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_defaults_are_the_issue_topology() {
        let m = DeviceMap::from_toml("").unwrap();
        assert_eq!(m.io_node().get(), 0x10);
        assert_eq!(m.encoder_nodes().map(NodeId::get), [0x11, 0x12]);
        assert_eq!(m.encoders[0].units_per_revolution, 4096);
        // ±10 V over ±32767: one count is 10/32767 V.
        assert_eq!(m.volts_to_counts(10.0), 32767);
        assert_eq!(m.volts_to_counts(-12.0), -32767);
        assert_eq!(m.volts_to_counts(1.0), 3277); // 3276.7 rounds up
        assert!((m.quantise(1.0) - 3277.0 * 10.0 / 32767.0).abs() < 1e-15);
    }

    #[test]
    fn a_map_names_only_what_differs() {
        let m = DeviceMap::from_toml("[io_module]\nnode = 0x20\nfull_scale_volts = 5.0\n").unwrap();
        assert_eq!(m.io_module.node, 0x20);
        assert_eq!(m.io_module.outputs, [1, 2]);
        assert_eq!(m.volts_to_counts(5.0), 32767);
    }

    #[test]
    fn bad_maps_say_which_field_and_value() {
        let err = |t: &str| DeviceMap::from_toml(t).unwrap_err().to_string();
        assert_eq!(
            err("[io_module]\nnode = 0x11\n"),
            "device map: node 0x11 is both io_module.node and encoders[0].node"
        );
        assert!(err("master_node = 200\n").contains("master_node = 200"));
        assert!(err("[[encoders]]\nnode = 0x11\n").contains("1 encoders"));
        assert!(err("[io_module]\nmaster_timeout_ms = 5\n").contains("master_timeout_ms = 5"));
        assert!(err("[io_module]\noutputs = [1, 1]\n").contains("[1, 1]"));
        assert!(err("nodes = 3\n").contains("unknown field"));
        assert!(err("[io_module]\nheartbeat_ms = 0\n").contains("io_module.heartbeat_ms = 0"));
        assert!(
            err("[[encoders]]\nnode = 0x11\n[[encoders]]\nnode = 0x12\nheartbeat_ms = 0\n")
                .contains("encoders[1].heartbeat_ms = 0")
        );
    }
}
