//! PNG figures for a simulation run: the map of trajectories and the designed-link ranges.

use std::path::Path;
use std::sync::OnceLock;

use anyhow::{Context, Result, anyhow};
use plotters::chart::MeshStyle;
use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::{FontStyle, register_font};

/// A disc obstacle, local NED metres.
pub struct PlotObstacle {
    pub north_m: f64,
    pub east_m: f64,
    pub radius_m: f64,
}

/// A ground interferer, local NED metres, transmit power in dBm.
pub struct PlotInterferer {
    pub north_m: f64,
    pub east_m: f64,
    pub power_dbm: f64,
}

/// One UAV's track: samples (t_s, north_m, east_m).
pub struct PlotTrack {
    pub id: cmufc_core::swarm_id::SwarmId,
    pub samples: Vec<(f64, f64, f64)>,
}

/// One designed link i-j over time: its length and its usable range min(R_c,i, R_c,j).
pub struct PlotLink {
    pub a: cmufc_core::swarm_id::SwarmId,
    pub b: cmufc_core::swarm_id::SwarmId,
    pub t_s: Vec<f64>,
    pub length_m: Vec<f64>,
    pub range_m: Vec<f64>,
}

/// Top-down map of a run: East to the right, North up, equal aspect.
pub struct MapFigure<'a> {
    pub title: &'a str,
    pub obstacles: &'a [PlotObstacle],
    pub interferers: &'a [PlotInterferer],
    /// Formation start, (north, east) metres.
    pub start_ne: (f64, f64),
    /// Formation target, (north, east) metres.
    pub target_ne: (f64, f64),
    pub tracks: &'a [PlotTrack],
    /// Optional planned path of the formation reference (virtual leader), (north, east) metres.
    pub planned_path: &'a [(f64, f64)],
}

/// Length versus usable range of each designed link, one panel per link.
pub struct LinksFigure<'a> {
    pub title: &'a str,
    pub links: &'a [PlotLink],
}

const FONT: &str = "sans-serif";
const FONT_BYTES: &[u8] = include_bytes!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/assets/DejaVuSans.ttf"
));
/// Figure width and width of the legend column on its right, pixels.
const WIDTH: u32 = 1400;
const LEGEND_W: u32 = 230;
/// Tableau 10 without red, which marks interferers and unusable links.
const PALETTE: [u32; 9] = [
    0x1f77b4, 0xff7f0e, 0x2ca02c, 0x9467bd, 0x8c564b, 0xe377c2, 0x17becf, 0xbcbd22, 0x7f7f7f,
];
const GOLD: RGBColor = RGBColor(255, 196, 0);
const OBSTACLE: RGBColor = RGBColor(175, 175, 175);
const PLANNED: RGBColor = RGBColor(110, 110, 110);
/// Opaque light red, so that adjacent per-sample rectangles do not show seams.
const SHADE: RGBColor = RGBColor(250, 212, 212);

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;
type Mesh<'a, 'b, 'p> = MeshStyle<'a, 'b, RangedCoordf64, RangedCoordf64, BitMapBackend<'p>>;

/// Registers the embedded DejaVu Sans as "sans-serif", once; safe from many threads.
fn ensure_font() -> Result<()> {
    static OK: OnceLock<bool> = OnceLock::new();
    let ok = *OK.get_or_init(|| register_font(FONT, FontStyle::Normal, FONT_BYTES).is_ok());
    ok.then_some(())
        .ok_or_else(|| anyhow!("embedded font assets/DejaVuSans.ttf is invalid"))
}

fn pe<E: std::fmt::Display>(e: E) -> anyhow::Error {
    anyhow!("plotting failed: {e}")
}

fn colour(k: usize) -> RGBColor {
    let c = PALETTE[k % PALETTE.len()];
    RGBColor((c >> 16) as u8, (c >> 8) as u8, c as u8)
}

/// Tick label: at most two decimals, trailing zeros trimmed, no "-0".
fn tick(v: &f64) -> String {
    let s = format!("{v:.2}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" { "0".into() } else { s.into() }
}

fn text_style(size: u32, h: HPos) -> TextStyle<'static> {
    TextStyle::from((FONT, size).into_font()).pos(Pos::new(h, VPos::Center))
}

/// Legend swatch kinds.
enum Key {
    Line(RGBColor),
    Dashed(RGBColor),
    Dot(RGBColor),
    Star,
    Triangle,
    Disc,
    Shade,
}

