//! `cmufc sitl`: the scenario's vehicles as MAVLink endpoints on UDP/TCP, in real time or
//! faster, with a PX4-like or ArduPilot-like personality; a GCS port; and the peer radio
//! hub that applies the channel model to daemon-to-daemon traffic.
//!
//! Ports (all on 127.0.0.1 by default), vehicle index k = 0..N-1:
//! - PX4: the vehicle binds 14580+k and sends to 14540+k (PX4 SITL's offboard API ports):
//!   the daemon connects with `udpin:127.0.0.1:<14540+k>`;
//! - ArduPilot: the vehicle serves TCP 5760+10k (ArduPilot SITL's): `tcpout:127.0.0.1:<5760+10k>`;
//! - GCS: every vehicle also binds 18570+k and streams to the GCS address (14550), which
//!   QGroundControl and MAVProxy listen on by default;
//! - radio hub: 14600; daemons send their peer frames there;
//! - link reports: with `--report-port BASE`, each vehicle's radio reports on itself (its
//!   floor, each peer's RSSI, as the lockstep simulator's does) every 0.5 s to BASE+k,
//!   where its daemon's `[peers] radio_report_bind` listens (`cmufc launch`: 16800+k).
//!
//! With `--configs DIR` instead of a scenario, the world is the configs' mission
//! ([`crate::fleet`]), each vehicle is served where its daemon's `fc.connection` points
//! ([`Endpoint::for_connection`], the same rule that gives the ports above), the radio
//! hub where `peers.send_to` points, and the link reports where `peers.radio_report_bind`
//! does. `--pilot` adds each vehicle's safety pilot
//! ([`cmufc_sitl::pilot`]), who arms when a daemon with `fc.auto_arm = false` asks.

pub use crate::endpoint::{Endpoint, UDPIN_VEHICLE_PORT_ABOVE};
use crate::simcmd;
use anyhow::Context;
use cmufc_core::geo::{Ne, ne};
use cmufc_core::law::LawContext;
use cmufc_core::mission::Controller;
use cmufc_core::proto::{self, COMP_AUTOPILOT, DecodeStats, MavHeader, MavMessage};
use cmufc_core::swarm_id::SwarmId;
use cmufc_sitl::metrics::{Announcement, FlightMetrics, Reassembler, RepairTally, RunFacts};
use cmufc_sitl::personality::{Autopilot, FcConfig, FlightController};
use cmufc_sitl::pilot::{Pilot, PilotConfig};
use cmufc_sitl::scenario::{Resolved, Scenario};
use cmufc_sitl::sim::{SimResult, TraceRow};
use cmufc_sitl::vehicle::Vehicle;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;
use std::io::Write;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, UdpSocket};
use tokio::sync::mpsc;

mod transport;
mod world;
use transport::*;
use world::{World, world};

/// Autopilot personality on the command line.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum AutopilotArg {
    /// PX4: OFFBOARD, 1 s offboard-loss failsafe, ports 14540+i (scenario).
    Px4,
    /// ArduPilot: GUIDED, 3 s velocity timeout, TCP 5760+10i (scenario).
    Ardupilot,
}

/// Simulated time the vehicles are watched after every daemon announced its mission end,
/// s: ArduPilot's GUIDED hold stops for 6 s, then GUIDED's 3 s setpoint timeout passes.
pub const END_WATCH_S: f64 = 15.0;

