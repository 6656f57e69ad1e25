//! The motion part of a scenario: the paper's cases by name, or a TOML file.

use crate::error::ConfigError;
use crate::trajectory::Trajectory;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// What the controller needs of a scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Motion {
    pub name: String,
    pub trajectory: Trajectory,
    pub duration_s: f64,
    /// End-effector position at power-up (encoders read zero there), inches.
    pub start_in: [f64; 2],
}

/// The TOML shape of a motion file: the path given inline or as a waypoint CSV beside it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotionFile {
    pub name: Option<String>,
    pub trajectory: Option<Trajectory>,
    /// CSV of `t_s,x_in,y_in` rows, relative to the file.
    pub waypoints_csv: Option<String>,
    pub duration_s: Option<f64>,
    pub start_in: Option<[f64; 2]>,
}

/// The paper's case names (case 3 is case 2's path; its pulse belongs to the plant).
pub fn builtin(name: &str) -> Option<Motion> {
    let (trajectory, name) = match name {
        "case1" => (Trajectory::PaperCase1, "case1"),
        "case2" => (Trajectory::PaperCase2, "case2"),
        "case3" => (Trajectory::PaperCase2, "case3"),
        _ => return None,
    };
    Some(Motion {
        name: name.into(),
        trajectory,
        duration_s: 10.0,
        start_in: [5.0, 5.0],
    })
}

impl MotionFile {
    /// The motion file `text`, read from `path` (named in the error).
    pub fn parse(text: &str, path: &Path) -> Result<Self, ConfigError> {
        toml::from_str(text).map_err(|e| ConfigError::BadScenario {
            path: path.to_owned(),
            reason: e.message().to_owned(),
        })
    }

    /// Resolve against the file's directory (for the CSV) into a motion.
    pub fn resolve(self, file: &Path) -> Result<Motion, ConfigError> {
        self.resolve_with(file, |path| {
            std::fs::read_to_string(path).map_err(|e| ConfigError::Read {
                what: "waypoints",
                path: path.to_owned(),
                reason: e.to_string(),
            })
        })
    }

    /// [`Self::resolve`] with the waypoint CSV's text from `read_csv` (given its path beside
    /// the file): no file system, for tests and the fuzzer.
    pub fn resolve_with(
        self,
        file: &Path,
        read_csv: impl FnOnce(&Path) -> Result<String, ConfigError>,
    ) -> Result<Motion, ConfigError> {
        let stem = file
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "scenario".into());
        let trajectory = match (self.trajectory, self.waypoints_csv) {
            (Some(t), None) => t,
            (None, Some(csv)) => {
                let path = file.parent().unwrap_or(Path::new(".")).join(&csv);
                let text = read_csv(&path)?;
                Trajectory::waypoints_from_csv(&text).map_err(|e| ConfigError::InFile {
                    path,
                    source: Box::new(e),
                })?
            }
            (Some(_), Some(_)) => {
                return Err(ConfigError::Path(
                    "give either [trajectory] or waypoints_csv, not both".into(),
                ))
            }
            (None, None) => {
                return Err(ConfigError::Path(
                    "no motion: give a [trajectory] table or waypoints_csv".into(),
                ))
            }
        };
        trajectory.validate()?;
        let duration_s = self.duration_s.or(trajectory.end_s()).unwrap_or(10.0);
        Ok(Motion {
            name: self.name.unwrap_or(stem),
            trajectory,
            duration_s,
            start_in: self.start_in.unwrap_or([5.0, 5.0]),
        })
    }
}

/// A built-in name, or a TOML file.
pub fn load(name_or_file: &str) -> Result<Motion, ConfigError> {
    if let Some(m) = builtin(name_or_file) {
        return Ok(m);
    }
    let path = Path::new(name_or_file);
    let a_file = path.extension().is_some_and(|e| e == "toml") || path.components().count() > 1;
    if !path.exists() && a_file {
        return Err(ConfigError::Read {
            what: "scenario",
            path: path.to_owned(),
            reason: "no such file".into(),
        });
    }
    if !path.exists() {
        return Err(ConfigError::Unknown {
            what: "scenario",
            value: name_or_file.to_owned(),
            expected: "case1, case2, case3 or a TOML file".into(),
        });
    }
    let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Read {
        what: "scenario",
        path: path.to_owned(),
        reason: e.to_string(),
    })?;
    MotionFile::parse(&text, path)?.resolve(path)
}
