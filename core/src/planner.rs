//! Route of the virtual leader: a grid A* around obstacles inflated by the formation's
//! size, and around places where even the smallest formation would not fit under R_c.
//!
//! This is the design decision behind ALGORITHM.md items 5 and 10 and the prototype's
//! finding that "the virtual leader steers around obstacles inflated by the formation's
//! half-width plus a margin". The route is a pure function of the mission (obstacles,
//! interferers, channel, formation), so every daemon computes the same one.

use crate::channel::{Channel, InterfererMw};
use crate::geo::Ne;
use crate::sapf::Obstacle;
use std::cmp::Ordering;
use std::collections::BinaryHeap;

/// What the planner needs to know about the world and the formation.
#[derive(Debug, Clone)]
pub struct PlanRequest<'a> {
    /// Start of the formation centre, local NED, metres.
    pub start: Ne,
    /// Target of the formation centre, local NED, metres.
    pub target: Ne,
    /// Known obstacles.
    pub obstacles: &'a [Obstacle],
    /// Known interferers, powers in mW.
    pub interferers: &'a [InterfererMw],
    /// Channel model for R_c (Eq. 10).
    pub channel: &'a Channel,
    /// Flight altitude H, metres.
    pub altitude: f64,
    /// Clearance kept between the route and every obstacle edge, metres (formation radius
    /// at the smallest scale + l_min + safety margin + `law::ROUTE_EXTRA_CLEARANCE`).
    pub inflation: f64,
    /// R_c below which the smallest formation does not fit, metres: such cells cost
    /// [`UNFIT_COST`] (a route only crosses them to get out).
    pub rc_min_required: f64,
    /// R_c at which the nominal formation fits, metres: cells below it cost more.
    pub rc_nominal_required: f64,
    /// Extra relative cost of a cell where R_c is far below `rc_nominal_required`
    /// (0 = shortest route, 1 = up to twice the cost through heavy interference).
    pub interference_weight: f64,
    /// Grid cell size, metres.
    pub resolution: f64,
}

/// A polyline route with arc-length parametrisation.
#[derive(Debug, Clone, PartialEq)]
pub struct Route {
    /// Waypoints, local NED, metres. At least two.
    pub points: Vec<Ne>,
    /// Cumulative arc length at each waypoint, metres.
    pub cum: Vec<f64>,
}

impl Route {
    /// A route through `points` (a single point is duplicated).
    pub fn new(mut points: Vec<Ne>) -> Self {
        if points.len() == 1 {
            points.push(points[0]);
        }
        let mut cum = Vec::with_capacity(points.len());
        let mut acc = 0.0;
        for (k, p) in points.iter().enumerate() {
            if k > 0 {
                acc += (p - points[k - 1]).norm();
            }
            cum.push(acc);
        }
        Self { points, cum }
    }

    /// Total length, metres.
    pub fn length(&self) -> f64 {
        *self.cum.last().unwrap_or(&0.0)
    }

    fn segment(&self, s: f64) -> usize {
        let i = self.cum.partition_point(|&c| c <= s);
        i.clamp(1, self.points.len() - 1) - 1
    }

    /// Point at arc length `s` (clamped to [0, length]), metres.
    pub fn point_at(&self, s: f64) -> Ne {
        let s = s.clamp(0.0, self.length());
        let i = self.segment(s);
        let seg = self.cum[i + 1] - self.cum[i];
        if seg <= 1e-12 {
            return self.points[i + 1];
        }
        let t = (s - self.cum[i]) / seg;
        self.points[i] + t * (self.points[i + 1] - self.points[i])
    }

    /// Unit tangent at arc length `s` (the last segment's direction past the end).
    pub fn tangent_at(&self, s: f64) -> Ne {
        let s = s.clamp(0.0, self.length());
        let mut i = self.segment(s);
        loop {
            let d = self.points[i + 1] - self.points[i];
            let n = d.norm();
            if n > 1e-9 {
                return d / n;
            }
            if i == 0 {
                return Ne::new(1.0, 0.0);
            }
            i -= 1;
        }
    }
}

