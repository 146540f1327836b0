//! The companion's failsafes on virtual time: one [`Companion`] (the code the daemon runs)
//! beside the SITL's FC personality and vehicle model, over encoded MAVLink, stepped at
//! 100 Hz. Each test breaks one link (FC silent, positions stale or absurd, the pilot
//! takes over, every peer silent) and watches what the companion sends its FC.
//!
//! These were process tests over loopback UDP in real time (tests/e2e/failsafe.rs keeps the
//! FC-link and kill -9 cases end to end); here each runs in milliseconds and exactly.

use cmufc_core::companion::{Companion, CompanionConfig, Dest, Link, LinkCounters, Notice};
use cmufc_core::fc_session::Phase;
use cmufc_core::fence::FenceConfig;
use cmufc_core::formation::{Shape, Topology};
use cmufc_core::geo::{GeoOrigin, ne};
use cmufc_core::law::LawContext;
use cmufc_core::mission::{Controller, Mission};
use cmufc_core::params::{ChannelParams, LawParams};
use cmufc_core::proto::{self, COMP_AUTOPILOT, COMP_ONBOARD, MavHeader, MavMessage};
use cmufc_core::swarm_id::bank0;
use cmufc_core::tlog::Decision;
use cmufc_sitl::personality::{ApMode, FcConfig, FlightController, Mode, Px4Mode};
use cmufc_sitl::scenario::VehicleSpec;
use cmufc_sitl::vehicle::Vehicle;
use mavlink::dialects::ardupilotmega::{
    GLOBAL_POSITION_INT_DATA, HEARTBEAT_DATA, MavAutopilot, MavCmd, MavModeFlag, MavState, MavType,
};
use std::sync::Arc;

const DT: f64 = 0.01;

/// What the FC link does in a phase of a test.
#[derive(Clone, Copy, Default)]
struct Faults {
    /// Nothing crosses the FC link, either way (FC link dead).
    silent: bool,
    /// Heartbeats cross, positions do not.
    no_position: bool,
    /// Positions replaced by absurd ones (null island).
    bad_position: bool,
}

/// What the companion sent its FC during a phase.
#[derive(Default, Debug)]
struct Seen {
    setpoints: u32,
    /// Setpoints with a non-zero velocity.
    moving_setpoints: u32,
    /// DO_SET_MODE (param2, param3).
    set_mode: Vec<(f32, f32)>,
    /// Every setpoint: the vehicle's true position (NED, m) when it was sent, and its
    /// velocity (NED, m/s).
    sent: Vec<([f64; 3], [f64; 3])>,
    /// `FENCE` decisions logged (1: a breach began, 0: it ended).
    fence_decisions: Vec<bool>,
    /// Every HEARTBEAT to the peers: when, s, and its `system_status`.
    peer_heartbeats: Vec<(f64, MavState)>,
}

/// A vehicle: FC personality, vehicle model and companion, on one virtual clock.
struct Bench {
    t: f64,
    fc: FlightController,
    veh: Vehicle,
    comp: Companion,
    origin: GeoOrigin,
    seq: u8,
    /// Every console line the companion printed.
    log: String,
}

fn mission(uavs: usize) -> Mission {
    Mission {
        origin: GeoOrigin {
            lat_deg: 47.397742,
            lon_deg: 8.545594,
            alt_m: 488.0,
        },
        altitude_m: 4.0,
        start: ne(0.0, 0.0),
        target: ne(0.0, 2000.0),
        uavs,
        shape: Shape::V,
        topology: Topology::Tree,
        spacing_m: 30.0,
        min_spacing_m: 20.0,
        obstacles: vec![],
        interferers: vec![],
        arrival_radius_m: 5.0,
        controller: Controller::Cmufc,
        law: LawParams::default(),
        channel: ChannelParams::default(),
        homes: Vec::new(),
        sense_interference: false,
    }
}

impl Bench {
    /// Vehicle 1 of `slots`, as the daemon configures it with `auto_arm = true` and
    /// `timeouts.peer_lost_s = 2`.
    fn new(fc: FcConfig, slots: Vec<u8>) -> Self {
        Self::with_fence(fc, slots, FenceConfig::default())
    }

    /// [`Bench::new`] with `fence`.
    fn with_fence(fc: FcConfig, slots: Vec<u8>, fence: FenceConfig) -> Self {
        Self::with_fence_law(fc, slots, fence, LawParams::default())
    }

