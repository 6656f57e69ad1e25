//! The control laws of pantograph-model.md §3, per joint, in the paper's sign convention:
//! e = θd − θ̂, ė = θ̇d − ω̂, S = ė + λ·e, u_eq = (Tm/Km)·(θ̈d + ω̂/Tm + λ·ė), and each
//! sliding-mode law u = u_eq + (Tm/Km)·Q(S).
//!
//! Every law is a row of [`LAWS`]; names, labels, parsing, error messages, help texts and the
//! gain overrides all derive from it. Adding a law: a struct implementing [`Law`] (or
//! [`Reaching`], for one more Q(S) of the sliding-mode family), one row in [`LAWS`], and, when
//! it has gains of its own, a section in [`Gains`] (its struct, its field, its values in
//! [`Gains::TABLE1`] and [`Gains::TABLE2`]) with a [`GainSpec`] table.

use crate::error::ConfigError;
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use std::fmt;

/// One law of the registry.
#[derive(Debug)]
pub struct LawSpec {
    /// The name in configs, logs and command lines (`hsf-smc`).
    pub name: &'static str,
    /// The name in reports and plots (`HSF-SMC`).
    pub label: &'static str,
    /// One line for help texts.
    pub description: &'static str,
    /// The gains the law owns, which `Gains::set` and `Gains::validate` know by them.
    pub gains: &'static [GainSpec],
    /// One joint's law, from the gains and the voltage limit (±V).
    pub build: fn(&Gains, f64) -> Box<dyn Law>,
}

/// The registry: every law the controller has.
pub const LAWS: &[LawSpec] = &[
    LawSpec {
        name: "smc",
        label: "SMC",
        description: "classic sliding mode, Q(S) = K·sgn(S)",
        gains: SMC_GAINS,
        build: |g, max_v| Box::new(SlidingMode::new(Smc(g.smc), g, max_v)),
    },
    LawSpec {
        name: "hsf-smc",
        label: "HSF-SMC",
        description: "the paper's HSF-SMC, product form, Q(S) = C1·K·|S|^sech(|S|)·sgn(S)",
        gains: HSF_GAINS,
        build: |g, max_v| Box::new(SlidingMode::new(HsfSmc(g.hsf), g, max_v)),
    },
    LawSpec {
        name: "hsf-smc-additive",
        label: "HSF-SMC (additive)",
        description: "HSF-SMC, additive variant, Q(S) = K·sgn(S) + C1·|S|^sech(|S|)·sgn(S)",
        gains: HSF_GAINS,
        build: |g, max_v| Box::new(SlidingMode::new(HsfSmcAdditive(g.hsf), g, max_v)),
    },
    LawSpec {
        name: "power-rate",
        label: "power-rate SMC",
        description: "power-rate reaching SMC (for the paper's ASMC), Q(S) = k·|S|^α·sgn(S) + n·S",
        gains: POWER_RATE_GAINS,
        build: |g, max_v| Box::new(SlidingMode::new(PowerRate(g.power_rate), g, max_v)),
    },
    LawSpec {
        name: "pid",
        label: "PID",
        description:
            "PID by pole placement, Kp·e + Ki·∫e + Kd·ė, conditional-integration anti-windup",
        gains: PID_GAINS,
        build: |g, max_v| Box::new(Pid::new(g, max_v)),
    },
];

/// Which law: a row of [`LAWS`], stored by its name (`"hsf-smc"`) in configs and logs.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct LawKind(usize);

const ALL_KINDS: [LawKind; LAWS.len()] = {
    let mut all = [LawKind(0); LAWS.len()];
    let mut i = 0;
    while i < LAWS.len() {
        all[i] = LawKind(i);
        i += 1;
    }
    all
};

impl LawKind {
    /// Every law, in the registry's order.
    pub const ALL: &'static [LawKind] = &ALL_KINDS;
    // The laws the code names (defaults, the paper's studies); checked at compile time.
    pub const SMC: LawKind = LawKind::named("smc");
    pub const HSF_SMC: LawKind = LawKind::named("hsf-smc");
    pub const HSF_SMC_ADDITIVE: LawKind = LawKind::named("hsf-smc-additive");
    pub const POWER_RATE: LawKind = LawKind::named("power-rate");
    pub const PID: LawKind = LawKind::named("pid");

