//! Junctions: a straight crossing road over the route's haul road (a
//! crossroads), or one arm of it (a T-junction, whose traffic turns), the
//! box where the two carriageways overlap, where every lane enters and
//! leaves it, the turns through it, and the right-of-way rules of the
//! machines crossing it.
//!
//! Right of way: the road without priority gives way to the one with it,
//! then a machine turning to one going straight on. Where that does not
//! decide, a light vehicle gives way to a haul truck, then an empty truck
//! to a loaded one, then the later arrival to the earlier one. Only
//! movements that conflict are ranked: two lanes conflict where their
//! paths through the box come within a machine's width of each other and
//! they do not arrive by the same lane (machines that arrive one behind the
//! other keep their order; the lanes of a road, side by side, never
//! conflict). A machine that
//! gives way waits at a stop line short of the box until every machine it
//! gives way to would reach the box only after it has cleared it, with a
//! margin; and nobody enters a box that a crossing machine has claimed
//! (is in, or is committed to: too close to stop comfortably).

use crate::world::{Route, RoutePoint};

/// Seconds a machine that gives way keeps between clearing the box and the
/// arrival of the machine it gives way to.
pub const YIELD_MARGIN_S: f64 = 3.0;
/// Where a machine waiting to enter stops: its front this far short of the
/// box (m).
pub const STOP_LINE_M: f64 = 3.0;
/// The ego claims a box once it is in it, or, moving (a standing ego waits
/// at its line), could no longer stop short of it braking at this
/// deceleration (m/s^2) with a metre to spare.
pub const EGO_CLAIM_DECEL: f64 = 1.0;

/// Two machines whose paths through a box pass closer than this conflict
/// (m): the widest machine's width and a margin.
pub const CONFLICT_M: f64 = 8.5;

/// A lane through a junction box.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LaneCrossing {
    /// Index of the lane in `World::lanes`.
    pub lane: usize,
    /// Which road the lane arrives on: 0 the route's, 1 the crossing road.
    pub road: usize,
    /// It goes straight through (it is no turn).
    pub straight: bool,
    /// Lane distance where the lane enters the box and leaves it (m).
    pub entry_s: f64,
    /// Lane distance where it leaves the box (m).
    pub exit_s: f64,
    /// The lanes it conflicts with (bit `i` for lane `i`).
    pub conflicts: u64,
    /// It climbs to the box (see [`approaches_uphill`]) at a junction
    /// whose site gives uphill traffic the right of way.
    pub uphill: bool,
}

/// A lane climbs to a junction's box when it rises at least this grade
/// over the `UPHILL_APPROACH_M` before its entry.
pub const UPHILL_GRADE: f64 = 0.02;
/// The approach over which that grade is taken (m).
pub const UPHILL_APPROACH_M: f64 = 50.0;

/// Whether `path` rises at least `UPHILL_GRADE` over the
/// `UPHILL_APPROACH_M` before lane distance `entry_s` (as much of it as
/// the lane has; a lane starting at the box is not climbing to it).
pub fn approaches_uphill(path: &Route, entry_s: f64) -> bool {
    let from = (entry_s - UPHILL_APPROACH_M).max(0.0);
    let run = entry_s - from;
    run >= 5.0 && (path.at(entry_s).z - path.at(from).z) / run >= UPHILL_GRADE
}

/// A crossroads.
#[derive(Clone, Debug)]
pub struct Junction {
    /// Its id (`junction-1`), also its region's.
    pub id: String,
    /// Centre of the box, where the centrelines cross.
    pub centre: [f64; 3],
    /// Heading of the crossing road (rad).
    pub crossing_heading: f64,
    /// Half the box's extent along the crossing road (m).
    pub half_along_crossing: f64,
    /// The road with the right of way (0 the route's, 1 the crossing);
    /// `None` where neither has it.
    pub priority_road: Option<usize>,
    /// The share of the machines arriving on a lane that goes on through
    /// the box that turn instead (see `JunctionSpec::turn_share`; an arm's
    /// own machines all turn).
    pub turn_share: f64,
    /// The crossing road's centreline; `half_width` is half its
    /// carriageway.
    pub crossing: Route,
    /// The box's corners.
    pub ring: Vec<[f64; 2]>,
    /// Every lane through the box.
    pub crossings: Vec<LaneCrossing>,
    /// The site gives machines climbing to the box the right of way over
    /// those not (after the other ranks).
    pub uphill_first: bool,
}

