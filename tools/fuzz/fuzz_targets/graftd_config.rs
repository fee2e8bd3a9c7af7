//! graftd.toml on arbitrary text: the parser and every range check. A config that passes
//! survives a round trip (written out and read back, it is the same config), its limits and
//! inline calibration are checked like the daemon's, and nothing panics. A `kitti_file` is
//! never opened here: the fuzzer must not read paths it makes up (the bounded read has its
//! own test in graft-schemas).
#![no_main]

use graftd::daemon::config::{CalibrationSource, GraftdConfig};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let Ok(config) = GraftdConfig::from_toml(text) else { return };
    let written = toml::to_string(&config).expect("a checked config serialises");
    let again = GraftdConfig::from_toml(&written).expect("a written config reads back");
    assert_eq!(again, config, "round trip of\n{written}");
    let _ = config.limits.limits();
    if let Some(inline) = config.calibration.inline.clone() {
        let _ = CalibrationSource { kitti_file: None, inline: Some(inline) }.load();
    }
});
