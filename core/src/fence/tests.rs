//! Unit tests of the fence geometry: inside and outside, exit distances, the bounded
//! command (a sweep), a breach, NaN inputs and bad configurations.

use super::*;
use crate::geo::ne;

fn corridor() -> Fence {
    // A route east 1000 m, a formation of extent 50 m, margin 50: 100 m each side.
    let route = [ne(0.0, 0.0), ne(0.0, 1000.0)];
    let cfg = FenceConfig {
        margin_m: 50.0,
        ..FenceConfig::default()
    };
    Fence::new(
        &cfg,
        MissionShape {
            route: &route,
            extent_m: 50.0,
            altitude_m: 100.0,
        },
    )
    .unwrap()
    .unwrap()
}

fn square() -> Fence {
    let cfg = FenceConfig {
        polygon: vec![
            [-100.0, -100.0],
            [-100.0, 100.0],
            [100.0, 100.0],
            [100.0, -100.0],
        ],
        ..FenceConfig::default()
    };
    let route = [ne(0.0, 0.0), ne(0.0, 50.0)];
    Fence::new(
        &cfg,
        MissionShape {
            route: &route,
            extent_m: 0.0,
            altitude_m: 100.0,
        },
    )
    .unwrap()
    .unwrap()
}

/// The stopping point of the limited command is inside (within rounding).
fn assert_stops_inside(f: &Fence, p: Ne, out: [f64; 3]) {
    let q = f.stopping_point(p, ne(out[0], out[1]));
    assert!(f.signed_distance(q) >= -1e-6, "{p} -> {out:?} stops at {q}");
}

#[test]
fn inside_and_outside_of_a_corridor_and_a_polygon() {
    let c = corridor();
    assert!(c.contains(ne(0.0, 500.0)));
    assert!(c.contains(ne(99.0, 500.0)));
    assert!(!c.contains(ne(101.0, 500.0)));
    // Round ends: beyond the target by less than the half width.
    assert!(c.contains(ne(0.0, 1090.0)));
    assert!(!c.contains(ne(80.0, 1080.0)));
    assert!((c.signed_distance(ne(-30.0, 200.0)) - 70.0).abs() < 1e-9);
    let s = square();
    assert!(s.contains(ne(0.0, 0.0)));
    assert!(s.contains(ne(99.0, -99.0)));
    assert!(!s.contains(ne(101.0, 0.0)));
    assert!((s.signed_distance(ne(90.0, 0.0)) - 10.0).abs() < 1e-9);
    assert!((s.signed_distance(ne(0.0, 130.0)) + 30.0).abs() < 1e-9);
    // Exit distances: straight ahead to the edge.
    assert!((s.exit_distance(ne(0.0, 0.0), ne(1.0, 0.0)) - 100.0).abs() < 1e-9);
    assert!((c.exit_distance(ne(0.0, 500.0), ne(1.0, 0.0)) - 100.0).abs() < 1e-9);
    assert!((c.exit_distance(ne(0.0, 500.0), ne(0.0, 1.0)) - 600.0).abs() < 1e-9);
}

#[test]
fn a_bent_corridor_is_the_union_of_its_segments() {
    // Given a route with a right angle: east 500 m, then north 500 m.
    let route = [ne(0.0, 0.0), ne(0.0, 500.0), ne(500.0, 500.0)];
    let f = Fence::new(
        &FenceConfig {
            margin_m: 40.0,
            ..FenceConfig::default()
        },
        MissionShape {
            route: &route,
            extent_m: 10.0,
            altitude_m: 50.0,
        },
    )
    .unwrap()
    .unwrap();
    // Then flying east from the first leg crosses into the second leg's capsule and
    // ends at the far side of the second leg.
    let d = f.exit_distance(ne(20.0, 100.0), ne(0.0, 1.0));
    assert!((d - 450.0).abs() < 1e-6, "{d}");
    // And north from the corner region runs up the second leg to its rounded end.
    let d = f.exit_distance(ne(0.0, 500.0), ne(1.0, 0.0));
    assert!((d - 550.0).abs() < 1e-6, "{d}");
    assert!(
        f.describe().contains("1000 m long (2 segments)"),
        "{}",
        f.describe()
    );
}

