//! Fits the ArduCopter and PX4 vehicle models (`cmufc_sitl::dynamics`) to the velocity step
//! recordings in `sitl/tests/data/calibration/`, and prints the constants and the figures
//! that `sitl/tests/calibration.rs` checks.
//!
//! ```text
//! cargo run --release -p cmufc-sitl --example fit_vehicle
//! ```
//!
//! Objective: the RMS horizontal velocity error over the whole recording, plus the mean
//! relative t90 error of the steps (so a fit cannot buy RMS with wrong step times).
//! Minimised by Nelder–Mead from the hand estimates in the module's constants.

use cmufc_sitl::calibration::Recording;
use cmufc_sitl::dynamics::{ARDUCOPTER, ArducopterParams, Model, PX4, Px4Params};

fn load(name: &str) -> Recording {
    Recording::bundled(name).unwrap_or_else(|e| panic!("{e}"))
}

/// (RMS m/s, mean |t90 model / t90 measured − 1|, per-step t90 pairs).
fn score(r: &Recording, m: &Model) -> (f64, f64, Vec<(f64, f64)>) {
    let v = r.replay(m);
    let meas = r.measured();
    let mut pairs = Vec::new();
    let mut rel = 0.0;
    for s in r.steps() {
        let (Some(a), Some(b)) = (r.time_to(&s, &meas, 0.9), r.time_to(&s, &v, 0.9)) else {
            rel += 1.0;
            continue;
        };
        rel += (b / a - 1.0).abs();
        pairs.push((a, b));
    }
    let n = r.steps().len().max(1) as f64;
    (r.rms_error(&v), rel / n, pairs)
}

/// Nelder–Mead on `f` from `x0` with initial simplex steps `step`.
fn nelder_mead(f: impl Fn(&[f64]) -> f64, x0: &[f64], step: &[f64], iters: usize) -> Vec<f64> {
    let n = x0.len();
    let mut pts: Vec<Vec<f64>> = vec![x0.to_vec()];
    for i in 0..n {
        let mut p = x0.to_vec();
        p[i] += step[i];
        pts.push(p);
    }
    let mut vals: Vec<f64> = pts.iter().map(|p| f(p)).collect();
    for _ in 0..iters {
        let mut order: Vec<usize> = (0..=n).collect();
        order.sort_by(|&a, &b| vals[a].total_cmp(&vals[b]));
        pts = order.iter().map(|&i| pts[i].clone()).collect();
        vals = order.iter().map(|&i| vals[i]).collect();
        let centroid: Vec<f64> = (0..n)
            .map(|k| pts[..n].iter().map(|p| p[k]).sum::<f64>() / n as f64)
            .collect();
        let along = |t: f64| -> Vec<f64> {
            (0..n)
                .map(|k| centroid[k] + t * (pts[n][k] - centroid[k]))
                .collect()
        };
        let r = along(-1.0);
        let fr = f(&r);
        if fr < vals[0] {
            let e = along(-2.0);
            let fe = f(&e);
            (pts[n], vals[n]) = if fe < fr { (e, fe) } else { (r, fr) };
        } else if fr < vals[n - 1] {
            (pts[n], vals[n]) = (r, fr);
        } else {
            let c = along(0.5);
            let fc = f(&c);
            if fc < vals[n] {
                (pts[n], vals[n]) = (c, fc);
            } else {
                for i in 1..=n {
                    pts[i] = (0..n).map(|k| 0.5 * (pts[0][k] + pts[i][k])).collect();
                    vals[i] = f(&pts[i]);
                }
            }
        }
    }
    let best = (0..=n)
        .min_by(|&a, &b| vals[a].total_cmp(&vals[b]))
        .unwrap_or(0);
    pts[best].clone()
}

fn report(name: &str, r: &Recording, m: &Model) {
    let (rms, rel, pairs) = score(r, m);
    println!("{name}: {m:?}");
    println!(
        "  RMS velocity error {rms:.3} m/s, mean |t90 error| {:.1}%",
        rel * 100.0
    );
    for (a, b) in pairs {
        println!(
            "  t90 measured {a:5.2} s, model {b:5.2} s ({:+.0}%)",
            (b / a - 1.0) * 100.0
        );
    }
}

fn main() {
    let ac = load("arducopter-4.7-velocity-steps.csv");
    let px = load("px4-1.16-sih-velocity-steps.csv");
    let bad = 1e9;

    let acm = |x: &[f64]| {
        Model::Arducopter(ArducopterParams {
            k_v: x[0],
            a_max: x[1],
            j_max: x[2],
            v_max: ARDUCOPTER.v_max,
            delay_s: x[3],
        })
    };
    let x = nelder_mead(
        |x| {
            if x.iter().any(|v| *v <= 0.0) {
                return bad;
            }
            let (rms, rel, _) = score(&ac, &acm(x));
            rms + rel
        },
        &[
            ARDUCOPTER.k_v,
            ARDUCOPTER.a_max,
            ARDUCOPTER.j_max,
            ARDUCOPTER.delay_s,
        ],
        &[0.3, 0.3, 1.0, 0.05],
        300,
    );
    report("arducopter (start)", &ac, &Model::Arducopter(ARDUCOPTER));
    report("arducopter (fitted)", &ac, &acm(&x));

    let pxm = |x: &[f64]| {
        Model::Px4(Px4Params {
            alpha: x[0],
            tau_fast_s: x[1],
            tau_slow_s: x[2],
            a_max: x[3],
            delay_s: x[4],
        })
    };
    let x = nelder_mead(
        |x| {
            if x.iter().any(|v| *v <= 0.0) || x[0] > 1.0 {
                return bad;
            }
            let (rms, rel, _) = score(&px, &pxm(x));
            rms + rel
        },
        &[
            PX4.alpha,
            PX4.tau_fast_s,
            PX4.tau_slow_s,
            PX4.a_max,
            PX4.delay_s,
        ],
        &[0.05, 0.2, 2.0, 3.0, 0.05],
        300,
    );
    report("px4 (start)", &px, &Model::Px4(PX4));
    report("px4 (fitted)", &px, &pxm(&x));
}
