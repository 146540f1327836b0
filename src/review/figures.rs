//! Figures: what a figure drew, styles, geometry helpers and the figure kinds.

use super::*;

/// What a figure drew, written into its SVG as comments: `<!-- series: N -->`, one
/// `<!-- series-item: ... -->` per series and `<!-- axes: ... -->` per chart.
#[derive(Default, Debug, Clone)]
pub(super) struct Notes {
    pub(super) items: Vec<String>,
    pub(super) axes: Vec<String>,
}

impl Notes {
    pub(super) fn series(&mut self, s: impl Into<String>) {
        self.items.push(s.into());
    }
    pub(super) fn axes(&mut self, name: &str, x: (f64, f64), y: (f64, f64)) {
        self.axes.push(format!(
            "{name} x={:.3}..{:.3} y={:.3}..{:.3}",
            x.0, x.1, y.0, y.1
        ));
    }
    pub(super) fn comments(&self, stem: &str) -> String {
        let clean = |s: &str| s.replace("--", "-");
        let mut c = format!(
            "<!-- cmufc review figure: {stem} -->\n<!-- series: {} -->\n",
            self.items.len()
        );
        for i in &self.items {
            let _ = writeln!(c, "<!-- series-item: {} -->", clean(i));
        }
        for a in &self.axes {
            let _ = writeln!(c, "<!-- axes: {} -->", clean(a));
        }
        c
    }
}

pub(super) fn pe<E: std::fmt::Display>(e: E) -> anyhow::Error {
    anyhow!("plotting failed: {e}")
}

pub(super) type Mesh<'a, 'b, DB> = MeshStyle<'a, 'b, RangedCoordf64, RangedCoordf64, DB>;

pub(super) fn style_mesh<'m, 'a, 'b, DB: DrawingBackend>(
    mesh: &'m mut Mesh<'a, 'b, DB>,
    font: u32,
) -> &'m mut Mesh<'a, 'b, DB> {
    mesh.x_label_formatter(&tick_label)
        .y_label_formatter(&tick_label)
        .max_light_lines(1);
    mesh.label_style((FONT, font))
        .axis_desc_style((FONT, font + 2));
    mesh.light_line_style(RGBColor(245, 245, 245))
        .bold_line_style(RGBColor(225, 225, 225))
}

pub(super) fn text_style(size: u32, h: HPos) -> TextStyle<'static> {
    TextStyle::from((FONT, size).into_font()).pos(Pos::new(h, VPos::Center))
}

/// Legend swatches.
pub(super) enum Key {
    Line(RGBColor),
    Thin(RGBColor),
    Dashed(RGBColor),
    Dot(RGBColor),
    Ring(RGBColor),
    Star,
    Triangle,
    /// A triangle in a vehicle's colour: a source it located.
    Located(RGBColor),
    Disc,
    Band(RGBColor),
}

pub(super) fn draw_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    top: i32,
    entries: &[(Key, String)],
) -> Result<()> {
    for (i, (key, label)) in entries.iter().enumerate() {
        let (y, x0, x1, xc) = (top + 26 * i as i32, 12, 42, 27);
        let line = vec![(x0, y), (x1, y)];
        match key {
            Key::Line(c) => area.draw(&PathElement::new(line, c.stroke_width(3))),
            Key::Thin(c) => area.draw(&PathElement::new(line, c.stroke_width(1))),
            Key::Dashed(c) => area.draw(&DashedPathElement::new(line, 7, 4, c.stroke_width(2))),
            Key::Dot(c) => area.draw(&Circle::new((xc, y), 7, c.filled())),
            Key::Ring(c) => area.draw(&Circle::new((xc, y), 9, c.stroke_width(1))),
            Key::Star => area.draw(&Polygon::new(star((xc, y), 10.0), GOLD.filled())),
            Key::Triangle => area.draw(&TriangleMarker::new((xc, y), 8, RED.filled())),
            Key::Located(c) => area.draw(&TriangleMarker::new((xc, y), 9, c.stroke_width(2))),
            Key::Disc => area.draw(&Circle::new((xc, y), 9, OBSTACLE.filled())),
            Key::Band(c) => area.draw(&Rectangle::new([(x0, y - 8), (x1, y + 8)], c.filled())),
        }
        .map_err(pe)?;
        let text = Text::new(label.as_str(), (x1 + 10, y), text_style(16, HPos::Left));
        area.draw(&text).map_err(pe)?;
    }
    Ok(())
}

/// `c` at opacity `a` over white, opaque.
pub(super) fn light(c: RGBColor, a: f64) -> RGBColor {
    let m = |v: u8| (a * f64::from(v) + (1.0 - a) * 255.0).round() as u8;
    RGBColor(m(c.0), m(c.1), m(c.2))
}

pub(super) fn star(c: (i32, i32), r: f64) -> Vec<(i32, i32)> {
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

pub(super) fn span(values: impl IntoIterator<Item = f64>) -> Option<(f64, f64)> {
    let merge =
        |acc: Option<(f64, f64)>, v: f64| Some(acc.map_or((v, v), |(l, h)| (v.min(l), v.max(h))));
    values
        .into_iter()
        .filter(|v| v.is_finite())
        .fold(None, merge)
}

pub(super) fn widen((lo, hi): (f64, f64), min_width: f64) -> (f64, f64) {
    let (c, h) = (0.5 * (lo + hi), 0.5 * (hi - lo).max(min_width));
    (c - h, c + h)
}

/// Every `k`-th index of `0..n` (and the last) so that at most [`MAX_POINTS`] remain.
pub(super) fn thin(n: usize) -> impl Iterator<Item = usize> {
    let k = n.div_ceil(MAX_POINTS).max(1);
    (0..n).filter(move |&i| i % k == 0 || i + 1 == n)
}

/// A point in chart coordinates.
pub(super) type Pt = (f64, f64);

/// The part of segment a-b inside the box, with whether it was cut at a and at b
/// (Liang-Barsky).
pub(super) fn clip_segment(a: Pt, b: Pt, bx: (f64, f64, f64, f64)) -> Option<(Pt, Pt, bool, bool)> {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (p, q) in [
        (-dx, a.0 - bx.0),
        (dx, bx.1 - a.0),
        (-dy, a.1 - bx.2),
        (dy, bx.3 - a.1),
    ] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let t = q / p;
            if p < 0.0 {
                t0 = t0.max(t);
            } else {
                t1 = t1.min(t);
            }
        }
    }
    (t0 <= t1).then(|| {
        let at = |t: f64| (a.0 + t * dx, a.1 + t * dy);
        (at(t0), at(t1), t0 > 0.0, t1 < 1.0)
    })
}

