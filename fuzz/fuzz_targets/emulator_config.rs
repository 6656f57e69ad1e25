//! The plant emulator's configuration on arbitrary text, as its `--config` reads it
//! (`EmulatorConfig::from_file_text`: the emulator's own file or a plant profile with a
//! `[plant]` table): Ok or Err, never a panic; a configuration that validates builds the
//! emulator, and one that does not is refused by it; what parses reads back from its TOML.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pantograph_fuzz::text;
use plant_emulator::config::EmulatorConfig;
use plant_emulator::node::EmulatorNode;

fuzz_target!(|data: &[u8]| {
    let Some(text) = text(data) else { return };
    let Ok(cfg) = EmulatorConfig::from_file_text(text) else {
        return;
    };
    let valid = cfg.validate();
    assert_eq!(
        EmulatorNode::new(cfg.clone()).err(),
        valid.clone().err(),
        "the emulator builds what validates, only that"
    );
    if valid.is_ok() {
        let written = toml::to_string(&cfg).expect("a configuration serialises");
        assert_eq!(EmulatorConfig::from_toml(&written), Ok(cfg), "{written}");
    }
});
