use super::*;

fn cfg() -> DaemonConfig {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("config/vehicle.example.toml");
    DaemonConfig::load(&p).unwrap()
}

fn args() -> CheckArgs {
    CheckArgs {
        config: "v.toml".into(),
        timeout: 10.0,
        allow_missing_peers: false,
        min_free_mb: 512,
        connect_timeout: 3.0,
    }
}

fn hb(ap: MavAutopilot, custom_mode: u32, armed: bool) -> HEARTBEAT_DATA {
    let mut base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
    if armed {
        base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
    }
    HEARTBEAT_DATA {
        custom_mode,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: ap,
        base_mode,
        system_status: MavState::MAV_STATE_STANDBY,
        mavlink_version: 3,
    }
}

/// A vehicle where everything is fine, at `now`.
fn healthy(cfg: &DaemonConfig, now: Instant) -> (FcObs, PeerObs, LogObs) {
    let mut fc = FcObs {
        open: Ok(()),
        frames: 1000,
        heartbeats: 5,
        last_hb: Some((now, hb(MavAutopilot::MAV_AUTOPILOT_PX4, 3 << 16, false))),
        ..FcObs::default()
    };
    let (lat, lon, alt) = cfg.mission.origin.to_mavlink_int([10.0, 20.0, 0.0]);
    fc.fix = Some((
        now,
        GLOBAL_POSITION_INT_DATA {
            lat,
            lon,
            alt,
            ..Default::default()
        },
    ));
    let t0 = now - Duration::from_secs(4);
    for s in &mut fc.streams {
        s.request = CmdOutcome::Acked(MavResult::MAV_RESULT_ACCEPTED);
        for k in 0..=200u32 {
            s.on_message(1000 + k * 20, t0 + Duration::from_millis(u64::from(k) * 20));
        }
    }
    let mut peers = PeerObs {
        open: Some(Ok(())),
        ..PeerObs::default()
    };
    for v in [2u8, 3, 4, 5] {
        peers.heard.insert(v.into(), 10);
    }
    let log = LogObs {
        dir: "/var/lib/cmufc/logs".into(),
        abs: "/var/lib/cmufc/logs".into(),
        enabled: true,
        writable: Ok(()),
        free_bytes: Some(10 << 30),
    };
    (fc, peers, log)
}

fn eval(
    cfg: &DaemonConfig,
    a: &CheckArgs,
    fc: &FcObs,
    peers: &PeerObs,
    log: &LogObs,
    now: Instant,
) -> Vec<Item> {
    evaluate(&Observed {
        cfg,
        route: (1800.0, false),
        fence: Ok(fence_of(cfg)),
        args: a,
        fc,
        peers,
        log,
        signing: &signed(),
        clock: ClockObs {
            unix_s: 1.8e9,
            kernel_synced: Some(true),
        },
        now,
        watched_s: 10.0,
    })
}

/// The signing of a vehicle whose formation key loaded and verifies its peers.
fn signed() -> SigningObs {
    let mut s = SigningObs {
        key_file: Some("/etc/cmufc/formation.key".into()),
        key: Some(Ok("1a2b3c4d".into())),
        link_id: 1,
        required: true,
        timestamp: Some(("/var/lib/cmufc/ts".into(), 42, Ok(()))),
        ..SigningObs::default()
    };
    s.auth.verified = 120;
    s
}

/// The fence the companion builds for `cfg`, on the straight route.
fn fence_of(cfg: &DaemonConfig) -> Option<cmufc_core::fence::Fence> {
    let m = cfg.mission();
    let f = cmufc_core::formation::Formation::new(m.shape, m.topology, m.uavs, m.spacing_m);
    cmufc_core::fence::Fence::new(
        &cfg.fence,
        cmufc_core::fence::MissionShape {
            route: &[m.start, m.target],
            extent_m: f.radius(),
            altitude_m: m.altitude_m,
        },
    )
    .unwrap()
}

fn status(items: &[Item], name: &str) -> Status {
    items.iter().find(|i| i.name == name).unwrap().status
}

#[test]
fn check_healthy_vehicle_is_ready() {
    let (c, a, now) = (cfg(), args(), Instant::now());
    let (fc, peers, log) = healthy(&c, now);
    let items = eval(&c, &a, &fc, &peers, &log, now);
    assert!(ready(&items), "{}", render(&items));
    assert_eq!(status(&items, "signing"), Status::Ok);
    assert_eq!(status(&items, "fence"), Status::Ok);
    assert_eq!(status(&items, "time sync"), Status::Warn);
    let text = render(&items);
    // The example's fence: the 1800 m route, the V's extent and 150 m each side.
    assert!(
        text.contains("route corridor 1800 m long (1 segment)") && text.contains("ceiling 130 m"),
        "{text}"
    );
    assert!(
        text.contains("PX4 (QUADROTOR), mode POSCTL, disarmed"),
        "{text}"
    );
    assert!(text.contains("GLOBAL_POSITION_INT 50.0 Hz"), "{text}");
    assert!(text.contains("22 m from [mission.origin]"), "{text}");
    assert!(text.ends_with("READY\n"), "{text}");
}

