//! MAVLink 2 signing of the real daemon binary over real UDP on loopback: `cmufc keygen`
//! makes the key, `cmufc run` with `[signing]` signs what it sends its peers, refuses and
//! counts what a fake peer sends unsigned, signed with another key or replayed, keeps its
//! timestamp across a restart, and never writes the key to its log.
//!
//! Ports: offset 6000 (FC udpin 20540, daemon peer link 21000, fake peer 21001), clear of
//! the other tests. Run it in a network namespace of its own when others share the machine.

use cmufc_core::ingest::PeerGate;
use cmufc_core::proto::{self, COMP_ONBOARD, MavHeader, MavMessage};
use cmufc_core::signing::{Signer, SigningKey, Verifier, timestamp_of_unix_us};
use mavlink::dialects::ardupilotmega::HEARTBEAT_DATA;
use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const FC_PORT: u16 = 20540;
const DAEMON_PORT: u16 = 21000;
const PEER_PORT: u16 = 21001;

struct Daemon(Child, PathBuf);
impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}
impl Daemon {
    /// Stops it with SIGTERM (a clean exit: the final report and the timestamp are written).
    fn stop(mut self) -> String {
        // SAFETY: kill(2) on our own child's pid.
        unsafe { libc::kill(self.0.id() as i32, libc::SIGTERM) };
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(10) {
            if let Ok(Some(_)) = self.0.try_wait() {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        std::fs::read_to_string(&self.1).unwrap_or_default()
    }
}

fn unix_us() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_micros() as u64
}

fn cmufc() -> Command {
    Command::new(env!("CARGO_BIN_EXE_cmufc"))
}

fn start(dir: &Path, key: &Path, run: u32) -> Daemon {
    let cfg = format!(
        r#"sysid = 1
[fc]
connection = "udpin:127.0.0.1:{FC_PORT}"
[peers]
bind = "127.0.0.1:{DAEMON_PORT}"
send_to = ["127.0.0.1:{PEER_PORT}"]
[mission]
vehicles = [1, 2]
origin = {{ lat_deg = 47.397742, lon_deg = 8.545594, alt_m = 488.0 }}
spacing_m = 30
min_spacing_m = 20
altitude_m = 4
start = [0, 0]
target = [0, 2000]
[log]
dir = "{logs}"
[signing]
key_file = "{key}"
"#,
        logs = dir.join("logs").display(),
        key = key.display()
    );
    let path = dir.join("vehicle.toml");
    std::fs::write(&path, cfg).unwrap();
    let log = dir.join(format!("daemon-{run}.log"));
    let child = cmufc()
        .args(["run", "--config"])
        .arg(&path)
        .env("RUST_LOG", "debug")
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    Daemon(child, log)
}

/// Signed timestamps of the daemon's frames heard on `sock` for `secs`, verified with `key`.
fn hear(sock: &UdpSocket, key: &SigningKey, secs: f64) -> (Vec<u64>, u64) {
    let mut gate = PeerGate::new(Some(Verifier::new(key.clone(), 0)));
    let mut ts = Vec::new();
    let mut buf = [0u8; 2048];
    let t0 = Instant::now();
    while t0.elapsed().as_secs_f64() < secs {
        if let Ok((n, _)) = sock.recv_from(&mut buf) {
            let before = gate.verifier.as_ref().unwrap().stats.verified;
            gate.admit(&buf[..n], timestamp_of_unix_us(unix_us()), |_| {});
            if gate.verifier.as_ref().unwrap().stats.verified > before {
                let t = u64::from_le_bytes([
                    buf[n - 12],
                    buf[n - 11],
                    buf[n - 10],
                    buf[n - 9],
                    buf[n - 8],
                    buf[n - 7],
                    0,
                    0,
                ]);
                ts.push(t);
            }
        }
    }
    let st = gate.verifier.as_ref().unwrap().stats;
    (ts, st.rejected())
}

#[test]
fn the_daemon_signs_refuses_counts_and_keeps_its_timestamp() {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("signing-daemon");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();

    // cmufc keygen: 0600, refuses to overwrite, --force replaces.
    let key_path = dir.join("formation.key");
    let o = cmufc()
        .args(["keygen", "--out"])
        .arg(&key_path)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(&key_path).unwrap();
    let key = SigningKey::parse(&text).unwrap();
    assert!(String::from_utf8_lossy(&o.stdout).contains(&key.key_id()));
    let o = cmufc()
        .args(["keygen", "--out"])
        .arg(&key_path)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("exists; not replaced"));
    assert_eq!(std::fs::read_to_string(&key_path).unwrap(), text);
    let hex = text.lines().last().unwrap().to_string();

    let peer = UdpSocket::bind(("127.0.0.1", PEER_PORT)).unwrap();
    peer.set_read_timeout(Some(Duration::from_millis(50)))
        .unwrap();
    let d = start(&dir, &key_path, 1);

