//! The paged swarm status of a formation too large for a whole one (`agent::paging`).

use super::*;
use crate::gossip::{PAGE_AGES, PAGE_OCCUPANTS, SwarmStatus};

const N: usize = 250;

/// Agent `sysid` of a 250-vehicle V: two news pages, five occupant pages.
fn agent250(sysid: u8) -> Agent {
    let slots = (1..=N as u8).map(Into::into).collect();
    Agent::new(
        open_v(N, 40.0, 1000.0),
        AgentConfig::new(sysid.into(), slots),
    )
    .unwrap()
}

fn decode(m: &MavMessage) -> SwarmStatus {
    let MavMessage::V2_EXTENSION(d) = m else {
        panic!("{m:?}")
    };
    SwarmStatus::from_extension(d, N).unwrap()
}

#[test]
fn the_news_of_every_vehicle_crosses_in_pages_of_bounded_size() {
    let mut a = agent250(1);
    let mut b = agent250(2);
    a.set_ready(0.0, true);
    // Vehicle 1 has news of everyone, 0.3 s old; vehicle 2 of nobody.
    for v in 1..N {
        a.news[v].t = 0.7;
    }
    let s1 = a.swarm_status(1.0).unwrap();
    let p1 = decode(&s1);
    assert_eq!((p1.ages_from(), p1.ages_ds.len()), (0, PAGE_AGES));
    assert!(p1.occupant.is_empty(), "no occupants while all agree");
    b.handle_peer(1.01, &peer(1), &s1);
    assert!(b.news[PAGE_AGES - 1].t > 0.0);
    assert_eq!(
        b.news[PAGE_AGES].t,
        f64::NEG_INFINITY,
        "not in the first page"
    );
    let s2 = a.swarm_status(1.1).unwrap();
    assert_eq!(decode(&s2).ages_from(), PAGE_AGES);
    b.handle_peer(1.11, &peer(1), &s2);
    // Every vehicle now, as of 0.7 s less the relay's rounding and one unit in flight.
    for v in 2..N {
        let t = b.news[v].t;
        assert!((0.45..=0.7).contains(&t), "vehicle {v}: {t}");
    }
    // The cursor wraps.
    assert_eq!(decode(&a.swarm_status(1.2).unwrap()).ages_from(), 0);
    let mut buf = Vec::new();
    crate::proto::encode(peer(1), &s1, &mut buf);
    assert!(buf.len() <= 12 + 249 + 13, "{} bytes", buf.len());
}

#[test]
fn a_disagreement_in_a_large_formation_is_settled_from_gathered_pages() {
    let mut a = agent250(1);
    let mut b = agent250(2);
    for ag in [&mut a, &mut b] {
        ag.set_ready(0.0, true);
        ag.started = true;
        ag.started_at = Some(0.0);
    }
    // Vehicle 2 holds an assignment with two vehicles swapped (the same vehicles placed):
    // vehicle 1's, the identity, is the smaller list.
    let mut swapped: Vec<u16> = (0..N as u16).collect();
    swapped.swap(200, 201);
    b.adopt(&swapped, 3);
    assert_ne!(a.repair.digest, b.repair.digest);
    let pages = N.div_ceil(PAGE_OCCUPANTS);
    let mut settled_at = None;
    for k in 0..4 * pages {
        let t = 1.0 + 0.1 * k as f64;
        let sa = a.swarm_status(t).unwrap();
        let sb = b.swarm_status(t + 0.05).unwrap();
        if k > 0 {
            // Each pages its list while it hears the other's differ.
            assert!(!decode(&sb).occupant.is_empty() || b.repair.digest == a.repair.digest);
        }
        b.handle_peer(t + 0.01, &peer(1), &sa);
        a.handle_peer(t + 0.06, &peer(2), &sb);
        if settled_at.is_none() && a.repair.occupant == b.repair.occupant {
            settled_at = Some(k);
        }
    }
    let k = settled_at.expect("the two never agreed");
    // The first status only tells the digests apart; then five pages of 50 slots.
    assert!(k <= pages + 2, "settled after {k} statuses");
    assert_eq!(b.repair.occupant, (0..N as u16).collect::<Vec<_>>());
    assert_eq!(b.repair.epoch, 3, "the adopted epoch is the larger");
    assert!(b.repair.disagreements >= 1);
    // Agreed again: the statuses carry news only.
    let s = decode(&a.swarm_status(20.0).unwrap());
    assert!(s.occupant.is_empty());
    assert_eq!(s.ages_ds.len(), PAGE_AGES.min(N - s.ages_from()));
}

/// Vehicle 1, holding the identity assignment with vehicles 10 and 11 swapped, hears
/// vehicle 2's occupant pages: page k from `lists[k % 2]`, all under `digest`. Returns
/// whether it adopted a list.
fn hears_pages(lists: [&[u16]; 2], digest: u32) -> bool {
    let mut a = agent250(1);
    a.started = true;
    let mut ours: Vec<u16> = (0..N as u16).collect();
    ours.swap(10, 11);
    a.adopt(&ours, 0);
    for (k, from) in (0..N).step_by(PAGE_OCCUPANTS).enumerate() {
        let st = SwarmStatus {
            started: true,
            flying: true,
            adrift: false,
            arrived: false,
            epoch: 9,
            sigma: 0.0,
            speed: 0.0,
            scale: 1.0,
            ages_ds: vec![],
            occupant: lists[k % 2][from..from + PAGE_OCCUPANTS].to_vec(),
            page: Some(crate::gossip::Page {
                n: N,
                ages_from: 0,
                occupant_from: from,
                digest,
            }),
        };
        a.handle_peer(1.0 + 0.1 * k as f64, &peer(2), &st.to_message());
    }
    a.repair.occupant != ours
}

#[test]
fn only_a_gathered_list_that_matches_its_digest_is_adopted() {
    let identity: Vec<u16> = (0..N as u16).collect();
    let mut other = identity.clone();
    other.swap(60, 61);
    let digest = crate::gossip::occupant_digest(&identity);
    // The identity, smaller than ours, page by page: adopted.
    assert!(hears_pages([&identity, &identity], digest));
    // Every other page from another list (slots 50-99 of it), under the identity's
    // digest: complete, smaller than ours, but not the list the digest names.
    assert!(!hears_pages([&identity, &other], digest));
}

#[test]
fn a_formation_too_deep_for_the_status_is_warned_of() {
    // The scale scenarios' radio (-4 dBm: R_c 198 m) and 40 m spacing.
    let mut m = open_v(3, 40.0, 1000.0).mission.clone();
    m.channel.uav_power_dbm = -4.0;
    m.shape = Shape::Line;
    m.uavs = 250;
    assert_eq!(m.gossip_depth_warning(10.0), None);
    m.uavs = 1000;
    let w = m
        .gossip_depth_warning(10.0)
        .expect("a 40 km line is too deep");
    assert!(w.contains("1000-vehicle") && w.contains("25.4 s"), "{w}");
    m.shape = Shape::Grid;
    assert_eq!(m.gossip_depth_warning(10.0), None);
}
