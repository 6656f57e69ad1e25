//! The control laws of pantograph-model.md §3, per joint, in the paper's sign convention:
//! e = θd − θ̂, ė = θ̇d − ω̂, S = ė + λ·e, u_eq = (Tm/Km)·(θ̈d + ω̂/Tm + λ·ė), and each
//! sliding-mode law u = u_eq + (Tm/Km)·Q(S).
//!
//! Every law is a row of [`LAWS`]; names, labels, parsing, error messages, help texts and the
//! gain overrides all derive from it. Adding a law: a struct implementing [`Law`] (or
//! [`Reaching`], for one more Q(S) of the sliding-mode family), one row in [`LAWS`], and, when
//! it has gains of its own, a section in [`Gains`] (its struct, its field, its values in
//! [`Gains::TABLE1`] and [`Gains::TABLE2`]) with a [`GainSpec`] table.
//!
//! Here the registry; the gains' schema and values in `gains.rs`, the laws' mathematics in
//! `law.rs`.

use crate::error::ConfigError;
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use std::fmt;

mod gains;
mod law;

pub use gains::*;
pub use law::*;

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