/// Cost multiplier of a cell where even the smallest formation does not fit under R_c.
pub const UNFIT_COST: f64 = 100.0;

#[derive(Copy, Clone, PartialEq)]
struct Open {
    f: f64,
    g: f64,
    cell: u32,
}
impl Eq for Open {}
impl Ord for Open {
    fn cmp(&self, o: &Self) -> Ordering {
        // Min-heap on f, then on cell index for determinism.
        o.f.total_cmp(&self.f).then_with(|| o.cell.cmp(&self.cell))
    }
}
impl PartialOrd for Open {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}

struct Grid<'a> {
    req: &'a PlanRequest<'a>,
    origin: Ne,
    res: f64,
    w: usize,
    h: usize,
    /// Per-cell cost multiplier; NaN = not yet evaluated, +inf = closed.
    cost: Vec<f32>,
}

impl<'a> Grid<'a> {
    fn centre(&self, c: usize) -> Ne {
        let (i, j) = (c % self.w, c / self.w);
        self.origin + Ne::new((i as f64 + 0.5) * self.res, (j as f64 + 0.5) * self.res)
    }
    fn cell_of(&self, p: Ne) -> usize {
        let i = (((p.x - self.origin.x) / self.res).floor() as isize).clamp(0, self.w as isize - 1);
        let j = (((p.y - self.origin.y) / self.res).floor() as isize).clamp(0, self.h as isize - 1);
        j as usize * self.w + i as usize
    }
    fn point_cost(&self, p: Ne) -> f64 {
        let r = self.req;
        if r.obstacles.iter().any(|o| o.edge_distance(p) < r.inflation) {
            return f64::INFINITY;
        }
        if r.interferers.is_empty() {
            return 1.0;
        }
        let rc = r.channel.comm_range(p, r.altitude, r.interferers);
        if rc < r.rc_min_required {
            // Not closed outright: a formation that finds itself inside such a zone must
            // still get a route out. The cost makes any detour around it far cheaper.
            return UNFIT_COST;
        }
        let deficit = ((r.rc_nominal_required - rc) / r.rc_nominal_required).clamp(0.0, 1.0);
        1.0 + r.interference_weight * deficit
    }
    fn cost(&mut self, c: usize) -> f64 {
        let v = self.cost[c];
        if v.is_nan() {
            let k = self.point_cost(self.centre(c));
            self.cost[c] = k as f32;
            k
        } else {
            f64::from(v)
        }
    }
    /// Largest cost along the segment a-b, sampled every half cell (inf if it is closed).
    fn segment_cost(&mut self, a: Ne, b: Ne) -> f64 {
        let n = ((b - a).norm() / (0.5 * self.res)).ceil().max(1.0) as usize;
        let mut worst: f64 = 0.0;
        for k in 0..=n {
            let p = a + (b - a) * (k as f64 / n as f64);
            let c = self.point_cost(p);
            if c.is_infinite() {
                return c;
            }
            worst = worst.max(c);
        }
        worst
    }
}