    /// [`Bench::with_fence`] with `law`.
    fn with_fence_law(fc: FcConfig, slots: Vec<u8>, fence: FenceConfig, law: LawParams) -> Self {
        let mut m = mission(slots.len());
        m.law = law;
        let ctx = Arc::new(LawContext::new(&m).unwrap());
        let mut cfg = CompanionConfig::new(1u8.into(), bank0(&slots), m.altitude_m);
        cfg.session.auto_arm = true;
        cfg.session.position_timeout_s = cfg.agent.own_timeout_s;
        cfg.peer_lost_s = 2.0;
        cfg.fence = fence;
        Self {
            t: 0.0,
            fc: FlightController::new(fc),
            // The ideal vehicle: these benches test the companion's logic. (On the fitted PX4
            // the fence test below ends 1.0 m outside: its slow tail outlasts the look-ahead,
            // docs/security.md.)
            veh: Vehicle::new(
                1,
                [0.0; 3],
                VehicleSpec {
                    model: cmufc_sitl::dynamics::ModelKind::Ideal,
                    ..VehicleSpec::default()
                },
            ),
            comp: Companion::new(ctx, cfg).unwrap(),
            origin: m.origin,
            seq: 0,
            log: String::new(),
        }
    }

    /// One FC message across the FC link, as bytes.
    fn fc_frame(&mut self, msg: &MavMessage) {
        let mut b = Vec::new();
        let h = MavHeader {
            system_id: 1,
            component_id: COMP_AUTOPILOT,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        proto::encode(h, msg, &mut b);
        let (f, _) = proto::decode(&b).unwrap();
        let _ = self.comp.handle(self.t, Link::Fc, &f.header, &f.msg);
    }

    /// A peer frame from (`sysid`, onboard).
    fn peer_frame(&mut self, sysid: u8, seq: u8, msg: &MavMessage) {
        let h = MavHeader {
            system_id: u32::from(sysid),
            component_id: COMP_ONBOARD,
            sequence: seq,
        };
        let _ = self.comp.handle(self.t, Link::Peers, &h, msg);
    }

    /// Runs `secs` of virtual time with `faults`, calling `peers` every step; stops early
    /// when `until` holds.
    fn run(
        &mut self,
        secs: f64,
        faults: Faults,
        mut peers: impl FnMut(&mut Self),
        until: impl Fn(&Self) -> bool,
    ) -> Seen {
        let mut seen = Seen::default();
        let end = self.t + secs;
        while self.t < end && !until(self) {
            self.t += DT;
            let d = self.fc.velocity_demand(self.t).unwrap_or([0.0; 3]);
            self.veh.track(d, DT);
            for m in self
                .fc
                .poll(self.t, self.veh.pos, self.veh.vel, &self.origin)
            {
                let is_pos = matches!(
                    m,
                    MavMessage::GLOBAL_POSITION_INT(_) | MavMessage::LOCAL_POSITION_NED(_)
                );
                if faults.silent || (is_pos && faults.no_position) {
                    continue;
                }
                match (faults.bad_position, m) {
                    (true, MavMessage::GLOBAL_POSITION_INT(mut d)) => {
                        (d.lat, d.lon) = (0, 0);
                        self.fc_frame(&MavMessage::GLOBAL_POSITION_INT(d));
                    }
                    (_, m) => self.fc_frame(&m),
                }
            }
            peers(self);
            if self.comp.pass_due(self.t) {
                self.comp.poll(self.t);
            }
            while let Some(n) = self.comp.poll_notice() {
                let (Notice::Info(s) | Notice::Warn(s)) = n;
                self.log.push_str(&s);
                self.log.push('\n');
            }
            while let Some(tx) = self.comp.poll_transmit() {
                if tx.dest == Dest::Log
                    && let Some(Decision::Fence(b)) = Decision::from_msg(&tx.msg)
                {
                    seen.fence_decisions.push(b);
                }
                if let (Dest::Peers, MavMessage::HEARTBEAT(h)) = (tx.dest, &tx.msg) {
                    seen.peer_heartbeats.push((self.t, h.system_status));
                }
                if tx.dest != Dest::Fc {
                    continue;
                }
                match &tx.msg {
                    MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) => {
                        seen.setpoints += 1;
                        let v = [f64::from(sp.vx), f64::from(sp.vy), f64::from(sp.vz)];
                        seen.sent.push((self.veh.pos, v));
                        if sp.vx != 0.0 || sp.vy != 0.0 || sp.vz != 0.0 {
                            seen.moving_setpoints += 1;
                        }
                    }
                    MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_DO_SET_MODE => {
                        seen.set_mode.push((c.param2, c.param3))
                    }
                    _ => {}
                }
                if faults.silent {
                    continue;
                }
                let h = MavHeader {
                    system_id: 1,
                    component_id: COMP_ONBOARD,
                    sequence: 0,
                };
                for r in self.fc.handle(self.t, &h, &tx.msg) {
                    self.fc_frame(&r);
                }
            }
        }
        seen
    }