    /// The law of that name; in a constant, a compile error when there is none.
    const fn named(name: &str) -> LawKind {
        let mut i = 0;
        while i < LAWS.len() {
            if const_str_eq(LAWS[i].name, name) {
                return LawKind(i);
            }
            i += 1;
        }
        panic!("no law of that name in LAWS");
    }

    pub fn spec(&self) -> &'static LawSpec {
        &LAWS[self.0]
    }

    pub fn name(&self) -> &'static str {
        self.spec().name
    }

    pub fn label(&self) -> &'static str {
        self.spec().label
    }

    pub fn description(&self) -> &'static str {
        self.spec().description
    }
}

const fn const_str_eq(a: &str, b: &str) -> bool {
    let (a, b) = (a.as_bytes(), b.as_bytes());
    if a.len() != b.len() {
        return false;
    }
    let mut i = 0;
    while i < a.len() {
        if a[i] != b[i] {
            return false;
        }
        i += 1;
    }
    true
}

/// "a, b or c".
pub(crate) fn one_of<'a>(names: impl IntoIterator<Item = &'a str>) -> String {
    let names: Vec<&str> = names.into_iter().collect();
    match names.split_last() {
        None => String::new(),
        Some((last, [])) => (*last).to_owned(),
        Some((last, rest)) => format!("{} or {last}", rest.join(", ")),
    }
}

impl fmt::Debug for LawKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl fmt::Display for LawKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for LawKind {
    type Err = ConfigError;
    fn from_str(s: &str) -> Result<Self, ConfigError> {
        LawKind::ALL
            .iter()
            .copied()
            .find(|l| l.name() == s)
            .ok_or_else(|| ConfigError::Unknown {
                what: "law",
                value: s.to_owned(),
                expected: one_of(LAWS.iter().map(|l| l.name)),
            })
    }
}

impl Serialize for LawKind {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_str(self.name())
    }
}

impl<'de> Deserialize<'de> for LawKind {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let name = String::deserialize(deserializer)?;
        name.parse().map_err(serde::de::Error::custom)
    }
}

// ---- The gains

/// The range a gain must be in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GainRange {
    Positive,
    NonNegative,
    /// Strictly between 0 and 1.
    OpenUnit,
}

impl GainRange {
    fn admits(self, v: f64) -> bool {
        match self {
            GainRange::Positive => v.is_finite() && v > 0.0,
            GainRange::NonNegative => v.is_finite() && v >= 0.0,
            GainRange::OpenUnit => v > 0.0 && v < 1.0,
        }
    }

    fn expected(self) -> &'static str {
        match self {
            GainRange::Positive => "positive",
            GainRange::NonNegative => "zero or positive",
            GainRange::OpenUnit => "in (0, 1)",
        }
    }
}

/// One gain by its dotted name (`hsf.c1`), which is its path in [`Gains`] and so in the
/// serialized config.
#[derive(Clone, Copy)]
pub struct GainSpec {
    pub name: &'static str,
    pub range: GainRange,
    get: fn(&Gains) -> f64,
    slot: fn(&mut Gains) -> &mut f64,
}

impl GainSpec {
    /// This gain's value in Table 1, the paper's tuning.
    pub fn table1(&self) -> f64 {
        (self.get)(&Gains::TABLE1)
    }

    /// The range a live change of this gain must stay within unless the configuration says
    /// otherwise: a decade either side of its Table 1 value. The law's tuning is only known to
    /// behave near the paper's values; further away a rig is in untested territory.
    pub fn default_live_range(&self) -> [f64; 2] {
        let v = self.table1();
        [v / 10.0, v * 10.0]
    }
}

impl fmt::Debug for GainSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} ({:?})", self.name, self.range)
    }
}

/// `gain!(hsf.c1, NonNegative)`: the gain at that path of [`Gains`], named by the path.
macro_rules! gain {
    ($first:ident $(. $rest:ident)*, $range:ident) => {
        GainSpec {
            name: concat!(stringify!($first) $(, ".", stringify!($rest))*),
            range: GainRange::$range,
            get: |g| g.$first$(.$rest)*,
            slot: |g| &mut g.$first$(.$rest)*,
        }
    };
}

