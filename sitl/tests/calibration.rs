//! The fitted vehicle models against the real autopilots' recordings
//! (`sitl/tests/data/calibration/`): each recording's setpoint sequence, replayed through
//! the model, gives a horizontal velocity within 0.4 m/s RMS of the recorded one over the
//! whole sequence, and every step's time to 90% within 20% of the recorded time, except
//! the steps in [`MISFITS`]: what a time-invariant model of this form cannot reproduce, each
//! still held to a bound so that a worse model fails.

use cmufc_sitl::calibration::Recording;
use cmufc_sitl::dynamics::{Model, ModelKind};

fn load(name: &str) -> Recording {
    Recording::bundled(name).unwrap_or_else(|e| panic!("{e}"))
}

/// A step the model's form cannot reproduce within 20%.
struct Misfit {
    file: &'static str,
    from: [f64; 2],
    to: [f64; 2],
    /// Largest |t90 model / t90 recorded − 1| allowed.
    bound: f64,
    /// What the recording does that the model cannot.
    why: &'static str,
}

/// The known misfits (docs/algorithm.md §3.20).
const MISFITS: [Misfit; 4] = [
    Misfit {
        file: "arducopter-4.7-velocity-steps.csv",
        from: [0.0, 0.0],
        to: [0.0, -5.0],
        bound: 0.4,
        why: "ArduCopter waits 1.5 s before it moves west (0.3 to 0.4 s on every other step)",
    },
    Misfit {
        file: "px4-1.16-sih-velocity-steps.csv",
        from: [10.0, 0.0],
        to: [0.0, 0.0],
        bound: 0.25,
        why: "PX4 brakes faster than it speeds up (t90 6.6 s from 10 m/s to 0, 10.1 s from 0 to 10); \
         a linear model splits the difference",
    },
    Misfit {
        file: "px4-1.16-sih-velocity-steps.csv",
        from: [0.0, -5.0],
        to: [0.0, 0.0],
        bound: 0.25,
        why: "the same asymmetry: from 5 m/s west to 0 in 6.1 s",
    },
    Misfit {
        file: "px4-1.16-sih-velocity-steps.csv",
        from: [0.0, 0.0],
        to: [3.0, 3.0],
        bound: 0.35,
        why: "PX4's slow tail is shorter after the small diagonal step (7.0 s) than after 0 to 5 m/s \
         west (9.2 s); linear modes cannot have both",
    },
];

fn check_fit(file: &str, kind: ModelKind) {
    let r = load(file);
    let model = Model::of(kind, 0.3, 30.0);
    let v = r.replay(&model);
    let rms = r.rms_error(&v);
    eprintln!("{file}: RMS {rms:.3} m/s");
    assert!(rms <= 0.4, "{file}: RMS velocity error {rms:.3} m/s > 0.4");
    let meas = r.measured();
    let steps = r.steps();
    assert_eq!(steps.len(), 7, "{file}: the README's seven steps");
    for s in steps {
        let want = r
            .time_to(&s, &meas, 0.9)
            .unwrap_or_else(|| panic!("{file}: the recording never reaches 90% of {s:?}"));
        let got = r
            .time_to(&s, &v, 0.9)
            .unwrap_or_else(|| panic!("{file}: the model never reaches 90% of {s:?}"));
        eprintln!(
            "  {:?} -> {:?}: t90 recorded {want:.2} s, model {got:.2} s",
            s.from, s.to
        );
        let misfit = MISFITS
            .iter()
            .find(|m| m.file == file && m.from == s.from && m.to == s.to);
        let (bound, why) = misfit.map_or((0.2, "the issue's bound"), |m| (m.bound, m.why));
        assert!(
            (got / want - 1.0).abs() <= bound,
            "{file}: step {:?} -> {:?}: t90 {got:.2} s vs recorded {want:.2} s (bound {bound}: {why})",
            s.from,
            s.to
        );
    }
}

#[test]
fn arducopter_model_follows_the_arducopter_recording() {
    check_fit("arducopter-4.7-velocity-steps.csv", ModelKind::Arducopter);
}

#[test]
fn px4_model_follows_the_px4_recording() {
    check_fit("px4-1.16-sih-velocity-steps.csv", ModelKind::Px4);
}

/// The ideal vehicle (Table 1, 30 m/s²) is no stand-in for either: the check has teeth.
#[test]
fn the_ideal_vehicle_fails_both_fits() {
    for file in [
        "arducopter-4.7-velocity-steps.csv",
        "px4-1.16-sih-velocity-steps.csv",
    ] {
        let r = load(file);
        let v = r.replay(&Model::of(ModelKind::Ideal, 0.3, 30.0));
        let meas = r.measured();
        let worst = r
            .steps()
            .iter()
            .filter_map(|s| Some(r.time_to(s, &v, 0.9)? / r.time_to(s, &meas, 0.9)?))
            .fold(1.0_f64, |w, x| {
                if (x - 1.0).abs() > (w - 1.0).abs() {
                    x
                } else {
                    w
                }
            });
        assert!(
            r.rms_error(&v) > 0.4 || (worst - 1.0).abs() > 0.2,
            "{file}: the ideal model fits too"
        );
    }
}
