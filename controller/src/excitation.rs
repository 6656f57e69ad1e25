//! Excitation for identifying the rig: open-loop voltage programs per axis (a step, bumps, a
//! logarithmic chirp, a multisine, a PRBS), run by the same controller over any bus and DAQ
//! profile, while the other axis is held by the run's law at its start pose or left at 0 V.
//!
//! An excitation law ignores the error and outputs its program; the supervisor (soft limits,
//! speed limit, stale feedback, the DAQ's faults) stops the run as it stops any other. Before
//! anything moves, [`Excitation::check`] predicts each program's excursion and speed on the
//! controller's model of that joint and refuses one that would leave the limits.

use crate::error::ConfigError;
use crate::laws::{Gains, Law, LawInput, LawOutput};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// One axis's voltage program, of time since the run's start.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Program {
    /// `volts` from `start_s` for `duration_s`, else 0 V (a bump test).
    Step {
        volts: f64,
        #[serde(default)]
        start_s: f64,
        duration_s: f64,
    },
    /// After `rest_s` at 0 V, for each level v: +v for `hold_s`, 0 V for `rest_s`, −v for
    /// `hold_s`, 0 V for `rest_s`. Each bump is undone by its opposite, so the shaft comes back
    /// near its start; several levels separate the friction band from the gain.
    Bumps {
        levels_v: Vec<f64>,
        hold_s: f64,
        rest_s: f64,
    },
    /// A logarithmic chirp A·cos(φ(t)), f(t) = f0·(f1/f0)^(t/T), for T = `duration_s`. Cosine
    /// phase: the angle's response has no drift from a half-cycle at the lowest frequency.
    Chirp {
        amplitude_v: f64,
        #[serde(default = "default_f0")]
        f0_hz: f64,
        #[serde(default = "default_f1")]
        f1_hz: f64,
        duration_s: f64,
    },
    /// `components` cosines of `amplitude_v` each, log-spaced in [f0, f1] on whole multiples of
    /// 1/`period_s` (so the signal is periodic), Schroeder phases; `periods` periods.
    Multisine {
        amplitude_v: f64,
        #[serde(default = "default_f0")]
        f0_hz: f64,
        #[serde(default = "default_f1")]
        f1_hz: f64,
        components: u32,
        period_s: f64,
        periods: u32,
    },
    /// A maximal-length pseudo-random binary sequence of ±`amplitude_v`, one bit per `bit_s`,
    /// from a linear-feedback shift register of `order` bits (5-16): one period of 2^order − 1
    /// bits.
    Prbs {
        amplitude_v: f64,
        bit_s: f64,
        #[serde(default = "default_prbs_order")]
        order: u32,
    },
}

fn default_f0() -> f64 {
    0.5
}

fn default_f1() -> f64 {
    40.0
}

fn default_prbs_order() -> u32 {
    8
}

/// Feedback taps of maximal-length LFSRs, orders 5-16 (Xilinx XAPP052).
const LFSR_TAPS: [&[u32]; 12] = [
    &[5, 3],
    &[6, 5],
    &[7, 6],
    &[8, 6, 5, 4],
    &[9, 5],
    &[10, 7],
    &[11, 9],
    &[12, 6, 4, 1],
    &[13, 4, 3, 1],
    &[14, 5, 3, 1],
    &[15, 14],
    &[16, 15, 13, 4],
];

/// The bits of a maximal-length sequence of `order` (5-16), one period.
pub fn prbs_bits(order: u32) -> Vec<bool> {
    let taps = LFSR_TAPS[(order - 5) as usize];
    let mut state: u32 = 1;
    (0..(1u32 << order) - 1)
        .map(|_| {
            let bit = taps
                .iter()
                .fold(0, |acc, &t| acc ^ ((state >> (t - 1)) & 1));
            state = ((state << 1) | bit) & ((1 << order) - 1);
            bit == 1
        })
        .collect()
}