/// Plans the leader's route. Returns `None` when no route exists on the grid.
pub fn plan(req: &PlanRequest) -> Option<Route> {
    let mut lo = req.start.inf(&req.target);
    let mut hi = req.start.sup(&req.target);
    for o in req.obstacles {
        lo = lo.inf(&(o.center - Ne::repeat(o.radius)));
        hi = hi.sup(&(o.center + Ne::repeat(o.radius)));
    }
    // Zones closed by interference must fit inside the grid with room to go around.
    for s in req.interferers {
        let r = closed_radius(req, s) + 2.0 * req.inflation;
        lo = lo.inf(&(s.pos - Ne::repeat(r)));
        hi = hi.sup(&(s.pos + Ne::repeat(r)));
    }
    let margin = (3.0 * req.inflation).max(300.0);
    lo -= Ne::repeat(margin);
    hi += Ne::repeat(margin);
    let mut res = req.resolution.max(0.5);
    // Bound the grid to ~1.5 M cells, coarsening the resolution if needed.
    while ((hi.x - lo.x) / res) * ((hi.y - lo.y) / res) > 1.5e6 {
        res *= 1.5;
    }
    let w = ((hi.x - lo.x) / res).ceil() as usize;
    let h = ((hi.y - lo.y) / res).ceil() as usize;
    let mut g = Grid {
        req,
        origin: lo,
        res,
        w,
        h,
        cost: vec![f32::NAN; w * h],
    };
    let s = g.cell_of(req.start);
    let t = g.cell_of(req.target);
    // The start and target cells are always open: the formation is there already, or must
    // get there.
    g.cost[s] = 1.0;
    g.cost[t] = 1.0;
    let mut best = vec![f64::INFINITY; w * h];
    let mut came = vec![u32::MAX; w * h];
    let mut heap = BinaryHeap::new();
    best[s] = 0.0;
    heap.push(Open {
        f: (g.centre(s) - g.centre(t)).norm(),
        g: 0.0,
        cell: s as u32,
    });
    let tc = g.centre(t);
    let mut found = false;
    while let Some(Open { g: gc, cell, .. }) = heap.pop() {
        let c = cell as usize;
        if c == t {
            found = true;
            break;
        }
        if gc > best[c] {
            continue;
        }
        let (i, j) = ((c % w) as isize, (c / w) as isize);
        for (di, dj) in [
            (1, 0),
            (-1, 0),
            (0, 1),
            (0, -1),
            (1, 1),
            (1, -1),
            (-1, 1),
            (-1, -1),
        ] {
            let (ni, nj) = (i + di, j + dj);
            if ni < 0 || nj < 0 || ni >= w as isize || nj >= h as isize {
                continue;
            }
            let n = nj as usize * w + ni as usize;
            let k = g.cost(n);
            if k.is_infinite() {
                continue;
            }
            // No corner cutting through a closed cell on diagonals.
            if di != 0 && dj != 0 {
                let a = j as usize * w + ni as usize;
                let b = nj as usize * w + i as usize;
                if g.cost(a).is_infinite() || g.cost(b).is_infinite() {
                    continue;
                }
            }
            let step = if di != 0 && dj != 0 {
                std::f64::consts::SQRT_2
            } else {
                1.0
            } * res;
            let ng = gc + step * 0.5 * (k + g.cost(c));
            if ng < best[n] {
                best[n] = ng;
                came[n] = c as u32;
                heap.push(Open {
                    f: ng + (g.centre(n) - tc).norm(),
                    g: ng,
                    cell: n as u32,
                });
            }
        }
    }
    if !found {
        return None;
    }
    let mut cells = vec![t];
    while *cells.last()? != s {
        let p = came[*cells.last()?];
        if p == u32::MAX {
            return None;
        }
        cells.push(p as usize);
    }
    cells.reverse();
    let mut raw: Vec<Ne> = cells.iter().map(|&c| g.centre(c)).collect();
    raw[0] = req.start;
    let last = raw.len() - 1;
    raw[last] = req.target;
    Some(Route::new(shortcut(&mut g, &raw)))
}

/// Horizontal radius around one interferer, on its own, inside which R_c is below
/// `rc_min_required`, metres (0 if nowhere). Bisection on the monotone R_c(distance).
fn closed_radius(req: &PlanRequest, s: &InterfererMw) -> f64 {
    let one = [*s];
    let rc = |d: f64| {
        req.channel
            .comm_range(s.pos + Ne::new(d, 0.0), req.altitude, &one)
    };
    if rc(0.0) >= req.rc_min_required {
        return 0.0;
    }
    let (mut a, mut b) = (0.0, 1.0);
    while rc(b) < req.rc_min_required && b < 1e6 {
        b *= 2.0;
    }
    for _ in 0..50 {
        let m = 0.5 * (a + b);
        if rc(m) < req.rc_min_required {
            a = m
        } else {
            b = m
        }
    }
    b
}

