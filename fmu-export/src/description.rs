//! The `modelDescription.xml` of an exported FMU, FMI 2.0 or 3.0, from a model's variables:
//! the co-simulation interface, the units, the default experiment, the variables (value
//! reference = index) and the model structure. Pure: values in, text out.

use crate::model::{Causality, Experiment, Variability, Variable};
use std::fmt::Write;

/// The FMI version of an archive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fmi {
    V2,
    V3,
}

impl Fmi {
    pub fn version(self) -> &'static str {
        match self {
            Fmi::V2 => "2.0",
            Fmi::V3 => "3.0",
        }
    }
}

/// What the description says of the model beside its variables.
#[derive(Debug, Clone)]
pub struct Header<'a> {
    pub model_name: &'a str,
    pub model_identifier: &'a str,
    pub description: &'a str,
    pub token: &'a str,
    pub variable_step: bool,
    pub experiment: Experiment,
    /// Outputs whose value at the start follows from parameters (listed as initial
    /// unknowns, depending on them); every other output's start is exact.
    pub calculated: &'a [(usize, Vec<usize>)],
}

/// The SI base units of each unit the variables use.
const UNITS: &[(&str, &str)] = &[
    ("rad", r#"rad="1""#),
    ("rad/s", r#"s="-1" rad="1""#),
    ("s", r#"s="1""#),
    ("V", r#"kg="1" m="2" s="-3" A="-1""#),
    ("rad/(V.s)", r#"kg="-1" m="-2" s="2" A="1" rad="1""#),
];

pub fn write(fmi: Fmi, header: &Header, variables: &[Variable]) -> String {
    let mut x = String::new();
    let h = header;
    let token_attr = match fmi {
        Fmi::V2 => "guid",
        Fmi::V3 => "instantiationToken",
    };
    let _ = writeln!(x, r#"<?xml version="1.0" encoding="UTF-8"?>"#);
    let _ = writeln!(
        x,
        r#"<fmiModelDescription fmiVersion="{}" modelName="{}" {token_attr}="{}" description="{}" generationTool="pantograph-hil {}" variableNamingConvention="flat"{}>"#,
        fmi.version(),
        esc(h.model_name),
        esc(h.token),
        esc(h.description),
        env!("CARGO_PKG_VERSION"),
        if fmi == Fmi::V2 {
            r#" numberOfEventIndicators="0""#
        } else {
            ""
        },
    );
    let step = h.variable_step;
    match fmi {
        Fmi::V2 => {
            let _ = writeln!(
                x,
                r#"  <CoSimulation modelIdentifier="{}" canHandleVariableCommunicationStepSize="{step}" canBeInstantiatedOnlyOncePerProcess="false" canNotUseMemoryManagementFunctions="true" canGetAndSetFMUstate="false" canSerializeFMUstate="false" providesDirectionalDerivative="false"/>"#,
                esc(h.model_identifier)
            );
        }
        Fmi::V3 => {
            let _ = writeln!(
                x,
                r#"  <CoSimulation modelIdentifier="{}" canHandleVariableCommunicationStepSize="{step}" canBeInstantiatedOnlyOncePerProcess="false" canGetAndSetFMUState="false" canSerializeFMUState="false" providesDirectionalDerivatives="false" providesAdjointDerivatives="false" hasEventMode="false" providesIntermediateUpdate="false"/>"#,
                esc(h.model_identifier)
            );
        }
    }
    let used: Vec<&(&str, &str)> = UNITS
        .iter()
        .filter(|(name, _)| {
            variables.iter().any(|v| v.unit == Some(*name)) || (fmi == Fmi::V3 && *name == "s")
        })
        .collect();
    if !used.is_empty() {
        let _ = writeln!(x, "  <UnitDefinitions>");
        for (name, base) in used {
            let _ = writeln!(
                x,
                r#"    <Unit name="{}"><BaseUnit {base}/></Unit>"#,
                esc(name)
            );
        }
        let _ = writeln!(x, "  </UnitDefinitions>");
    }
    let _ = writeln!(
        x,
        r#"  <DefaultExperiment startTime="0" stopTime="{}" stepSize="{}"/>"#,
        h.experiment.stop_s, h.experiment.step_s
    );
    let _ = writeln!(x, "  <ModelVariables>");
    for (vr, v) in variables.iter().enumerate() {
        let calculated = h.calculated.iter().any(|(i, _)| *i == vr);
        let causality = match v.causality {
            Causality::Parameter => "parameter",
            Causality::Input => "input",
            Causality::Output => "output",
        };
        let variability = match v.variability {
            Variability::Fixed => "fixed",
            Variability::Discrete => "discrete",
            Variability::Continuous => "continuous",
        };
        let initial = match v.causality {
            Causality::Input => String::new(),
            _ if calculated => r#" initial="calculated""#.into(),
            _ => r#" initial="exact""#.into(),
        };
        let start = if calculated {
            String::new()
        } else {
            format!(r#" start="{}""#, v.start)
        };
        let unit = v
            .unit
            .map(|u| format!(r#" unit="{}""#, esc(u)))
            .unwrap_or_default();
        let description = if v.description.is_empty() {
            String::new()
        } else {
            format!(r#" description="{}""#, esc(&v.description))
        };
        match fmi {
            Fmi::V2 => {
                let _ = writeln!(
                    x,
                    r#"    <ScalarVariable name="{}" valueReference="{vr}" causality="{causality}" variability="{variability}"{initial}{description}><Real{start}{unit}/></ScalarVariable>"#,
                    esc(&v.name)
                );
            }
            Fmi::V3 => {
                let _ = writeln!(
                    x,
                    r#"    <Float64 name="{}" valueReference="{vr}" causality="{causality}" variability="{variability}"{initial}{start}{unit}{description}/>"#,
                    esc(&v.name)
                );
            }
        }
    }
    if fmi == Fmi::V3 {
        // FMI 3.0 asks for the independent variable; its reference is the one past the
        // model's (the session answers it).
        let _ = writeln!(
            x,
            r#"    <Float64 name="time" valueReference="{}" causality="independent" variability="continuous" unit="s" description="simulation time"/>"#,
            variables.len()
        );
    }
    let _ = writeln!(x, "  </ModelVariables>");
    let _ = writeln!(x, "  <ModelStructure>");
    let outputs: Vec<usize> = (0..variables.len())
        .filter(|&i| variables[i].causality == Causality::Output)
        .collect();
    // A sampled controller's or a plant's outputs do not depend on this instant's inputs
    // (no direct feedthrough): the empty list says so.
    let dependencies = |deps: &[usize]| -> String {
        deps.iter()
            .map(|&d| match fmi {
                Fmi::V2 => (d + 1).to_string(),
                Fmi::V3 => d.to_string(),
            })
            .collect::<Vec<_>>()
            .join(" ")
    };
    match fmi {
        Fmi::V2 => {
            let _ = writeln!(x, "    <Outputs>");
            for &o in &outputs {
                let _ = writeln!(x, r#"      <Unknown index="{}" dependencies=""/>"#, o + 1);
            }
            let _ = writeln!(x, "    </Outputs>");
            if !h.calculated.is_empty() {
                let _ = writeln!(x, "    <InitialUnknowns>");
                for (o, deps) in h.calculated {
                    let _ = writeln!(
                        x,
                        r#"      <Unknown index="{}" dependencies="{}"/>"#,
                        o + 1,
                        dependencies(deps)
                    );
                }
                let _ = writeln!(x, "    </InitialUnknowns>");
            }
        }
        Fmi::V3 => {
            for &o in &outputs {
                let _ = writeln!(x, r#"    <Output valueReference="{o}" dependencies=""/>"#);
            }
            for (o, deps) in h.calculated {
                let _ = writeln!(
                    x,
                    r#"    <InitialUnknown valueReference="{o}" dependencies="{}"/>"#,
                    dependencies(deps)
                );
            }
        }
    }
    let _ = writeln!(x, "  </ModelStructure>");
    let _ = writeln!(x, "</fmiModelDescription>");
    x
}

/// Text as an XML attribute value.
fn esc(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            c => out.push(c),
        }
    }
    out
}