impl Junction {
    /// Whether `(x, y)` is in the box.
    pub fn contains(&self, x: f64, y: f64) -> bool {
        crate::regions::ring_contains(&self.ring, x, y)
    }

    /// Where a lane (its centreline `path`) crosses the box, if it
    /// does: the first and last lane distance inside it.
    pub fn crossing_of(&self, path: &Route) -> Option<(f64, f64)> {
        let inside: Vec<f64> = path
            .points
            .iter()
            .filter(|p| self.contains(p.x, p.y))
            .map(|p| p.s)
            .collect();
        Some((*inside.first()?, *inside.last()?))
    }
}

/// The crossing road of a junction at road point `at`: a straight level
/// line at `angle` (rad, counter-clockwise from the road's heading) through
/// it, as wide as the road there and with its speed limit, `arm_m` to each
/// side that `arms` keeps (right, left of the road), each arm stopped where
/// it would leave `bounds` (min x, min y, max x, max y) or come within
/// `clearance` of `road` again away from the crossing. Points every metre,
/// `s` from the end on the right of the road (from `at` for a left arm
/// alone).
pub fn crossing_road(
    road: &Route,
    at: &RoutePoint,
    angle: f64,
    arm_m: f64,
    arms: [bool; 2],
    bounds: [f64; 4],
    clearance: f64,
) -> Result<Route, String> {
    let heading = at.heading + angle;
    let (c, s) = (heading.cos(), heading.sin());
    // Near the crossing the road is, by construction, close: skip it.
    let near = (road.points[0].half_width + clearance) / angle.sin().abs() + 40.0;
    let arm = |sign: f64| -> f64 {
        let mut len = 0.0;
        let mut hint = None;
        let mut d = 1.0;
        while d <= arm_m {
            let (x, y) = (at.x + sign * d * c, at.y + sign * d * s);
            if x < bounds[0] || y < bounds[1] || x > bounds[2] || y > bounds[3] {
                break;
            }
            if d > near {
                let pr = road.project_within(x, y, hint, 50, 200);
                hint = Some(pr.index);
                let p = road.points[pr.index];
                if (p.x - x).hypot(p.y - y) < p.half_width + clearance {
                    break;
                }
            }
            len = d;
            d += 1.0;
        }
        len
    };
    let kept = |keep: bool, sign: f64| if keep { arm(sign) } else { 0.0 };
    let (back, ahead) = (kept(arms[0], -1.0), kept(arms[1], 1.0));
    let shortest = [(arms[0], back), (arms[1], ahead)]
        .iter()
        .filter(|a| a.0)
        .map(|a| a.1)
        .fold(f64::INFINITY, f64::min);
    if shortest < 100.0 {
        return Err(format!(
            "the crossing road at s = {:.0} m has an arm of only {shortest:.0} m before the terrain's edge or the road itself (at least 100 m): move junction.s_m or change junction.angle_deg",
            at.s
        ));
    }
    let n = (back + ahead).round() as usize;
    let points = (0..=n)
        .map(|i| {
            let d = i as f64 - back;
            RoutePoint {
                x: at.x + d * c,
                y: at.y + d * s,
                z: at.z,
                s: i as f64,
                heading,
                speed_limit: at.speed_limit,
                half_width: at.half_width,
            }
        })
        .collect();
    Ok(Route { points })
}

/// A lane that turns through a junction: it leaves lane `from` at
/// `from_s` and joins lane `to` at `to_s`, its own end. Between them it is
/// a circular arc of `radius` tangent to both lanes, with the lanes' own
/// points before and after it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Turn {
    /// The lane it leaves (index in `World::lanes`).
    pub from: usize,
    /// Where on that lane it starts (m).
    pub from_s: f64,
    /// The lane it joins.
    pub to: usize,
    /// Where on that lane its end lies (m).
    pub to_s: f64,
    /// Its arc's radius (m).
    pub radius: f64,
}

/// The least distance along the road centreline between two junctions'
/// centres (m): a box, the lead a machine needs to choose its turn and
/// slow for it, and the next box.
pub const JUNCTION_SPACING_M: f64 = 150.0;

/// The most lanes a road and its junctions may have (a junction's
/// conflicts are a 64-bit set of lanes).
pub const MAX_LANES: usize = 64;

