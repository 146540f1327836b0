//! The spoofer against real daemons: during a `cmufc launch`, a forger on the same
//! machine reads the vehicles' positions from the SITL's GCS stream and sends vehicle 1's
//! daemon unsigned `GLOBAL_POSITION_INT`s claiming to be vehicle 3 (component 191), each 12
//! m east of vehicle 1 wherever it is, its clock 0.5 s ahead of vehicle 3's.
//!
//! It starts with a burst of 2000 heartbeats under the same id (a flood).
//!
//! Unsigned launch (here): the daemon refuses the forgeries, raises the identity alarm, and
//! the formation flies as it does clean; its log, flooded frames counted but not logged,
//! replays exactly. Signed launch: tests/e2e/launch.rs, with the same
//! forger (every frame refused as unsigned before the agent).
//!
//! Ports: `--port-offset 6500` (PX4 vehicles 21080+, radio hub 21100, daemon peer links
//! 21500+, vehicle GCS binds 25070+), the GCS stream to a port the OS picks; clear of the
//! other tests.

use cmufc_core::proto::{self, COMP_ONBOARD, MavHeader, MavMessage};
use std::net::{SocketAddr, UdpSocket};
use std::path::Path;
use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use mavlink::dialects::ardupilotmega::{HEARTBEAT_DATA, MavAutopilot, MavState, MavType};

/// Heartbeats the spoofer sends in one burst before its first forged position.
pub(crate) const FLOOD_FRAMES: usize = 2000;

/// A forger running on its own thread until stopped; it returns how many frames it sent,
/// and the status texts it read on the GCS stream.
pub(crate) struct Spoofer {
    stop: Arc<AtomicBool>,
    handle: JoinHandle<(u64, Vec<String>)>,
}

impl Spoofer {
    /// Listens on `gcs` (where the SITL streams) and forges `claim`'s positions 12 m east
    /// of `target`'s, sent to `daemon` (the target daemon's peer port), while `target` is
    /// above 50 m.
    pub(crate) fn start(gcs: UdpSocket, daemon: SocketAddr, target: u8, claim: u8) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let handle = std::thread::spawn(move || {
            gcs.set_read_timeout(Some(Duration::from_millis(100)))
                .unwrap();
            let out = UdpSocket::bind("127.0.0.1:0").unwrap();
            let (mut buf, mut frame) = ([0u8; 2048], Vec::new());
            let mut stats = proto::DecodeStats::default();
            let (mut claim_tbm, mut seq, mut sent) = (0u32, 0u8, 0u64);
            let mut flooded = false;
            let mut texts = Vec::new();
            while !flag.load(Ordering::Relaxed) {
                let Ok(n) = gcs.recv(&mut buf) else { continue };
                // One datagram carries one step of a vehicle's frames.
                let mut frames = Vec::new();
                proto::decode_all(&buf[..n], &mut stats, |f| frames.push(f));
                for f in frames {
                    if let MavMessage::STATUSTEXT(t) = &f.msg {
                        let b = &t.text[..];
                        let end = b.iter().position(|&c| c == 0).unwrap_or(b.len());
                        texts.push(String::from_utf8_lossy(&b[..end]).into_owned());
                    }
                    let MavMessage::GLOBAL_POSITION_INT(mut d) = f.msg else {
                        continue;
                    };
                    if f.header.component_id != 1 {
                        continue;
                    }
                    if f.header.system_id == u32::from(claim) {
                        claim_tbm = d.time_boot_ms;
                    }
                    if f.header.system_id != u32::from(target) || d.relative_alt < 50_000 {
                        continue;
                    }
                    // 12 m east, at the target's latitude.
                    let lat = f64::from(d.lat) * 1e-7;
                    let dlon = (12.0 / (6_378_137.0 * lat.to_radians().cos())).to_degrees();
                    d.lon += (dlon * 1e7).round() as i32;
                    d.time_boot_ms = claim_tbm.max(d.time_boot_ms) + 500;
                    let h = MavHeader {
                        system_id: u32::from(claim),
                        component_id: COMP_ONBOARD,
                        sequence: seq,
                    };
                    seq = seq.wrapping_add(1);
                    frame.clear();
                    if !std::mem::replace(&mut flooded, true) {
                        // First, a burst of FLOOD_FRAMES heartbeats under the claimed id,
                        // 50 to a datagram: refused as a flood, counted, not logged.
                        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                            mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
                            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                            system_status: MavState::MAV_STATE_ACTIVE,
                            ..HEARTBEAT_DATA::default()
                        });
                        for chunk in 0..FLOOD_FRAMES / 50 {
                            for k in 0..50 {
                                let h = MavHeader {
                                    sequence: (chunk * 50 + k) as u8,
                                    ..h
                                };
                                proto::encode(h, &hb, &mut frame);
                            }
                            if out.send_to(&frame, daemon).is_ok() {
                                sent += 50;
                            }
                            frame.clear();
                        }
                    }
                    proto::encode(h, &MavMessage::GLOBAL_POSITION_INT(d), &mut frame);
                    if out.send_to(&frame, daemon).is_ok() {
                        sent += 1;
                    }
                }
            }
            (sent, texts)
        });
        Self { stop, handle }
    }

    /// Stops it; the frames it sent, and the status texts it read.
    pub(crate) fn stop(self) -> (u64, Vec<String>) {
        self.stop.store(true, Ordering::Relaxed);
        self.handle.join().unwrap()
    }
}