impl Program {
    /// The kind's name, as in configs.
    pub fn kind(&self) -> &'static str {
        match self {
            Program::Step { .. } => "step",
            Program::Bumps { .. } => "bumps",
            Program::Chirp { .. } => "chirp",
            Program::Multisine { .. } => "multisine",
            Program::Prbs { .. } => "prbs",
        }
    }

    /// When the program is over (0 V from then on), s.
    pub fn end_s(&self) -> f64 {
        match self {
            Program::Step {
                start_s,
                duration_s,
                ..
            } => start_s + duration_s,
            Program::Bumps {
                levels_v,
                hold_s,
                rest_s,
            } => rest_s + levels_v.len() as f64 * 2.0 * (hold_s + rest_s),
            Program::Chirp { duration_s, .. } => *duration_s,
            Program::Multisine {
                period_s, periods, ..
            } => period_s * f64::from(*periods),
            Program::Prbs { bit_s, order, .. } => bit_s * f64::from((1u32 << order) - 1),
        }
    }

    /// The multisine's frequencies, Hz: log-spaced, on whole multiples of 1/period, distinct.
    pub fn multisine_frequencies(f0: f64, f1: f64, components: u32, period_s: f64) -> Vec<f64> {
        let df = 1.0 / period_s;
        let mut bins: Vec<u64> = (0..components)
            .map(|i| {
                let s = if components > 1 {
                    f64::from(i) / f64::from(components - 1)
                } else {
                    0.0
                };
                ((f0 * (f1 / f0).powf(s) / df).round() as u64).max(1)
            })
            .collect();
        bins.dedup();
        bins.into_iter().map(|b| b as f64 * df).collect()
    }

    /// What the program's voltage needs that is worth computing once rather than every
    /// cycle (a real-time loop allocates nothing per cycle): for [`Self::volts_with`].
    pub fn tables(&self) -> Tables {
        match self {
            Program::Prbs { order, .. } if (5..=16).contains(order) => Tables {
                prbs: prbs_bits(*order),
                ..Tables::default()
            },
            Program::Multisine {
                f0_hz,
                f1_hz,
                components,
                period_s,
                ..
            } => Tables {
                multisine_hz: Self::multisine_frequencies(*f0_hz, *f1_hz, *components, *period_s),
                ..Tables::default()
            },
            _ => Tables::default(),
        }
    }

    /// The voltage at time `t` since the run's start (its tables computed for the call).
    pub fn volts(&self, t: f64) -> f64 {
        self.volts_with(t, &self.tables())
    }

    /// The voltage at time `t`, with the tables of [`Self::tables`].
    pub fn volts_with(&self, t: f64, tables: &Tables) -> f64 {
        if t < 0.0 || t >= self.end_s() {
            return 0.0;
        }
        match self {
            Program::Step { volts, start_s, .. } => {
                if t >= *start_s {
                    *volts
                } else {
                    0.0
                }
            }
            Program::Bumps {
                levels_v,
                hold_s,
                rest_s,
            } => {
                let tau = t - rest_s;
                if tau < 0.0 {
                    return 0.0;
                }
                let one = 2.0 * (hold_s + rest_s);
                let i = ((tau / one) as usize).min(levels_v.len() - 1);
                let s = tau - i as f64 * one;
                let v = levels_v[i];
                if s < *hold_s {
                    v
                } else if s >= hold_s + rest_s && s < 2.0 * hold_s + rest_s {
                    -v
                } else {
                    0.0
                }
            }
            Program::Chirp {
                amplitude_v,
                f0_hz,
                f1_hz,
                duration_s,
            } => {
                let k = (f1_hz / f0_hz).ln();
                let phase = 2.0 * PI * f0_hz * duration_s / k * ((k * t / duration_s).exp() - 1.0);
                amplitude_v * phase.cos()
            }
            Program::Multisine { amplitude_v, .. } => {
                let f = &tables.multisine_hz;
                let n = f.len() as f64;
                f.iter()
                    .enumerate()
                    .map(|(i, fi)| {
                        let i = i as f64 + 1.0;
                        let schroeder = -PI * i * (i - 1.0) / n;
                        (2.0 * PI * fi * t + schroeder).cos()
                    })
                    .sum::<f64>()
                    * amplitude_v
            }
            Program::Prbs {
                amplitude_v, bit_s, ..
            } => {
                let (prbs, i) = (&tables.prbs, (t / bit_s) as usize);
                if prbs.get(i.min(prbs.len().saturating_sub(1))) == Some(&true) {
                    *amplitude_v
                } else {
                    -amplitude_v
                }
            }
        }
    }

    fn validate(&self, period_s: f64) -> Result<(), ConfigError> {
        let positive = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(ConfigError::range(name, v, "positive"))
            }
        };
        let finite = |name: &str, v: f64| {
            if v.is_finite() {
                Ok(())
            } else {
                Err(ConfigError::range(name, v, "finite"))
            }
        };
        let nyquist = 0.5 / period_s;
        let band = |f0: f64, f1: f64| {
            positive("f0_hz", f0)?;
            if !(f1.is_finite() && f1 > f0 && f1 < nyquist) {
                return Err(ConfigError::range(
                    "f1_hz",
                    f1,
                    format!("above f0_hz ({f0}) and below Nyquist ({nyquist} Hz)"),
                ));
            }
            Ok(())
        };
        match self {
            Program::Step {
                volts,
                start_s,
                duration_s,
            } => {
                finite("volts", *volts)?;
                if !(start_s.is_finite() && *start_s >= 0.0) {
                    return Err(ConfigError::range("start_s", *start_s, "zero or positive"));
                }
                positive("duration_s", *duration_s)
            }
            Program::Bumps {
                levels_v,
                hold_s,
                rest_s,
            } => {
                if levels_v.is_empty() {
                    return Err(ConfigError::Path("bumps need at least one level".into()));
                }
                for v in levels_v {
                    finite("levels_v", *v)?;
                }
                positive("hold_s", *hold_s)?;
                positive("rest_s", *rest_s)
            }
            Program::Chirp {
                amplitude_v,
                f0_hz,
                f1_hz,
                duration_s,
            } => {
                positive("amplitude_v", *amplitude_v)?;
                band(*f0_hz, *f1_hz)?;
                positive("duration_s", *duration_s)
            }
            Program::Multisine {
                amplitude_v,
                f0_hz,
                f1_hz,
                components,
                period_s: p,
                periods,
            } => {
                positive("amplitude_v", *amplitude_v)?;
                band(*f0_hz, *f1_hz)?;
                positive("period_s", *p)?;
                if *components == 0 || *periods == 0 {
                    return Err(ConfigError::range(
                        "components and periods",
                        f64::from((*components).min(*periods)),
                        "at least 1",
                    ));
                }
                Ok(())
            }
            Program::Prbs {
                amplitude_v,
                bit_s,
                order,
            } => {
                positive("amplitude_v", *amplitude_v)?;
                if !(bit_s.is_finite() && *bit_s >= period_s) {
                    return Err(ConfigError::range(
                        "bit_s",
                        *bit_s,
                        format!("at least one control period ({period_s} s)"),
                    ));
                }
                if !(5..=16).contains(order) {
                    return Err(ConfigError::range(
                        "order",
                        f64::from(*order),
                        "within 5-16",
                    ));
                }
                Ok(())
            }
        }
    }

    /// The excursion bound of a sum of cosines from frequency response alone: the amplitude
    /// times the model's gain |Km/(jω(jωTm + 1))| at each frequency (the lowest dominates).
    fn frequency_bound(&self, model: JointModel) -> Option<(f64, String)> {
        let gain = |f: f64| {
            let w = 2.0 * PI * f;
            model.km / (w * (1.0 + (w * model.tm).powi(2)).sqrt())
        };
        match self {
            Program::Chirp {
                amplitude_v, f0_hz, ..
            } => Some((
                amplitude_v * gain(*f0_hz),
                format!(
                    "{amplitude_v} V x {:.3} rad/V, the model's gain at {f0_hz} Hz",
                    gain(*f0_hz)
                ),
            )),
            Program::Multisine {
                amplitude_v,
                f0_hz,
                f1_hz,
                components,
                period_s,
                ..
            } => {
                let f = Self::multisine_frequencies(*f0_hz, *f1_hz, *components, *period_s);
                let sum: f64 = f.iter().map(|&fi| amplitude_v * gain(fi)).sum();
                Some((
                    sum,
                    format!(
                        "{} components of {amplitude_v} V, {:.3} rad/V at the lowest, {} Hz",
                        f.len(),
                        gain(f[0]),
                        f[0]
                    ),
                ))
            }
            _ => None,
        }
    }
}