/// Whether two straight crossing roads' centrelines (first point to last)
/// meet.
pub(crate) fn segments_meet(a: &Route, b: &Route) -> bool {
    let ends = |r: &Route| {
        let (p, q) = (r.points[0], r.points[r.points.len() - 1]);
        ([p.x, p.y], [q.x, q.y])
    };
    let ((p, q), (r, t)) = (ends(a), ends(b));
    let cross = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    let (d1, d2) = (cross(r, t, p), cross(r, t, q));
    let (d3, d4) = (cross(p, q, r), cross(p, q, t));
    d1 * d2 < 0.0 && d3 * d4 < 0.0
}

/// How far short of the box a turn leaves its lane at least (m): a
/// machine chooses its way there ([`turn_lead`]).
pub const TURN_LEAD_M: f64 = 90.0;
/// How far past the box a turn joins its lane (m): more than the longest
/// machine, so that a machine has left the box when it joins.
pub const TURN_TAIL_M: f64 = 20.0;
/// Sideways acceleration a machine keeps to on a turn's arc, and the
/// deceleration it brakes at before it (m/s^2): the turn's speed limits.
const TURN_LATERAL_ACCEL: f64 = 1.5;
const TURN_BRAKE: f64 = 1.0;

/// How far short of the box a turn leaves a lane whose machines arrive at
/// up to `v` (m/s) at least, where a haul truck brakes comfortably at
/// `truck_decel` (m/s^2, the road's grip included): [`TURN_LEAD_M`], or
/// farther than a truck claims the box from (its braking distance, the
/// stop line and 2 m; see `Traffic::junction_stop`) with 10 m to spare, so
/// that a machine chooses its way before it could have claimed the box for
/// going straight on. [`turn_path`] lengthens it where braking to the arc
/// needs more.
pub fn claim_lead(v: f64, truck_decel: f64) -> f64 {
    let claim = v * v / (2.0 * truck_decel.max(0.1)) + STOP_LINE_M + 2.0 + 10.0;
    TURN_LEAD_M.max(claim)
}

/// Why a turn could not be built.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum TurnMiss {
    /// The lanes do not turn into each other at that radius.
    NoArc,
    /// The lane it leaves is too short before the box: it needs this much
    /// (m).
    NoRoom(f64),
}

/// The speed limit on the arc of a turn of `radius` (m/s): 1.5 m/s^2
/// sideways.
pub fn arc_speed(radius: f64) -> f64 {
    (TURN_LATERAL_ACCEL * radius).sqrt()
}

