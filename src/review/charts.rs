//! The charts: map, link ranges, R_c, events and timeline, drawn to PNG and SVG.

use super::*;

pub(super) fn draw_map<DB: DrawingBackend>(
    rv: &Review,
    root: &DrawingArea<DB, Shift>,
    notes: &mut Notes,
) -> Result<()> {
    let m = &rv.mission;
    let g = &rv.grid;
    let body = canvas(root, &format!("{}: map", title(rv)))?;
    let (plot_area, legend_area) = body.split_horizontally(WIDTH - LEGEND_W);
    let tracks: Vec<Vec<(f64, f64)>> = (0..g.n)
        .map(|k| {
            // Up to the end of its log.
            thin(g.steps())
                .map(|s| g.pos[g.at(s, k)])
                .filter(|p| p.x.is_finite() && p.y.is_finite())
                .map(|p| (p.y, p.x))
                .collect()
        })
        .collect();
    let route = &rv.ctx.route.points;
    let ((x0, x1), (y0, y1)) = map_extent(m, route, &tracks);
    let build = |xr: std::ops::Range<f64>, yr: std::ops::Range<f64>| {
        let mut b = ChartBuilder::on(&plot_area);
        b.margin(15).x_label_area_size(50).y_label_area_size(75);
        b.build_cartesian_2d(xr, yr).map_err(pe)
    };
    let (w, h) = build(0.0..1.0, 0.0..1.0)?.plotting_area().dim_in_pixel();
    let (w, h) = (w.max(1) as f64, h.max(1) as f64);
    let mpp = 1.1 * ((x1 - x0) / w).max((y1 - y0) / h);
    let (xr, yr) = (widen((x0, x1), mpp * w), widen((y0, y1), mpp * h));
    if !(xr.1 - xr.0 + yr.1 - yr.0).is_finite() {
        return Err(anyhow!("map extent is not finite"));
    }
    notes.axes("map", xr, yr);
    let mut chart = build(xr.0..xr.1, yr.0..yr.1)?;
    let mut mesh = chart.configure_mesh();
    (mesh.x_desc("East (m)").y_desc("North (m)"))
        .x_labels(14)
        .y_labels(10);
    style_mesh(&mut mesh, 16).draw().map_err(pe)?;
    let bx = (xr.0, xr.1, yr.0, yr.1);

    // Obstacles.
    let discs: Vec<Vec<(f64, f64)>> = (m.obstacles.iter())
        .map(|o| ring((o.center.y, o.center.x), o.radius, 72))
        .collect();
    let fills = discs
        .iter()
        .map(|d| Polygon::new(d.clone(), OBSTACLE.filled()));
    chart.draw_series(fills).map_err(pe)?;
    let edge = RGBColor(95, 95, 95).stroke_width(2);
    chart
        .draw_series(discs.iter().map(|d| PathElement::new(d.clone(), edge)))
        .map_err(pe)?;
    if !discs.is_empty() {
        notes.series(format!("obstacles ({})", discs.len()));
    }

    // R_c circles at the three chosen times, clipped to the map.
    let labels = circle_labels(rv);
    let px_per_m = w / (xr.1 - xr.0);
    for (set, &s) in rv.circle_steps.iter().enumerate() {
        for (k, v) in rv.vehicles.iter().enumerate() {
            let i = g.at(s, k);
            if g.gone(s, k) {
                continue;
            }
            // Segments of about 4 px: much shorter ones render as dots in the bitmap.
            let around = std::f64::consts::TAU * g.rc[i] * px_per_m;
            let segments = (around / 4.0).clamp(24.0, 720.0) as u32;
            let c = ring((g.pos[i].y, g.pos[i].x), g.rc[i], segments);
            // Opaque (blended with white): translucent joints of short segments look dotted.
            let style = light(series_colour(k), 0.75).stroke_width(1);
            let pieces = clip_polyline(&c, bx)
                .into_iter()
                .map(|p| PathElement::new(p, style));
            chart.draw_series(pieces).map_err(pe)?;
            notes.series(format!("R_c circle UAV {} at {}", v.id, labels[set]));
        }
    }

    // Planned route, trajectories, marks.
    if route.len() > 1 {
        let pts = route.iter().map(|p| (p.y, p.x));
        let dashes = DashedLineSeries::new(pts, 10, 6, PLANNED.stroke_width(2));
        chart.draw_series(dashes).map_err(pe)?;
        notes.series("planned route");
    }
    for (k, t) in tracks.iter().enumerate() {
        let line = LineSeries::new(t.iter().copied(), series_colour(k).stroke_width(2));
        chart.draw_series(line).map_err(pe)?;
        notes.series(format!("trajectory UAV {}", rv.vehicles[k].id));
    }
    let dot = |p: (f64, f64), c: RGBColor, r: i32| {
        EmptyElement::at(p) + Circle::new((0, 0), r, c.filled()) + Circle::new((0, 0), r, BLACK)
    };
    // Positions at the circle times (hollow), then the final positions.
    for &s in &rv.circle_steps[..2] {
        let marks = (0..g.n).filter(|&k| !g.gone(s, k)).map(|k| {
            let p = g.pos[g.at(s, k)];
            EmptyElement::at((p.y, p.x))
                + Circle::new((0, 0), 5, WHITE.filled())
                + Circle::new((0, 0), 5, series_colour(k).stroke_width(2))
        });
        chart.draw_series(marks).map_err(pe)?;
    }
    let finals = tracks
        .iter()
        .enumerate()
        .filter_map(|(k, t)| Some(dot(*t.last()?, series_colour(k), 6)));
    chart.draw_series(finals).map_err(pe)?;
    // Each sensing vehicle's located sources (its latest map), as larger triangles in its
    // colour; on top, the interferers: the simulated world's where known (world.json), else
    // the mission's.
    let sources = rv.true_sources.as_ref().unwrap_or(&m.interferers);
    for (k, v) in rv.vehicles.iter().enumerate() {
        let located = v
            .sensing
            .located
            .iter()
            .filter(|l| l.iter().all(|x| x.is_finite()));
        let marks: Vec<_> = located
            .map(|l| {
                EmptyElement::at((l[1], l[0]))
                    + TriangleMarker::new((0, 0), 12, series_colour(k).stroke_width(2))
            })
            .collect();
        if v.sensing.sensed {
            notes.series(format!("located by UAV {} ({})", v.id, marks.len()));
        }
        chart.draw_series(marks).map_err(pe)?;
    }
    let jammers = sources.iter().map(|i| {
        let label = Text::new(
            format!("{:.0} dBm", i.power_dbm),
            (10, -14),
            text_style(16, HPos::Left),
        );
        EmptyElement::at((i.pos.y, i.pos.x)) + TriangleMarker::new((0, 0), 9, RED.filled()) + label
    });
    chart.draw_series(jammers).map_err(pe)?;
    chart
        .draw_series([dot((m.start.y, m.start.x), GREEN, 8)])
        .map_err(pe)?;
    let pts = star((0, 0), 13.0);
    let outline = PathElement::new([pts.as_slice(), &pts[..1]].concat(), RGBColor(120, 90, 0));
    let target = EmptyElement::at((m.target.y, m.target.x))
        + Polygon::new(pts.clone(), GOLD.filled())
        + outline;
    chart.draw_series([target]).map_err(pe)?;

    // Labels of the circle times, on a white box beside the formation, clamped to the map.
    let style = text_style(16, HPos::Left);
    let (pw, ph) = chart.plotting_area().dim_in_pixel();
    let (ppx, ppy) = (pw as f64 / (xr.1 - xr.0), ph as f64 / (yr.1 - yr.0));
    for (set, &s) in rv.circle_steps.iter().enumerate() {
        let label = &labels[set];
        let (tw, th) = root.estimate_text_size(label, &style).map_err(pe)?;
        let (tw, th) = (tw as i32, th as i32);
        let live: Vec<usize> = (0..g.n).filter(|&k| !g.gone(s, k)).collect();
        let c = live.iter().map(|&k| g.pos[g.at(s, k)]).sum::<Ne>() / live.len().max(1) as f64;
        let south = (live.iter())
            .map(|&k| g.pos[g.at(s, k)].x)
            .fold(f64::INFINITY, f64::min);
        // Below the formation's southernmost UAV, centred on the formation.
        let mut px = (c.y - xr.0) * ppx - tw as f64 / 2.0;
        let mut py = (yr.1 - south) * ppy + 14.0;
        px = px.clamp(4.0, pw as f64 - tw as f64 - 8.0);
        py = py.clamp(th as f64, ph as f64 - th as f64);
        let at = (xr.0 + px / ppx, yr.1 - py / ppy);
        let boxed = EmptyElement::at(at)
            + Rectangle::new(
                [(-4, -th / 2 - 3), (tw + 4, th / 2 + 3)],
                WHITE.mix(0.85).filled(),
            )
            + Rectangle::new(
                [(-4, -th / 2 - 3), (tw + 4, th / 2 + 3)],
                RGBColor(90, 90, 90),
            )
            + Text::new(label.clone(), (0, 0), style.clone());
        chart.draw_series([boxed]).map_err(pe)?;
    }

    let mut legend: Vec<(Key, String)> = [
        (!m.obstacles.is_empty()).then_some((Key::Disc, "obstacle".into())),
        (!sources.is_empty()).then_some((
            Key::Triangle,
            if rv.true_sources.is_some() {
                "interferer (true power)".into()
            } else {
                "interferer (power)".into()
            },
        )),
        Some((Key::Dot(GREEN), "start".into())),
        Some((Key::Star, "target".into())),
        (route.len() > 1).then_some((Key::Dashed(PLANNED), "planned route".into())),
    ]
    .into_iter()
    .flatten()
    .collect();
    let end = g.steps() - 1;
    for (k, v) in rv.vehicles.iter().enumerate() {
        let label = if g.gone(end, k) {
            let last = v.fixes.last().map_or(0.0, |f| rv.secs(f.t_us));
            format!("UAV {} (log ends {last:.1} s)", v.id)
        } else {
            format!("UAV {}", v.id)
        };
        legend.push((Key::Line(series_colour(k)), label));
    }
    legend.push((Key::Dot(RGBColor(60, 60, 60)), "final position".into()));
    for (k, v) in rv.vehicles.iter().enumerate() {
        if v.sensing.sensed {
            legend.push((
                Key::Located(series_colour(k)),
                format!("located by UAV {}", v.id),
            ));
        }
    }
    legend.push((
        Key::Ring(RGBColor(60, 60, 60)),
        "position at a labelled time".into(),
    ));
    legend.push((Key::Thin(RGBColor(60, 60, 60)), "R_c circle at:".into()));
    for l in &labels {
        legend.push((Key::Thin(WHITE), format!("  {l}")));
    }
    draw_legend(&legend_area, 30, &legend)
}