/// Draws a vertical legend, one swatch and label per row, starting `top` pixels down `area`.
fn draw_legend(area: &Area, top: i32, entries: &[(Key, String)]) -> Result<()> {
    for (i, (key, label)) in entries.iter().enumerate() {
        let (y, x0, x1, xc) = (top + 26 * i as i32, 12, 42, 27);
        let line = vec![(x0, y), (x1, y)];
        match key {
            Key::Line(c) => area.draw(&PathElement::new(line, c.stroke_width(3))),
            Key::Dashed(c) => area.draw(&DashedPathElement::new(line, 7, 4, c.stroke_width(2))),
            Key::Dot(c) => area.draw(&Circle::new((xc, y), 7, c.filled())),
            Key::Star => area.draw(&Polygon::new(star((xc, y), 10.0), GOLD.filled())),
            Key::Triangle => area.draw(&TriangleMarker::new((xc, y), 8, RED.filled())),
            Key::Disc => area.draw(&Circle::new((xc, y), 9, OBSTACLE.filled())),
            Key::Shade => area.draw(&Rectangle::new([(x0, y - 8), (x1, y + 8)], SHADE.filled())),
        }
        .map_err(pe)?;
        let text = Text::new(label.as_str(), (x1 + 10, y), text_style(17, HPos::Left));
        area.draw(&text).map_err(pe)?;
    }
    Ok(())
}

/// Five-pointed star of outer radius `r` centred on `c`, pixels.
fn star(c: (i32, i32), r: f64) -> Vec<(i32, i32)> {
    let pt = |k: u32| {
        let (sin, cos) = (std::f64::consts::PI * (k as f64 / 5.0 - 0.5)).sin_cos();
        let rk = if k.is_multiple_of(2) { r } else { 0.42 * r };
        (
            c.0 + (rk * cos).round() as i32,
            c.1 + (rk * sin).round() as i32,
        )
    };
    (0..10).map(pt).collect()
}

/// (min, max) of the finite values, if any.
fn span(values: impl IntoIterator<Item = f64>) -> Option<(f64, f64)> {
    let merge =
        |acc: Option<(f64, f64)>, v: f64| Some(acc.map_or((v, v), |(l, h)| (v.min(l), v.max(h))));
    values
        .into_iter()
        .filter(|v| v.is_finite())
        .fold(None, merge)
}

/// `(lo, hi)` widened about its centre to at least `min_width`.
fn widen((lo, hi): (f64, f64), min_width: f64) -> (f64, f64) {
    let (c, h) = (0.5 * (lo + hi), 0.5 * (hi - lo).max(min_width));
    (c - h, c + h)
}

/// The points with both coordinates finite.
fn finite_pts(pts: impl Iterator<Item = (f64, f64)>) -> Vec<(f64, f64)> {
    pts.filter(|p| p.0.is_finite() && p.1.is_finite()).collect()
}

/// A white canvas with `title` on top; returns the root and the area below the title.
fn canvas<'a>(path: &'a Path, height: u32, title: &str) -> Result<(Area<'a>, Area<'a>)> {
    let root = BitMapBackend::new(path, (WIDTH, height)).into_drawing_area();
    root.fill(&WHITE).map_err(pe)?;
    let below_margin = root.margin(6, 0, 0, 0);
    let body = below_margin.titled(title, (FONT, 26)).map_err(pe)?;
    Ok((root, body))
}

fn save(root: &Area, path: &Path) -> Result<()> {
    let done = root.present().map_err(pe);
    done.with_context(|| format!("writing {}", path.display()))
}

