//! The gains of every law: their schema (each gain by its dotted name, with the range it must
//! be in), the per-law structs, and the paper's Table 1 and Table 2 values.

use super::*;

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
pub(super) const MODEL_GAINS: &[GainSpec] = &[gain!(km, Positive), gain!(tm, Positive)];
pub(super) const SMC_GAINS: &[GainSpec] = &[gain!(smc.lambda, Positive), gain!(smc.k, NonNegative)];
pub(super) const HSF_GAINS: &[GainSpec] = &[
    gain!(hsf.lambda, Positive),
    gain!(hsf.k, NonNegative),
    gain!(hsf.c1, NonNegative),
];
pub(super) const POWER_RATE_GAINS: &[GainSpec] = &[
    gain!(power_rate.c, Positive),
    gain!(power_rate.k, NonNegative),
    gain!(power_rate.n, NonNegative),
    gain!(power_rate.alpha, OpenUnit),
];
pub(super) const PID_GAINS: &[GainSpec] = &[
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

pub(super) const PID_TUNED: PidGains = PidGains {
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
