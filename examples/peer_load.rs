//! Peer load generator for `scripts/bench-daemon.sh`: N simulated peer daemons (system ids
//! `first_sysid..`, component 191) that send one daemon what real peers send it on the
//! peer network, `GLOBAL_POSITION_INT` and `HEARTBEAT` (onboard controller, ACTIVE, every
//! slot ready) at `--hz` each, and optionally a GCS flood (system 255) on the same port.
//!
//! The peers fly in formation with the daemon under test: when `--listen` receives its
//! `GLOBAL_POSITION_INT` (point the daemon's `peers.send_to` there), every peer is placed at
//! its slot relative to the daemon's slot 0 and moves with the daemon's velocity. Before
//! that they hold their slots around `--start`.
//!
//! Bounded: it stops by itself after `--duration-s`, and sends only to the addresses given.
//!
//! `cargo run --release --example peer_load -- --daemon 127.0.0.1:15000 --listen 127.0.0.1:15999 --peers 100`

use clap::Parser;
use cmufc_core::formation::{Formation, Shape, Topology};
use cmufc_core::geo::{GeoOrigin, Ne, ne};
use cmufc_core::proto::{self, MavHeader, MavMessage};
use mavlink::dialects::ardupilotmega::{
    COMMAND_LONG_DATA, GLOBAL_POSITION_INT_DATA, HEARTBEAT_DATA, MavAutopilot, MavCmd, MavModeFlag,
    MavState, MavType, PARAM_REQUEST_LIST_DATA,
};
use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

#[derive(Parser, Debug)]
struct Args {
    /// The daemon's peer port (its `peers.bind`).
    #[arg(long)]
    daemon: SocketAddr,
    /// Where the daemon sends its own peer frames (its `peers.send_to`), to fly along.
    #[arg(long)]
    listen: Option<SocketAddr>,
    /// Number of simulated peers.
    #[arg(long, default_value_t = 5)]
    peers: usize,
    /// System id of the first peer; the daemon under test is slot 0.
    #[arg(long, default_value_t = 2)]
    first_sysid: u8,
    /// Messages per second of each kind, per peer.
    #[arg(long, default_value_t = 10.0)]
    hz: f64,
    /// GCS flood to the same port, frames per second (0 = none).
    #[arg(long, default_value_t = 0.0)]
    gcs_rate: f64,
    /// Formation shape of the daemon's mission: v, line or wedge.
    #[arg(long, default_value = "wedge")]
    shape: String,
    /// Nominal spacing of the daemon's mission, metres.
    #[arg(long, default_value_t = 60.0)]
    spacing_m: f64,
    /// Start of the formation centre, north and east, metres.
    #[arg(long, num_args = 2, default_values_t = [0.0, 0.0])]
    start: Vec<f64>,
    /// Heading of the formation before the daemon moves, degrees from north.
    #[arg(long, default_value_t = 90.0)]
    heading_deg: f64,
    /// Flight altitude, metres above the origin.
    #[arg(long, default_value_t = 20.0)]
    altitude_m: f64,
    /// Stop after this many seconds.
    #[arg(long, default_value_t = 120.0)]
    duration_s: f64,
}

