//! The verdicts: one [`Item`] per thing to check, from what was observed.

use super::*;
use cmufc_core::swarm_id::SwarmId;

/// Everything the table is made from.
pub struct Observed<'a> {
    /// The loaded config.
    pub cfg: &'a DaemonConfig,
    /// Route length and whether it is the straight-line fallback, from the law context.
    pub route: (f64, bool),
    /// The mission fence the companion builds (None: off; Err: why not).
    pub fence: Result<Option<cmufc_core::fence::Fence>, String>,
    /// The command line.
    pub args: &'a CheckArgs,
    /// FC link.
    pub fc: &'a FcObs,
    /// Peer link.
    pub peers: &'a PeerObs,
    /// Log folder.
    pub log: &'a LogObs,
    /// Signing.
    pub signing: &'a SigningObs,
    /// Local clock.
    pub clock: ClockObs,
    /// When the table is made.
    pub now: Instant,
    /// Seconds watched so far.
    pub watched_s: f64,
}

pub(super) fn age(now: Instant, t: Instant) -> f64 {
    now.saturating_duration_since(t).as_secs_f64()
}

pub(super) fn list<T: std::fmt::Display>(ids: impl IntoIterator<Item = T>) -> String {
    ids.into_iter()
        .map(|i| i.to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

/// A readable name of HEARTBEAT.custom_mode ([`cmufc_core::modes`]).
pub fn mode_name(ap: MavAutopilot, custom_mode: u32) -> String {
    use cmufc_core::modes::Autopilot;
    let ap = match ap {
        MavAutopilot::MAV_AUTOPILOT_PX4 => Some(Autopilot::Px4),
        MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA => Some(Autopilot::ArduPilot),
        _ => None,
    };
    cmufc_core::modes::mode_name(ap, custom_mode)
}

pub(super) fn autopilot_name(ap: MavAutopilot) -> &'static str {
    match ap {
        MavAutopilot::MAV_AUTOPILOT_PX4 => "PX4",
        MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA => "ArduPilot",
        _ => "unsupported",
    }
}

pub(super) fn trim_prefix<T: std::fmt::Debug>(v: T, prefix: &str) -> String {
    let s = format!("{v:?}");
    s.strip_prefix(prefix).map(str::to_string).unwrap_or(s)
}

/// The readiness table.
pub fn evaluate(o: &Observed) -> Vec<Item> {
    let mut items = Vec::new();
    let cfg = o.cfg;
    let (route_m, fallback) = o.route;
    let slot = cfg
        .mission
        .vehicles
        .iter()
        .position(|&v| v == cfg.id())
        .unwrap_or(0);
    let deep = cfg.mission().gossip_depth_warning(cfg.rates.peer_hz);
    items.push(item(
        "config",
        if fallback || deep.is_some() {
            Status::Warn
        } else {
            Status::Ok
        },
        format!(
            "{}: valid; {} in slot {slot} of {:?}; route {:.0} m{}{}",
            o.args.config.display(),
            cfg.id().address(),
            cfg.mission.vehicles,
            route_m,
            if fallback {
                " (no route around the known obstacles: the straight line)"
            } else {
                ""
            },
            deep.map_or(String::new(), |w| format!("; {w}"))
        ),
    ));
    items.extend(fc_items(o));
    items.extend(peer_items(o));
    items.push(signing_item(o));
    items.push(fence_item(o));
    items.push(time_item(o));
    items.push(log_item(o));
    items
}

pub(super) fn fc_items(o: &Observed) -> Vec<Item> {
    let (cfg, fc, now) = (o.cfg, o.fc, o.now);
    let conn = &cfg.fc.connection;
    let mut out = Vec::new();
    if let Err(e) = &fc.open {
        out.push(item("FC link", Status::Fail, e.clone()));
        for n in ["FC heartbeat", "position", "streams"] {
            out.push(item(n, Status::Skip, "no FC link"));
        }
        return out;
    }
    out.push(item(
        "FC link",
        Status::Ok,
        format!(
            "{conn} open; {} frames received{}",
            fc.frames,
            if fc.undecodable > 0 {
                format!(", {} undecodable reads", fc.undecodable)
            } else {
                String::new()
            }
        ),
    ));

    // Heartbeat, autopilot type and mode.
    let hb_ok = match &fc.last_hb {
        None => {
            let mut why = format!(
                "no HEARTBEAT from system {} component 1 in {:.0} s",
                cfg.sysid, o.watched_s
            );
            if let Some(ap) = fc.unsupported {
                let _ = write!(
                    why,
                    ": its autopilot is {}, cmufc flies PX4 and ArduPilot only",
                    trim_prefix(ap, "MAV_AUTOPILOT_")
                );
            } else if !fc.other_autopilots.is_empty() {
                let others: Vec<String> = fc
                    .other_autopilots
                    .iter()
                    .map(|(s, c)| format!("system {s} component {c}"))
                    .collect();
                let _ = write!(
                    why,
                    "; heard an autopilot at {}: the FC's MAV_SYS_ID (PX4) or SYSID_THISMAV \
                     (ArduPilot) must equal sysid = {}",
                    others.join(", "),
                    cfg.sysid
                );
            } else if fc.frames == 0 && fc.undecodable > 0 {
                let _ = write!(
                    why,
                    "; {} reads did not decode: wrong baud rate, or the port is not MAVLink 2",
                    fc.undecodable
                );
            } else if fc.frames == 0 {
                why.push_str(&format!(
                    "; nothing at all arrived on {conn}: check the wiring, the port and baud \
                     (serial), or where the FC or router sends (UDP)"
                ));
            } else {
                let _ = write!(why, " ({} other frames arrived)", fc.frames);
            }
            out.push(item("FC heartbeat", Status::Fail, why));
            false
        }
        Some((t, hb)) => {
            let armed = hb
                .base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
            let a = age(now, *t);
            let mut d = format!(
                "{} ({}), mode {}, {}, {} heartbeats, last {:.1} s ago",
                autopilot_name(hb.autopilot),
                trim_prefix(hb.mavtype, "MAV_TYPE_"),
                mode_name(hb.autopilot, hb.custom_mode),
                if armed { "ARMED" } else { "disarmed" },
                fc.heartbeats,
                a
            );
            let status = if a > cfg.timeouts.fc_heartbeat_s {
                let _ = write!(
                    d,
                    ": older than timeouts.fc_heartbeat_s = {} s, the FC link is lost",
                    cfg.timeouts.fc_heartbeat_s
                );
                Status::Fail
            } else if armed {
                d.push_str(
                    ": armed already; the daemon will wait for the pilot to select OFFBOARD/GUIDED",
                );
                Status::Warn
            } else if matches!(
                hb.system_status,
                MavState::MAV_STATE_CRITICAL | MavState::MAV_STATE_EMERGENCY
            ) {
                let _ = write!(
                    d,
                    "; system_status {}",
                    trim_prefix(hb.system_status, "MAV_STATE_")
                );
                Status::Warn
            } else {
                Status::Ok
            };
            out.push(item("FC heartbeat", status, d));
            status != Status::Fail
        }
    };
    if !hb_ok && fc.last_hb.is_none() {
        out.push(item("position", Status::Skip, "no FC heartbeat"));
        out.push(item("streams", Status::Skip, "no FC heartbeat"));
        return out;
    }

    // Position estimate.
    let max_range = AgentConfig::new(cfg.id(), cfg.mission.vehicles.clone()).max_range_m;
    out.push(match &fc.fix {
        None if fc.no_fix > 0 => item(
            "position",
            Status::Fail,
            format!(
                "{} GLOBAL_POSITION_INT without a fix (lat/lon 0): no GPS fix or EKF origin yet",
                fc.no_fix
            ),
        ),
        None => item(
            "position",
            Status::Fail,
            "no GLOBAL_POSITION_INT from the FC".to_string(),
        ),
        Some((t, d)) => {
            let ned = cfg.mission.origin.from_mavlink_int(d.lat, d.lon, d.alt);
            let dist = ned[0].hypot(ned[1]);
            let a = age(now, *t);
            let mut s = format!(
                "fix {:.7}, {:.7}, {:.1} m above home; {:.0} m from [mission.origin] (N {:.0}, E {:.0}); {:.2} s old",
                f64::from(d.lat) * 1e-7,
                f64::from(d.lon) * 1e-7,
                f64::from(d.relative_alt) * 1e-3,
                dist,
                ned[0],
                ned[1],
                a
            );
            let status = if !dist.is_finite() || dist > max_range {
                let _ = write!(
                    s,
                    ": more than {:.0} km from the origin, the daemon rejects it: wrong \
                     [mission.origin]?",
                    max_range / 1000.0
                );
                Status::Fail
            } else if a > cfg.timeouts.own_position_s {
                let _ = write!(
                    s,
                    ": older than timeouts.own_position_s = {} s",
                    cfg.timeouts.own_position_s
                );
                Status::Fail
            } else {
                Status::Ok
            };
            item("position", status, s)
        }
    });

    if !cfg.mission.homes.is_empty() {
        out.push(home_item(cfg, fc));
    }

    // Streams at the configured rate.
    let want = cfg.rates.fc_position_hz;
    let pass = want * RATE_TOLERANCE;
    let mut parts = Vec::new();
    let mut failing = Vec::new();
    for s in &fc.streams {
        match s.rates() {
            Some((hz, wall_hz, span)) => {
                let mut p = format!("{} {hz:.1} Hz", s.name);
                if (wall_hz - hz).abs() > 0.1 * hz {
                    let _ = write!(p, " ({wall_hz:.1} Hz wall clock)");
                }
                if span < 1.0 {
                    failing.push(format!(
                        "{}: measured over only {span:.2} s of FC time",
                        s.name
                    ));
                } else if hz < pass {
                    failing.push(format!("{} at {hz:.1} Hz < {pass:.0} Hz", s.name));
                }
                let _ = write!(p, " (request {})", s.request.text());
                parts.push(p);
            }
            None => {
                failing.push(format!(
                    "{}: {} received since the request ({})",
                    s.name,
                    s.count,
                    s.request.text()
                ));
                parts.push(format!("{} not measured", s.name));
            }
        }
    }
    let mut d = format!(
        "{}; want >= {want} Hz (rates.fc_position_hz, pass >= {pass:.0} Hz, FC time)",
        parts.join(", ")
    );
    if fc.fallback_sent {
        d.push_str("; REQUEST_DATA_STREAM fallback sent");
    }
    if failing.is_empty() {
        out.push(item("streams", Status::Ok, d));
    } else {
        let refused = fc.streams.iter().any(
            |s| matches!(s.request, CmdOutcome::Acked(r) if r != MavResult::MAV_RESULT_ACCEPTED),
        );
        let mut why = failing.join("; ");
        if refused {
            why.push_str(
                "; the FC refused SET_MESSAGE_INTERVAL (ArduPilot: set SRn_POSITION, see docs/deploy.md)",
            );
        } else {
            why.push_str("; a slow serial link scales streams down: raise the baud rate (921600)");
        }
        let _ = write!(why, " [{d}]");
        out.push(item("streams", Status::Fail, why));
    }
    out
}

pub(super) fn peer_items(o: &Observed) -> Vec<Item> {
    let (cfg, p) = (o.cfg, o.peers);
    let mut out = Vec::new();
    let pc = &cfg.peers;
    match &p.open {
        Some(Ok(())) => {
            let bad: Vec<String> = p
                .routes
                .iter()
                .filter_map(|(a, r)| r.as_ref().err().map(|e| format!("{a}: {e}")))
                .collect();
            let to: Vec<String> = p
                .routes
                .iter()
                .map(|(a, r)| match r {
                    Ok(src) => format!("{a} from {src}"),
                    Err(_) => a.to_string(),
                })
                .collect();
            if bad.is_empty() {
                out.push(item(
                    "peer link",
                    Status::Ok,
                    format!(
                        "bound {}; sending to {}{}",
                        pc.bind,
                        to.join(", "),
                        if pc.broadcast { " (broadcast)" } else { "" }
                    ),
                ));
            } else {
                out.push(item(
                    "peer link",
                    Status::Fail,
                    format!("bound {}; cannot send to {}", pc.bind, bad.join("; ")),
                ));
            }
        }
        Some(Err(e)) => {
            out.push(item("peer link", Status::Fail, e.clone()));
            out.push(item("peers", Status::Skip, "no peer link"));
            return out;
        }
        None => {
            out.push(item("peer link", Status::Skip, "not opened"));
            out.push(item("peers", Status::Skip, "no peer link"));
            return out;
        }
    }
    let others: Vec<SwarmId> = cfg
        .mission
        .vehicles
        .iter()
        .copied()
        .filter(|&v| v != cfg.id())
        .collect();
    let heard: Vec<SwarmId> = others
        .iter()
        .copied()
        .filter(|v| p.heard.contains_key(v))
        .collect();
    let missing: Vec<SwarmId> = others
        .iter()
        .copied()
        .filter(|v| !p.heard.contains_key(v))
        .collect();
    let mut d = if others.is_empty() {
        "formation of one: no peers to hear".to_string()
    } else if missing.is_empty() {
        format!(
            "heard all {}: {}",
            others.len(),
            list(heard.iter().copied())
        )
    } else if heard.is_empty() {
        format!(
            "heard none of {}; missing {}",
            others.len(),
            list(missing.iter().copied())
        )
    } else {
        format!(
            "heard {}; missing {}",
            list(heard.iter().copied()),
            list(missing.iter().copied())
        )
    };
    if !p.strangers.is_empty() {
        let _ = write!(
            d,
            "; also heard systems outside the formation: {}",
            list(p.strangers.keys().copied())
        );
    }
    let mut status = Status::Ok;
    if p.own_impostor > 0 {
        let _ = write!(
            d,
            "; {} frames with our system id {} that this check did not send: another node \
             uses it, system ids must be unique",
            p.own_impostor, cfg.sysid
        );
        status = Status::Fail;
    }
    if !missing.is_empty() {
        if o.args.allow_missing_peers {
            d.push_str(" (allowed by --allow-missing-peers)");
            if status == Status::Ok {
                status = Status::Warn;
            }
        } else {
            let _ = write!(
                d,
                " within {:.0} s: are their daemons running, in radio range, on the same \
                 network and port? (--allow-missing-peers to check this vehicle alone)",
                o.watched_s
            );
            status = Status::Fail;
        }
    }
    out.push(item("peers", status, d));
    out.push(link_quality_item(p));
    out
}

/// What the daemon can measure of its radio (docs/algorithm.md §3.26): per-peer delivery
/// from sequence numbers, always; RSSI and noise floor only where the radio reports them.
pub(super) fn link_quality_item(p: &PeerObs) -> Item {
    let measured: Vec<String> = p
        .delivery
        .iter()
        .filter_map(|(id, d)| d.ratio().map(|r| format!("{id} {:.0}%", 100.0 * r)))
        .collect();
    let low = p
        .delivery
        .values()
        .any(|d| d.ratio().is_some_and(|r| r < 0.8));
    let mut d = if measured.is_empty() {
        "delivery from sequence numbers: too few frames from any peer".to_string()
    } else {
        format!("delivery from sequence numbers: {}", measured.join(", "))
    };
    let _ = write!(
        d,
        "; RADIO_STATUS {}; RSSI and noise floor come from link reports on [peers] \
         radio_report_bind, not watched here",
        if p.radio_status > 0 {
            format!("heard ({} frames, not used)", p.radio_status)
        } else {
            "not heard".to_string()
        }
    );
    let status = if low {
        d.push_str(" (a peer below 80%: weak link, or congestion)");
        Status::Warn
    } else if measured.is_empty() {
        Status::Skip
    } else {
        Status::Ok
    };
    item("link quality", status, d)
}

pub(super) fn signing_item(o: &Observed) -> Item {
    let s = o.signing;
    let Some(key_file) = &s.key_file else {
        let mut d = if s.required {
            // The same words as `cmufc run` refusing to start.
            let why = crate::config::SigningSection::default()
                .refusal()
                .unwrap_or_default();
            format!("off: {why}; signed frames seen")
        } else {
            "off ([signing] key_file not set; accepted by signing.required = false): frames \
             are neither signed nor verified, and any node on the radio network can forge a \
             formation member's frames; signed frames seen"
                .to_string()
        };
        let _ = write!(
            d,
            ": FC {} of {}, peers {} of {}",
            o.fc.signed, o.fc.frames, o.peers.signed, o.peers.frames
        );
        if o.peers.signed > 0 {
            d.push_str("; peers sign: give this vehicle the formation key (docs/security.md)");
        }
        if o.fc.signed > 0 {
            d.push_str(
                "; the FC signs: if it also requires signed input it ignores the daemon's commands",
            );
        }
        let status = if s.required {
            Status::Fail
        } else {
            Status::Warn
        };
        return item("signing", status, d);
    };
    let key_id = match &s.key {
        Some(Ok(id)) => id.clone(),
        Some(Err(e)) => return item("signing", Status::Fail, e.clone()),
        None => return item("signing", Status::Skip, "key not loaded"),
    };
    let a = &s.auth;
    let mut d = format!(
        "on: key {} (id {key_id}), link id {}; peer frames verified {}, refused: unsigned {}, \
         bad signature {}, replayed {}",
        key_file.display(),
        s.link_id,
        a.verified,
        a.unsigned,
        a.bad_signature,
        a.replayed
    );
    let mut status = Status::Ok;
    if let Some((p, stored, writable)) = &s.timestamp {
        let _ = write!(d, "; timestamp file {} (stored {stored})", p.display());
        if let Err(e) = writable {
            let _ = write!(
                d,
                ": its folder is not writable ({e}): timestamps cannot be kept across restarts"
            );
            status = Status::Fail;
        }
    }
    if s.fc {
        let _ = write!(
            d,
            "; FC link signed too ({} of {} FC frames arrived signed)",
            o.fc.signed, o.fc.frames
        );
    }
    if a.rejected() > 0 && status == Status::Ok {
        status = Status::Warn;
        let from = a.refused_sysids();
        let members: Vec<u8> = from
            .iter()
            .copied()
            .filter(|&v| SwarmId::new(0, v).is_some_and(|id| o.cfg.mission.vehicles.contains(&id)))
            .collect();
        let _ = write!(d, "; refused frames from system ids {}", list(from));
        if !members.is_empty() {
            let _ = write!(
                d,
                " (formation members {}: same key file and signing on there? their key id must be {key_id})",
                list(members)
            );
        }
    }
    item("signing", status, d)
}

/// Where the vehicle stands against its home in `[mission] homes`: the assembly's bound
/// holds for vehicles within half its margin over l_min of their homes (algorithm.md §3.23).
fn home_item(cfg: &DaemonConfig, fc: &FcObs) -> Item {
    let Some((_, d)) = &fc.fix else {
        return item("home", Status::Skip, "no position");
    };
    let k = cfg.mission.vehicles.iter().position(|&v| v == cfg.id());
    let Some(h) = k.and_then(|k| cfg.mission.homes.get(k)) else {
        return item(
            "home",
            Status::Fail,
            "no home for this vehicle in [mission] homes",
        );
    };
    let plan = match cmufc_core::law::LawContext::new(&cfg.mission()) {
        Ok(ctx) => ctx.assembly,
        Err(e) => return item("home", Status::Fail, e.to_string()),
    };
    let Some(plan) = plan else {
        return item("home", Status::Skip, "no assembly");
    };
    let ned = cfg.mission.origin.from_mavlink_int(d.lat, d.lon, d.alt);
    let off = (ned[0] - h[0]).hypot(ned[1] - h[1]);
    let tol = (plan.clearance_m - cfg.law.l_min).max(0.0) / 2.0;
    let mut s = format!(
        "{off:.1} m from its home (N {:.0}, E {:.0}); the assembly allows {tol:.1} m",
        h[0], h[1]
    );
    let status = if f64::from(d.relative_alt) * 1e-3 > 2.0 {
        s += ": in the air, not checked";
        Status::Skip
    } else if off <= tol {
        Status::Ok
    } else {
        s += ": set it down at its home, or correct [mission] homes";
        Status::Warn
    };
    item("home", status, s)
}

pub(super) fn fence_item(o: &Observed) -> Item {
    match &o.fence {
        Ok(Some(f)) => item(
            "fence",
            Status::Ok,
            format!(
                "{}; look-ahead {:.1} s at {:.0} m/s (fence.brake_mps2 = {}, reaction_s = {})",
                f.describe(),
                f.lookahead_s(o.cfg.law.cruise_speed),
                o.cfg.law.cruise_speed,
                o.cfg.fence.brake_mps2,
                o.cfg.fence.reaction_s
            ),
        ),
        Ok(None) => item(
            "fence",
            Status::Warn,
            "off (fence.enabled = false): nothing keeps the vehicle near its mission but the \
             FC's own geofence",
        ),
        Err(e) => item("fence", Status::Fail, e.clone()),
    }
}

pub(super) fn time_item(o: &Observed) -> Item {
    let clock = o.clock;
    let kernel = match clock.kernel_synced {
        Some(true) => "; kernel: clock synchronised (NTP/chrony)",
        Some(false) => "; kernel: clock not synchronised (no NTP/chrony discipline)",
        None => "",
    };
    if clock.unix_s < CLOCK_SANE_AFTER_S as f64 {
        return item(
            "time sync",
            Status::Fail,
            format!(
                "the local clock reads {:.0} s after 1970, before 2024: it was never set; \
                 set it (chrony with a GPS or network source) so the logs carry real times{kernel}",
                clock.unix_s
            ),
        );
    }
    match &o.fc.system_time {
        Some((st, local_us)) if st.time_unix_usec > CLOCK_SANE_AFTER_S * 1_000_000 => {
            let off = (*local_us as f64 - st.time_unix_usec as f64) * 1e-6;
            let d = format!(
                "local clock {} the FC's Unix time (SYSTEM_TIME) by {:.3} s (limit {} s){kernel}",
                if off >= 0.0 { "ahead of" } else { "behind" },
                off.abs(),
                MAX_CLOCK_OFFSET_S
            );
            if off.abs() <= MAX_CLOCK_OFFSET_S {
                item("time sync", Status::Ok, d)
            } else {
                item(
                    "time sync",
                    Status::Fail,
                    format!(
                        "{d}: sync the companion's clock (chrony) so the vehicles' logs line up"
                    ),
                )
            }
        }
        Some(_) => item(
            "time sync",
            Status::Warn,
            format!(
                "unknown: the FC's SYSTEM_TIME has no Unix time yet (no GPS time); the \
                 local clock's offset cannot be checked{kernel}"
            ),
        ),
        None => item(
            "time sync",
            Status::Warn,
            format!(
                "unknown: the FC sent no SYSTEM_TIME (MAV_CMD_REQUEST_MESSAGE: {}); the \
                 local clock's offset cannot be checked{kernel}",
                o.fc.time_request.text()
            ),
        ),
    }
}

pub(super) fn log_item(o: &Observed) -> Item {
    let (l, min) = (o.log, o.args.min_free_mb);
    let shown = if l.dir.is_absolute() {
        l.dir.display().to_string()
    } else {
        format!(
            "{} (= {}, relative to the working folder)",
            l.dir.display(),
            l.abs.display()
        )
    };
    if let Err(e) = &l.writable {
        return item(
            "log folder",
            if l.enabled {
                Status::Fail
            } else {
                Status::Warn
            },
            format!(
                "{shown}: not writable: {e}{}",
                if l.enabled {
                    ""
                } else {
                    " (log.enabled = false)"
                }
            ),
        );
    }
    let free = l.free_bytes.map(|b| b as f64 / (1024.0 * 1024.0));
    let free_s = free.map_or("free space unknown".into(), |mb| {
        if mb >= 10240.0 {
            format!("{:.1} GiB free", mb / 1024.0)
        } else {
            format!("{mb:.0} MiB free")
        }
    });
    if !l.enabled {
        return item(
            "log folder",
            Status::Warn,
            format!("log.enabled = false: no field log will be written ({shown}, {free_s})"),
        );
    }
    match free {
        Some(mb) if mb < min as f64 => item(
            "log folder",
            Status::Fail,
            format!("{shown}: writable, but only {free_s} (< {min} MiB, --min-free-mb)"),
        ),
        _ => item(
            "log folder",
            Status::Ok,
            format!("{shown}: writable, {free_s} (>= {min} MiB)"),
        ),
    }
}
