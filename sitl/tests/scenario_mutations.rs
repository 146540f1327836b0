//! A bounded, fixed-seed mutation run of the scenario parser (the cargo-fuzz target
//! `scenario` runs the same without a bound; docs/security.md): every mutated copy of the
//! shipped scenarios either loads (and resolves or is refused) or is refused, never panics.

use cmufc_core::mission::Controller;
use cmufc_sitl::scenario::Scenario;
use std::path::Path;

/// A fixed-seed xorshift64*.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
}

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
    for _ in 0..1 + rng.next() % 4 {
        let at = (rng.next() as usize) % b.len().max(1);
        match rng.next() % 4 {
            0 => {
                b.truncate(at);
            }
            1 => {
                let t = TOKENS[(rng.next() as usize) % TOKENS.len()];
                b.splice(at..at, t.bytes());
            }
            2 => {
                // Replace a number-looking run with a token.
                let end = (at..b.len())
                    .find(|&i| !b[i].is_ascii_digit() && b[i] != b'.')
                    .unwrap_or(b.len());
                let t = TOKENS[(rng.next() as usize) % TOKENS.len()];
                b.splice(at..end, t.bytes());
            }
            _ => {
                if at < b.len() {
                    b[at] ^= 1 << (rng.next() % 7);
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
    let mut rng = Rng(0x5eed_0005_ce4a_4105);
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