    /// Brings the companion to formation flight: its mode, armed, at 4 m, streaming.
    fn fly_formation(&mut self, peers: impl FnMut(&mut Self) + Copy) {
        self.run(60.0, Faults::default(), peers, |b| {
            b.fc.armed() && b.fc.in_offboard_or_guided() && -b.veh.pos[2] > 3.5
        });
        assert!(
            self.fc.armed() && self.fc.in_offboard_or_guided(),
            "never flew: mode {}\n{}",
            self.fc.mode_name(),
            self.log
        );
        // A few seconds of formation flight.
        let s = self.run(2.0, Faults::default(), peers, |_| false);
        assert!(
            s.setpoints >= 30,
            "setpoints while flying: {s:?}\n{}",
            self.log
        );
        assert_eq!(*self.comp.phase(), Phase::Flying);
    }
}

fn alone(_: &mut Bench) {}
fn never(_: &Bench) -> bool {
    false
}

#[test]
fn fc_link_lost_stops_commanding_and_never_takes_over_again() {
    for fc in [FcConfig::px4(1), FcConfig::ardupilot(1)] {
        let mut b = Bench::new(fc, vec![1]);
        b.fly_formation(alone);
        // When the FC goes silent for longer than the FC heartbeat timeout (3 s)
        let silent = Faults {
            silent: true,
            ..Default::default()
        };
        b.run(4.0, silent, alone, never);
        // Then, once it is back, the companion commands nothing and does not re-enter its
        // mode.
        let after = b.run(3.0, Faults::default(), alone, never);
        assert_eq!(after.setpoints, 0, "{after:?}\n{}", b.log);
        assert!(after.set_mode.is_empty(), "{after:?}");
        assert_eq!(*b.comp.phase(), Phase::FcLost);
        assert!(b.log.contains("no FC HEARTBEAT"), "{}", b.log);
    }
}

#[test]
fn stale_or_absurd_own_position_gives_no_setpoint() {
    let mut b = Bench::new(FcConfig::px4(1), vec![1]);
    b.fly_formation(alone);
    // Heartbeats continue, positions stop: after the position timeout (0.3 s) only
    // zero-velocity holds go out, for `stale_hold_s` (1 s); then nothing.
    let no_position = Faults {
        no_position: true,
        ..Default::default()
    };
    let s = b.run(1.5, no_position, alone, never);
    // At 20 Hz, 0.3 s of formation setpoints from the last fresh position at most.
    assert!(
        s.moving_setpoints <= 7,
        "moving setpoints from stale data: {s:?}\n{}",
        b.log
    );
    assert!(
        s.setpoints > s.moving_setpoints,
        "no zero-velocity hold: {s:?}"
    );
    let s = b.run(2.0, no_position, alone, never);
    assert_eq!(s.setpoints, 0, "{s:?}\n{}", b.log);
    // Positions at (0, 0) lat/lon are refused at the boundary: still nothing.
    let bad = Faults {
        bad_position: true,
        ..Default::default()
    };
    let s = b.run(2.0, bad, alone, never);
    assert_eq!(s.setpoints, 0, "{s:?}");
    // Good positions again: the companion must not re-enter OFFBOARD on its own (PX4 left
    // it after 1 s without setpoints; that is the pilot's or the FC's decision now).
    let s = b.run(2.0, Faults::default(), alone, never);
    assert!(
        s.set_mode.iter().all(|&(m, _)| m != 6.0),
        "re-entered OFFBOARD on its own: {s:?}"
    );
    assert!(b.log.contains("formation setpoints paused"), "{}", b.log);
}

