//! `cmufc radio-iw`: a link-report adapter for Linux Wi-Fi radios (802.11s, ad-hoc,
//! batman-adv over Wi-Fi). It reads the nl80211 station and survey statistics through
//! `iw dev <if> station dump` and `iw dev <if> survey dump`, and sends the daemon one link
//! report (`linkq::LinkReport`: the channel's noise as the floor, each known peer's signal)
//! per period, as the `DATA96` frame of docs/deploy.md §6.1 from (own system id, component
//! 68) to `[peers] radio_report_bind`.
//!
//! The parsers are pure and unit-tested on recorded replies; the command is the IO around
//! them.

use anyhow::{Context, Result, anyhow, bail};
use cmufc_core::linkq::{COMP_RADIO, LinkReport};
use cmufc_core::proto::{self, MavHeader};
use cmufc_core::swarm_id::SwarmId;
use std::collections::BTreeMap;
use std::net::{SocketAddr, UdpSocket};
use std::process::ExitCode;
use std::time::Duration;

/// Arguments of `cmufc radio-iw`.
#[derive(clap::Args, Debug)]
pub struct RadioIwArgs {
    /// The Wi-Fi interface of the formation's network.
    #[arg(long)]
    pub interface: String,
    /// This vehicle's MAVLink system id (the report's sender).
    #[arg(long)]
    pub sysid: u8,
    /// A peer's radio: MAC=ID, ID its system id (or 256 x bank + system id above 254
    /// vehicles); repeat for each; stations not listed are left out.
    #[arg(long = "peer", value_name = "MAC=ID", value_parser = parse_peer)]
    pub peers: Vec<(String, SwarmId)>,
    /// Where the daemon reads link reports (`[peers] radio_report_bind`).
    #[arg(long, default_value = "127.0.0.1:14601")]
    pub to: SocketAddr,
    /// Seconds between reports.
    #[arg(long, default_value_t = 0.5)]
    pub period: f64,
    /// Send one report and stop.
    #[arg(long)]
    pub once: bool,
}

fn parse_peer(s: &str) -> Result<(String, SwarmId), String> {
    let (mac, id) = s
        .split_once('=')
        .ok_or_else(|| format!("{s}: expected MAC=ID"))?;
    let mac = normal_mac(mac).ok_or_else(|| format!("{mac}: not a MAC address"))?;
    let n: u16 = id.parse().map_err(|_| {
        format!("{id}: not a vehicle id (its system id, or 256 x bank + system id)")
    })?;
    let id = SwarmId::try_from(n).map_err(|e| e.to_string())?;
    Ok((mac, id))
}

/// `aa:bb:cc:dd:ee:ff` in lower case, if `s` is a MAC address.
fn normal_mac(s: &str) -> Option<String> {
    let parts: Vec<&str> = s.trim().split(':').collect();
    (parts.len() == 6
        && parts
            .iter()
            .all(|p| p.len() == 2 && p.chars().all(|c| c.is_ascii_hexdigit())))
    .then(|| s.trim().to_ascii_lowercase())
}

/// Each station's MAC and its `signal` (the last frame's, dBm) in `iw dev <if> station
/// dump` output. A station without a readable signal is left out.
pub fn parse_station_dump(text: &str) -> Vec<(String, f64)> {
    let mut out = Vec::new();
    let mut mac: Option<String> = None;
    for line in text.lines() {
        let t = line.trim();
        if let Some(rest) = t.strip_prefix("Station ") {
            mac = rest.split_whitespace().next().and_then(normal_mac);
        } else if let (Some(m), Some(v)) = (&mac, t.strip_prefix("signal:")) {
            // "signal:  \t-52 [-54, -56] dBm": the first number is the combined signal.
            if let Some(dbm) = v.split_whitespace().next().and_then(|x| x.parse().ok()) {
                out.push((m.clone(), dbm));
            }
            mac = None;
        }
    }
    out
}

/// The `noise` (dBm) of the channel marked `[in use]` in `iw dev <if> survey dump` output.
pub fn parse_survey_dump(text: &str) -> Option<f64> {
    let mut in_use = false;
    for line in text.lines() {
        let t = line.trim();
        if t.starts_with("Survey data from") {
            in_use = false;
        } else if let Some(f) = t.strip_prefix("frequency:") {
            in_use = f.contains("[in use]");
        } else if let (true, Some(v)) = (in_use, t.strip_prefix("noise:")) {
            return v.split_whitespace().next().and_then(|x| x.parse().ok());
        }
    }
    None
}

/// The link report of one reading: the survey's noise as the floor, and the signal of each
/// station `peers` maps to a system id (within the schema's [-160, 30] dBm).
pub fn report(
    stations: &[(String, f64)],
    noise: Option<f64>,
    peers: &[(String, SwarmId)],
) -> LinkReport {
    let ids: BTreeMap<&str, SwarmId> = peers.iter().map(|(m, id)| (m.as_str(), *id)).collect();
    let ok = |x: f64| (-160.0..=30.0).contains(&x);
    LinkReport {
        floor_dbm: noise.filter(|&n| ok(n)),
        rssi: stations
            .iter()
            .filter(|(_, s)| ok(*s))
            .filter_map(|(m, s)| Some((*ids.get(m.as_str())?, *s)))
            .take(30)
            .collect(),
    }
}

