//! Emulator configuration: profiles, per-axis overrides, modes, disturbances and faults, from
//! a TOML file and the command line.

use crate::disturbance::{Disturbance, DisturbanceError};
use crate::faults::{FaultConfig, FaultConfigError};
use crate::servo::{AxisParamError, AxisParams};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Why a configuration is refused, with the offending value.
#[derive(Debug, Clone, Error, PartialEq)]
pub enum EmulatorConfigError {
    #[error("unknown profile '{0}': expected nominal, with-links, realistic or six-volt")]
    UnknownProfile(String),
    #[error("axis {axis}: {problem}")]
    Axis {
        axis: usize,
        problem: AxisParamError,
    },
    #[error("{name} must be within [{lo}, {hi}], got {value}")]
    OutOfRange {
        name: &'static str,
        value: f64,
        lo: f64,
        hi: f64,
    },
    #[error("period_ms ({period_ms}) must be a whole number of substep_ms ({substep_ms})")]
    PeriodNotWholeSubsteps { period_ms: f64, substep_ms: f64 },
    #[error(transparent)]
    Disturbance(#[from] DisturbanceError),
    #[error("disturbance axis must be 1 or 2, got {0}")]
    DisturbanceAxis(u8),
    #[error(transparent)]
    Faults(#[from] FaultConfigError),
    #[error("initial angle must be finite, got {0}")]
    InitialAngle(f64),
    /// A TOML file that does not parse, as one line: where, and what.
    #[error("{location} ({message})")]
    Toml { location: String, message: String },
}

/// A `[[disturbances]]` entry that does not describe a disturbance.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum DisturbanceEntryError {
    #[error("{kind} disturbance needs {field}")]
    Missing { kind: String, field: &'static str },
    #[error("unknown disturbance kind '{0}': expected impulse, step or sine")]
    UnknownKind(String),
}

pub use protocol::Mode;

/// The named plant profiles of pantograph-model.md §1.
pub fn profile(name: &str) -> Result<AxisParams, EmulatorConfigError> {
    let n = AxisParams::NOMINAL;
    Ok(match name {
        "nominal" => n,
        "with-links" => AxisParams { tm: 0.041, ..n },
        "realistic" => AxisParams {
            km: 1.75,
            tm: 0.046,
            coulomb_v: 0.2,
            ..n
        },
        "six-volt" => AxisParams {
            saturation_v: 6.0,
            ..n
        },
        other => return Err(EmulatorConfigError::UnknownProfile(other.to_owned())),
    })
}

/// Per-axis overrides of a profile; every field optional.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AxisOverrides {
    pub km: Option<f64>,
    pub tm: Option<f64>,
    pub saturation_v: Option<f64>,
    pub amplifier_gain: Option<f64>,
    pub coulomb_v: Option<f64>,
    pub stops_rad: Option<(f64, f64)>,
    pub counts_per_rev: Option<u32>,
    pub encoder_direction: Option<i8>,
}

impl AxisOverrides {
    pub fn apply(&self, mut p: AxisParams) -> AxisParams {
        p.km = self.km.unwrap_or(p.km);
        p.tm = self.tm.unwrap_or(p.tm);
        p.saturation_v = self.saturation_v.unwrap_or(p.saturation_v);
        p.amplifier_gain = self.amplifier_gain.unwrap_or(p.amplifier_gain);
        p.coulomb_v = self.coulomb_v.unwrap_or(p.coulomb_v);
        p.stops_rad = self.stops_rad.unwrap_or(p.stops_rad);
        p.counts_per_rev = self.counts_per_rev.unwrap_or(p.counts_per_rev);
        p.encoder_direction = self.encoder_direction.unwrap_or(p.encoder_direction);
        p
    }
}

/// A disturbance on one axis or both.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "DisturbanceEntry", into = "DisturbanceEntry")]
pub struct ScheduledDisturbance {
    /// 1, 2, or none for both axes.
    pub axis: Option<u8>,
    pub disturbance: Disturbance,
}

/// The TOML shape of a `[[disturbances]]` entry: `kind` = impulse | step | sine and its fields.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct DisturbanceEntry {
    #[serde(skip_serializing_if = "Option::is_none")]
    axis: Option<u8>,
    kind: String,
    #[serde(default)]
    start_s: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    end_s: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    volts: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    amplitude_v: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    freq_hz: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    phase_rad: Option<f64>,
}

