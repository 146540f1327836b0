//! The mission geofence: where the companion may send its vehicle, whatever its inputs say.
//!
//! Horizontally the fence is either the **route corridor** (default): every point within
//! `R_f + margin_m` of the leader's planned route (the polyline start → target of
//! [`crate::law::LawContext::route`], the straight segment when the route is straight),
//! where R_f is the formation's extent at scale 1 (the largest slot offset from the
//! centre, [`crate::formation::Formation::radius`]); or an explicit **polygon** of
//! `[north, east]` vertices, metres, in the shared local NED frame. Vertically it is a
//! **ceiling**, metres above the origin (the mission altitude H plus `ceiling_margin_m`,
//! or `ceiling_m`). There is no floor: take-off and landing cross any floor, and the
//! ground is the FC's business (docs/security.md).
//!
//! [`Fence::limit`] bounds a commanded velocity (local NED, m/s) so that the vehicle's
//! *stopping point* stays inside: the point it reaches if it holds the command for the
//! reaction time `t_r` and then brakes at `a_b` in a straight line,
//! `p + v T(|v|)` with the look-ahead `T(s) = s / (2 a_b) + t_r`, seconds. Of the velocities
//! whose stopping point is inside, it takes the better of two: the command scaled down
//! along its own direction, or the command with its outward component (normal to the
//! nearest fence edge) removed and then scaled; so a vehicle at the edge still slides
//! along it. Outside the fence (a breach), only velocity back toward the fence is kept,
//! at most `return_mps`. Pure: no clock, no IO; NaN inputs give a zero command.

use crate::geo::Ne;
use serde::{Deserialize, Serialize};

/// Distance kept between the stopping point and the fence edge, metres: a vehicle pushed
/// to the edge stops this far inside, so that the quantisation of its reported position
/// (1e-7 degree, about 1 cm) and small tracking errors do not put it outside.
pub const EDGE_EPS_M: f64 = 0.5;

/// A vehicle is in breach beyond this distance outside the fence (or above its ceiling),
/// metres: closer to the edge its command is still held to the way back in, but it is not
/// counted or announced (position noise on the edge is not an alarm).
pub const BREACH_TOLERANCE_M: f64 = 0.5;

/// Smallest ceiling above the mission altitude H, metres: the climb to H must fit under it.
pub const MIN_CEILING_ABOVE_H_M: f64 = 5.0;

/// Most vertices of an explicit polygon.
pub const MAX_VERTICES: usize = 256;

/// `[fence]`: the mission geofence (docs/config.md). Every key optional.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FenceConfig {
    /// The fence is enforced. Default true.
    pub enabled: bool,
    /// Corridor: width beyond the formation's extent at scale 1 on each side of the route,
    /// and beyond its ends, metres. Default 150. Range [0, 10000].
    pub margin_m: f64,
    /// Ceiling above the mission altitude H, metres. Default 30. Range [5, 1000].
    pub ceiling_margin_m: f64,
    /// An explicit fence instead of the corridor: `[north, east]` vertices of a simple
    /// polygon in the shared local NED frame, metres (3 to 256; the start and the target
    /// must lie inside). Default: none, the corridor.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub polygon: Vec<[f64; 2]>,
    /// An explicit ceiling, metres above the origin, instead of H + `ceiling_margin_m`;
    /// at least H + 5.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ceiling_m: Option<f64>,
    /// Braking deceleration assumed in the look-ahead a_b, m/s^2: at most what the FC
    /// brakes with (docs/security.md). Default 2.5. Range [0.1, 50].
    pub brake_mps2: f64,
    /// Reaction time in the look-ahead t_r (setpoint period, FC response), s. Default 0.5.
    /// Range [0, 10].
    pub reaction_s: f64,
    /// Largest speed toward the fence while outside it, m/s. Default 2. Range (0, 30].
    pub return_mps: f64,
    /// A breach is announced (STATUSTEXT) at most this often while it lasts, and so is a
    /// command the fence cut, s. Default 10. Range [1, 600].
    pub alarm_every_s: f64,
}

impl Default for FenceConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            margin_m: 150.0,
            ceiling_margin_m: 30.0,
            polygon: Vec::new(),
            ceiling_m: None,
            brake_mps2: 2.5,
            reaction_s: 0.5,
            return_mps: 2.0,
            alarm_every_s: 10.0,
        }
    }
}

