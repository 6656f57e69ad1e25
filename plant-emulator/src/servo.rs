//! One SRV02 axis: first-order voltage-to-speed model, stepped exactly (zero-order hold) at a
//! sub-step, with amplifier saturation, Coulomb friction with stiction and hard stops resolved
//! between sub-steps; or over a whole span in one exact step when none of them can act within
//! it ([`Axis::exact_span`]).
//!
//! Model (pantograph-model.md §1): θ̈ = −θ̇/Tm + (Km/Tm)·(u + d). Over a step h with constant
//! input, with a = e^(−h/Tm): θ' = θ + Tm(1−a)·ω + Km(h − Tm(1−a))·u, ω' = a·ω + Km(1−a)·u.

use nalgebra::{Matrix2, Vector2};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// A physical parameter of an axis out of its range, with the offending value.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum AxisParamError {
    #[error("{name} must be positive, got {value}")]
    NotPositive { name: &'static str, value: f64 },
    #[error("coulomb_v must be zero or positive, got {0}")]
    NegativeCoulomb(f64),
    #[error("stops_rad must bracket the start pose (lower < 0 < upper), got ({lower}, {upper})")]
    StopsDoNotBracketStart { lower: f64, upper: f64 },
    #[error("counts_per_rev must be positive, got 0")]
    NoCounts,
    #[error("encoder_direction must be 1 or -1, got {0}")]
    EncoderDirection(i8),
}

/// Physical parameters of one axis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AxisParams {
    /// Steady-state gain, rad/(V·s).
    pub km: f64,
    /// Time constant, s.
    pub tm: f64,
    /// Amplifier saturation, V (the motor sees at most ±this).
    pub saturation_v: f64,
    /// Amplifier gain (VoltPAQ-X1: 1).
    pub amplifier_gain: f64,
    /// Coulomb friction as a voltage-referred band u_c, V; 0 turns it off.
    pub coulomb_v: f64,
    /// Hard stops relative to the power-up pose, rad: (lower, upper).
    pub stops_rad: (f64, f64),
    /// Encoder counts per revolution (4096 for the SRV02 in quadrature; 8192 as an option).
    pub counts_per_rev: u32,
    /// +1 or −1: the sign of counts for a positive (CCW) angle.
    pub encoder_direction: i8,
}

impl AxisParams {
    /// The paper's nominal plant: Km 1.53, Tm 0.0254, ±10 V, no friction.
    pub const NOMINAL: AxisParams = AxisParams {
        km: 1.53,
        tm: 0.0254,
        saturation_v: 10.0,
        amplifier_gain: 1.0,
        coulomb_v: 0.0,
        stops_rad: (
            -2.0 * std::f64::consts::FRAC_PI_3,
            2.0 * std::f64::consts::FRAC_PI_3,
        ),
        counts_per_rev: 4096,
        encoder_direction: 1,
    };

    pub fn validate(&self) -> Result<(), AxisParamError> {
        let positive = [
            ("km", self.km),
            ("tm", self.tm),
            ("saturation_v", self.saturation_v),
            ("amplifier_gain", self.amplifier_gain),
        ];
        for (name, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(AxisParamError::NotPositive { name, value });
            }
        }
        if !(self.coulomb_v.is_finite() && self.coulomb_v >= 0.0) {
            return Err(AxisParamError::NegativeCoulomb(self.coulomb_v));
        }
        let (lower, upper) = self.stops_rad;
        if !(lower < 0.0 && upper > 0.0) {
            return Err(AxisParamError::StopsDoNotBracketStart { lower, upper });
        }
        if self.counts_per_rev == 0 {
            return Err(AxisParamError::NoCounts);
        }
        if self.encoder_direction != 1 && self.encoder_direction != -1 {
            return Err(AxisParamError::EncoderDirection(self.encoder_direction));
        }
        Ok(())
    }

    /// Radians per encoder count.
    /// The amplifier: gain, then saturation. Returns (volts out, saturated).
    pub fn amplify(&self, command_v: f64) -> (f64, bool) {
        let v = command_v * self.amplifier_gain;
        let s = self.saturation_v;
        (v.clamp(-s, s), v.abs() > s)
    }

    /// Encoder counts of the angle `theta` from power-up: direction · θ / (2π/CPR), rounded
    /// to the nearest count (ties away from zero), clamped to the 16-bit wire range. Returns
    /// (counts, clamped).
    pub fn encoder_counts(&self, theta: f64) -> (i16, bool) {
        let raw = (f64::from(self.encoder_direction) * theta / self.rad_per_count()).round();
        let clamped = raw.clamp(f64::from(i16::MIN), f64::from(i16::MAX));
        (clamped as i16, clamped != raw)
    }

    pub fn rad_per_count(&self) -> f64 {
        2.0 * std::f64::consts::PI / f64::from(self.counts_per_rev)
    }
}

/// The exact discretisation x[k+1] = Φ·x[k] + Γ·u[k] over a step h.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Zoh {
    pub phi: Matrix2<f64>,
    pub gamma: Vector2<f64>,
}

