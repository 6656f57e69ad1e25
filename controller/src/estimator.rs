//! Speed estimation from encoder counts only (only counts cross the bus).
//!
//! - [`FilteredDifference`]: the backward difference of the angle through a first-order
//!   low-pass (cut-off a parameter). Quantisation noise of ±½ count at 1 kHz is ±0.77 rad/s
//!   raw, so a low cut-off is needed, at the price of lag.
//! - [`Observer`]: a current-estimator Luenberger observer on the servo model driven by the
//!   commanded voltage. It predicts with the exact discretisation and corrects with the
//!   measured angle; poles at `poles_hz` (continuous, real, mapped with z = e^(−2π·f·T)).
//!   Default 25 Hz (157 rad/s, both poles): four times the plant's own pole (1/Tm = 39 rad/s)
//!   so the estimate settles in about 30 ms, and slow enough that the correction gain on the
//!   speed (about 17 rad/s per rad at 1 kHz) keeps quantisation noise to a few hundredths of
//!   a rad/s.

use crate::error::ConfigError;
use serde::{Deserialize, Serialize};

/// Which estimator and its tuning.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum EstimatorConfig {
    FilteredDifference { cutoff_hz: f64 },
    Observer { poles_hz: [f64; 2] },
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        EstimatorConfig::Observer {
            poles_hz: [25.0, 25.0],
        }
    }
}

impl EstimatorConfig {
    pub fn validate(&self, period_s: f64) -> Result<(), ConfigError> {
        let nyquist = 0.5 / period_s;
        let check = |name: &str, f: f64| {
            if f.is_finite() && f > 0.0 && f < nyquist {
                Ok(())
            } else {
                Err(ConfigError::range(
                    name,
                    f,
                    format!("in (0, {nyquist}) Hz (below Nyquist)"),
                ))
            }
        };
        match *self {
            EstimatorConfig::FilteredDifference { cutoff_hz } => check("cutoff_hz", cutoff_hz),
            EstimatorConfig::Observer { poles_hz } => {
                check("observer pole", poles_hz[0])?;
                check("observer pole", poles_hz[1])
            }
        }
    }
}

/// One joint's speed estimator.
#[derive(Debug, Clone, PartialEq)]
pub enum Estimator {
    FilteredDifference(FilteredDifference),
    Observer(Observer),
}

impl Estimator {
    /// An estimator that, before its first measurement, believes the shaft at rest at
    /// `initial_theta` (the power-up pose, where the encoders read zero).
    pub fn new(cfg: EstimatorConfig, km: f64, tm: f64, period_s: f64, initial_theta: f64) -> Self {
        match cfg {
            EstimatorConfig::FilteredDifference { cutoff_hz } => {
                let mut f = FilteredDifference::new(cutoff_hz, period_s);
                f.initial = initial_theta;
                Estimator::FilteredDifference(f)
            }
            EstimatorConfig::Observer { poles_hz } => {
                let mut o = Observer::new(km, tm, period_s, poles_hz);
                o.initial = initial_theta;
                Estimator::Observer(o)
            }
        }
    }

    /// Update with the measured angle `theta_m` of this cycle, given the voltage applied since
    /// the previous cycle; returns (θ̂, ω̂).
    pub fn update(&mut self, theta_m: f64, u_prev: f64) -> (f64, f64) {
        match self {
            Estimator::FilteredDifference(f) => (theta_m, f.update(theta_m)),
            Estimator::Observer(o) => o.update(theta_m, u_prev),
        }
    }