/// String pulling: from each kept point, jump to the farthest later point whose straight
/// segment is open and no costlier than the worst cell it replaces (+5%).
fn shortcut(g: &mut Grid, raw: &[Ne]) -> Vec<Ne> {
    let mut out = vec![raw[0]];
    let mut i = 0;
    while i + 1 < raw.len() {
        let mut best = i + 1;
        let mut worst_on_path: f64 = 0.0;
        let mut j = i + 1;
        while j < raw.len() {
            worst_on_path = worst_on_path.max(g.point_cost(raw[j]).min(1e9));
            let c = g.segment_cost(raw[i], raw[j]);
            if c.is_finite() && c <= worst_on_path * 1.05 + 1e-9 {
                best = j;
            } else if j > best + 40 {
                break;
            }
            j += 1;
        }
        out.push(raw[best]);
        i = best;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::channel::Interferer;
    use crate::geo::ne;
    use crate::params::ChannelParams;

    fn req<'a>(obs: &'a [Obstacle], intf: &'a [InterfererMw], ch: &'a Channel) -> PlanRequest<'a> {
        PlanRequest {
            start: ne(0.0, 0.0),
            target: ne(0.0, 1000.0),
            obstacles: obs,
            interferers: intf,
            channel: ch,
            altitude: 100.0,
            inflation: 40.0,
            rc_min_required: 30.0,
            rc_nominal_required: 80.0,
            interference_weight: 1.0,
            resolution: 5.0,
        }
    }

    #[test]
    fn open_field_gives_a_straight_route() {
        let ch = Channel::new(&ChannelParams::default());
        let r = plan(&req(&[], &[], &ch)).unwrap();
        assert_eq!(r.points.len(), 2);
        assert!((r.length() - 1000.0).abs() < 1e-9);
        assert!((r.point_at(250.0) - ne(0.0, 250.0)).norm() < 1e-9);
        assert!((r.tangent_at(10.0) - ne(0.0, 1.0)).norm() < 1e-9);
    }

    #[test]
    fn route_keeps_the_inflated_clearance_from_an_obstacle_on_the_line() {
        let ch = Channel::new(&ChannelParams::default());
        let obs = [Obstacle {
            center: ne(0.0, 500.0),
            radius: 50.0,
        }];
        let r = plan(&req(&obs, &[], &ch)).unwrap();
        for k in 0..=2000 {
            let p = r.point_at(r.length() * k as f64 / 2000.0);
            assert!(obs[0].edge_distance(p) >= 40.0 - 1e-6, "{p:?}");
        }
        assert!(r.length() < 1100.0, "{}", r.length());
    }

    #[test]
    fn route_goes_around_a_zone_where_the_formation_cannot_fit() {
        let ch = Channel::new(&ChannelParams::default());
        let intf = [InterfererMw::from(&Interferer {
            pos: ne(0.0, 500.0),
            power_dbm: 50.0,
        })];
        let r = plan(&req(&[], &intf, &ch)).unwrap();
        for k in 0..=2000 {
            let p = r.point_at(r.length() * k as f64 / 2000.0);
            assert!(ch.comm_range(p, 100.0, &intf) >= 30.0 - 0.5, "{p:?}");
        }
    }

    #[test]
    fn no_route_through_a_closed_ring_of_obstacles() {
        let ch = Channel::new(&ChannelParams::default());
        let obs: Vec<Obstacle> = (0..24)
            .map(|k| {
                let a = k as f64 / 24.0 * std::f64::consts::TAU;
                Obstacle {
                    center: ne(0.0, 1000.0) + 150.0 * ne(a.cos(), a.sin()),
                    radius: 40.0,
                }
            })
            .collect();
        assert!(plan(&req(&obs, &[], &ch)).is_none());
    }
}
