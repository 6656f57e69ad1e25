//! A gain changed while a run goes (from Foxglove's Parameters panel): which gain, its exact
//! value and the cycle it applies from. The node applies it at a cycle boundary and reports
//! it as a `gain_changed` event, which the log keeps and `hil resim` replays at the same cycle.

use crate::config::ControllerConfig;
use crate::error::ConfigError;
use crate::laws::Gains;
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
    #[error("the run is over")]
    RunOver,
    #[error("too many changes are waiting for the control loop: try again")]
    Busy,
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

/// `cfg`'s gains with `name` set to `value`, when that is a gain of the running law and the
/// value is within the config's bounds.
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
        assert!(check(&cfg, "hsf.k", 0.0).is_ok());
        assert!(matches!(
            check(&cfg, "hsf.c1", f64::NAN),
            Err(GainRefused::Invalid(_))
        ));
        assert!(matches!(
            check(&cfg, "smc.k", 1.0),
            Err(GainRefused::NotOfTheLaw { .. })
        ));
    }
}
