//! The controller library's errors, each carrying the values that were wrong.

use crate::kinematics::KinematicsError;
use std::path::PathBuf;
use thiserror::Error;

/// A configuration, scenario or gain that cannot be used.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ConfigError {
    /// A number outside its range: `{name} must be {expected}, got {value}{unit}`.
    #[error("{name} must be {expected}, got {value}{unit}")]
    OutOfRange {
        name: String,
        value: f64,
        expected: String,
        unit: &'static str,
    },
    /// A name that is not one of the known ones.
    #[error("unknown {what} '{value}': expected {expected}")]
    Unknown {
        what: &'static str,
        value: String,
        /// The known names, "a, b or c".
        expected: String,
    },
    #[error("soft limits must bracket the start pose, got ({lo}, {hi})")]
    SoftLimits { lo: f64, hi: f64 },
    #[error("start pose: {0}")]
    StartPose(KinematicsError),
    /// A path that cannot be built (too few points, times that do not increase, ...).
    #[error("{0}")]
    Path(String),
    #[error("waypoint line {line}: expected t_s,x_in,y_in, got '{text}'")]
    WaypointLine { line: usize, text: String },
    #[error("cannot read {what} {}: {reason}", path.display())]
    Read {
        what: &'static str,
        path: PathBuf,
        reason: String,
    },
    #[error("bad scenario {}: {reason}", path.display())]
    BadScenario { path: PathBuf, reason: String },
    /// An excitation program that is invalid, or would leave the limits.
    #[error("excitation on axis {axis} ({kind}): {detail}")]
    Excitation {
        axis: usize,
        kind: &'static str,
        detail: String,
    },
    #[error("{}: {source}", path.display())]
    InFile {
        path: PathBuf,
        #[source]
        source: Box<ConfigError>,
    },
}

impl ConfigError {
    /// `name` must be `expected`, got `value` (no unit).
    pub fn range(name: impl Into<String>, value: f64, expected: impl Into<String>) -> Self {
        Self::OutOfRange {
            name: name.into(),
            value,
            expected: expected.into(),
            unit: "",
        }
    }
}
