//! A servo drive's current loop between the torque command and the motor, as a [`Plant`]
//! around the servo model: the torque the motor gets follows the command through a first
//! order lag of bandwidth f_c (time constant τ = 1/(2π·f_c)), as a drive's PI current loop
//! does to first order. The model's input stays in volts, the unit of the torque here.
//!
//! Over each step of length h with the command v held and the delivered torque u₀ at its
//! start, the loop delivers u(t) = v + (u₀ − v)·e^(−t/τ); the servo takes that step with the
//! mean of u(t) held. Its integral is exact; its shape within the step is lost, which moves
//! the speed by less than (Km/Tm²)·h²·|Δu|/4, Δu the lag's change within the step (6e-6 rad/s
//! per volt of it over a 0.1 ms sub-step of the nominal SRV02), far below what an encoder count resolves. A step in one exact
//! piece ([`Plant::advance_exact`]) is taken only once the loop has settled on the command.

use crate::plant::{Advanced, EncoderReading, Plant, PlantTruth};

/// Relative distance from the command within which the loop counts as settled.
const SETTLED: f64 = 1e-12;

/// The plant `P` behind two current loops.
#[derive(Debug, Clone)]
pub struct CurrentLoop<P> {
    inner: P,
    /// Each loop's time constant, s; 0: none (the torque follows at once).
    tau_s: [f64; 2],
    /// The torque each loop delivers now, in the model's volts.
    delivered: [f64; 2],
}

impl<P: Plant> CurrentLoop<P> {
    /// `inner` behind loops of bandwidth `bandwidth_hz` (0 or infinite: no lag).
    pub fn new(inner: P, bandwidth_hz: [f64; 2]) -> Self {
        let tau = |f: f64| {
            if f > 0.0 && f.is_finite() {
                1.0 / (2.0 * std::f64::consts::PI * f)
            } else {
                0.0
            }
        };
        Self {
            inner,
            tau_s: bandwidth_hz.map(tau),
            delivered: [0.0; 2],
        }
    }

    pub fn inner(&self) -> &P {
        &self.inner
    }

    /// The torque each loop delivers now, model volts.
    pub fn delivered(&self) -> [f64; 2] {
        self.delivered
    }
}

/// Loop `i` over `h` s toward `command`: the mean it delivered and where it ends.
fn lag(delivered: f64, command: f64, tau_s: f64, h: f64) -> (f64, f64) {
    if tau_s == 0.0 || h <= 0.0 {
        return (command, command);
    }
    let x = h / tau_s;
    // e^(−x) − 1, without cancellation for small x.
    let decay_m1 = (-x).exp_m1();
    let gap = delivered - command;
    let mut end = command + gap * (1.0 + decay_m1);
    if (end - command).abs() <= SETTLED * (1.0 + command.abs()) {
        end = command;
    }
    (command + gap * (-decay_m1) / x, end)
}

impl<P: Plant> Plant for CurrentLoop<P> {
    fn advance(&mut self, from_ns: u64, dt_ns: u64, volts: [f64; 2]) -> Advanced {
        let h = dt_ns as f64 / 1e9;
        let mut mean = [0.0; 2];
        for i in 0..2 {
            (mean[i], self.delivered[i]) = lag(self.delivered[i], volts[i], self.tau_s[i], h);
        }
        self.inner.advance(from_ns, dt_ns, mean)
    }

    fn advance_exact(
        &mut self,
        from_ns: u64,
        dt_ns: u64,
        substep_ns: u64,
        volts: [f64; 2],
    ) -> Option<Advanced> {
        if self.delivered != volts {
            return None;
        }
        self.inner.advance_exact(from_ns, dt_ns, substep_ns, volts)
    }

    fn encoder_counts(&self) -> [EncoderReading; 2] {
        self.inner.encoder_counts()
    }

    fn at_stop(&self) -> [bool; 2] {
        self.inner.at_stop()
    }

    fn truth(&self) -> PlantTruth {
        self.inner.truth()
    }

    fn fault(&self) -> Option<String> {
        self.inner.fault()
    }

    fn describe(&self) -> String {
        let [a, b] = self.tau_s.map(|t| {
            if t > 0.0 {
                format!("{:.0} Hz", 1.0 / (2.0 * std::f64::consts::PI * t))
            } else {
                "none".to_string()
            }
        });
        format!("{}, current loops {a} / {b}", self.inner.describe())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_lag_delivers_the_exponentials_mean_and_end() {
        // From 0 toward 1 V with τ = h = 0.1 ms: u(t) = 1 − e^(−t/τ) ends at 1 − e⁻¹, and
        // its mean over h is 1 − (τ/h)·(1 − e⁻¹) = e⁻¹.
        let (mean, end) = lag(0.0, 1.0, 1e-4, 1e-4);
        let e = (-1.0f64).exp();
        assert!((end - (1.0 - e)).abs() < 1e-15, "{end}");
        assert!((mean - (1.0 - (1.0 - e))).abs() < 1e-15, "{mean}");
        // No loop: the command at once.
        assert_eq!(lag(0.3, 1.0, 0.0, 1e-4), (1.0, 1.0));
        // Settled within rounding: snapped to the command, so an exact step may follow.
        let (_, end) = lag(1.0 + 1e-14, 1.0, 1e-4, 1e-3);
        assert_eq!(end, 1.0);
    }
}