impl FenceConfig {
    /// No fence: what a log written before the fence existed flew with.
    pub fn absent() -> Self {
        Self {
            enabled: false,
            ..Self::default()
        }
    }

    /// All defaults (the table is then left out when a config is written).
    pub fn is_default(&self) -> bool {
        *self == Self::default()
    }
}

/// A fence configuration that cannot be built: the key and the reason.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("fence.{key}: {reason}")]
pub struct FenceError {
    /// The key under `[fence]`.
    pub key: &'static str,
    /// What is wrong.
    pub reason: String,
}

fn err(key: &'static str, reason: impl Into<String>) -> FenceError {
    FenceError {
        key,
        reason: reason.into(),
    }
}

/// The horizontal part of a fence.
#[derive(Debug, Clone, PartialEq)]
pub enum Area {
    /// Every point within `half_width_m` of the polyline `route`.
    Corridor {
        /// The route, local NED, metres (at least one point).
        route: Vec<Ne>,
        /// R_f + margin, metres.
        half_width_m: f64,
    },
    /// The inside of a simple polygon, local NED, metres.
    Polygon {
        /// Vertices in order (closed implicitly).
        vertices: Vec<Ne>,
    },
}

/// What the mission contributes to a derived fence.
#[derive(Debug, Clone, Copy)]
pub struct MissionShape<'a> {
    /// The leader's route, local NED, metres.
    pub route: &'a [Ne],
    /// The formation's extent at scale 1 (largest slot offset from the centre), metres.
    pub extent_m: f64,
    /// The mission altitude H above the origin, metres.
    pub altitude_m: f64,
}

/// Whether a vehicle is outside the fence, and by how much.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Breach {
    /// Horizontal distance outside the area, metres (0: inside horizontally).
    pub outside_m: f64,
    /// Height above the ceiling, metres (0: below it).
    pub above_m: f64,
}

/// A command after [`Fence::limit`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limited {
    /// The velocity to send, local NED, m/s.
    pub v: [f64; 3],
    /// |v_in - v|, m/s: how much the fence took away (0: unchanged).
    pub cut_mps: f64,
    /// The vehicle is outside the fence by more than [`BREACH_TOLERANCE_M`] (by its own
    /// position), or its state is not finite.
    pub breach: Option<Breach>,
}

/// A built fence. See the module documentation.
#[derive(Debug, Clone, PartialEq)]
pub struct Fence {
    /// Horizontal area.
    pub area: Area,
    /// Ceiling, metres above the origin.
    pub ceiling_m: f64,
    /// The look-ahead's a_b and t_r: `[fence]`'s, or the vehicle's own envelope where that
    /// is more conservative ([`Fence::assume`]).
    brake: f64,
    reaction: f64,
    configured: (f64, f64),
    return_mps: f64,
}

fn finite(p: Ne) -> bool {
    p.x.is_finite() && p.y.is_finite()
}

/// Nearest point to `p` on the segment a-b.
fn nearest_on_segment(p: Ne, a: Ne, b: Ne) -> Ne {
    let d = b - a;
    let l2 = d.norm_squared();
    if l2 <= 1e-18 {
        return a;
    }
    let t = ((p - a).dot(&d) / l2).clamp(0.0, 1.0);
    a + t * d
}

/// 2-D cross product.
fn cross(a: Ne, b: Ne) -> f64 {
    a.x * b.y - a.y * b.x
}

/// Whether segments a-b and c-d intersect (touching counts).
fn segments_cross(a: Ne, b: Ne, c: Ne, d: Ne) -> bool {
    let d1 = cross(b - a, c - a);
    let d2 = cross(b - a, d - a);
    let d3 = cross(d - c, a - c);
    let d4 = cross(d - c, b - c);
    if ((d1 > 0.0 && d2 < 0.0) || (d1 < 0.0 && d2 > 0.0))
        && ((d3 > 0.0 && d4 < 0.0) || (d3 < 0.0 && d4 > 0.0))
    {
        return true;
    }
    let on = |p: Ne, q: Ne, r: Ne, c: f64| {
        c == 0.0
            && r.x >= p.x.min(q.x)
            && r.x <= p.x.max(q.x)
            && r.y >= p.y.min(q.y)
            && r.y <= p.y.max(q.y)
    };
    on(a, b, c, d1) || on(a, b, d, d2) || on(c, d, a, d3) || on(c, d, b, d4)
}

