//! The `--daq` argument of the controller, the emulator and `hil run`: `native` (the default),
//! `canopen` (the stock plant's device map) or `canopen:MAP.toml`.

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
}

/// A `--daq` value that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SelectionError {
    #[error("--daq {0}: expected native, canopen or canopen:MAP.toml")]
    Unknown(String),
    #[error("--daq canopen:{}: cannot read the device map: {reason}", path.display())]
    Read { path: PathBuf, reason: String },
    #[error("--daq canopen:{}: {source}", path.display())]
    Map { path: PathBuf, source: MapError },
}

impl DaqSelection {
    pub fn parse(arg: &str) -> Result<Self, SelectionError> {
        match arg.split_once(':') {
            None if arg == "native" => Ok(Self::Native),
            None if arg == "canopen" => Ok(Self::Canopen {
                map: DeviceMap::default(),
                path: None,
            }),
            Some(("canopen", file)) if !file.is_empty() => {
                let path = PathBuf::from(file);
                let text = std::fs::read_to_string(&path).map_err(|e| SelectionError::Read {
                    path: path.clone(),
                    reason: e.to_string(),
                })?;
                let map = DeviceMap::from_toml(&text).map_err(|source| SelectionError::Map {
                    path: path.clone(),
                    source,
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
        for bad in ["canopen:", "can", "native:x.toml"] {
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