/// Time axis of the grid from the whole second before it, widened when it is one instant.
pub(super) fn time_range(rv: &Review) -> (f64, f64) {
    let t = &rv.grid.t;
    let (a, b) = (t[0].floor(), t[t.len() - 1]);
    if b > a { (a, b) } else { widen((a, b), 1.0) }
}

/// Merged intervals where `bad` holds for a sample or its successor.
pub(super) fn bad_intervals(t: &[f64], bad: impl Fn(usize) -> bool) -> Vec<(f64, f64)> {
    let mut out: Vec<(f64, f64)> = Vec::new();
    for i in 0..t.len().saturating_sub(1) {
        if bad(i) || bad(i + 1) {
            match out.last_mut() {
                Some(last) if last.1 >= t[i] => last.1 = t[i + 1],
                _ => out.push((t[i], t[i + 1])),
            }
        }
    }
    out
}

pub(super) fn draw_links<DB: DrawingBackend>(
    rv: &Review,
    root: &DrawingArea<DB, Shift>,
    notes: &mut Notes,
) -> Result<()> {
    let body = canvas(
        root,
        &format!(
            "{}: designed link length vs usable range min(R_c,i, R_c,j)",
            title(rv)
        ),
    )?;
    if rv.links.is_empty() {
        let (w, h) = body.dim_in_pixel();
        let at = (w as i32 / 2, h as i32 / 2);
        let note = Text::new("no designed links", at, text_style(20, HPos::Center));
        body.draw(&note).map_err(pe)?;
        return Ok(());
    }
    let (t0, t1) = time_range(rv);
    let t = &rv.grid.t;
    let n = rv.links.len();
    for (l, panel) in body.split_evenly((n, 1)).iter().enumerate() {
        let ends = link_label(rv, l);
        let (len, range) = (&rv.link_len[l], &rv.link_range[l]);
        let (plot_area, legend_area) = panel.split_horizontally(WIDTH - LEGEND_W);
        let max_len = span(len.iter().copied()).map_or(0.0, |s| s.1.max(0.0));
        let max_range = span(range.iter().copied()).map_or(0.0, |s| s.1);
        // Clip at 3x the longest length, so that a huge range leaves the lengths readable.
        let cap = if max_len > 0.0 { 3.0 * max_len } else { 200.0 };
        let top = (1.1 * max_len.max(max_range)).min(cap).max(1.0);
        let last = l + 1 == n;
        let mut chart = ChartBuilder::on(&plot_area)
            .caption(format!("link {ends}"), (FONT, 18))
            .margin(8)
            .x_label_area_size(if last { 45 } else { 28 })
            .y_label_area_size(75)
            .build_cartesian_2d(t0..t1, 0.0..top)
            .map_err(pe)?;
        notes.axes(&format!("link {ends}"), (t0, t1), (0.0, top));
        let mut mesh = chart.configure_mesh();
        mesh.y_desc("m").x_labels(15).y_labels(5);
        if last {
            mesh.x_desc("time (s)");
        }
        style_mesh(&mut mesh, 15).draw().map_err(pe)?;
        let shades = bad_intervals(t, |i| len[i] > range[i])
            .into_iter()
            .map(|(x0, x1)| Rectangle::new([(x0, 0.0), (x1, top)], SHADE.filled()));
        chart.draw_series(shades).map_err(pe)?;
        // While a slot is vacant (its vehicle gone, not yet refilled) there is no link.
        let pts = |v: &[f64]| -> Vec<(f64, f64)> {
            thin(t.len())
                .filter(|&i| v[i].is_finite())
                .map(|i| (t[i], v[i].clamp(0.0, top)))
                .collect()
        };
        let lengths = LineSeries::new(pts(len), series_colour(l).stroke_width(2));
        chart.draw_series(lengths).map_err(pe)?;
        notes.series(format!("link {ends} length"));
        let ranges = DashedLineSeries::new(pts(range), 8, 5, BLACK.stroke_width(2));
        chart.draw_series(ranges).map_err(pe)?;
        notes.series(format!("link {ends} usable range"));
        let clip = if max_range > top { " (clipped)" } else { "" };
        let legend = [
            (Key::Line(series_colour(l)), "length".into()),
            (Key::Dashed(BLACK), format!("usable range{clip}")),
            (Key::Band(SHADE), "not usable (d > range)".into()),
        ];
        draw_legend(&legend_area, 45, &legend)?;
    }
    Ok(())
}

