//! Input disturbances on a schedule, in volts at the motor input.

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// A disturbance that cannot be scheduled, with the offending value.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum DisturbanceError {
    #[error("disturbance {name} must be finite, got {value}")]
    NotFinite { name: &'static str, value: f64 },
    #[error("impulse end_s ({end_s}) must be after start_s ({start_s})")]
    EmptyImpulse { start_s: f64, end_s: f64 },
    #[error("sine freq_hz must be zero or positive, got {0}")]
    NegativeFrequency(f64),
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Disturbance {
    /// `volts` for t in [start_s, end_s): the paper's case 3 is 0.2 V on [4.0, 4.1).
    Impulse {
        start_s: f64,
        end_s: f64,
        volts: f64,
    },
    /// `volts` from `start_s` on.
    Step { start_s: f64, volts: f64 },
    /// amplitude·sin(2π·freq·(t − start_s) + phase) from `start_s` on.
    Sine {
        start_s: f64,
        amplitude_v: f64,
        freq_hz: f64,
        phase_rad: f64,
    },
}

impl Disturbance {
    /// The paper's case 3 pulse.
    pub const PAPER_CASE3: Disturbance = Disturbance::Impulse {
        start_s: 4.0,
        end_s: 4.1,
        volts: 0.2,
    };

    pub fn value(&self, t: f64) -> f64 {
        match *self {
            Disturbance::Impulse {
                start_s,
                end_s,
                volts,
            } => {
                if t >= start_s && t < end_s {
                    volts
                } else {
                    0.0
                }
            }
            Disturbance::Step { start_s, volts } => {
                if t >= start_s {
                    volts
                } else {
                    0.0
                }
            }
            Disturbance::Sine {
                start_s,
                amplitude_v,
                freq_hz,
                phase_rad,
            } => {
                if t >= start_s {
                    amplitude_v
                        * (2.0 * std::f64::consts::PI * freq_hz * (t - start_s) + phase_rad).sin()
                } else {
                    0.0
                }
            }
        }
    }

    pub fn validate(&self) -> Result<(), DisturbanceError> {
        let finite = |name: &'static str, value: f64| {
            if value.is_finite() {
                Ok(())
            } else {
                Err(DisturbanceError::NotFinite { name, value })
            }
        };
        match *self {
            Disturbance::Impulse {
                start_s,
                end_s,
                volts,
            } => {
                finite("start_s", start_s)?;
                finite("end_s", end_s)?;
                finite("volts", volts)?;
                if end_s <= start_s {
                    return Err(DisturbanceError::EmptyImpulse { start_s, end_s });
                }
                Ok(())
            }
            Disturbance::Step { start_s, volts } => {
                finite("start_s", start_s)?;
                finite("volts", volts)
            }
            Disturbance::Sine {
                start_s,
                amplitude_v,
                freq_hz,
                phase_rad,
            } => {
                finite("start_s", start_s)?;
                finite("amplitude_v", amplitude_v)?;
                finite("phase_rad", phase_rad)?;
                if !(freq_hz.is_finite() && freq_hz >= 0.0) {
                    return Err(DisturbanceError::NegativeFrequency(freq_hz));
                }
                Ok(())
            }
        }
    }
}

/// The sum of a list of disturbances.
pub fn total(list: &[Disturbance], t: f64) -> f64 {
    list.iter().map(|d| d.value(t)).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn impulse_is_half_open() {
        let d = Disturbance::PAPER_CASE3;
        assert_eq!(d.value(3.9999), 0.0);
        assert_eq!(d.value(4.0), 0.2);
        assert_eq!(d.value(4.0999), 0.2);
        assert_eq!(d.value(4.1), 0.0);
    }

    #[test]
    fn step_and_sine() {
        let s = Disturbance::Step {
            start_s: 1.0,
            volts: -0.5,
        };
        assert_eq!((s.value(0.5), s.value(1.0)), (0.0, -0.5));
        let w = Disturbance::Sine {
            start_s: 0.0,
            amplitude_v: 1.0,
            freq_hz: 2.0,
            phase_rad: 0.0,
        };
        assert!((w.value(0.125) - 1.0).abs() < 1e-12);
        assert!(total(&[s, w], 1.125) - (-0.5 + 1.0) < 1e-12);
    }
}