/// The path of a turn from lane `from` onto lane `to`: along `from` from
/// `lead` short of `from_line_s` ([`claim_lead`]), or farther if braking
/// from `v_from` to the arc at 1 m/s^2 (with 10 m to spare) needs it, a
/// circular arc of `radius`
/// tangent to the line of `from` at `from_line_s` and to that of `to` at
/// `to_line_s`, then along `to` to [`TURN_TAIL_M`] past `to_line_s` (or
/// the arc's end, if that is farther), either lane continued straight past
/// its end if the arc lies beyond it. The arc's speed limit holds the
/// sideways acceleration to 1.5 m/s^2, and the stretch before it brakes
/// to that at 1 m/s^2. Returns the path, where it starts on `from` and
/// where it ends on `to`; [`TurnMiss::NoArc`] where the lanes do not
/// turn into each other at that radius (parallel, or the arc would end
/// past `to`), [`TurnMiss::NoRoom`] where `from` is too short before the
/// box for the lead.
pub fn turn_path(
    from: &Route,
    (from_line_s, lead, v_from): (f64, f64, f64),
    to: &Route,
    to_line_s: f64,
    radius: f64,
) -> Result<(Route, f64, f64), TurnMiss> {
    // The arc is tangent to each lane at its ends: take each lane's line
    // where the arc last met it, until that stops moving (the road may
    // bend gently through the junction).
    let (mut s_a, mut s_b) = (from_line_s, to_line_s);
    for _ in 0..30 {
        let (p, q) = (beyond(from, s_a), beyond(to, s_b));
        let (u, w) = (chord(from, s_a), chord(to, s_b));
        let cross = u[0] * w[1] - u[1] * w[0];
        let delta = cross.atan2(u[0] * w[0] + u[1] * w[1]);
        if delta.abs() < 0.2 || delta.abs() > 2.9 {
            return Err(TurnMiss::NoArc);
        }
        // Where the lines meet: p + a u = q + b w.
        let (dx, dy) = (q.x - p.x, q.y - p.y);
        let a = (dx * w[1] - dy * w[0]) / cross;
        let b = (dx * u[1] - dy * u[0]) / cross;
        let tangent = radius * (delta.abs() / 2.0).tan();
        let moved = (a - tangent).abs() + (b + tangent).abs();
        (s_a, s_b) = (s_a + a - tangent, s_b + b + tangent);
        if !(s_a.is_finite() && s_b.is_finite()) {
            return Err(TurnMiss::NoArc);
        }
        if moved < 1e-3 {
            break;
        }
    }
    let (mut start, end) = (beyond(from, s_a), beyond(to, s_b));
    let arc_limit = arc_speed(radius)
        .min(start.speed_limit)
        .min(end.speed_limit);
    let braking = (v_from * v_from - arc_limit * arc_limit).max(0.0) / (2.0 * TURN_BRAKE) + 10.0;
    let from_s = (from_line_s - lead).min(s_a - braking);
    let to_s = to_line_s.max(s_b) + TURN_TAIL_M;
    if to_s > to.length() {
        return Err(TurnMiss::NoArc);
    }
    if from_s < 0.0 {
        return Err(TurnMiss::NoRoom(from_line_s - from_s));
    }
    let (u, w) = (chord(from, s_a), chord(to, s_b));
    let delta = (u[0] * w[1] - u[1] * w[0]).atan2(u[0] * w[0] + u[1] * w[1]);
    start.heading = u[1].atan2(u[0]);
    let sigma = delta.signum();
    let centre = [
        start.x - sigma * radius * start.heading.sin(),
        start.y + sigma * radius * start.heading.cos(),
    ];
    let theta = start.heading + delta;
    let arc_end = [
        centre[0] + sigma * radius * theta.sin(),
        centre[1] - sigma * radius * theta.cos(),
    ];
    if (arc_end[0] - end.x).hypot(arc_end[1] - end.y) > 0.05 {
        return Err(TurnMiss::NoArc);
    }
    let arc_len = radius * delta.abs();
    let mut points = Vec::new();
    let mut d = from_s;
    while d < s_a {
        points.push(beyond(from, d));
        d += 1.0;
    }
    let steps = arc_len.ceil().max(1.0) as usize;
    for k in 0..=steps {
        let t = k as f64 / steps as f64;
        let theta = start.heading + sigma * t * delta.abs();
        points.push(RoutePoint {
            x: centre[0] + sigma * radius * theta.sin(),
            y: centre[1] - sigma * radius * theta.cos(),
            z: start.z + t * (end.z - start.z),
            heading: theta,
            speed_limit: arc_limit,
            half_width: start.half_width.min(end.half_width),
            ..start
        });
    }
    let mut d = s_b + 1.0;
    while d < to_s - 1e-6 {
        points.push(beyond(to, d));
        d += 1.0;
    }
    // It ends exactly where it joins.
    points.push(beyond(to, to_s));
    let mut path = Route {
        points: crate::world::resample(&points),
    };
    // Braking to the arc's limit before it.
    let arc_at = s_a - from_s;
    for p in path.points.iter_mut().take_while(|p| p.s < arc_at) {
        let brake = (arc_limit * arc_limit + 2.0 * TURN_BRAKE * (arc_at - p.s)).sqrt();
        p.speed_limit = p.speed_limit.min(brake);
    }
    Ok((path, from_s, to_s))
}

/// The point of `path` at `s`, continued straight on past its ends (a
/// T-junction's arm stops at the box, where a turn may begin or end).
fn beyond(path: &Route, s: f64) -> RoutePoint {
    let len = path.length();
    let (at, past) = if s < 0.0 {
        (0.0, s)
    } else if s > len {
        (len, s - len)
    } else {
        return path.at(s);
    };
    let mut p = path.at(at);
    let [ux, uy] = chord(path, at);
    p.x += past * ux;
    p.y += past * uy;
    p.s = s;
    p
}

/// The direction of `path` at `s`: along the chord from 2 m before to 2 m
/// after it (within the path), which turns smoothly with `s` (a point's
/// own heading is its segment's).
fn chord(path: &Route, s: f64) -> [f64; 2] {
    // The 4 m window, kept on the path (past its ends: its end chord).
    let lo = (s - 2.0).clamp(0.0, (path.length() - 4.0).max(0.0));
    let (a, b) = (path.at(lo), path.at(lo + 4.0));
    let len = (b.x - a.x).hypot(b.y - a.y).max(1e-9);
    [(b.x - a.x) / len, (b.y - a.y) / len]
}