/// Designed link `l` by the vehicles at its ends: "1-2", or "1-2, then 3-2" after a
/// repair refilled a slot.
fn link_label(rv: &Review, l: usize) -> String {
    let id = |k: usize| rv.vehicles[k].id;
    let pairs: Vec<String> = (rv.link_pairs[l].iter())
        .map(|&(a, b)| format!("{}-{}", id(a), id(b)))
        .collect();
    if pairs.is_empty() {
        let (a, b) = rv.links[l];
        format!("slots {a}-{b} (never both held)")
    } else {
        pairs.join(", then ")
    }
}

pub(super) fn draw_range<DB: DrawingBackend>(
    rv: &Review,
    root: &DrawingArea<DB, Shift>,
    notes: &mut Notes,
) -> Result<()> {
    let g = &rv.grid;
    let body = canvas(
        root,
        &format!("{}: communication range R_c per UAV", title(rv)),
    )?;
    let (plot_area, legend_area) = body.split_horizontally(WIDTH - LEGEND_W);
    let (t0, t1) = time_range(rv);
    let longest = rv.ctx.formation.longest_link();
    let smallest = longest * rv.ctx.s_min;
    let sensed = rv.vehicles.iter().any(|v| v.sensing.sensed);
    // Solid: the R_c the metrics use (the world's, the law's sensed one, or the model's);
    // dashed: the law's own where it sensed and the solid line is the world's.
    let law_too = sensed && g.rc_source == RcSource::World;
    let top_of = |v: &[f64]| span(v.iter().copied().filter(|x| x.is_finite())).map_or(1.0, |s| s.1);
    let mut top = top_of(&g.rc).max(longest);
    if law_too {
        top = top.max(top_of(&g.rc_law).min(3.0 * top));
    }
    let top = 1.08 * top;
    let mut chart = ChartBuilder::on(&plot_area)
        .margin(15)
        .x_label_area_size(50)
        .y_label_area_size(75)
        .build_cartesian_2d(t0..t1, 0.0..top)
        .map_err(pe)?;
    notes.axes("rc", (t0, t1), (0.0, top));
    let mut mesh = chart.configure_mesh();
    mesh.x_desc("time (s)")
        .y_desc("R_c (m)")
        .x_labels(15)
        .y_labels(10);
    style_mesh(&mut mesh, 16).draw().map_err(pe)?;
    let mut legend = Vec::new();
    let what = match g.rc_source {
        RcSource::World => "true R_c",
        RcSource::Sensed => "sensed R_c",
        RcSource::Model => "R_c",
    };
    for (k, v) in rv.vehicles.iter().enumerate() {
        let pts = thin(g.steps())
            .map(|s| (g.t[s], g.rc[g.at(s, k)]))
            .filter(|p| p.1.is_finite())
            .map(|(t, r)| (t, r.min(top)));
        chart
            .draw_series(LineSeries::new(pts, series_colour(k).stroke_width(2)))
            .map_err(pe)?;
        notes.series(format!("R_c UAV {}", v.id));
        legend.push((Key::Line(series_colour(k)), format!("{what}, UAV {}", v.id)));
        if law_too && v.sensing.sensed {
            let pts: Vec<(f64, f64)> = thin(g.steps())
                .map(|s| (g.t[s], g.rc_law[g.at(s, k)]))
                .filter(|p| p.1.is_finite())
                .map(|(t, r)| (t, r.min(top)))
                .collect();
            let line = DashedLineSeries::new(pts, 8, 5, series_colour(k).stroke_width(2));
            chart.draw_series(line).map_err(pe)?;
            notes.series(format!("sensed R_c UAV {}", v.id));
            legend.push((
                Key::Dashed(series_colour(k)),
                format!("sensed R_c, UAV {}", v.id),
            ));
        }
    }
    for (len, what, c) in [
        (longest, "longest link, scale 1", RGBColor(90, 90, 90)),
        (smallest, "longest link, s_min", RGBColor(160, 160, 160)),
    ] {
        if len > 0.0 {
            let line = DashedLineSeries::new([(t0, len), (t1, len)], 10, 6, c.stroke_width(2));
            chart.draw_series(line).map_err(pe)?;
            notes.series(format!("reference: {what}"));
            legend.push((Key::Dashed(c), format!("{what} ({len:.0} m)")));
        }
    }
    draw_legend(&legend_area, 40, &legend)
}