    // What it sends its peers is signed with the formation key, timestamps rising.
    let (ts1, refused) = hear(&peer, &key, 2.0);
    assert!(ts1.len() >= 10, "heard {} signed frames", ts1.len());
    assert_eq!(refused, 0);
    assert!(ts1.windows(2).all(|w| w[1] > w[0]), "{ts1:?}");

    // A peer (sysid 2) sends one good frame, then an unsigned one, one signed with another
    // key, and the good one again.
    let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
    let h = MavHeader {
        system_id: 2,
        component_id: COMP_ONBOARD,
        sequence: 0,
    };
    let now = timestamp_of_unix_us(unix_us());
    let mut good = Vec::new();
    Signer::new(key.clone(), 2, 0).encode(h, &hb, now, &mut good);
    let mut plain = Vec::new();
    proto::encode(h, &hb, &mut plain);
    let mut wrong = Vec::new();
    Signer::new(SigningKey::from_bytes([7; 32]), 2, 0).encode(h, &hb, now + 1, &mut wrong);
    let to = ("127.0.0.1", DAEMON_PORT);
    for f in [&good, &plain, &wrong, &good] {
        peer.send_to(f, to).unwrap();
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(1500));
    let log = d.stop();

    // The refusals are counted by reason, in the log line and the final report.
    assert!(
        log.contains("inputs refused so far: unsigned 1, bad signature 1, replayed 1"),
        "{log}"
    );
    assert!(
        log.contains("verified: 1, unsigned: 1, bad_signature: 1, replayed: 1"),
        "{log}"
    );
    assert!(log.contains("signing: true"), "{log}");
    // The key id is logged, the key never is.
    assert!(log.contains(&key.key_id()), "{log}");
    assert!(
        !log.to_lowercase().contains(&hex[..16]),
        "the key is in the log"
    );
    // The field log holds the counters as decisions.
    let tlogs: Vec<PathBuf> = std::fs::read_dir(dir.join("logs"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "tlog"))
        .collect();
    let mut names = Vec::new();
    for t in &tlogs {
        let mut st = proto::DecodeStats::default();
        for r in cmufc_core::tlog::read(&std::fs::read(t).unwrap(), &mut st) {
            if let MavMessage::NAMED_VALUE_FLOAT(n) = &r.frame.msg {
                let s = n
                    .name
                    .to_str()
                    .unwrap_or("")
                    .trim_end_matches('\0')
                    .to_string();
                names.push((s, n.value));
            }
        }
    }
    assert!(
        names.iter().any(|(n, v)| n == "RJ_BADSIG" && *v == 1.0),
        "{names:?}"
    );

    // The timestamp file holds the latest timestamp; a restart starts above it even if
    // it had been ahead of the clock.
    let ts_file = dir.join("logs/signing-timestamp-1");
    let stored: u64 = std::fs::read_to_string(&ts_file)
        .unwrap()
        .trim()
        .parse()
        .unwrap();
    assert!(stored >= *ts1.last().unwrap(), "{stored}");
    let ahead = stored + 30 * 100_000; // 30 s ahead of the clock
    std::fs::write(&ts_file, format!("{ahead}\n")).unwrap();
    // Drop what the first run sent after we stopped listening.
    let mut buf = [0u8; 2048];
    while peer.recv_from(&mut buf).is_ok() {}
    let d = start(&dir, &key_path, 2);
    let (ts2, _) = hear(&peer, &key, 1.5);
    drop(d);
    assert!(!ts2.is_empty());
    assert!(ts2[0] > ahead, "{} <= {ahead}", ts2[0]);

    // cmufc check reports the real state: on, the key id, what it verified and refused.
    let check = cmufc()
        .args([
            "check",
            "--timeout",
            "2",
            "--connect-timeout",
            "0",
            "--config",
        ])
        .arg(dir.join("vehicle.toml"))
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(700));
    let now = timestamp_of_unix_us(unix_us());
    let mut good = Vec::new();
    Signer::new(key.clone(), 2, 0).encode(h, &hb, now, &mut good);
    for f in [&good, &plain, &plain] {
        peer.send_to(f, to).unwrap();
    }
    let out = check.wait_with_output().unwrap();
    let out = String::from_utf8_lossy(&out.stdout);
    let row = out
        .lines()
        .find(|l| l.starts_with("signing"))
        .unwrap_or_else(|| panic!("{out}"));
    assert!(row.contains("warn"), "{row}");
    assert!(
        row.contains(&format!("(id {})", key.key_id())) && row.contains("verified 1,"),
        "{row}"
    );
    assert!(
        row.contains("unsigned 2") && row.contains("formation members 2"),
        "{row}"
    );
    assert!(!out.contains(&hex[..16]));
}
