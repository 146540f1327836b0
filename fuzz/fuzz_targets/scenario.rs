//! The scenario parser (sitl/src/scenario.rs): any text either loads or is refused with an
//! error, never a panic or a hang; a loaded scenario resolves (or is refused) likewise.
#![no_main]
use std::path::Path;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let path = Path::new("fuzz.toml");
    if let Ok(sc) = cmufc_sitl::scenario::Scenario::parse(text, path) {
        let _ = sc.resolve(sc.seed, cmufc_core::mission::Controller::Cmufc, path);
    }
});
