//! The committed Foxglove layout (docs/foxglove/pantograph-layout.json) against the schemas:
//! every message path in it names a topic the logs have and a field of that topic's schema,
//! so renaming a field or a topic breaks this test, not the layout a user opens.

use hil_schema::{FILE_DESCRIPTOR_SET, TOPIC_SCHEMAS};
use prost::Message;
use prost_types::field_descriptor_proto::{Label, Type};
use prost_types::{DescriptorProto, FileDescriptorSet};
use serde_json::Value;

fn layout() -> Value {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../docs/foxglove/pantograph-layout.json");
    serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap()
}

/// The message of schema `full_name` in the descriptor set every log stores.
fn message(full_name: &str) -> DescriptorProto {
    let set = FileDescriptorSet::decode(FILE_DESCRIPTOR_SET).unwrap();
    set.file
        .into_iter()
        .find_map(|f| {
            let name = full_name
                .strip_prefix(&format!("{}.", f.package()))?
                .to_owned();
            f.message_type.into_iter().find(|m| m.name() == name)
        })
        .unwrap_or_else(|| panic!("{full_name} is not in the stored descriptor set"))
}

/// A message path of the layout: `/topic.field` or `/topic.field[i]` (Foxglove's syntax for
/// the subset the layout uses), or a bare `/topic`.
#[derive(Debug)]
struct MessagePath {
    topic: String,
    field: Option<(String, Option<usize>)>,
}

fn parse(path: &str) -> MessagePath {
    let (topic, field) = match path.split_once('.') {
        None => (path, None),
        Some((topic, rest)) => {
            let field = match rest.split_once('[') {
                None => (rest.to_owned(), None),
                Some((name, index)) => {
                    let index = index
                        .strip_suffix(']')
                        .and_then(|i| i.parse().ok())
                        .unwrap_or_else(|| panic!("{path}: not a [i] index"));
                    (name.to_owned(), Some(index))
                }
            };
            assert!(
                field
                    .0
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_'),
                "{path}: one field deep at most"
            );
            (topic, Some(field))
        }
    };
    MessagePath {
        topic: topic.to_owned(),
        field,
    }
}

/// Every message path of a panel configuration (plot series and x axes, state transitions,
/// topic paths), and whether the panel needs it numeric (a Plot's).
fn message_paths(id: &str, config: &Value, out: &mut Vec<(bool, String)>) {
    let numeric = id.starts_with("Plot!");
    for series in config["paths"].as_array().into_iter().flatten() {
        out.push((numeric, series["value"].as_str().unwrap().to_owned()));
    }
    if let Some(x) = config["xAxisPath"]["value"].as_str() {
        out.push((numeric, x.to_owned()));
    }
    if let Some(t) = config["topicPath"].as_str() {
        out.push((false, t.to_owned()));
    }
}

/// The panel IDs of a mosaic layout tree.
fn panels(node: &Value, out: &mut Vec<String>) {
    match node {
        Value::String(id) => out.push(id.clone()),
        Value::Object(split) => {
            assert!(matches!(
                split["direction"].as_str(),
                Some("row" | "column")
            ));
            panels(&split["first"], out);
            panels(&split["second"], out);
        }
        other => panic!("not a mosaic node: {other}"),
    }
}

#[test]
fn every_message_path_of_the_layout_names_a_logged_field() {
    let layout = layout();
    let configs = layout["configById"].as_object().unwrap();
    let mut shown = vec![];
    panels(&layout["layout"], &mut shown);
    shown.sort();
    let mut configured: Vec<String> = configs.keys().cloned().collect();
    configured.sort();
    assert_eq!(
        shown, configured,
        "every panel laid out has a configuration, and back"
    );

    let mut paths = vec![];
    for (id, config) in configs {
        message_paths(id, config, &mut paths);
    }
    assert!(paths.len() >= 20, "{paths:?}");
    for (numeric, path) in &paths {
        let p = parse(path);
        let schema = TOPIC_SCHEMAS
            .iter()
            .find(|(t, _)| *t == p.topic)
            .unwrap_or_else(|| panic!("{path}: {} is not a topic of the logs", p.topic))
            .1;
        let Some((name, index)) = &p.field else {
            assert!(!numeric, "{path}: a plot needs a field");
            continue;
        };
        let m = message(schema);
        let f = m
            .field
            .iter()
            .find(|f| f.name() == name)
            .unwrap_or_else(|| panic!("{path}: {schema} has no field {name}"));
        let repeated = f.label() == Label::Repeated;
        match index {
            // Per-joint arrays hold joint 1 then joint 2.
            Some(i) => assert!(repeated && *i < 2, "{path}: index of a per-joint array"),
            None => assert!(!repeated, "{path}: an array plotted without an index"),
        }
        if *numeric {
            assert!(
                matches!(
                    f.r#type(),
                    Type::Double | Type::Uint64 | Type::Sint32 | Type::Uint32 | Type::Bool
                ),
                "{path}: {:?} cannot be plotted",
                f.r#type()
            );
        }
    }
}

#[test]
fn the_layout_shows_the_papers_figures() {
    let layout = layout();
    let mut all = vec![];
    for (id, config) in layout["configById"].as_object().unwrap() {
        message_paths(id, config, &mut all);
    }
    let has = |p: &str| all.iter().any(|(_, q)| q == p);
    for joint in 0..2 {
        for field in ["xy_desired_m", "xy_measured_m", "e", "u", "s"] {
            let p = format!("/controller/cycle.{field}[{joint}]");
            assert!(has(&p), "{p} is not shown");
        }
    }
    for counter in ["frames_sent", "frames_received", "feedback_missing"] {
        assert!(has(&format!("/controller/cycle.{counter}")), "{counter}");
    }
}
