//! `cmufc review --mcap FILE`: the reviewed flight as one MCAP file for Foxglove, JSON
//! messages under Foxglove's well-known schemas where one fits (docs/review.md, "Foxglove").
//!
//! | topic | schema | what, when |
//! |---|---|---|
//! | `/vehicle_<id>/fix` | `foxglove.LocationFix` | each own-FC position fix (Map panel) |
//! | `/vehicle_<id>/tick` | `cmufc.Tick` | each control tick's decisions (Plot panel) |
//! | `/formation/scene` | `foxglove.SceneUpdate` | 5 Hz: vehicles, designed links coloured by length / min(R_c,i, R_c,j), R_c circles (3D panel) |
//! | `/formation/metrics` | `cmufc.FormationMetrics` | 5 Hz: lambda_2, the worst link ratio, links within R_c |
//! | `/events` | `foxglove.Log` | the review's events: repairs, texts, readiness, escapes, fence |
//!
//! The 3D scene is in frame `mission`: x east, y north, z up, metres from the mission origin.

use super::*;
use serde_json::{Value, json};
use std::collections::BTreeMap;

/// The scene and metrics are sampled every this many review-grid steps (20 Hz / 4 = 5 Hz).
const SCENE_EVERY: usize = 4;

/// Points of an R_c circle.
const CIRCLE_POINTS: usize = 48;

/// The 3D scene's frame.
const FRAME: &str = "mission";