/// The interval of t >= 0 where p + t u (u a unit vector) is within `r` of the point `c`.
fn ray_disc(p: Ne, u: Ne, c: Ne, r: f64) -> Option<(f64, f64)> {
    let m = p - c;
    let b = m.dot(&u);
    let disc = b * b - (m.norm_squared() - r * r);
    if disc < 0.0 {
        return None;
    }
    let s = disc.sqrt();
    let (t0, t1) = (-b - s, -b + s);
    (t1 >= 0.0).then_some((t0.max(0.0), t1))
}

/// The interval of t >= 0 where p + t u is within `r` of the segment a-b, along its
/// rectangle part (the discs at the ends are [`ray_disc`]).
fn ray_slab(p: Ne, u: Ne, a: Ne, b: Ne, r: f64) -> Option<(f64, f64)> {
    let d = b - a;
    let l = d.norm();
    if l <= 1e-9 {
        return None;
    }
    let f = d / l;
    let n = Ne::new(-f.y, f.x);
    let (mut lo, mut hi) = (0.0_f64, f64::INFINITY);
    // Along the segment: 0 <= (x - a).f <= l; across: |(x - a).n| <= r.
    for (axis, min, max) in [(f, 0.0, l), (n, -r, r)] {
        let x0 = (p - a).dot(&axis);
        let du = u.dot(&axis);
        if du.abs() < 1e-12 {
            if x0 < min || x0 > max {
                return None;
            }
        } else {
            let (t0, t1) = ((min - x0) / du, (max - x0) / du);
            lo = lo.max(t0.min(t1));
            hi = hi.min(t0.max(t1));
        }
    }
    (lo <= hi).then_some((lo, hi))
}

/// The largest s >= 0 with s T(s) = s^2 / (2 a) + s t_r <= d: the fastest speed whose
/// stopping distance is `d`, m/s.
fn speed_for_distance(d: f64, brake: f64, reaction: f64) -> f64 {
    if d.is_nan() || d <= 0.0 {
        return 0.0;
    }
    brake * (-reaction + (reaction * reaction + 2.0 * d / brake).sqrt())
}

impl Fence {
    /// The fence `cfg` describes for a mission; None when `cfg.enabled` is false.
    pub fn new(cfg: &FenceConfig, m: MissionShape<'_>) -> Result<Option<Self>, FenceError> {
        if !cfg.enabled {
            return Ok(None);
        }
        for (key, v, lo, hi) in [
            ("margin_m", cfg.margin_m, 0.0, 10_000.0),
            ("ceiling_margin_m", cfg.ceiling_margin_m, 5.0, 1000.0),
            ("brake_mps2", cfg.brake_mps2, 0.1, 50.0),
            ("reaction_s", cfg.reaction_s, 0.0, 10.0),
            ("alarm_every_s", cfg.alarm_every_s, 1.0, 600.0),
        ] {
            if !(v.is_finite() && v >= lo && v <= hi) {
                return Err(err(
                    key,
                    format!("{v} is outside the valid range [{lo}, {hi}]"),
                ));
            }
        }
        if !(cfg.return_mps.is_finite() && cfg.return_mps > 0.0 && cfg.return_mps <= 30.0) {
            return Err(err(
                "return_mps",
                format!("{} is outside the valid range (0, 30]", cfg.return_mps),
            ));
        }
        let ceiling_m = cfg.ceiling_m.unwrap_or(m.altitude_m + cfg.ceiling_margin_m);
        if !(ceiling_m.is_finite() && ceiling_m >= m.altitude_m + MIN_CEILING_ABOVE_H_M) {
            return Err(err(
                if cfg.ceiling_m.is_some() {
                    "ceiling_m"
                } else {
                    "ceiling_margin_m"
                },
                format!(
                    "the ceiling {ceiling_m} m must be at least {MIN_CEILING_ABOVE_H_M} m above \
                     mission.altitude_m = {} m",
                    m.altitude_m
                ),
            ));
        }
        let area = if cfg.polygon.is_empty() {
            if m.route.is_empty() || !m.route.iter().all(|&p| finite(p)) {
                return Err(err("margin_m", "the mission has no finite route"));
            }
            if !(m.extent_m.is_finite() && m.extent_m >= 0.0) {
                return Err(err("margin_m", "the formation has no finite extent"));
            }
            Area::Corridor {
                route: m.route.to_vec(),
                half_width_m: m.extent_m + cfg.margin_m,
            }
        } else {
            let v: Vec<Ne> = cfg.polygon.iter().map(|p| Ne::new(p[0], p[1])).collect();
            Self::check_polygon(&v)?;
            Area::Polygon { vertices: v }
        };
        let fence = Self {
            area,
            ceiling_m,
            brake: cfg.brake_mps2,
            reaction: cfg.reaction_s,
            configured: (cfg.brake_mps2, cfg.reaction_s),
            return_mps: cfg.return_mps,
        };
        if let (Area::Polygon { .. }, Some(&first), Some(&last)) =
            (&fence.area, m.route.first(), m.route.last())
        {
            for (what, p) in [("start", first), ("target", last)] {
                if !fence.contains(p) {
                    return Err(err(
                        "polygon",
                        format!(
                            "the mission {what} (N {:.1}, E {:.1}) is not inside the polygon",
                            p.x, p.y
                        ),
                    ));
                }
            }
        }
        Ok(Some(fence))
    }