#[test]
fn check_each_fault_fails_its_item_with_a_reason() {
    let (c, a, now) = (cfg(), args(), Instant::now());
    let later = now + Duration::from_secs(5);
    type Fault = fn(&mut FcObs, &mut PeerObs, &mut LogObs);
    let cases: [(&str, &str, Fault); 8] = [
        ("FC heartbeat", "MAV_SYS_ID", |fc, _, _| {
            fc.last_hb = None;
            fc.other_autopilots.insert((2, 1));
        }),
        ("FC heartbeat", "wrong baud", |fc, _, _| {
            fc.last_hb = None;
            fc.frames = 0;
            fc.undecodable = 40;
        }),
        ("position", "without a fix", |fc, _, _| {
            fc.fix = None;
            fc.no_fix = 3;
        }),
        ("position", "wrong [mission.origin]", |fc, _, _| {
            let d = &mut fc.fix.as_mut().unwrap().1;
            d.lat += 10_000_000;
        }),
        ("streams", "LOCAL_POSITION_NED at 25.0 Hz", |fc, _, _| {
            let s = &mut fc.streams[1];
            let t0 = s.first.unwrap().1;
            s.restart();
            for k in 0..=100u32 {
                s.on_message(k * 40, t0 + Duration::from_millis(u64::from(k) * 40));
            }
        }),
        ("peers", "missing 4, 5", |_, p, _| {
            p.heard.remove(&4u8.into());
            p.heard.remove(&5u8.into());
        }),
        ("peers", "another node uses it", |_, p, _| {
            p.own_impostor = 3
        }),
        ("log folder", "only 100 MiB", |_, _, l| {
            l.free_bytes = Some(100 << 20)
        }),
    ];
    for (name, why, fault) in cases {
        let (mut fc, mut p, mut l) = healthy(&c, now);
        fault(&mut fc, &mut p, &mut l);
        let items = eval(&c, &a, &fc, &p, &l, now);
        let text = render(&items);
        assert_eq!(status(&items, name), Status::Fail, "{name}: {text}");
        assert!(!ready(&items));
        assert!(text.contains(why), "{name}: want {why:?} in\n{text}");
        assert!(text.contains("NOT READY: 1 failing item\n"), "{text}");
    }
    // Stale heartbeat and position: evaluated later without new data.
    let (fc, p, l) = healthy(&c, now);
    let items = eval(&c, &a, &fc, &p, &l, later);
    assert_eq!(status(&items, "FC heartbeat"), Status::Fail);
    assert_eq!(status(&items, "position"), Status::Fail);
}

#[test]
fn check_missing_peers_are_a_warning_when_allowed() {
    let (c, now) = (cfg(), Instant::now());
    let a = CheckArgs {
        allow_missing_peers: true,
        ..args()
    };
    let (fc, mut p, l) = healthy(&c, now);
    p.heard.clear();
    let items = eval(&c, &a, &fc, &p, &l, now);
    assert_eq!(status(&items, "peers"), Status::Warn);
    assert!(ready(&items));
    assert!(render(&items).contains("heard none of 4; missing 2, 3, 4, 5"));
}

#[test]
fn check_time_sync_compares_the_fc_unix_time() {
    let (c, a, now) = (cfg(), args(), Instant::now());
    let (mut fc, p, l) = healthy(&c, now);
    let local = 1_800_000_000_000_000u64;
    for (fc_us, want) in [
        (local - 200_000, Status::Ok),
        (local - 5_000_000, Status::Fail),
        (0, Status::Warn),
    ] {
        fc.system_time = Some((
            SYSTEM_TIME_DATA {
                time_unix_usec: fc_us,
                time_boot_ms: 1,
            },
            local,
        ));
        let items = eval(&c, &a, &fc, &p, &l, now);
        assert_eq!(status(&items, "time sync"), want, "{}", render(&items));
    }
    let items = evaluate(&Observed {
        cfg: &c,
        route: (1.0, false),
        fence: Ok(None),
        args: &a,
        fc: &fc,
        peers: &p,
        log: &l,
        signing: &SigningObs::default(),
        clock: ClockObs {
            unix_s: 1000.0,
            kernel_synced: None,
        },
        now,
        watched_s: 1.0,
    });
    assert_eq!(status(&items, "time sync"), Status::Fail);
}