#[test]
fn a_command_toward_the_edge_is_cut_so_the_vehicle_stops_inside() {
    for f in [corridor(), square()] {
        // Given a vehicle 40 m from the north edge, commanded north at 20 m/s
        // (stopping distance 20^2/5 + 10 = 90 m).
        let p = ne(60.0, 20.0);
        let l = f.limit(p, 100.0, [20.0, 0.0, 0.0]);
        // Then the command is cut, and it stops inside.
        assert!(l.cut_mps > 5.0, "{l:?}");
        assert!(l.breach.is_none());
        assert_stops_inside(&f, p, l.v);
        // And far from the edge, nothing changes.
        let l = f.limit(ne(0.0, 20.0), 100.0, [3.0, 1.0, -0.5]);
        assert_eq!(l.v, [3.0, 1.0, -0.5]);
        assert_eq!(l.cut_mps, 0.0);
    }
}

#[test]
fn at_the_edge_the_vehicle_slides_along_it() {
    let f = corridor();
    // Given a vehicle 2 m from the north edge flying north-east.
    let p = ne(98.0, 300.0);
    let l = f.limit(p, 100.0, [10.0, 10.0, 0.0]);
    // Then the northward part is (nearly) gone, the eastward one stays.
    assert!(l.v[0] < 2.0, "{l:?}");
    assert!((l.v[1] - 10.0).abs() < 1e-9, "{l:?}");
    assert_stops_inside(&f, p, l.v);
}

#[test]
fn every_command_from_everywhere_inside_stops_inside() {
    // A sweep over positions, directions and speeds, for both kinds of fence.
    let bent = Fence::new(
        &FenceConfig::default(),
        MissionShape {
            route: &[ne(0.0, 0.0), ne(200.0, 400.0), ne(0.0, 800.0)],
            extent_m: 20.0,
            altitude_m: 30.0,
        },
    )
    .unwrap()
    .unwrap();
    for f in [corridor(), square(), bent] {
        let mut cut = 0;
        for i in -12..=12 {
            for j in -12..=90 {
                let p = ne(f64::from(i) * 9.0, f64::from(j) * 11.0);
                if f.signed_distance(p) < 0.0 {
                    continue;
                }
                for k in 0..16 {
                    let a = f64::from(k) * std::f64::consts::PI / 8.0;
                    for s in [1.0, 8.0, 30.0] {
                        let v = [s * a.cos(), s * a.sin(), 0.0];
                        let l = f.limit(p, 10.0, v);
                        assert_stops_inside(&f, p, l.v);
                        assert!(l.breach.is_none());
                        // Never faster than asked.
                        assert!(l.v[0].hypot(l.v[1]) <= s + 1e-9, "{p} {v:?} -> {:?}", l.v);
                        cut += usize::from(l.cut_mps > 0.0);
                    }
                }
            }
        }
        assert!(cut > 100, "the sweep never reached an edge: {cut}");
    }
}

#[test]
fn outside_only_a_slow_return_is_kept() {
    let f = corridor();
    // Given a vehicle 30 m north of the corridor.
    let p = ne(130.0, 500.0);
    // When it is commanded further out: hold.
    let l = f.limit(p, 100.0, [10.0, 0.0, 0.0]);
    assert_eq!(l.v, [0.0, 0.0, 0.0]);
    let b = l.breach.unwrap();
    assert!((b.outside_m - 30.0).abs() < 1e-9);
    // When it is commanded back in: at most return_mps, toward the route.
    let l = f.limit(p, 100.0, [-10.0, 5.0, 0.0]);
    assert!((l.v[0] + 2.0).abs() < 1e-9 && l.v[1].abs() < 1e-9, "{l:?}");
    // Above the ceiling (130 m): only down.
    let l = f.limit(ne(0.0, 500.0), 140.0, [0.0, 0.0, -1.0]);
    assert_eq!(l.v[2], 0.0);
    assert!((l.breach.unwrap().above_m - 10.0).abs() < 1e-9);
    let l = f.limit(ne(0.0, 500.0), 140.0, [0.0, 0.0, 1.0]);
    assert_eq!(l.v[2], 1.0);
    // Below the ceiling a climb is cut to stop under it.
    let l = f.limit(ne(0.0, 500.0), 128.0, [0.0, 0.0, -5.0]);
    let up = -l.v[2];
    assert!(up > 0.0 && 128.0 + up * f.lookahead_s(up) <= 130.0, "{l:?}");
}