/// The plant model (pantograph-model.md §1) a joint's law and observer assume.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointModel {
    /// rad/(V·s).
    pub km: f64,
    /// s.
    pub tm: f64,
}

impl JointModel {
    pub fn validate(&self, joint: usize) -> Result<(), ConfigError> {
        for (name, v) in [("km", self.km), ("tm", self.tm)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(ConfigError::range(
                    format!("joint {} model {name}", joint + 1),
                    v,
                    "positive",
                ));
            }
        }
        Ok(())
    }

    /// Peak |θ| and |θ̇| of the linear model (no friction) driven by `program` from rest,
    /// stepped exactly (zero-order hold) at the control period, volts limited to ±`max_v`.
    pub fn simulate_peaks(&self, program: &Program, period_s: f64, max_v: f64) -> (f64, f64) {
        let one_minus_a = -(-period_s / self.tm).exp_m1();
        let (phi12, a) = (self.tm * one_minus_a, 1.0 - one_minus_a);
        let gamma = [
            self.km * (period_s - self.tm * one_minus_a),
            self.km * one_minus_a,
        ];
        let (mut th, mut om, mut peak_th, mut peak_om) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        let cycles = (program.end_s() / period_s).ceil() as u64;
        let tables = program.tables();
        // A few time constants after the end: the shaft coasts on.
        let coast = (5.0 * self.tm / period_s).ceil() as u64;
        for k in 0..cycles + coast {
            let u = program
                .volts_with(k as f64 * period_s, &tables)
                .clamp(-max_v, max_v);
            (th, om) = (th + phi12 * om + gamma[0] * u, a * om + gamma[1] * u);
            peak_th = peak_th.max(th.abs());
            peak_om = peak_om.max(om.abs());
        }
        (peak_th, peak_om)
    }
}

