//! The controller's configuration on arbitrary text: as its `--config FILE.toml` reads it
//! (first byte even) or as `hil resim` reads it back from a log's JSON
//! (`ControllerConfig::from_logged_json`, first byte odd). Ok or Err, never a panic; a
//! configuration that validates reads back from the TOML it prints (`controller --print-config`).
#![no_main]

use controller::ControllerConfig;
use libfuzzer_sys::fuzz_target;
use pantograph_fuzz::text;

fuzz_target!(|data: &[u8]| {
    let Some((&kind, rest)) = data.split_first() else {
        return;
    };
    let Some(text) = text(rest) else { return };
    let parsed = if kind % 2 == 0 {
        toml::from_str::<ControllerConfig>(text).ok()
    } else {
        ControllerConfig::from_logged_json(text).ok()
    };
    let Some(cfg) = parsed else { return };
    if cfg.validate().is_err() {
        return;
    }
    let written = toml::to_string(&cfg).expect("a configuration serialises");
    let back: ControllerConfig = toml::from_str(&written).expect("its own TOML parses");
    assert_eq!(back, cfg, "{written}");
});