#[test]
fn nan_and_infinite_inputs_give_a_zero_command_and_never_panic() {
    let f = square();
    for (p, h, v) in [
        (ne(f64::NAN, 0.0), 10.0, [1.0, 0.0, 0.0]),
        (ne(0.0, 0.0), f64::NAN, [1.0, 0.0, 0.0]),
        (ne(0.0, 0.0), 10.0, [f64::NAN, 0.0, 0.0]),
        (ne(f64::INFINITY, 0.0), 10.0, [1.0, 0.0, 0.0]),
        (ne(0.0, 0.0), 10.0, [0.0, f64::NEG_INFINITY, 0.0]),
    ] {
        let l = f.limit(p, h, v);
        assert_eq!(l.v, [0.0; 3], "{p} {h} {v:?}");
        assert!(l.breach.is_some());
    }
    assert_eq!(f.signed_distance(ne(f64::NAN, 1.0)), f64::NEG_INFINITY);
    assert!(!f.contains(ne(f64::NAN, 1.0)));
    assert_eq!(f.exit_distance(ne(0.0, 0.0), ne(f64::NAN, 0.0)), 0.0);
    assert_eq!(speed_for_distance(f64::NAN, 2.5, 0.5), 0.0);
}

#[test]
fn bad_configurations_name_their_key() {
    let route = [ne(0.0, 0.0), ne(0.0, 50.0)];
    let m = MissionShape {
        route: &route,
        extent_m: 10.0,
        altitude_m: 100.0,
    };
    let e = |cfg: FenceConfig| Fence::new(&cfg, m).unwrap_err().to_string();
    let d = FenceConfig::default;
    assert!(
        e(FenceConfig {
            margin_m: f64::NAN,
            ..d()
        })
        .starts_with("fence.margin_m: NaN")
    );
    assert!(
        e(FenceConfig {
            brake_mps2: 0.0,
            ..d()
        })
        .starts_with("fence.brake_mps2")
    );
    assert!(
        e(FenceConfig {
            return_mps: 0.0,
            ..d()
        })
        .starts_with("fence.return_mps")
    );
    assert!(
        e(FenceConfig {
            ceiling_m: Some(102.0),
            ..d()
        })
        .starts_with("fence.ceiling_m")
    );
    let poly = |v: Vec<[f64; 2]>| FenceConfig { polygon: v, ..d() };
    assert!(e(poly(vec![[0.0, 0.0], [1.0, 1.0]])).contains("2 vertices"));
    // A bow tie crosses itself.
    let bow = vec![[-10.0, -10.0], [10.0, 100.0], [-10.0, 100.0], [10.0, -10.0]];
    assert!(e(poly(bow)).contains("must be simple"));
    // The target outside the polygon.
    let small = vec![[-10.0, -10.0], [-10.0, 20.0], [10.0, 20.0], [10.0, -10.0]];
    assert!(e(poly(small)).contains("target"));
    assert!(e(poly(vec![[f64::NAN, 0.0], [1.0, 0.0], [0.0, 1.0]])).contains("vertex 0"));
    // Off: no fence at all.
    assert_eq!(Fence::new(&FenceConfig::absent(), m), Ok(None));
}

#[test]
fn the_vehicles_own_envelope_and_momentum_lengthen_the_look_ahead() {
    // 80 m north of the route, 20 m inside the edge at 100 m, told 5 m/s north.
    let mut f = corridor();
    let (p, v) = (ne(80.0, 500.0), [5.0, 0.0, 0.0]);
    // [fence]'s 2.5 m/s^2 and 0.5 s: a stop in 7.5 m, so 5 m/s passes.
    assert_eq!(f.limit(p, 100.0, v).v[0], 5.0);
    // A vehicle that answers after 2.3 s (PX4's stock figures): 16.5 m, still inside.
    f.assume(2.5, 2.3);
    assert_eq!(f.limit(p, 100.0, v).v[0], 5.0);
    // Already flying north at 6 m/s, it covers 13.8 m of the 20 before a new command
    // bites: the command is cut to what stops in the rest.
    let l = f.limit_moving(p, ne(6.0, 0.0), 100.0, v);
    let rest = 20.0 - 13.8 - EDGE_EPS_M;
    assert!(
        (l.v[0] - speed_for_distance(rest, 2.5, 2.3)).abs() < 1e-9,
        "{l:?}"
    );
    assert!(l.cut_mps > 2.5 && l.breach.is_none(), "{l:?}");
    // Flying away from the edge, nothing changes; a lighter envelope than [fence]'s is
    // not taken.
    assert_eq!(f.limit_moving(p, ne(-6.0, 0.0), 100.0, v).v, v);
    f.assume(50.0, 0.1);
    assert_eq!(
        f.limit(p, 100.0, [20.0, 0.0, 0.0]).v,
        corridor().limit(p, 100.0, [20.0, 0.0, 0.0]).v
    );
}