impl TryFrom<DisturbanceEntry> for ScheduledDisturbance {
    type Error = DisturbanceEntryError;
    fn try_from(e: DisturbanceEntry) -> Result<Self, DisturbanceEntryError> {
        let need = |field: &'static str, v: Option<f64>| {
            v.ok_or_else(|| DisturbanceEntryError::Missing {
                kind: e.kind.clone(),
                field,
            })
        };
        let disturbance = match e.kind.as_str() {
            "impulse" => Disturbance::Impulse {
                start_s: e.start_s,
                end_s: need("end_s", e.end_s)?,
                volts: need("volts", e.volts)?,
            },
            "step" => Disturbance::Step {
                start_s: e.start_s,
                volts: need("volts", e.volts)?,
            },
            "sine" => Disturbance::Sine {
                start_s: e.start_s,
                amplitude_v: need("amplitude_v", e.amplitude_v)?,
                freq_hz: need("freq_hz", e.freq_hz)?,
                phase_rad: e.phase_rad.unwrap_or(0.0),
            },
            other => return Err(DisturbanceEntryError::UnknownKind(other.to_owned())),
        };
        Ok(Self {
            axis: e.axis,
            disturbance,
        })
    }
}

impl From<ScheduledDisturbance> for DisturbanceEntry {
    fn from(s: ScheduledDisturbance) -> Self {
        let base = DisturbanceEntry {
            axis: s.axis,
            ..Default::default()
        };
        match s.disturbance {
            Disturbance::Impulse {
                start_s,
                end_s,
                volts,
            } => DisturbanceEntry {
                kind: "impulse".into(),
                start_s,
                end_s: Some(end_s),
                volts: Some(volts),
                ..base
            },
            Disturbance::Step { start_s, volts } => DisturbanceEntry {
                kind: "step".into(),
                start_s,
                volts: Some(volts),
                ..base
            },
            Disturbance::Sine {
                start_s,
                amplitude_v,
                freq_hz,
                phase_rad,
            } => DisturbanceEntry {
                kind: "sine".into(),
                start_s,
                amplitude_v: Some(amplitude_v),
                freq_hz: Some(freq_hz),
                phase_rad: Some(phase_rad),
                ..base
            },
        }
    }
}

/// Everything the emulator needs; the TOML file has the same shape.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EmulatorConfig {
    pub profile: String,
    pub mode: Mode,
    /// Control period, ms: how far one SYNC advances time in lock-step.
    pub period_ms: f64,
    /// Integration sub-step, ms.
    pub substep_ms: f64,
    /// Integrate a period (or the part of it up to a timer) in one exact step when nothing
    /// nonlinear can act within it: no friction stick or breakaway, no stop, no disturbance
    /// edge (the result equals the sub-steps within rounding). False always sub-steps.
    pub exact_step: bool,
    /// Command watchdog, ms of node time (simulated in lock-step).
    pub watchdog_ms: f64,
    /// Lock-step only: wall-clock ms without any frame from the controller after which the
    /// outputs go to 0 V as on a watchdog trip (the controller process died). Generous,
    /// because shared machines stall for up to ~130 ms.
    pub peer_silence_ms: f64,
    pub heartbeat_ms: f64,
    /// Absolute joint angles at power-up (where the encoders read zero), rad; for the truth log.
    pub initial_angles_rad: [f64; 2],
    pub axis1: AxisOverrides,
    pub axis2: AxisOverrides,
    pub disturbances: Vec<ScheduledDisturbance>,
    pub faults: FaultConfig,
    /// The plant as an FMI 2.0 co-simulation FMU instead of the built-in servos (the axes'
    /// amplifier and encoder settings still apply); its map of variables, when not the
    /// defaults. Paths as given (relative to where the emulator runs).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fmu: Option<std::path::PathBuf>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fmu_map: Option<std::path::PathBuf>,
    /// The FMU's parameters, set before its initialisation, over the map's (a campaign's
    /// axis `plant.fmu_params.NAME` moves one the scenario sets).
    #[serde(skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub fmu_params: std::collections::BTreeMap<String, f64>,
}

impl Default for EmulatorConfig {
    fn default() -> Self {
        Self {
            profile: "nominal".into(),
            mode: Mode::Lockstep,
            period_ms: 1.0,
            substep_ms: 0.1,
            exact_step: true,
            watchdog_ms: 20.0,
            peer_silence_ms: 500.0,
            heartbeat_ms: 100.0,
            // IK of (5, 5) in with d = 2L in the σ = +1 mode: θ1 = 90°, θ2 = 180°.
            initial_angles_rad: [std::f64::consts::FRAC_PI_2, std::f64::consts::PI],
            axis1: AxisOverrides::default(),
            axis2: AxisOverrides::default(),
            disturbances: vec![],
            faults: FaultConfig::default(),
            fmu: None,
            fmu_map: None,
            fmu_params: Default::default(),
        }
    }
}