/// What to hold the axis without a program at.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Hold {
    /// The run's law holds it at its start pose.
    #[default]
    ClosedLoop,
    /// 0 V.
    ZeroVolts,
}

/// The excitation of a run: a program per axis (none: no excitation, a normal run).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Excitation {
    pub axis1: Option<Program>,
    pub axis2: Option<Program>,
    /// What an axis without a program does.
    pub hold: Hold,
}

/// A rig's gain may be above the model's (bump tests of real SRV02s: Km 1.7-1.8 against the
/// nominal 1.53, +17 %): the predicted excursion and speed are scaled up by this before they
/// are held to the limits.
pub const PREDICTION_MARGIN: f64 = 1.25;

impl Excitation {
    pub fn is_active(&self) -> bool {
        self.axis1.is_some() || self.axis2.is_some()
    }

    /// The program of joint `j` (0 or 1).
    pub fn program(&self, j: usize) -> Option<&Program> {
        [&self.axis1, &self.axis2][j].as_ref()
    }

    /// When the last program ends, s (0 without any).
    pub fn end_s(&self) -> f64 {
        (0..2)
            .filter_map(|j| self.program(j).map(Program::end_s))
            .fold(0.0, f64::max)
    }

    /// Every program valid, and its predicted excursion (times [`PREDICTION_MARGIN`]) inside
    /// the soft limits and its predicted speed below the speed limit, on the joint's `models`.
    pub fn check(
        &self,
        models: [JointModel; 2],
        period_s: f64,
        max_voltage: f64,
        soft_limits_rad: (f64, f64),
        max_speed_rad_s: f64,
    ) -> Result<(), ConfigError> {
        for j in 0..2 {
            let Some(p) = self.program(j) else { continue };
            let refuse = |detail: String| ConfigError::Excitation {
                axis: j + 1,
                kind: p.kind(),
                detail,
            };
            p.validate(period_s).map_err(|e| refuse(e.to_string()))?;
            let m = models[j];
            let (sim_th, sim_om) = m.simulate_peaks(p, period_s, max_voltage);
            let (excursion, how) = match p.frequency_bound(m) {
                Some((bound, how)) if bound > sim_th => (bound, how),
                _ => (
                    sim_th,
                    format!("simulated on Km {} Tm {} from rest", m.km, m.tm),
                ),
            };
            let limit = (-soft_limits_rad.0).min(soft_limits_rad.1);
            let scaled = excursion * PREDICTION_MARGIN;
            if scaled > limit {
                return Err(refuse(format!(
                    "predicted excursion {excursion:.3} rad ({how}), x{PREDICTION_MARGIN} for a rig above the model = {scaled:.3} rad, leaves the soft limits ({}, {}) rad: scale the amplitude by {:.2} or less",
                    soft_limits_rad.0,
                    soft_limits_rad.1,
                    limit / scaled
                )));
            }
            let speed = sim_om * PREDICTION_MARGIN;
            if speed > max_speed_rad_s {
                return Err(refuse(format!(
                    "predicted speed {sim_om:.2} rad/s, x{PREDICTION_MARGIN} = {speed:.2} rad/s, beyond the speed limit {max_speed_rad_s} rad/s"
                )));
            }
        }
        Ok(())
    }
}