#[test]
fn pilot_switching_out_of_offboard_or_guided_ends_commanding_for_good() {
    for (fc, pilot, name, ours) in [
        (
            FcConfig::px4(1),
            Mode::Px4(Px4Mode::Posctl),
            "POSCTL",
            "OFFBOARD",
        ),
        (
            FcConfig::ardupilot(1),
            Mode::Ap(ApMode::Loiter),
            "LOITER",
            "GUIDED",
        ),
    ] {
        let mut b = Bench::new(fc, vec![1]);
        b.fly_formation(alone);
        // When the pilot takes over
        let now = b.t;
        assert!(b.fc.pilot_set_mode(now, pilot));
        b.run(1.0, Faults::default(), alone, never);
        // Then the companion stops commanding and never asks for its mode again.
        let s = b.run(3.0, Faults::default(), alone, never);
        assert_eq!(s.setpoints, 0, "{name}: {s:?}\n{}", b.log);
        assert!(s.set_mode.is_empty(), "{s:?}");
        assert_eq!(b.fc.mode_name(), name);
        assert_eq!(*b.comp.phase(), Phase::PilotOverride);
        assert!(
            b.log.contains(&format!("left {ours} for {name}"))
                && b.log.contains("will not take control back"),
            "{}",
            b.log
        );
    }
}

/// Vehicle 2 on the peer network: a position 30 m behind and a heartbeat saying its
/// companion flies the formation, at 10 Hz.
fn peer_two(b: &mut Bench) {
    let k = (b.t / DT).round() as u64;
    if !k.is_multiple_of(10) {
        return;
    }
    let (lat, lon, alt) = b.origin.to_mavlink_int([-21.0, -21.0, -4.0]);
    let seq = (k / 5) as u8;
    b.peer_frame(
        2,
        seq,
        &MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
            time_boot_ms: (b.t * 1000.0) as u32,
            lat,
            lon,
            alt,
            relative_alt: 4000,
            ..Default::default()
        }),
    );
    b.peer_frame(
        2,
        seq.wrapping_add(1),
        &MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0b10,
            mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        }),
    );
}

#[test]
fn the_peer_heartbeat_goes_at_1_hz_and_at_once_when_it_changes() {
    let mut b = Bench::new(FcConfig::px4(1), vec![1, 2]);
    b.fly_formation(peer_two);
    // While it says the same: MAVLink's 1 Hz, not the 10 Hz of the peer period.
    let s = b.run(10.0, Faults::default(), peer_two, never);
    let hb = &s.peer_heartbeats;
    assert!((9..=11).contains(&hb.len()), "{hb:?}");
    assert!(
        hb.iter().all(|h| h.1 == MavState::MAV_STATE_ACTIVE),
        "{hb:?}"
    );
    for w in hb.windows(2) {
        assert!((0.95..=1.05).contains(&(w[1].0 - w[0].0)), "{hb:?}");
    }
    // When the pilot takes over, the companion says STANDBY at once, in every peer period
    // for a quarter of a second, then at 1 Hz again.
    let now = b.t;
    assert!(b.fc.pilot_set_mode(now, Mode::Px4(Px4Mode::Posctl)));
    let s = b.run(4.0, Faults::default(), peer_two, never);
    let hb = &s.peer_heartbeats;
    let first = hb
        .iter()
        .find(|h| h.1 == MavState::MAV_STATE_STANDBY)
        .unwrap_or_else(|| panic!("no STANDBY: {hb:?}\n{}", b.log))
        .0;
    let burst = hb.iter().filter(|h| h.0 >= first && h.0 < first + 0.25);
    assert!(burst.count() >= 3, "{hb:?}");
    let later = hb
        .iter()
        .filter(|h| h.0 >= first + 0.3 && h.0 < first + 3.3);
    assert_eq!(later.count(), 3, "{hb:?}");
    assert!(
        hb.iter()
            .all(|h| h.0 < first || h.1 == MavState::MAV_STATE_STANDBY)
    );
}

#[test]
fn all_peers_lost_runs_the_configured_failsafe() {
    // Vehicle 1 of [1, 2]; vehicle 2 talks on the peer network, then goes silent.
    let mut b = Bench::new(FcConfig::px4(1), vec![1, 2]);
    b.fly_formation(peer_two);
    let s = b.run(2.0, Faults::default(), peer_two, never);
    assert!(s.setpoints > 20, "{s:?}");
    assert!(!b.log.contains("all peers lost"), "{}", b.log);
    // When the only peer goes silent for longer than peer_lost_s (2 s)
    let s = b.run(5.0, Faults::default(), alone, never);
    // Then the companion runs failsafe.all_peers_lost (hold: PX4 AUTO.LOITER = 4, 3).
    assert!(s.set_mode.contains(&(4.0, 3.0)), "{s:?}\n{}", b.log);
    assert!(b.log.contains("all peers lost"), "{}", b.log);
    assert_eq!(b.fc.mode_name(), "AUTO.LOITER");
}

