//! Failsafes of the real daemon binary over real UDP sockets on loopback: a fake PX4 FC
//! (the SITL personality and vehicle model) and, where needed, a fake peer drive
//! `cmufc run`; the test breaks one link at a time and watches what the daemon sends.
//!
//! The companion's other failsafes (stale and absurd positions, the pilot's override on
//! both autopilots, every peer lost) are checked in process on virtual time, on the same
//! `Companion` the daemon runs: sitl/tests/companion.rs.

use cmufc_core::geo::GeoOrigin;
use cmufc_core::proto::{self, COMP_AUTOPILOT, DecodeStats, MavHeader, MavMessage};
use cmufc_sitl::personality::{FcConfig, FlightController};
use cmufc_sitl::scenario::VehicleSpec;
use cmufc_sitl::vehicle::Vehicle;
use mavlink::dialects::ardupilotmega::MavCmd;
use std::net::UdpSocket;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

struct Daemon(Child, PathBuf);

fn unix_us() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_micros() as u64
}
impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}
impl Daemon {
    fn log(&self) -> String {
        std::fs::read_to_string(&self.1).unwrap_or_default()
    }
}

/// Starts `cmufc run` for vehicle 1 of `vehicles`, FC on udpin `fc_port`, peers on
/// `peer_port` sending to `peer_to`.
fn daemon(tag: &str, fc_port: u16, peer_port: u16, peer_to: u16, vehicles: &str) -> Daemon {
    let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("failsafe-{tag}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = format!(
        r#"sysid = 1
[fc]
connection = "udpin:127.0.0.1:{fc_port}"
auto_arm = true
[peers]
bind = "127.0.0.1:{peer_port}"
send_to = ["127.0.0.1:{peer_to}"]
[mission]
vehicles = {vehicles}
origin = {{ lat_deg = 47.397742, lon_deg = 8.545594, alt_m = 488.0 }}
spacing_m = 30
min_spacing_m = 20
altitude_m = 4
start = [0, 0]
target = [0, 2000]
[timeouts]
peer_lost_s = 2.0
[log]
dir = "{logs}"
"#,
        logs = dir.join("logs").display()
    );
    let path = dir.join("vehicle.toml");
    std::fs::write(&path, cfg).unwrap();
    let log = dir.join("daemon.log");
    let child = Command::new(env!("CARGO_BIN_EXE_cmufc"))
        .args(["run", "--config"])
        .arg(&path)
        .env("RUST_LOG", "info")
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    Daemon(child, log)
}

/// What the fake FC does in a phase of the test.
#[derive(Clone, Copy, Default)]
struct Faults {
    /// Send nothing at all (FC link dead).
    silent: bool,
    /// Keep heartbeats, drop every position message.
    no_position: bool,
    /// Replace positions by absurd ones (null island).
    bad_position: bool,
}

/// What the daemon sent the FC during a phase.
#[derive(Default, Debug)]
struct Seen {
    setpoints: u32,
    /// Setpoints with a non-zero velocity.
    moving_setpoints: u32,
    set_mode: Vec<(f32, f32)>,
}

struct FakeFc {
    sock: UdpSocket,
    daemon: std::net::SocketAddr,
    fc: FlightController,
    veh: Vehicle,
    t0: Instant,
    seq: u8,
    origin: GeoOrigin,
}

impl FakeFc {
    fn new(port: u16) -> Self {
        let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
        sock.set_nonblocking(true).unwrap();
        Self {
            sock,
            daemon: format!("127.0.0.1:{port}").parse().unwrap(),
            fc: FlightController::new(FcConfig::px4(1)),
            veh: Vehicle::new(1, [0.0; 3], VehicleSpec::default()),
            t0: Instant::now(),
            seq: 0,
            origin: GeoOrigin::default(),
        }
    }

    fn now(&self) -> f64 {
        self.t0.elapsed().as_secs_f64()
    }