#[test]
fn check_signing_row_reports_the_real_state() {
    let (c, a, now) = (cfg(), args(), Instant::now());
    let (fc, p, l) = healthy(&c, now);
    let row = |s: &SigningObs| {
        let items = evaluate(&Observed {
            cfg: &c,
            route: (1.0, false),
            fence: Ok(None),
            args: &a,
            fc: &fc,
            peers: &p,
            log: &l,
            signing: s,
            clock: ClockObs {
                unix_s: 1.8e9,
                kernel_synced: Some(true),
            },
            now,
            watched_s: 10.0,
        });
        items.into_iter().find(|i| i.name == "signing").unwrap()
    };
    // Off and accepted (signing.required = false): a warning that says so.
    let off = row(&SigningObs::default());
    assert_eq!(off.status, Status::Warn);
    assert!(
        off.detail
            .starts_with("off ([signing] key_file not set; accepted by signing.required = false)"),
        "{}",
        off.detail
    );
    // Off and required (the default): not ready, and the fix is named.
    let refused = row(&SigningObs {
        required: true,
        ..SigningObs::default()
    });
    assert_eq!(refused.status, Status::Fail);
    for fix in [
        "cmufc keygen --out /etc/cmufc/formation.key",
        "key_file",
        "required = false",
    ] {
        assert!(refused.detail.contains(fix), "{fix}: {}", refused.detail);
    }
    // On, all verified.
    let mut on = SigningObs {
        key_file: Some("/etc/cmufc/formation.key".into()),
        key: Some(Ok("1a2b3c4d".into())),
        link_id: 1,
        timestamp: Some(("/var/lib/cmufc/ts".into(), 42, Ok(()))),
        ..SigningObs::default()
    };
    on.auth.verified = 120;
    let ok = row(&on);
    assert_eq!(ok.status, Status::Ok, "{}", ok.detail);
    assert!(
        ok.detail.contains(
            "on: key /etc/cmufc/formation.key (id 1a2b3c4d), link id 1; peer frames verified 120"
        ),
        "{}",
        ok.detail
    );
    assert!(ok.detail.contains("(stored 42)"), "{}", ok.detail);
    // Refused frames from a member: a warning that names it.
    on.auth.unsigned = 7;
    on.auth.refused_from[0] |= 1 << 3;
    let warn = row(&on);
    assert_eq!(warn.status, Status::Warn);
    assert!(warn.detail.contains("unsigned 7"), "{}", warn.detail);
    assert!(
        warn.detail.contains("formation members 3"),
        "{}",
        warn.detail
    );
    // A key that does not load, or a timestamp folder that cannot be written: fail.
    let bad = SigningObs {
        key: Some(Err("signing.key_file k: permissions 0o644".into())),
        ..on.clone()
    };
    assert_eq!(row(&bad).status, Status::Fail);
    let ro = SigningObs {
        timestamp: Some(("/ro/ts".into(), 0, Err("read-only".into()))),
        ..on
    };
    assert_eq!(row(&ro).status, Status::Fail);
}

#[test]
fn check_probes_a_real_folder_and_refuses_proc() {
    let d = std::env::temp_dir().join(format!("cmufc-check-unit-{}", std::process::id()));
    assert_eq!(probe_writable(&d), Ok(()));
    assert!(free_bytes(&d).is_some_and(|b| b > 0));
    let _ = std::fs::remove_dir_all(&d);
    assert!(probe_writable(Path::new("/proc/cmufc-nope")).is_err());
}

#[test]
fn check_route_probe_needs_broadcast_for_a_broadcast_address() {
    let bind: SocketAddr = "0.0.0.0:0".parse().unwrap();
    let lo: SocketAddr = "127.0.0.1:14600".parse().unwrap();
    assert_eq!(
        probe_route(bind, lo, false),
        Ok(std::net::Ipv4Addr::LOCALHOST.into())
    );
    let bcast: SocketAddr = "255.255.255.255:14600".parse().unwrap();
    let e = probe_route(bind, bcast, false).unwrap_err();
    // Where no interface routes broadcast at all (a network namespace with only
    // loopback), the kernel says so before it checks SO_BROADCAST.
    assert!(
        e.contains("peers.broadcast = true") || e.contains("no route"),
        "{e}"
    );
}