    /// A cycle without a measurement (feedback lost): predict only.
    pub fn predict(&mut self, u_prev: f64) -> (f64, f64) {
        match self {
            Estimator::FilteredDifference(f) => (f.last.unwrap_or(f.initial), f.omega),
            Estimator::Observer(o) => o.predict(u_prev),
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct FilteredDifference {
    initial: f64,
    alpha: f64,
    period_s: f64,
    last: Option<f64>,
    omega: f64,
}

impl FilteredDifference {
    pub fn new(cutoff_hz: f64, period_s: f64) -> Self {
        // Exact discretisation of 1/(τs + 1): y += (1 − e^(−T/τ))·(x − y).
        let tau = 1.0 / (2.0 * std::f64::consts::PI * cutoff_hz);
        Self {
            initial: 0.0,
            alpha: -(-period_s / tau).exp_m1(),
            period_s,
            last: None,
            omega: 0.0,
        }
    }

    pub fn update(&mut self, theta: f64) -> f64 {
        if let Some(prev) = self.last {
            let raw = (theta - prev) / self.period_s;
            self.omega += self.alpha * (raw - self.omega);
        }
        self.last = Some(theta);
        self.omega
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Observer {
    initial: f64,
    phi12: f64,
    a: f64,
    gamma: [f64; 2],
    l: [f64; 2],
    x: Option<[f64; 2]>,
}

impl Observer {
    pub fn new(km: f64, tm: f64, period_s: f64, poles_hz: [f64; 2]) -> Self {
        let a = (-period_s / tm).exp();
        let one_minus_a = -(-period_s / tm).exp_m1();
        let phi12 = tm * one_minus_a;
        let gamma = [km * (period_s - tm * one_minus_a), km * one_minus_a];
        let z = poles_hz.map(|f| (-2.0 * std::f64::consts::PI * f * period_s).exp());
        // Current estimator x̂ = x̄ + L·(y − C·x̄), x̄ = Φ·x̂⁻ + Γ·u: the error evolves with
        // (I − L·C)·Φ, whose determinant is a·(1 − l1) and trace 1 − l1 + a − l2·Φ12.
        let l1 = 1.0 - z[0] * z[1] / a;
        let l2 = (1.0 - l1 + a - (z[0] + z[1])) / phi12;
        Self {
            initial: 0.0,
            phi12,
            a,
            gamma,
            l: [l1, l2],
            x: None,
        }
    }

    /// The observer gains (l1, l2).
    pub fn gains(&self) -> [f64; 2] {
        self.l
    }

    fn prior(&self, u: f64) -> [f64; 2] {
        let [th, om] = self.x.unwrap_or([self.initial, 0.0]);
        [
            th + self.phi12 * om + self.gamma[0] * u,
            self.a * om + self.gamma[1] * u,
        ]
    }

    pub fn update(&mut self, theta_m: f64, u_prev: f64) -> (f64, f64) {
        let x = match self.x {
            // Start at the first measurement, at rest.
            None => [theta_m, 0.0],
            Some(_) => {
                let p = self.prior(u_prev);
                let r = theta_m - p[0];
                [p[0] + self.l[0] * r, p[1] + self.l[1] * r]
            }
        };
        self.x = Some(x);
        (x[0], x[1])
    }

    pub fn predict(&mut self, u_prev: f64) -> (f64, f64) {
        let p = self.prior(u_prev);
        self.x = Some(p);
        (p[0], p[1])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn observer_error_dynamics_have_the_requested_poles() {
        let (km, tm, t) = (1.53, 0.0254, 1e-3);
        let o = Observer::new(km, tm, t, [25.0, 40.0]);
        let [l1, l2] = o.gains();
        let a = (-t / tm).exp();
        let phi12 = tm * (1.0 - a);
        // (I − L·C)·Φ with C = [1, 0].
        let m = [[1.0 - l1, (1.0 - l1) * phi12], [-l2, a - l2 * phi12]];
        let trace = m[0][0] + m[1][1];
        let det = m[0][0] * m[1][1] - m[0][1] * m[1][0];
        let z = [25.0f64, 40.0].map(|f| (-2.0 * std::f64::consts::PI * f * t).exp());
        assert!((trace - (z[0] + z[1])).abs() < 1e-12);
        assert!((det - z[0] * z[1]).abs() < 1e-12);
    }
}
