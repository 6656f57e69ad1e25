//! An FMU's `modelDescription.xml`, as far as a co-simulation plant needs it: the version, the
//! GUID, the co-simulation interface and the scalar variables. Pure: text in, values out.

use crate::FmuError;

/// What the model description says.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelDescription {
    pub fmi_version: String,
    /// FMI 3.0 (else 2.0).
    pub fmi3: bool,
    pub model_name: String,
    pub guid: String,
    /// The co-simulation interface, when the FMU has one.
    pub co_simulation: Option<CoSimulation>,
    pub variables: Vec<Variable>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct CoSimulation {
    /// The shared library's name, without its extension.
    pub model_identifier: String,
    pub can_handle_variable_communication_step_size: bool,
    pub can_be_instantiated_only_once_per_process: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Causality {
    Parameter,
    CalculatedParameter,
    Input,
    Output,
    Local,
    Independent,
}

/// A variable's type: the plant maps only reals (FMI 3.0's Float64).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    Real,
    Float32,
    /// An FMI 3.0 type the plant has no use for (binary, clock).
    Other,
    Integer,
    Boolean,
    String,
    Enumeration,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Variable {
    pub name: String,
    pub value_reference: u32,
    pub causality: Causality,
    pub kind: Kind,
    pub start: Option<f64>,
}

impl ModelDescription {
    pub fn variable(&self, name: &str) -> Option<&Variable> {
        self.variables.iter().find(|v| v.name == name)
    }
}

fn causality(s: &str) -> Option<Causality> {
    Some(match s {
        "parameter" => Causality::Parameter,
        "calculatedParameter" => Causality::CalculatedParameter,
        "input" => Causality::Input,
        "output" => Causality::Output,
        "local" => Causality::Local,
        "independent" => Causality::Independent,
        _ => return None,
    })
}

fn flag(node: roxmltree::Node<'_, '_>, name: &str) -> bool {
    node.attribute(name) == Some("true")
}

/// A variable from the element `v` holding its name, value reference and causality (local
/// when none is given, as both versions default), of type `kind`, its start on `typed`.
fn variable(
    v: roxmltree::Node<'_, '_>,
    kind: Kind,
    typed: roxmltree::Node<'_, '_>,
) -> Result<Variable, FmuError> {
    let bad = |reason: String| FmuError::Description { reason };
    let name = v.attribute("name").unwrap_or("").to_owned();
    let value_reference = v
        .attribute("valueReference")
        .and_then(|r| r.parse().ok())
        .ok_or_else(|| bad(format!("variable '{name}' has no valid valueReference")))?;
    let causality = causality(v.attribute("causality").unwrap_or("local"))
        .ok_or_else(|| bad(format!("variable '{name}' has an unknown causality")))?;
    let start = typed.attribute("start").and_then(|s| s.parse().ok());
    Ok(Variable {
        name,
        value_reference,
        causality,
        kind,
        start,
    })
}

/// Parse an FMI 2.0 or 3.0 model description.
pub fn parse(xml: &str) -> Result<ModelDescription, FmuError> {
    let bad = |reason: String| FmuError::Description { reason };
    let doc = roxmltree::Document::parse(xml).map_err(|e| bad(e.to_string()))?;
    let root = doc.root_element();
    if root.tag_name().name() != "fmiModelDescription" {
        return Err(bad(format!(
            "the root element is <{}>, not <fmiModelDescription>",
            root.tag_name().name()
        )));
    }
    let fmi_version = root.attribute("fmiVersion").unwrap_or("").to_owned();
    let fmi3 = match fmi_version.split('.').next() {
        Some("2") => false,
        Some("3") => true,
        _ => return Err(FmuError::Version { found: fmi_version }),
    };
    let co_simulation = root
        .children()
        .find(|n| n.has_tag_name("CoSimulation"))
        .map(|n| {
            Ok::<_, FmuError>(CoSimulation {
                model_identifier: n
                    .attribute("modelIdentifier")
                    .ok_or_else(|| bad("<CoSimulation> has no modelIdentifier".into()))?
                    .to_owned(),
                can_handle_variable_communication_step_size: flag(
                    n,
                    "canHandleVariableCommunicationStepSize",
                ),
                can_be_instantiated_only_once_per_process: flag(
                    n,
                    "canBeInstantiatedOnlyOncePerProcess",
                ),
            })
        })
        .transpose()?;
    let mut variables = vec![];
    if let Some(list) = root.children().find(|n| n.has_tag_name("ModelVariables")) {
        for v in list.children().filter(|n| n.is_element()) {
            if fmi3 {
                // FMI 3.0: each variable an element named by its type, the start on it.
                let kind = match v.tag_name().name() {
                    "Float64" => Kind::Real,
                    "Float32" => Kind::Float32,
                    t if t.starts_with("Int") || t.starts_with("UInt") => Kind::Integer,
                    "Boolean" => Kind::Boolean,
                    "String" => Kind::String,
                    "Enumeration" => Kind::Enumeration,
                    _ => Kind::Other,
                };
                variables.push(variable(v, kind, v)?);
            } else if v.has_tag_name("ScalarVariable") {
                // FMI 2.0: a ScalarVariable around one type element, the start on that.
                let name = v.attribute("name").unwrap_or("");
                let Some(typed) = v.children().find(|n| n.is_element()) else {
                    return Err(bad(format!("variable '{name}' has no type element")));
                };
                let kind = match typed.tag_name().name() {
                    "Real" => Kind::Real,
                    "Integer" => Kind::Integer,
                    "Boolean" => Kind::Boolean,
                    "String" => Kind::String,
                    "Enumeration" => Kind::Enumeration,
                    other => return Err(bad(format!("variable '{name}' has type <{other}>"))),
                };
                variables.push(variable(v, kind, typed)?);
            }
        }
    }
    Ok(ModelDescription {
        fmi_version,
        model_name: root.attribute("modelName").unwrap_or("").to_owned(),
        // FMI 3.0 calls it the instantiation token.
        guid: root
            .attribute(if fmi3 { "instantiationToken" } else { "guid" })
            .unwrap_or("")
            .to_owned(),
        fmi3,
        co_simulation,
        variables,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const SERVO: &str = r#"<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="Servo" guid="{1234}">
  <CoSimulation modelIdentifier="Servo" canHandleVariableCommunicationStepSize="true"/>
  <ModelVariables>
    <ScalarVariable name="time" valueReference="0" causality="independent"><Real/></ScalarVariable>
    <ScalarVariable name="u1" valueReference="1" causality="input"><Real start="0.0"/></ScalarVariable>
    <ScalarVariable name="theta1" valueReference="2" causality="output"><Real/></ScalarVariable>
    <ScalarVariable name="km" valueReference="3" causality="parameter" variability="tunable"><Real start="1.53"/></ScalarVariable>
    <ScalarVariable name="n" valueReference="4"><Integer start="2"/></ScalarVariable>
  </ModelVariables>
</fmiModelDescription>"#;

    #[test]
    fn a_co_simulation_description_reads_as_written() {
        let d = parse(SERVO).unwrap();
        assert_eq!((d.fmi_version.as_str(), d.guid.as_str()), ("2.0", "{1234}"));
        let cs = d.co_simulation.as_ref().unwrap();
        assert_eq!(cs.model_identifier, "Servo");
        assert!(cs.can_handle_variable_communication_step_size);
        assert!(!cs.can_be_instantiated_only_once_per_process);
        let km = d.variable("km").unwrap();
        assert_eq!(
            (km.value_reference, km.causality, km.kind, km.start),
            (3, Causality::Parameter, Kind::Real, Some(1.53))
        );
        assert_eq!(d.variable("n").unwrap().causality, Causality::Local);
        assert_eq!(d.variable("u1").unwrap().causality, Causality::Input);
    }

    #[test]
    fn an_fmi_3_description_reads_its_typed_variables() {
        let d = parse(
            r#"<fmiModelDescription fmiVersion="3.0" modelName="S" instantiationToken="{t}">
  <CoSimulation modelIdentifier="S"/>
  <ModelVariables>
    <Float64 name="u1" valueReference="3" causality="input" start="0"/>
    <Float64 name="km" valueReference="1" causality="parameter" variability="tunable" start="1.53"/>
    <Int32 name="n" valueReference="9" causality="output"/>
  </ModelVariables>
</fmiModelDescription>"#,
        )
        .unwrap();
        assert!(d.fmi3);
        assert_eq!(d.guid, "{t}");
        let km = d.variable("km").unwrap();
        assert_eq!(
            (km.value_reference, km.kind, km.start),
            (1, Kind::Real, Some(1.53))
        );
        assert_eq!(d.variable("n").unwrap().kind, Kind::Integer);
        assert_eq!(d.variable("u1").unwrap().causality, Causality::Input);
    }

    #[test]
    fn other_versions_and_damage_are_one_line_each() {
        let v1 = SERVO.replace("fmiVersion=\"2.0\"", "fmiVersion=\"1.0\"");
        assert!(matches!(parse(&v1), Err(FmuError::Version { found }) if found == "1.0"));
        let e = parse("<fmiModelDescription fmiVersion=\"2.0\"><ModelVariables><ScalarVariable name=\"x\"><Real/></ScalarVariable></ModelVariables></fmiModelDescription>").unwrap_err();
        assert!(
            e.to_string()
                .contains("variable 'x' has no valid valueReference"),
            "{e}"
        );
        let e = parse("<fmiModelDescription fmiVersion=\"2.0\"><ModelVariables><ScalarVariable name=\"y\" valueReference=\"1\"/></ModelVariables></fmiModelDescription>").unwrap_err();
        assert!(
            e.to_string().contains("variable 'y' has no type element"),
            "{e}"
        );
        assert!(parse("not xml").is_err());
    }
}
