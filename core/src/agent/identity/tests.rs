//! The plausibility gate and the identity alarm, on the agent's peer boundary.

use super::super::tests::{agent, peer};
use super::*;
use crate::agent::{Agent, Reject};
use crate::proto::MavMessage;
use mavlink::dialects::ardupilotmega::GLOBAL_POSITION_INT_DATA;

const ID3: crate::swarm_id::SwarmId = crate::swarm_id::sysid0(3);

/// A peer position at (n, e) m moving north at `vn` m/s, stamped `tbm` ms.
fn at(a: &Agent, n: f64, e: f64, vn: f64, tbm: u32) -> MavMessage {
    let (lat, lon, alt) = a.origin().to_mavlink_int([n, e, -100.0]);
    MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
        time_boot_ms: tbm,
        lat,
        lon,
        alt,
        relative_alt: 100_000,
        vx: (vn * 100.0) as i16,
        vy: 0,
        vz: 0,
        hdg: 0,
    })
}

/// Vehicle 3 flying north at 10 m/s from (0, 50), heard at 10 Hz from t = 1 s: its
/// position at step k.
fn genuine(a: &Agent, k: u32) -> (f64, MavMessage) {
    let t = 1.0 + 0.1 * f64::from(k);
    (t, at(a, 10.0 * (t - 1.0), 50.0, 10.0, 1000 + 100 * k))
}

#[test]
fn a_vehicle_flying_hard_and_a_noisy_fix_are_believed() {
    let mut a = agent();
    let p = peer(3);
    // Braking from 15 m/s at 8 m/s^2, with 1 m of position noise and 100 ms of jitter.
    let mut v: f64 = 15.0;
    let mut n = 0.0;
    for k in 0..40u32 {
        let jitter = if k % 3 == 0 { 0.1 } else { 0.0 };
        let noise = if k % 2 == 0 { 1.0 } else { -1.0 };
        let t = 1.0 + 0.1 * f64::from(k) + jitter;
        let m = at(&a, n + noise, 0.0, v, 1000 + 100 * k);
        assert_eq!(a.accept_peer(t, &p, &m), Ok(()), "step {k}");
        n += v * 0.1;
        v = (v - 0.8).max(0.0);
    }
    assert_eq!(a.rejects.implausible, 0);
    assert!(a.take_alarms().is_empty());
}

#[test]
fn a_teleport_is_refused_and_a_restart_after_silence_is_believed() {
    let mut a = agent();
    let p = peer(3);
    let (t, m) = genuine(&a, 0);
    a.accept_peer(t, &p, &m).unwrap();
    // 300 m in 0.1 s, and a velocity jump of 40 m/s in place.
    assert_eq!(
        a.accept_peer(1.1, &p, &at(&a, 300.0, 50.0, 10.0, 1100)),
        Err(Reject::Implausible)
    );
    assert_eq!(
        a.accept_peer(1.2, &p, &at(&a, 2.0, 50.0, 50.0, 1200)),
        Err(Reject::Implausible)
    );
    assert_eq!(a.rejects.implausible, 2);
    // The state is still the genuine one.
    assert!(a.peer_view(2, 1.2).unwrap().pos.x < 5.0);
    // A sender silent for SENDER_RESTART_S starts afresh wherever it is.
    let later = 1.0 + crate::agent::SENDER_RESTART_S + 0.05;
    assert_eq!(
        a.accept_peer(later, &p, &at(&a, 300.0, 50.0, 10.0, 9000)),
        Ok(())
    );
}