    fn check_polygon(v: &[Ne]) -> Result<(), FenceError> {
        if v.len() < 3 || v.len() > MAX_VERTICES {
            return Err(err(
                "polygon",
                format!("{} vertices; a polygon needs 3 to {MAX_VERTICES}", v.len()),
            ));
        }
        if let Some(i) = v.iter().position(|p| !(finite(*p) && p.norm() < 1e6)) {
            return Err(err(
                "polygon",
                format!("vertex {i} is not finite or not within 1000 km of the origin"),
            ));
        }
        let n = v.len();
        for i in 0..n {
            for j in i + 1..n {
                // Neighbouring edges share a vertex; the first and the last too.
                if j == i + 1 || (i == 0 && j == n - 1) {
                    continue;
                }
                if segments_cross(v[i], v[(i + 1) % n], v[j], v[(j + 1) % n]) {
                    return Err(err(
                        "polygon",
                        format!("edges {i} and {j} cross: the polygon must be simple"),
                    ));
                }
            }
        }
        let area2: f64 = (0..n).map(|i| cross(v[i], v[(i + 1) % n])).sum();
        if area2.abs() < 1.0 {
            return Err(err("polygon", "the polygon has no area"));
        }
        Ok(())
    }

    /// Edges of the polygon, or segments of the corridor's route (a one-point route is
    /// one degenerate segment).
    fn segments(&self) -> impl Iterator<Item = (Ne, Ne)> + '_ {
        let (pts, closed): (&[Ne], bool) = match &self.area {
            Area::Corridor { route, .. } => (route, false),
            Area::Polygon { vertices } => (vertices, true),
        };
        let n = pts.len();
        let count = if closed {
            n
        } else {
            n.saturating_sub(1).max(1)
        };
        (0..count).map(move |i| {
            if closed {
                (pts[i], pts[(i + 1) % n])
            } else {
                (pts[i], pts[(i + 1).min(n - 1)])
            }
        })
    }

    /// The nearest point of the route (corridor) or of the polygon's boundary to `p`.
    fn nearest(&self, p: Ne) -> Ne {
        let mut best = (f64::INFINITY, p);
        for (a, b) in self.segments() {
            let c = nearest_on_segment(p, a, b);
            let d = (p - c).norm_squared();
            if d < best.0 {
                best = (d, c);
            }
        }
        best.1
    }

    /// Even-odd point-in-polygon.
    fn in_polygon(v: &[Ne], p: Ne) -> bool {
        let n = v.len();
        let mut inside = false;
        for i in 0..n {
            let (a, b) = (v[i], v[(i + 1) % n]);
            if (a.y > p.y) != (b.y > p.y) {
                let x = a.x + (p.y - a.y) * (b.x - a.x) / (b.y - a.y);
                if p.x < x {
                    inside = !inside;
                }
            }
        }
        inside
    }

    /// Signed horizontal distance of `p` (local NED, m) to the fence edge, metres:
    /// positive inside, negative outside, -inf for a non-finite point.
    pub fn signed_distance(&self, p: Ne) -> f64 {
        if !finite(p) {
            return f64::NEG_INFINITY;
        }
        let c = self.nearest(p);
        let d = (p - c).norm();
        match &self.area {
            Area::Corridor { half_width_m, .. } => half_width_m - d,
            Area::Polygon { vertices } => {
                if Self::in_polygon(vertices, p) {
                    d
                } else {
                    -d
                }
            }
        }
    }

    /// Whether `p` (local NED, m) is inside the area (the edge included).
    pub fn contains(&self, p: Ne) -> bool {
        self.signed_distance(p) >= 0.0
    }

    /// How far the vehicle at `p` (inside) can fly along the unit vector `u` before it
    /// leaves the area, metres (0 when `p` is outside).
    pub fn exit_distance(&self, p: Ne, u: Ne) -> f64 {
        if !(finite(p) && finite(u) && self.contains(p)) {
            return 0.0;
        }
        match &self.area {
            Area::Corridor {
                route,
                half_width_m,
            } => {
                // The corridor is a union of capsules; the ray is inside each on one interval.
                let r = *half_width_m;
                let mut iv: Vec<(f64, f64)> = Vec::new();
                for &c in route {
                    iv.extend(ray_disc(p, u, c, r));
                }
                for w in route.windows(2) {
                    iv.extend(ray_slab(p, u, w[0], w[1], r));
                }
                // The union's component that contains t = 0.
                iv.sort_by(|a, b| a.0.total_cmp(&b.0));
                let mut end = 0.0_f64;
                for (a, b) in iv {
                    if a <= end + 1e-9 {
                        end = end.max(b);
                    } else {
                        break;
                    }
                }
                end
            }
            Area::Polygon { vertices } => {
                let n = vertices.len();
                // Counter-clockwise (in north-east coordinates) when positive: the inside
                // is left of each edge.
                let orient = (0..n)
                    .map(|i| cross(vertices[i], vertices[(i + 1) % n]))
                    .sum::<f64>()
                    .signum();
                let mut t_min = f64::INFINITY;
                for i in 0..n {
                    let (a, b) = (vertices[i], vertices[(i + 1) % n]);
                    let e = b - a;
                    let den = cross(u, e);
                    // Only edges the ray leaves through: a vehicle on an edge may still
                    // fly inward.
                    if den.abs() < 1e-12 || cross(e, u) * orient >= 0.0 {
                        continue;
                    }
                    let t = cross(a - p, e) / den;
                    let s = cross(a - p, u) / den;
                    if t >= 0.0 && (0.0..=1.0).contains(&s) {
                        t_min = t_min.min(t);
                    }
                }
                if t_min.is_finite() { t_min } else { 0.0 }
            }
        }
    }

    /// The look-ahead T(s) = s / (2 a_b) + t_r for speed `s` (m/s), seconds.
    pub fn lookahead_s(&self, speed: f64) -> f64 {
        speed.abs() / (2.0 * self.brake) + self.reaction
    }

    /// Takes the vehicle's own braking envelope (deceleration m/s^2, response lag s, as
    /// the safety layer assumes it: `crate::braking`) into the look-ahead, where it is more
    /// conservative than `[fence]`'s: a vehicle that stops longer than the fence assumes
    /// would stop outside it (PX4's slow tail, ArduCopter's jerk limit).
    pub fn assume(&mut self, brake: f64, lag_s: f64) {
        let (b, r) = self.configured;
        self.brake = if brake.is_finite() && brake > 0.0 {
            b.min(brake)
        } else {
            b
        };
        self.reaction = if lag_s.is_finite() { r.max(lag_s) } else { r };
    }

    /// Where a vehicle at `p` flying `v` (horizontal, m/s) would stop, local NED, metres.
    pub fn stopping_point(&self, p: Ne, v: Ne) -> Ne {
        p + v * self.lookahead_s(v.norm())
    }

    /// `v` scaled down along its own direction until the stopping point from `p` is
    /// inside.
    fn scaled(&self, p: Ne, v: Ne) -> Ne {
        let s = v.norm();
        if s <= 1e-12 {
            return Ne::zeros();
        }
        let u = v / s;
        let d = self.exit_distance(p, u) - EDGE_EPS_M;
        let s_max = speed_for_distance(d, self.brake, self.reaction);
        if s <= s_max { v } else { u * s_max }
    }

    /// The horizontal command for a vehicle at `p`, inside.
    fn limit_inside(&self, p: Ne, v: Ne) -> Ne {
        let along = self.scaled(p, v);
        if along == v {
            return v;
        }
        // Slide along the edge: remove the component toward the nearest edge.
        let c = self.nearest(p);
        let out = match &self.area {
            Area::Corridor { .. } => p - c,
            Area::Polygon { .. } => c - p,
        };
        let l = out.norm();
        if l <= 1e-9 {
            return along;
        }
        let n = out / l;
        let vn = v.dot(&n);
        if vn <= 0.0 {
            return along;
        }
        let slide = self.scaled(p, v - vn * n);
        if (slide - v).norm() < (along - v).norm() {
            slide
        } else {
            along
        }
    }

    /// The horizontal command for a vehicle at `p`, outside: only its part toward the
    /// nearest inside point, at most `return_mps`.
    fn limit_outside(&self, p: Ne, v: Ne) -> Ne {
        // The nearest point of the route (corridor) or of the edge (polygon) is the way in.
        let inward = self.nearest(p) - p;
        let l = inward.norm();
        if l <= 1e-9 {
            return Ne::zeros();
        }
        let n = inward / l;
        let vi = v.dot(&n).clamp(0.0, self.return_mps);
        n * vi
    }

    /// Bounds the velocity command `v` (local NED, m/s) of a vehicle at `pos` (local NED,
    /// m) at `height_m` above the origin: see the module documentation. A breach (or a
    /// non-finite input) is reported in [`Limited::breach`].
    pub fn limit(&self, pos: Ne, height_m: f64, v: [f64; 3]) -> Limited {
        if !(finite(pos) && height_m.is_finite() && v.iter().all(|x| x.is_finite())) {
            return Limited {
                v: [0.0; 3],
                cut_mps: if v.iter().all(|x| x.is_finite()) {
                    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
                } else {
                    0.0
                },
                breach: Some(Breach {
                    outside_m: f64::INFINITY,
                    above_m: 0.0,
                }),
            };
        }
        let vh = Ne::new(v[0], v[1]);
        let sd = self.signed_distance(pos);
        let h = if sd >= 0.0 {
            self.limit_inside(pos, vh)
        } else {
            self.limit_outside(pos, vh)
        };
        // Vertically: NED down is positive; climbing is vz < 0.
        let above = height_m - self.ceiling_m;
        let vz = if above > 0.0 {
            v[2].clamp(0.0, self.return_mps)
        } else if v[2] < 0.0 {
            let up = speed_for_distance(-above - EDGE_EPS_M, self.brake, self.reaction);
            v[2].max(-up)
        } else {
            v[2]
        };
        let out = [h.x, h.y, vz];
        let cut =
            ((out[0] - v[0]).powi(2) + (out[1] - v[1]).powi(2) + (out[2] - v[2]).powi(2)).sqrt();
        let breach = (-sd > BREACH_TOLERANCE_M || above > BREACH_TOLERANCE_M).then_some(Breach {
            outside_m: (-sd).max(0.0),
            above_m: above.max(0.0),
        });
        Limited {
            v: out,
            cut_mps: cut,
            breach,
        }
    }

    /// [`Fence::limit`] for a vehicle at `pos` that flies `vel` now (m/s): the command is
    /// also held so that the stopping point from where the vehicle's momentum takes it
    /// during the reaction time, `pos + vel t_r`, stays inside. A vehicle does not answer at
    /// once (PX4's slow tail keeps a fifth of its speed for seconds), and a command cut at
    /// the edge does not stop what it already flies. The breach is judged where it is.
    pub fn limit_moving(&self, pos: Ne, vel: Ne, height_m: f64, v: [f64; 3]) -> Limited {
        let mut l = self.limit(pos, height_m, v);
        if !finite(vel) || l.breach.is_some() {
            return l;
        }
        let ahead = self.limit(pos + vel * self.reaction, height_m, l.v);
        l.v = [ahead.v[0], ahead.v[1], l.v[2]];
        l.cut_mps = (0..3).map(|i| (l.v[i] - v[i]).powi(2)).sum::<f64>().sqrt();
        l
    }

    /// One line for `cmufc check` and the logs: the corridor's length and width or the
    /// polygon's vertex count, and the ceiling.
    pub fn describe(&self) -> String {
        match &self.area {
            Area::Corridor {
                route,
                half_width_m,
            } => {
                let len: f64 = route.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
                format!(
                    "route corridor {len:.0} m long ({} segment{}), {:.0} m wide ({:.0} m each side of the route), ceiling {:.0} m",
                    route.len().saturating_sub(1).max(1),
                    if route.len() > 2 { "s" } else { "" },
                    2.0 * half_width_m,
                    half_width_m,
                    self.ceiling_m
                )
            }
            Area::Polygon { vertices } => format!(
                "polygon of {} vertices, ceiling {:.0} m",
                vertices.len(),
                self.ceiling_m
            ),
        }
    }
}

#[cfg(test)]
mod tests;