#[test]
fn a_companion_takes_off_from_the_ground_through_streams_mode_and_arming() {
    for fc in [FcConfig::px4(1), FcConfig::ardupilot(1)] {
        let mut b = Bench::new(fc, vec![1]);
        assert_eq!(*b.comp.phase(), Phase::WaitHeartbeat);
        assert!(!b.fc.armed());
        b.fly_formation(alone);
        assert!(b.t < 30.0, "take-off took {} s\n{}", b.t, b.log);
        // The climb ends within the tolerance of H = 4 m.
        assert!((-b.veh.pos[2] - 4.0).abs() < 1.5, "{:?}", b.veh.pos);
    }
}

#[test]
fn passes_fall_due_on_an_own_position_or_the_schedule_and_a_bad_rate_is_refused() {
    let mut b = Bench::new(FcConfig::px4(1), vec![1]);
    // Before the first pass: due at once.
    assert_eq!(b.comp.poll_timeout(), 0.0);
    b.comp.poll(0.0);
    while b.comp.poll_transmit().is_some() {}
    // Then at the latest MAX_PASS_INTERVAL_S later, and not before.
    let next = b.comp.poll_timeout();
    assert!(
        next > 0.0 && next <= cmufc_core::companion::MAX_PASS_INTERVAL_S,
        "{next}"
    );
    assert!(!b.comp.pass_due(next / 2.0));
    // An own FC position makes a pass due at once.
    let (lat, lon, alt) = b.origin.to_mavlink_int([0.0, 0.0, 0.0]);
    b.t = 0.01;
    b.fc_frame(&MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
        time_boot_ms: 10,
        lat,
        lon,
        alt,
        ..Default::default()
    }));
    assert!(b.comp.pass_due(0.01));
    // A configuration with a non-finite or zero rate is refused.
    let m = mission(1);
    let ctx = Arc::new(LawContext::new(&m).unwrap());
    for bad in [0.0, f64::NAN, -5.0] {
        let mut cfg = CompanionConfig::new(1u8.into(), bank0(&[1]), 4.0);
        cfg.control_hz = bad;
        assert!(Companion::new(ctx.clone(), cfg).is_err(), "{bad}");
    }
}

/// A phantom "vehicle 2" on the peer network, always `offset` (north, east, m) from where
/// vehicle 1 really is, at 10 Hz: the spoofer of issue 19.
fn phantom(b: &mut Bench, offset: [f64; 2]) {
    let k = (b.t / DT).round() as u64;
    if !k.is_multiple_of(10) {
        return;
    }
    let p = b.veh.pos;
    let (lat, lon, alt) = b
        .origin
        .to_mavlink_int([p[0] + offset[0], p[1] + offset[1], p[2]]);
    let seq = (k / 5) as u8;
    b.peer_frame(
        2,
        seq,
        &MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
            time_boot_ms: (b.t * 1000.0) as u32,
            lat,
            lon,
            alt,
            relative_alt: 4000,
            ..Default::default()
        }),
    );
    b.peer_frame(
        2,
        seq.wrapping_add(1),
        &MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0b10,
            mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        }),
    );
}

/// The corridor of the bench mission for a fence with `margin_m`: the route east 2000 m.
fn narrow_fence(margin_m: f64) -> FenceConfig {
    FenceConfig {
        margin_m,
        ..FenceConfig::default()
    }
}

/// Flies vehicle 1 of [1, 2] with a phantom vehicle 2 always 8 m north of it for `secs`;
/// returns what the companion sent and the bench. The bound on the safety layer's push is
/// off (a test of the fence alone).
fn chased(fence: FenceConfig, secs: f64) -> (Seen, Bench) {
    let law = LawParams {
        safety_push_max_m: 1e5,
        ..LawParams::default()
    };
    let mut b = Bench::with_fence_law(FcConfig::px4(1), vec![1, 2], fence, law);
    b.fly_formation(peer_two);
    let chase = |b: &mut Bench| phantom(b, [8.0, 0.0]);
    let s = b.run(secs, Faults::default(), chase, never);
    (s, b)
}