impl Zoh {
    pub fn new(km: f64, tm: f64, h: f64) -> Self {
        let a = (-h / tm).exp();
        // 1 − a without cancellation for small h/tm.
        let one_minus_a = -(-h / tm).exp_m1();
        Self {
            phi: Matrix2::new(1.0, tm * one_minus_a, 0.0, a),
            gamma: Vector2::new(km * (h - tm * one_minus_a), km * one_minus_a),
        }
    }
}

/// What an axis did during a step, for the truth log and the status bits.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepReport {
    /// Voltage after the amplifier (gain and saturation), V.
    pub applied_v: f64,
    /// Voltage that drove the shaft after friction, V (0 while stuck).
    pub effective_v: f64,
    pub saturated: bool,
}

/// Margins of [`Axis::exact_span`]'s tests against rounding: one exact step and its sub-steps
/// agree to about 1e-15 of the state's size, far inside these.
const SPEED_MARGIN: f64 = 1e-9;
const ANGLE_MARGIN_RAD: f64 = 1e-9;

/// An axis's state after a span integrated in one exact step, not yet taken.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExactSpan {
    pub theta: f64,
    pub omega: f64,
    pub report: StepReport,
}

/// State of one axis.
#[derive(Debug, Clone)]
pub struct Axis {
    pub params: AxisParams,
    /// Angle relative to the power-up pose, rad.
    pub theta: f64,
    /// Speed, rad/s.
    pub omega: f64,
    /// At the lower (−1) or upper (+1) stop, or neither (0).
    pub at_stop: i8,
    zoh: Zoh,
    h: f64,
    /// The discretisation of the last span [`Self::exact_span`] stepped, by its length.
    span_zoh: Option<(f64, Zoh)>,
}

impl Axis {
    /// An axis at rest at its power-up pose, stepped at `substep_s`.
    pub fn new(params: AxisParams, substep_s: f64) -> Self {
        Self {
            params,
            theta: 0.0,
            omega: 0.0,
            at_stop: 0,
            zoh: Zoh::new(params.km, params.tm, substep_s),
            h: substep_s,
            span_zoh: None,
        }
    }

    pub fn substep_s(&self) -> f64 {
        self.h
    }

    /// The amplifier: gain, then saturation.
    pub fn amplify(&self, command_v: f64) -> (f64, bool) {
        self.params.amplify(command_v)
    }

    /// One sub-step with amplifier command `command_v` and input disturbance `disturbance_v`
    /// (added at the motor input, after the amplifier, as the paper's "0.2 V on both inputs").
    pub fn substep(&mut self, command_v: f64, disturbance_v: f64) -> StepReport {
        let zoh = self.zoh;
        self.step_with(command_v, disturbance_v, &zoh)
    }

    /// A step of arbitrary length `h` (the remainder of a real-time interval).
    pub fn step_for(&mut self, h: f64, command_v: f64, disturbance_v: f64) -> StepReport {
        if (h - self.h).abs() < 1e-15 {
            return self.substep(command_v, disturbance_v);
        }
        let zoh = Zoh::new(self.params.km, self.params.tm, h);
        self.step_with(command_v, disturbance_v, &zoh)
    }

    /// The state after `h` with `command_v` and `disturbance_v` held, as one exact step, when
    /// every sub-step within would take the free-motion branch with the same effective voltage,
    /// so that the step equals them within rounding. That holds when the shaft is off its
    /// stops and cannot reach one within `h` (its speed stays between ω0 and Km·u, so it moves
    /// at most max(|ω0|, |Km·u|)·h), and, with friction, when it moves and keeps its direction
    /// to the end of `h` (the speed is monotonic, so then it never crosses zero, and the
    /// friction is one constant voltage). The amplifier's saturation is no obstacle: the
    /// command is held, so its clamp is one constant input. None when a sub-step could stick,
    /// break away, reach or leave a stop; nothing is changed (take the step with
    /// [`Self::take`]).
    pub fn exact_span(&mut self, h: f64, command_v: f64, disturbance_v: f64) -> Option<ExactSpan> {
        if self.at_stop != 0 {
            return None;
        }
        let (applied_v, saturated) = self.amplify(command_v);
        let input = applied_v + disturbance_v;
        let uc = self.params.coulomb_v;
        let omega0 = self.omega;
        let effective_v = if uc > 0.0 {
            if omega0 == 0.0 {
                return None;
            }
            input - uc * omega0.signum()
        } else {
            input
        };
        let zoh = self.span_zoh(h);
        let x = zoh.phi * Vector2::new(self.theta, omega0) + zoh.gamma * effective_v;
        // The speed it tends to: Km·u.
        let omega_limit = self.params.km * effective_v;
        let keeps_direction =
            omega0 * x[1] > 0.0 && x[1].abs() > SPEED_MARGIN * (omega0.abs() + omega_limit.abs());
        if uc > 0.0 && !keeps_direction {
            return None;
        }
        let reach = omega0.abs().max(omega_limit.abs()) * h + ANGLE_MARGIN_RAD;
        let (lo, hi) = self.params.stops_rad;
        // Written so that a NaN anywhere refuses the step.
        if !(self.theta - reach > lo && self.theta + reach < hi) {
            return None;
        }
        Some(ExactSpan {
            theta: x[0],
            omega: x[1],
            report: StepReport {
                applied_v,
                effective_v,
                saturated,
            },
        })
    }

