//! The control laws of pantograph-model.md §3, per joint, in the paper's sign convention:
//! e = θd − θ̂, ė = θ̇d − ω̂, S = ė + λ·e, u_eq = (Tm/Km)·(θ̈d + ω̂/Tm + λ·ė), and each
//! sliding-mode law u = u_eq + (Tm/Km)·Q(S).

use crate::error::ConfigError;
use serde::{Deserialize, Serialize};

/// Which law.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LawKind {
    /// Classic SMC: Q(S) = K·sgn(S).
    Smc,
    /// The paper's HSF-SMC, product form: Q(S) = C1·K·|S|^sech(|S|)·sgn(S).
    HsfSmc,
    /// HSF-SMC, additive variant: Q(S) = K·sgn(S) + C1·|S|^sech(|S|)·sgn(S).
    HsfSmcAdditive,
    /// Power-rate reaching SMC (stands for the paper's ASMC): Q(S) = k·|S|^α·sgn(S) + n·S.
    PowerRate,
    /// PID with anti-windup.
    Pid,
}

impl LawKind {
    pub const ALL: [LawKind; 5] = [
        LawKind::Smc,
        LawKind::HsfSmc,
        LawKind::HsfSmcAdditive,
        LawKind::PowerRate,
        LawKind::Pid,
    ];

    pub fn name(&self) -> &'static str {
        match self {
            LawKind::Smc => "smc",
            LawKind::HsfSmc => "hsf-smc",
            LawKind::HsfSmcAdditive => "hsf-smc-additive",
            LawKind::PowerRate => "power-rate",
            LawKind::Pid => "pid",
        }
    }

    pub fn label(&self) -> &'static str {
        match self {
            LawKind::Smc => "SMC",
            LawKind::HsfSmc => "HSF-SMC",
            LawKind::HsfSmcAdditive => "HSF-SMC (additive)",
            LawKind::PowerRate => "power-rate SMC",
            LawKind::Pid => "PID",
        }
    }
}

impl std::str::FromStr for LawKind {
    type Err = ConfigError;
    fn from_str(s: &str) -> Result<Self, ConfigError> {
        LawKind::ALL
            .into_iter()
            .find(|l| l.name() == s)
            .ok_or_else(|| ConfigError::Unknown {
                what: "law",
                value: s.to_owned(),
                expected: "smc, hsf-smc, hsf-smc-additive, power-rate or pid",
            })
    }
}

/// Sliding surface slope λ (1/s) and switching gain K of SMC.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SmcGains {
    pub lambda: f64,
    pub k: f64,
}

/// HSF-SMC: λ, K and C1.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HsfGains {
    pub lambda: f64,
    pub k: f64,
    pub c1: f64,
}

/// Power-rate reaching law: surface slope c, gain k, linear gain n, exponent α.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PowerRateGains {
    pub c: f64,
    pub k: f64,
    pub n: f64,
    pub alpha: f64,
}

/// PID gains: V/rad, V/(rad·s), V·s/rad.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PidGains {
    pub kp: f64,
    pub ki: f64,
    pub kd: f64,
}

/// The gains of every law, with the model constants (Km, Tm) the laws assume.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gains {
    /// Model gain, rad/(V·s).
    pub km: f64,
    /// Model time constant, s.
    pub tm: f64,
    pub smc: SmcGains,
    pub hsf: HsfGains,
    pub power_rate: PowerRateGains,
    pub pid: PidGains,
}

const PID_TUNED: PidGains = PidGains {
    kp: PID_KP,
    ki: PID_KI,
    kd: PID_KD,
};

impl Gains {
    /// Table 1 (the paper's experiments and §4.1).
    pub const TABLE1: Gains = Gains {
        km: 1.53,
        tm: 0.0254,
        smc: SmcGains {
            lambda: 14.0,
            k: 14.0,
        },
        hsf: HsfGains {
            lambda: 14.0,
            k: 14.0,
            c1: 6.5,
        },
        power_rate: PowerRateGains {
            c: 14.0,
            k: 140.0,
            n: 50.0,
            alpha: 0.20,
        },
        pid: PID_TUNED,
    };