/// Draws the events onto one panel of the timeline: bands for intervals, lines for instants.
pub(super) fn draw_events<DB: DrawingBackend>(
    rv: &Review,
    chart: &mut ChartContext<DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    top: f64,
    numbers: bool,
    notes: &mut Notes,
) -> Result<()> {
    let (t0, t1) = time_range(rv);
    let colour = |k: Kind| match k {
        Kind::Escape => ESCAPE_C,
        Kind::Safety => SAFETY_C,
        Kind::Stale => STALE_C,
        Kind::Fence => FENCE_C,
        Kind::Ready => READY_C,
        Kind::Repair => RGBColor(0, 90, 200),
        Kind::Status | Kind::FcStatus => STATUS_C,
    };
    // Bands below the lines.
    // Events outside the time axis are clamped onto it (e.g. READY before the first fix).
    let on_axis = |t: f64| t.clamp(t0, t1);
    let mut bands = 0;
    for e in rv.events.iter().filter(|e| e.end.is_some()) {
        let (a, b) = (on_axis(e.t), on_axis(e.end.unwrap_or(e.t)));
        let c = colour(e.kind);
        if b > a {
            let band = Rectangle::new([(a, 0.0), (b, top)], c.mix(0.25).filled());
            chart.draw_series([band]).map_err(pe)?;
        } else {
            let line = PathElement::new(vec![(a, 0.0), (a, top)], c.mix(0.6).stroke_width(1));
            chart.draw_series([line]).map_err(pe)?;
        }
        bands += 1;
    }
    let instants: Vec<(usize, &Event)> = (rv.events.iter().enumerate())
        .filter(|(_, e)| e.end.is_none())
        .collect();
    if numbers {
        notes.series(format!("event intervals ({bands})"));
        notes.series(format!("event instants ({})", instants.len()));
    }
    for &(_, e) in &instants {
        let pts = vec![(on_axis(e.t), 0.0), (on_axis(e.t), top)];
        let c = colour(e.kind);
        let dashed = DashedPathElement::new(pts, 6, 4, c.stroke_width(1));
        chart.draw_series([dashed]).map_err(pe)?;
    }
    if numbers {
        // Numbers of the listed events, one label per cluster of nearby markers ("6-10"),
        // staggered down when a label would run into the previous one.
        let texts: Vec<(usize, f64)> = (instants.iter())
            .filter(|(_, e)| e.kind != Kind::Ready)
            .map(|&(i, e)| (i + 1, on_axis(e.t)))
            .collect();
        let window = 0.04 * (t1 - t0);
        let mut clusters: Vec<(f64, usize, usize)> = Vec::new();
        for &(i, t) in &texts {
            match clusters.last_mut() {
                Some(c) if t - c.0 <= window => c.2 = i,
                _ => clusters.push((t, i, i)),
            }
        }
        if clusters.len() <= 40 {
            let (pw, _) = chart.plotting_area().dim_in_pixel();
            let px = |t: f64| (t - t0) / (t1 - t0) * f64::from(pw);
            let mut row_end = [f64::NEG_INFINITY; 3];
            for (t, a, b) in clusters {
                let label = if a == b {
                    a.to_string()
                } else {
                    format!("{a}-{b}")
                };
                let width = 8.0 * label.len() as f64 + 8.0;
                // Labels at the right edge go left of their marker.
                let shift = (px(t) + width - f64::from(pw)).max(0.0);
                let x = px(t) - shift;
                let row = (0..3).find(|&r| row_end[r] < x).unwrap_or(2);
                row_end[row] = x + width;
                let dy = 9 + 15 * row as i32;
                let (w, h) = (7 * label.len() as i32 + 6, 8);
                let dx = -(shift as i32);
                let mark = EmptyElement::at((t, top))
                    + Rectangle::new(
                        [(dx + 1, dy - h), (dx + w, dy + h)],
                        WHITE.mix(0.9).filled(),
                    )
                    + Text::new(label, (dx + 3, dy), text_style(13, HPos::Left));
                chart.draw_series([mark]).map_err(pe)?;
            }
        }
    }
    Ok(())
}