#[test]
fn a_phantom_that_chases_a_vehicle_cannot_push_it_out_of_the_mission_fence() {
    // Given vehicle 1 of two, a corridor 50 m beyond the formation's extent on each side of
    // the route, and a phantom vehicle 2 that stays 8 m north of vehicle 1 wherever it goes
    // (the spoofer): the safety layer flees it, south, for as long as it follows.
    let margin = 50.0;
    // Without the fence the vehicle is chased out of the corridor: the test can fail.
    let (_, free) = chased(FenceConfig::absent(), 40.0);
    let fence = cmufc_core::fence::Fence::new(
        &narrow_fence(margin),
        cmufc_core::fence::MissionShape {
            route: &[ne(0.0, 0.0), ne(0.0, 2000.0)],
            extent_m: 0.0,
            altitude_m: 4.0,
        },
    )
    .unwrap()
    .unwrap();
    let p = free.veh.pos;
    assert!(
        fence.signed_distance(ne(p[0], p[1])) < -100.0,
        "the phantom did not push the unfenced vehicle out: {p:?}"
    );
    // When the companion flies the fence
    let (s, b) = chased(narrow_fence(margin), 40.0);
    let f = b.comp.fence().expect("a fence").clone();
    // Then every setpoint's stopping point, from where the vehicle was, is inside the fence
    // (within 1 m: the companion's own position is up to one 50 Hz FC sample old, 0.6 m at
    // 30 m/s). `fence` looks ahead with `[fence]`'s figures; the companion's with its
    // vehicle's own envelope where that is longer (`Fence::assume`), so farther along the
    // same way, in the same convex corridor.
    let mut closest = f64::INFINITY;
    for (pos, v) in &s.sent {
        let at = ne(pos[0], pos[1]);
        let stop = fence.stopping_point(at, ne(v[0], v[1]));
        assert!(
            f.signed_distance(stop) >= -1.0,
            "setpoint {v:?} at {pos:?} stops at {stop}, outside\n{}",
            b.log
        );
        closest = closest.min(f.signed_distance(at));
    }
    // and the vehicle itself never left it, though it was pushed to its edge
    assert!(
        (-0.5..5.0).contains(&closest),
        "closest to the edge: {closest} m"
    );
    let p = b.veh.pos;
    assert!(f.signed_distance(ne(p[0], p[1])) >= -0.5, "{p:?}");
    eprintln!(
        "unfenced: ended at N {:.0} E {:.0} m; fenced: N {:.1} E {:.0} m, closest to the edge {closest:.2} m, {:?}",
        free.veh.pos[0],
        free.veh.pos[1],
        p[0],
        p[1],
        b.comp.stats()
    );
    // and the fence's work is counted and announced, and no breach happened.
    assert!(b.comp.stats().fence_cut > 100, "{:?}", b.comp.stats());
    assert_eq!(b.comp.stats().fence_breaches, 0);
    assert!(b.log.contains("mission fence: command cut by"), "{}", b.log);
}

#[test]
fn a_phantom_that_keeps_chasing_turns_into_a_hold_and_an_alarm() {
    // Given vehicle 1 of two with no fence and the default bound on the safety layer's push
    // (100 m), chased by a phantom vehicle 2 8 m north of it wherever it goes
    // (it jumps there when the genuine vehicle 2 falls silent: refused as implausible, then
    // believed once vehicle 2 has been silent for ALARM_CLEAR_S)
    let mut b = Bench::with_fence(FcConfig::px4(1), vec![1, 2], FenceConfig::absent());
    b.fly_formation(peer_two);
    let chase = |b: &mut Bench| phantom(b, [8.0, 0.0]);
    b.run(40.0, Faults::default(), chase, never);
    // Then it is pushed no farther than the bound plus its stopping distance, and holds.
    let out = b.comp.last_output().expect("a step");
    let pushed = out.pushed_m;
    assert!(out.push_hold && (100.0..180.0).contains(&pushed), "{out:?}");
    let speed = b.veh.vel[0].hypot(b.veh.vel[1]);
    assert!(speed < 0.5, "still moving at {speed} m/s");
    // And the hold is counted, logged and announced.
    assert_eq!(b.comp.stats().push_holds, 1, "{:?}", b.comp.stats());
    assert!(b.log.contains("SAFETY BOUND: pushed"), "{}", b.log);
    eprintln!("pushed {pushed:.1} m, then held; {:?}", b.comp.stats());
}