/// A Foxglove `Timestamp` (and `log_time`, ns) of Unix time `ns`.
fn stamp(ns: u64) -> Value {
    json!({ "sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000 })
}

/// JSON Schema of a Foxglove `Timestamp` / `Duration`.
fn time_schema() -> Value {
    json!({ "type": "object", "properties": {
        "sec": { "type": "integer", "minimum": 0 },
        "nsec": { "type": "integer", "minimum": 0, "maximum": 999_999_999 } } })
}

fn vec3_schema() -> Value {
    json!({ "type": "object", "properties": {
        "x": { "type": "number" }, "y": { "type": "number" }, "z": { "type": "number" } } })
}

fn color_schema() -> Value {
    json!({ "type": "object", "properties": {
        "r": { "type": "number" }, "g": { "type": "number" },
        "b": { "type": "number" }, "a": { "type": "number" } } })
}

fn pose_schema() -> Value {
    json!({ "type": "object", "properties": {
        "position": vec3_schema(),
        "orientation": { "type": "object", "properties": {
            "x": { "type": "number" }, "y": { "type": "number" },
            "z": { "type": "number" }, "w": { "type": "number" } } } } })
}

/// `foxglove.LocationFix`, the fields written.
fn location_fix_schema() -> Value {
    json!({ "title": "foxglove.LocationFix", "type": "object", "properties": {
        "timestamp": time_schema(),
        "frame_id": { "type": "string" },
        "latitude": { "type": "number", "description": "degrees" },
        "longitude": { "type": "number", "description": "degrees" },
        "altitude": { "type": "number", "description": "m above the WGS 84 ellipsoid" },
        "position_covariance": { "type": "array", "items": { "type": "number" }, "minItems": 9, "maxItems": 9 },
        "position_covariance_type": { "type": "integer" } } })
}

/// `foxglove.SceneUpdate` with spheres and lines, the fields written.
fn scene_update_schema() -> Value {
    let sphere = json!({ "type": "object", "properties": {
        "pose": pose_schema(), "size": vec3_schema(), "color": color_schema() } });
    let line = json!({ "type": "object", "properties": {
        "type": { "type": "integer", "description": "0 LINE_STRIP, 1 LINE_LOOP, 2 LINE_LIST" },
        "pose": pose_schema(),
        "thickness": { "type": "number" },
        "scale_invariant": { "type": "boolean" },
        "points": { "type": "array", "items": vec3_schema() },
        "color": color_schema(),
        "colors": { "type": "array", "items": color_schema() },
        "indices": { "type": "array", "items": { "type": "integer" } } } });
    let entity = json!({ "type": "object", "properties": {
        "timestamp": time_schema(),
        "frame_id": { "type": "string" },
        "id": { "type": "string" },
        "lifetime": time_schema(),
        "frame_locked": { "type": "boolean" },
        "metadata": { "type": "array", "items": { "type": "object", "properties": {
            "key": { "type": "string" }, "value": { "type": "string" } } } },
        "spheres": { "type": "array", "items": sphere },
        "lines": { "type": "array", "items": line } } });
    json!({ "title": "foxglove.SceneUpdate", "type": "object", "properties": {
        "deletions": { "type": "array", "items": { "type": "object" } },
        "entities": { "type": "array", "items": entity } } })
}

/// `foxglove.Log`.
fn log_schema() -> Value {
    json!({ "title": "foxglove.Log", "type": "object", "properties": {
        "timestamp": time_schema(),
        "level": { "type": "integer", "description": "1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR, 5 FATAL" },
        "message": { "type": "string" },
        "name": { "type": "string" },
        "file": { "type": "string" },
        "line": { "type": "integer" } } })
}

fn tick_schema() -> Value {
    json!({ "title": "cmufc.Tick", "type": "object", "properties": {
        "ok": { "type": "boolean", "description": "a setpoint was computed (TICK = 1)" },
        "scale": { "type": ["number", "null"], "description": "the formation scale s" },
        "slot_north_m": { "type": ["number", "null"] },
        "slot_east_m": { "type": ["number", "null"] },
        "escape": { "type": "boolean", "description": "the SAPF escape was active" },
        "safety": { "type": "boolean", "description": "the safety layer changed the setpoint" },
        "fence": { "type": "boolean", "description": "the mission fence changed the setpoint" } } })
}

fn metrics_schema() -> Value {
    json!({ "title": "cmufc.FormationMetrics", "type": "object", "properties": {
        "lambda2": { "type": ["number", "null"], "description": "algebraic connectivity of the usable links" },
        "worst_link_ratio": { "type": ["number", "null"], "description": "max over designed links of length / min(R_c,i, R_c,j)" },
        "links_within_rc": { "type": "integer" },
        "links": { "type": "integer" } } })
}

fn color(r: f64, g: f64, b: f64, a: f64) -> Value {
    json!({ "r": r, "g": g, "b": b, "a": a })
}

/// A designed link's colour by its length over min(R_c,i, R_c,j): green below 0.8, amber
/// to 1, red beyond (the link is out of range).
fn link_color(ratio: f64) -> Value {
    if ratio < 0.8 {
        color(0.1, 0.7, 0.2, 1.0)
    } else if ratio <= 1.0 {
        color(1.0, 0.65, 0.0, 1.0)
    } else {
        color(0.9, 0.1, 0.1, 1.0)
    }
}

/// A point of the scene: local NE (m) and height (m) as x east, y north, z up.
fn point(p: Ne, up: f64) -> Value {
    json!({ "x": p.y, "y": p.x, "z": up })
}

fn identity_pose() -> Value {
    json!({ "position": { "x": 0, "y": 0, "z": 0 }, "orientation": { "x": 0, "y": 0, "z": 0, "w": 1 } })
}

/// What `--mcap` wrote: messages per topic.
pub(super) type Counts = BTreeMap<String, u64>;

/// The MCAP writer and its channels by topic.
struct Out<W: std::io::Write + std::io::Seek> {
    w: mcap::Writer<W>,
    channels: BTreeMap<String, u16>,
    counts: Counts,
}

impl<W: std::io::Write + std::io::Seek> Out<W> {
    fn channel(&mut self, topic: &str, schema: &Value) -> Result<u16> {
        if let Some(&c) = self.channels.get(topic) {
            return Ok(c);
        }
        let name = schema["title"].as_str().unwrap_or("cmufc");
        let data = serde_json::to_vec(schema)?;
        let s = self.w.add_schema(name, "jsonschema", &data)?;
        let c = self.w.add_channel(s, topic, "json", &BTreeMap::new())?;
        self.channels.insert(topic.to_string(), c);
        self.counts.insert(topic.to_string(), 0);
        Ok(c)
    }

    fn write(&mut self, topic: &str, schema: &Value, ns: u64, msg: &Value) -> Result<()> {
        let channel_id = self.channel(topic, schema)?;
        let n = self.counts.entry(topic.to_string()).or_default();
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: *n as u32,
            log_time: ns,
            publish_time: ns,
        };
        *n += 1;
        self.w
            .write_to_known_channel(&header, &serde_json::to_vec(msg)?)?;
        Ok(())
    }
}

/// Writes the reviewed flight `rv` into the MCAP file `path`; returns the messages per
/// topic.
pub(super) fn write_mcap(rv: &Review, path: &Path) -> Result<Counts> {
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let w = mcap::WriteOptions::new()
        .profile("")
        .library(format!("cmufc {}", env!("CARGO_PKG_VERSION")))
        .create(std::io::BufWriter::new(file))?;
    let mut out = Out {
        w,
        channels: BTreeMap::new(),
        counts: Counts::new(),
    };
    let origin = &rv.mission.origin;
    let ns_of_us = |t_us: u64| t_us.saturating_mul(1000);
    let ns_of_secs = |t: f64| (rv.zero_us as f64 * 1e3 + t * 1e9).round().max(0.0) as u64;
    let (fix_s, tick_s, log_s) = (location_fix_schema(), tick_schema(), log_schema());
    for v in &rv.vehicles {
        let topic = format!("/vehicle_{}/fix", v.id);
        for f in &v.fixes {
            let (lat, lon, alt) = origin.to_geodetic([f.pos.x, f.pos.y, f.down]);
            let ns = ns_of_us(f.t_us);
            let m = json!({
                "timestamp": stamp(ns), "frame_id": format!("vehicle_{}", v.id),
                "latitude": lat, "longitude": lon, "altitude": alt,
                "position_covariance": vec![0.0; 9], "position_covariance_type": 0,
            });
            out.write(&topic, &fix_s, ns, &m)?;
        }
        let topic = format!("/vehicle_{}/tick", v.id);
        for t in &v.ticks {
            let m = json!({
                "ok": t.ok, "scale": t.scale, "slot_north_m": t.slot_n, "slot_east_m": t.slot_e,
                "escape": t.escape, "safety": t.safety, "fence": t.fence,
            });
            out.write(&topic, &tick_s, ns_of_us(t.t_us), &m)?;
        }
    }
    let (scene_s, metrics_s) = (scene_update_schema(), metrics_schema());
    let g = &rv.grid;
    let up = rv.mission.altitude_m;
    for s in (0..g.steps()).step_by(SCENE_EVERY) {
        let ns = ns_of_secs(g.t[s]);
        let ts = stamp(ns);
        // Each entity lives until the next update replaces it.
        let life = (SCENE_EVERY as u64) * GRID_US as u64 * 1000 * 2;
        let entity = |id: &str, key: &str, items: Value| {
            let mut e = json!({
                "timestamp": ts, "frame_id": FRAME, "id": id, "lifetime": stamp(life),
                "frame_locked": false, "metadata": [], "spheres": [], "lines": [],
            });
            e[key] = items;
            e
        };
        let alive: Vec<usize> = (0..g.n)
            .filter(|&k| g.pos[g.at(s, k)].x.is_finite())
            .collect();
        let spheres: Vec<Value> = alive
            .iter()
            .map(|&k| {
                json!({
                    "pose": { "position": point(g.pos[g.at(s, k)], up), "orientation": { "x": 0, "y": 0, "z": 0, "w": 1 } },
                    "size": { "x": 6.0, "y": 6.0, "z": 6.0 },
                    "color": color(0.15, 0.35, 0.9, 1.0),
                })
            })
            .collect();
        let mut link_lines = Vec::new();
        let (mut worst, mut within) = (None::<f64>, 0u64);
        let ends = g.link_ends(s, rv.slots, &rv.links);
        for (l, e) in ends.iter().enumerate() {
            let (len, range) = (rv.link_len[l][s], rv.link_range[l][s]);
            let ratio = len / range;
            let Some((a, b)) = *e else { continue };
            if !ratio.is_finite() {
                continue;
            }
            worst = Some(worst.map_or(ratio, |w| w.max(ratio)));
            within += u64::from(ratio <= 1.0);
            link_lines.push(json!({
                "type": 0, "pose": identity_pose(), "thickness": 2.0, "scale_invariant": true,
                "points": [point(g.pos[g.at(s, a)], up), point(g.pos[g.at(s, b)], up)],
                "color": link_color(ratio), "colors": [], "indices": [],
            }));
        }
        let circles: Vec<Value> = alive
            .iter()
            .filter(|&&k| g.rc[g.at(s, k)].is_finite())
            .map(|&k| {
                let (c, r) = (g.pos[g.at(s, k)], g.rc[g.at(s, k)]);
                let pts: Vec<Value> = (0..CIRCLE_POINTS)
                    .map(|i| {
                        let a = i as f64 / CIRCLE_POINTS as f64 * std::f64::consts::TAU;
                        point(c + ne(r * a.cos(), r * a.sin()), up)
                    })
                    .collect();
                json!({
                    "type": 1, "pose": identity_pose(), "thickness": 1.0, "scale_invariant": true,
                    "points": pts, "color": color(0.5, 0.5, 0.5, 0.6), "colors": [], "indices": [],
                })
            })
            .collect();
        let update = json!({ "deletions": [], "entities": [
            entity("vehicles", "spheres", Value::Array(spheres)),
            entity("links", "lines", Value::Array(link_lines)),
            entity("rc", "lines", Value::Array(circles)),
        ] });
        out.write("/formation/scene", &scene_s, ns, &update)?;
        let l2 = rv.lambda2.get(s).copied().filter(|x| x.is_finite());
        let m = json!({
            "lambda2": l2, "worst_link_ratio": worst, "links_within_rc": within,
            "links": rv.links.len(),
        });
        out.write("/formation/metrics", &metrics_s, ns, &m)?;
    }
    for e in &rv.events {
        let ns = ns_of_secs(e.t);
        let level = match e.kind {
            Kind::Repair | Kind::Safety | Kind::Escape => 3,
            Kind::Fence | Kind::Stale => 4,
            _ => 2,
        };
        let what = match e.end {
            Some(end) => format!("{} ({}, to {:.1} s)", e.what, e.kind.label(), end),
            None => format!("{} ({})", e.what, e.kind.label()),
        };
        let m = json!({
            "timestamp": stamp(ns), "level": level, "message": what,
            "name": format!("vehicle_{}", e.id), "file": "", "line": 0,
        });
        out.write("/events", &log_s, ns, &m)?;
    }
    out.w.finish()?;
    Ok(out.counts)
}