    /// Table 2 ("optimal tuning"). Its SMC gain K = 0.14 is kept as printed although it cannot
    /// converge within a 10 s run (S moves at only 0.14 rad/s²): probably a misprint.
    pub const TABLE2: Gains = Gains {
        km: 1.53,
        tm: 0.0254,
        smc: SmcGains {
            lambda: 10.0,
            k: 0.14,
        },
        hsf: HsfGains {
            lambda: 14.0,
            k: 14.0,
            c1: 27.0,
        },
        power_rate: PowerRateGains {
            c: 10.0,
            k: 172.0,
            n: 30.0,
            alpha: 0.095,
        },
        pid: PID_TUNED,
    };

    pub fn preset(name: &str) -> Option<Gains> {
        match name {
            "table1" => Some(Self::TABLE1),
            "table2" => Some(Self::TABLE2),
            _ => None,
        }
    }

    /// Set one gain by its dotted name, e.g. `hsf.c1` or `km`.
    pub fn set(&mut self, name: &str, value: f64) -> Result<(), ConfigError> {
        let slot = match name {
            "km" => &mut self.km,
            "tm" => &mut self.tm,
            "smc.lambda" => &mut self.smc.lambda,
            "smc.k" => &mut self.smc.k,
            "hsf.lambda" => &mut self.hsf.lambda,
            "hsf.k" => &mut self.hsf.k,
            "hsf.c1" => &mut self.hsf.c1,
            "power_rate.c" => &mut self.power_rate.c,
            "power_rate.k" => &mut self.power_rate.k,
            "power_rate.n" => &mut self.power_rate.n,
            "power_rate.alpha" => &mut self.power_rate.alpha,
            "pid.kp" => &mut self.pid.kp,
            "pid.ki" => &mut self.pid.ki,
            "pid.kd" => &mut self.pid.kd,
            other => return Err(ConfigError::Unknown { what: "gain", value: other.to_owned(), expected: "km, tm, smc.lambda, smc.k, hsf.lambda, hsf.k, hsf.c1, power_rate.c, power_rate.k, power_rate.n, power_rate.alpha, pid.kp, pid.ki or pid.kd" }),
        };
        *slot = value;
        self.validate()
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        for (n, v) in [
            ("km", self.km),
            ("tm", self.tm),
            ("smc.lambda", self.smc.lambda),
            ("hsf.lambda", self.hsf.lambda),
            ("power_rate.c", self.power_rate.c),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(ConfigError::range(n, v, "positive"));
            }
        }
        for (n, v) in [
            ("smc.k", self.smc.k),
            ("hsf.k", self.hsf.k),
            ("hsf.c1", self.hsf.c1),
            ("power_rate.k", self.power_rate.k),
            ("power_rate.n", self.power_rate.n),
            ("pid.kp", self.pid.kp),
            ("pid.ki", self.pid.ki),
            ("pid.kd", self.pid.kd),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(ConfigError::range(n, v, "zero or positive"));
            }
        }
        let a = self.power_rate.alpha;
        if !(a > 0.0 && a < 1.0) {
            return Err(ConfigError::range("power_rate.alpha", a, "in (0, 1)"));
        }
        Ok(())
    }
}

impl Default for Gains {
    fn default() -> Self {
        Self::TABLE1
    }
}

/// PID tuned by pole placement on the nominal plant θ̈ = −θ̇/Tm + g·u (g = Km/Tm = 60.2):
/// with u = Kp·e + Kd·ė the closed loop is θ̈ + (1/Tm + g·Kd)·θ̇ + g·Kp·θ = ..., placed at
/// ωn = 30 rad/s, ζ = 0.9: Kp = ωn²/g = 14.94, Kd = (2ζωn − 1/Tm)/g = 0.2432; Ki = Kp·ωn/10.
pub const PID_KP: f64 = 900.0 / (1.53 / 0.0254);
pub const PID_KD: f64 = (54.0 - 1.0 / 0.0254) / (1.53 / 0.0254);
pub const PID_KI: f64 = PID_KP * 3.0;

