//! The plant's device map (`canopen::DeviceMap::from_toml`) on arbitrary text: Ok or Err,
//! never a panic; a map that is accepted builds everything built from it (the emulator's
//! devices and EDS files, the controller's CANopen master) and reads back from its own TOML.
#![no_main]

use canopen::DeviceMap;
use libfuzzer_sys::fuzz_target;
use pantograph_fuzz::text;

fuzz_target!(|data: &[u8]| {
    let Some(text) = text(data) else { return };
    let Ok(map) = DeviceMap::from_toml(text) else {
        return;
    };
    let written = toml::to_string(&map).expect("a map serialises");
    assert_eq!(DeviceMap::from_toml(&written), Ok(map.clone()), "{written}");
    assert_eq!(map.master_receive_ids().len(), 11);
    for volts in [-1e9, -1.0, 0.0, 0.5, 1e9] {
        map.quantise(volts);
    }
    plant_emulator::canopen::io_module_eds(&map);
    plant_emulator::canopen::encoder_eds(&map);
    plant_emulator::canopen::CanopenWire::new(&map);
    controller::canopen::CanopenProfile::new(map, 1_000_000);
});