/// Sets each crossing's conflicts (see the module's doc): `arrives_by[i]`
/// is the lane by which lane `i`'s machines arrive (the lane a turn
/// leaves, or `i` itself), `paths[i]` lane `i`'s centreline.
pub fn set_conflicts(junction: &mut Junction, paths: &[&Route], arrives_by: &[usize]) {
    let inside = |c: &LaneCrossing| -> Vec<[f64; 2]> {
        paths[c.lane]
            .points
            .iter()
            .filter(|p| p.s >= c.entry_s - 1e-9 && p.s <= c.exit_s + 1e-9)
            .map(|p| [p.x, p.y])
            .collect()
    };
    let pts: Vec<Vec<[f64; 2]>> = junction.crossings.iter().map(inside).collect();
    let crossings = junction.crossings.clone();
    for (i, c) in junction.crossings.iter_mut().enumerate() {
        c.conflicts = 0;
        for (j, o) in crossings.iter().enumerate() {
            // One behind the other, or side by side on their road.
            let same_road = c.road == o.road && c.straight && o.straight;
            if arrives_by[c.lane] == arrives_by[o.lane] || same_road || o.lane >= MAX_LANES {
                continue;
            }
            let near = pts[i].iter().any(|a| {
                pts[j]
                    .iter()
                    .any(|b| (a[0] - b[0]).hypot(a[1] - b[1]) < CONFLICT_M)
            });
            if near {
                c.conflicts |= 1 << o.lane;
            }
        }
    }
}

/// The box where two carriageways overlap: centre `at`, the road's
/// direction `road_heading` with half width `road_half`, the crossing's
/// `crossing_heading` with half width `crossing_half`. Returns the corners
/// and the box's half extent along the crossing road.
pub fn junction_box(
    at: [f64; 2],
    road_heading: f64,
    road_half: f64,
    crossing_heading: f64,
    crossing_half: f64,
) -> (Vec<[f64; 2]>, f64) {
    let sin = (crossing_heading - road_heading).sin().abs().max(0.2);
    let (a, b) = (crossing_half / sin, road_half / sin);
    let (u, d) = (
        [road_heading.cos(), road_heading.sin()],
        [crossing_heading.cos(), crossing_heading.sin()],
    );
    let corner = |i: f64, j: f64| {
        [
            at[0] + i * a * u[0] + j * b * d[0],
            at[1] + i * a * u[1] + j * b * d[1],
        ]
    };
    (
        vec![
            corner(-1.0, -1.0),
            corner(1.0, -1.0),
            corner(1.0, 1.0),
            corner(-1.0, 1.0),
        ],
        b,
    )
}

/// How a machine ranks at a junction; a higher rank has the right of way.
/// Compared field by field in this order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub struct Rank {
    /// On the road with priority.
    pub priority_road: bool,
    /// Going straight on, not turning.
    pub straight: bool,
    /// A haul truck (heavy), not a light vehicle.
    pub heavy: bool,
    /// Carrying a payload.
    pub loaded: bool,
    /// Climbing to the box, where the site gives uphill traffic the right
    /// of way over downhill (`[junction] uphill_first`).
    pub uphill: bool,
}

/// A machine approaching (or in) a junction box, along its lane.
#[derive(Clone, Copy, Debug)]
pub struct Approach {
    /// Agent id (0 for the ego).
    pub id: u32,
    /// Its lane (index in `World::lanes`).
    pub lane: usize,
    /// The lanes its lane conflicts with in the box (bit `i` for lane
    /// `i`).
    pub conflicts: u64,
    /// Its rank.
    pub rank: Rank,
    /// From its front to the box (m); negative once its front is in.
    pub dist: f64,
    /// Length of the box along its lane (m).
    pub box_len: f64,
    /// Its length (m).
    pub length: f64,
    /// Speed (m/s).
    pub v: f64,
    /// Speed it drives at where free (m/s).
    pub v_max: f64,
    /// Acceleration it starts with (m/s^2).
    pub accel: f64,
    /// It has claimed the box: it is committed to cross.
    pub claimed: bool,
    /// It stands short of the box for room past it (what it follows stands
    /// too close beyond): it will not come until there is, so nobody gives
    /// way to it meanwhile.
    pub held: bool,
}

pub use mineloop_protocol::time_to_cover;

impl Approach {
    /// Its front is in the box and its rear not yet out.
    pub fn in_box(&self) -> bool {
        self.dist <= 0.0 && !self.past()
    }

    /// Its rear has left the box.
    pub fn past(&self) -> bool {
        self.dist <= -(self.box_len + self.length)
    }

