//! The plant as CiA 402 servo drives: one drive per servo in cyclic synchronous torque mode,
//! and how a torque command maps onto the servo model. One source for the emulator (what it
//! is) and, later, the controller's master. Every field has a default; a map TOML names only
//! what differs:
//!
//! ```toml
//! master_node = 1
//! master_heartbeat_ms = 10
//!
//! [[drives]]
//! node = 0x21
//! [[drives]]
//! node = 0x22
//! ```
//!
//! The torque command (0x6071) is in per mille of the motor's rated torque (0x6076). The servo
//! model's input is the amplifier voltage: a current-controlled drive is the same first-order
//! servo with the command in torque units, so rated torque is taken as `volts_at_rated_torque`
//! of the voltage model (10 V by default: ±1000 ‰ is the amplifier's full ±10 V, and a gain set
//! tuned in volts carries over unchanged).

use crate::cia402::QuickStopOption;
use crate::frame::{FrameError, NodeId};
use serde::{Deserialize, Serialize};

/// The drives of the plant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DriveMap {
    /// The controller's node-ID: its heartbeat is 0x700 + this.
    pub master_node: u8,
    /// The controller's heartbeat producer time, ms.
    pub master_heartbeat_ms: u16,
    /// One per servo, joint 1 first.
    pub drives: Vec<ServoDrive>,
}

/// One CiA 402 drive and its motor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServoDrive {
    pub node: u8,
    /// Producer heartbeat time (0x1017), ms.
    pub heartbeat_ms: u16,
    /// Consumer heartbeat time for the master (0x1016), ms.
    pub master_timeout_ms: u16,
    /// Motor rated torque (0x6076), mN·m.
    pub rated_torque_mnm: u32,
    /// Max torque (0x6072), per mille of rated: the command's limit.
    pub max_torque_per_mille: u16,
    /// Position encoder resolution (0x608F): increments per motor revolution.
    pub increments_per_revolution: u32,
    /// The amplifier voltage of the servo model that rated torque stands for.
    pub volts_at_rated_torque: f64,
    /// Quick stop option code (0x605A).
    pub quick_stop_option: i16,
    /// Abort connection option code (0x6007): what a lost master does (1 fault, 2 disable
    /// voltage, 3 quick stop; 0 nothing, refused here: the motor would keep its torque).
    pub abort_connection_option: i16,
    /// Software position limit (0x607D), min and max, increments: a position actual value
    /// outside it while enabled faults the drive (EMCY 0x8612). `[0, 0]`: no limit.
    pub position_limit_increments: [i32; 2],
    /// Torque beyond rated (1000 ‰, possible when max torque is above it) for longer than
    /// this, ms, faults the drive (EMCY 0x8311, excess torque): the motor's peak rating.
    /// 0: never.
    pub overload_ms: u16,
    /// TPDO2 carries the velocity actual value (0x606C, increments per second) and the torque
    /// actual value (0x6077) every SYNC.
    pub velocity_in_tpdo: bool,
    /// The drive's current-loop bandwidth, Hz: the motor's torque follows the command
    /// through a first-order lag of 1/(2π·this). 0: no lag.
    pub current_loop_hz: f64,
}

impl Default for DriveMap {
    fn default() -> Self {
        Self {
            master_node: 0x01,
            master_heartbeat_ms: 10,
            drives: vec![ServoDrive::at(0x21), ServoDrive::at(0x22)],
        }
    }
}

impl ServoDrive {
    fn at(node: u8) -> Self {
        Self {
            node,
            ..Self::default()
        }
    }

    /// The servo model's voltage for a torque command, in per mille of rated torque, after
    /// the max-torque limit.
    pub fn volts_of(&self, torque_per_mille: i16) -> f64 {
        let limit = f64::from(self.max_torque_per_mille);
        f64::from(torque_per_mille).clamp(-limit, limit) / 1000.0 * self.volts_at_rated_torque
    }

    /// The torque command, per mille, for the model's `volts` (rounded, limited).
    pub fn per_mille_of(&self, volts: f64) -> i16 {
        let limit = f64::from(self.max_torque_per_mille);
        (volts / self.volts_at_rated_torque * 1000.0)
            .round()
            .clamp(-limit, limit) as i16
    }

    /// The software position limit, when there is one.
    pub fn position_limit(&self) -> Option<[i32; 2]> {
        (self.position_limit_increments != [0, 0]).then_some(self.position_limit_increments)
    }

    pub fn quick_stop(&self) -> QuickStopOption {
        QuickStopOption(self.quick_stop_option)
    }
}

impl Default for ServoDrive {
    fn default() -> Self {
        Self {
            node: 0x21,
            heartbeat_ms: 100,
            master_timeout_ms: 50,
            // 1 N·m: the model sees the command only through `volts_at_rated_torque`.
            rated_torque_mnm: 1000,
            max_torque_per_mille: 1000,
            increments_per_revolution: 4096,
            volts_at_rated_torque: 10.0,
            quick_stop_option: QuickStopOption::DEFAULT.0,
            abort_connection_option: 3,
            position_limit_increments: [0, 0],
            overload_ms: 200,
            velocity_in_tpdo: false,
            // Well above the 1 kHz loop, as commercial drives' current loops are (1-4 kHz).
            current_loop_hz: 3000.0,
        }
    }
}

/// A drive map that cannot describe this plant.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DriveMapError {
    #[error("drive map: {0}")]
    Toml(String),
    #[error("drive map: {field} = {value}: {source}")]
    Node {
        field: String,
        value: u8,
        source: FrameError,
    },
    #[error("drive map: {field} = {value}: {reason}")]
    Value {
        field: String,
        value: String,
        reason: &'static str,
    },
}