#[test]
fn a_forger_beside_us_is_refused_cannot_lock_the_genuine_one_out_and_is_alarmed() {
    // The spoofer: "vehicle 3" placed 12 m east of us (agent 2 at the origin),
    // clock 500 ms ahead of the real vehicle 3, interleaved with it at 10 Hz.
    let mut a = agent();
    let p = peer(3);
    let mut alarms = Vec::new();
    for k in 0..40u32 {
        let (t, m) = genuine(&a, k);
        assert_eq!(
            a.accept_peer(t, &p, &m),
            Ok(()),
            "genuine frame {k} refused"
        );
        let forged = at(&a, 0.0, 12.0, 0.0, 1500 + 100 * k);
        // Its own clock (refused at first as out of order), then judged and refused.
        let r = a.accept_peer(t + 0.05, &p, &forged);
        let want = if k == 0 {
            Reject::OutOfOrder
        } else {
            Reject::Implausible
        };
        assert_eq!(r, Err(want), "{k}");
        alarms.extend(a.take_alarms());
    }
    // The genuine track is intact.
    let v = a.peer_view(2, 4.9).unwrap();
    assert!(
        (v.pos.x - 39.0).abs() < 2.0 && (v.pos.y - 50.0).abs() < 1.0,
        "{v:?}"
    );
    // One alarm, raised on the fifth refusal, naming two vehicles about 40-60 m apart.
    assert_eq!(a.identity_alarms, 1);
    assert_eq!(alarms.len(), 1, "{alarms:?}");
    let IdentityAlarm::Raised {
        id: ID3,
        first: true,
        apart_m: Some(d),
        ..
    } = alarms[0]
    else {
        panic!("{alarms:?}");
    };
    assert!((30.0..70.0).contains(&d), "{d}");
    assert!(
        alarms[0].to_string().contains("two vehicles"),
        "{}",
        alarms[0]
    );
    assert_eq!(a.alarmed_peers().collect::<Vec<_>>(), vec![3u8.into()]);
    // Repeated every ALARM_CLEAR_S while it goes on; over after that long in quiet.
    let (t, m) = genuine(&a, 200);
    a.accept_peer(t, &p, &m).unwrap();
    a.accept_peer(t + 0.01, &p, &at(&a, 0.0, 12.0, 0.0, 90_000))
        .unwrap_err();
    let again = a.take_alarms();
    assert!(
        matches!(again[..], [IdentityAlarm::Raised { first: false, .. }]),
        "{again:?}"
    );
    a.tick(t + ALARM_CLEAR_S + 0.1);
    assert_eq!(a.take_alarms(), vec![IdentityAlarm::Cleared { id: ID3 }]);
    assert_eq!(a.identity_alarms, 1);
}

#[test]
fn a_forged_clock_cannot_widen_the_reachable_set() {
    let mut a = agent();
    let p = peer(3);
    let (t, m) = genuine(&a, 0);
    a.accept_peer(t, &p, &m).unwrap();
    // Claims 9 s passed (bad_time allows up to 2 x 0.1 + 10 s) to jump 400 m: judged on our
    // 0.1 s (+ LATENCY_SLACK_S), refused.
    // A time of its own: refused as out of order, and on the clock it starts, judged on our
    // own time since the track's latest (not the 9 s it claims).
    let m = at(&a, 400.0, 50.0, 10.0, 10_000);
    assert_eq!(a.accept_peer(1.1, &p, &m), Err(Reject::OutOfOrder));
    let m = at(&a, 401.0, 50.0, 10.0, 10_100);
    assert_eq!(a.accept_peer(1.2, &p, &m), Err(Reject::Implausible));
}

#[test]
fn a_glitch_is_no_alarm() {
    // One bad fix now and then (an EKF reset, a multipath jump) is refused but raises
    // nothing: the alarm needs a burst.
    let mut a = agent();
    let p = peer(3);
    for k in 0..100u32 {
        let (t, m) = genuine(&a, k);
        let m = if k % 10 == 5 {
            at(&a, 500.0, 50.0, 10.0, 1000 + 100 * k)
        } else {
            m
        };
        let _ = a.accept_peer(t, &p, &m);
    }
    assert_eq!(a.rejects.implausible, 10);
    assert!(a.take_alarms().is_empty());
    assert_eq!(a.identity_alarms, 0);
}