    /// Take a step [`Self::exact_span`] worked out.
    pub fn take(&mut self, span: &ExactSpan) {
        self.theta = span.theta;
        self.omega = span.omega;
    }

    fn span_zoh(&mut self, h: f64) -> Zoh {
        match self.span_zoh {
            Some((len, zoh)) if len == h => zoh,
            _ => {
                let zoh = Zoh::new(self.params.km, self.params.tm, h);
                self.span_zoh = Some((h, zoh));
                zoh
            }
        }
    }

    fn step_with(&mut self, command_v: f64, disturbance_v: f64, zoh: &Zoh) -> StepReport {
        let (applied_v, saturated) = self.amplify(command_v);
        let input = applied_v + disturbance_v;
        let uc = self.params.coulomb_v;
        // Friction: a stuck shaft stays stuck while the input is inside the band; a moving one
        // feels u_c against its motion.
        let effective_v = if uc > 0.0 {
            if self.omega == 0.0 {
                if input.abs() <= uc {
                    0.0
                } else {
                    input - uc * input.signum()
                }
            } else {
                input - uc * self.omega.signum()
            }
        } else {
            input
        };
        // A shaft at a stop stays there while pushed into it.
        let pushing_into_stop = (self.at_stop > 0 && effective_v >= 0.0 && self.omega >= 0.0)
            || (self.at_stop < 0 && effective_v <= 0.0 && self.omega <= 0.0);
        let stuck = uc > 0.0 && self.omega == 0.0 && input.abs() <= uc;
        if pushing_into_stop || stuck {
            self.omega = 0.0;
            return StepReport {
                applied_v,
                effective_v: 0.0,
                saturated,
            };
        }
        if self.at_stop != 0 {
            self.at_stop = 0;
        }
        let before = self.omega;
        let x = zoh.phi * Vector2::new(self.theta, self.omega) + zoh.gamma * effective_v;
        self.theta = x[0];
        self.omega = x[1];
        // Friction cannot reverse the motion within a sub-step: the shaft stops (sticks) where
        // its speed would cross zero.
        if uc > 0.0 && before != 0.0 && self.omega.signum() != before.signum() {
            self.omega = 0.0;
        }
        let (lo, hi) = self.params.stops_rad;
        if self.theta >= hi {
            self.theta = hi;
            self.omega = 0.0;
            self.at_stop = 1;
        } else if self.theta <= lo {
            self.theta = lo;
            self.omega = 0.0;
            self.at_stop = -1;
        }
        StepReport {
            applied_v,
            effective_v,
            saturated,
        }
    }

    /// Encoder counts of the current angle ([`AxisParams::encoder_counts`]).
    pub fn encoder_counts(&self) -> (i16, bool) {
        self.params.encoder_counts(self.theta)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, rel: f64) -> bool {
        (a - b).abs() <= rel * b.abs()
    }

    #[test]
    fn zoh_at_one_millisecond_matches_the_spec() {
        let z = Zoh::new(1.53, 0.0254, 1e-3);
        // pantograph-model.md §1: Φ12 = 9.8057e-4, Φ22 = 0.961395, Γ = [2.97267e-5, 0.0590659].
        assert!(close(z.phi[(0, 1)], 9.8057e-4, 1e-5), "{}", z.phi[(0, 1)]);
        assert!(close(z.phi[(1, 1)], 0.961395, 1e-6));
        assert!(close(z.gamma[0], 2.97267e-5, 1e-5), "{}", z.gamma[0]);
        assert!(close(z.gamma[1], 0.0590659, 1e-6));
        assert_eq!((z.phi[(0, 0)], z.phi[(1, 0)]), (1.0, 0.0));
    }

    #[test]
    fn constant_voltage_follows_the_continuous_solution() {
        let p = AxisParams {
            stops_rad: (-1e9, 1e9),
            ..AxisParams::NOMINAL
        };
        let mut axis = Axis::new(p, 1e-4);
        let u = 2.0;
        for k in 1..=5000 {
            axis.substep(u, 0.0);
            let t = k as f64 * 1e-4;
            let exact = p.km * u * (t - p.tm * (1.0 - (-t / p.tm).exp()));
            assert!(
                (axis.theta - exact).abs() < 1e-9,
                "t = {t}: {} vs {exact}",
                axis.theta
            );
        }
        // And the speed tends to Km·u.
        assert!((axis.omega - p.km * u).abs() < 1e-6);
    }
}
