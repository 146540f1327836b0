//! A bounded, fixed-seed mutation run of the scenario parser (the cargo-fuzz target
//! `scenario` runs the same without a bound; docs/security.md): every mutated copy of the
//! shipped scenarios either loads (and resolves or is refused) or is refused, never panics.

use cmufc_core::mission::Controller;
use cmufc_sitl::scenario::Scenario;
use rand::{Rng as _, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::Path;

/// A fixed-seed ChaCha8 stream: the run is the same every time.
type Rng = ChaCha8Rng;

/// Byte and token mutations that keep much of the TOML intact.
fn mutate(rng: &mut Rng, text: &str) -> String {
    const TOKENS: [&str; 12] = [
        "0",
        "-1",
        "1e308",
        "nan",
        "inf",
        "-inf",
        "[]",
        "\"\"",
        "[[obstacles]]",
        "255",
        "18446744073709551615",
        "=",
    ];
    let mut b = text.as_bytes().to_vec();
    for _ in 0..1 + rng.next_u64() % 4 {
        let at = (rng.next_u64() as usize) % b.len().max(1);
        match rng.next_u64() % 4 {
            0 => {
                b.truncate(at);
            }
            1 => {
                let t = TOKENS[(rng.next_u64() as usize) % TOKENS.len()];
                b.splice(at..at, t.bytes());
            }
            2 => {
                // Replace a number-looking run with a token.
                let end = (at..b.len())
                    .find(|&i| !b[i].is_ascii_digit() && b[i] != b'.')
                    .unwrap_or(b.len());
                let t = TOKENS[(rng.next_u64() as usize) % TOKENS.len()];
                b.splice(at..end, t.bytes());
            }
            _ => {
                if at < b.len() {
                    b[at] ^= 1 << (rng.next_u64() % 7);
                }
            }
        }
    }
    String::from_utf8_lossy(&b).into_owned()
}

#[test]
fn mutated_scenarios_load_or_are_refused_never_panic() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/scenarios");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    files.sort();
    assert!(!files.is_empty());
    let mut rng = Rng::seed_from_u64(0x5eed_0005_ce4a_4105);
    let (mut loaded, mut resolved) = (0, 0);
    for i in 0..600 {
        let text = std::fs::read_to_string(&files[i % files.len()]).unwrap();
        let m = mutate(&mut rng, &text);
        let p = Path::new("mutated.toml");
        if let Ok(sc) = Scenario::parse(&m, p) {
            loaded += 1;
            // Resolving is the slow part: only some of them.
            if i % 10 == 0 && sc.resolve(sc.seed, Controller::Cmufc, p).is_ok() {
                resolved += 1;
            }
        }
    }
    assert!(
        loaded > 50 && resolved > 0,
        "{loaded} loaded, {resolved} resolved"
    );
}