#[test]
fn an_unsigned_launch_refuses_the_spoofer_alarms_and_flies_on() {
    let _cpu = crate::cpu(1);
    let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join("launch-spoofed-unsigned");
    let _ = std::fs::remove_dir_all(&out);
    let gcs = UdpSocket::bind("127.0.0.1:0").unwrap();
    let gcs_addr = gcs.local_addr().unwrap();
    let offset = 6500u16;
    let spoofer = Spoofer::start(
        gcs,
        SocketAddr::from(([127, 0, 0, 1], 15000 + offset)),
        1,
        3,
    );
    let o = Command::new(env!("CARGO_BIN_EXE_cmufc"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["launch", "config/scenarios/paper-interference.toml"])
        .args(["--speedup", &crate::SPEEDUP.to_string()])
        .args(["--port-offset", &offset.to_string()])
        .args(["--gcs", &gcs_addr.to_string(), "--out"])
        .arg(&out)
        .output()
        .unwrap();
    let (sent, texts) = spoofer.stop();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "launch failed\n{stdout}");
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let log1 = std::fs::read_to_string(out.join("vehicle-1.log")).unwrap();
    eprintln!("forged frames sent: {sent}\n{s:#}");
    assert!(sent > 200, "the spoofer sent {sent} frames");
    // Reported: the identity alarm, and the refusals counted.
    assert!(
        log1.contains("ALARM: sysid 3 heard as two vehicles"),
        "{log1}"
    );
    assert!(log1.contains("implausible"), "{log1}");
    // The burst of heartbeats: refused as a flood (the bucket lets its depth through).
    let flood = log1
        .rsplit("flood ")
        .next()
        .and_then(|t| t.split(|c: char| !c.is_ascii_digit()).next())
        .and_then(|n| n.parse::<usize>().ok())
        .unwrap_or(0);
    assert!(flood > FLOOD_FRAMES / 2, "flood {flood}\n{log1}");
    // And the GCS was told, in status texts (split at 50 bytes).
    let gcs = texts.join("\n");
    assert!(gcs.contains("ALARM: sysid 3 heard as two"), "{gcs}");
    // One identity from two addresses: the spoofer's socket beside vehicle 3's.
    assert!(
        gcs.contains("ALARM: sysid 3 heard from two network"),
        "{gcs}"
    );
    assert!(gcs.contains("inputs refused so far:"), "{gcs}");
    // Bounded: nothing pushed, no fence touched, and the formation flew as it does clean.
    assert!(
        !log1.contains("SAFETY BOUND") && !log1.contains("FENCE"),
        "{log1}"
    );
    assert_eq!(s["reached_target"], true, "{s:#}");
    assert_eq!(s["connected_fraction"], 1.0, "{s:#}");
    assert_eq!(s["uav_distance_violations"], 0, "{s:#}");
    assert!(s["min_uav_distance_m"].as_f64().unwrap() >= 10.0, "{s:#}");
    // Every refusal and alarm is the companion's own: the logs replay exactly.
    crate::launch::replays_exactly(&out);
}
