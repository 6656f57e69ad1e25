//! A gain changed while a run goes (from Foxglove's Parameters panel): which gain, its exact
//! value and the cycle it applies from. The node applies it at a cycle boundary and reports
//! it as a `gain_changed` event, which the log keeps and `hil resim` replays at the same cycle.

use crate::config::ControllerConfig;
use crate::error::ConfigError;
use crate::laws::{GainSpec, Gains};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use thiserror::Error;

/// The event kind of an applied gain change.
pub const GAIN_CHANGED: &str = "gain_changed";

/// One gain of the running law set to `value` from cycle `cycle` on.
#[derive(Debug, Clone, PartialEq)]
pub struct GainChange {
    pub cycle: u64,
    /// The dotted name, as `Gains::set` takes it (`hsf.c1`).
    pub name: String,
    pub value: f64,
}

impl GainChange {
    /// The event's detail: `hsf.c1=10 from cycle 1234 (was 6.5)`. Rust prints an f64 as the
    /// shortest text that reads back to the same bits, so the value is exact.
    pub fn detail(&self, was: f64) -> String {
        format!(
            "{}={} from cycle {} (was {was})",
            self.name, self.value, self.cycle
        )
    }

    /// The change a `gain_changed` event's detail describes.
    pub fn parse(detail: &str) -> Result<Self, BadGainEvent> {
        let bad = || BadGainEvent(detail.to_owned());
        let (assignment, rest) = detail.split_once(" from cycle ").ok_or_else(bad)?;
        let (name, value) = assignment.split_once('=').ok_or_else(bad)?;
        let cycle = rest.split(' ').next().ok_or_else(bad)?;
        Ok(Self {
            cycle: cycle.parse().map_err(|_| bad())?,
            name: name.to_owned(),
            value: value.parse().map_err(|_| bad())?,
        })
    }
}

/// A `gain_changed` event whose detail does not say which gain, value and cycle.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("a gain_changed event that does not read NAME=VALUE from cycle N: '{0}'")]
pub struct BadGainEvent(pub String);

/// Why a gain change was refused; the text answers the client that asked.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum GainRefused {
    #[error("gains are read-only: the live server was started with --live-read-only")]
    ReadOnly,
    #[error("gains are read-only in a lock-step run: live changes are for real-time runs")]
    LockStep,
    #[error("an excitation run drives voltage programs: it has no gains to change")]
    Excitation,
    #[error("{name} is not a gain of the running law {law}: its gains are {expected}")]
    NotOfTheLaw {
        name: String,
        law: &'static str,
        expected: String,
    },
    #[error("{name} takes a number, got {got}")]
    NotANumber { name: String, got: String },
    #[error(transparent)]
    Invalid(#[from] ConfigError),
    #[error("{name} = {value} is outside its live range [{low}, {high}] ({source_of_range})")]
    OutOfBounds {
        name: String,
        value: f64,
        low: f64,
        high: f64,
        source_of_range: &'static str,
    },
    #[error("{name} from {was} to {value} is a step of more than {factor}x at once (live.max_step_factor): change it in smaller steps")]
    StepTooLarge {
        name: String,
        was: f64,
        value: f64,
        factor: f64,
    },
    #[error("the run is over")]
    RunOver,
    #[error("too many changes are waiting for the control loop: try again")]
    Busy,
}

/// What a live gain change may do on a running rig: each gain stays within a range, and moves
/// by at most a factor in one step. Part of the controller's configuration (`[live]`), so it is
/// logged with the run, and `hil resim` decides each change by the same rule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LiveLimits {
    /// Per gain by dotted name (`hsf.c1`), the `[low, high]` a live change must stay within. A
    /// gain not named here takes a decade either side of its Table 1 value
    /// ([`GainSpec::default_live_range`]).
    pub bounds: BTreeMap<String, [f64; 2]>,
    /// One change may multiply or divide a gain by at most this.
    pub max_step_factor: f64,
}

/// The default of [`LiveLimits::max_step_factor`]: a gain may at most double or halve at once.
pub const MAX_STEP_FACTOR: f64 = 2.0;

