//! A scenario's motion on arbitrary text, as the controller's `--scenario FILE.toml` reads
//! it: the TOML (`MotionFile::parse`) and, when it names one, its waypoint CSV (the input's
//! part after the first NUL byte). Ok or Err, never a panic; a motion that resolves is a
//! valid trajectory, and one the controller's checks accept has finite references.
#![no_main]

use controller::scenario::MotionFile;
use controller::ControllerConfig;
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let (toml_part, csv_part) = match data.iter().position(|&b| b == 0) {
        Some(i) => (&data[..i], &data[i + 1..]),
        None => (data, &[][..]),
    };
    let (Ok(text), Ok(csv)) = (
        std::str::from_utf8(toml_part),
        std::str::from_utf8(csv_part),
    ) else {
        return;
    };
    let path = Path::new("scenarios/fuzz.toml");
    let Ok(file) = MotionFile::parse(text, path) else {
        return;
    };
    let Ok(motion) = file.resolve_with(path, |_| Ok(csv.to_owned())) else {
        return;
    };
    motion
        .trajectory
        .validate()
        .expect("a resolved motion's trajectory is valid");
    // The controller's own checks of a run of it (shortened: the guard walks every cycle).
    let cfg = ControllerConfig {
        trajectory: motion.trajectory,
        start_in: motion.start_in,
        duration_s: motion.duration_s.min(0.05),
        ..ControllerConfig::default()
    };
    if cfg.validate().is_err() || cfg.check_motion().is_err() {
        return;
    }
    for k in 0..=cfg.cycles() {
        let t = k as f64 * cfg.period_s();
        for (j, p) in cfg.trajectory.position(t).iter().enumerate() {
            assert!(p.v.is_finite(), "position {j} at {t} s is {}", p.v);
        }
    }
});