#[test]
fn outside_the_fence_the_companion_holds_flies_back_in_only_and_alarms() {
    // Given vehicle 1 flying the formation inside a corridor 50 m beyond its extent, with
    // the phantom chasing it south
    let mut b = Bench::with_fence(FcConfig::px4(1), vec![1, 2], narrow_fence(50.0));
    b.fly_formation(peer_two);
    let f = b.comp.fence().unwrap().clone();
    let chase = |b: &mut Bench| phantom(b, [8.0, 0.0]);
    b.run(2.0, Faults::default(), chase, never);
    // When it is pushed 40 m outside the corridor (a gust, a pilot handing back)
    let hw = match &f.area {
        cmufc_core::fence::Area::Corridor { half_width_m, .. } => *half_width_m,
        a => panic!("{a:?}"),
    };
    b.veh.pos[0] = -(hw + 40.0);
    let s = b.run(3.0, Faults::default(), chase, never);
    // Then it holds: no setpoint moves it further out, none is faster than return_mps
    // (2 m/s), and those that move it point back in (north, toward the route).
    let outside: Vec<_> = s
        .sent
        .iter()
        .filter(|(p, _)| f.signed_distance(ne(p[0], p[1])) < -1.0)
        .collect();
    assert!(outside.len() > 20, "{}", outside.len());
    for (p, v) in &outside {
        let speed = v[0].hypot(v[1]);
        assert!(speed <= 2.0 + 1e-6 && v[0] >= -1e-6, "{v:?} at {p:?}");
    }
    // And the breach is counted, logged and announced (rate-limited: once in 3 s).
    assert_eq!(b.comp.stats().fence_breaches, 1, "{:?}", b.comp.stats());
    assert_eq!(s.fence_decisions, [true]);
    assert_eq!(b.log.matches("FENCE BREACH: ").count(), 1, "{}", b.log);
    assert!(
        b.log.contains("m outside the mission fence; holding"),
        "{}",
        b.log
    );
    // And the pilot's override stays final: the companion stops commanding at once.
    let now = b.t;
    assert!(b.fc.pilot_set_mode(now, Mode::Px4(Px4Mode::Posctl)));
    b.run(1.0, Faults::default(), chase, never);
    let s = b.run(2.0, Faults::default(), chase, never);
    assert_eq!(s.setpoints, 0, "{s:?}");
}

/// The start warning (an unsigned peer link) reaches the GCS once: as STATUSTEXT to the FC,
/// in the first pass after the FC's first HEARTBEAT, and not before (on a `udpin` link a
/// reply has nowhere to go until the FC has spoken).
#[test]
fn the_start_warning_goes_to_the_fc_once_after_its_first_heartbeat() {
    let texts = |b: &mut Bench| {
        let mut n = Vec::new();
        while let Some(tx) = b.comp.poll_transmit() {
            if let (Dest::Fc, MavMessage::STATUSTEXT(s)) = (tx.dest, &tx.msg) {
                n.push(s.text.to_str().unwrap_or("").to_string());
            }
        }
        n
    };
    let m = mission(1);
    let mut cfg = CompanionConfig::new(1u8.into(), bank0(&[1]), m.altitude_m);
    cfg.start_warning = Some("peer link UNSIGNED".into());
    let mut b = Bench::new(FcConfig::px4(1), vec![1]);
    b.comp = Companion::new(Arc::new(LawContext::new(&m).unwrap()), cfg).unwrap();
    // Passes before the FC is heard: nothing.
    for k in 1..=5 {
        b.t = f64::from(k) * 0.1;
        b.comp.poll(b.t);
    }
    assert!(texts(&mut b).is_empty());
    let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
        system_status: MavState::MAV_STATE_STANDBY,
        ..HEARTBEAT_DATA::default()
    });
    let mut said = Vec::new();
    for k in 6..=30 {
        b.t = f64::from(k) * 0.1;
        b.fc_frame(&hb);
        b.comp.poll(b.t);
        said.extend(texts(&mut b));
    }
    let warnings: Vec<_> = said.iter().filter(|s| s.contains("UNSIGNED")).collect();
    assert_eq!(warnings.len(), 1, "{said:?}");
}