    /// Time until its front reaches the box (s).
    pub fn eta(&self) -> f64 {
        time_to_cover(self.dist, self.v, self.v_max, self.accel)
    }

    /// Time until its rear leaves the box (s).
    pub fn clear_time(&self) -> f64 {
        time_to_cover(
            self.dist + self.box_len + self.length,
            self.v,
            self.v_max,
            self.accel,
        )
    }

    /// Whether its path through the box conflicts with `other`'s.
    pub fn conflicts_with(&self, other: &Approach) -> bool {
        other.lane < 64 && self.conflicts & (1 << other.lane) != 0
    }

    /// Whether it gives way to `other` (the rules in the module's doc).
    pub fn gives_way_to(&self, other: &Approach) -> bool {
        if !self.conflicts_with(other) {
            return false;
        }
        other.rank > self.rank
            || (other.rank == self.rank && (other.eta(), other.id) < (self.eta(), self.id))
    }
}

/// Whether `me`, not yet committed, must wait short of the box: the id of
/// a crossing machine that has claimed the box or is in it, or one it gives
/// way to that would arrive before `me` had cleared the box with the
/// margin. `others` may hold `me` and machines it does not conflict with:
/// only conflicting ones count.
pub fn must_wait(me: &Approach, others: &[Approach]) -> Option<u32> {
    others
        .iter()
        .filter(|o| me.conflicts_with(o) && !o.past())
        .find(|o| {
            o.claimed
                || o.in_box()
                || (me.gives_way_to(o) && !o.held && o.eta() < me.clear_time() + YIELD_MARGIN_S)
        })
        .map(|o| o.id)
}

/// Whether `ego`, its front entering the box now, fails to yield: the id
/// of a crossing machine with the right of way over it that is in the box,
/// or that would reach the box before the ego had cleared it. `others` may
/// hold the ego itself: only conflicting machines count.
pub fn failed_to_yield(ego: &Approach, others: &[Approach]) -> Option<u32> {
    others
        .iter()
        .filter(|o| ego.conflicts_with(o) && !o.past() && o.rank > ego.rank)
        .find(|o| o.in_box() || (!o.held && o.eta() < ego.clear_time()))
        .map(|o| o.id)
}

#[cfg(test)]
mod tests {
    use super::*;

    const TRUCK: Rank = Rank {
        priority_road: false,
        straight: true,
        heavy: true,
        loaded: false,
        uphill: false,
    };

    /// A machine on road `road`'s lane (lane 0 or 1), which conflicts with
    /// the other road's.
    fn approach(id: u32, road: usize, rank: Rank, dist: f64, v: f64) -> Approach {
        Approach {
            id,
            lane: road,
            conflicts: 1 << (1 - road),
            rank,
            dist,
            box_len: 28.0,
            length: 13.0,
            v,
            v_max: 10.0,
            accel: 0.5,
            claimed: false,
            held: false,
        }
    }

    /// A machine standing short of the box for room past it holds nobody
    /// by its arrival time: the one that would give way to it goes (and is
    /// not failing to yield). Its claim or its box still hold.
    #[test]
    fn nobody_gives_way_to_a_machine_held_for_room_past_the_box() {
        let minor = Rank {
            heavy: false,
            ..TRUCK
        };
        let me = approach(1, 0, minor, 20.0, 8.0);
        let waiting = approach(2, 1, TRUCK, 2.0, 0.0);
        assert_eq!(must_wait(&me, &[waiting]), Some(2));
        assert_eq!(failed_to_yield(&me, &[waiting]), Some(2));
        let held = Approach {
            held: true,
            ..waiting
        };
        assert_eq!(must_wait(&me, &[held]), None);
        assert_eq!(failed_to_yield(&me, &[held]), None);
        for inside in [
            Approach {
                claimed: true,
                ..held
            },
            Approach { dist: -3.0, ..held },
        ] {
            assert_eq!(must_wait(&me, &[inside]), Some(2));
        }
    }

    #[test]
    fn a_lane_climbs_to_the_box_where_it_rises_two_percent_over_its_approach() {
        let lane = |grade: f64| Route {
            points: (0..=200)
                .map(|i| crate::world::RoutePoint {
                    x: f64::from(i),
                    y: 0.0,
                    z: grade * f64::from(i),
                    s: f64::from(i),
                    heading: 0.0,
                    speed_limit: 10.0,
                    half_width: 14.0,
                })
                .collect(),
        };
        assert!(approaches_uphill(&lane(0.03), 150.0));
        assert!(!approaches_uphill(&lane(0.01), 150.0), "under 2 %");
        assert!(!approaches_uphill(&lane(-0.05), 150.0), "downhill");
        assert!(!approaches_uphill(&lane(0.0), 150.0), "level");
        assert!(!approaches_uphill(&lane(0.05), 2.0), "starts at the box");
    }