impl DriveMap {
    /// A map from TOML text (fields left out keep their defaults), checked.
    pub fn from_toml(text: &str) -> Result<Self, DriveMapError> {
        let map: Self =
            toml::from_str(text).map_err(|e| DriveMapError::Toml(e.message().into()))?;
        map.validate()?;
        Ok(map)
    }

    /// Two drives on distinct valid nodes, scalings and times that make sense.
    pub fn validate(&self) -> Result<(), DriveMapError> {
        let value = |field: String, value: String, reason| {
            Err(DriveMapError::Value {
                field,
                value,
                reason,
            })
        };
        let node = |field: String, value: u8| {
            NodeId::new(value)
                .map(|_| ())
                .map_err(|source| DriveMapError::Node {
                    field,
                    value,
                    source,
                })
        };
        node("master_node".into(), self.master_node)?;
        if self.drives.len() != 2 {
            return value(
                "drives".into(),
                self.drives.len().to_string(),
                "the pantograph has 2 servos, one drive each",
            );
        }
        if self.master_heartbeat_ms == 0 {
            return value(
                "master_heartbeat_ms".into(),
                "0".into(),
                "the drives watch the master's heartbeat: it must be sent",
            );
        }
        for (i, d) in self.drives.iter().enumerate() {
            let f = |name: &str| format!("drives[{i}].{name}");
            node(f("node"), d.node)?;
            if d.node == self.master_node || self.drives[..i].iter().any(|o| o.node == d.node) {
                return value(
                    f("node"),
                    format!("0x{:02X}", d.node),
                    "a node-ID of its own",
                );
            }
            if d.heartbeat_ms == 0 {
                return value(
                    f("heartbeat_ms"),
                    "0".into(),
                    "the controller watches every drive's heartbeat: it must be sent",
                );
            }
            if d.master_timeout_ms <= self.master_heartbeat_ms {
                return value(
                    f("master_timeout_ms"),
                    d.master_timeout_ms.to_string(),
                    "must be longer than master_heartbeat_ms, or the drive stops while the master lives",
                );
            }
            if d.max_torque_per_mille == 0 || d.rated_torque_mnm == 0 {
                return value(
                    f("max_torque_per_mille"),
                    format!(
                        "{} (rated {} mN·m)",
                        d.max_torque_per_mille, d.rated_torque_mnm
                    ),
                    "a drive with no torque drives nothing",
                );
            }
            if d.increments_per_revolution == 0 {
                return value(
                    f("increments_per_revolution"),
                    "0".into(),
                    "must be positive",
                );
            }
            if !(d.volts_at_rated_torque.is_finite() && d.volts_at_rated_torque > 0.0) {
                return value(
                    f("volts_at_rated_torque"),
                    d.volts_at_rated_torque.to_string(),
                    "must be a positive number of volts",
                );
            }
            if !(0..=8).contains(&d.quick_stop_option) {
                return value(
                    f("quick_stop_option"),
                    d.quick_stop_option.to_string(),
                    "CiA 402's codes are 0 to 8",
                );
            }
            if !(d.current_loop_hz.is_finite() && d.current_loop_hz >= 0.0) {
                return value(
                    f("current_loop_hz"),
                    d.current_loop_hz.to_string(),
                    "a bandwidth in Hz, or 0 for none",
                );
            }
            if let Some([min, max]) = d.position_limit() {
                if min >= max {
                    return value(
                        f("position_limit_increments"),
                        format!("[{min}, {max}]"),
                        "min below max, or [0, 0] for no limit",
                    );
                }
            }
            if !(1..=3).contains(&d.abort_connection_option) {
                return value(
                    f("abort_connection_option"),
                    d.abort_connection_option.to_string(),
                    "1 (fault), 2 (disable voltage) or 3 (quick stop): a lost master must stop the motor",
                );
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_defaults_are_a_valid_plant_and_bad_maps_name_their_field() {
        DriveMap::default().validate().unwrap();
        let map =
            DriveMap::from_toml("[[drives]]\nnode = 0x31\n[[drives]]\nnode = 0x32\n").unwrap();
        assert_eq!((map.drives[0].node, map.drives[1].node), (0x31, 0x32));
        for (toml, names) in [
            ("[[drives]]\nnode = 0x31\n", "drives = 1"),
            (
                "[[drives]]\nnode = 5\n[[drives]]\nnode = 5\n",
                "drives[1].node = 0x05",
            ),
            (
                "[[drives]]\nnode = 0x21\nabort_connection_option = 0\n[[drives]]\nnode = 0x22\n",
                "abort_connection_option = 0",
            ),
            (
                "[[drives]]\nnode = 0x21\nmaster_timeout_ms = 10\n[[drives]]\nnode = 0x22\n",
                "master_timeout_ms = 10",
            ),
            (
                "[[drives]]\nnode = 0x21\nposition_limit_increments = [100, -100]\n[[drives]]\nnode = 0x22\n",
                "drives[0].position_limit_increments = [100, -100]",
            ),
            ("colour = 1\n", "unknown field"),
        ] {
            let e = DriveMap::from_toml(toml).unwrap_err().to_string();
            assert!(e.contains(names), "{toml}: {e}");
        }
    }

    /// ±1000 ‰ is ±10 V of the voltage model by default, limited by max torque.
    #[test]
    fn torque_maps_onto_the_voltage_model_within_max_torque() {
        let mut d = ServoDrive::default();
        assert_eq!(d.volts_of(1000), 10.0);
        assert_eq!(d.volts_of(-250), -2.5);
        assert_eq!(d.per_mille_of(-2.5), -250);
        d.max_torque_per_mille = 500;
        assert_eq!(d.volts_of(800), 5.0);
        assert_eq!(d.per_mille_of(9.0), 500);
    }
}
