//! What a vehicle knows of the others being alive (`news`): news relayed over many hops,
//! with jitter, and the news of a silent vehicle dying out.

use super::*;

/// Vehicle 3's swarm status (not started) with news of vehicle 5 `age5` tenths of a second
/// old, and of nobody else.
fn status_of_3_with_news_of_5(age5: u8) -> MavMessage {
    crate::gossip::SwarmStatus {
        started: false,
        flying: true,
        adrift: false,
        arrived: false,
        epoch: 0,
        sigma: 0.0,
        speed: 0.0,
        scale: 1.0,
        ages_ds: vec![NO_NEWS, NO_NEWS, 0, NO_NEWS, age5],
        occupant: vec![0, 1, 2, 3, 4],
        page: None,
    }
    .to_message()
}

#[test]
fn a_vehicle_many_hops_away_is_alive_while_its_old_news_is_renewed() {
    // Vehicle 2 hears of vehicle 5 only through 3's status, 2.5 s old on arrival
    // (a dozen radio hops), renewed every 0.1 s.
    let mut a = agent5(2);
    let status = status_of_3_with_news_of_5;
    for step in 1..=100 {
        let t = f64::from(step) * 0.1;
        a.handle_peer(t, &peer(3), &status(25));
        // A fixed 1.5 s age limit would take it for lost on every status.
        assert!(a.news_fresh(4, t, true), "lost at {t} s");
    }
    // It falls silent at 10 s (its last news is as of 7.5 s): 3's news of it only
    // ages, though, rounded, now and then arrives a tenth younger than before. Lost
    // once 1.5 s + (2.5 - 0.5) s x 1.25 (`RELAY_SPREAD`) have passed since its last news
    // (by then as of 7.6 s), so at about 11.6 s, and not back; a little later for the
    // deviation (`DEV_K`) those younger arrivals teach.
    let mut lost_at = None;
    for step in 101..=200 {
        let t = f64::from(step) * 0.1;
        let age = (25 + (step - 100) - (step % 7 == 0) as i32) as u8;
        a.handle_peer(t, &peer(3), &status(age));
        let alive = a.news_fresh(4, t, lost_at.is_none());
        match lost_at {
            None if !alive => lost_at = Some(t),
            Some(_) => assert!(!alive, "back at {t} s"),
            None => {}
        }
    }
    let lost_at = lost_at.expect("lost");
    assert!((11.5..=12.1).contains(&lost_at), "lost at {lost_at} s");
}

#[test]
fn news_that_arrives_with_jitter_is_not_taken_for_lost() {
    // Vehicle 5's news reaches vehicle 2 through many paged relays: one arrival per page
    // cycle (0.5 s), 2 to 4.5 s old, each hop's wait for its page drawn anew. The spread
    // is the relays' (a 1000-vehicle grid took its far side for lost on the tail of it,
    // and its repairs slowed the pages further: 21,460 reassignments in 70 s, no loss).
    let mut a = agent5(2);
    let status = status_of_3_with_news_of_5;
    // A fixed sequence of uniform draws (a 32-bit LCG).
    let mut x: u32 = 12345;
    let mut draw = move || {
        x = x.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        f64::from(x >> 8) / f64::from(1u32 << 24)
    };
    for step in 1..=600 {
        let t = f64::from(step) * 0.5;
        let age = 2.0 + 2.5 * draw();
        a.handle_peer(t, &peer(3), &status((age * 10.0).round() as u8));
        // Just before the next arrival, the oldest our news of it gets.
        assert!(
            a.news_fresh(4, t + 0.49, true),
            "lost at {t} s (age {age:.1} s)"
        );
    }
    let n = a.news[4];
    // Of the arrivals fresher than what it had: the younger ones weigh more.
    assert!((2.5..=3.3).contains(&n.usual), "usual age {} s", n.usual);
    assert!((0.3..=1.0).contains(&n.dev), "deviation {} s", n.dev);
    // It falls silent: its news only ages. Lost within its timeout of the last news.
    let last = n.t;
    let lost_at = (601..=700)
        .map(|step| f64::from(step) * 0.5)
        .find(|&t| {
            let age = ((t - last) * 10.0).ceil().min(254.0) as u8;
            a.handle_peer(t, &peer(3), &status(age));
            !a.news_fresh(4, t, true)
        })
        .expect("never lost");
    assert!(
        lost_at - last <= 9.0,
        "lost {} s after its last news",
        lost_at - last
    );
}

#[test]
fn news_of_a_silent_vehicle_dies_out_between_relaying_peers() {
    // Vehicles 2 and 3 relay each other's status every 0.1 s, 7 ms in flight; vehicle 1
    // was heard once, at t = 0, and never again.
    let mut a = agent5(2);
    let mut b = agent5(3);
    let m = gpi(&a, 0.0, 0.0, 0);
    a.handle_peer(0.0, &peer(1), &m);
    for step in 1..400 {
        let t = f64::from(step) * 0.1;
        let sa = a.swarm_status(t).unwrap();
        let sb = b.swarm_status(t + 0.05).unwrap();
        b.handle_peer(t + 0.007, &peer(2), &sa);
        a.handle_peer(t + 0.057, &peer(3), &sb);
    }
    // 40 s later both know it is at least 25 s old (the relay limit), not a few seconds.
    for ag in [&a, &b] {
        let age = 40.0 - ag.news[0].t;
        assert!(age >= 25.0, "news of vehicle 1 is only {age} s old");
    }
}