impl EmulatorConfig {
    /// The two axes' parameters, validated.
    pub fn axes(&self) -> Result<[AxisParams; 2], EmulatorConfigError> {
        let base = profile(&self.profile)?;
        let axes = [self.axis1.apply(base), self.axis2.apply(base)];
        for (i, a) in axes.iter().enumerate() {
            a.validate().map_err(|problem| EmulatorConfigError::Axis {
                axis: i + 1,
                problem,
            })?;
        }
        Ok(axes)
    }

    pub fn validate(&self) -> Result<(), EmulatorConfigError> {
        self.axes()?;
        let check = |name: &'static str, value: f64, lo: f64, hi: f64| {
            if value.is_finite() && value >= lo && value <= hi {
                Ok(())
            } else {
                Err(EmulatorConfigError::OutOfRange {
                    name,
                    value,
                    lo,
                    hi,
                })
            }
        };
        check("period_ms", self.period_ms, 0.05, 100.0)?;
        check("substep_ms", self.substep_ms, 0.001, self.period_ms)?;
        check("watchdog_ms", self.watchdog_ms, 0.1, 60_000.0)?;
        check("peer_silence_ms", self.peer_silence_ms, 1.0, 600_000.0)?;
        check("heartbeat_ms", self.heartbeat_ms, 1.0, 10_000.0)?;
        let ratio = self.period_ms / self.substep_ms;
        if (ratio - ratio.round()).abs() > 1e-9 {
            return Err(EmulatorConfigError::PeriodNotWholeSubsteps {
                period_ms: self.period_ms,
                substep_ms: self.substep_ms,
            });
        }
        for d in &self.disturbances {
            d.disturbance.validate()?;
            if let Some(a) = d.axis {
                if a != 1 && a != 2 {
                    return Err(EmulatorConfigError::DisturbanceAxis(a));
                }
            }
        }
        self.faults.validate()?;
        for a in self.initial_angles_rad {
            if !a.is_finite() {
                return Err(EmulatorConfigError::InitialAngle(a));
            }
        }
        Ok(())
    }

    /// The disturbances acting on axis `i` (0 or 1).
    pub fn disturbances_of(&self, i: usize) -> Vec<Disturbance> {
        self.disturbances
            .iter()
            .filter(|d| d.axis.is_none_or(|a| usize::from(a) == i + 1))
            .map(|d| d.disturbance)
            .collect()
    }

    /// Parse a TOML configuration; the error is one line naming the place and the problem.
    pub fn from_toml(text: &str) -> Result<Self, EmulatorConfigError> {
        toml::from_str(text).map_err(|e| EmulatorConfigError::from_toml(&e))
    }

    /// The emulator's own file, or one that keeps its settings under `[plant]` beside others:
    /// a plant profile written by `hil identify --profile-out` (with the controller's `model`),
    /// loaded as it is.
    pub fn from_file_text(text: &str) -> Result<Self, EmulatorConfigError> {
        let table: toml::Table =
            toml::from_str(text).map_err(|e| EmulatorConfigError::from_toml(&e))?;
        match table.get("plant") {
            Some(toml::Value::Table(plant)) if !table.contains_key("profile") => {
                toml::Value::Table(plant.clone())
                    .try_into()
                    .map_err(|e| EmulatorConfigError::from_toml(&e))
            }
            _ => Self::from_toml(text),
        }
    }
}

