//! `report.html`: one self-contained page with the table and the figures inline.

use super::*;

pub(super) fn base64(data: &[u8]) -> String {
    pub(super) const A: &[u8; 64] =
        b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut s = String::with_capacity(data.len().div_ceil(3) * 4);
    for c in data.chunks(3) {
        let b = [c[0], *c.get(1).unwrap_or(&0), *c.get(2).unwrap_or(&0)];
        let v = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        for (i, shift) in [18, 12, 6, 0].into_iter().enumerate() {
            if i <= c.len() {
                s.push(A[(v >> shift) as usize & 63] as char);
            } else {
                s.push('=');
            }
        }
    }
    s
}

pub(super) fn esc(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '&' => o.push_str("&amp;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&#39;"),
            c => o.push(c),
        }
    }
    o
}

pub(super) fn caption(rv: &Review, fig: Fig) -> String {
    match fig {
        Fig::Map => format!(
            "Map (East right, North up, equal scale): trajectories, obstacles, interferers, the planned route and the target; thin circles are each UAV's R_c at the labelled times ({}), clipped at the map's edge.",
            circle_labels(rv).join("; ")
        ),
        Fig::Links => "Each designed link's length (solid) against its usable range min(R_c,i, R_c,j) (dashed); red where the link is longer than its range.".into(),
        Fig::Range => format!(
            "R_c per UAV: {}; grey dashed: the longest designed link at scale 1 and at the smallest scale.",
            match rv.grid.rc_source {
                super::analysis::RcSource::World => "the simulated world's (world.json: true interferers, channel and shadowing), solid; where a vehicle sensed the interference, the R_c its law took from its map, dashed in its colour",
                super::analysis::RcSource::Sensed => "the R_c each sensing vehicle's law took from its interference map (logged RC; the others' recomputed with the mission's channel model)",
                super::analysis::RcSource::Model => "recomputed from the logged positions with the mission's channel model",
            }
        ),
        Fig::Timeline => "Formation scale per UAV (logged SCALE), the largest UAV speed, and lambda_2 of the usable-link graph; events as vertical markers (numbers refer to the event list).".into(),
    }
}

pub(super) const CSS: &str = "body{font-family:DejaVu Sans,Helvetica,Arial,sans-serif;color:#222;max-width:1440px;margin:1.5em auto;padding:0 1.2em;line-height:1.4}\
h1{font-size:1.6em;margin-bottom:.2em}h2{font-size:1.25em;margin-top:1.8em;border-bottom:1px solid #ddd;padding-bottom:.2em}\
.sub{color:#555;margin-top:0}table{border-collapse:collapse;font-size:.95em}\
th,td{padding:4px 12px;border-bottom:1px solid #e4e4e4;text-align:left;vertical-align:top}\
th{background:#f4f4f4}td.k{white-space:nowrap}td.v{text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap;font-weight:600}\
td.n{text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap}td.how{color:#555}\
figure{margin:1.2em 0 2em 0}figure img{width:100%;height:auto;border:1px solid #ccc}\
figcaption{color:#444;margin-top:.4em}.files a{color:#245;margin-left:.6em}code{font-size:.95em}";

pub(super) fn report(rv: &Review, rows: &[Row], figs: &[Rendered], out: &Path) -> String {
    let s = &rv.summary;
    let mut h = String::new();
    let title = format!(
        "cmufc review: {} ({})",
        rv.name,
        rv.mission.controller.name().to_uppercase()
    );
    let _ = write!(
        h,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>{}</title>\n<style>{CSS}</style>\n</head>\n<body>\n<h1>{}</h1>\n",
        esc(&title),
        esc(&title)
    );
    let _ = writeln!(
        h,
        "<p class=\"sub\">{} UAVs, {:.1} s of flight from {} log files, sampled on a {GRID_HZ:.0} Hz grid. Reached target: <b>{}</b>. Written by cmufc {} review.</p>",
        s.uavs,
        s.sim_time_s,
        rv.vehicles.iter().map(|v| v.parts.len()).sum::<usize>(),
        if s.reached_target { "yes" } else { "no" },
        env!("CARGO_PKG_VERSION")
    );
    h.push_str("<h2>Metrics</h2>\n<table>\n<tr><th>metric</th><th>value</th><th>how</th></tr>\n");
    for r in rows {
        let _ = writeln!(
            h,
            "<tr><td class=\"k\">{}</td><td class=\"v\">{}</td><td class=\"how\">{}</td></tr>",
            esc(r.label),
            esc(&r.value),
            esc(&r.how)
        );
    }
    h.push_str("</table>\n<h2>Plots</h2>\n");
    for f in figs {
        let stem = f.fig.stem();
        let _ = writeln!(
            h,
            "<figure>\n<img alt=\"{}\" src=\"data:image/png;base64,{}\">\n<figcaption>{} <span class=\"files\"><a href=\"{stem}.png\">{stem}.png</a><a href=\"{stem}.svg\">{stem}.svg</a></span></figcaption>\n</figure>",
            esc(f.fig.what()),
            base64(&f.png),
            esc(&caption(rv, f.fig)),
        );
    }
    let _ = writeln!(h, "<h2>Events ({})</h2>", rv.events.len());
    if rv.events.is_empty() {
        h.push_str("<p>No events in the logs.</p>\n");
    } else {
        h.push_str(
            "<table>\n<tr><th>#</th><th>time (s)</th><th>until (s)</th><th>UAV</th><th>kind</th><th>what</th></tr>\n",
        );
        for (i, e) in rv.events.iter().enumerate().take(MAX_LISTED_EVENTS) {
            let until = e.end.map_or(String::new(), |t| format!("{t:.2}"));
            let _ = writeln!(
                h,
                "<tr><td class=\"n\">{}</td><td class=\"n\">{:.2}</td><td class=\"n\">{until}</td><td class=\"n\">{}</td><td>{}</td><td>{}</td></tr>",
                i + 1,
                e.t,
                e.id,
                esc(e.kind.label()),
                esc(&e.what)
            );
        }
        h.push_str("</table>\n");
        if rv.events.len() > MAX_LISTED_EVENTS {
            let _ = writeln!(
                h,
                "<p>... and {} more events.</p>",
                rv.events.len() - MAX_LISTED_EVENTS
            );
        }
    }
    h.push_str("<h2>Inputs</h2>\n<table>\n<tr><th>log</th><th>UAV</th><th>size</th><th>frames</th><th>undecodable bytes</th><th>position fixes</th><th>control ticks</th><th>span (s)</th><th>inputs refused by the daemon (RJ_*, since it started)</th></tr>\n");
    for v in &rv.vehicles {
        for p in &v.parts {
            let span = p.span.map_or("-".into(), |(a, b)| {
                format!("{:.2} - {:.2}", rv.secs(a), rv.secs(b))
            });
            let _ = writeln!(
                h,
                "<tr><td><code>{}</code></td><td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{span}</td><td>{}</td></tr>",
                esc(&p.path.display().to_string()),
                v.id,
                human_size(p.bytes),
                p.stats.frames,
                p.stats.skipped_bytes,
                p.fixes,
                p.ticks,
                esc(&p.refused()),
            );
        }
    }
    let _ = writeln!(
        h,
        "</table>\n<p class=\"sub\">Outputs in <code>{}</code>: summary.json, report.html, {}.</p>\n</body>\n</html>",
        esc(&out.display().to_string()),
        Fig::ALL
            .iter()
            .map(|f| format!("{0}.png, {0}.svg", f.stem()))
            .collect::<Vec<_>>()
            .join(", ")
    );
    h
}