/// Arguments of `cmufc sitl`.
#[derive(clap::Args, Debug, Clone)]
#[group(skip)]
#[command(group(clap::ArgGroup::new("world").required(true).args(["scenario", "configs"])))]
pub struct SitlArgs {
    /// Scenario file (or --configs).
    pub scenario: Option<PathBuf>,
    /// A folder of per-vehicle daemon configs instead of a scenario: the world is their
    /// [mission], each vehicle is served where its fc.connection points, the radio hub where
    /// peers.send_to points (e.g. config/sitl/field-5).
    #[arg(long, value_name = "DIR")]
    pub configs: Option<PathBuf>,
    /// Simulate each vehicle's safety pilot, who arms (and selects OFFBOARD/GUIDED) when its
    /// daemon asks: for daemons with fc.auto_arm = false, like the field configs.
    #[arg(long)]
    pub pilot: bool,
    /// Autopilot personality.
    #[arg(long, value_enum, default_value_t = AutopilotArg::Px4)]
    pub autopilot: AutopilotArg,
    /// Simulated seconds per wall second.
    #[arg(long, default_value_t = 1.0)]
    pub speedup: f64,
    /// Seed (default: the scenario's).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Where to write summary.json, trace.csv and plots when the mission ends.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// GCS address the vehicles stream to.
    #[arg(long, default_value = "127.0.0.1:14550")]
    pub gcs: SocketAddr,
    /// UDP port of the peer radio hub (with --configs: peers.send_to).
    #[arg(long, default_value_t = 14600, conflicts_with = "configs")]
    pub radio_port: u16,
    /// Each vehicle's radio reports on itself (its floor, each peer's RSSI: a link report,
    /// docs/deploy.md §6.1) every 0.5 s, vehicle k's to this port + k on --bind, where its
    /// daemon's [peers] radio_report_bind listens. Default: no reports (with --configs,
    /// they go where each config's radio_report_bind points).
    #[arg(long, value_name = "BASE", conflicts_with = "configs")]
    pub report_port: Option<u16>,
    /// What the daemons are told of the world's interferers (default: the scenario's
    /// [sim] interference); `sensed` has them locate the unknown ones from the reports.
    #[arg(long, value_enum, conflicts_with = "configs")]
    pub interference: Option<crate::sweep::InterferenceArg>,
    /// Address to bind everything on.
    #[arg(long, default_value = "127.0.0.1")]
    pub bind: std::net::IpAddr,
    /// Offset added to every port (to run several SITLs side by side); with --configs,
    /// to the GCS ports only (the configs name the others).
    #[arg(long, default_value_t = 0)]
    pub port_offset: u16,
    /// ArduPilot's EKF delay before arming is allowed, simulated seconds.
    #[arg(long, default_value_t = 5.0)]
    pub ekf_delay_s: f64,
    /// Stop after this many simulated seconds (default: the scenario's duration).
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// Radio impairment: every peer frame is lost with this probability (0-1), on top of
    /// the channel model and any packet_loss fault.
    #[arg(long, default_value_t = 0.0)]
    pub radio_loss: f64,
    /// Radio impairment: every delivered peer frame is held this long, simulated ms.
    #[arg(long, default_value_t = 0.0)]
    pub radio_delay_ms: f64,
    /// Radio impairment: plus a uniform random extra delay up to this, simulated ms, which
    /// reorders frames.
    #[arg(long, default_value_t = 0.0)]
    pub radio_jitter_ms: f64,
}

/// The daemon's FC connection string for vehicle `k`.
pub fn fc_connection(a: AutopilotArg, bind: std::net::IpAddr, k: usize, offset: u16) -> String {
    match a {
        AutopilotArg::Px4 => format!("udpin:{bind}:{}", 14540 + offset + k as u16),
        AutopilotArg::Ardupilot => format!("tcpout:{bind}:{}", 5760 + offset + 10 * k as u16),
    }
}

/// Which link of a vehicle a frame came in on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Via {
    /// The daemon's FC link, with the sender's address on UDP.
    Daemon(Option<SocketAddr>),
    /// The vehicle's GCS port.
    Gcs,
}

enum Inbound {
    /// A frame for vehicle k.
    Vehicle(usize, Vec<u8>, Via),
    /// A peer frame to the radio hub, from `SocketAddr`.
    Radio(Vec<u8>, SocketAddr),
}

/// Runs `cmufc sitl`.
pub fn run_cmd(a: SitlArgs) -> anyhow::Result<ExitCode> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    rt.block_on(serve(a))
}