#[test]
fn check_mode_names() {
    use MavAutopilot::*;
    assert_eq!(mode_name(MAV_AUTOPILOT_PX4, 6 << 16), "OFFBOARD");
    assert_eq!(
        mode_name(MAV_AUTOPILOT_PX4, 4 << 16 | 3 << 24),
        "AUTO.LOITER"
    );
    assert_eq!(mode_name(MAV_AUTOPILOT_ARDUPILOTMEGA, 4), "GUIDED");
    assert_eq!(mode_name(MAV_AUTOPILOT_ARDUPILOTMEGA, 0), "STABILIZE");
}

#[test]
fn check_compares_the_position_with_the_home_when_there_are_homes() {
    let (mut c, a, now) = (cfg(), args(), Instant::now());
    let probe = cmufc_core::law::LawContext::new(&c.mission()).unwrap();
    let n = c.mission.vehicles.len();
    let d = probe.mission.target - probe.mission.start;
    let mut homes = cmufc_core::assembly::row(n, 20.0, probe.mission.start, d.y.atan2(d.x));
    cmufc_core::assembly::order_homes(&mut homes, &probe.start_slots());
    c.mission.homes = homes.iter().map(|h| [h.x, h.y]).collect();
    let k = c
        .mission
        .vehicles
        .iter()
        .position(|&v| v == c.id())
        .unwrap();
    let at = |fc: &mut FcObs, north: f64, east: f64| {
        let (lat, lon, alt) = c.mission.origin.to_mavlink_int([north, east, 0.0]);
        if let Some((_, g)) = fc.fix.as_mut() {
            (g.lat, g.lon, g.alt) = (lat, lon, alt);
        }
    };
    let (mut fc, peers, log) = healthy(&c, now);
    for (off, want, says) in [
        (1.0, Status::Ok, "1.0 m from its home"),
        (5.0, Status::Warn, "set it down at its home"),
    ] {
        at(&mut fc, homes[k].x + off, homes[k].y);
        let items = eval(&c, &a, &fc, &peers, &log, now);
        let text = render(&items);
        assert_eq!(status(&items, "home"), want, "{text}");
        assert!(text.contains(says), "{text}");
    }
}

#[test]
fn link_quality_reports_each_peers_delivery_from_its_sequence_numbers() {
    let mut p = PeerObs::default();
    assert_eq!(verdicts::link_quality_item(&p).status, Status::Skip);
    // Peer 2 delivers everything, peer 3 loses every other frame.
    for k in 0..100u32 {
        let t = 0.1 * f64::from(k);
        let seq = (k % 256) as u8;
        p.delivery.entry(2u8.into()).or_default().observe(seq, t);
        if k % 2 == 0 {
            p.delivery.entry(3u8.into()).or_default().observe(seq, t);
        }
    }
    let i = verdicts::link_quality_item(&p);
    assert_eq!(i.status, Status::Warn, "{i:?}");
    assert!(
        i.detail.contains("2 100%") && i.detail.contains("3 50%"),
        "{i:?}"
    );
    assert!(i.detail.contains("RADIO_STATUS not heard"), "{i:?}");
}

#[test]
fn the_peer_watch_tells_two_banks_vehicles_with_one_system_id_apart() {
    // We are bank 0's system id 2; bank 1's system id 2 (id 258, component 194) is a member.
    let id = |v: u16| cmufc_core::swarm_id::SwarmId::try_from(v).unwrap();
    let mut pw = PeerWatch {
        id: id(2),
        vehicles: vec![id(1), id(2), id(258)],
        obs: PeerObs::default(),
        sent: VecDeque::new(),
        buf: Vec::new(),
        t0: Instant::now(),
    };
    let frame = |sys: u32, comp: u8| proto::Frame {
        header: proto::MavHeader {
            system_id: sys,
            component_id: comp,
            sequence: 0,
        },
        msg: MavMessage::HEARTBEAT(hb(MavAutopilot::MAV_AUTOPILOT_INVALID, 0, false)),
        signed: false,
    };
    pw.on_frame((frame(2, 194), Instant::now()));
    pw.on_frame((frame(1, COMP_ONBOARD), Instant::now()));
    // Bank 2's system id 2 is nobody's; a frame of ours we did not send is an impostor.
    pw.on_frame((frame(2, 195), Instant::now()));
    pw.on_frame((frame(2, COMP_ONBOARD), Instant::now()));
    assert_eq!(pw.obs.heard.get(&id(258)), Some(&1));
    assert_eq!(pw.obs.heard.get(&id(1)), Some(&1));
    assert!(pw.all_heard());
    assert_eq!(pw.obs.own_impostor, 1);
    assert_eq!(pw.obs.strangers.get(&2), Some(&1));
    assert!(pw.obs.delivery.contains_key(&id(258)));
}