pub(super) fn draw_timeline<DB: DrawingBackend>(
    rv: &Review,
    root: &DrawingArea<DB, Shift>,
    notes: &mut Notes,
) -> Result<()> {
    let g = &rv.grid;
    let body = canvas(
        root,
        &format!("{}: scale, speed, lambda_2 and events", title(rv)),
    )?;
    let (plots, legend_area) = body.split_horizontally(WIDTH - LEGEND_W);
    let panels = plots.split_evenly((3, 1));
    let (t0, t1) = time_range(rv);
    let in_range = |t: f64| t >= t0 && t <= t1;
    let v_max = rv.mission.law.v_max;
    let speed_top = 1.1
        * span(rv.max_speed.iter().copied())
            .map_or(1.0, |s| s.1)
            .max(v_max);
    let l2_top = 1.1
        * span(rv.lambda2.iter().copied())
            .map_or(1.0, |s| s.1)
            .max(1.0);
    let specs = [
        ("scale", "formation scale", 1.1),
        ("speed", "max speed (m/s)", speed_top),
        ("lambda2", "lambda_2", l2_top),
    ];
    for (p, (name, desc, top)) in specs.into_iter().enumerate() {
        let last = p == 2;
        let mut chart = ChartBuilder::on(&panels[p])
            .margin(10)
            .x_label_area_size(if last { 50 } else { 24 })
            .y_label_area_size(75)
            .build_cartesian_2d(t0..t1, 0.0..top)
            .map_err(pe)?;
        notes.axes(name, (t0, t1), (0.0, top));
        let mut mesh = chart.configure_mesh();
        mesh.y_desc(desc).x_labels(15).y_labels(6);
        if last {
            mesh.x_desc("time (s)");
        }
        style_mesh(&mut mesh, 15).draw().map_err(pe)?;
        draw_events(rv, &mut chart, top, p == 0, notes)?;
        match p {
            0 => {
                for (k, v) in rv.vehicles.iter().enumerate() {
                    let pts: Vec<(f64, f64)> = (v.ticks.iter())
                        .filter_map(|t| Some((rv.secs(t.t_us), t.scale?)))
                        .filter(|p| in_range(p.0))
                        .collect();
                    let pts = thin(pts.len()).map(|i| pts[i]);
                    chart
                        .draw_series(LineSeries::new(pts, series_colour(k).stroke_width(2)))
                        .map_err(pe)?;
                    notes.series(format!("scale UAV {}", v.id));
                }
                let s_min = rv.ctx.s_min;
                let line = DashedLineSeries::new(
                    [(t0, s_min), (t1, s_min)],
                    10,
                    6,
                    PLANNED.stroke_width(1),
                );
                chart.draw_series(line).map_err(pe)?;
                notes.series("reference: s_min");
                let style = TextStyle::from((FONT, 14).into_font())
                    .color(&PLANNED)
                    .pos(Pos::new(HPos::Right, VPos::Center));
                let note = EmptyElement::at((t1, 0.0))
                    + Text::new("lines of agreeing UAVs overlap", (-8, -12), style);
                chart.draw_series([note]).map_err(pe)?;
            }
            1 => {
                let pts = thin(g.steps()).map(|s| (g.t[s], rv.max_speed[s]));
                chart
                    .draw_series(LineSeries::new(pts, BLACK.stroke_width(2)))
                    .map_err(pe)?;
                notes.series("max speed over UAVs");
                let line = DashedLineSeries::new(
                    [(t0, v_max), (t1, v_max)],
                    10,
                    6,
                    PLANNED.stroke_width(1),
                );
                chart.draw_series(line).map_err(pe)?;
                notes.series("reference: v_max");
            }
            _ => {
                let pts = thin(g.steps()).map(|s| (g.t[s], rv.lambda2[s]));
                chart
                    .draw_series(LineSeries::new(pts, BLACK.stroke_width(2)))
                    .map_err(pe)?;
                notes.series("lambda_2");
            }
        }
    }
    let mut legend: Vec<(Key, String)> = (rv.vehicles.iter().enumerate())
        .map(|(k, v)| (Key::Line(series_colour(k)), format!("scale, UAV {}", v.id)))
        .collect();
    legend.push((Key::Dashed(PLANNED), "s_min, v_max".into()));
    legend.push((Key::Line(BLACK), "max speed; lambda_2".into()));
    let present = |k: Kind| rv.events.iter().any(|e| e.kind == k);
    let kinds = [
        (
            Kind::Status,
            Key::Dashed(STATUS_C),
            "status text (# in list)",
        ),
        (Kind::Ready, Key::Dashed(READY_C), "ready"),
        (Kind::Escape, Key::Band(light(ESCAPE_C, 0.25)), "escape"),
        (
            Kind::Safety,
            Key::Band(light(SAFETY_C, 0.25)),
            "safety layer active",
        ),
        (Kind::Stale, Key::Band(light(STALE_C, 0.25)), "no own state"),
        (
            Kind::Fence,
            Key::Band(light(FENCE_C, 0.25)),
            "mission fence",
        ),
        (Kind::Repair, Key::Dashed(RGBColor(0, 90, 200)), "repair"),
    ];
    for (kind, key, label) in kinds {
        if present(kind) || (kind == Kind::Status && present(Kind::FcStatus)) {
            legend.push((key, label.into()));
        }
    }
    draw_legend(&legend_area, 40, &legend)
}

