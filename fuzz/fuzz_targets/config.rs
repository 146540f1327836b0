//! The daemon config parser (src/config.rs, included by path: the binary crate has no
//! library): any text either loads or is refused with an error, never a panic.
#![no_main]
#![allow(dead_code)]

#[path = "../../src/config.rs"]
mod config;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(c) = config::DaemonConfig::parse(text, std::path::Path::new("fuzz.toml")) {
        // A config that loads also builds its mission.
        let _ = cmufc_core::law::LawContext::new(&c.mission());
    }
});
