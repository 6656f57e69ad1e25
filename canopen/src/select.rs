//! The `--daq` argument of the controller, the emulator and `hil run`: `native` (the default),
//! `canopen` (the stock plant's device map) or `canopen:MAP.toml`, `cia402` (two servo
//! drives) or `cia402:MAP.toml`.

use crate::drives::{DriveMap, DriveMapError};
use crate::map::{DeviceMap, MapError};
use std::path::PathBuf;

/// Which DAQ profile a process speaks.
#[derive(Debug, Clone, PartialEq)]
pub enum DaqSelection {
    Native,
    /// The device map, and the file it came from (none: the defaults).
    Canopen {
        map: DeviceMap,
        path: Option<PathBuf>,
    },
    /// CiA 402 servo drives: the drive map, and its file.
    Cia402 {
        map: DriveMap,
        path: Option<PathBuf>,
    },
}

/// A `--daq` value that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SelectionError {
    #[error("--daq {0}: expected native, canopen, canopen:MAP.toml, cia402 or cia402:MAP.toml")]
    Unknown(String),
    #[error("--daq {profile}:{}: cannot read the map: {reason}", path.display())]
    Read {
        profile: &'static str,
        path: PathBuf,
        reason: String,
    },
    // Named `problem`, not `source`: the message already holds it, and a chain printed in
    // full would say it twice.
    #[error("--daq canopen:{}: {problem}", path.display())]
    Map { path: PathBuf, problem: MapError },
    #[error("--daq cia402:{}: {problem}", path.display())]
    DriveMap {
        path: PathBuf,
        problem: DriveMapError,
    },
}

impl DaqSelection {
    pub fn parse(arg: &str) -> Result<Self, SelectionError> {
        let read = |profile, path: &PathBuf| {
            std::fs::read_to_string(path).map_err(|e| SelectionError::Read {
                profile,
                path: path.clone(),
                reason: e.to_string(),
            })
        };
        match arg.split_once(':') {
            None if arg == "native" => Ok(Self::Native),
            None if arg == "canopen" => Ok(Self::Canopen {
                map: DeviceMap::default(),
                path: None,
            }),
            None if arg == "cia402" => Ok(Self::Cia402 {
                map: DriveMap::default(),
                path: None,
            }),
            Some(("cia402", file)) if !file.is_empty() => {
                let path = PathBuf::from(file);
                let map = DriveMap::from_toml(&read("cia402", &path)?).map_err(|problem| {
                    SelectionError::DriveMap {
                        path: path.clone(),
                        problem,
                    }
                })?;
                Ok(Self::Cia402 {
                    map,
                    path: Some(path),
                })
            }
            Some(("canopen", file)) if !file.is_empty() => {
                let path = PathBuf::from(file);
                let text = read("canopen", &path)?;
                let map = DeviceMap::from_toml(&text).map_err(|problem| SelectionError::Map {
                    path: path.clone(),
                    problem,
                })?;
                Ok(Self::Canopen {
                    map,
                    path: Some(path),
                })
            }
            _ => Err(SelectionError::Unknown(arg.into())),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_three_spellings_and_the_bad_ones() {
        assert_eq!(DaqSelection::parse("native"), Ok(DaqSelection::Native));
        assert!(matches!(
            DaqSelection::parse("canopen"),
            Ok(DaqSelection::Canopen { path: None, map }) if map == DeviceMap::default()
        ));
        assert!(matches!(
            DaqSelection::parse("cia402"),
            Ok(DaqSelection::Cia402 { path: None, map }) if map == DriveMap::default()
        ));
        for bad in ["canopen:", "can", "native:x.toml", "cia402:"] {
            assert_eq!(
                DaqSelection::parse(bad),
                Err(SelectionError::Unknown(bad.into()))
            );
        }
        let err = DaqSelection::parse("canopen:no/such/map.toml").unwrap_err();
        assert!(err
            .to_string()
            .starts_with("--daq canopen:no/such/map.toml: cannot read"));
    }
}
