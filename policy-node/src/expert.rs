//! The privileged expert: a rule-based planner that reads the simulator's
//! ground truth (`gt/agents`) besides the route and the ego state, and
//! drives like a careful mine operator. It follows the route at the zone's
//! speed limit, keeps heavy-vehicle following distances behind machines in
//! its path, stops for static obstacles, and passes them through the
//! oncoming lane where the carriageway is wide enough and the oncoming lane
//! is clear for the whole manoeuvre; otherwise it waits behind them. At a
//! junction where its road gives way it waits at the line until the
//! crossing traffic leaves a gap it can clear the box in with a margin;
//! where it has the right of way it still waits for a machine in the box or
//! committed to it. It ranks machines as the simulator does: the road with
//! priority, then going straight on over turning (a machine whose lane is
//! a turn, `turn-...`), then haul trucks over light vehicles and loaded
//! over empty.
//!
//! It is both the teacher for the dataset and the upper reference of the
//! benchmark. It is a policy process like any other: only the node's
//! subscription to `gt/agents` (see `Policy::privileged`) sets it apart.

use mineloop_protocol::v1::{
    AgentKind, AgentState, AgentStates, Control, EgoState, Route, RouteJunction,
};

use mineloop_protocol::time_to_cover;

use crate::controller::{ControllerConfig, TrajectoryController, TrajectoryPoint};
use crate::{Observation, Policy};

/// The ego truck's footprint (the default 240 t class truck of the
/// simulator): length, width, and where the box centre sits ahead of the
/// pose origin (the rear axle).
const EGO_LENGTH_M: f64 = 13.0;
const EGO_WIDTH_M: f64 = 7.6;
const EGO_CENTRE_AHEAD_M: f64 = 2.95;
/// Lateral clearance kept to anything passed (m).
const PASS_CLEARANCE_M: f64 = 1.5;
/// Clearance kept to the carriageway's edge (berm toe) while passing (m).
const EDGE_CLEARANCE_M: f64 = 1.0;
/// Lateral acceleration allowed in bends (m/s^2).
const LATERAL_ACCEL: f64 = 1.0;
/// Comfortable deceleration for following and stopping (m/s^2).
const DECEL: f64 = 0.8;
/// Standstill gap to a machine or obstacle ahead, front to rear (m).
const MIN_GAP_M: f64 = 12.0;
/// Time headway behind a moving machine (s): at 30 km/h that is 33 m plus
/// the standstill gap, about the 50 m many mines prescribe between trucks.
const HEADWAY_S: f64 = 4.0;
/// Speed while passing an obstacle (m/s).
const PASS_SPEED: f64 = 5.0;
/// Length of the lateral shift in and out of a pass (m).
const SHIFT_M: f64 = 30.0;
/// Straight stretch kept at full offset before and after the obstacle (m).
const PASS_MARGIN_M: f64 = 10.0;
/// How far past a pass's start the expert may still begin it (m).
const LATE_START_M: f64 = 8.0;
/// Share of the speed limit the expert cruises at: a careful operator
/// stays under it, downhill too, where the brakes hold it with a lag.
const CRUISE_SHARE: f64 = 0.9;
/// Extra time the oncoming lane must stay clear after the pass (s).
const ONCOMING_BUFFER_S: f64 = 8.0;
/// How far ahead the expert looks for oncoming machines before it commits
/// to a pass (m): farther than one at 40 km/h covers during the longest
/// pass (about 140 m at 5 m/s plus the buffer, 36 s).
const ONCOMING_LOOKOUT_M: f64 = 700.0;
/// Route point spacing assumed to turn distances into point counts (m);
/// MineLoop's routes are sampled every metre.
const ROUTE_SPACING_GUESS_M: f64 = 1.0;
/// Trajectory length handed to the controller (m).
const TRAJECTORY_M: f64 = 90.0;

/// Where the expert waits for crossing traffic: its front this far short
/// of the junction box (m).
const JUNCTION_STOP_M: f64 = 4.0;
/// How fast it takes itself to pull away across a junction (m/s^2), per
/// kilogram of its mass: 0.59 m/s^2 empty (170 t), 0.25 loaded (397 t).
/// The empty truck pulls away at about 2 m/s^2, so the gap it waits for is
/// never short.
const JUNCTION_ACCEL_KG: f64 = 1.0e5;
/// Seconds between clearing a junction box and the arrival of the next
/// crossing machine.
const JUNCTION_MARGIN_S: f64 = 4.0;
/// Crossing machines are taken to speed up at this rate (m/s^2) to this
/// speed (m/s) at most: a machine standing at its line may go.
const CROSSING_ACCEL: f64 = 0.6;
const CROSSING_TOP_SPEED: f64 = 10.0;
/// A crossing haul truck is committed to the box (will not stop short of
/// it) within its braking distance at this deceleration (the simulator's
/// comfortable value).
const CROSSING_DECEL: f64 = 1.5;

/// Light vehicles speed up and brake harder than haul trucks (the
/// simulator's IDM values, m/s^2).
const LIGHT_VEHICLE_ACCEL: f64 = 1.5;
const LIGHT_VEHICLE_DECEL: f64 = 2.5;

/// The distances along the line from `p` at heading `yaw` where it enters
/// and leaves junction `j`'s box (negative behind `p`), or `None` where the
/// line misses it: the box's corners `ring` clipped as a convex polygon, or
/// (a route without them) the box's centre and half length along the
/// crossing road.
fn box_span(ring: &[(f64, f64)], j: &RouteJunction, p: (f64, f64), yaw: f64) -> Option<(f64, f64)> {
    let u = (yaw.cos(), yaw.sin());
    if ring.len() < 3 {
        let c = j.centre.unwrap_or_default();
        let along = (c.x - p.0) * u.0 + (c.y - p.1) * u.1;
        let lateral = (-(c.x - p.0) * u.1 + (c.y - p.1) * u.0).abs();
        return (lateral < 20.0).then_some((
            along - j.crossing_half_length,
            along + j.crossing_half_length,
        ));
    }
    let n = ring.len();
    let area: f64 = (0..n)
        .map(|i| {
            let (a, b) = (ring[i], ring[(i + 1) % n]);
            a.0 * b.1 - b.0 * a.1
        })
        .sum();
    let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
    for i in 0..n {
        let (a, b) = (ring[i], ring[(i + 1) % n]);
        // Outward normal of the edge.
        let (mut nx, mut ny) = (b.1 - a.1, a.0 - b.0);
        if area < 0.0 {
            (nx, ny) = (-nx, -ny);
        }
        let outside = nx * (p.0 - a.0) + ny * (p.1 - a.1);
        let rate = nx * u.0 + ny * u.1;
        if rate.abs() < 1e-12 {
            if outside > 0.0 {
                return None;
            }
            continue;
        }
        let t = -outside / rate;
        if rate < 0.0 {
            t0 = t0.max(t);
        } else {
            t1 = t1.min(t);
        }
    }
    (t0 <= t1).then_some((t0, t1))
}