/// A program's precomputed tables: the PRBS's bits (one period), the multisine's frequencies.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Tables {
    pub prbs: Vec<bool>,
    pub multisine_hz: Vec<f64>,
}

/// An excitation law: ignores the error and outputs its program (0 V without one), one control
/// period per step from the run's first cycle.
#[derive(Debug, Clone)]
pub struct OpenLoop {
    program: Option<Program>,
    tables: Tables,
    max_voltage: f64,
    steps: u64,
}

impl OpenLoop {
    pub fn new(program: Option<Program>, max_voltage: f64) -> Self {
        Self {
            tables: program
                .as_ref()
                .map_or_else(Tables::default, Program::tables),
            program,
            max_voltage,
            steps: 0,
        }
    }
}

impl Law for OpenLoop {
    fn step(&mut self, i: &LawInput) -> LawOutput {
        let t = self.steps as f64 * i.dt;
        self.steps += 1;
        let u = self
            .program
            .as_ref()
            .map_or(0.0, |p| p.volts_with(t, &self.tables));
        // No surface: S is reported as 0, the whole output as the "switching" part.
        LawOutput::limited(0.0, 0.0, u, u, self.max_voltage)
    }

    /// A voltage program has no gains (a live change is refused for excitation runs).
    fn retune(&mut self, _gains: &Gains) {}
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lfsr_sequences_are_maximal_length() {
        for order in 5..=16 {
            let bits = prbs_bits(order);
            let n = (1usize << order) - 1;
            assert_eq!(bits.len(), n);
            // A maximal-length sequence has 2^(n-1) ones and repeats only after its period:
            // the state visits every non-zero value once.
            let ones = bits.iter().filter(|&&b| b).count();
            assert_eq!(ones, 1 << (order - 1), "order {order}");
        }
    }