fn iw(interface: &str, what: &str) -> Result<String> {
    let out = std::process::Command::new("iw")
        .args(["dev", interface, what, "dump"])
        .output()
        .context("running iw (install the iw package)")?;
    if !out.status.success() {
        bail!(
            "iw dev {interface} {what} dump: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

/// Runs `cmufc radio-iw`.
pub fn run_cmd(a: RadioIwArgs) -> Result<ExitCode> {
    if !(a.period.is_finite() && a.period >= 0.05) {
        return Err(anyhow!("--period {} is below 0.05 s", a.period));
    }
    let sock = UdpSocket::bind("0.0.0.0:0").context("opening a UDP socket")?;
    let mut seq: u8 = 0;
    loop {
        let stations = parse_station_dump(&iw(&a.interface, "station")?);
        let noise = parse_survey_dump(&iw(&a.interface, "survey")?);
        let rep = report(&stations, noise, &a.peers);
        let mut buf = Vec::new();
        let header = MavHeader {
            system_id: u32::from(a.sysid),
            component_id: COMP_RADIO,
            sequence: seq,
        };
        proto::encode(header, &rep.to_msg(), &mut buf);
        seq = seq.wrapping_add(1);
        if let Err(e) = sock.send_to(&buf, a.to) {
            eprintln!("sending to {}: {e}", a.to);
        }
        if a.once {
            println!(
                "sent: floor {:?} dBm, {} of {} stations known",
                rep.floor_dbm,
                rep.rssi.len(),
                stations.len()
            );
            return Ok(ExitCode::SUCCESS);
        }
        std::thread::sleep(Duration::from_secs_f64(a.period));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `iw dev mesh0 station dump` on an 802.11s mesh point (iw 5.19), two peers.
    const STATIONS: &str = "Station 02:1a:11:f0:3c:01 (on mesh0)
\tinactive time:\t40 ms
\trx bytes:\t5512394
\trx packets:\t40213
\ttx bytes:\t3374412
\ttx packets:\t21872
\ttx retries:\t1031
\ttx failed:\t3
\tsignal:  \t-61 [-63, -64] dBm
\tsignal avg:\t-62 [-64, -65] dBm
\ttx bitrate:\t65.0 MBit/s MCS 7
\trx bitrate:\t58.5 MBit/s MCS 6
\tmesh llid:\t28470
\tmesh plink:\tESTAB
Station 02:1A:11:F0:3C:02 (on mesh0)
\tinactive time:\t120 ms
\tsignal:  \t-78 [-80, -81] dBm
\tsignal avg:\t-77 [-79, -80] dBm
\tmesh plink:\tESTAB
Station 02:1a:11:f0:3c:09 (on mesh0)
\tinactive time:\t9000 ms
\tsignal:  \t-90 dBm
";

    /// `iw dev mesh0 survey dump` (ath9k), the mesh on 2437 MHz.
    const SURVEY: &str = "Survey data from mesh0
\tfrequency:\t\t\t2412 MHz
\tnoise:\t\t\t\t-95 dBm
\tchannel active time:\t\t120 ms
Survey data from mesh0
\tfrequency:\t\t\t2437 MHz [in use]
\tnoise:\t\t\t\t-91 dBm
\tchannel active time:\t\t61213 ms
\tchannel busy time:\t\t9012 ms
\tchannel receive time:\t\t7211 ms
\tchannel transmit time:\t\t1201 ms
Survey data from mesh0
\tfrequency:\t\t\t2462 MHz
";

    #[test]
    fn a_recorded_station_and_survey_dump_make_a_link_report() {
        let st = parse_station_dump(STATIONS);
        assert_eq!(
            st,
            vec![
                ("02:1a:11:f0:3c:01".to_string(), -61.0),
                ("02:1a:11:f0:3c:02".to_string(), -78.0),
                ("02:1a:11:f0:3c:09".to_string(), -90.0),
            ]
        );
        assert_eq!(parse_survey_dump(SURVEY), Some(-91.0));
        let peers = vec![
            parse_peer("02:1a:11:f0:3c:01=2").unwrap(),
            parse_peer("02:1A:11:F0:3C:02=3").unwrap(),
        ];
        let rep = report(&st, parse_survey_dump(SURVEY), &peers);
        assert_eq!(rep.floor_dbm, Some(-91.0));
        assert_eq!(rep.rssi, vec![(2u8.into(), -61.0), (3u8.into(), -78.0)]);
        // What the daemon decodes is what was read.
        let cmufc_core::proto::MavMessage::DATA96(d) = rep.to_msg() else {
            panic!("not a DATA96");
        };
        assert_eq!(LinkReport::from_msg(&d).unwrap(), rep);
    }

    #[test]
    fn replies_without_the_numbers_give_nothing_and_bad_peers_are_refused() {
        assert!(parse_station_dump("").is_empty());
        assert!(parse_station_dump("Station zz:1a (on mesh0)\n\tsignal: -60 dBm\n").is_empty());
        assert_eq!(
            parse_survey_dump("Survey data from mesh0\n\tfrequency: 2412 MHz\n\tnoise: -95 dBm\n"),
            None
        );
        assert_eq!(
            parse_survey_dump(
                "Survey data from mesh0\n\tfrequency: 2437 MHz [in use]\n\tnoise: n/a\n"
            ),
            None
        );
        assert!(parse_peer("02:1a:11:f0:3c=2").is_err());
        assert!(parse_peer("02:1a:11:f0:3c:01=0").is_err());
        assert!(parse_peer("02:1a:11:f0:3c:01=255").is_err());
        assert!(parse_peer("02:1a:11:f0:3c:01=512").is_err());
        // Bank 1's system id 44 (docs/deploy.md §6.2).
        assert_eq!(parse_peer("02:1a:11:f0:3c:01=300").unwrap().1.get(), 300);
        assert!(parse_peer("02:1a:11:f0:3c:01").is_err());
    }
}