async fn serve(a: SitlArgs) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(
        a.speedup.is_finite() && a.speedup > 0.0 && a.speedup <= 200.0,
        "--speedup must be in (0, 200]"
    );
    anyhow::ensure!(
        (0.0..=1.0).contains(&a.radio_loss),
        "--radio-loss must be in [0, 1]"
    );
    anyhow::ensure!(
        a.radio_delay_ms.is_finite()
            && a.radio_jitter_ms.is_finite()
            && (0.0..=10_000.0).contains(&a.radio_delay_ms)
            && (0.0..=10_000.0).contains(&a.radio_jitter_ms),
        "--radio-delay-ms and --radio-jitter-ms must be in [0, 10000]"
    );
    let World {
        sc,
        resolved,
        seed,
        endpoints,
        hub,
        reports,
    } = world(&a)?;
    let m = resolved.mission.clone();
    let ctx = LawContext::new(&m)?;
    let n = m.uavs;
    let dt = 0.01;
    let duration = a.duration_s.unwrap_or(sc.sim.duration_s);
    let (tx_in, mut rx_in) = mpsc::channel::<Inbound>(8192);

    // Vehicle sockets.
    let mut daemon_udp: Vec<Option<Arc<UdpSocket>>> = Vec::new();
    let mut daemon_remote: Vec<Option<SocketAddr>> = vec![None; n];
    // `udpout` daemons: the vehicle answers whoever sent to it last.
    let mut learn_remote = vec![false; n];
    let mut tcp_tx: Vec<Option<mpsc::Sender<Vec<u8>>>> = vec![None; n];
    let mut gcs_socks = Vec::new();
    for (k, e) in endpoints.iter().enumerate() {
        match *e {
            Endpoint::Udp { bind, to } => {
                let s = Arc::new(
                    UdpSocket::bind(bind)
                        .await
                        .with_context(|| format!("binding vehicle {k}'s UDP port {bind}"))?,
                );
                daemon_remote[k] = to;
                learn_remote[k] = to.is_none();
                spawn_udp_reader(s.clone(), tx_in.clone(), move |b, from| {
                    Inbound::Vehicle(k, b, Via::Daemon(Some(from)))
                });
                daemon_udp.push(Some(s));
            }
            Endpoint::Tcp { listen } => {
                let l = TcpListener::bind(listen)
                    .await
                    .with_context(|| format!("binding vehicle {k}'s TCP port {listen}"))?;
                let (otx, orx) = mpsc::channel::<Vec<u8>>(4096);
                tcp_tx[k] = Some(otx);
                spawn_tcp_server(l, k, tx_in.clone(), orx);
                daemon_udp.push(None);
            }
        }
        let g = Arc::new(UdpSocket::bind((a.bind, 18570 + a.port_offset + k as u16)).await?);
        spawn_udp_reader(g.clone(), tx_in.clone(), move |b, _| {
            Inbound::Vehicle(k, b, Via::Gcs)
        });
        gcs_socks.push(g);
    }
    let radio = Arc::new(
        UdpSocket::bind(hub)
            .await
            .with_context(|| format!("binding the radio hub {hub}"))?,
    );
    spawn_udp_reader(radio.clone(), tx_in.clone(), Inbound::Radio);
    drop(tx_in);

    let ap = match a.autopilot {
        AutopilotArg::Px4 => Autopilot::Px4,
        AutopilotArg::Ardupilot => Autopilot::ArduPilot,
    };
    anyhow::ensure!(
        ap == Autopilot::Px4 || sc.vehicle.failsafe == cmufc_sitl::personality::LossAction::Hold,
        "vehicle.failsafe = {:?} is PX4's COM_OBL_RC_ACT; ArduPilot's GUIDED only stops and \
         holds: fly it with --autopilot px4",
        sc.vehicle.failsafe
    );
    let mut vehicles: Vec<Vehicle> = Vec::new();
    let mut fcs: Vec<FlightController> = Vec::new();
    for k in 0..n {
        let p = resolved.spawn[k];
        vehicles.push(Vehicle::new(
            resolved.ids[k].sysid(),
            [p.x, p.y, 0.0],
            sc.vehicle.for_autopilot(ap),
        ));
        let mut fc = match ap {
            Autopilot::Px4 => FcConfig::px4(resolved.ids[k].sysid()),
            Autopilot::ArduPilot => {
                let mut c = FcConfig::ardupilot(resolved.ids[k].sysid());
                c.ekf_ready_after_s = a.ekf_delay_s;
                // GUID_OPTIONS = 1, as docs/deploy.md sets it: the pilot arms in GUIDED
                // from the RC.
                c.guided_rc_arming = true;
                c
            }
        };
        fc.home = [p.x, p.y, 0.0];
        fc.loss_action = sc.vehicle.failsafe;
        fc.set_params(sc.vehicle.fc_params(ap));
        fcs.push(FlightController::new(fc));
    }
    println!(
        "cmufc sitl: {} ({}), {n} vehicles, {:?}, vehicle model {}, speedup {}x",
        sc.name,
        m.controller.name(),
        a.autopilot,
        sc.vehicle.model.for_autopilot(ap).name(),
        a.speedup
    );
    for (k, e) in endpoints.iter().enumerate() {
        let daemon = match *e {
            Endpoint::Udp { to: Some(to), .. } => format!("udpin:{to}"),
            Endpoint::Udp { bind, to: None } => format!("udpout:{bind}"),
            Endpoint::Tcp { listen } => format!("tcpout:{listen}"),
        };
        println!(
            "  vehicle {} ({}): daemon {}   GCS {} -> {}",
            k,
            resolved.ids[k].address(),
            daemon,
            SocketAddr::new(a.bind, 18570 + a.port_offset + k as u16),
            a.gcs
        );
    }
    println!("  radio hub: udp {hub}");
    if reports.iter().any(Option::is_some) {
        let to: Vec<String> = reports
            .iter()
            .map(|r| r.map_or_else(|| "-".into(), |r| r.to_string()))
            .collect();
        println!(
            "  radio link reports every {} s to: {}",
            cmufc_sitl::world::REPORT_PERIOD_S,
            to.join(" ")
        );
    }
    if m.sense_interference {
        println!(
            "  interference {}: the daemons locate the sources from their radios' reports",
            sc.sim.interference.name()
        );
    }
    if a.pilot {
        let p = PilotConfig::default();
        println!(
            "  pilots: arm when the daemon asks, after {} s (retry every {} s)",
            p.reaction_s, p.retry_s
        );
    }
    println!("ready");
    let _ = std::io::stdout().flush();

    // World loop.
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x0052_4144_494F);
    // Faults (`[[faults]]`, sitl/src/faults.rs). A daemon restart is the launcher's to do.
    let faults = cmufc_sitl::faults::Faults::drawn(&sc.faults, seed);
    let mut fault_rng = ChaCha8Rng::seed_from_u64(seed ^ 0x0FA0_17ED);
    // The radios' measurement noise, a stream of its own (as in the lockstep simulator).
    let mut report_rng = ChaCha8Rng::seed_from_u64(seed ^ 0x00AD_10C0);
    let report_every = (cmufc_sitl::world::REPORT_PERIOD_S / dt).round() as u64;
    let mut report_seq = vec![0u8; n];
    let mut report_buf = Vec::with_capacity(280);
    let mut dead = vec![false; n];
    // Companions dead for good (`companion_dead`): silent, their vehicles in the air under
    // their FC's failsafe; with the lost ones they leave the mission metrics (`gone`).
    let mut silent = vec![false; n];
    let mut silent_at: Vec<Option<f64>> = vec![None; n];
    let mut gone = vec![false; n];
    // Daemons down (`daemon_restart`, `companion_dead`): `cmufc launch` kills and restarts
    // them on the `daemon <sysid> down|up` lines printed here, so the faults keep the
    // simulated clock even when a loaded machine slows it down.
    let mut daemon_down = vec![false; n];
    // Fault times count from the moment every vehicle is at altitude (the lockstep
    // simulator's t = 0); before it no fault is active.
    let mut airborne_at: Option<f64> = None;
    // The impaired radio's frames in flight (--radio-delay-ms, --radio-jitter-ms).
    let mut in_flight: std::collections::BinaryHeap<InFlight> = Default::default();
    let mut flight_seq = 0u64;
    let wall0 = Instant::now();
    let mut step: u64 = 0;
    let mut t = 0.0;
    let mut peer_addr: BTreeMap<SwarmId, SocketAddr> = BTreeMap::new();
    let mut slots: Vec<Option<Ne>> = vec![None; n];
    let mut scales: Vec<f64> = vec![f64::NAN; n];
    let mut arrived: Vec<Option<f64>> = vec![None; n];
    let mut all_arrived_at: Option<f64> = None;
    let mut stats = DecodeStats::default();
    // The metrics (cmufc_sitl::metrics), from what the SITL observes: the true positions,
    // the companions' SLOT vectors (slot target and scale) and their repair announcements
    // (STATUSTEXT), which cross the radio hub. Connectivity counts from the moment every
    // vehicle is at altitude.
    let mut metrics = FlightMetrics::new(&m, ctx.route.length());
    let mut tally = RepairTally::new(n);
    let mut texts = vec![Reassembler::default(); n];
    let mut sampling = false;
    let (mut sent, mut delivered) = (0u64, 0u64);
    // What each daemon puts on the radio, as the hub receives it.
    let mut load = cmufc_sitl::radio_load::RadioLoadMeter::new(n);
    let mut trace = Vec::new();
    let links = ctx.formation.links().to_vec();
    let index_of = |id: SwarmId| resolved.ids.iter().position(|&s| s == id);
    let mut interval = tokio::time::interval(Duration::from_secs_f64(dt / a.speedup));
    // Behind schedule (a loaded machine), simulated time slows down instead of jumping to
    // catch up: a burst of steps with no daemon answer in between would read as the
    // daemons' silence (PX4's 1 s offboard loss is 0.1 s of wall time at 10x).
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut rc = vec![f64::INFINITY; n];
    let mut pilots: Vec<Option<Pilot>> = (0..n)
        .map(|_| a.pilot.then(|| Pilot::new(PilotConfig::default())))
        .collect();
    let mut out_links = VehicleLinks {
        sysids: resolved.ids.iter().map(|id| id.sysid()).collect(),
        seqs: vec![0u8; n],
        daemon_udp,
        daemon_remote,
        tcp_tx,
        gcs: gcs_socks,
        gcs_addr: a.gcs,
        pending: vec![Vec::with_capacity(FC_DATAGRAM_MAX); n],
        fc_down: vec![false; n],
    };
    loop {
        tokio::select! {
            _ = interval.tick() => {}
            _ = tokio::signal::ctrl_c() => break,
        }
        // Everything that arrived since the last step.
        let ft_in = airborne_at.map_or(f64::NEG_INFINITY, |t0| t - t0);
        while let Ok(inb) = rx_in.try_recv() {
            match inb {
                Inbound::Vehicle(k, bytes, via) => {
                    // A lost vehicle hears nothing; a dropped FC link carries nothing from
                    // the daemon (the GCS still gets through).
                    if dead[k] || (out_links.fc_down[k] && via != Via::Gcs) {
                        continue;
                    }
                    if let (Via::Daemon(Some(from)), true) = (via, learn_remote[k]) {
                        out_links.daemon_remote[k] = Some(from);
                    }
                    let mut frames = Vec::new();
                    proto::decode_all(&bytes, &mut stats, |f| frames.push(f));
                    for f in frames {
                        // Like PX4 and ArduPilot with forwarding on, the vehicle relays its
                        // companion's own messages (HEARTBEAT of an onboard controller,
                        // STATUSTEXT) to the GCS, so the daemon shows up there.
                        if f.header.component_id == resolved.ids[k].component()
                            && matches!(f.msg, MavMessage::HEARTBEAT(_) | MavMessage::STATUSTEXT(_))
                        {
                            let mut b = Vec::with_capacity(64);
                            proto::encode(f.header, &f.msg, &mut b);
                            let _ = out_links.gcs[k].send_to(&b, a.gcs).await;
                            // The pilot reads the daemon's messages on the GCS.
                            if let (MavMessage::STATUSTEXT(s), Some(p)) =
                                (&f.msg, pilots[k].as_mut())
                            {
                                p.hear(t, s.text.to_str().unwrap_or(""));
                            }
                        }
                        let replies = fcs[k].handle(t, &f.header, &f.msg);
                        for r in replies {
                            out_links.send(k, &r).await;
                        }
                    }
                }
                Inbound::Radio(bytes, from) => {
                    let mut frames = Vec::new();
                    proto::decode_all(&bytes, &mut stats, |f| frames.push(f));
                    let Some(first) = frames.first() else {
                        continue;
                    };
                    let h = &first.header;
                    let Some(sys) = SwarmId::of_companion(h.system_id, h.component_id) else {
                        continue;
                    };
                    let Some(i) = index_of(sys) else { continue };
                    peer_addr.insert(sys, from);
                    // A datagram carries one control pass's frames: counted as frames.
                    let nf = frames.len() as u64;
                    if dead[i] || silent[i] {
                        continue;
                    }
                    load.sent(i, t, bytes.len(), nf);
                    for f in &frames {
                        match &f.msg {
                            MavMessage::DEBUG_VECT(d)
                                if d.name.to_str().is_ok_and(|s| s == "SLOT") =>
                            {
                                slots[i] = Some(ne(f64::from(d.x), f64::from(d.y)));
                                scales[i] = f64::from(d.z);
                                metrics.scale(f64::from(d.z));
                            }
                            MavMessage::STATUSTEXT(s)
                                if f.header.component_id == sys.component() =>
                            {
                                let text = s.text.to_str().unwrap_or("");
                                if arrived[i].is_none() && text.contains("target reached") {
                                    arrived[i] = Some(t);
                                }
                                if let Some(a) =
                                    texts[i].push(text).and_then(|t| Announcement::parse(&t))
                                {
                                    tally.announced(i, a);
                                }
                            }
                            _ => {}
                        }
                    }
                    // Deliver through the channel model.
                    let pi = ne(vehicles[i].pos[0], vehicles[i].pos[1]);
                    for (&sj, &addr) in &peer_addr {
                        if sj == sys {
                            continue;
                        }
                        let Some(j) = index_of(sj) else { continue };
                        sent += nf;
                        if dead[j]
                            || faults.cut(sys, sj, ft_in)
                            || fault_rng.random::<f64>() < faults.packet_loss(ft_in)
                        {
                            continue;
                        }
                        let d = (pi - ne(vehicles[j].pos[0], vehicles[j].pos[1])).norm();
                        let range = rc[i].min(rc[j]);
                        if d > range {
                            continue;
                        }
                        let margin = 10.0 * m.channel.alpha_uav * (range / d.max(1e-3)).log10();
                        let fade = sc.sim.radio_fade_margin_db;
                        if margin < fade && rng.random::<f64>() < 0.5 * (1.0 - margin / fade) {
                            continue;
                        }
                        if a.radio_loss > 0.0 && fault_rng.random::<f64>() < a.radio_loss {
                            continue;
                        }
                        delivered += nf;
                        let hold = (a.radio_delay_ms
                            + a.radio_jitter_ms * fault_rng.random::<f64>())
                            * 1e-3;
                        if hold > 0.0 {
                            in_flight.push(InFlight {
                                due: t + hold,
                                seq: flight_seq,
                                bytes: bytes.clone(),
                                to: addr,
                            });
                            flight_seq += 1;
                        } else {
                            let _ = radio.send_to(&bytes, addr).await;
                        }
                    }
                }
            }
        }
        // Frames the impaired radio held, now due.
        while in_flight.peek().is_some_and(|f| f.due <= t) {
            if let Some(f) = in_flight.pop() {
                let _ = radio.send_to(&f.bytes, f.to).await;
            }
        }
        // Physics and the personalities' streams.
        step += 1;
        t = step as f64 * dt;
        let ft = airborne_at.map_or(f64::NEG_INFINITY, |t0| t - t0);
        for k in 0..n {
            let id = resolved.ids[k];
            dead[k] |= faults.lost(id, ft);
            gone[k] |= dead[k];
            if dead[k] {
                continue;
            }
            // A dead companion (`cmufc launch` kills its daemon too) talks to neither its
            // FC nor the radio; the vehicle flies on under its FC's failsafe.
            silent[k] |= faults.companion_dead(id, ft);
            if silent[k] {
                silent_at[k].get_or_insert(t);
            }
            gone[k] = dead[k] || silent[k];
            let down = faults.daemon_down(id, ft);
            if down != daemon_down[k] {
                daemon_down[k] = down;
                let what = if down { "down" } else { "up" };
                println!("daemon {id} {what} at {ft:.2} s (fault time)");
                let _ = std::io::stdout().flush();
            }
            out_links.fc_down[k] = faults.fc_down(id, ft) || silent[k];
            let out = faults.step_vehicle(
                id,
                t,
                ft,
                dt,
                &mut fcs[k],
                &mut vehicles[k],
                &m.origin,
                &mut fault_rng,
            );
            for r in out {
                out_links.send(k, &r).await;
            }
            if let Some(act) = pilots[k].as_mut().and_then(|p| p.act(t, &mut fcs[k])) {
                println!(
                    "  t {t:.1} s: pilot of vehicle {k} ({}): {act}",
                    resolved.ids[k].address()
                );
            }
        }
        out_links.flush_all().await;
        let pos: Vec<Ne> = vehicles.iter().map(|v| ne(v.pos[0], v.pos[1])).collect();
        // A silent vehicle (flown by its FC) counts against the others until it landed.
        let off_safety: Vec<bool> = (0..n)
            .map(|k| dead[k] || (silent[k] && -vehicles[k].pos[2] < cmufc_sitl::sim::LANDED_M))
            .collect();
        metrics.safety_with(&pos, &off_safety, &silent);
        if step.is_multiple_of(5) {
            for k in 0..n {
                rc[k] = resolved.world.comm_range(pos[k]);
            }
            // Metrics count from the moment every vehicle is at altitude.
            let airborne = vehicles.iter().all(|v| -v.pos[2] > 0.8 * m.altitude_m);
            if airborne || sampling {
                sampling = true;
                if airborne_at.is_none() {
                    airborne_at = Some(t);
                    // `cmufc launch` times the daemon_restart faults from this line.
                    println!("airborne at {t:.2} s: fault times count from here");
                    let _ = std::io::stdout().flush();
                }
                // The SITL does not know the repaired assignment: designed links count
                // between the vehicles of the designed slots, while both fly.
                metrics.connectivity(t, &pos, &rc, &gone, links.iter().copied());
                for k in (0..n).filter(|&k| !gone[k]) {
                    if let Some(s) = slots[k] {
                        metrics.slot_error(pos[k], s);
                    }
                }
            }
            if step.is_multiple_of(10) {
                for k in 0..n {
                    if dead[k] {
                        continue;
                    }
                    let v = &vehicles[k];
                    trace.push(TraceRow {
                        t,
                        id: resolved.ids[k],
                        north: v.pos[0],
                        east: v.pos[1],
                        vn: v.vel[0],
                        ve: v.vel[1],
                        rc: rc[k],
                        scale: scales[k],
                        slot: k,
                    });
                }
            }
        }
        if step.is_multiple_of(report_every) {
            // Each radio reports on itself: its floor, and the peers within range of it.
            for k in 0..n {
                let Some(to) = reports[k].filter(|_| !gone[k]) else {
                    continue;
                };
                let state = (&pos[..], &rc[..], &gone[..]);
                let rng = &mut report_rng;
                cmufc_sitl::sim::radio_report(
                    &resolved,
                    k,
                    state,
                    rng,
                    &mut report_seq[k],
                    &mut report_buf,
                );
                let _ = radio.send_to(&report_buf, to).await;
            }
        }
        let all_arrived = (0..n).all(|k| gone[k] || arrived[k].is_some());
        if all_arrived {
            all_arrived_at.get_or_insert(t);
        }
        // After the mission end, the vehicles are watched a while longer: the end action
        // (hold or land) must hold without anyone on the sticks.
        if all_arrived_at.is_some_and(|t0| t - t0 >= END_WATCH_S) || t >= duration {
            break;
        }
    }
    let reached_at = if (0..n).all(|k| gone[k] || arrived[k].is_some()) {
        arrived
            .iter()
            .flatten()
            .copied()
            .fold(None, |a: Option<f64>, b| Some(a.map_or(b, |a| a.max(b))))
    } else {
        None
    };
    for (k, r) in texts.iter_mut().enumerate() {
        if let Some(a) = r.flush().and_then(|t| Announcement::parse(&t)) {
            tally.announced(k, a);
        }
    }
    let mut summary = metrics.summary(
        RunFacts {
            scenario: sc.name.clone(),
            seed: Some(seed),
            uavs: n,
            sim_time_s: t,
            wall_time_s: wall0.elapsed().as_secs_f64(),
            time_to_target_s: reached_at,
            lost_vehicles: Some(dead.iter().filter(|&&d| d).count()),
            radio_frames: (sent, delivered),
            // The daemons refuse inputs inside them; their field logs carry the counters
            // (`cmufc review` reads them).
            rejected_inputs: None,
            alarms: None,
            silent: Some(cmufc_sitl::sim::silent_list(&resolved.ids, &silent_at)),
        },
        &tally,
    );
    summary.radio_load = load.summary();
    simcmd::print_table(&summary);
    // How each vehicle ended: its FC's mode, armed or not, and its altitude above home.
    let finals: Vec<serde_json::Value> = (0..n)
        .map(|k| {
            let alt = fcs[k].home_alt_m(vehicles[k].pos);
            println!(
                "vehicle {}: {}{} at {alt:.1} m",
                resolved.ids[k],
                fcs[k].mode_name(),
                if fcs[k].armed() {
                    ", armed"
                } else {
                    ", disarmed"
                }
            );
            serde_json::json!({
                "id": resolved.ids[k],
                "sysid": resolved.ids[k].sysid(),
                "mode": fcs[k].mode_name(),
                "armed": fcs[k].armed(),
                "alt_m": alt,
                "lost": dead[k],
            })
        })
        .collect();
    if let Some(out) = &a.out {
        std::fs::create_dir_all(out)?;
        std::fs::write(
            out.join("final.json"),
            serde_json::to_string_pretty(&finals)?,
        )?;
        let res = SimResult {
            summary: summary.clone(),
            trace,
            resolved,
            route: ctx.route.points.clone(),
            links,
            // The daemons' configurations are in their own logs' sidecars.
            companions: Vec::new(),
            // No simulated radio: the daemons' logs hold their signature checks.
            link: Default::default(),
        };
        simcmd::write_outputs(&sc, &res, out, true)?;
        println!("outputs in {}/", out.display());
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests;