/// The model constants every law assumes.
const MODEL_GAINS: &[GainSpec] = &[gain!(km, Positive), gain!(tm, Positive)];
const SMC_GAINS: &[GainSpec] = &[gain!(smc.lambda, Positive), gain!(smc.k, NonNegative)];
const HSF_GAINS: &[GainSpec] = &[
    gain!(hsf.lambda, Positive),
    gain!(hsf.k, NonNegative),
    gain!(hsf.c1, NonNegative),
];
const POWER_RATE_GAINS: &[GainSpec] = &[
    gain!(power_rate.c, Positive),
    gain!(power_rate.k, NonNegative),
    gain!(power_rate.n, NonNegative),
    gain!(power_rate.alpha, OpenUnit),
];
const PID_GAINS: &[GainSpec] = &[
    gain!(pid.kp, NonNegative),
    gain!(pid.ki, NonNegative),
    gain!(pid.kd, NonNegative),
];

// Sections: `default` so that a field added later does not break reading older configs (it
// takes its table-1 value, which must then be the one that keeps older runs as they ran);
// still no unknown fields.

/// Sliding surface slope λ (1/s) and switching gain K of SMC.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SmcGains {
    pub lambda: f64,
    pub k: f64,
}

/// HSF-SMC: λ, K and C1.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HsfGains {
    pub lambda: f64,
    pub k: f64,
    pub c1: f64,
}

/// Power-rate reaching law: surface slope c, gain k, linear gain n, exponent α.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PowerRateGains {
    pub c: f64,
    pub k: f64,
    pub n: f64,
    pub alpha: f64,
}

/// PID gains: V/rad, V/(rad·s), V·s/rad.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PidGains {
    pub kp: f64,
    pub ki: f64,
    pub kd: f64,
}

impl Default for SmcGains {
    fn default() -> Self {
        Gains::TABLE1.smc
    }
}

impl Default for HsfGains {
    fn default() -> Self {
        Gains::TABLE1.hsf
    }
}

impl Default for PowerRateGains {
    fn default() -> Self {
        Gains::TABLE1.power_rate
    }
}

impl Default for PidGains {
    fn default() -> Self {
        Gains::TABLE1.pid
    }
}

/// The gains of every law, with the model constants (Km, Tm) the laws assume.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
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

    /// Every gain: the model constants, then each law's in the registry's order, each once
    /// (laws may share a section, as both HSF-SMC forms do).
    pub fn specs() -> Vec<&'static GainSpec> {
        let mut specs: Vec<&'static GainSpec> = vec![];
        for g in MODEL_GAINS.iter().chain(LAWS.iter().flat_map(|l| l.gains)) {
            if !specs.iter().any(|s| s.name == g.name) {
                specs.push(g);
            }
        }
        specs
    }

    /// The value of one gain by its dotted name, e.g. `hsf.c1` or `km`.
    pub fn get(&self, name: &str) -> Option<f64> {
        Self::specs()
            .into_iter()
            .find(|s| s.name == name)
            .map(|s| (s.get)(self))
    }

    /// Set one gain by its dotted name, e.g. `hsf.c1` or `km`.
    pub fn set(&mut self, name: &str, value: f64) -> Result<(), ConfigError> {
        let specs = Self::specs();
        let spec = specs
            .iter()
            .find(|s| s.name == name)
            .ok_or_else(|| ConfigError::Unknown {
                what: "gain",
                value: name.to_owned(),
                expected: one_of(specs.iter().map(|s| s.name)),
            })?;
        *(spec.slot)(self) = value;
        self.validate()
    }

    /// Every gain in its range, whichever law runs.
    pub fn validate(&self) -> Result<(), ConfigError> {
        for spec in Self::specs() {
            let v = (spec.get)(self);
            if !spec.range.admits(v) {
                return Err(ConfigError::range(spec.name, v, spec.range.expected()));
            }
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

// ---- The laws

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

impl LawOutput {
    /// The parts with `u_raw` limited to ±`max_voltage`.
    pub fn limited(s: f64, u_eq: f64, u_sw: f64, u_raw: f64, max_voltage: f64) -> Self {
        LawOutput {
            s,
            u_eq,
            u_sw,
            u_raw,
            u: u_raw.clamp(-max_voltage, max_voltage),
            saturated: u_raw.abs() > max_voltage,
        }
    }
}

/// One joint's law, with its state (the PID integral) inside; built by its [`LawSpec`].
pub trait Law: LawClone + fmt::Debug + Send + Sync {
    fn step(&mut self, input: &LawInput) -> LawOutput;
    /// Take new gains from the next step on, keeping the law's state (a live gain change).
    fn retune(&mut self, gains: &Gains);
}

/// Cloning a boxed law (a controller is cloned with its laws' state); every `Law + Clone` has it.
pub trait LawClone {
    fn clone_box(&self) -> Box<dyn Law>;
}

impl<T: Law + Clone + 'static> LawClone for T {
    fn clone_box(&self) -> Box<dyn Law> {
        Box::new(self.clone())
    }
}

impl Clone for Box<dyn Law> {
    fn clone(&self) -> Self {
        self.clone_box()
    }
}

/// The reaching law Q(S) of a sliding-mode law, with the slope λ of its surface.
pub trait Reaching: fmt::Debug + Clone + Send + Sync + 'static {
    fn lambda(&self) -> f64;
    fn q(&self, s: f64) -> f64;
    /// Take this law's section of `gains`.
    fn retune(&mut self, gains: &Gains);
}