impl Default for LiveLimits {
    fn default() -> Self {
        Self {
            bounds: BTreeMap::new(),
            max_step_factor: MAX_STEP_FACTOR,
        }
    }
}

impl LiveLimits {
    /// The live range of `spec`, and where it comes from.
    pub fn range_of(&self, spec: &GainSpec) -> ([f64; 2], &'static str) {
        match self.bounds.get(spec.name) {
            Some(b) => (*b, "live.bounds of the configuration"),
            None => (spec.default_live_range(), "a decade either side of Table 1"),
        }
    }

    /// Every bound names a gain and is finite with low < high; the factor is above 1.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let specs = Gains::specs();
        for (name, [low, high]) in &self.bounds {
            if !specs.iter().any(|s| s.name == name) {
                return Err(ConfigError::Unknown {
                    what: "gain in live.bounds",
                    value: name.clone(),
                    expected: crate::laws::one_of(specs.iter().map(|s| s.name)),
                });
            }
            if !(low.is_finite() && high.is_finite() && low < high) {
                return Err(ConfigError::range(
                    "live.bounds",
                    *low,
                    "finite bounds with low < high",
                ));
            }
        }
        if !(self.max_step_factor.is_finite() && self.max_step_factor > 1.0) {
            return Err(ConfigError::range(
                "live.max_step_factor",
                self.max_step_factor,
                "a finite factor above 1",
            ));
        }
        Ok(())
    }
}

/// The gains of the running law that may change live, by dotted name, with their values
/// (none in an excitation run).
pub fn live_gains(cfg: &ControllerConfig) -> Vec<(&'static str, f64)> {
    if cfg.excitation.is_active() {
        return vec![];
    }
    cfg.law
        .spec()
        .gains
        .iter()
        .map(|g| {
            (
                g.name,
                cfg.gains.get(g.name).expect("a law's gain is a gain"),
            )
        })
        .collect()
}

