//! The braking envelope a companion learns (`cmufc_core::braking`) against real autopilots:
//! the recordings of `sitl/tests/data/calibration/` (ArduCopter 4.7 and PX4 1.16 flying
//! velocity steps) and the fitted models flying the same steps. The envelope must never
//! promise a shorter stop than the vehicle flies, and it must learn (not stay at the most
//! conservative candidate).

use cmufc_core::braking::{Braking, REFUTE_TOLERANCE_M, ResponseMonitor, WORST};
use cmufc_core::geo::ne;
use cmufc_sitl::calibration::Recording;
use cmufc_sitl::dynamics::{Horizontal, Model, ModelKind};

fn load(name: &str) -> Recording {
    Recording::bundled(name).unwrap_or_else(|e| panic!("{e}"))
}

/// The envelope learnt from (time, setpoint, velocity) rows; the FC's speed limit unknown.
fn learn(rows: impl Iterator<Item = (f64, [f64; 2], [f64; 2])>) -> (Braking, ResponseMonitor) {
    let mut m = ResponseMonitor::new(10.0, f64::INFINITY);
    for (t, cmd, vel) in rows {
        m.sent(t, ne(cmd[0], cmd[1]));
        m.observed(t, ne(vel[0], vel[1]));
    }
    (m.envelope().unwrap_or(WORST), m)
}

/// Distance flown after the setpoint drops from `v` m/s north to zero, until below 0.1 m/s.
fn stop_of(model: &Model, v: f64) -> f64 {
    let mut h = Horizontal::settled([v, 0.0]);
    let (dt, mut d, mut t) = (0.01, 0.0, 0.0);
    while t < 60.0 {
        let mean = h.step(model, [0.0, 0.0], dt);
        d += mean[0] * dt;
        t += dt;
        if h.vel[0].abs() < 0.1 && t > 1.0 {
            break;
        }
    }
    d
}

/// The stop in the recording: from the row where the setpoint drops from 10 m/s north to
/// zero, the distance flown north until below 0.1 m/s.
fn recorded_stop(r: &Recording) -> f64 {
    let s = &r.samples;
    let k = (1..s.len())
        .find(|&k| s[k - 1].cmd[0] > 9.9 && s[k].cmd[0].abs() < 0.01)
        .expect("a 10 to 0 step");
    let mut d = 0.0;
    for w in s[k..].windows(2) {
        if w[0].vel[0] < 0.1 {
            break;
        }
        d += 0.5 * (w[0].vel[0] + w[1].vel[0]) * (w[1].t_s - w[0].t_s);
    }
    d
}

#[test]
fn from_the_real_recordings_the_envelope_is_no_shorter_than_the_real_stop() {
    for (file, name) in [
        ("arducopter-4.7-velocity-steps.csv", "ArduCopter"),
        ("px4-1.16-sih-velocity-steps.csv", "PX4"),
    ] {
        let r = load(file);
        let (e, m) = learn(r.samples.iter().map(|s| (s.t_s, s.cmd, s.vel)));
        let real = recorded_stop(&r);
        let promised = e.stop_distance(10.0);
        eprintln!(
            "{name}: envelope {e:?} ({} windows, {} refuted): stop from 10 m/s {promised:.1} m, recorded {real:.1} m",
            m.windows,
            m.refuted()
        );
        assert!(
            promised >= real - REFUTE_TOLERANCE_M,
            "{name}: {e:?} promises {promised:.1} m, the vehicle flew {real:.1} m"
        );
        assert!(
            e != WORST && promised <= 2.0 * real,
            "{name}: {e:?} learnt nothing"
        );
    }
}

#[test]
fn on_the_fitted_models_the_envelope_is_no_shorter_than_the_model_stop() {
    for kind in [ModelKind::Arducopter, ModelKind::Px4, ModelKind::Ideal] {
        let model = Model::of(kind, 0.3, 30.0);
        // The recording's command sequence, flown by the model at 50 Hz.
        let r = load("arducopter-4.7-velocity-steps.csv");
        let mut h = Horizontal::settled([0.0, 0.0]);
        let mut rows = Vec::new();
        for w in r.samples.windows(2) {
            h.step(&model, w[0].cmd, w[1].t_s - w[0].t_s);
            rows.push((w[1].t_s, w[1].cmd, h.vel));
        }
        let (e, m) = learn(rows.into_iter());
        for v in [2.0, 5.0, 10.0] {
            let real = stop_of(&model, v);
            let promised = e.stop_distance(v);
            eprintln!(
                "{kind:?}: {e:?} ({} windows): from {v} m/s promised {promised:.1} m, flown {real:.1} m",
                m.windows
            );
            assert!(
                promised >= real - REFUTE_TOLERANCE_M,
                "{kind:?}: {e:?} promises {promised:.1} m from {v} m/s, the model flies {real:.1} m"
            );
        }
        assert!(
            e.stop_distance(10.0) <= 2.0 * stop_of(&model, 10.0) + 5.0,
            "{kind:?}: {e:?} learnt nothing"
        );
    }
}