fn main() -> std::io::Result<()> {
    let a = Args::parse();
    let shape = match a.shape.as_str() {
        "v" => Shape::V,
        "line" => Shape::Line,
        _ => Shape::Wedge,
    };
    let n = a.peers + 1;
    assert!(
        usize::from(a.first_sysid) + a.peers <= 255,
        "system ids past 254"
    );
    let f = Formation::new(shape, Topology::Tree, n, a.spacing_m);
    let origin = GeoOrigin::default();
    let sock = UdpSocket::bind("127.0.0.1:0")?;
    let listen = match a.listen {
        Some(addr) => {
            let l = UdpSocket::bind(addr)?;
            l.set_nonblocking(true)?;
            Some(l)
        }
        None => None,
    };
    // The daemon's latest position and velocity (north, east), metres and m/s.
    let start = ne(a.start[0], a.start[1]);
    let mut lead: Option<(Ne, Ne)> = None;
    let mut heading = a.heading_deg.to_radians();
    let t0 = Instant::now();
    let period = Duration::from_secs_f64(1.0 / a.hz);
    let gcs_period = (a.gcs_rate > 0.0).then(|| Duration::from_secs_f64(1.0 / a.gcs_rate));
    let (mut next, mut next_gcs) = (t0, t0);
    let (mut seqs, mut gcs_seq) = (vec![0u8; a.peers], 0u8);
    let mut buf = Vec::with_capacity(300);
    let mut rx = [0u8; 2048];
    let (mut sent, mut gcs_sent) = (0u64, 0u64);
    let all_ready = if n >= 32 { u32::MAX } else { (1u32 << n) - 1 };
    while t0.elapsed().as_secs_f64() < a.duration_s {
        if let Some(l) = &listen {
            while let Ok((len, _)) = l.recv_from(&mut rx) {
                proto::decode_all(&rx[..len], &mut Default::default(), |fr| {
                    if let MavMessage::GLOBAL_POSITION_INT(d) = fr.msg {
                        let p = origin.from_mavlink_int(d.lat, d.lon, d.alt);
                        let v = ne(f64::from(d.vx) * 0.01, f64::from(d.vy) * 0.01);
                        if v.norm() > 0.5 {
                            heading = v.y.atan2(v.x);
                        }
                        lead = Some((ne(p[0], p[1]), v));
                    }
                });
            }
        }
        let now = Instant::now();
        if now >= next {
            next += period;
            let ms = t0.elapsed().as_millis() as u32;
            let (base, vel) = match lead {
                Some((p, v)) => (p - f.slot_offset_ne(0, 1.0, heading), v),
                None => (start, Ne::zeros()),
            };
            for (k, seq) in seqs.iter_mut().enumerate() {
                let p = base + f.slot_offset_ne(k + 1, 1.0, heading);
                let (lat, lon, alt) = origin.to_mavlink_int([p.x, p.y, -a.altitude_m]);
                let h = MavHeader {
                    system_id: u32::from(a.first_sysid) + k as u32,
                    component_id: proto::COMP_ONBOARD,
                    sequence: 0,
                };
                let msgs = [
                    MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                        time_boot_ms: ms,
                        lat,
                        lon,
                        alt,
                        relative_alt: (a.altitude_m * 1000.0) as i32,
                        vx: (vel.x * 100.0) as i16,
                        vy: (vel.y * 100.0) as i16,
                        vz: 0,
                        hdg: (heading.to_degrees().rem_euclid(360.0) * 100.0) as u16,
                    }),
                    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                        custom_mode: all_ready,
                        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
                        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                        base_mode: MavModeFlag::empty(),
                        system_status: MavState::MAV_STATE_ACTIVE,
                        mavlink_version: 3,
                    }),
                ];
                for m in &msgs {
                    buf.clear();
                    let mut hk = h;
                    hk.sequence = *seq;
                    *seq = seq.wrapping_add(1);
                    proto::encode(hk, m, &mut buf);
                    let _ = sock.send_to(&buf, a.daemon);
                    sent += 1;
                }
            }
        }
        if let Some(gp) = gcs_period {
            // A GCS that floods the radio network: heartbeats, parameter-list requests and
            // commands addressed to every system, round robin.
            while Instant::now() >= next_gcs {
                next_gcs += gp;
                let m = match gcs_sent % 3 {
                    0 => MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                        custom_mode: 0,
                        mavtype: MavType::MAV_TYPE_GCS,
                        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                        base_mode: MavModeFlag::empty(),
                        system_status: MavState::MAV_STATE_ACTIVE,
                        mavlink_version: 3,
                    }),
                    1 => MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
                        target_system: 0,
                        target_component: 0,
                    }),
                    _ => MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                        command: MavCmd::MAV_CMD_REQUEST_MESSAGE,
                        param1: 33.0,
                        ..Default::default()
                    }),
                };
                buf.clear();
                proto::encode(
                    MavHeader {
                        system_id: 255,
                        component_id: 190,
                        sequence: gcs_seq,
                    },
                    &m,
                    &mut buf,
                );
                gcs_seq = gcs_seq.wrapping_add(1);
                let _ = sock.send_to(&buf, a.daemon);
                gcs_sent += 1;
            }
        }
        let wake = match gcs_period {
            Some(_) => next.min(next_gcs),
            None => next,
        };
        // Poll the daemon's position at least every 5 ms.
        let sleep = wake
            .saturating_duration_since(Instant::now())
            .min(Duration::from_millis(5));
        std::thread::sleep(sleep);
    }
    let s = t0.elapsed().as_secs_f64();
    println!(
        "peer_load: {} peers, {sent} peer frames ({:.0}/s), {gcs_sent} GCS frames ({:.0}/s) in {s:.1} s; daemon heard: {}",
        a.peers,
        sent as f64 / s,
        gcs_sent as f64 / s,
        lead.is_some()
    );
    Ok(())
}