    #[test]
    fn programs_give_their_voltages() {
        let chirp = Program::Chirp {
            amplitude_v: 2.0,
            f0_hz: 0.5,
            f1_hz: 40.0,
            duration_s: 10.0,
        };
        assert_eq!(chirp.volts(0.0), 2.0);
        assert_eq!(chirp.volts(10.0), 0.0);
        // The instantaneous frequency at t is f0·(f1/f0)^(t/T): 40 Hz at the end; the phase
        // advance over a short interval there is 2π·f·dt.
        let (t, dt) = (9.999, 1e-6);
        let f = 0.5 * 80f64.powf(t / 10.0);
        let k = 80f64.ln();
        let phase = |t: f64| 2.0 * PI * 0.5 * 10.0 / k * ((k * t / 10.0).exp() - 1.0);
        assert!(((phase(t + dt) - phase(t)) / dt / (2.0 * PI) - f).abs() < 1e-3);
        let bumps = Program::Bumps {
            levels_v: vec![1.0, 2.0],
            hold_s: 0.2,
            rest_s: 0.3,
        };
        assert_eq!(bumps.end_s(), 0.3 + 2.0 * 1.0);
        for (t, v) in [
            (0.1, 0.0),
            (0.35, 1.0),
            (0.6, 0.0),
            (0.85, -1.0),
            (1.25, 0.0),
            (1.35, 2.0),
            (1.85, -2.0),
            (2.4, 0.0),
        ] {
            assert_eq!(bumps.volts(t), v, "t = {t}");
        }
        let f = Program::multisine_frequencies(0.5, 40.0, 10, 4.0);
        assert_eq!(f[0], 0.5);
        assert_eq!(*f.last().unwrap(), 40.0);
        assert!(f.windows(2).all(|w| w[1] > w[0]));
        // Whole multiples of 1/period: the multisine repeats itself every period.
        let ms = Program::Multisine {
            amplitude_v: 0.5,
            f0_hz: 0.5,
            f1_hz: 40.0,
            components: 10,
            period_s: 4.0,
            periods: 2,
        };
        for t in [0.0, 0.123, 1.7, 3.999] {
            assert!((ms.volts(t) - ms.volts(t + 4.0)).abs() < 1e-9, "t = {t}");
        }
        assert_eq!(ms.volts(8.0), 0.0);
        // A PRBS holds ±A for a bit each, over 2^order − 1 bits.
        let prbs = Program::Prbs {
            amplitude_v: 1.5,
            bit_s: 0.01,
            order: 6,
        };
        assert_eq!(prbs.end_s(), 0.63);
        let bits = prbs_bits(6);
        for (i, b) in bits.iter().enumerate() {
            let t = (i as f64 + 0.5) * 0.01;
            assert_eq!(prbs.volts(t), if *b { 1.5 } else { -1.5 }, "bit {i}");
        }
    }

    #[test]
    fn an_amplitude_that_would_leave_the_limits_is_refused_before_anything_moves() {
        let nominal = JointModel {
            km: 1.53,
            tm: 0.0254,
        };
        let chirp = |a: f64| Excitation {
            axis1: Some(Program::Chirp {
                amplitude_v: a,
                f0_hz: 0.5,
                f1_hz: 40.0,
                duration_s: 10.0,
            }),
            ..Default::default()
        };
        let check = |e: &Excitation| e.check([nominal; 2], 1e-3, 10.0, (-1.5, 1.5), 12.0);
        // Gain at 0.5 Hz: 1.53/(π·sqrt(1 + (π·0.0254)²)) = 0.4856 rad/V; ×1.25 margin: the
        // largest amplitude is 1.5/(0.4856·1.25) = 2.47 V.
        let gain = 1.53 / (PI * (1.0 + (PI * 0.0254f64).powi(2)).sqrt());
        let largest = 1.5 / (gain * PREDICTION_MARGIN);
        assert!(check(&chirp(largest * 0.99)).is_ok());
        let err = check(&chirp(largest * 1.01)).unwrap_err().to_string();
        assert!(
            err.starts_with("excitation on axis 1 (chirp): predicted excursion"),
            "{err}"
        );
        // A long step runs away: its simulated excursion is Km·u·t.
        let step = Excitation {
            axis2: Some(Program::Step {
                volts: 1.0,
                start_s: 0.0,
                duration_s: 2.0,
            }),
            ..Default::default()
        };
        let err = check(&step).unwrap_err().to_string();
        assert!(
            err.contains("axis 2 (step)") && err.contains("simulated"),
            "{err}"
        );
    }
}