/// One rendered figure: its files, the PNG bytes and what it drew.
pub(super) struct Rendered {
    pub(super) fig: Fig,
    pub(super) png: Vec<u8>,
    pub(super) notes: Notes,
}

pub(super) fn render(rv: &Review, fig: Fig, out: &Path) -> Result<Rendered> {
    let size = fig.size(rv);
    let png_path = out.join(format!("{}.png", fig.stem()));
    let svg_path = out.join(format!("{}.svg", fig.stem()));
    eprintln!(
        "drawing {} ({}.png, {}.svg)",
        fig.what(),
        fig.stem(),
        fig.stem()
    );
    {
        let root = BitMapBackend::new(&png_path, size).into_drawing_area();
        draw(rv, fig, &root, &mut Notes::default())?;
        root.present()
            .map_err(pe)
            .with_context(|| format!("writing {}", png_path.display()))?;
    }
    let mut svg = String::new();
    let mut notes = Notes::default();
    {
        let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
        draw(rv, fig, &root, &mut notes)?;
        root.present().map_err(pe)?;
    }
    // The comments go right after the opening <svg ...> tag.
    let at = svg.find(">\n").map_or(svg.len(), |i| i + 2);
    svg.insert_str(at, &notes.comments(fig.stem()));
    std::fs::write(&svg_path, svg).with_context(|| format!("writing {}", svg_path.display()))?;
    let png =
        std::fs::read(&png_path).with_context(|| format!("reading {}", png_path.display()))?;
    Ok(Rendered { fig, png, notes })
}