    fn send(&mut self, msg: &MavMessage) {
        let mut b = Vec::new();
        let h = MavHeader {
            system_id: 1,
            component_id: COMP_AUTOPILOT,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        proto::encode(h, msg, &mut b);
        let _ = self.sock.send_to(&b, self.daemon);
    }

    /// Runs the FC for `secs` of wall time with `faults`; stops early when `until` holds.
    fn run(
        &mut self,
        secs: f64,
        faults: Faults,
        until: impl Fn(&FlightController, &Vehicle) -> bool,
    ) -> Seen {
        let mut seen = Seen::default();
        let end = self.now() + secs;
        let mut buf = [0u8; 2048];
        let mut stats = DecodeStats::default();
        let dt = 0.01;
        let mut next = self.now();
        while self.now() < end {
            while let Ok((n, _)) = self.sock.recv_from(&mut buf) {
                let mut frames = Vec::new();
                proto::decode_all(&buf[..n], &mut stats, |f| frames.push(f));
                for f in frames {
                    match &f.msg {
                        MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) => {
                            seen.setpoints += 1;
                            if sp.vx != 0.0 || sp.vy != 0.0 || sp.vz != 0.0 {
                                seen.moving_setpoints += 1;
                            }
                        }
                        MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_DO_SET_MODE => {
                            seen.set_mode.push((c.param2, c.param3))
                        }
                        _ => {}
                    }
                    let now = self.now();
                    let replies = self.fc.handle(now, &f.header, &f.msg);
                    if !faults.silent {
                        for r in replies {
                            self.send(&r);
                        }
                    }
                }
            }
            let now = self.now();
            if now >= next {
                next += dt;
                let d = self.fc.velocity_demand(now).unwrap_or([0.0; 3]);
                self.veh.track(d, dt);
                for m in self.fc.poll(now, self.veh.pos, self.veh.vel, &self.origin) {
                    let is_pos = matches!(
                        m,
                        MavMessage::GLOBAL_POSITION_INT(_) | MavMessage::LOCAL_POSITION_NED(_)
                    );
                    if faults.silent || (is_pos && faults.no_position) {
                        continue;
                    }
                    if let (true, MavMessage::GLOBAL_POSITION_INT(d)) = (faults.bad_position, &m) {
                        let mut d = d.clone();
                        d.lat = 0;
                        d.lon = 0;
                        self.send(&MavMessage::GLOBAL_POSITION_INT(d));
                        continue;
                    }
                    self.send(&m);
                }
            }
            if until(&self.fc, &self.veh) {
                break;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        seen
    }

    /// Brings the daemon to formation flight: OFFBOARD, armed, at 4 m, streaming.
    fn fly_formation(&mut self) {
        self.run(40.0, Faults::default(), |fc, v| {
            fc.armed() && fc.in_offboard_or_guided() && -v.pos[2] > 3.5
        });
        assert!(
            self.fc.armed() && self.fc.in_offboard_or_guided(),
            "never flew: mode {}",
            self.fc.mode_name()
        );
        // A few seconds of formation flight.
        let s = self.run(2.0, Faults::default(), |_, _| false);
        assert!(s.setpoints >= 30, "setpoints while flying: {s:?}");
    }
}

#[test]
fn fc_link_lost_stops_commanding_and_never_takes_over_again() {
    let d = daemon("fc-lost", 24540, 25000, 25009, "[1]");
    let mut fc = FakeFc::new(24540);
    fc.fly_formation();
    // When the FC goes silent for longer than timeouts.fc_heartbeat_s (3 s)
    fc.run(
        4.0,
        Faults {
            silent: true,
            ..Default::default()
        },
        |_, _| false,
    );
    // Then, once it is back, the daemon commands nothing and does not re-enter OFFBOARD.
    let after = fc.run(3.0, Faults::default(), |_, _| false);
    assert_eq!(after.setpoints, 0, "{after:?}\n{}", d.log());
    assert!(after.set_mode.is_empty(), "{after:?}");
    assert!(
        d.log().contains("no FC HEARTBEAT") && d.log().contains("FcLost"),
        "{}",
        d.log()
    );
}

#[test]
fn kill_9_loses_at_most_a_second_of_field_log() {
    let d = daemon("kill9", 24544, 25004, 25009, "[1]");
    let mut fc = FakeFc::new(24544);
    fc.fly_formation();
    // When the daemon dies without a chance to flush
    let killed_at = unix_us();
    let _ = Command::new("kill")
        .args(["-9", &d.0.id().to_string()])
        .status();
    std::thread::sleep(Duration::from_millis(200));
    // Then its log parses up to its last flush, no more than 1 s before the kill.
    let logs = d.1.parent().unwrap().join("logs");
    let tlog = std::fs::read_dir(&logs)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .find(|p| p.extension().is_some_and(|x| x == "tlog"))
        .expect("a .tlog");
    let bytes = std::fs::read(&tlog).unwrap();
    let mut stats = DecodeStats::default();
    let recs = cmufc_core::tlog::read(&bytes, &mut stats);
    assert!(recs.len() > 1000, "{} records", recs.len());
    let last = recs.last().unwrap().t_us;
    assert!(
        last + 1_000_000 >= killed_at,
        "last record {} us before the kill",
        killed_at - last
    );
    // Setpoints and decisions are in it, from the daemon (component 191).
    assert!(
        recs.iter()
            .any(|r| matches!(r.frame.msg, MavMessage::SET_POSITION_TARGET_LOCAL_NED(_)))
    );
    assert!(
        recs.iter()
            .any(|r| matches!(r.frame.msg, MavMessage::NAMED_VALUE_FLOAT(_)))
    );
    assert!(tlog.with_extension("json").is_file());
}