    #[test]
    fn time_to_cover_accelerates_then_cruises() {
        // 0.5 a t^2 = 25 at 0.5 m/s^2: 10 s, reaching 5 m/s.
        assert!((time_to_cover(25.0, 0.0, 10.0, 0.5) - 10.0).abs() < 1e-9);
        // At top speed already: distance over speed.
        assert!((time_to_cover(100.0, 10.0, 10.0, 0.5) - 10.0).abs() < 1e-9);
        // 100 m from rest, top 5 m/s: 10 s to reach it over 25 m, 15 s for
        // the other 75 m.
        assert!((time_to_cover(100.0, 0.0, 5.0, 0.5) - 25.0).abs() < 1e-9);
        assert_eq!(time_to_cover(-3.0, 2.0, 5.0, 0.5), 0.0);
    }

    #[test]
    fn the_rules_rank_priority_road_then_weight_then_load_then_arrival() {
        let light_priority = Rank {
            priority_road: true,
            straight: true,
            heavy: false,
            loaded: false,
            uphill: false,
        };
        let loaded = Rank {
            loaded: true,
            ..TRUCK
        };
        let light = Rank {
            heavy: false,
            ..TRUCK
        };
        assert!(light_priority > loaded, "the priority road comes first");
        let turning = Rank {
            straight: false,
            ..loaded
        };
        assert!(
            light > turning,
            "going straight on before turning, then weight and load"
        );
        assert!(TRUCK > light, "a haul truck over a light vehicle");
        assert!(loaded > TRUCK, "loaded over empty");
        // Where the site says so, uphill over downhill, after the load.
        let uphill = Rank {
            uphill: true,
            ..TRUCK
        };
        assert!(uphill > TRUCK, "uphill over downhill");
        assert!(loaded > uphill, "the load before the grade");
        let late_uphill = approach(4, 1, uphill, 80.0, 8.0);
        let early_downhill = approach(5, 0, TRUCK, 50.0, 8.0);
        assert!(
            early_downhill.gives_way_to(&late_uphill),
            "the machine coming down gives way to one climbing, though it arrives first"
        );
        assert_eq!(must_wait(&early_downhill, &[late_uphill]), Some(4));
        let a = approach(1, 0, TRUCK, 50.0, 8.0);
        let b = approach(2, 1, TRUCK, 80.0, 8.0);
        assert!(
            b.gives_way_to(&a),
            "equal ranks: the later arrival gives way"
        );
        assert!(!a.gives_way_to(&b));
        let same_road = approach(3, 0, loaded, 10.0, 8.0);
        assert!(
            !a.gives_way_to(&same_road),
            "lanes of one road never conflict"
        );
    }

    #[test]
    fn waits_for_a_machine_with_priority_until_the_gap_lets_it_clear_the_box() {
        let me = approach(1, 0, TRUCK, 3.0, 0.0);
        let priority = Rank {
            priority_road: true,
            ..TRUCK
        };
        // 28 m box + 13 m truck + 3 m from rest at 0.5 m/s^2: 13.3 s, plus
        // the 3 s margin.
        let need = me.clear_time() + YIELD_MARGIN_S;
        assert!((me.clear_time() - (2.0 * 44.0 / 0.5f64).sqrt()).abs() < 1e-9);
        let close = approach(7, 1, priority, 10.0 * (need - 1.0), 10.0);
        assert_eq!(must_wait(&me, &[close]), Some(7));
        let far = approach(7, 1, priority, 10.0 * (need + 1.0), 10.0);
        assert_eq!(must_wait(&me, &[far]), None);
        // A lower-ranked machine close by does not hold it, unless it has
        // claimed the box or is in it.
        let low = approach(
            8,
            1,
            Rank {
                heavy: false,
                ..TRUCK
            },
            20.0,
            10.0,
        );
        assert_eq!(must_wait(&me, &[low]), None);
        assert_eq!(
            must_wait(
                &me,
                &[Approach {
                    claimed: true,
                    ..low
                }]
            ),
            Some(8)
        );
        assert_eq!(must_wait(&me, &[Approach { dist: -5.0, ..low }]), Some(8));
        // Gone through: no longer in the way.
        assert_eq!(
            must_wait(
                &me,
                &[Approach {
                    dist: -45.0,
                    ..close
                }]
            ),
            None
        );
    }