impl EmulatorConfigError {
    /// A TOML error as one line: where (the first line of its report), and what.
    pub fn from_toml(e: &toml::de::Error) -> Self {
        let location = e
            .to_string()
            .lines()
            .next()
            .unwrap_or("bad TOML")
            .to_owned();
        EmulatorConfigError::Toml {
            location,
            message: e.message().to_owned(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn profiles_and_overrides() {
        let mut c = EmulatorConfig {
            profile: "realistic".into(),
            ..Default::default()
        };
        c.axis2.tm = Some(0.05);
        let [a, b] = c.axes().unwrap();
        assert_eq!((a.km, a.tm, a.coulomb_v), (1.75, 0.046, 0.2));
        assert_eq!(b.tm, 0.05);
        assert_eq!(profile("with-links").unwrap().tm, 0.041);
        assert_eq!(profile("six-volt").unwrap().saturation_v, 6.0);
        assert_eq!(
            profile("bogus"),
            Err(EmulatorConfigError::UnknownProfile("bogus".into()))
        );
    }

    #[test]
    fn bad_values_are_named_with_the_offending_value() {
        let mut c = EmulatorConfig::default();
        c.axis1.tm = Some(-0.1);
        let e = c.validate().unwrap_err();
        assert_eq!(
            e,
            EmulatorConfigError::Axis {
                axis: 1,
                problem: AxisParamError::NotPositive {
                    name: "tm",
                    value: -0.1
                }
            }
        );
        assert_eq!(e.to_string(), "axis 1: tm must be positive, got -0.1");
        let c = EmulatorConfig {
            substep_ms: 0.3,
            ..Default::default()
        };
        assert_eq!(
            c.validate(),
            Err(EmulatorConfigError::PeriodNotWholeSubsteps {
                period_ms: 1.0,
                substep_ms: 0.3
            })
        );
        let c = EmulatorConfig {
            watchdog_ms: 0.0,
            ..Default::default()
        };
        assert!(matches!(
            c.validate(),
            Err(EmulatorConfigError::OutOfRange { name: "watchdog_ms", value, .. }) if value == 0.0
        ));
        let mut c = EmulatorConfig::default();
        c.faults.drop_probability = 1.5;
        assert_eq!(
            c.validate(),
            Err(EmulatorConfigError::Faults(FaultConfigError::Probability {
                name: "drop_probability",
                value: 1.5
            }))
        );
    }

    #[test]
    fn a_config_written_before_newer_fields_still_reads() {
        // As an old log's metadata stores it: only some fields, nested tables partial.
        let old = r#"{"profile":"realistic","watchdog_ms":30.0,"axis2":{"tm":0.05},"faults":{"seed":3,"drop_probability":0.1}}"#;
        let c: EmulatorConfig = serde_json::from_str(old).unwrap();
        let mut expected = EmulatorConfig {
            profile: "realistic".into(),
            watchdog_ms: 30.0,
            ..Default::default()
        };
        expected.axis2.tm = Some(0.05);
        expected.faults.seed = 3;
        expected.faults.drop_probability = 0.1;
        assert_eq!(c, expected);
        let from_toml =
            EmulatorConfig::from_toml("[faults]\nseed = 3\ndrop_probability = 0.1\n").unwrap();
        assert_eq!(from_toml.faults, expected.faults);
    }

    #[test]
    fn toml_round_trip_with_a_disturbance() {
        let text = r#"
profile = "nominal"
mode = "realtime"
[[disturbances]]
kind = "impulse"
start_s = 4.0
end_s = 4.1
volts = 0.2
[[disturbances]]
axis = 2
kind = "step"
start_s = 1.0
volts = -0.1
"#;
        let c = EmulatorConfig::from_toml(text).unwrap();
        assert_eq!(c.mode, Mode::Realtime);
        assert_eq!(c.disturbances_of(0).len(), 1);
        assert_eq!(c.disturbances_of(1).len(), 2);
        assert!(EmulatorConfig::from_toml("profil = 1").is_err());
        let bad = EmulatorConfig::from_toml(
            "[[disturbances]]\nkind = \"impulse\"\nstart_s = 1.0\nvolt = 0.2",
        )
        .unwrap_err();
        assert!(
            matches!(&bad, EmulatorConfigError::Toml { message, .. } if message.contains("volt")),
            "{bad}"
        );
        let back: EmulatorConfig = toml::from_str(&toml::to_string(&c).unwrap()).unwrap();
        assert_eq!(back, c);
    }

    #[test]
    fn a_plant_profile_loads_as_it_is_and_the_emulators_own_file_too() {
        // As `hil identify --profile-out` writes it: the plant under [plant], the controller's
        // model beside it.
        let profile = "[plant.axis1]\nkm = 1.79\ntm = 0.048\n[plant.axis2]\ncoulomb_v = 0.3\n\n[model]\nkm = [1.79, 1.53]\n";
        let c = EmulatorConfig::from_file_text(profile).unwrap();
        assert_eq!((c.axis1.km, c.axis1.tm), (Some(1.79), Some(0.048)));
        assert_eq!(c.axis2.coulomb_v, Some(0.3));
        let own =
            EmulatorConfig::from_file_text("profile = \"realistic\"\n[axis1]\nkm = 1.6\n").unwrap();
        assert_eq!(
            (own.profile.as_str(), own.axis1.km),
            ("realistic", Some(1.6))
        );
        let bad = EmulatorConfig::from_file_text("[plant.axis1]\nkmm = 1.0\n").unwrap_err();
        assert!(bad.to_string().contains("kmm"), "{bad}");
    }
}