#[derive(Clone, Copy, Debug)]
struct Pt {
    x: f64,
    y: f64,
    s: f64,
    heading: f64,
    limit: f64,
    /// Room from the route to the carriageway's edge, left and right (m).
    left: f64,
    right: f64,
    /// Half of the lane's width (m).
    lane_half: f64,
}

/// An agent in route coordinates.
#[derive(Clone, Copy, Debug)]
struct Seen {
    /// Along the route (m) of its box centre, and its half extent along it.
    s: f64,
    half_long: f64,
    /// Left of the route (m) of its centre, and its half extent across it.
    lateral: f64,
    half_lat: f64,
    /// Speed along the route (m/s; negative when oncoming).
    v_along: f64,
    is_static: bool,
}

/// Static obstacles passed as one.
#[derive(Clone, Copy, Debug)]
struct Group {
    /// Their span along the route (m).
    lo: f64,
    hi: f64,
    /// Room from the route to the carriageway's edge on the passing side (m).
    room: f64,
    /// The passing side: +1 left, -1 right.
    sign: f64,
    /// The group's edge nearest that side (m from the route, towards it).
    near_edge: f64,
}

/// A planned pass around a static obstacle.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Pass {
    /// Where the shift starts and where it is back to the lane (m along).
    start: f64,
    end: f64,
    /// Lateral offset at full shift (m, positive left).
    offset: f64,
}

impl Pass {
    /// Lateral offset of the planned path at `s`.
    fn offset_at(&self, s: f64) -> f64 {
        let full_from = self.start + SHIFT_M;
        let full_to = self.end - SHIFT_M;
        let t = if s <= self.start || s >= self.end {
            0.0
        } else if s < full_from {
            smoothstep((s - self.start) / SHIFT_M)
        } else if s > full_to {
            smoothstep((self.end - s) / SHIFT_M)
        } else {
            1.0
        };
        self.offset * t
    }
}