    #[test]
    fn entering_in_front_of_a_priority_machine_fails_to_yield() {
        let ego = approach(0, 0, TRUCK, 0.0, 5.0);
        let priority = Rank {
            priority_road: true,
            ..TRUCK
        };
        // The ego needs 41 m at 5 m/s and up: under 8.2 s.
        let t = ego.clear_time();
        assert!(t < 8.2 && t > 5.0, "{t}");
        let coming = approach(4, 1, priority, 10.0 * (t - 1.0), 10.0);
        assert_eq!(failed_to_yield(&ego, &[coming]), Some(4));
        let later = approach(4, 1, priority, 10.0 * (t + 1.0), 10.0);
        assert_eq!(failed_to_yield(&ego, &[later]), None);
        // A lower-ranked machine close by is its to give way.
        let low = approach(
            5,
            1,
            Rank {
                heavy: false,
                ..TRUCK
            },
            5.0,
            10.0,
        );
        assert_eq!(failed_to_yield(&ego, &[low]), None);
    }

    #[test]
    fn the_box_is_where_the_carriageways_overlap() {
        let (ring, half) = junction_box([0.0, 0.0], 0.0, 14.0, std::f64::consts::FRAC_PI_2, 12.0);
        assert!((half - 14.0).abs() < 1e-9);
        let xs: Vec<f64> = ring.iter().map(|p| p[0]).collect();
        let ys: Vec<f64> = ring.iter().map(|p| p[1]).collect();
        let span = |v: &[f64]| {
            v.iter().cloned().fold(f64::MIN, f64::max) - v.iter().cloned().fold(f64::MAX, f64::min)
        };
        assert!(
            (span(&xs) - 24.0).abs() < 1e-9,
            "along the road: the crossing's width"
        );
        assert!((span(&ys) - 28.0).abs() < 1e-9, "across: the road's width");
    }

    /// A narrow map road's two lanes, 6 m apart (closer than
    /// [`CONFLICT_M`]), run side by side through the box: they conflict
    /// with the crossing road's lanes, not with each other.
    #[test]
    fn a_narrow_roads_lanes_side_by_side_do_not_conflict_in_the_box() {
        let line = |(x0, y0): (f64, f64), (dx, dy): (f64, f64)| Route {
            points: (0..=100)
                .map(|i| {
                    let s = f64::from(i);
                    RoutePoint {
                        x: x0 + dx * s,
                        y: y0 + dy * s,
                        z: 0.0,
                        s,
                        heading: dy.atan2(dx),
                        speed_limit: 8.0,
                        half_width: 3.0,
                    }
                })
                .collect(),
        };
        // The road along x (forward at y = -3, reverse at y = 3), the
        // crossing road along y, the box where they overlap.
        let paths = [
            line((-50.0, -3.0), (1.0, 0.0)),
            line((50.0, 3.0), (-1.0, 0.0)),
            line((3.0, -50.0), (0.0, 1.0)),
            line((-3.0, 50.0), (0.0, -1.0)),
        ];
        let (ring, half) = junction_box([0.0, 0.0], 0.0, 6.0, std::f64::consts::FRAC_PI_2, 6.0);
        let mut j = Junction {
            id: "junction-1".into(),
            centre: [0.0, 0.0, 0.0],
            crossing_heading: std::f64::consts::FRAC_PI_2,
            half_along_crossing: half,
            priority_road: Some(0),
            turn_share: 0.0,
            crossing: paths[2].clone(),
            ring,
            crossings: Vec::new(),
            uphill_first: false,
        };
        j.crossings = (0..4)
            .map(|lane| {
                let (entry_s, exit_s) = j.crossing_of(&paths[lane]).expect("through the box");
                LaneCrossing {
                    lane,
                    road: lane / 2,
                    straight: true,
                    entry_s,
                    exit_s,
                    conflicts: 0,
                    uphill: false,
                }
            })
            .collect();
        let refs: Vec<&Route> = paths.iter().collect();
        set_conflicts(&mut j, &refs, &[0, 1, 2, 3]);
        let masks: Vec<u64> = j.crossings.iter().map(|c| c.conflicts).collect();
        assert_eq!(masks, [0b1100, 0b1100, 0b0011, 0b0011]);
    }
}