/// Draws the map of a run to a 1400x900 PNG at `path`.
pub fn draw_map(fig: &MapFigure, path: &Path) -> Result<()> {
    ensure_font()?;
    let (root, body) = canvas(path, 900, fig.title)?;
    let (plot_area, legend_area) = body.split_horizontally(WIDTH - LEGEND_W);

    // Chart coordinates are (x, y) = (east, north); non-finite input is dropped.
    let ok =
        |o: &&PlotObstacle| o.radius_m > 0.0 && (o.east_m + o.north_m + o.radius_m).is_finite();
    let obstacles: Vec<&PlotObstacle> = fig.obstacles.iter().filter(ok).collect();
    let track = |t: &PlotTrack| finite_pts(t.samples.iter().map(|s| (s.2, s.1)));
    let tracks: Vec<Vec<(f64, f64)>> = fig.tracks.iter().map(track).collect();
    let planned = finite_pts(fig.planned_path.iter().map(|&(n, e)| (e, n)));
    let jammers: Vec<(f64, f64, f64)> = (fig.interferers.iter())
        .map(|i| (i.east_m, i.north_m, i.power_dbm))
        .filter(|i| (i.0 + i.1).is_finite())
        .collect();
    let start = finite_pts([(fig.start_ne.1, fig.start_ne.0)].into_iter()).pop();
    let target = finite_pts([(fig.target_ne.1, fig.target_ne.0)].into_iter()).pop();

    // Everything that must fit in the map.
    let mut pts: Vec<(f64, f64)> = [start, target].into_iter().flatten().collect();
    pts.extend(planned.iter().chain(tracks.iter().flatten()));
    pts.extend(jammers.iter().map(|j| (j.0, j.1)));
    for o in &obstacles {
        let (e, n, r) = (o.east_m, o.north_m, o.radius_m);
        pts.extend([(e - r, n - r), (e + r, n + r)]);
    }
    let (x0, x1) = widen(span(pts.iter().map(|p| p.0)).unwrap_or((-50.0, 50.0)), 10.0);
    let (y0, y1) = widen(span(pts.iter().map(|p| p.1)).unwrap_or((-50.0, 50.0)), 10.0);

    // Equal aspect: measure the plotting area, then widen the tighter axis; 5% margin each side.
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
    let mut chart = build(xr.0..xr.1, yr.0..yr.1)?;
    let mut mesh = chart.configure_mesh();
    (mesh.x_desc("East (m)").y_desc("North (m)"))
        .x_labels(14)
        .y_labels(10);
    style_mesh(&mut mesh, 16).draw().map_err(pe)?;

    let ring = |o: &PlotObstacle| -> Vec<(f64, f64)> {
        let p = |k: u32| (k as f64 * std::f64::consts::TAU / 72.0).sin_cos();
        let at = |(s, c): (f64, f64)| (o.east_m + o.radius_m * s, o.north_m + o.radius_m * c);
        (0..=72).map(p).map(at).collect()
    };
    let discs = obstacles
        .iter()
        .map(|o| Polygon::new(ring(o), OBSTACLE.filled()));
    chart.draw_series(discs).map_err(pe)?;
    let edge = RGBColor(95, 95, 95).stroke_width(2);
    let edges = obstacles.iter().map(|o| PathElement::new(ring(o), edge));
    chart.draw_series(edges).map_err(pe)?;
    let dashes = DashedLineSeries::new(planned.iter().copied(), 10, 6, PLANNED.stroke_width(2));
    chart.draw_series(dashes).map_err(pe)?;
    for (k, pts) in tracks.iter().enumerate() {
        let line = LineSeries::new(pts.iter().copied(), colour(k).stroke_width(2));
        chart.draw_series(line).map_err(pe)?;
    }
    // Final positions, above every track.
    let dot = |p: (f64, f64), c: RGBColor, r: i32| {
        EmptyElement::at(p) + Circle::new((0, 0), r, c.filled()) + Circle::new((0, 0), r, BLACK)
    };
    let finals = tracks
        .iter()
        .enumerate()
        .filter_map(|(k, t)| Some(dot(*t.last()?, colour(k), 6)));
    chart.draw_series(finals).map_err(pe)?;
    let marks = jammers.iter().map(|&(e, n, p)| {
        let power = if p.is_finite() {
            format!("{p:.0} dBm")
        } else {
            "? dBm".into()
        };
        let label = Text::new(power, (10, -14), text_style(16, HPos::Left));
        EmptyElement::at((e, n)) + TriangleMarker::new((0, 0), 9, RED.filled()) + label
    });
    chart.draw_series(marks).map_err(pe)?;
    let start_mark = start.map(|p| dot(p, GREEN, 8));
    chart.draw_series(start_mark).map_err(pe)?;
    let pts = star((0, 0), 13.0);
    let outline = PathElement::new([pts.as_slice(), &pts[..1]].concat(), RGBColor(120, 90, 0));
    let star_mark = |p| EmptyElement::at(p) + Polygon::new(pts.clone(), GOLD.filled()) + outline;
    chart.draw_series(target.map(star_mark)).map_err(pe)?;

    let entries = [
        (!obstacles.is_empty()).then_some((Key::Disc, "obstacle".into())),
        (!jammers.is_empty()).then_some((Key::Triangle, "interferer (power)".into())),
        Some((Key::Dot(GREEN), "start".into())),
        Some((Key::Star, "target".into())),
        (planned.len() > 1).then_some((Key::Dashed(PLANNED), "planned path".into())),
    ];
    let uav = |(k, t): (usize, &PlotTrack)| (Key::Line(colour(k)), format!("UAV {}", t.id));
    let uavs = fig.tracks.iter().enumerate().map(uav);
    let mut legend: Vec<(Key, String)> = entries.into_iter().flatten().chain(uavs).collect();
    if tracks.iter().any(|t| !t.is_empty()) {
        legend.push((Key::Dot(RGBColor(60, 60, 60)), "final position".into()));
    }
    draw_legend(&legend_area, 30, &legend)?;
    save(&root, path)
}

/// Applies the common grid, tick and font style to a mesh.
fn style_mesh<'m, 'a, 'b, 'p>(
    mesh: &'m mut Mesh<'a, 'b, 'p>,
    font: u32,
) -> &'m mut Mesh<'a, 'b, 'p> {
    mesh.x_label_formatter(&tick)
        .y_label_formatter(&tick)
        .max_light_lines(1);
    mesh.label_style((FONT, font))
        .axis_desc_style((FONT, font + 2));
    mesh.light_line_style(RGBColor(245, 245, 245))
        .bold_line_style(RGBColor(225, 225, 225))
}