#[test]
fn the_safety_layer_brakes_no_harder_than_the_fc_parameters_allow() {
    use cmufc_core::braking::FC_LATENCY_S;
    // ArduCopter's stock WPNAV_ACCEL 250 cm/s² and PSC_JERK_XY 5 m/s³ (the personality's
    // defaults): 2.5 m/s², lag 2 * 2.5 / 5 + latency. PX4's stock tilt (45°) gives more
    // braking than [law]'s 8 m/s², so [law] bounds it, and its velocity loop (P 1.8, I 0.4,
    // drag 0.67) the lag.
    let k = cmufc_core::fc_session::PX4_DRAG_PER_S;
    for (fc, brake, lag) in [
        (FcConfig::ardupilot(1), 2.5, 1.0 + FC_LATENCY_S),
        (
            FcConfig::px4(1),
            8.0,
            1.0 / (1.8 + k) + k / 0.4 + FC_LATENCY_S,
        ),
    ] {
        let mut b = Bench::new(fc, vec![1]);
        b.fly_formation(alone);
        let got = b.comp.braking();
        assert!(
            (got.brake - brake).abs() < 1e-9 && (got.lag_s - lag).abs() < 1e-6,
            "{got:?}\n{}",
            b.log
        );
        assert!(b.log.contains("FC parameters:"), "{}", b.log);
        // The law flies with it.
        assert_eq!(b.comp.agent().law_state().braking, got);
    }
    // An FC that answers no parameter: the conservative fallback, and a warning.
    let mut silent = FcConfig::px4(1);
    silent.params.clear();
    let mut b = Bench::new(silent, vec![1]);
    b.fly_formation(alone);
    let got = b.comp.braking();
    let unread = cmufc_core::companion::UNREAD_FC;
    assert!(
        got.brake <= unread.brake && got.lag_s >= unread.lag_s,
        "{got:?}"
    );
    assert!(b.log.contains("FC limits not read"), "{}", b.log);
}

/// The peer link's counters reach the GCS: one identity from two addresses as a CRITICAL
/// alarm (with an `ID_ALARM` record), said again while it lasts and ended after a quiet
/// spell; its signature refusals in the refusal texts.
#[test]
fn the_peer_links_two_sources_and_signature_refusals_reach_the_gcs() {
    let m = mission(2);
    let cfg = CompanionConfig::new(1u8.into(), bank0(&[1, 2]), m.altitude_m);
    let mut comp = Companion::new(Arc::new(LawContext::new(&m).unwrap()), cfg).unwrap();
    let (mut texts, mut alarms) = (Vec::new(), Vec::new());
    let mut link = LinkCounters::default();
    for k in 1..=400 {
        let t = f64::from(k) * 0.1;
        // From 5 s to 20 s: a forger under sysid 2 from another address, 10 frames/s, and
        // its unsigned frames refused.
        if (5.0..20.0).contains(&t) {
            link.two_sources += 1;
            link.two_sources_id = 2;
            link.auth.unsigned += 1;
        }
        comp.set_link_counters(link);
        comp.poll(t);
        while let Some(tx) = comp.poll_transmit() {
            match (tx.dest, &tx.msg) {
                (Dest::Fc, MavMessage::STATUSTEXT(s)) => {
                    texts.push((t, s.text.to_str().unwrap_or("").to_string()))
                }
                (Dest::Log, m) => {
                    if let Some(Decision::IdAlarm(id)) = Decision::from_msg(m) {
                        alarms.push((t, id));
                    }
                }
                _ => {}
            }
        }
    }
    let said = |what: &str| -> Vec<f64> {
        texts
            .iter()
            .filter(|(_, s)| s.contains(what))
            .map(|(t, _)| *t)
            .collect()
    };
    let raised = said("heard from two network");
    // Raised on the fifth frame, again after 10 s, over 10 s after the last.
    assert_eq!(raised.len(), 2, "{texts:?}");
    assert!(
        (raised[0] - 5.4).abs() < 0.05 && (raised[1] - 15.4).abs() < 0.05,
        "{raised:?}"
    );
    assert_eq!(alarms.len(), 1);
    assert_eq!(alarms[0].1, 2u8.into());
    assert_eq!(comp.stats().identity_alarms, 1);
    let over = said("from one address again");
    assert!(over.len() == 1 && (over[0] - 29.9).abs() < 0.15, "{over:?}");
    // The refusals: said when they moved, at most every 10 s.
    let refused = said("unsigned");
    assert!(refused.len() >= 2, "{texts:?}");
    assert!(
        refused.windows(2).all(|w| w[1] - w[0] >= 10.0 - 1e-9),
        "{refused:?}"
    );
}