/// A sliding-mode law: u = u_eq + (Tm/Km)·Q(S), S = ė + λ·e.
#[derive(Debug, Clone)]
pub struct SlidingMode<R> {
    reaching: R,
    km: f64,
    tm: f64,
    max_voltage: f64,
}

impl<R: Reaching> SlidingMode<R> {
    pub fn new(reaching: R, gains: &Gains, max_voltage: f64) -> Self {
        Self {
            reaching,
            km: gains.km,
            tm: gains.tm,
            max_voltage,
        }
    }
}

impl<R: Reaching> Law for SlidingMode<R> {
    fn step(&mut self, i: &LawInput) -> LawOutput {
        let b = self.tm / self.km;
        let lambda = self.reaching.lambda();
        let s = i.e_dot + lambda * i.e;
        let u_eq = b * (i.theta_ddot_d + i.omega_hat / self.tm + lambda * i.e_dot);
        let u_sw = b * self.reaching.q(s);
        LawOutput::limited(s, u_eq, u_sw, u_eq + u_sw, self.max_voltage)
    }

    fn retune(&mut self, gains: &Gains) {
        self.reaching.retune(gains);
        self.km = gains.km;
        self.tm = gains.tm;
    }
}

/// Classic SMC: Q(S) = K·sgn(S).
#[derive(Debug, Clone)]
pub struct Smc(pub SmcGains);

impl Reaching for Smc {
    fn lambda(&self) -> f64 {
        self.0.lambda
    }
    fn q(&self, s: f64) -> f64 {
        self.0.k * sgn(s)
    }
    fn retune(&mut self, g: &Gains) {
        self.0 = g.smc;
    }
}

/// The paper's HSF-SMC, product form: Q(S) = C1·K·|S|^sech(|S|)·sgn(S).
#[derive(Debug, Clone)]
pub struct HsfSmc(pub HsfGains);

impl Reaching for HsfSmc {
    fn lambda(&self) -> f64 {
        self.0.lambda
    }
    fn q(&self, s: f64) -> f64 {
        self.0.c1 * self.0.k * hsf(s)
    }
    fn retune(&mut self, g: &Gains) {
        self.0 = g.hsf;
    }
}

/// HSF-SMC, additive variant: Q(S) = K·sgn(S) + C1·|S|^sech(|S|)·sgn(S).
#[derive(Debug, Clone)]
pub struct HsfSmcAdditive(pub HsfGains);