/// `cfg`'s gains with `name` set to `value`, when that is a gain of the running law, the value
/// is within its live range and the step from the present value within the configured factor
/// ([`LiveLimits`]).
pub fn check(cfg: &ControllerConfig, name: &str, value: f64) -> Result<Gains, GainRefused> {
    if cfg.excitation.is_active() {
        return Err(GainRefused::Excitation);
    }
    let law = cfg.law.spec();
    if !law.gains.iter().any(|g| g.name == name) {
        let names: Vec<&str> = law.gains.iter().map(|g| g.name).collect();
        return Err(GainRefused::NotOfTheLaw {
            name: name.to_owned(),
            law: law.name,
            expected: names.join(", "),
        });
    }
    let mut gains = cfg.gains;
    gains.set(name, value)?;
    let spec = Gains::specs()
        .into_iter()
        .find(|s| s.name == name)
        .expect("a law's gain is a gain");
    let ([low, high], source_of_range) = cfg.live.range_of(spec);
    // NaN is in no range.
    if !(value >= low && value <= high) {
        return Err(GainRefused::OutOfBounds {
            name: name.to_owned(),
            value,
            low,
            high,
            source_of_range,
        });
    }
    // The step is measured as a ratio; a gain at (or to) 0 counts from the range's low end.
    let was = cfg.gains.get(name).expect("a law's gain is a gain");
    let floor = low.max(f64::MIN_POSITIVE);
    let (a, b) = (was.abs().max(floor), value.abs().max(floor));
    let factor = cfg.live.max_step_factor;
    if a.max(b) / a.min(b) > factor {
        return Err(GainRefused::StepTooLarge {
            name: name.to_owned(),
            was,
            value,
            factor,
        });
    }
    Ok(gains)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_change_reads_back_from_its_detail_bit_for_bit() {
        for value in [10.0, 6.5, 0.1 + 0.2, 1e-300, 27.000000000000004] {
            let c = GainChange {
                cycle: 1234,
                name: "hsf.c1".into(),
                value,
            };
            let back = GainChange::parse(&c.detail(6.5)).unwrap();
            assert_eq!(back.value.to_bits(), value.to_bits());
            assert_eq!(back, c);
        }
        assert!(GainChange::parse("hsf.c1 10 at 3").is_err());
    }

    #[test]
    fn only_the_running_laws_gains_within_the_configs_bounds_are_accepted() {
        let cfg = ControllerConfig {
            law: crate::laws::LawKind::HSF_SMC,
            ..Default::default()
        };
        let names: Vec<&str> = live_gains(&cfg).iter().map(|g| g.0).collect();
        assert_eq!(names, ["hsf.lambda", "hsf.k", "hsf.c1"]);
        assert_eq!(check(&cfg, "hsf.c1", 10.0).unwrap().hsf.c1, 10.0);
        // λ must be positive (laws.rs: HSF_GAINS), K and C1 may be 0.
        assert!(matches!(
            check(&cfg, "hsf.lambda", 0.0),
            Err(GainRefused::Invalid(_))
        ));
        assert!(matches!(
            check(&cfg, "hsf.c1", f64::NAN),
            Err(GainRefused::Invalid(_))
        ));
        assert!(matches!(
            check(&cfg, "smc.k", 1.0),
            Err(GainRefused::NotOfTheLaw { .. })
        ));
    }

    /// Table 1 (pantograph-model.md): HSF-SMC's C1 = 6.5, K = 14; SMC's K = 14.
    #[test]
    fn a_live_change_stays_within_a_decade_of_table_1_and_at_most_doubles_at_once() {
        let cfg = ControllerConfig {
            law: crate::laws::LawKind::SMC,
            ..Default::default()
        };
        // The example: K = 1e12 over the network on a running rig.
        let e = check(&cfg, "smc.k", 1e12).unwrap_err();
        assert!(
            matches!(e, GainRefused::OutOfBounds { low, high, .. } if low == 1.4 && high == 140.0)
        );
        assert!(e.to_string().contains("[1.4, 140]"), "{e}");
        // Within the decade but more than doubled at once (14 -> 100), then in steps.
        let e = check(&cfg, "smc.k", 100.0).unwrap_err();
        assert!(
            matches!(e, GainRefused::StepTooLarge { factor, .. } if factor == 2.0),
            "{e}"
        );
        assert_eq!(check(&cfg, "smc.k", 28.0).unwrap().smc.k, 28.0);
        assert_eq!(check(&cfg, "smc.k", 7.0).unwrap().smc.k, 7.0);
        assert!(matches!(
            check(&cfg, "smc.k", 6.9),
            Err(GainRefused::StepTooLarge { .. })
        ));
        // Off by a decade the other way, and 0 (switching off) as well.
        assert!(matches!(
            check(&cfg, "smc.k", 1.3),
            Err(GainRefused::OutOfBounds { .. })
        ));
        assert!(matches!(
            check(&cfg, "smc.k", 0.0),
            Err(GainRefused::OutOfBounds { .. })
        ));
    }

    #[test]
    fn the_configuration_overrides_the_live_range_and_the_step_factor() {
        let mut cfg = ControllerConfig {
            law: crate::laws::LawKind::HSF_SMC,
            ..Default::default()
        };
        cfg.live.bounds.insert("hsf.c1".into(), [5.0, 8.0]);
        cfg.live.max_step_factor = 1.1;
        let e = check(&cfg, "hsf.c1", 9.0).unwrap_err().to_string();
        assert!(e.contains("[5, 8]") && e.contains("live.bounds"), "{e}");
        assert!(matches!(
            check(&cfg, "hsf.c1", 7.5),
            Err(GainRefused::StepTooLarge { .. })
        ));
        assert_eq!(check(&cfg, "hsf.c1", 7.0).unwrap().hsf.c1, 7.0);
        // A gain not named keeps its default range: K = 14 of Table 1, so 1.4..140.
        assert!(matches!(
            check(&cfg, "hsf.k", 150.0),
            Err(GainRefused::OutOfBounds { .. })
        ));
        cfg.live.bounds.insert("no.such".into(), [1.0, 2.0]);
        assert!(cfg.live.validate().is_err());
        cfg.live.bounds.clear();
        cfg.live.bounds.insert("hsf.k".into(), [3.0, 2.0]);
        assert!(cfg.live.validate().is_err());
        cfg.live.bounds.clear();
        cfg.live.max_step_factor = 1.0;
        assert!(cfg.live.validate().is_err());
    }
}