#[test]
fn a_forger_crossing_the_genuine_track_cannot_take_it_over() {
    // Genuine vehicle 3 flies north at 10 m/s along e = 50 m; a forged stream under its id,
    // sent 10 times as often, flies south along the same line and passes through it.
    let mut a = agent();
    let p = peer(3);
    for k in 0..80u32 {
        let (t, m) = genuine(&a, k);
        a.accept_peer(t, &p, &m)
            .unwrap_or_else(|e| panic!("genuine {k}: {e:?}"));
        for j in 0..10u32 {
            let tf = t + 0.01 * f64::from(j);
            // At 60 m north at t = 1 s, meeting the genuine one at 30 m at t = 4 s.
            let n = 60.0 - 10.0 * (tf - 1.0);
            let forged = at(&a, n, 50.0, -10.0, (tf * 1000.0) as u32 + 700);
            let _ = a.accept_peer(tf + 0.001, &p, &forged);
        }
    }
    // The track is still the genuine one, 79 m north at t = 8.9 s.
    let v = a.peer_view(2, 8.9).unwrap();
    assert!((v.pos.x - 79.0).abs() < 2.0 && v.vel.x > 9.0, "{v:?}");
    assert_eq!(a.identity_alarms, 1);
}

#[test]
fn a_copy_with_its_clock_ahead_cannot_shut_the_genuine_stream_out() {
    // The clock-ahead lock-out: a forger sends the genuine vehicle 3's own positions with a
    // clock 500 ms ahead, interleaved with it. Before clocks were kept apart, its first
    // frame moved the order on and every genuine frame after it was refused.
    let mut a = agent();
    let p = peer(3);
    let mut refused = 0;
    let mut alarms = Vec::new();
    for k in 0..40u32 {
        let (t, m) = genuine(&a, k);
        refused += u32::from(a.accept_peer(t, &p, &m).is_err());
        let tf = t + 0.05;
        let copy = at(&a, 10.0 * (tf - 1.0), 50.0, 10.0, 1500 + 100 * k);
        let r = a.accept_peer(tf, &p, &copy);
        assert!(r.is_ok() || k == 0, "copy {k}: {r:?}");
        alarms.extend(a.take_alarms());
    }
    // Every genuine frame heard (the copy's first was refused, starting its clock); the
    // track is true.
    assert_eq!(refused, 0);
    assert_eq!(a.rejects.out_of_order, 1);
    let v = a.peer_view(2, 4.95).unwrap();
    assert!((v.pos.x - 39.5).abs() < 1.0, "{v:?}");
    // Reported as one identity on two clocks.
    assert_eq!(a.identity_alarms, 1);
    assert_eq!(alarms.len(), 1, "{alarms:?}");
    let text = alarms[0].to_string();
    assert!(
        text.contains("sysid 3 heard on two clocks 0.45 s apart"),
        "{text}"
    );
}

#[test]
fn a_drifting_copy_on_a_clock_ahead_cannot_drag_the_track_away() {
    // The same forger, now drifting east at 3 m/s from the genuine track: its frames are
    // believed while they stay within the reachable set of the genuine ones, and refused
    // once they leave it. The genuine ones, on their own clock, always count.
    let mut a = agent();
    let p = peer(3);
    for k in 0..100u32 {
        let (t, m) = genuine(&a, k);
        let r = a.accept_peer(t, &p, &m);
        if r.is_ok() {
            // Just after a genuine frame, the track is the genuine vehicle.
            let v = a.peer_view(2, t).unwrap();
            assert!((v.pos.y - 50.0).abs() < 0.5, "k {k}: {v:?}");
        } else {
            panic!("genuine frame {k} refused: {r:?}");
        }
        let tf = t + 0.05;
        let drift = 3.0 * f64::from(k) * 0.1;
        let copy = at(&a, 10.0 * (tf - 1.0), 50.0 + drift, 10.0, 1500 + 100 * k);
        let _ = a.accept_peer(tf, &p, &copy);
        // And never farther than the reachable set from it.
        let v = a.peer_view(2, tf).unwrap();
        assert!((v.pos.y - 50.0).abs() < 7.0, "k {k}: {v:?}");
    }
    assert!(a.rejects.implausible > 50, "{:?}", a.rejects);
    assert_eq!(a.identity_alarms, 1);
}