impl Reaching for HsfSmcAdditive {
    fn lambda(&self) -> f64 {
        self.0.lambda
    }
    fn q(&self, s: f64) -> f64 {
        self.0.k * sgn(s) + self.0.c1 * hsf(s)
    }
    fn retune(&mut self, g: &Gains) {
        self.0 = g.hsf;
    }
}

/// Power-rate reaching SMC (stands for the paper's ASMC), surface slope c:
/// Q(S) = k·|S|^α·sgn(S) + n·S.
#[derive(Debug, Clone)]
pub struct PowerRate(pub PowerRateGains);

impl Reaching for PowerRate {
    fn lambda(&self) -> f64 {
        self.0.c
    }
    fn q(&self, s: f64) -> f64 {
        let g = self.0;
        g.k * s.abs().powf(g.alpha) * sgn(s) + g.n * s
    }
    fn retune(&mut self, g: &Gains) {
        self.0 = g.power_rate;
    }
}

/// PID with anti-windup by conditional integration.
#[derive(Debug, Clone)]
pub struct Pid {
    gains: PidGains,
    /// S is reported with the SMC surface, for comparable plots.
    report_lambda: f64,
    max_voltage: f64,
    integral: f64,
}

impl Pid {
    pub fn new(gains: &Gains, max_voltage: f64) -> Self {
        Self {
            gains: gains.pid,
            report_lambda: gains.smc.lambda,
            max_voltage,
            integral: 0.0,
        }
    }
}

impl Law for Pid {
    fn step(&mut self, i: &LawInput) -> LawOutput {
        let pid = self.gains;
        let p = pid.kp * i.e + pid.kd * i.e_dot;
        let candidate = self.integral + i.e * i.dt;
        let u_try = p + pid.ki * candidate;
        // The integral only grows while the output is inside the limit, or when the error
        // pulls it back.
        if u_try.abs() <= self.max_voltage || sgn(i.e) != sgn(u_try) {
            self.integral = candidate;
        }
        let u_raw = p + pid.ki * self.integral;
        let s = i.e_dot + self.report_lambda * i.e;
        LawOutput::limited(s, p, pid.ki * self.integral, u_raw, self.max_voltage)
    }

    fn retune(&mut self, gains: &Gains) {
        self.gains = gains.pid;
        self.report_lambda = gains.smc.lambda;
    }
}

/// One joint's controller: the law of `kind`, with its state.
#[derive(Debug, Clone)]
pub struct JointLaw {
    kind: LawKind,
    law: Box<dyn Law>,
}

impl JointLaw {
    pub fn new(kind: LawKind, gains: Gains, max_voltage: f64) -> Self {
        Self {
            kind,
            law: (kind.spec().build)(&gains, max_voltage),
        }
    }

    /// A joint running `law` in place of `kind`'s (an excitation program), reported as `kind`.
    pub fn with_law(kind: LawKind, law: Box<dyn Law>) -> Self {
        Self { kind, law }
    }

    pub fn kind(&self) -> LawKind {
        self.kind
    }

    pub fn step(&mut self, input: &LawInput) -> LawOutput {
        self.law.step(input)
    }