/// The pieces of a polyline inside the box `(x0, x1, y0, y1)`.
pub(crate) fn clip_polyline(pts: &[(f64, f64)], bx: (f64, f64, f64, f64)) -> Vec<Vec<(f64, f64)>> {
    let mut out = Vec::new();
    let mut cur: Vec<(f64, f64)> = Vec::new();
    for w in pts.windows(2) {
        match clip_segment(w[0], w[1], bx) {
            Some((p, q, cut_a, cut_b)) => {
                if cut_a || cur.is_empty() {
                    if cur.len() > 1 {
                        out.push(std::mem::take(&mut cur));
                    }
                    cur = vec![p];
                }
                cur.push(q);
                if cut_b {
                    out.push(std::mem::take(&mut cur));
                }
            }
            None => {
                if cur.len() > 1 {
                    out.push(std::mem::take(&mut cur));
                }
                cur.clear();
            }
        }
    }
    if cur.len() > 1 {
        out.push(cur);
    }
    out
}

/// A circle as a closed polyline in chart coordinates (x = east, y = north).
pub(super) fn ring(c: (f64, f64), r: f64, segments: u32) -> Vec<(f64, f64)> {
    (0..=segments)
        .map(|k| {
            let (s, co) = (k as f64 * std::f64::consts::TAU / segments as f64).sin_cos();
            (c.0 + r * s, c.1 + r * co)
        })
        .collect()
}

/// The (east, north) extent the map must show: trajectories, obstacles (whole discs),
/// interferers, start, target and the route, before the equal-aspect widening.
pub(crate) fn map_extent(
    m: &Mission,
    route: &[Ne],
    tracks: &[Vec<(f64, f64)>],
) -> ((f64, f64), (f64, f64)) {
    let mut pts: Vec<(f64, f64)> = vec![(m.start.y, m.start.x), (m.target.y, m.target.x)];
    pts.extend(route.iter().map(|p| (p.y, p.x)));
    pts.extend(tracks.iter().flatten().copied());
    pts.extend(m.interferers.iter().map(|i| (i.pos.y, i.pos.x)));
    for o in &m.obstacles {
        let (e, n, r) = (o.center.y, o.center.x, o.radius);
        pts.extend([(e - r, n - r), (e + r, n + r)]);
    }
    (
        widen(span(pts.iter().map(|p| p.0)).unwrap_or((-50.0, 50.0)), 10.0),
        widen(span(pts.iter().map(|p| p.1)).unwrap_or((-50.0, 50.0)), 10.0),
    )
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Fig {
    Map,
    Links,
    Range,
    Timeline,
}

impl Fig {
    pub(super) const ALL: [Fig; 4] = [Fig::Map, Fig::Links, Fig::Range, Fig::Timeline];
    pub(super) fn stem(self) -> &'static str {
        match self {
            Fig::Map => "map",
            Fig::Links => "links",
            Fig::Range => "rc",
            Fig::Timeline => "timeline",
        }
    }
    pub(super) fn what(self) -> &'static str {
        match self {
            Fig::Map => "map",
            Fig::Links => "link ranges",
            Fig::Range => "R_c",
            Fig::Timeline => "scale, speed and lambda_2",
        }
    }
    pub(super) fn size(self, rv: &Review) -> (u32, u32) {
        match self {
            Fig::Map => (WIDTH, 900),
            Fig::Links => (WIDTH, 230 * rv.links.len().max(1) as u32 + 100),
            Fig::Range => (WIDTH, 650),
            Fig::Timeline => (WIDTH, 1000),
        }
    }
}

pub(super) fn title(rv: &Review) -> String {
    format!(
        "{} - {} review, {} UAVs",
        rv.name,
        rv.mission.controller.name().to_uppercase(),
        rv.vehicles.len()
    )
}

/// White canvas with a title; returns the area below it.
pub(super) fn canvas<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
) -> Result<DrawingArea<DB, Shift>> {
    root.fill(&WHITE).map_err(pe)?;
    root.margin(6, 0, 0, 0)
        .titled(title, (FONT, 26))
        .map_err(pe)
}

pub(super) fn draw<DB: DrawingBackend>(
    rv: &Review,
    fig: Fig,
    root: &DrawingArea<DB, Shift>,
    notes: &mut Notes,
) -> Result<()> {
    match fig {
        Fig::Map => draw_map(rv, root, notes),
        Fig::Links => draw_links(rv, root, notes),
        Fig::Range => draw_range(rv, root, notes),
        Fig::Timeline => draw_timeline(rv, root, notes),
    }
}

pub(super) fn circle_labels(rv: &Review) -> [String; 3] {
    let t = |k: usize| rv.grid.t[rv.circle_steps[k]];
    [
        format!("start, {:.1} s", t(0)),
        format!("min R_c, {:.1} s", t(1)),
        format!("end, {:.1} s", t(2)),
    ]
}