fn smoothstep(t: f64) -> f64 {
    let t = t.clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// The privileged rule-based expert.
#[derive(Default)]
pub struct Expert {
    points: Vec<Pt>,
    length: f64,
    index: usize,
    controller: TrajectoryController,
    last_sim_ns: Option<u64>,
    /// The pass in progress, once committed (kept until it is behind).
    pass: Option<Pass>,
    /// The junctions on the route.
    junctions: Vec<RouteJunction>,
}

impl Expert {
    fn curvature_speed(&self, i: usize) -> f64 {
        let n = self.points.len();
        let (a, b, c) = (i.saturating_sub(6), i, (i + 6).min(n - 1));
        if a == b || b == c {
            return f64::INFINITY;
        }
        let mut dh = self.points[c].heading - self.points[a].heading;
        while dh > std::f64::consts::PI {
            dh -= std::f64::consts::TAU;
        }
        while dh < -std::f64::consts::PI {
            dh += std::f64::consts::TAU;
        }
        let ds = (self.points[c].s - self.points[a].s).max(1e-3);
        let k = dh.abs() / ds;
        if k < 1e-6 {
            f64::INFINITY
        } else {
            (LATERAL_ACCEL / k).sqrt()
        }
    }

    /// Index of the route point nearest `(x, y)` within `lo..hi`.
    fn nearest(&self, x: f64, y: f64, lo: usize, hi: usize) -> usize {
        let d2 = |i: usize| (self.points[i].x - x).powi(2) + (self.points[i].y - y).powi(2);
        (lo..hi.min(self.points.len()))
            .min_by(|&a, &b| d2(a).total_cmp(&d2(b)))
            .unwrap_or(lo)
    }

    /// An agent in route coordinates, when it is near the route ahead.
    fn see(&self, a: &AgentState) -> Option<Seen> {
        let pose = a.pose.as_ref()?;
        let p = pose.position?;
        let size = a.size?;
        let lo = self.index.saturating_sub(40);
        let hi = self.index + (ONCOMING_LOOKOUT_M / ROUTE_SPACING_GUESS_M) as usize;
        let i = self.nearest(p.x, p.y, lo, hi);
        let rp = self.points[i];
        let (c, s) = (rp.heading.cos(), rp.heading.sin());
        let (dx, dy) = (p.x - rp.x, p.y - rp.y);
        let along = c * dx + s * dy;
        let lateral = -s * dx + c * dy;
        if lateral.abs() > rp.left.max(rp.right) + 20.0 {
            return None;
        }
        let yaw = mineloop_protocol::yaw_of(&pose.orientation.unwrap_or_default());
        let (half_long, half_lat) =
            mineloop_protocol::footprint_half_extents(size.x, size.y, yaw - rp.heading);
        let v = a.velocity_world.unwrap_or_default();
        Some(Seen {
            s: rp.s + along,
            half_long,
            lateral,
            half_lat,
            v_along: c * v.x + s * v.y,
            is_static: mineloop_protocol::is_static_agent(a),
        })
    }

    /// Whether `a` overlaps a path of the ego's width centred `offset` left
    /// of the route, with `clearance` on each side.
    fn in_corridor(a: &Seen, offset: f64, clearance: f64) -> bool {
        (a.lateral - offset).abs() < a.half_lat + EGO_WIDTH_M / 2.0 + clearance
    }

    /// The static obstacles to pass as one: the first one in the path
    /// ahead, and every later one in the lane (a row of cones along a work
    /// zone, a second boulder) that begins before the ego could be back in
    /// its lane.
    fn obstacle_group(&self, agents: &[Seen], ego_s: f64) -> Option<Group> {
        let front = ego_s + EGO_CENTRE_AHEAD_M + EGO_LENGTH_M / 2.0;
        let mut ahead: Vec<&Seen> = agents
            .iter()
            .filter(|a| a.is_static && a.s + a.half_long > front - EGO_LENGTH_M)
            .collect();
        ahead.sort_by(|a, b| a.s.total_cmp(&b.s));
        let first = ahead
            .iter()
            .position(|a| Self::in_corridor(a, 0.0, PASS_CLEARANCE_M))?;
        let rp = self.points[self.index_at(ahead[first].s)];
        // Pass on the side with the other lane (the wider side).
        let sign = if rp.left >= rp.right { 1.0 } else { -1.0 };
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        let mut room = f64::INFINITY;
        let mut near_edge = f64::NEG_INFINITY;
        for a in &ahead[first..] {
            let p = self.points[self.index_at(a.s)];
            let in_lane = a.lateral.abs() - a.half_lat < p.lane_half;
            let joins = a.s - a.half_long < hi + 2.0 * (SHIFT_M + PASS_MARGIN_M) + EGO_LENGTH_M;
            if hi.is_finite() && !(in_lane && joins) {
                if joins {
                    continue;
                }
                break;
            }
            lo = lo.min(a.s - a.half_long);
            hi = hi.max(a.s + a.half_long);
            room = room.min(if sign > 0.0 { p.left } else { p.right });
            near_edge = near_edge.max(sign * a.lateral + a.half_lat);
        }
        Some(Group {
            lo,
            hi,
            room,
            sign,
            near_edge,
        })
    }

    /// Plans the pass around the first static obstacle (or group of them)
    /// in the lane ahead, when it fits on the carriageway and the oncoming
    /// lane is clear for the whole manoeuvre. `None` means: no obstacle, or
    /// wait behind it.
    fn plan_pass(&self, agents: &[Seen], ego_s: f64, v: f64) -> Option<Pass> {
        let Group {
            lo,
            hi,
            room,
            sign,
            near_edge,
        } = self.obstacle_group(agents, ego_s)?;
        let offset = near_edge + PASS_CLEARANCE_M + EGO_WIDTH_M / 2.0;
        if offset + EGO_WIDTH_M / 2.0 + EDGE_CLEARANCE_M > room {
            return None;
        }
        let start = lo - PASS_MARGIN_M - SHIFT_M - (EGO_CENTRE_AHEAD_M + EGO_LENGTH_M / 2.0);
        let end = hi + PASS_MARGIN_M + SHIFT_M + EGO_LENGTH_M;
        // Too late to shift smoothly before it (the expert waits at the
        // shift's start, so this is only an overshoot): no pass.
        if ego_s > start + LATE_START_M {
            return None;
        }
        let pass = Pass {
            start,
            end,
            offset: sign * offset,
        };
        // The oncoming lane must stay clear until the ego is back in its
        // lane: every agent that could be in the shifted path between now
        // and then must be out of the passing zone by then.
        let v_pass = v.clamp(PASS_SPEED * 0.5, PASS_SPEED);
        let t_done = (end - ego_s).max(0.0) / v_pass + ONCOMING_BUFFER_S;
        let clear = agents.iter().all(|a| {
            if a.is_static || !Self::in_corridor(a, pass.offset, PASS_CLEARANCE_M) {
                return true;
            }
            // Where it is (and where it will be) relative to the zone.
            let s_then = a.s + a.v_along * t_done;
            let (lo, hi) = (a.s.min(s_then), a.s.max(s_then));
            hi + a.half_long < ego_s - EGO_LENGTH_M || lo - a.half_long > end + 20.0
        });
        clear.then_some(pass)
    }

    /// Whether to wait short of junction `j`, the ego's front `dist` from
    /// its box at speed `v`: a crossing machine is in the box or committed
    /// to it (it could not stop short of it braking comfortably), or one
    /// with the right of way over the ego (all of them where the ego's road
    /// gives way; at an uncontrolled junction, those that outrank it or
    /// arrive first at equal rank) would arrive before the ego had cleared
    /// the box with the margin.
    fn wait_at(&self, j: &RouteJunction, dist: f64, ego: &EgoState, agents: &[AgentState]) -> bool {
        let v = ego.speed.max(0.0);
        let limit = self.points[self.index_at(j.s_entry)].limit;
        let box_len = j.s_exit - j.s_entry;
        let accel = (JUNCTION_ACCEL_KG / ego.mass_kg.max(1.0)).clamp(0.2, 0.8);
        let t_clear = time_to_cover(dist + box_len + EGO_LENGTH_M, v, limit, accel);
        let t_arrive = time_to_cover(dist, v, limit, accel);
        // The simulator's ranks (`junction::Rank`): on the road with
        // priority, going straight on, heavy, loaded. The ego is a haul
        // truck on its road, going straight on or turning off it.
        let priority = |on_crossing: bool| !j.uncontrolled && on_crossing == j.give_way;
        // Where the site gives climbing machines the right of way, the
        // lanes that climb to the box.
        let uphill = |lane: &str| j.uphill_lanes.iter().any(|l| l == lane);
        let ego_rank = (
            priority(false),
            !j.turns,
            true,
            ego.payload_kg > 0.0,
            uphill(&j.lane),
        );
        // The lanes of the crossing road (a T-junction's arm is `stem-`).
        let crossing_lane = |l: &str| l.starts_with("stem-") || l.starts_with("crossing-");
        let ring: Vec<(f64, f64)> = j.corners.iter().map(|c| (c.x, c.y)).collect();
        agents.iter().any(|a| {
            let kind = AgentKind::try_from(a.kind).unwrap_or(AgentKind::Unspecified);
            let (accel, decel) = match kind {
                AgentKind::HaulTruck => (CROSSING_ACCEL, CROSSING_DECEL),
                AgentKind::LightVehicle => (LIGHT_VEHICLE_ACCEL, LIGHT_VEHICLE_DECEL),
                _ => return false,
            };
            let (Some(pose), Some(size)) = (a.pose.as_ref(), a.size) else {
                return false;
            };
            let p = pose.position.unwrap_or_default();
            let yaw = mineloop_protocol::yaw_of(&pose.orientation.unwrap_or_default());
            // Past a map's first junction, lanes carry the junction's id
            // in front (`junction-2/crossing-a`).
            let own = a.lane.rsplit('/').next().unwrap_or(&a.lane);
            let turn = own.strip_prefix("turn-");
            let on_crossing = if j.conflicting_lanes.is_empty() {
                // A route that does not list the lanes it meets (an older
                // simulator's): a machine on a turn (its lane
                // `turn-<from>-<to>`) meets the box whichever way it
                // heads, but for one turning off the ego's own lane (it is
                // ahead of the ego or behind it, never across its path);
                // any other, on the crossing road, heads along it.
                if turn.is_some_and(|t| t.starts_with("forward-")) {
                    return false;
                }
                if turn.is_none() && (yaw - j.crossing_heading).cos().abs() < 0.9 {
                    return false;
                }
                turn.is_none_or(crossing_lane)
            } else {
                // Only the lanes whose paths meet the route's in the box.
                if !j.conflicting_lanes.contains(&a.lane) {
                    return false;
                }
                crossing_lane(turn.unwrap_or(own))
            };
            // A T-junction's arm ends at the box: its machines all turn.
            let straight = turn.is_none() && own != "stem-in";
            // Where its path along its heading enters and leaves the box;
            // for a lane the route lists that bends on its way to the box
            // (the oncoming lane of a winding road), while it closes in,
            // its straight distance to the box's corners.
            let span = box_span(&ring, j, (p.x, p.y), yaw).or_else(|| {
                let c = j.centre.filter(|_| !j.conflicting_lanes.is_empty())?;
                let (dx, dy) = (c.x - p.x, c.y - p.y);
                let closing = dx * yaw.cos() + dy * yaw.sin() > 0.0;
                let dist = dx.hypot(dy);
                let reach = ring
                    .iter()
                    .map(|q| (q.0 - c.x).hypot(q.1 - c.y))
                    .fold(0.0, f64::max);
                closing.then_some((dist - reach, dist + reach))
            });
            let Some((t_in, t_out)) = span else {
                return false;
            };
            let half = size.x / 2.0;
            let d_in = t_in - half;
            if t_out + half <= 0.0 {
                return false; // through
            }
            let speed = a.speed.max(0.0);
            let committed = speed > 0.5 && d_in <= speed * speed / (2.0 * decel);
            if d_in <= 0.0 || committed {
                return true;
            }
            let eta = time_to_cover(d_in, speed, CROSSING_TOP_SPEED.max(speed), accel);
            let rank = (
                priority(on_crossing),
                straight,
                kind == AgentKind::HaulTruck,
                a.loaded,
                uphill(&a.lane),
            );
            let has_way = rank > ego_rank || (rank == ego_rank && eta < t_arrive);
            has_way && eta < t_clear + JUNCTION_MARGIN_S
        })
    }

    fn index_at(&self, s: f64) -> usize {
        self.points
            .partition_point(|p| p.s < s)
            .min(self.points.len() - 1)
    }
}

impl Policy for Expert {
    fn name(&self) -> &str {
        "expert"
    }

    fn privileged(&self) -> bool {
        true
    }

    fn reset(&mut self, route: &Route) {
        let raw: Vec<(f64, f64, f64, f64, f64, f64, f64)> = route
            .points
            .iter()
            .map(|p| {
                let pos = p.position.unwrap_or_default();
                let lane = p.half_width;
                // Older logs without widths: a lane on its own.
                let (l, r) = if p.left_width > 0.0 || p.right_width > 0.0 {
                    (p.left_width, p.right_width)
                } else {
                    (lane, lane)
                };
                (pos.x, pos.y, p.s, p.speed_limit, l, r, lane)
            })
            .collect();
        self.points = raw
            .iter()
            .zip(mineloop_protocol::route_headings(route))
            .map(|(&(x, y, s, limit, left, right, lane_half), heading)| Pt {
                x,
                y,
                s,
                heading,
                limit,
                left,
                right,
                lane_half,
            })
            .collect();
        self.length = route.length_m;
        self.junctions = route.junctions.clone();
        self.index = 0;
        self.last_sim_ns = None;
        self.pass = None;
        // A tighter dead band than the default: on a 10 % descent gravity
        // alone gains 0.8 m/s^2, and the band is overspeed before braking.
        self.controller = TrajectoryController::new(ControllerConfig {
            brake_band: 0.2,
            ..ControllerConfig::default()
        });
    }

    fn act(&mut self, obs: &Observation) -> Control {
        let Some(ego) = obs.bundle.ego.as_ref() else {
            return Control {
                brake: 1.0,
                ..Default::default()
            };
        };
        let first = self.last_sim_ns.is_none();
        let dt = crate::control_period(obs, &mut self.last_sim_ns);
        if self.points.is_empty() {
            return self.controller.control(&[], ego.speed, dt);
        }
        let pos = ego
            .pose
            .as_ref()
            .and_then(|p| p.position)
            .unwrap_or_default();
        // Progress is monotonic: search near the last point, the whole
        // route at the first tick (a resimulation may start mid-route).
        let (lo, hi) = if first {
            (0, self.points.len())
        } else {
            (self.index.saturating_sub(10), self.index + 60)
        };
        self.index = self.nearest(pos.x, pos.y, lo, hi);
        let ego_s = self.points[self.index].s;
        let v = ego.speed;

        let empty = AgentStates::default();
        let all_agents = &obs.agents.as_ref().unwrap_or(&empty).agents;
        let agents: Vec<Seen> = all_agents
            .iter()
            .filter_map(|a| self.see(a))
            .filter(|a| a.s > ego_s - 60.0 && a.s < ego_s + ONCOMING_LOOKOUT_M)
            .collect();

        // Keep a committed pass until it is behind; plan one otherwise.
        if self.pass.is_some_and(|p| ego_s > p.end) {
            self.pass = None;
        }
        if self.pass.is_none()
            && let Some(p) = self.plan_pass(&agents, ego_s, v)
        {
            // Commit once the shift is near: until then, re-plan each tick
            // (the oncoming lane may fill up again).
            if ego_s + v * 4.0 + 10.0 >= p.start {
                self.pass = Some(p);
            }
        }
        let plan = self.pass;

        // Speed caps along the path from everything in it: moving machines
        // give a following point that moves with them, static ones (and
        // oncoming ones, which the expert never races) a stop point.
        let ego_front = EGO_CENTRE_AHEAD_M + EGO_LENGTH_M / 2.0;
        let mut stops: Vec<(f64, f64)> = Vec::new(); // (s of the pose origin, speed there)
        for a in &agents {
            let offset = plan.map_or(0.0, |p| p.offset_at(a.s));
            if !Self::in_corridor(a, offset, 0.5) {
                continue;
            }
            let rear = a.s - a.half_long;
            if rear < ego_s + ego_front - 1.0 {
                continue; // beside or behind
            }
            let (v_lead, gap) = if a.is_static {
                // Wait where a pass would start, so that when the other
                // lane clears the shift has its full length.
                (0.0, PASS_MARGIN_M + SHIFT_M)
            } else if a.v_along < 0.5 {
                (0.0, MIN_GAP_M + (-a.v_along).max(0.0) * HEADWAY_S)
            } else {
                (a.v_along, MIN_GAP_M + a.v_along * HEADWAY_S)
            };
            stops.push((rear - gap - ego_front, v_lead));
        }
        // Junctions ahead: a stop at the line while it must wait, checked
        // until its front is in the box (it then clears it).
        for j in &self.junctions {
            let dist = j.s_entry - (ego_s + ego_front);
            if dist <= 0.0 || dist > TRAJECTORY_M + 60.0 {
                continue;
            }
            if self.wait_at(j, dist, ego, all_agents) {
                stops.push((j.s_entry - JUNCTION_STOP_M - ego_front, 0.0));
            }
        }
        let (cy, sy) = (ego.yaw.cos(), ego.yaw.sin());
        let mut traj = Vec::new();
        for i in self.index..self.points.len() {
            let p = self.points[i];
            if p.s - ego_s > TRAJECTORY_M {
                break;
            }
            let d = plan.map_or(0.0, |pl| pl.offset_at(p.s));
            let (x, y) = (p.x - d * p.heading.sin(), p.y + d * p.heading.cos());
            let mut cap = (CRUISE_SHARE * p.limit).min(self.curvature_speed(i));
            if plan.is_some_and(|pl| p.s > pl.start && p.s < pl.end) {
                cap = cap.min(PASS_SPEED);
            }
            let to_goal = (self.length - p.s).max(0.0);
            cap = cap.min((2.0 * 0.6 * to_goal).sqrt() + 0.8);
            for &(stop_s, v_lead) in &stops {
                let room = stop_s - p.s;
                let allowed = if room <= 0.0 {
                    0.0
                } else {
                    (v_lead * v_lead + 2.0 * DECEL * room).sqrt()
                };
                cap = cap.min(allowed);
            }
            let (dx, dy) = (x - pos.x, y - pos.y);
            traj.push(TrajectoryPoint {
                x: cy * dx + sy * dy,
                y: -sy * dx + cy * dy,
                v: cap,
            });
        }
        let mut control = self.controller.control(&traj, v, dt);
        // Hold still when the plan says stop (the controller's dead band
        // would otherwise let the truck creep).
        let at_stop = stops
            .iter()
            .any(|&(stop_s, v_lead)| v_lead == 0.0 && stop_s - ego_s < 1.0);
        if at_stop && v < 0.5 {
            control.throttle = 0.0;
            control.brake = control.brake.max(0.6);
        }
        control
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mineloop_protocol::foxglove as fg;
    use mineloop_protocol::v1;

    fn straight_route(len: usize) -> Route {
        Route {
            name: "straight".into(),
            points: (0..=len)
                .map(|i| v1::RoutePoint {
                    position: Some(fg::Point3 {
                        x: i as f64,
                        y: 0.0,
                        z: 0.0,
                    }),
                    speed_limit: 10.0,
                    half_width: 6.0,
                    s: i as f64,
                    left_width: 18.0,
                    right_width: 6.0,
                })
                .collect(),
            length_m: len as f64,
            checkpoints: Vec::new(),
            junctions: Vec::new(),
        }
    }

    fn agent(id: u32, kind: AgentKind, x: f64, y: f64, vx: f64, size: (f64, f64)) -> AgentState {
        AgentState {
            id,
            kind: kind as i32,
            pose: Some(fg::Pose {
                position: Some(fg::Vector3 { x, y, z: 0.0 }),
                orientation: Some(fg::Quaternion {
                    x: 0.0,
                    y: 0.0,
                    z: 0.0,
                    w: 1.0,
                }),
            }),
            size: Some(fg::Vector3 {
                x: size.0,
                y: size.1,
                z: 3.0,
            }),
            velocity_world: Some(fg::Vector3 {
                x: vx,
                y: 0.0,
                z: 0.0,
            }),
            speed: vx.abs(),
            ..Default::default()
        }
    }

    fn obs(x: f64, v: f64, agents: Vec<AgentState>) -> Observation {
        Observation {
            bundle: v1::FrameBundle {
                ego: Some(v1::EgoState {
                    pose: Some(fg::Pose {
                        position: Some(fg::Vector3 { x, y: 0.0, z: 0.0 }),
                        orientation: None,
                    }),
                    speed: v,
                    ..Default::default()
                }),
                ..Default::default()
            },
            lidar: Vec::new(),
            agents: Some(AgentStates {
                stamp: None,
                agents,
            }),
        }
    }

    #[test]
    fn passes_a_boulder_through_the_free_oncoming_lane() {
        let mut e = Expert::default();
        e.reset(&straight_route(600));
        let boulder = agent(1, AgentKind::Boulder, 200.0, 0.0, 0.0, (3.0, 3.0));
        e.act(&obs(130.0, 8.0, vec![boulder.clone()]));
        let pass = e.pass.expect("a pass is planned and committed");
        assert!(
            pass.offset > 0.0,
            "passes on the left, where the other lane is"
        );
        // Clear of the boulder with the clearance, and inside the berm toe.
        assert!(pass.offset - EGO_WIDTH_M / 2.0 >= 1.5 + PASS_CLEARANCE_M - 1e-9);
        assert!(pass.offset + EGO_WIDTH_M / 2.0 <= 18.0 - EDGE_CLEARANCE_M);
        assert!((pass.offset_at(200.0) - pass.offset).abs() < 1e-9);
        assert_eq!(pass.offset_at(pass.end + 1.0), 0.0);
    }

    #[test]
    fn passes_a_coned_off_work_zone_as_one_obstacle_and_rejoins_after_its_last_cone() {
        let mut e = Expert::default();
        e.reset(&straight_route(600));
        // A taper across the lane from 170 m to 200 m, a line of cones at
        // the lane's left edge (5.4 m left of the route, inside its 6 m
        // half width) to 260 m, and a taper out to 275 m. A cone off to
        // the right on the berm is not part of it.
        let mut cones = Vec::new();
        for i in 0..10 {
            let t = f64::from(i) / 10.0;
            cones.push((170.0 + 30.0 * t, -5.0 + 10.4 * t));
        }
        for i in 0..12 {
            cones.push((200.0 + 5.0 * f64::from(i), 5.4));
        }
        for i in 0..5 {
            let t = f64::from(i) / 5.0;
            cones.push((260.0 + 15.0 * t, 5.4 - 10.4 * t));
        }
        cones.push((275.0, -5.0));
        cones.push((230.0, -9.0));
        let agents: Vec<AgentState> = cones
            .iter()
            .enumerate()
            .map(|(i, &(x, y))| agent(i as u32 + 1, AgentKind::Cone, x, y, 0.0, (0.5, 0.5)))
            .collect();
        e.act(&obs(100.0, 8.0, agents));
        let pass = e.pass.expect("a pass is planned and committed");
        // Clear of the line of cones, the whole way from the first taper
        // cone in the path to the last cone of the exit taper.
        let full = 5.4 + 0.25 + PASS_CLEARANCE_M + EGO_WIDTH_M / 2.0;
        assert!((pass.offset - full).abs() < 1e-9, "{pass:?}");
        for s in [175.0, 200.0, 230.0, 260.0, 275.0] {
            assert!((pass.offset_at(s) - full).abs() < 1e-9, "at {s}: {pass:?}");
        }
        assert!(pass.end > 275.0 + PASS_MARGIN_M + SHIFT_M);
    }

    /// A straight route crossed at right angles at 200 to 228 m, and a
    /// haul truck on the crossing road `to_centre` from the box's centre,
    /// coming at 9 m/s.
    fn junction_case(give_way: bool, to_centre: f64) -> (Expert, AgentState) {
        let mut route = straight_route(600);
        route.junctions.push(v1::RouteJunction {
            id: "junction-1".into(),
            s_entry: 200.0,
            s_exit: 228.0,
            give_way,
            centre: Some(fg::Point3 {
                x: 214.0,
                y: 0.0,
                z: 0.0,
            }),
            crossing_heading: std::f64::consts::FRAC_PI_2,
            crossing_half_length: 14.0,
            corners: [(200.0, -14.0), (228.0, -14.0), (228.0, 14.0), (200.0, 14.0)]
                .map(|(x, y)| fg::Point3 { x, y, z: 0.0 })
                .to_vec(),
            uncontrolled: false,
            ..Default::default()
        });
        let mut e = Expert::default();
        e.reset(&route);
        let mut truck = agent(9, AgentKind::HaulTruck, 217.0, to_centre, 0.0, (13.0, 7.6));
        // Heading down the crossing road (-y), towards the box.
        let yaw = -std::f64::consts::FRAC_PI_2;
        if let Some(p) = truck.pose.as_mut() {
            p.orientation = Some(fg::Quaternion {
                x: 0.0,
                y: 0.0,
                z: (yaw / 2.0).sin(),
                w: (yaw / 2.0).cos(),
            });
        }
        truck.velocity_world = Some(fg::Vector3 {
            x: 0.0,
            y: -9.0,
            z: 0.0,
        });
        truck.speed = 9.0;
        (e, truck)
    }

    #[test]
    fn gives_way_at_a_junction_until_the_crossing_traffic_leaves_a_gap() {
        // 10 m short of the box at 3 m/s, a truck with the right of way
        // 100 m from the centre: it would arrive before the ego had cleared
        // the box. The ego stops at its line.
        let (mut e, truck) = junction_case(true, 100.0);
        let c = e.act(&obs(180.0, 3.0, vec![truck]));
        assert!(c.brake > 0.0 && c.throttle == 0.0, "gives way: {c:?}");
        // The same truck 400 m away leaves a gap: it goes.
        let (mut e, far) = junction_case(true, 400.0);
        let c = e.act(&obs(180.0, 3.0, vec![far]));
        assert!(c.throttle > 0.0 && c.brake == 0.0, "goes: {c:?}");
        // Gone through the box (past it, moving away): it goes.
        let (mut e, mut gone) = junction_case(true, -40.0);
        gone.speed = 9.0;
        let c = e.act(&obs(180.0, 3.0, vec![gone]));
        assert!(c.throttle > 0.0, "goes once it is through: {c:?}");
    }

    #[test]
    fn with_the_right_of_way_it_waits_only_for_a_machine_committed_to_the_box() {
        // Its road has priority: the truck 100 m out will stop for it.
        let (mut e, truck) = junction_case(false, 100.0);
        let c = e.act(&obs(180.0, 3.0, vec![truck]));
        assert!(c.throttle > 0.0 && c.brake == 0.0, "keeps going: {c:?}");
        // One 30 m out at 9 m/s cannot stop short of the box: wait.
        let (mut e, close) = junction_case(false, 40.0);
        let c = e.act(&obs(180.0, 3.0, vec![close]));
        assert!(c.brake > 0.0 && c.throttle == 0.0, "waits for it: {c:?}");
    }

    #[test]
    fn turning_across_the_oncoming_lane_it_gives_way_to_the_machines_coming_straight_on() {
        // A haul truck coming the other way in the oncoming lane (`reverse`,
        // 12 m left of the route), 72 m past the box at 9 m/s.
        let mut oncoming = agent(7, AgentKind::HaulTruck, 300.0, 12.0, -9.0, (13.0, 7.6));
        if let Some(p) = oncoming.pose.as_mut() {
            p.orientation = Some(fg::Quaternion {
                x: 0.0,
                y: 0.0,
                z: 1.0,
                w: 0.0,
            });
        }
        oncoming.lane = "reverse".into();
        let at = |a: &AgentState, x: f64, y: f64| {
            let mut a = a.clone();
            if let Some(p) = a.pose.as_mut() {
                p.position = Some(fg::Vector3 { x, y, z: 0.0 });
            }
            a
        };
        let (_, mut crossing) = junction_case(false, 100.0);
        crossing.lane = "crossing-b".into();
        let left = ("turn-forward-crossing-a", &["reverse", "crossing-b"][..]);
        // The same at a map's second junction, whose lanes carry its id.
        let mut second = crossing.clone();
        second.lane = "junction-2/crossing-b".into();
        let second_left = (
            "junction-2/turn-forward-crossing-a",
            &["reverse", "junction-2/crossing-b"][..],
        );
        for (what, (lane, conflicting), agent, waits) in [
            // The ego's road has priority, but its left turn crosses the
            // oncoming lane: a machine going straight on there outranks it.
            ("oncoming, turning left", left, oncoming.clone(), true),
            // Going straight on, the oncoming lane is not in its way.
            (
                "oncoming, straight on",
                ("forward", &["crossing-a", "crossing-b"][..]),
                oncoming.clone(),
                false,
            ),
            // Nor is it once it has gone by, heading away off its line.
            ("gone by", left, at(&oncoming, 150.0, 40.0), false),
            // Coming round a bend (its heading's line misses the box), it
            // still counts.
            ("round a bend", left, at(&oncoming, 290.0, 60.0), true),
            // Nor, turning, is a lane the route's path does not meet.
            (
                "a lane it does not meet",
                ("turn-forward-stem", &["stem-in"][..]),
                oncoming.clone(),
                false,
            ),
            // A crossing machine that would stop for the ego on its road
            // with priority: the ego turns ahead of it.
            ("crossing, giving way to it", left, crossing, false),
            (
                "crossing at a second junction, giving way to it",
                second_left,
                second,
                false,
            ),
        ] {
            let (mut e, _) = junction_case(false, 100.0);
            for j in &mut e.junctions {
                j.lane = lane.into();
                j.turns = lane
                    .rsplit('/')
                    .next()
                    .is_some_and(|l| l.starts_with("turn-"));
                j.conflicting_lanes = conflicting.iter().map(|l| l.to_string()).collect();
            }
            let c = e.act(&obs(180.0, 3.0, vec![agent]));
            if waits {
                assert!(
                    c.brake > 0.0 && c.throttle == 0.0,
                    "{what}: gives way: {c:?}"
                );
            } else {
                assert!(c.throttle > 0.0 && c.brake == 0.0, "{what}: goes: {c:?}");
            }
        }
    }

    #[test]
    fn at_an_uncontrolled_junction_it_gives_way_to_a_loaded_truck_not_to_a_light_vehicle() {
        let uncontrolled = |e: &mut Expert| {
            for j in &mut e.junctions {
                j.uncontrolled = true;
            }
        };
        // The empty ego gives way to a loaded haul truck.
        let (mut e, mut loaded) = junction_case(false, 100.0);
        uncontrolled(&mut e);
        loaded.loaded = true;
        let c = e.act(&obs(180.0, 3.0, vec![loaded]));
        assert!(c.brake > 0.0 && c.throttle == 0.0, "gives way: {c:?}");
        // A light vehicle gives way to it.
        let (mut e, mut light) = junction_case(false, 100.0);
        uncontrolled(&mut e);
        light.kind = AgentKind::LightVehicle as i32;
        light.size = Some(fg::Vector3 {
            x: 5.5,
            y: 2.2,
            z: 2.0,
        });
        let c = e.act(&obs(180.0, 3.0, vec![light]));
        assert!(c.throttle > 0.0 && c.brake == 0.0, "keeps going: {c:?}");
        // An empty truck, as the ego: the first to arrive goes. The ego is
        // 10 m out, the truck 80 m: the ego first.
        let (mut e, empty) = junction_case(false, 100.0);
        uncontrolled(&mut e);
        let c = e.act(&obs(180.0, 3.0, vec![empty]));
        assert!(c.throttle > 0.0, "arrives first: {c:?}");
    }

    #[test]
    fn where_the_site_says_so_a_machine_climbing_to_the_box_goes_first() {
        // Whether the ego, its pose origin at `ego_at` at 3 m/s, waits for
        // an empty truck 100 m from the centre at 9 m/s, at an uncontrolled
        // junction where the lanes `uphill` climb to the box.
        let waits = |uphill: &[&str], ego_at: f64| {
            let (mut e, mut truck) = junction_case(false, 100.0);
            for j in &mut e.junctions {
                j.uncontrolled = true;
                j.lane = "forward".into();
                j.uphill_lanes = uphill.iter().map(|l| l.to_string()).collect();
            }
            truck.lane = "crossing-b".into();
            let o = obs(ego_at, 3.0, vec![truck]);
            let ego = o.bundle.ego.as_ref().expect("ego");
            let j = &e.junctions[0];
            let dist = j.s_entry - (ego_at + EGO_CENTRE_AHEAD_M + EGO_LENGTH_M / 2.0);
            e.wait_at(j, dist, ego, &o.agents.as_ref().expect("agents").agents)
        };
        // Equal ranks, the ego 10 m out and first: it goes, unless the
        // truck climbs to the box and the ego does not.
        assert!(!waits(&[], 180.0), "arrives first");
        assert!(
            waits(&["crossing-b"], 180.0),
            "gives way to the climbing truck"
        );
        assert!(
            !waits(&["crossing-b", "forward"], 180.0),
            "both climb: first come"
        );
        // 60 m out, the truck first: the ego waits, unless it is the one
        // climbing.
        assert!(waits(&[], 130.0), "the truck arrives first");
        assert!(!waits(&["forward"], 130.0), "climbing, it goes first");
    }

    #[test]
    fn a_turning_machine_gives_way_to_the_ego_going_straight_on() {
        // At an uncontrolled junction a loaded truck outranks the empty
        // ego, unless it is turning; where the ego's road gives way, a
        // turning machine on the crossing road still has the way.
        for (lane, uncontrolled, give_way, waits) in [
            ("crossing-a", true, false, true),
            ("turn-stem-forward", true, false, false),
            ("turn-stem-reverse", false, true, true),
            ("turn-stem-reverse", false, false, false),
            // Every machine of a T's arm turns.
            ("stem-in", true, false, false),
            // Turning off the ego's own lane: never across its path.
            ("turn-forward-crossing-b", false, true, false),
        ] {
            let (mut e, mut truck) = junction_case(give_way, 100.0);
            for j in &mut e.junctions {
                j.uncontrolled = uncontrolled;
            }
            truck.loaded = true;
            truck.lane = lane.into();
            let c = e.act(&obs(180.0, 3.0, vec![truck]));
            assert_eq!(
                c.brake > 0.0 && c.throttle == 0.0,
                waits,
                "{lane}, uncontrolled {uncontrolled}, give way {give_way}: {c:?}"
            );
        }
    }

    #[test]
    fn the_box_is_clipped_along_a_machines_own_line_at_an_angled_junction() {
        // A box at 60 degrees: a lane 7 m off the crossing's centreline
        // meets it 7 cot(60) = 4.0 m earlier or later than the centreline.
        let theta = std::f64::consts::FRAC_PI_3;
        let (ring, _) = {
            let (a, b) = (14.0 / theta.sin(), 14.0 / theta.sin());
            let (u, d) = ((1.0, 0.0), (theta.cos(), theta.sin()));
            let c = |i: f64, k: f64| (i * a * u.0 + k * b * d.0, i * a * u.1 + k * b * d.1);
            (
                vec![c(-1.0, -1.0), c(1.0, -1.0), c(1.0, 1.0), c(-1.0, 1.0)],
                (),
            )
        };
        let j = RouteJunction {
            crossing_heading: theta,
            ..Default::default()
        };
        // Down the crossing road (heading theta + pi), 7 m to its side.
        let yaw = theta + std::f64::consts::PI;
        let (d, n) = ((theta.cos(), theta.sin()), (-theta.sin(), theta.cos()));
        let on_line = |off: f64| (100.0 * d.0 + off * n.0, 100.0 * d.1 + off * n.1);
        let centre = box_span(&ring, &j, on_line(0.0), yaw).expect("through");
        let side = box_span(&ring, &j, on_line(7.0), yaw).expect("through");
        assert!(
            (centre.0 - (100.0 - 14.0 / theta.sin())).abs() < 1e-9,
            "{centre:?}"
        );
        let shift = 7.0 * theta.cos() / theta.sin();
        assert!(
            ((side.0 - centre.0).abs() - shift).abs() < 1e-9,
            "{side:?} {centre:?}"
        );
        assert!(((side.1 - side.0) - (centre.1 - centre.0)).abs() < 1e-9);
        // A line beside the box misses it.
        assert!(box_span(&ring, &j, on_line(60.0), yaw).is_none());
    }

    #[test]
    fn waits_behind_the_boulder_while_a_truck_comes_the_other_way() {
        let mut e = Expert::default();
        e.reset(&straight_route(600));
        let boulder = agent(1, AgentKind::Boulder, 200.0, 0.0, 0.0, (3.0, 3.0));
        let oncoming = agent(2, AgentKind::HaulTruck, 320.0, 12.0, -8.0, (13.0, 7.6));
        let c = e.act(&obs(150.0, 8.0, vec![boulder.clone(), oncoming]));
        assert!(e.pass.is_none(), "no pass while the oncoming lane is busy");
        assert!(
            c.brake > 0.0 && c.throttle == 0.0,
            "slows for the boulder: {c:?}"
        );
        // Once the truck has gone by, the pass is planned.
        let gone = agent(2, AgentKind::HaulTruck, 100.0, 12.0, -8.0, (13.0, 7.6));
        e.act(&obs(150.0, 0.5, vec![boulder, gone]));
        assert!(e.pass.is_some());
    }

    #[test]
    fn waits_when_the_road_is_too_narrow_to_pass() {
        let mut route = straight_route(600);
        for p in &mut route.points {
            p.left_width = 7.0;
        }
        let mut e = Expert::default();
        e.reset(&route);
        let truck = agent(1, AgentKind::BrokenDownTruck, 200.0, 0.0, 0.0, (13.0, 7.6));
        e.act(&obs(150.0, 6.0, vec![truck.clone()]));
        assert!(e.pass.is_none());
        // Standing at the stop point: it stays stopped with the gap kept.
        let stop_at =
            200.0 - 6.5 - PASS_MARGIN_M - SHIFT_M - (EGO_CENTRE_AHEAD_M + EGO_LENGTH_M / 2.0);
        let c = e.act(&obs(stop_at, 0.0, vec![truck]));
        assert_eq!(c.throttle, 0.0);
        assert!(c.brake > 0.5);
    }

    #[test]
    fn follows_a_slower_truck_at_the_headway_and_does_not_pass_it() {
        let mut e = Expert::default();
        e.reset(&straight_route(800));
        // 40 m ahead (front to rear) at 4 m/s while the ego does 8: too close.
        let lead_x = 100.0 + EGO_CENTRE_AHEAD_M + EGO_LENGTH_M / 2.0 + 40.0 + 6.5;
        let lead = agent(1, AgentKind::HaulTruck, lead_x, 0.0, 4.0, (13.0, 7.6));
        let c = e.act(&obs(100.0, 8.0, vec![lead.clone()]));
        assert!(e.pass.is_none(), "moving machines are followed, not passed");
        assert!(c.brake > 0.0, "closes in too fast: brakes {c:?}");
        // Far behind it, the expert drives on at the limit.
        let far = agent(1, AgentKind::HaulTruck, 400.0, 0.0, 4.0, (13.0, 7.6));
        let c = e.act(&obs(100.0, 8.0, vec![far]));
        assert!(c.throttle > 0.0 && c.brake == 0.0, "{c:?}");
    }
}