/// sgn with sgn(0) = 0.
pub fn sgn(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// |S|^sech(|S|)·sgn(S): ≈ S near 0 (continuous), ≈ sgn(S) far from 0.
pub fn hsf(s: f64) -> f64 {
    let a = s.abs();
    if a == 0.0 {
        return 0.0;
    }
    a.powf(1.0 / a.cosh()) * sgn(s)
}

/// What the law sees at one step, for one joint.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LawInput {
    pub e: f64,
    pub e_dot: f64,
    pub theta_ddot_d: f64,
    pub omega_hat: f64,
    /// Control period, s (PID integration).
    pub dt: f64,
}

/// What the law produced.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LawOutput {
    pub s: f64,
    pub u_eq: f64,
    pub u_sw: f64,
    /// u_eq + u_sw (or the PID sum) before the voltage limit.
    pub u_raw: f64,
    /// After the voltage limit.
    pub u: f64,
    pub saturated: bool,
}

/// One joint's controller: the law and its state (PID integral).
#[derive(Debug, Clone, PartialEq)]
pub struct JointLaw {
    pub kind: LawKind,
    pub gains: Gains,
    pub max_voltage: f64,
    integral: f64,
}

impl JointLaw {
    pub fn new(kind: LawKind, gains: Gains, max_voltage: f64) -> Self {
        Self {
            kind,
            gains,
            max_voltage,
            integral: 0.0,
        }
    }

    pub fn step(&mut self, i: &LawInput) -> LawOutput {
        let g = &self.gains;
        let b = g.tm / g.km;
        let clamp = |u: f64| {
            (
                u.clamp(-self.max_voltage, self.max_voltage),
                u.abs() > self.max_voltage,
            )
        };
        let sliding = |lambda: f64, q: &dyn Fn(f64) -> f64| {
            let s = i.e_dot + lambda * i.e;
            let u_eq = b * (i.theta_ddot_d + i.omega_hat / g.tm + lambda * i.e_dot);
            let u_sw = b * q(s);
            (s, u_eq, u_sw)
        };
        let (h, pr) = (g.hsf, g.power_rate);
        let (s, u_eq, u_sw) = match self.kind {
            LawKind::Smc => sliding(g.smc.lambda, &|s| g.smc.k * sgn(s)),
            LawKind::HsfSmc => sliding(h.lambda, &|s| h.c1 * h.k * hsf(s)),
            LawKind::HsfSmcAdditive => sliding(h.lambda, &|s| h.k * sgn(s) + h.c1 * hsf(s)),
            LawKind::PowerRate => {
                sliding(pr.c, &|s| pr.k * s.abs().powf(pr.alpha) * sgn(s) + pr.n * s)
            }
            LawKind::Pid => {
                let pid = g.pid;
                let p = pid.kp * i.e + pid.kd * i.e_dot;
                let candidate = self.integral + i.e * i.dt;
                let u_try = p + pid.ki * candidate;
                // Anti-windup by conditional integration: the integral only grows while the
                // output is inside the limit, or when the error pulls it back.
                if u_try.abs() <= self.max_voltage || sgn(i.e) != sgn(u_try) {
                    self.integral = candidate;
                }
                let u_raw = p + pid.ki * self.integral;
                let (u, saturated) = clamp(u_raw);
                // S is reported with the SMC surface, for comparable plots.
                let s = i.e_dot + g.smc.lambda * i.e;
                return LawOutput {
                    s,
                    u_eq: p,
                    u_sw: pid.ki * self.integral,
                    u_raw,
                    u,
                    saturated,
                };
            }
        };
        let u_raw = u_eq + u_sw;
        let (u, saturated) = clamp(u_raw);
        LawOutput {
            s,
            u_eq,
            u_sw,
            u_raw,
            u,
            saturated,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hsf_shape() {
        assert_eq!(hsf(0.0), 0.0);
        // Near 0, sech → 1: |S|^1 = S.
        assert!((hsf(1e-4) - 1e-4).abs() < 1e-8);
        // Far away, sech → 0: |S|^0 = 1.
        assert!((hsf(40.0) - 1.0).abs() < 1e-12);
        assert!((hsf(-2.0) + 2f64.powf(1.0 / 2f64.cosh())).abs() < 1e-15);
    }
}
