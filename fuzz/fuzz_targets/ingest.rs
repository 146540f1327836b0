//! Bytes -> decoded frames -> signature check -> `Agent::accept_peer`/`accept_fc` ->
//! the law's tick (`cmufc_core::ingest::exercise`).
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    cmufc_core::ingest::exercise(data);
});