    pub fn retune(&mut self, gains: &Gains) {
        self.law.retune(gains)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashSet;

    #[test]
    fn hsf_shape() {
        assert_eq!(hsf(0.0), 0.0);
        // Near 0, sech → 1: |S|^1 = S.
        assert!((hsf(1e-4) - 1e-4).abs() < 1e-8);
        // Far away, sech → 0: |S|^0 = 1.
        assert!((hsf(40.0) - 1.0).abs() < 1e-12);
        assert!((hsf(-2.0) + 2f64.powf(1.0 / 2f64.cosh())).abs() < 1e-15);
    }

    #[test]
    fn every_law_round_trips_by_name_and_labels_are_unique() {
        assert_eq!(LawKind::ALL.len(), LAWS.len());
        for (spec, &kind) in LAWS.iter().zip(LawKind::ALL) {
            let parsed: LawKind = spec.name.parse().unwrap();
            assert_eq!(parsed, kind);
            assert_eq!(
                (kind.name(), kind.label(), kind.description()),
                (spec.name, spec.label, spec.description)
            );
            assert_eq!(JointLaw::new(parsed, Gains::TABLE1, 10.0).kind(), kind);
            // In configs and logs, a law is its name.
            let json = serde_json::to_string(&kind).unwrap();
            assert_eq!(json, format!("\"{}\"", spec.name));
            assert_eq!(serde_json::from_str::<LawKind>(&json).unwrap(), kind);
        }
        let labels: HashSet<_> = LAWS.iter().map(|l| l.label).collect();
        let names: HashSet<_> = LAWS.iter().map(|l| l.name).collect();
        assert_eq!((labels.len(), names.len()), (LAWS.len(), LAWS.len()));
        // The names logs hold, and the named constants, are the ones they always were.
        let named = [
            (LawKind::SMC, "smc"),
            (LawKind::HSF_SMC, "hsf-smc"),
            (LawKind::HSF_SMC_ADDITIVE, "hsf-smc-additive"),
            (LawKind::POWER_RATE, "power-rate"),
            (LawKind::PID, "pid"),
        ];
        for (kind, name) in named {
            assert_eq!(kind.name(), name);
        }
        let err = "bang-bang".parse::<LawKind>().unwrap_err().to_string();
        assert_eq!(
            err,
            "unknown law 'bang-bang': expected smc, hsf-smc, hsf-smc-additive, power-rate or pid"
        );
        assert!(serde_json::from_str::<LawKind>("\"bang-bang\"")
            .unwrap_err()
            .to_string()
            .contains("unknown law 'bang-bang'"));
    }

    /// Each row builds the law its name stands for: its output for one input, by hand from
    /// pantograph-model.md §3 with table 1's gains.
    #[test]
    fn each_registered_law_gives_its_formula() {
        let (e, e_dot, theta_ddot_d, omega_hat, dt) = (0.01, 0.1, 0.5, 0.2, 1e-3);
        let (km, tm) = (1.53, 0.0254);
        let b = tm / km;
        let input = LawInput {
            e,
            e_dot,
            theta_ddot_d,
            omega_hat,
            dt,
        };
        // Every sliding-mode law of table 1 has λ (or c) = 14.
        let s = e_dot + 14.0 * e;
        let u_eq = b * (theta_ddot_d + omega_hat / tm + 14.0 * e_dot);
        let hsf_s = s.powf(1.0 / s.cosh()); // S > 0
                                            // PID: g = Km/Tm, ωn = 30 rad/s, ζ = 0.9; Kp = ωn²/g, Kd = (2ζωn − 1/Tm)/g,
                                            // Ki = Kp·ωn/10; one step integrates e·dt.
        let g = km / tm;
        let (kp, kd) = (900.0 / g, (2.0 * 0.9 * 30.0 - 1.0 / tm) / g);
        let ki = kp * 30.0 / 10.0;
        for spec in LAWS {
            let u = match spec.name {
                "smc" => u_eq + b * 14.0 * 1.0,
                "hsf-smc" => u_eq + b * 6.5 * 14.0 * hsf_s,
                "hsf-smc-additive" => u_eq + b * (14.0 * 1.0 + 6.5 * hsf_s),
                "power-rate" => u_eq + b * (140.0 * s.powf(0.2) + 50.0 * s),
                "pid" => kp * e + kd * e_dot + ki * e * dt,
                other => panic!("law {other} has no hand-derived output in this test"),
            };
            let mut law = (spec.build)(&Gains::TABLE1, 1e9);
            let out = law.step(&input);
            assert!(
                (out.u - u).abs() < 1e-12 * u.abs() && out.u == out.u_raw && !out.saturated,
                "{}: u = {}, expected {u}",
                spec.name,
                out.u
            );
            // Every law reports S on a surface of slope 14 (PID: the SMC one).
            assert!((out.s - s).abs() < 1e-15, "{}", spec.name);
            // A limit of 1 V: clamped and flagged.
            let far = LawInput {
                e: 1.0,
                e_dot: 100.0,
                ..input
            };
            let out = (spec.build)(&Gains::TABLE1, 1.0).step(&far);
            assert!(
                out.u == 1.0 && out.u_raw > 1.0 && out.saturated,
                "{}",
                spec.name
            );
        }
    }

    #[test]
    fn every_gain_is_set_by_its_dotted_name_which_is_its_path_in_the_config() {
        let names: Vec<&str> = Gains::specs().iter().map(|s| s.name).collect();
        let all = [
            "km",
            "tm",
            "smc.lambda",
            "smc.k",
            "hsf.lambda",
            "hsf.k",
            "hsf.c1",
            "power_rate.c",
            "power_rate.k",
            "power_rate.n",
            "power_rate.alpha",
            "pid.kp",
            "pid.ki",
            "pid.kd",
        ];
        assert_eq!(names, all);
        for name in all {
            let mut g = Gains::TABLE1;
            // 0.5 is inside every range: positive, zero or positive, (0, 1).
            g.set(name, 0.5).unwrap();
            assert_eq!(g.get(name), Some(0.5));
            let pointer = format!("/{}", name.replace('.', "/"));
            let json = serde_json::to_value(g).unwrap();
            assert_eq!(
                json.pointer(&pointer),
                Some(&serde_json::json!(0.5)),
                "{name}"
            );
            let err = g.set(name, -1.0).unwrap_err();
            assert!(
                matches!(&err, ConfigError::OutOfRange { name: n, value, .. } if n == name && *value == -1.0),
                "{err}"
            );
        }
        let mut g = Gains::TABLE1;
        assert_eq!(
            g.set("hsf.c9", 1.0).unwrap_err().to_string(),
            format!(
                "unknown gain 'hsf.c9': expected {} or pid.kd",
                all[..13].join(", ")
            )
        );
        assert_eq!(
            g.set("power_rate.alpha", 1.0).unwrap_err().to_string(),
            "power_rate.alpha must be in (0, 1), got 1"
        );
    }

    #[test]
    fn gains_keep_their_serialized_format() {
        let text = r#"{"km":1.53,"tm":0.0254,"smc":{"lambda":10.0,"k":0.14},
            "hsf":{"lambda":14.0,"k":14.0,"c1":27.0},
            "power_rate":{"c":10.0,"k":172.0,"n":30.0,"alpha":0.095},
            "pid":{"kp":1.0,"ki":2.0,"kd":3.0}}"#;
        let g: Gains = serde_json::from_str(text).unwrap();
        let expected = Gains {
            pid: PidGains {
                kp: 1.0,
                ki: 2.0,
                kd: 3.0,
            },
            ..Gains::TABLE2
        };
        assert_eq!(g, expected);
        let written = serde_json::to_value(g).unwrap();
        assert_eq!(
            written,
            serde_json::from_str::<serde_json::Value>(text).unwrap()
        );
    }