/// Draws one panel per designed link to a PNG of 1400 x (250 per link + 100) at `path`.
pub fn draw_links(fig: &LinksFigure, path: &Path) -> Result<()> {
    ensure_font()?;
    let n = fig.links.len();
    let height = u32::try_from(250 * n.max(1) + 100).map_err(|_| anyhow!("too many links"))?;
    let (root, body) = canvas(path, height, fig.title)?;
    if n == 0 {
        let (w, h) = body.dim_in_pixel();
        let at = (w as i32 / 2, h as i32 / 2);
        let note = Text::new("no designed links", at, text_style(20, HPos::Center));
        body.draw(&note).map_err(pe)?;
        return save(&root, path);
    }
    // Shared time axis over every finite t.
    let (t0, t1) = span(fig.links.iter().flat_map(|l| l.t_s.iter().copied())).unwrap_or((0.0, 0.0));
    let (t0, t1) = if t1 > t0 {
        (t0, t1)
    } else {
        widen((t0, t1), 1.0)
    };

    for (k, (link, panel)) in fig.links.iter().zip(body.split_evenly((n, 1))).enumerate() {
        let (plot_area, legend_area) = panel.split_horizontally(WIDTH - LEGEND_W);
        // (t, length, range) with t finite; length or range may still be NaN.
        let zipped = link.t_s.iter().zip(&link.length_m).zip(&link.range_m);
        let samples: Vec<(f64, f64, f64)> = zipped
            .map(|((&t, &l), &r)| (t, l, r))
            .filter(|s| s.0.is_finite())
            .collect();
        let max_len = span(samples.iter().map(|s| s.1)).map_or(0.0, |s| s.1.max(0.0));
        let max_range = span(samples.iter().map(|s| s.2)).map_or(0.0, |s| s.1);
        // Clip the axis at 3x the longest length, so a huge range leaves lengths readable.
        let cap = if max_len > 0.0 { 3.0 * max_len } else { 200.0 };
        let top = (1.1 * max_len.max(max_range)).min(cap).max(1.0);
        if !(top.is_finite() && (t1 - t0).is_finite()) {
            return Err(anyhow!(
                "link {}-{}: values too large to plot",
                link.a,
                link.b
            ));
        }
        let last = k + 1 == n;

        let mut chart = ChartBuilder::on(&plot_area)
            .caption(format!("link {}-{}", link.a, link.b), (FONT, 18))
            .margin(8)
            .x_label_area_size(if last { 45 } else { 28 })
            .y_label_area_size(75)
            .build_cartesian_2d(t0..t1, 0.0..top)
            .map_err(pe)?;
        let mut mesh = chart.configure_mesh();
        mesh.y_desc("m").x_labels(15).y_labels(5);
        if last {
            mesh.x_desc("time (s)");
        }
        style_mesh(&mut mesh, 15).draw().map_err(pe)?;

        // Shade each sample interval with length > range at either end (NaN compares false).
        let bad = |s: &(f64, f64, f64)| s.1 > s.2;
        let shades = samples.windows(2).filter(|w| bad(&w[0]) || bad(&w[1]));
        let shades = shades.map(|w| Rectangle::new([(w[0].0, 0.0), (w[1].0, top)], SHADE.filled()));
        chart.draw_series(shades).map_err(pe)?;
        let clamped =
            |i: usize| finite_pts(samples.iter().map(|s| (s.0, [s.1, s.2][i].clamp(0.0, top))));
        let lengths = LineSeries::new(clamped(0), colour(k).stroke_width(2));
        chart.draw_series(lengths).map_err(pe)?;
        let ranges = DashedLineSeries::new(clamped(1), 8, 5, BLACK.stroke_width(2));
        chart.draw_series(ranges).map_err(pe)?;

        let clipped = samples.iter().any(|s| s.2 > top);
        let clip = if clipped { " (clipped)" } else { "" };
        let legend = [
            (
                Key::Line(colour(k)),
                format!("length d({},{})", link.a, link.b),
            ),
            (Key::Dashed(BLACK), format!("usable range{clip}")),
            (Key::Shade, "not usable (d > range)".into()),
        ];
        draw_legend(&legend_area, 45, &legend)?;
    }
    save(&root, path)
}

/// Registers the embedded font for other figure modules (see [`ensure_font`]).
pub(crate) fn register_embedded_font() -> Result<()> {
    ensure_font()
}

/// The colour of series `k` in every figure (UAV k in slot order).
pub(crate) fn series_colour(k: usize) -> RGBColor {
    colour(k)
}

/// The figures' tick label format (see [`tick`]).
pub(crate) fn tick_label(v: &f64) -> String {
    tick(v)
}
