//! `cmufc review`: the metrics it recomputes from the vehicle logs agree with the
//! simulator's own summary, and it writes every plot (PNG and SVG) and an offline report.

use crate::cmufc;
use cmufc_core::mavlink::dialects::ardupilotmega::{MavSeverity, STATUSTEXT_DATA};
use cmufc_core::proto::{self, COMP_AUTOPILOT, COMP_ONBOARD, MavHeader, MavMessage};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Output;

const FIGURES: [&str; 4] = ["map", "links", "rc", "timeline"];
/// Tableau colours of UAVs 1-5 in the plots, as the SVG writes them.
const UAV_COLOURS: [&str; 5] = ["#1F77B4", "#FF7F0E", "#2CA02C", "#9467BD", "#8C564B"];

fn ok(o: &Output) -> String {
    let out = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(
        o.status.success(),
        "{out}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    out
}

fn fresh(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn json(p: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

fn sim(dir: &Path, extra: &[&str]) -> Value {
    let mut args = vec![
        "sim",
        "config/scenarios/paper-complex.toml",
        "--no-plots",
        "--out",
        dir.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    ok(&cmufc(&args));
    json(&dir.join("summary.json"))
}

/// Runs the review of `inputs` into `out`; returns its stdout and summary.json.
fn review(inputs: &[&Path], out: &Path) -> (String, Value) {
    let mut args: Vec<&str> = vec!["review"];
    args.extend(inputs.iter().map(|p| p.to_str().unwrap()));
    args.extend(["--out", out.to_str().unwrap()]);
    let stdout = ok(&cmufc(&args));
    (stdout, json(&out.join("summary.json")))
}

fn f(v: &Value, k: &str) -> f64 {
    v[k].as_f64()
        .unwrap_or_else(|| panic!("{k} is not a number: {v}"))
}

/// The `<!-- series-item: ... -->` comments of an SVG, checked against `<!-- series: N -->`.
fn series(svg: &str) -> Vec<String> {
    let items: Vec<String> = svg
        .lines()
        .filter_map(|l| l.strip_prefix("<!-- series-item: "))
        .map(|l| l.trim_end_matches(" -->").to_string())
        .collect();
    assert!(
        svg.contains(&format!("<!-- series: {} -->", items.len())),
        "series count comment disagrees with the items"
    );
    items
}

/// The `<!-- axes: NAME x=a..b y=c..d -->` comment of chart `name`.
fn axes(svg: &str, name: &str) -> ((f64, f64), (f64, f64)) {
    let prefix = format!("<!-- axes: {name} x=");
    let line = svg
        .lines()
        .find_map(|l| l.strip_prefix(prefix.as_str()))
        .unwrap_or_else(|| panic!("no axes comment for {name}"));
    let line = line.trim_end_matches(" -->");
    let (x, y) = line.split_once(" y=").unwrap();
    let range = |s: &str| {
        let (a, b) = s.split_once("..").unwrap();
        (a.parse::<f64>().unwrap(), b.parse::<f64>().unwrap())
    };
    (range(x), range(y))
}

/// Polylines stroked in `colour` at `width` pixels.
fn polylines(svg: &str, colour: &str, width: u32) -> usize {
    let stroke = format!("stroke=\"{colour}\" stroke-width=\"{width}\"");
    svg.lines()
        .filter(|l| l.starts_with("<polyline") && l.contains(&stroke))
        .count()
}

/// The (label, value) rows of the metrics table printed on stdout.
fn table(stdout: &str) -> Vec<(String, String)> {
    stdout
        .lines()
        .take_while(|l| !l.trim().is_empty())
        .filter_map(|l| {
            let l = l.trim();
            let (k, v) = l.split_once("  ")?;
            Some((k.trim().to_string(), v.trim().to_string()))
        })
        .collect()
}

#[test]
fn review_of_the_cmufc_run_agrees_with_the_simulator_and_writes_every_output() {
    let run = fresh("review-cmufc");
    let s = sim(&run, &[]);
    let out = run.join("review");
    let (stdout, r) = review(&[&run], &out);

    // Exactly the simulator's summary keys.
    let keys = |v: &Value| {
        let mut k: Vec<String> = v.as_object().unwrap().keys().cloned().collect();
        k.sort();
        k
    };
    assert_eq!(keys(&r), keys(&s));
    // Each vehicle's load on the peer radio, from the logs' frames out: the simulator's.
    for key in ["mean_bytes_per_s", "max_bytes_per_s", "mean_frames_per_s"] {
        let (a, b) = (&r["radio_load"][key], &s["radio_load"][key]);
        let (a, b) = (a.as_f64().unwrap(), b.as_f64().unwrap());
        assert!(
            (a - b).abs() <= 1e-3 * b,
            "radio_load.{key}: review {a}, simulator {b}"
        );
    }
    // The braking each safety layer assumed, from the logged BRAKE/BRAKE_LAG decisions:
    // the ideal vehicle's FC reports 0.3 s of shaping, plus the 0.2 s latency allowance.
    let braking = stdout
        .lines()
        .find(|l| l.contains("braking assumed"))
        .unwrap_or_else(|| panic!("{stdout}"));
    assert!(braking.contains("8.00 m/s², lag "), "{braking}");
    assert!(braking.contains("over 5 vehicles"), "{braking}");
    assert_eq!(r["scenario"], "review-cmufc", "the run folder's name");
    assert_eq!(r["controller"], "cmufc");
    assert_eq!(r["uavs"], 5);
    // The same flight, recomputed from the logs.
    assert_eq!(f(&s, "connected_fraction"), 1.0);
    assert_eq!(f(&r, "connected_fraction"), 1.0);
    assert_eq!(s["uav_distance_violations"], 0);
    assert_eq!(r["uav_distance_violations"], 0);
    assert_eq!(s["obstacle_clearance_violations"], 0);
    assert_eq!(r["obstacle_clearance_violations"], 0);
    assert_eq!(r["reached_target"], s["reached_target"]);
    assert_eq!(r["reached_target"], true);
    let (ts, tr) = (f(&s, "time_to_target_s"), f(&r, "time_to_target_s"));
    assert!(tr <= ts + 1e-9 && tr > ts - 10.0, "{tr} vs {ts}");
    let close = |k: &str, tol: f64| {
        let (a, b) = (f(&s, k), f(&r, k));
        assert!((a - b).abs() <= tol, "{k}: sim {a}, review {b}");
    };
    close("min_uav_distance_m", 0.5);
    close("min_obstacle_clearance_m", 0.5);
    close("designed_links_usable_fraction", 1e-9);
    close("min_lambda2", 1e-6);
    close("formation_rms_error_m", 0.05);
    close("max_designed_link_ratio", 0.01);
    close("min_scale", 1e-6);
    close("sim_time_s", 1e-9);
    close("route_length_m", 1e-6);
    assert_eq!(r["radio_frames_sent"], s["radio_frames_sent"]);
    assert_eq!(r["radio_frames_delivered"], s["radio_frames_delivered"]);
    assert_eq!(r["repairs"], 0);
    // The simulator's sidecars record the seed. What the logs do not carry is null, not a
    // made-up 0: these logs carry no refusal counters (nothing was refused), and a log that
    // ends does not say its vehicle was lost.
    assert!(s["seed"].is_u64(), "{s}");
    assert_eq!(r["seed"], s["seed"]);
    for k in ["rejected_inputs", "lost_vehicles"] {
        assert!(r[k].is_null(), "{k}: {r}");
    }

    // Every figure, as PNG and SVG.
    for fig in FIGURES {
        let png = std::fs::read(out.join(format!("{fig}.png"))).unwrap();
        assert_eq!(&png[1..4], b"PNG", "{fig}.png");
        assert!(png.len() > 20_000, "{fig}.png is nearly empty");
        let svg = std::fs::read_to_string(out.join(format!("{fig}.svg"))).unwrap();
        assert!(svg.starts_with("<svg"), "{fig}.svg");
        assert!(svg.contains(&format!("<!-- cmufc review figure: {fig} -->")));
    }
    let svg = |fig: &str| std::fs::read_to_string(out.join(format!("{fig}.svg"))).unwrap();

    // The map: one trajectory per UAV, R_c circles at three times, the obstacles inside.
    let map = svg("map");
    let items = series(&map);
    for id in 1..=5 {
        let is = |s: &String, what: &str| s == &format!("{what} UAV {id}");
        assert_eq!(items.iter().filter(|s| is(s, "trajectory")).count(), 1);
        let circles = items
            .iter()
            .filter(|s| s.starts_with(&format!("R_c circle UAV {id} at ")));
        assert_eq!(circles.count(), 3, "{items:?}");
    }
    assert!(items.contains(&"obstacles (10)".to_string()), "{items:?}");
    for (k, c) in UAV_COLOURS.iter().enumerate() {
        // The trajectory is 2 px wide; the three circles are 1 px, in a lighter tint.
        assert!(
            polylines(&map, c, 2) >= 1,
            "no trajectory of UAV {} in {c}",
            k + 1
        );
    }
    let side = json(&run.join("vehicle-1.json"));
    let ((x0, x1), (y0, y1)) = axes(&map, "map");
    let obstacles = side["mission"]["obstacles"].as_array().unwrap();
    assert_eq!(obstacles.len(), 10);
    for o in obstacles {
        let (n, e, rad) = (
            o["center"][0].as_f64().unwrap(),
            o["center"][1].as_f64().unwrap(),
            o["radius"].as_f64().unwrap(),
        );
        assert!(
            x0 <= e - rad && e + rad <= x1,
            "east {e} +- {rad} not in {x0}..{x1}"
        );
        assert!(
            y0 <= n - rad && n + rad <= y1,
            "north {n} +- {rad} not in {y0}..{y1}"
        );
    }
    // The target and the start too; equal aspect leaves the map wider than tall here.
    assert!(x0 <= 0.0 && x1 >= 1500.0 && x1 - x0 > y1 - y0);

    // Links: length and range per designed link (a tree of 5: 4 links).
    let links = series(&svg("links"));
    assert_eq!(links.iter().filter(|s| s.ends_with(" length")).count(), 4);
    assert_eq!(
        links
            .iter()
            .filter(|s| s.ends_with(" usable range"))
            .count(),
        4
    );
    for id in 1..=5 {
        assert!(series(&svg("rc")).contains(&format!("R_c UAV {id}")));
        assert!(series(&svg("timeline")).contains(&format!("scale UAV {id}")));
    }
    let timeline = series(&svg("timeline"));
    assert!(timeline.contains(&"max speed over UAVs".to_string()));
    assert!(timeline.contains(&"lambda_2".to_string()));
    for panel in ["scale", "speed", "lambda2"] {
        let ((t0, t1), _) = axes(&svg("timeline"), panel);
        assert!(
            t0 <= 0.05 && (t1 - f(&r, "sim_time_s")).abs() < 1e-6,
            "{panel}"
        );
    }

    // The report: the table's values, the four images inline, nothing remote.
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    let rows = table(&stdout);
    assert!(rows.len() >= 19, "{stdout}");
    for (k, v) in &rows {
        assert!(html.contains(&format!(">{k}<")), "report lacks the row {k}");
        assert!(html.contains(&format!(">{v}<")), "report lacks {k} = {v}");
    }
    assert_eq!(html.matches("src=\"data:image/png;base64,").count(), 4);
    assert!(!html.contains("http://") && !html.contains("https://"));
    assert!(!html.contains("<script") && !html.contains("<link"));
    for attr in ["src=\"", "href=\""] {
        for (i, _) in html.match_indices(attr) {
            let v = &html[i + attr.len()..];
            assert!(
                v.starts_with("data:") || !v[..v.find('"').unwrap()].contains(':'),
                "remote or absolute reference: {}",
                &v[..v.len().min(60)]
            );
        }
    }
    for id in 1..=5 {
        assert!(html.contains(&format!("vehicle-{id}.tlog")));
    }
}

#[test]
fn review_of_the_apf_run_shows_the_lost_links_and_obstacle_hits() {
    let run = fresh("review-apf");
    let s = sim(&run, &["--controller", "apf"]);
    let (_, r) = review(&[&run], &run.join("review"));
    assert_eq!(r["controller"], "apf");
    assert!(f(&r, "connected_fraction") < 1.0);
    assert!((f(&r, "connected_fraction") - f(&s, "connected_fraction")).abs() < 0.01);
    assert!(
        (f(&r, "designed_links_usable_fraction") - f(&s, "designed_links_usable_fraction")).abs()
            < 0.01
    );
    assert_eq!(r["reached_target"], false);
    assert_eq!(r["reached_target"], s["reached_target"]);
    assert!((f(&r, "min_uav_distance_m") - f(&s, "min_uav_distance_m")).abs() < 0.5);
    assert_eq!(f(&r, "min_lambda2"), 0.0);
    // Obstacle hits: the review counts per 20 Hz grid step, the sim per 40 Hz physics step.
    let (ro, so) = (
        f(&r, "obstacle_clearance_violations"),
        f(&s, "obstacle_clearance_violations"),
    );
    assert!(
        ro > 0.0 && (ro - so / 2.0).abs() < 0.05 * so,
        "review {ro}, sim {so}"
    );
    // The links figure shades the unusable intervals.
    let links = std::fs::read_to_string(run.join("review/links.svg")).unwrap();
    assert!(links.contains("fill=\"#FAD4D4\""));
}

fn frame(sysid: u8, comp: u8, msg: &MavMessage) -> Vec<u8> {
    let mut b = Vec::new();
    let h = MavHeader {
        system_id: u32::from(sysid),
        component_id: comp,
        sequence: 0,
    };
    proto::encode(h, msg, &mut b);
    b
}

fn status(text: &str) -> MavMessage {
    let mut t = [0u8; 50];
    t[..text.len()].copy_from_slice(text.as_bytes());
    MavMessage::STATUSTEXT(STATUSTEXT_DATA {
        severity: MavSeverity::MAV_SEVERITY_INFO,
        text: t.into(),
    })
}

#[test]
fn review_lists_the_logged_events_and_takes_explicit_logs() {
    let run = fresh("review-events");
    sim(&run, &[]);
    // What the simulated companions logged themselves (ready, take-off, arrival, ...).
    review(&[&run], &run.join("review-base"));
    let base_html = std::fs::read_to_string(run.join("review-base/report.html")).unwrap();
    let count_of = |html: &str| -> usize {
        let i = html.find("<h2>Events (").unwrap() + "<h2>Events (".len();
        html[i..].split(')').next().unwrap().parse().unwrap()
    };
    let base_events = count_of(&base_html);
    let base_timeline =
        series(&std::fs::read_to_string(run.join("review-base/timeline.svg")).unwrap());
    let count_in = |items: &[String], what: &str| -> usize {
        items
            .iter()
            .find_map(|s| s.strip_prefix(what))
            .map_or(0, |s| s.trim_end_matches(')').parse().unwrap())
    };
    let instants_of = |items: &[String]| count_in(items, "event instants (");
    let intervals_of = |items: &[String]| count_in(items, "event intervals (");
    let base: u64 = json(&run.join("vehicle-1.json"))["base_us"]
        .as_u64()
        .unwrap();
    let at = |s: f64| base + (s * 1e6) as u64;
    for id in 1..=5u8 {
        let p = run.join(format!("vehicle-{id}.tlog"));
        let mut log = std::fs::read(&p).unwrap();
        let mut add = |t: u64, comp: u8, msg: MavMessage| {
            cmufc_core::tlog::append(&mut log, t, &frame(id, comp, &msg));
        };
        // The companion's arrival and a FC message, as a daemon logs them.
        add(
            at(100.0 + f64::from(id)),
            COMP_ONBOARD,
            status("cmufc: target reached"),
        );
        add(at(20.0), COMP_AUTOPILOT, status("EKF3 IMU0 is using GPS"));
        // The safety layer for 0.5 s on vehicle 2 (decisions after that tick's TICK).
        if id == 2 {
            for k in 0..10 {
                let t = at(50.0 + 0.05 * f64::from(k));
                add(t, COMP_ONBOARD, cmufc_core::tlog::named(0, "TICK", 1.0));
                add(t, COMP_ONBOARD, cmufc_core::tlog::named(0, "SAFETY", 1.0));
            }
        }
        // Vehicle 3's daemon refused some inputs: its counters, cumulative, as it logs
        // them every few seconds when they change.
        if id == 3 {
            for (t, name, x) in [
                (30.0, "RJ_FLOOD", 5.0),
                (30.0, "RJ_OWNID", 40.0),
                (60.0, "RJ_FLOOD", 12.0),
                (60.0, "RJ_CRC", 1.0),
                (60.0, "RJ_OWNID", 90.0),
            ] {
                add(at(t), COMP_ONBOARD, cmufc_core::tlog::named(0, name, x));
            }
        }
        std::fs::write(&p, log).unwrap();
    }
    let logs: Vec<PathBuf> = (1..=5)
        .map(|id| run.join(format!("vehicle-{id}.tlog")))
        .collect();
    let refs: Vec<&Path> = logs.iter().map(PathBuf::as_path).collect();
    let out = run.join("review");
    let (stdout, r) = review(&refs, &out);
    // The latest counts, without our own broadcast echo (RJ_OWNID), on the terminal and in
    // the report's inputs table; vehicles that refused nothing are not listed.
    assert!(
        stdout.contains("UAV 3 refused inputs (vehicle-3.tlog): RJ_CRC 1, RJ_FLOOD 12"),
        "{stdout}"
    );
    assert_eq!(stdout.matches("refused inputs").count(), 1, "{stdout}");
    // summary.json sums them the same way: RJ_FLOOD 12 + RJ_CRC 1, the echo left out.
    assert_eq!(r["rejected_inputs"], 13, "{r}");
    assert_eq!(r["seed"], 1, "the simulator's seed: {r}");
    // Every companion said "target reached": the last of them is the time to target.
    assert_eq!(r["reached_target"], true);
    assert!((f(&r, "time_to_target_s") - 105.0).abs() < 1e-6, "{r}");
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("cmufc: target reached"));
    assert!(html.contains("<td>RJ_CRC 1, RJ_FLOOD 12</td>"));
    assert!(html.contains("EKF3 IMU0 is using GPS"));
    assert!(html.contains("FC status"));
    assert!(html.contains("safety layer changed the command: 10 ticks over 0.5 s"));
    // The companions' own events, and the 5 + 5 texts and 1 safety interval added.
    assert_eq!(count_of(&html), base_events + 11, "{base_events} before");
    let timeline = series(&std::fs::read_to_string(out.join("timeline.svg")).unwrap());
    // The added safety interval beside the run's own (the safety layer's near passes).
    assert_eq!(
        intervals_of(&timeline),
        intervals_of(&base_timeline) + 1,
        "{timeline:?}"
    );
    assert_eq!(
        instants_of(&timeline),
        instants_of(&base_timeline) + 10,
        "{timeline:?}"
    );

    // Two of the five logs: a review of those two vehicles.
    let (_, two) = review(&refs[..2], &run.join("review-two"));
    assert_eq!(two["uavs"], 2);
    assert_eq!(f(&two, "connected_fraction"), 1.0);
    // No RJ_* counter in those two logs: not known, not 0.
    assert!(two["rejected_inputs"].is_null(), "{two}");

    // A sidecar that records the run's seed: the review reports it.
    for id in 1..=5u8 {
        let p = run.join(format!("vehicle-{id}.json"));
        let mut side = json(&p);
        side["seed"] = 42.into();
        std::fs::write(&p, side.to_string()).unwrap();
    }
    let (_, seeded) = review(&refs, &run.join("review-seeded"));
    assert_eq!(seeded["seed"], 42, "{seeded}");
}

#[test]
fn review_counts_the_repairs_of_a_vehicle_loss_as_the_simulator_does() {
    // vehicle-loss: the apex is lost at 60 s and vehicle 2 refills its slot. The review
    // reads the EPOCH / DISAGREE decisions and the announcements from the logs.
    let run = fresh("review-loss");
    ok(&cmufc(&[
        "sim",
        "config/scenarios/vehicle-loss.toml",
        "--no-plots",
        "--out",
        run.to_str().unwrap(),
    ]));
    let s = json(&run.join("summary.json"));
    let (_, r) = review(&[&run], &run.join("review"));
    assert_eq!(s["repairs"], 1, "{s}");
    for k in ["repairs", "reassignments", "repair_disagreements"] {
        assert_eq!(r[k], s[k], "{k}: sim {s}, review {r}");
    }
    // The whole flight, past the end of the lost vehicle's log: the others fly on to the
    // target, the lost one out of every metric from its last fix, and the designed links
    // those of the slots' new occupants.
    assert_eq!(r["reached_target"], true, "{r}");
    let close = |k: &str, tol: f64| {
        let (a, b) = (f(&s, k), f(&r, k));
        assert!((a - b).abs() <= tol, "{k}: sim {a}, review {b}");
    };
    close("sim_time_s", 1e-9);
    close("min_uav_distance_m", 0.5);
    close("connected_fraction", 1e-9);
    close("designed_links_usable_fraction", 1e-9);
    close("max_designed_link_ratio", 0.01);
    close("min_lambda2", 1e-3);
    let links = std::fs::read_to_string(run.join("review").join("links.svg")).unwrap();
    assert!(
        links.contains("link 1-2, then 2-4"),
        "the refilled link is labelled by both pairs"
    );
    let map = std::fs::read_to_string(run.join("review").join("map.svg")).unwrap();
    assert!(
        map.contains("UAV 1 (log ends "),
        "the lost vehicle's track is marked as ended"
    );
}

#[test]
fn review_refuses_a_folder_without_logs_and_overlapping_logs_of_one_vehicle() {
    let empty = fresh("review-empty");
    std::fs::create_dir_all(&empty).unwrap();
    let o = cmufc(&["review", empty.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("no vehicle logs"));

    let run = fresh("review-twice");
    sim(&run, &[]);
    std::fs::copy(run.join("vehicle-1.tlog"), run.join("copy.tlog")).unwrap();
    std::fs::copy(run.join("vehicle-1.json"), run.join("copy.json")).unwrap();
    let o = cmufc(&["review", run.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("two overlapping logs of vehicle 1"));
}

/// Byte offsets of the records of a `.tlog` (8-byte time, then one MAVLink 2 frame).
fn record_starts(b: &[u8]) -> Vec<usize> {
    let mut out = Vec::new();
    let mut i = 0;
    while i + 8 + 12 <= b.len() {
        assert_eq!(b[i + 8], 0xFD, "not a record at {i}");
        out.push(i);
        let signed = b[i + 8 + 2] & 1 == 1;
        i += 8 + 12 + usize::from(b[i + 8 + 1]) + if signed { 13 } else { 0 };
    }
    out
}

#[test]
fn a_rotated_daemon_style_log_reviews_like_the_whole_log() {
    let run = fresh("review-rotated");
    sim(&run, &[]);
    let (_, whole) = review(&[&run], &run.join("review-whole"));
    // Vehicle 3's log as a daemon rotates it: <stem>.tlog, <stem>-001.tlog, <stem>-002.tlog,
    // each with the same sidecar.
    let log = std::fs::read(run.join("vehicle-3.tlog")).unwrap();
    let starts = record_starts(&log);
    let cuts = [
        0,
        starts[starts.len() / 3],
        starts[2 * starts.len() / 3],
        log.len(),
    ];
    let side = std::fs::read(run.join("vehicle-3.json")).unwrap();
    std::fs::remove_file(run.join("vehicle-3.tlog")).unwrap();
    std::fs::remove_file(run.join("vehicle-3.json")).unwrap();
    for (k, name) in [
        "vehicle-3-1767225600",
        "vehicle-3-1767225600-001",
        "vehicle-3-1767225600-002",
    ]
    .iter()
    .enumerate()
    {
        std::fs::write(run.join(format!("{name}.tlog")), &log[cuts[k]..cuts[k + 1]]).unwrap();
        std::fs::write(run.join(format!("{name}.json")), &side).unwrap();
    }
    let out = run.join("review-rotated");
    let (_, rotated) = review(&[&run], &out);
    for k in [
        "connected_fraction",
        "min_uav_distance_m",
        "formation_rms_error_m",
        "time_to_target_s",
        "radio_frames_delivered",
        "sim_time_s",
    ] {
        assert_eq!(rotated[k], whole[k], "{k}");
    }
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("vehicle-3-1767225600-002.tlog"));
    assert!(html.contains("from 7 log files"));
}

#[test]
fn review_of_a_sensed_run_draws_the_sensed_r_c_against_the_worlds() {
    // Told nothing, the daemons sense paper-interference-unknown's sources. The review
    // takes the true R_c from the world.json the simulator writes, so that its metrics are
    // the simulator's, and draws each vehicle's sensed R_c and located sources against it.
    let dir = fresh("review-sensed");
    let args = vec![
        "sim",
        "config/scenarios/paper-interference-unknown.toml",
        "--interference",
        "sensed",
        "--no-plots",
        "--out",
        dir.to_str().unwrap(),
    ];
    ok(&cmufc(&args));
    let sim = json(&dir.join("summary.json"));
    assert!(dir.join("world.json").exists());
    let out = fresh("review-sensed-out");
    let (_, rv) = review(&[&dir], &out);
    assert_eq!(rv["reached_target"], sim["reached_target"]);
    assert!((f(&rv, "connected_fraction") - f(&sim, "connected_fraction")).abs() < 0.01);
    let svg = |name: &str| std::fs::read_to_string(out.join(format!("{name}.svg"))).unwrap();
    let rc = series(&svg("rc"));
    for id in 1..=5 {
        assert!(rc.contains(&format!("sensed R_c UAV {id}")), "{rc:?}");
    }
    let map = series(&svg("map"));
    assert!(
        map.iter()
            .filter(|s| s.starts_with("located by UAV"))
            .count()
            == 5,
        "{map:?}"
    );
    // Without world.json, a sensing vehicle's metrics use its own logged R_c.
    std::fs::remove_file(dir.join("world.json")).unwrap();
    let out2 = fresh("review-sensed-logs-only");
    let (_, logs_only) = review(&[&dir], &out2);
    assert_eq!(logs_only["reached_target"], sim["reached_target"]);
    assert!(f(&logs_only, "connected_fraction") > 0.9, "{logs_only}");
}