    #[test]
    fn a_config_missing_a_newer_field_still_parses() {
        // As a log written before hsf.c1 and the pid section existed would hold it.
        let text = r#"{"law":"hsf-smc","gains":{"km":1.6,"tm":0.03,"smc":{"lambda":10.0,"k":0.14},
            "hsf":{"lambda":12.0,"k":13.0},
            "power_rate":{"c":10.0,"k":172.0,"n":30.0,"alpha":0.095}}}"#;
        let cfg: crate::config::ControllerConfig = serde_json::from_str(text).unwrap();
        assert_eq!(cfg.law, LawKind::HSF_SMC);
        let g = cfg.gains;
        assert_eq!((g.km, g.tm), (1.6, 0.03));
        assert_eq!((g.hsf.lambda, g.hsf.k), (12.0, 13.0));
        // What is missing takes its table-1 value.
        assert_eq!(g.hsf.c1, 6.5);
        assert_eq!(g.pid, Gains::TABLE1.pid);
        // Unknown fields are still refused.
        let err = serde_json::from_str::<Gains>(r#"{"hsf":{"c9":1.0}}"#).unwrap_err();
        assert!(err.to_string().contains("unknown field `c9`"), "{err}");
        let err = serde_json::from_str::<Gains>(r#"{"bang_bang":{}}"#).unwrap_err();
        assert!(
            err.to_string().contains("unknown field `bang_bang`"),
            "{err}"
        );
    }
}
