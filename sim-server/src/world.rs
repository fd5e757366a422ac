//! The world of this scenario: a seeded terrain heightfield with a haul road
//! cut into it (flat carriageway, berms along both edges, a ramp), and the
//! route along the road's centreline.

use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::regions::{Region, RegionKind, Regions, strip};
use crate::scenario::{Scenario, TrafficSide};

/// Spacing of route points (m).
pub const ROUTE_SPACING_M: f64 = 1.0;
/// Spacing of the sparse target points handed to planners (m).
pub const CHECKPOINT_SPACING_M: f64 = 50.0;
/// Width of the flat shoulder between carriageway and berm toe (m).
const SHOULDER_M: f64 = 1.0;
/// Half of a berm's base width (m).
const BERM_HALF_BASE_M: f64 = 2.5;
/// Distance over which cut/fill blends into the natural terrain (m).
pub const BLEND_M: f64 = 35.0;

/// A world that cannot be generated from its scenario.
#[derive(Debug, thiserror::Error)]
#[error("cannot build the world of scenario {scenario}: {message}")]
pub struct WorldError {
    scenario: String,
    message: String,
}

impl WorldError {
    /// What keeps scenario `scenario` from being built.
    pub fn new(scenario: &str, message: String) -> WorldError {
        WorldError {
            scenario: scenario.to_string(),
            message,
        }
    }
}

/// A point of the route centreline.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RoutePoint {
    /// World x (m).
    pub x: f64,
    /// World y (m).
    pub y: f64,
    /// Road surface height (m).
    pub z: f64,
    /// Distance along the route (m).
    pub s: f64,
    /// Heading of the centreline (rad).
    pub heading: f64,
    /// Speed limit (m/s).
    pub speed_limit: f64,
    /// Half of the drivable width (m).
    pub half_width: f64,
}

impl RoutePoint {
    /// The world `[x, y]` at `lateral` metres to the left of this point
    /// (negative: to the right), square to its heading.
    pub fn beside(&self, lateral: f64) -> [f64; 2] {
        [
            self.x - lateral * self.heading.sin(),
            self.y + lateral * self.heading.cos(),
        ]
    }
}

/// Where a position lies relative to the route.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Projection {
    /// Distance along the route of the closest centreline point (m).
    pub s: f64,
    /// Signed lateral offset, positive to the left of travel (m).
    pub lateral: f64,
    /// Index of the segment start.
    pub index: usize,
}

/// The route: a dense centreline from start to goal.
#[derive(Clone, Debug)]
pub struct Route {
    /// Centreline points, `ROUTE_SPACING_M` apart.
    pub points: Vec<RoutePoint>,
}

impl Route {
    /// Total length (m).
    pub fn length(&self) -> f64 {
        self.points.last().map_or(0.0, |p| p.s)
    }

    /// Sparse target points, every `CHECKPOINT_SPACING_M`, ending at the goal.
    pub fn checkpoints(&self) -> Vec<RoutePoint> {
        let step = (CHECKPOINT_SPACING_M / ROUTE_SPACING_M) as usize;
        let mut out: Vec<RoutePoint> = self
            .points
            .iter()
            .skip(step)
            .step_by(step)
            .copied()
            .collect();
        if let Some(last) = self.points.last()
            && out.last().is_none_or(|p| p.s < last.s)
        {
            out.push(*last);
        }
        out
    }

    /// Projects a position onto the centreline, searching segments near
    /// `hint` (the previous projection's index) so progress never jumps to a
    /// nearby but later part of the route.
    pub fn project(&self, x: f64, y: f64, hint: Option<usize>) -> Projection {
        self.project_within(x, y, hint, 30, 80)
    }

    /// [`Route::project`] searching `back` segments behind and `ahead` past
    /// `hint` (everything without a hint).
    pub fn project_within(
        &self,
        x: f64,
        y: f64,
        hint: Option<usize>,
        back: usize,
        ahead: usize,
    ) -> Projection {
        let n = self.points.len();
        let (lo, hi) = match hint {
            Some(h) => (h.saturating_sub(back), (h + ahead).min(n.saturating_sub(1))),
            None => (0, n.saturating_sub(1)),
        };
        let mut best = Projection {
            s: 0.0,
            lateral: f64::INFINITY,
            index: lo,
        };
        let mut best_d2 = f64::INFINITY;
        for i in lo..hi.max(lo + 1).min(n.saturating_sub(1)) {
            let a = self.points[i];
            let b = self.points[i + 1];
            let (dx, dy) = (b.x - a.x, b.y - a.y);
            let len2 = dx * dx + dy * dy;
            let t = if len2 > 0.0 {
                (((x - a.x) * dx + (y - a.y) * dy) / len2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let (px, py) = (a.x + t * dx, a.y + t * dy);
            let d2 = (x - px).powi(2) + (y - py).powi(2);
            if d2 < best_d2 {
                best_d2 = d2;
                let cross = dx * (y - a.y) - dy * (x - a.x);
                best = Projection {
                    s: a.s + t * (b.s - a.s),
                    lateral: d2.sqrt() * if cross >= 0.0 { 1.0 } else { -1.0 },
                    index: i,
                };
            }
        }
        best
    }

    /// The centreline point at distance `s` (clamped to the route).
    pub fn at(&self, s: f64) -> RoutePoint {
        // Truncation is floor for s >= 0 (and much cheaper than floor()).
        let i = ((s.max(0.0) / ROUTE_SPACING_M) as usize).min(self.points.len() - 1);
        let j = (i + 1).min(self.points.len() - 1);
        let (a, b) = (self.points[i], self.points[j]);
        let t = if b.s > a.s {
            ((s - a.s) / (b.s - a.s)).clamp(0.0, 1.0)
        } else {
            0.0
        };
        RoutePoint {
            x: a.x + t * (b.x - a.x),
            y: a.y + t * (b.y - a.y),
            z: a.z + t * (b.z - a.z),
            s: a.s + t * (b.s - a.s),
            ..a
        }
    }
}

/// A regular height grid: `heights[iy * n + ix]` at world
/// `(x0 + ix * res, y0 + iy * res)`.
#[derive(Clone, Debug)]
pub struct Terrain {
    /// Samples per side.
    pub n: usize,
    /// Grid spacing (m).
    pub res: f64,
    /// World x of column 0.
    pub x0: f64,
    /// World y of row 0.
    pub y0: f64,
    /// Heights (m), row-major by y.
    pub heights: Vec<f32>,
    /// Surface material per grid node, row-major by y (see [`Surface`]).
    pub surface: Vec<Surface>,
    /// The road's condition per grid node where a stretch of it is in
    /// another than the scenario's (`[[road_patch]]`), row-major by y;
    /// empty where there is none.
    pub condition: Vec<Option<crate::scenario::RoadCondition>>,
}

/// What the ground is made of at a terrain node: it sets the LiDAR
/// reflectivity (and, later, the look and the tyre friction).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Surface {
    /// Natural ground and rock.
    Rock,
    /// The haul road's compacted running surface (and its shoulders).
    Road,
    /// Berms (windrows) of loose dumped rock.
    Berm,
}

#[cfg(test)]
impl Terrain {
    /// A flat rock plain at z = 0 reaching `half_m` either side of the
    /// origin on a 1 m grid, for tests.
    pub(crate) fn flat(half_m: usize) -> Terrain {
        let n = 2 * half_m + 1;
        Terrain {
            n,
            res: 1.0,
            x0: -(half_m as f64),
            y0: -(half_m as f64),
            heights: vec![0.0; n * n],
            surface: vec![Surface::Rock; n * n],
            condition: Vec::new(),
        }
    }
}

/// The node nearest the point at fractions `(u, v)` (in `[0, 1]`) of the
/// cell whose lower-left node is `cell`, on a grid of `n` nodes a side: the
/// camera's ground samples and the LiDAR's terrain hits take their
/// surface there.
pub(crate) fn nearest_corner(n: usize, cell: usize, u: f32, v: f32) -> usize {
    cell + usize::from(u >= 0.5) + n * usize::from(v >= 0.5)
}

impl Terrain {
    /// Side length (m).
    pub fn size(&self) -> f64 {
        self.res * (self.n - 1) as f64
    }

    /// Height at a grid node (clamped to the grid).
    pub fn node(&self, ix: usize, iy: usize) -> f64 {
        self.heights[iy.min(self.n - 1) * self.n + ix.min(self.n - 1)] as f64
    }

    /// The index of the grid node nearest a world position (clamped to
    /// the grid). Within a known cell, [`nearest_corner`] does it.
    pub(crate) fn nearest_node(&self, x: f64, y: f64) -> usize {
        // `v.round().clamp(0, n - 1)`, without the call to `round` (the
        // baseline x86-64 target has no instruction for it): below zero
        // clamps to 0, and above it truncation and the fraction round.
        let nearest = |v: f64| {
            let i = if v > 0.0 {
                let v = v.min((self.n - 1) as f64);
                // (Through `u32`, which holds it: from `f64` to `usize`
                // takes a longer conversion.)
                let i = v as u32 as usize;
                i + usize::from(v - i as f64 >= 0.5)
            } else {
                0
            };
            i.min(self.n - 1)
        };
        nearest((y - self.y0) / self.res) * self.n + nearest((x - self.x0) / self.res)
    }

    /// The surface at the grid node nearest a world position.
    pub fn surface_at(&self, x: f64, y: f64) -> Surface {
        self.surface[self.nearest_node(x, y)]
    }

    /// The road's condition at the grid node nearest a world position,
    /// where a stretch of road in another condition than the scenario's
    /// lies there.
    pub fn condition_at(&self, x: f64, y: f64) -> Option<crate::scenario::RoadCondition> {
        if self.condition.is_empty() {
            return None;
        }
        self.condition[self.nearest_node(x, y)]
    }

    /// Bilinear height at a world position (clamped to the grid).
    pub fn height_at(&self, x: f64, y: f64) -> f64 {
        let fx = ((x - self.x0) / self.res).clamp(0.0, (self.n - 1) as f64);
        let fy = ((y - self.y0) / self.res).clamp(0.0, (self.n - 1) as f64);
        let (ix, iy) = (fx.floor() as usize, fy.floor() as usize);
        let (tx, ty) = (fx - ix as f64, fy - iy as f64);
        let h00 = self.node(ix, iy);
        let h10 = self.node(ix + 1, iy);
        let h01 = self.node(ix, iy + 1);
        let h11 = self.node(ix + 1, iy + 1);
        (h00 * (1.0 - tx) + h10 * tx) * (1.0 - ty) + (h01 * (1.0 - tx) + h11 * tx) * ty
    }
}

/// Which way a lane runs relative to the road's centreline.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LaneDirection {
    /// From the route start to its goal (the ego's direction).
    Forward,
    /// From the goal back to the start (oncoming traffic).
    Reverse,
}

/// One lane of a haul road: its centreline (uniformly resampled, `s` from
/// the lane's own start), width and direction. A lane is a node of the lane
/// graph: every road has two, lanes of different roads meet in the
/// junctions' boxes, and turns (lanes of their own) link the lanes of a
/// T-junction, or of a crossroads whose traffic turns.
#[derive(Clone, Debug)]
pub struct Lane {
    /// `forward` or `reverse` on the route's road; `crossing-a` or
    /// `crossing-b` on a crossroads' crossing road; `stem-in` and
    /// `stem-out` on a T-junction's arm; a turn is `turn-<from>-<to>`
    /// (`turn-stem-forward`, ..., `turn-forward-crossing-a`, ...). Past
    /// the first junction, the lanes of a junction's crossing road and its
    /// turns carry the junction's id in front (`<id>/crossing-a`; see
    /// [`lane_kind`]).
    pub id: &'static str,
    /// The road it is on (a turn: the one it leaves): 0 the route's, k
    /// the k-th junction's crossing road.
    pub road: usize,
    /// Direction relative to its road.
    pub direction: LaneDirection,
    /// Lane centreline; `half_width` is half the lane width.
    pub path: Route,
    /// Where it leaves one lane and joins another, for a turn.
    pub turn: Option<crate::junction::Turn>,
}

impl Lane {
    /// Distance along the lane of road centreline distance `road_s`.
    pub fn s_of_road_s(&self, road_s: f64, road_length: f64) -> f64 {
        let f = (road_s / road_length.max(1e-9)).clamp(0.0, 1.0);
        let f = match self.direction {
            LaneDirection::Forward => f,
            LaneDirection::Reverse => 1.0 - f,
        };
        f * self.path.length()
    }
}

/// Terrain, road, lanes and route of a scenario.
#[derive(Clone, Debug)]
pub struct World {
    /// The heightfield.
    pub terrain: Terrain,
    /// The haul road's centreline; `half_width` is half the carriageway.
    /// Off-road is measured from it.
    pub road: Route,
    /// The lanes: `forward` and `reverse` of the route's road first, then
    /// those of a junction's crossing road.
    pub lanes: Vec<Lane>,
    /// Crossroads on the route, with the lanes through them.
    pub junctions: Vec<crate::junction::Junction>,
    /// Semantic regions: the road's carriageway, its ramps and berms (and,
    /// in an imported map, whatever else the map marks), and the
    /// scenario's work zones.
    pub regions: Regions,
    /// Machines and markers that stand where the scene puts them: the
    /// cones of work zones, the excavator at the loading face and the truck
    /// queued for it.
    pub fixtures: Vec<Fixture>,
    /// The drivable regions whose road is in a condition of their own (a
    /// map's, by region id; written back when the map is).
    pub region_conditions: Vec<(String, crate::scenario::RoadCondition)>,
    /// Loading and dumping bays, where the machines' load-haul-dump cycle
    /// turns at the pads: present when the road has both pads.
    pub bays: Vec<crate::bay::Bay>,
    /// Why a road with both pads has no bays (a pad too small for the
    /// turn), for the log.
    pub bay_error: Option<String>,
    /// The wheel loader's paths where one loads the trucks in place of the
    /// face shovel (`[loading_area] loader = "wheel-loader"`).
    pub loader: Option<crate::bay::LoaderWork>,
    /// The open pit the road climbs out of, in a scenario with one.
    pub pit: Option<crate::pit::Pit>,
    /// Where the world's origin lies in its map's own coordinates (its
    /// CRS), for a map far from that CRS's origin
    /// ([`crate::mapfile::local_origin`]); zero for a generated world.
    pub origin_m: [f64; 2],
    /// The EPSG code of its map's projected CRS, where the map's GeoTIFF
    /// named one (written back when the world is exported).
    pub epsg: Option<u16>,
    /// The ego's route ([`World::route`]): the forward lane, or the lanes
    /// it takes turning at the junction (`[route] turn`).
    pub ego_route: Route,
    /// The lanes the ego's route runs along, in order.
    pub ego_legs: Vec<Leg>,
}

/// A stretch of the ego's route along one lane.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Leg {
    /// The lane (index in [`World::lanes`]).
    pub lane: usize,
    /// Route distance where the stretch starts (m).
    pub start_s: f64,
    /// Route distance where it ends (m).
    pub end_s: f64,
    /// The lane's own distance at the stretch's start (m).
    pub lane_s: f64,
}

/// A machine or marker placed by the scene, not driving.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fixture {
    /// What it is.
    pub kind: crate::traffic::MachineKind,
    /// `[x, y, z]` of the middle of its base (m).
    pub base: [f64; 3],
    /// Which way it faces (rad).
    pub heading: f64,
}

impl World {
    /// The ego's route: the forward lane's centreline, on the mine's
    /// traffic side; or, where it turns at the junction, the forward lane
    /// to the turn, the turn, and the lane it joins to that lane's end.
    pub fn route(&self) -> &Route {
        &self.ego_route
    }

    /// Where the ego's route crosses junction `j`'s box: the crossing of
    /// the lane it takes through the box, and its entry and exit as route
    /// distances (m).
    pub fn ego_crossing(&self, j: usize) -> Option<(crate::junction::LaneCrossing, f64, f64)> {
        let junction = self.junctions.get(j)?;
        self.ego_legs.iter().find_map(|leg| {
            let c = junction.crossings.iter().find(|c| c.lane == leg.lane)?;
            let entry = leg.start_s + c.entry_s - leg.lane_s;
            (c.entry_s >= leg.lane_s - 1e-6 && entry <= leg.end_s + 1e-6).then_some((
                *c,
                entry,
                leg.start_s + c.exit_s - leg.lane_s,
            ))
        })
    }

    /// Sets the ego's route: straight on along the forward lane, or
    /// turning `route.turn` at the junction `route.junction` names (the
    /// first where it names none; [`ego_route`]).
    pub(crate) fn set_ego_route(
        &mut self,
        route: &crate::scenario::RouteSpec,
    ) -> Result<(), String> {
        let turn = route.turn;
        let at = self.route_junction(route)?;
        let own: Vec<usize> = self
            .junctions
            .get(at)
            .map_or_else(Vec::new, |j| j.crossings.iter().map(|c| c.lane).collect());
        (self.ego_route, self.ego_legs) = ego_route(&self.lanes, turn, &own)?;
        if turn != crate::scenario::RouteTurn::Straight && self.ego_crossing(at).is_none() {
            return Err(format!(
                "route.turn = {turn:?}: the turn does not cross the junction's box (its right of way could not be kept)"
            ));
        }
        Ok(())
    }

    /// The index of the junction the route turns at: the one
    /// `route.junction` names, or the first.
    pub(crate) fn route_junction(
        &self,
        route: &crate::scenario::RouteSpec,
    ) -> Result<usize, String> {
        match &route.junction {
            None => Ok(0),
            Some(id) => self
                .junctions
                .iter()
                .position(|j| &j.id == id)
                .ok_or_else(|| {
                    let ids: Vec<&str> = self.junctions.iter().map(|j| j.id.as_str()).collect();
                    format!(
                        "route.junction: {id:?} is not a junction of the road ({})",
                        if ids.is_empty() {
                            "it has none".to_string()
                        } else {
                            ids.join(", ")
                        }
                    )
                }),
        }
    }

    /// Whether the ego's route runs on a junction's crossing road.
    pub fn route_takes_crossing_road(&self) -> bool {
        self.ego_legs.iter().any(|l| self.lanes[l.lane].road != 0)
    }

    /// Whether `(x, y)` lies on a junction's crossing road, within its
    /// carriageway.
    pub fn on_crossing_road(&self, x: f64, y: f64) -> bool {
        self.junctions.iter().any(|j| {
            let r = j.crossing.project(x, y, None);
            r.lateral.abs() <= j.crossing.points[r.index].half_width
        })
    }
}

/// The ego's route through `lanes` (the route road's `forward` lane
/// first) and the lanes it runs along: the forward lane; or, turning left
/// or right, the forward lane to where its turn that way leaves it (one of
/// the lanes `at`, the turning junction's), the turn, and the lane the
/// turn joins, to that lane's end.
pub(crate) fn ego_route(
    lanes: &[Lane],
    turn: crate::scenario::RouteTurn,
    at: &[usize],
) -> Result<(Route, Vec<Leg>), String> {
    use crate::scenario::RouteTurn;
    let forward = &lanes[0];
    let (want, side) = match turn {
        RouteTurn::Straight => {
            let leg = Leg {
                lane: 0,
                start_s: 0.0,
                end_s: forward.path.length(),
                lane_s: 0.0,
            };
            return Ok((forward.path.clone(), vec![leg]));
        }
        RouteTurn::Left => (1.0, "left"),
        RouteTurn::Right => (-1.0, "right"),
    };
    let (ti, t) = lanes
        .iter()
        .enumerate()
        .find_map(|(i, l)| {
            let t = l.turn?;
            let pts = &l.path.points;
            let (a, b) = (pts.first()?, pts.last()?);
            let d = (b.heading - a.heading).sin();
            (t.from == 0 && d * want > 0.0 && at.contains(&i)).then_some((i, t))
        })
        .ok_or_else(|| {
            format!(
                "route.turn = \"{side}\": the road's junction has no turn onto an arm on the route's {side} (no arm there, or no room for the turn: a haul truck turning on {} m or more must keep to the roads' flat ground and have the lead to slow for it; widen road.half_width_m, change junction.angle_deg or move the junction)",
                crate::bay::MIN_RADIUS_M
            )
        })?;
    // Points of the three lanes, each stretch starting where the last
    // ended (the turn leaves the forward lane on its line and joins its
    // lane on that lane's).
    let stretches: [(usize, Vec<RoutePoint>); 3] = [
        (
            0,
            forward
                .path
                .points
                .iter()
                .filter(|p| p.s < t.from_s - 0.5)
                .copied()
                .collect(),
        ),
        (ti, lanes[ti].path.points.clone()),
        (
            t.to,
            lanes[t.to]
                .path
                .points
                .iter()
                .filter(|p| p.s > t.to_s + 0.5)
                .copied()
                .collect(),
        ),
    ];
    let mut raw: Vec<RoutePoint> = Vec::new();
    let mut legs = Vec::new();
    let mut acc = 0.0;
    for (lane, pts) in stretches {
        let Some(first) = pts.first() else {
            continue;
        };
        if let Some(last) = raw.last() {
            acc += (first.x - last.x).hypot(first.y - last.y);
        }
        let start_s = acc;
        for w in pts.windows(2) {
            acc += (w[1].x - w[0].x).hypot(w[1].y - w[0].y);
        }
        legs.push(Leg {
            lane,
            start_s,
            end_s: acc,
            lane_s: first.s,
        });
        raw.extend(pts);
    }
    Ok((
        Route {
            points: resample(&raw),
        },
        legs,
    ))
}

/// Resamples a polyline to `ROUTE_SPACING_M` steps (the last point kept),
/// recomputing `s` and the headings.
pub(crate) fn resample(points: &[RoutePoint]) -> Vec<RoutePoint> {
    let mut cum = Vec::with_capacity(points.len());
    let mut acc = 0.0;
    cum.push(0.0);
    for w in points.windows(2) {
        acc += (w[1].x - w[0].x).hypot(w[1].y - w[0].y);
        cum.push(acc);
    }
    let total = acc;
    let n = (total / ROUTE_SPACING_M).floor() as usize;
    let mut out = Vec::with_capacity(n + 2);
    let mut j = 0;
    let mut emit = |s: f64, out: &mut Vec<RoutePoint>| {
        while j + 2 < cum.len() && cum[j + 1] < s {
            j += 1;
        }
        let (a, b) = (points[j], points[j + 1]);
        let seg = cum[j + 1] - cum[j];
        let t = if seg > 0.0 {
            ((s - cum[j]) / seg).clamp(0.0, 1.0)
        } else {
            0.0
        };
        out.push(RoutePoint {
            x: a.x + t * (b.x - a.x),
            y: a.y + t * (b.y - a.y),
            z: a.z + t * (b.z - a.z),
            s,
            heading: (b.y - a.y).atan2(b.x - a.x),
            half_width: a.half_width + t * (b.half_width - a.half_width),
            ..a
        });
    };
    for i in 0..=n {
        emit(i as f64 * ROUTE_SPACING_M, &mut out);
    }
    if total - n as f64 * ROUTE_SPACING_M > 1e-6 {
        emit(total, &mut out);
    }
    out
}

/// The two lanes of a two-lane road: centrelines offset by a quarter of the
/// carriageway to each side, the forward one on `side`.
pub fn lanes_of(road: &Route, side: TrafficSide) -> [Lane; 2] {
    let offset = |p: &RoutePoint, lateral: f64| {
        let [x, y] = p.beside(lateral);
        RoutePoint {
            x,
            y,
            half_width: p.half_width / 2.0,
            ..*p
        }
    };
    let forward_lateral = side.forward_lateral();
    let fwd: Vec<RoutePoint> = road
        .points
        .iter()
        .map(|p| offset(p, forward_lateral * p.half_width / 2.0))
        .collect();
    let rev: Vec<RoutePoint> = road
        .points
        .iter()
        .rev()
        .map(|p| offset(p, -forward_lateral * p.half_width / 2.0))
        .collect();
    [
        Lane {
            id: "forward",
            road: 0,
            direction: LaneDirection::Forward,
            path: Route {
                points: resample(&fwd),
            },
            turn: None,
        },
        Lane {
            id: "reverse",
            road: 0,
            direction: LaneDirection::Reverse,
            path: Route {
                points: resample(&rev),
            },
            turn: None,
        },
    ]
}

fn smoothstep(t: f64) -> f64 {
    let t = t.clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// Seeded value noise on a lattice, smooth between lattice nodes.
struct ValueNoise {
    seed: u64,
}

impl ValueNoise {
    fn lattice(&self, ix: i64, iy: i64) -> f64 {
        // SplitMix64 of the lattice coordinates and seed: stateless, so the
        // same seed gives the same terrain whatever order cells are visited.
        let mut z = self
            .seed
            .wrapping_add((ix as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15))
            .wrapping_add((iy as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F));
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    }

    fn sample(&self, x: f64, y: f64) -> f64 {
        let (fx, fy) = (x.floor(), y.floor());
        let (ix, iy) = (fx as i64, fy as i64);
        let (tx, ty) = (smoothstep(x - fx), smoothstep(y - fy));
        let a = self.lattice(ix, iy);
        let b = self.lattice(ix + 1, iy);
        let c = self.lattice(ix, iy + 1);
        let d = self.lattice(ix + 1, iy + 1);
        (a * (1.0 - tx) + b * tx) * (1.0 - ty) + (c * (1.0 - tx) + d * tx) * ty
    }

    fn fbm(&self, x: f64, y: f64) -> f64 {
        let mut sum = 0.0;
        let mut amp = 0.5;
        let mut freq = 1.0;
        for octave in 0..4 {
            let n = ValueNoise {
                seed: self.seed.wrapping_add(octave * 0x51_7CC1_B727_220A),
            };
            sum += amp * n.sample(x * freq, y * freq);
            amp *= 0.5;
            freq *= 2.0;
        }
        sum
    }
}

/// How far from the centreline a road of half width `half_width` reaches:
/// its carriageway, shoulder and berm (m).
pub fn road_reach(half_width: f64) -> f64 {
    half_width + SHOULDER_M + 2.0 * BERM_HALF_BASE_M
}

/// Heaps the scenario's stockpiles onto the terrain (`Surface::Rock`: their
/// 37 degree flanks are the occupancy's `stockpile-highwall`) and returns
/// their no-go regions (`stockpile-1`, ...). Each stands
/// on the lowest ground under its foot. One whose foot reaches a junction's
/// crossing road (`crossings`) is an error; a corner is the first
/// junction's.
fn add_stockpiles(
    heights: &mut [f32],
    surface: &mut [Surface],
    grid: (usize, f64, f64, f64),
    road: &Route,
    crossings: &[Route],
    scn: &Scenario,
) -> Result<Vec<Region>, String> {
    let (n, res, x0, y0) = grid;
    let mut out = Vec::new();
    for (k, p) in scn.stockpile.iter().enumerate() {
        let r = p.radius_m;
        let (cx, cy) = match (p.s_m, p.lateral_m, p.corner) {
            (Some(s_m), Some(lateral_m), _) => {
                let at = road.at(s_m);
                let [cx, cy] = at.beside(lateral_m);
                // The file's check used the road's width; on a curve it is
                // wider.
                let clear = road_reach(at.half_width) + r;
                if lateral_m.abs() < clear {
                    return Err(format!(
                        "stockpile[{k}] at s_m = {s_m} stands on the road's berm, which is wider on the curve there: \
                         |lateral_m| must be at least {clear:.1} m"
                    ));
                }
                if crossings.iter().any(|x| foot_clearance(x, cx, cy, r) < 0.0) {
                    return Err(format!(
                        "stockpile[{k}] at s_m = {s_m}, lateral_m = {lateral_m} stands on the junction's crossing road"
                    ));
                }
                (cx, cy)
            }
            (_, _, Some(corner)) => {
                let (Some(x), Some(j)) = (crossings.first(), scn.junction.first()) else {
                    return Err(format!("stockpile[{k}].corner needs a junction"));
                };
                corner_spot(road, x, j.s_m, corner, r)
                    .map_err(|e| format!("stockpile[{k}].corner: {e}"))?
            }
            _ => {
                return Err(format!(
                    "stockpile[{k}] has no place (s_m and lateral_m, or corner)"
                ));
            }
        };
        let cells = |c: f64, o: f64| {
            let lo = (((c - r - o) / res).floor().max(0.0)) as usize;
            let hi = ((((c + r - o) / res).ceil()) as usize).min(n - 1);
            lo..=hi
        };
        let (xs, ys) = (cells(cx, x0), cells(cy, y0));
        let mut base = f64::INFINITY;
        for iy in ys.clone() {
            for ix in xs.clone() {
                let (wx, wy) = (x0 + ix as f64 * res, y0 + iy as f64 * res);
                if (wx - cx).hypot(wy - cy) <= r {
                    base = base.min(f64::from(heights[iy * n + ix]));
                }
            }
        }
        if !base.is_finite() {
            continue;
        }
        for iy in ys {
            for ix in xs.clone() {
                let (wx, wy) = (x0 + ix as f64 * res, y0 + iy as f64 * res);
                let d = (wx - cx).hypot(wy - cy);
                if d > r {
                    continue;
                }
                let h = base + p.height_m.min((r - d) * crate::scenario::REPOSE_SLOPE);
                let c = iy * n + ix;
                if h > f64::from(heights[c]) {
                    heights[c] = h as f32;
                    surface[c] = Surface::Rock;
                }
            }
        }
        out.push(Region {
            id: format!("stockpile-{}", k + 1),
            kind: RegionKind::NoGo,
            rings: vec![
                (0..32)
                    .map(|i| {
                        let a = std::f64::consts::TAU * f64::from(i) / 32.0;
                        [cx + r * a.cos(), cy + r * a.sin()]
                    })
                    .collect(),
            ],
            speed_limit_kmh: None,
        });
    }
    Ok(out)
}

/// How far a foot of radius `r` centred at `(x, y)` stands clear of the
/// berm of the road along `line` (m; negative: on it).
fn foot_clearance(line: &Route, x: f64, y: f64, r: f64) -> f64 {
    let q = line.points[line.project(x, y, None).index];
    (q.x - x).hypot(q.y - y) - road_reach(q.half_width) - r
}

/// Clearance kept between a corner stockpile's foot and either road's
/// berm (m).
const CORNER_CLEARANCE_M: f64 = 1.0;
/// How far from the junction's centre a corner stockpile may stand (m).
const CORNER_REACH_M: f64 = 200.0;

/// Where a stockpile of foot radius `r` stands in the corner before the
/// junction at road distance `junction_s` on the route's `corner` side:
/// the nearest point (in 0.5 m steps out from the junction's centre,
/// the bisector between the road back from the box and the crossing
/// road's arm that way first, then directions leaning toward either
/// road) whose foot stands `CORNER_CLEARANCE_M` clear of both roads'
/// berms and behind the box.
fn corner_spot(
    road: &Route,
    crossing: &Route,
    junction_s: f64,
    corner: crate::scenario::StockpileCorner,
    r: f64,
) -> Result<(f64, f64), String> {
    let c = road.at(junction_s);
    let unit = |dx: f64, dy: f64| {
        let l = dx.hypot(dy).max(1e-9);
        (dx / l, dy / l)
    };
    // Back along the road, and out along the arm on the corner's side (the
    // crossing road 40 m from its point nearest the centre).
    let back = road.at(junction_s - 40.0);
    let u = unit(back.x - c.x, back.y - c.y);
    let on_x = crossing.project(c.x, c.y, None).s;
    let sign = match corner {
        crate::scenario::StockpileCorner::Left => 1.0,
        crate::scenario::StockpileCorner::Right => -1.0,
    };
    let arm = [on_x - 40.0, on_x + 40.0]
        .into_iter()
        .filter(|&s| (0.0..=crossing.length()).contains(&s))
        .map(|s| crossing.at(s))
        .find(|q| {
            let lateral = -c.heading.sin() * (q.x - c.x) + c.heading.cos() * (q.y - c.y);
            lateral * sign > 10.0
        })
        .ok_or("the crossing road has no arm on that side")?;
    let w = unit(arm.x - c.x, arm.y - c.y);
    // The bisector first, then directions nearer either road (where the
    // roads bend, the bisector may run close to one of them).
    let dirs: Vec<(f64, f64)> = [0.5, 0.4, 0.6, 0.3, 0.7, 0.2, 0.8]
        .iter()
        .map(|f| unit((1.0 - f) * u.0 + f * w.0, (1.0 - f) * u.1 + f * w.1))
        .collect();
    let mut t = 0.0;
    while t <= CORNER_REACH_M {
        for b in &dirs {
            let (x, y) = (c.x + t * b.0, c.y + t * b.1);
            let behind = road.project(x, y, None).s < junction_s;
            if behind
                && foot_clearance(road, x, y, r) >= CORNER_CLEARANCE_M
                && foot_clearance(crossing, x, y, r) >= CORNER_CLEARANCE_M
            {
                return Ok((x, y));
            }
        }
        t += 0.5;
    }
    Err(format!(
        "no spot within {CORNER_REACH_M} m of the junction clears both roads' berms"
    ))
}

/// The centreline of a winding haul road with one ramp: its points, whether
/// each is on the ramp, and the ramp's rise (m). With both pads (the bays of
/// the load-haul-dump cycle, `bay.rs`), the road runs `straight` metres
/// straight over each pad and its bay and bends only beyond.
fn winding_route(
    rng: &mut ChaCha8Rng,
    road: &crate::scenario::RoadSpec,
    limit: f64,
    straight: f64,
) -> (Vec<RoutePoint>, Vec<bool>, f64) {
    // Centreline: heading is a sum of two slow sinusoids, curvature bounded
    // so the tightest bend has a radius of about 60 m or more.
    let a1: f64 = rng.random_range(0.25..0.5);
    let l1: f64 = rng.random_range(300.0..450.0);
    let p1: f64 = rng.random_range(0.0..std::f64::consts::TAU);
    let a2: f64 = rng.random_range(0.1..0.25);
    let l2: f64 = rng.random_range(160.0..240.0);
    let p2: f64 = rng.random_range(0.0..std::f64::consts::TAU);
    let h0: f64 = rng.random_range(-0.3..0.3);
    let (straight_from, straight_to) = (straight, road.length_m - straight);
    let heading = |s: f64| {
        let s = s.clamp(straight_from, straight_to.max(straight_from));
        let tau = std::f64::consts::TAU;
        h0 + a1 * ((tau * s / l1 + p1).sin() - p1.sin())
            + a2 * ((tau * s / l2 + p2).sin() - p2.sin())
    };
    // Ramp: smoothstep climb between 25 % and 75 % of the route, whose
    // steepest grade is `max_grade` (smoothstep's peak slope is 1.5).
    let (r0, r1) = (0.25 * road.length_m, 0.75 * road.length_m);
    let rise = road.max_grade * (r1 - r0) / 1.5;
    let n_pts = (road.length_m / ROUTE_SPACING_M).round() as usize + 1;
    let mut pts = Vec::with_capacity(n_pts);
    let mut on_ramp = Vec::with_capacity(n_pts);
    let (mut x, mut y) = (0.0f64, 0.0f64);
    for i in 0..n_pts {
        let s = i as f64 * ROUTE_SPACING_M;
        let h = heading(s);
        let u = (s - r0) / (r1 - r0);
        let climb = match road.ramp {
            crate::scenario::RampDirection::Ascent => smoothstep(u),
            crate::scenario::RampDirection::Descent => 1.0 - smoothstep(u),
        };
        // smoothstep's slope is 6u(1-u) over the ramp's length.
        let grade = rise / (r1 - r0) * 6.0 * u.clamp(0.0, 1.0) * (1.0 - u.clamp(0.0, 1.0));
        let zone_limit = ramp_limit(road, limit, grade);
        on_ramp.push(grade > RAMP_GRADE);
        pts.push(RoutePoint {
            x,
            y,
            z: rise * climb,
            s,
            heading: h,
            speed_limit: zone_limit,
            half_width: road.half_width_m,
        });
        // Midpoint heading keeps the integration second-order accurate.
        let hm = heading(s + 0.5 * ROUTE_SPACING_M);
        x += ROUTE_SPACING_M * hm.cos();
        y += ROUTE_SPACING_M * hm.sin();
    }
    (pts, on_ramp, rise)
}

/// The route points of a pit road's stations (`pit.rs`), with the road's
/// width and speed limits, and whether each is on the ramp.
fn pit_route(
    stations: &[crate::pit::Station],
    road: &crate::scenario::RoadSpec,
    limit: f64,
) -> (Vec<RoutePoint>, Vec<bool>) {
    let reverse = road.ramp == crate::scenario::RampDirection::Descent;
    let mut ordered: Vec<crate::pit::Station> = stations.to_vec();
    if reverse {
        ordered.reverse();
        for st in &mut ordered {
            st.heading += std::f64::consts::PI;
        }
    }
    let on_ramp: Vec<bool> = ordered.iter().map(|st| st.grade > RAMP_GRADE).collect();
    let pts = ordered
        .iter()
        .enumerate()
        .map(|(i, st)| RoutePoint {
            x: st.x,
            y: st.y,
            z: st.z,
            s: i as f64 * ROUTE_SPACING_M,
            heading: st.heading,
            speed_limit: ramp_limit(road, limit, st.grade),
            half_width: road.half_width_m,
        })
        .collect();
    (pts, on_ramp)
}

/// The speed limit (m/s) at a point of the road with this grade: the
/// ramp's limit where the grade makes it a ramp, the road's `limit`
/// otherwise.
fn ramp_limit(road: &crate::scenario::RoadSpec, limit: f64, grade: f64) -> f64 {
    match road.ramp_speed_limit_kmh {
        Some(kmh) if grade > RAMP_GRADE => limit.min(kmh / 3.6),
        _ => limit,
    }
}

/// On curves a two-way haul road is at least this many widths of the widest
/// truck wide (3.5 on straights is the scenario's to give).
pub const CURVE_TRUCK_WIDTHS: f64 = 4.0;
/// A bend of a smaller radius than this is a curve (m).
pub const CURVE_RADIUS_M: f64 = 200.0;
/// Length over which the carriageway widens into a curve and narrows out
/// of it (m).
pub const CURVE_TAPER_M: f64 = 30.0;

/// Widens the carriageway on curves to `CURVE_TRUCK_WIDTHS` haul-truck
/// widths, where the road's own width is less: full width wherever the
/// centreline's radius (over 10 m) is under `CURVE_RADIUS_M`, narrowing
/// back over `CURVE_TAPER_M` on either side.
fn widen_curves(pts: &mut [RoutePoint]) {
    let truck = crate::traffic::MachineKind::HaulTruck.spec().width_m;
    let target = CURVE_TRUCK_WIDTHS * truck / 2.0;
    let n = pts.len();
    let curved: Vec<bool> = (0..n)
        .map(|i| {
            let (a, b) = (i.saturating_sub(5), (i + 5).min(n.saturating_sub(1)));
            let turned = crate::pit::wrap(pts[b].heading - pts[a].heading).abs();
            b > a && turned * CURVE_RADIUS_M > pts[b].s - pts[a].s
        })
        .collect();
    // Distance along the road to the nearest curved point.
    let mut to_curve = vec![f64::INFINITY; n];
    let mut last: Option<f64> = None;
    for i in 0..n {
        if curved[i] {
            last = Some(pts[i].s);
        }
        if let Some(s) = last {
            to_curve[i] = pts[i].s - s;
        }
    }
    last = None;
    for i in (0..n).rev() {
        if curved[i] {
            last = Some(pts[i].s);
        }
        if let Some(s) = last {
            to_curve[i] = to_curve[i].min(s - pts[i].s);
        }
    }
    for (p, d) in pts.iter_mut().zip(to_curve) {
        let t = smoothstep(1.0 - d / CURVE_TAPER_M);
        p.half_width += (target - p.half_width).max(0.0) * t;
    }
}

/// Whether a road's turns around a pit keep `clear` metres between their
/// centrelines: parts more than three times that apart along the road must
/// lie that far apart on the ground.
fn turns_clear(pts: &[RoutePoint], clear: f64) -> Result<(), String> {
    const STRIDE: usize = 4;
    for (i, a) in pts.iter().enumerate().step_by(STRIDE) {
        for b in pts[i..].iter().step_by(STRIDE) {
            if b.s - a.s > 3.0 * clear && (a.x - b.x).hypot(a.y - b.y) < clear {
                return Err(format!(
                    "the pit road at {:.0} m runs {:.0} m from itself at {:.0} m, under the {clear:.0} m \
                     that two carriageways with their berms and two catch benches need: lower \
                     road.max_grade or widen pit.bench_width_m",
                    a.s,
                    (a.x - b.x).hypot(a.y - b.y),
                    b.s
                ));
            }
        }
    }
    Ok(())
}

/// Grade above which the road counts as a ramp (its speed limit applies).
pub const RAMP_GRADE: f64 = 0.03;

/// Generates the world of a scenario; the same scenario and seed always give
/// the same world.
pub fn generate(scn: &Scenario, seed: u64) -> Result<World, WorldError> {
    let err = |message: String| WorldError {
        scenario: scn.name.clone(),
        message,
    };
    if let Some(m) = &scn.map {
        let map = crate::mapfile::read(Path::new(&m.file)).map_err(|e| err(e.to_string()))?;
        let ego_turns = scn.route.turn != crate::scenario::RouteTurn::Straight;
        let mut world =
            crate::mapfile::world_for_route(&map, scn.slipperiest_condition(), ego_turns)
                .map_err(|e| err(e.to_string()))?;
        if scn.traffic.crossing_per_km > 0.0 && world.junctions.is_empty() {
            return Err(err(
                "traffic.crossing_per_km: the map has no crossing road (no crossing_centreline feature)".into(),
            ));
        }
        if ego_turns && world.junctions.is_empty() {
            return Err(err(
                "route.turn: the map has no crossing road to turn onto (no crossing_centreline feature)".into(),
            ));
        }
        add_map_bays(&mut world, scn, map.manifest.traffic_side).map_err(err)?;
        add_work_zones(&mut world, scn);
        add_road_patches(&mut world, scn).map_err(err)?;
        world.set_ego_route(&scn.route).map_err(err)?;
        return Ok(world);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let road = &scn.road;
    let limit = road.speed_limit_kmh / 3.6;

    let (mut pts, on_ramp, rise, mut pit) = match &scn.pit {
        Some(spec) => {
            let pad = |a: Option<&crate::scenario::AreaSpec>| {
                if a.is_some() { PAD_STRAIGHT_M } else { 0.0 }
            };
            // The loading pad lies at the route's start and the dumping pad
            // at its end: on the floor and past the rim going up, the other
            // way round going down.
            let (start, end) = (
                pad(scn.loading_area.as_ref()),
                pad(scn.dumping_area.as_ref()),
            );
            let straights = match road.ramp {
                crate::scenario::RampDirection::Ascent => (start, end),
                crate::scenario::RampDirection::Descent => (end, start),
            };
            let (stations, pit) = crate::pit::centreline(
                spec,
                road.max_grade,
                road.length_m,
                ROUTE_SPACING_M,
                straights,
                &mut rng,
            )
            .map_err(err)?;
            let (pts, on_ramp) = pit_route(&stations, road, limit);
            (pts, on_ramp, spec.depth_m, Some(pit))
        }
        None => {
            // With both pads (the bays of the load-haul-dump cycle), the
            // road runs straight over each pad and its bay.
            let straight = if scn.loading_area.is_some() && scn.dumping_area.is_some() {
                PAD_STRAIGHT_M
            } else {
                0.0
            };
            let (pts, on_ramp, rise) = winding_route(&mut rng, road, limit, straight);
            (pts, on_ramp, rise, None)
        }
    };
    widen_curves(&mut pts);
    if let Some(spec) = &scn.pit {
        let widest = pts.iter().map(|p| p.half_width).fold(0.0, f64::max);
        turns_clear(&pts, 2.0 * road_reach(widest) + 2.0 * spec.bench_width_m).map_err(err)?;
    }
    // Centre the route on the terrain.
    let (mut minx, mut maxx, mut miny, mut maxy) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for p in &pts {
        minx = minx.min(p.x);
        maxx = maxx.max(p.x);
        miny = miny.min(p.y);
        maxy = maxy.max(p.y);
    }
    // The pit's rim, with a bench's room past it, lies on the terrain too.
    if let Some(p) = &pit {
        let r = p.rim_radius() + p.period;
        minx = minx.min(p.centre[0] - r);
        maxx = maxx.max(p.centre[0] + r);
        miny = miny.min(p.centre[1] - r);
        maxy = maxy.max(p.centre[1] + r);
    }
    let (load, dump) = (scn.loading_area.as_ref(), scn.dumping_area.as_ref());
    let widest = [load, dump]
        .into_iter()
        .flatten()
        .map(|a| a.half_width_m)
        .chain(pts.iter().map(|p| p.half_width))
        .fold(road.half_width_m, f64::max);
    let margin = widest + SHOULDER_M + 2.0 * BERM_HALF_BASE_M + 20.0;
    let half = scn.terrain.size_m / 2.0;
    if (maxx - minx) / 2.0 + margin > half || (maxy - miny) / 2.0 + margin > half {
        return Err(err(format!(
            "the road spans {:.0} m x {:.0} m, which does not fit terrain.size_m = {} with a {margin:.0} m margin",
            maxx - minx,
            maxy - miny,
            scn.terrain.size_m
        )));
    }
    let (cx, cy) = ((minx + maxx) / 2.0, (miny + maxy) / 2.0);
    for p in &mut pts {
        p.x -= cx;
        p.y -= cy;
    }
    if let Some(p) = &mut pit {
        p.centre = [p.centre[0] - cx, p.centre[1] - cy];
    }
    let road_line = Route { points: pts };
    let route = &road_line;
    let bounds = [-half + margin, -half + margin, half - margin, half - margin];
    let crossings: Vec<Route> = scn
        .junction
        .iter()
        .map(|j| crossing_of(route, j, bounds))
        .collect::<Result<_, _>>()
        .map_err(err)?;
    // Crossing roads meet the route's road only, each at its own junction.
    for (k, x) in crossings.iter().enumerate().skip(1) {
        if let Some(m) = (0..k).find(|&m| crate::junction::segments_meet(x, &crossings[m])) {
            return Err(err(format!(
                "junction[{k}]: its crossing road meets junction[{m}]'s; crossing roads meet only the route's road (shorten arm_m, change angle_deg or move the junctions apart)"
            )));
        }
    }

    // Terrain: natural relief, then the road cut in.
    let res = scn.terrain.resolution_m;
    let n = (scn.terrain.size_m / res).round() as usize + 1;
    let (x0, y0) = (-half, -half);
    let noise = ValueNoise { seed: rng.random() };
    let relief = scn.terrain.relief_m;
    // Around a pit, the ground lies level with its rim on average, and the
    // benched walls are cut down into it.
    let base = if pit.is_some() { rise } else { rise * 0.5 };
    let mut natural = vec![0f64; n * n];
    for iy in 0..n {
        for ix in 0..n {
            let (wx, wy) = (x0 + ix as f64 * res, y0 + iy as f64 * res);
            let ground = base + relief * noise.fbm(wx / 140.0, wy / 140.0);
            natural[iy * n + ix] = match &pit {
                Some(p) => ground.min(p.wall_z(wx, wy)),
                None => ground,
            };
        }
    }
    // Nearest centreline point within the road's footprint.
    let reach = widest + SHOULDER_M + 2.0 * BERM_HALF_BASE_M + BLEND_M;
    let mut nearest: Vec<(f64, usize)> = vec![(f64::INFINITY, 0); n * n];
    let r_cells = (reach / res).ceil() as i64;
    for (k, p) in route.points.iter().enumerate() {
        let cix = ((p.x - x0) / res).round() as i64;
        let ciy = ((p.y - y0) / res).round() as i64;
        for iy in (ciy - r_cells).max(0)..=(ciy + r_cells).min(n as i64 - 1) {
            for ix in (cix - r_cells).max(0)..=(cix + r_cells).min(n as i64 - 1) {
                let (wx, wy) = (x0 + ix as f64 * res, y0 + iy as f64 * res);
                let d = ((wx - p.x).powi(2) + (wy - p.y).powi(2)).sqrt();
                let cell = &mut nearest[iy as usize * n + ix as usize];
                if d < cell.0 {
                    *cell = (d, k);
                }
            }
        }
    }
    // Flat half width (carriageway and shoulder) at each road point: the
    // loading and dumping pads, with a taper to the road's width.
    let total = route.length();
    let flat_at = pad_flat(route, load, dump);
    let last = route.points.len() - 1;
    let dump_berm_h = road.berm_height_m.max(DUMP_BERM_MIN_M);
    // Height and surface of a cell: the road, its berms and the blend into
    // the natural ground; past the road's ends, the dump edge (a berm
    // across the pad, then the crest) or the loading face.
    let profile = |c: usize| -> (f64, Surface) {
        let (d, k) = nearest[c];
        if !d.is_finite() {
            return (natural[c], Surface::Rock);
        }
        let p = route.points[k];
        let road_z = p.z;
        let flat = flat_at[k];
        let (berm_mid, berm_end) = (flat + BERM_HALF_BASE_M, flat + 2.0 * BERM_HALF_BASE_M);
        let (gx, gy) = (x0 + (c % n) as f64 * res, y0 + (c / n) as f64 * res);
        let (wx, wy) = (gx - p.x, gy - p.y);
        let along = wx * p.heading.cos() + wy * p.heading.sin();
        let across = -wx * p.heading.sin() + wy * p.heading.cos();
        // In a pit the cut into the benched walls stands no steeper than
        // their faces.
        let blend_m = pit.as_ref().map_or(BLEND_M, |q| {
            q.blend_m(gx, gy, BLEND_M)
                .max(q.cut_blend_m(natural[c] - road_z).min(BLEND_M))
        });
        let blend = |h: f64, beyond: f64| {
            let t = smoothstep(beyond / blend_m);
            h * (1.0 - t) + natural[c] * t
        };
        // Past the pad's end, across its width and the band beside it
        // where it gives way to the side: the dump edge or the face.
        let near_end = across.abs() < berm_end + END_SIDE_BLEND_M;
        let end = if k == last && dump.is_some() && along > 0.0 && near_end {
            let top = 2.0 * BERM_HALF_BASE_M;
            Some(if along <= top {
                // Flat-topped, so its crest is its full height.
                let u = 2.0 * (1.0 - ((along - BERM_HALF_BASE_M).abs() / BERM_HALF_BASE_M));
                (road_z + dump_berm_h * smoothstep(u), Surface::Berm)
            } else {
                let drop = ((along - top) * CREST_SLOPE).min(DUMP_DROP_M);
                let toe = top + DUMP_DROP_M / CREST_SLOPE;
                (blend(road_z - drop, (along - toe).max(0.0)), Surface::Rock)
            })
        } else if k == 0 && load.is_some() && along < 0.0 && near_end {
            let rise = (-along * FACE_SLOPE).min(FACE_HEIGHT_M);
            let crest = FACE_HEIGHT_M / FACE_SLOPE;
            Some((
                blend(road_z + rise, (-along - crest).max(0.0)),
                Surface::Rock,
            ))
        } else {
            None
        };
        let side = if d <= flat {
            (road_z, Surface::Road)
        } else if d <= berm_end {
            let u = 1.0 - ((d - berm_mid).abs() / BERM_HALF_BASE_M);
            (road_z + road.berm_height_m * smoothstep(u), Surface::Berm)
        } else {
            (blend(road_z, d - berm_end), Surface::Rock)
        };
        // The end's profile runs across the pad's width and then gives way
        // to the side's over `END_SIDE_BLEND_M`: the crest and the face
        // turn the corner rather than stand as a cliff at the pad's side.
        match end {
            Some((h, surface)) => {
                let w = 1.0 - smoothstep((across.abs() - berm_end).max(0.0) / END_SIDE_BLEND_M);
                let h = h * w + side.0 * (1.0 - w);
                (h, if w >= 0.5 { surface } else { side.1 })
            }
            None => side,
        }
    };
    // A crossing road cuts through level at the junction's height: its
    // carriageway wins over the route's berms, the route's carriageway over
    // its berms, and the nearer road shapes the ground beyond both.
    // The crossing's straight centreline: its start, direction and length.
    let segments: Vec<(RoutePoint, f64, f64, f64)> = crossings
        .iter()
        .map(|x| {
            let (a, b) = (x.points[0], x.points[x.points.len() - 1]);
            let len = x.length().max(1e-9);
            (a, (b.x - a.x) / len, (b.y - a.y) / len, len)
        })
        .collect();
    // Each crossing road over the ground the ones before it left; beyond
    // the roads' berms, the nearest road shapes the ground (`best`: how far
    // beyond its berm the cell lies).
    let cut_crossing = |c: usize,
                        (main, best): ((f64, Surface), f64),
                        segment: (RoutePoint, f64, f64, f64)|
     -> ((f64, Surface), f64) {
        let (a, ux, uy, len) = segment;
        let (wx, wy) = (x0 + (c % n) as f64 * res, y0 + (c / n) as f64 * res);
        let t = ((wx - a.x) * ux + (wy - a.y) * uy).clamp(0.0, len);
        let d2 = (wx - a.x - t * ux).hypot(wy - a.y - t * uy);
        let (z, flat) = (a.z, a.half_width + SHOULDER_M);
        let (berm_mid, berm_end) = (flat + BERM_HALF_BASE_M, flat + 2.0 * BERM_HALF_BASE_M);
        if d2 <= flat {
            return ((z, Surface::Road), best);
        }
        if main.1 == Surface::Road {
            return (main, best);
        }
        if d2 <= berm_end {
            let u = 1.0 - ((d2 - berm_mid).abs() / BERM_HALF_BASE_M);
            let h = z + road.berm_height_m * smoothstep(u);
            return if main.1 == Surface::Berm && main.0 > h {
                (main, best)
            } else {
                ((h, Surface::Berm), best)
            };
        }
        if main.1 == Surface::Berm {
            return (main, best);
        }
        let beyond = d2 - berm_end;
        if beyond < best {
            let t = smoothstep(beyond / BLEND_M);
            ((z * (1.0 - t) + natural[c] * t, Surface::Rock), beyond)
        } else {
            (main, best)
        }
    };
    let with_crossing = |c: usize| -> (f64, Surface) {
        let (d, k) = nearest[c];
        let main_beyond = if d.is_finite() {
            d - (flat_at[k] + 2.0 * BERM_HALF_BASE_M)
        } else {
            f64::INFINITY
        };
        segments
            .iter()
            .fold((profile(c), main_beyond), |acc, &segment| {
                cut_crossing(c, acc, segment)
            })
            .0
    };
    let (mut heights, mut surface): (Vec<f32>, Vec<Surface>) = (0..n * n)
        .map(|c| {
            let (h, s) = with_crossing(c);
            (h as f32, s)
        })
        .unzip();
    let stockpiles = add_stockpiles(
        &mut heights,
        &mut surface,
        (n, res, x0, y0),
        route,
        &crossings,
        scn,
    )
    .map_err(err)?;
    // The route's berms stop where the crossing road's flat passes, on
    // each side it has an arm (at an angle, the two sides' gaps are
    // shifted along).
    let junction_at: Vec<RoutePoint> = scn.junction.iter().map(|j| route.at(j.s_m)).collect();
    let mut berm_gaps: [Vec<(f64, f64)>; 2] = [Vec::new(), Vec::new()];
    for ((x, at), j) in crossings.iter().zip(&junction_at).zip(&scn.junction) {
        let theta = x.points[0].heading - at.heading;
        let sides: &[(usize, f64)] = match j.arms {
            crate::scenario::JunctionArms::Both => &[(0, 1.0), (1, -1.0)],
            crate::scenario::JunctionArms::Left => &[(0, 1.0)],
            crate::scenario::JunctionArms::Right => &[(1, -1.0)],
        };
        for &(side, sign) in sides {
            let (lo, hi) = berm_gap(
                sign,
                at.half_width + SHOULDER_M,
                x.points[0].half_width + SHOULDER_M,
                theta,
            );
            berm_gaps[side].push((at.s + lo, at.s + hi));
        }
    }
    let mut regions = road_regions(
        &road_line,
        &on_ramp,
        &flat_at,
        &berm_gaps,
        road.speed_limit_kmh,
        road.ramp_speed_limit_kmh
            .map(|k| k.min(road.speed_limit_kmh)),
    );
    regions.extend(stockpiles);
    for (k, ((x, at), j)) in crossings
        .iter()
        .zip(&junction_at)
        .zip(&scn.junction)
        .enumerate()
    {
        let (ring, _) = box_of(at, x);
        // The first junction's regions keep their plain names.
        let prefix = if k == 0 {
            String::new()
        } else {
            format!("junction-{}/", k + 1)
        };
        regions.extend(crossing_regions(
            x,
            at,
            at.half_width,
            road.speed_limit_kmh,
            road.berm_height_m > 0.0,
            &prefix,
        ));
        regions.push(Region {
            id: format!("junction-{}", k + 1),
            kind: RegionKind::Intersection,
            rings: vec![ring],
            speed_limit_kmh: Some(j.speed_limit_kmh.min(road.speed_limit_kmh)),
        });
    }
    let mut fixtures = Vec::new();
    let ego_side = road.traffic_side.forward_lateral();
    let place = |s: f64, lateral: f64| {
        let p = road_line.at(s);
        let [x, y] = p.beside(lateral);
        [x, y, p.z]
    };
    if let Some(a) = load {
        regions.push(area_region(
            "loading-area",
            RegionKind::Loading,
            &road_line,
            0.0,
            a,
        ));
        // The excavator at the face, across from the ego's lane, facing the
        // face (unless a wheel loader loads: the bays bring it); an empty
        // truck queued behind it for the next load, clear of the oncoming
        // lane.
        let h = road_line.at(0.0).heading;
        let beside = -ego_side * shovel_lateral(a, road);
        if a.loader == crate::scenario::LoadingTool::Shovel {
            fixtures.push(Fixture {
                kind: crate::traffic::MachineKind::Excavator,
                base: place(SHOVEL_S_M, beside),
                heading: h + std::f64::consts::PI,
            });
        }
        fixtures.push(Fixture {
            kind: crate::traffic::MachineKind::HaulTruck,
            base: place(QUEUED_TRUCK_S_M, beside),
            heading: h + std::f64::consts::PI,
        });
    }
    if let Some(a) = dump {
        regions.push(area_region(
            "dumping-area",
            RegionKind::Dumping,
            &road_line,
            total - a.length_m,
            a,
        ));
        // The dump-edge berm across the pad's end.
        let p = route.points[last];
        let (c, s) = (p.heading.cos(), p.heading.sin());
        let w = flat_at[last] + 2.0 * BERM_HALF_BASE_M;
        let corner = |al: f64, ac: f64| [p.x + al * c - ac * s, p.y + al * s + ac * c];
        let top = 2.0 * BERM_HALF_BASE_M;
        regions.push(Region {
            id: "dump-edge-berm".into(),
            kind: RegionKind::Berm,
            rings: vec![vec![
                corner(0.0, -w),
                corner(top, -w),
                corner(top, w),
                corner(0.0, w),
            ]],
            speed_limit_kmh: None,
        });
    }
    if let Some(q) = &pit {
        regions.push(pit_wall_region(q));
    }
    let regions = Regions::new(regions);
    // Route points in an area or a junction take its limit.
    let mut road_line = road_line;
    let mut crossings = crossings;
    let area_limit = |p: &mut RoutePoint| {
        if let Some(k) = regions
            .at(p.x, p.y)
            .filter(|r| {
                matches!(
                    r.kind,
                    RegionKind::Loading | RegionKind::Dumping | RegionKind::Intersection
                )
            })
            .and_then(|r| r.speed_limit_kmh)
        {
            p.speed_limit = p.speed_limit.min(k / 3.6);
        }
    };
    road_line.points.iter_mut().for_each(&area_limit);
    for x in &mut crossings {
        x.points.iter_mut().for_each(&area_limit);
    }
    // The route starts a stand-off from the face and ends at the dump point,
    // a truck's front overhang and a margin short of the dump-edge berm.
    // The full road, for the bays on the pads beyond the route's ends.
    let full_road = road_line.clone();
    let cut_start = if load.is_some() { LOAD_STANDOFF_M } else { 0.0 };
    let cut_end = if dump.is_some() { DUMP_STANDOFF_M } else { 0.0 };
    if cut_start > 0.0 || cut_end > 0.0 {
        let (a, b) = (cut_start, total - cut_end);
        road_line
            .points
            .retain(|p| p.s >= a - 1e-9 && p.s <= b + 1e-9);
        for p in &mut road_line.points {
            p.s -= a;
        }
    }
    let mut lanes = lanes_of(&road_line, road.traffic_side).to_vec();
    let mut junctions = Vec::new();
    let many = scn.junction.len() > 1;
    for (k, ((x, at), j)) in crossings
        .into_iter()
        .zip(junction_at)
        .zip(&scn.junction)
        .enumerate()
    {
        let naming = if j.arms == crate::scenario::JunctionArms::Both {
            SCENARIO_CROSSROADS
        } else {
            SCENARIO_TEE
        };
        let plan = JunctionPlan {
            id: format!("junction-{}", k + 1),
            at,
            crossing: x,
            tee: j.arms != crate::scenario::JunctionArms::Both,
            turn_share: j.turn_share(),
            priority_road: j.priority.road(),
            // Turns start where a truck can brake for the box on the
            // slipperiest stretch of the road.
            condition: scn.slipperiest_condition(),
            // `junction[1].s_m` where there are several.
            naming: if many { naming.of_junction(k) } else { naming },
            // The junction where the route turns (`route.junction`, or the
            // first).
            ego_turns: scn.route.turn != crate::scenario::RouteTurn::Straight
                && scn
                    .route
                    .junction
                    .as_ref()
                    .map_or(k == 0, |id| *id == format!("junction-{}", k + 1)),
            uphill_first: j.uphill_first,
        };
        junctions.push(add_junction(&mut lanes, &road_line, road.traffic_side, plan).map_err(err)?);
    }
    let mut world = World {
        regions,
        fixtures,
        junctions,
        terrain: Terrain {
            n,
            res,
            x0,
            y0,
            heights,
            surface,
            condition: Vec::new(),
        },
        lanes,
        road: road_line,
        region_conditions: Vec::new(),
        bays: Vec::new(),
        bay_error: None,
        loader: None,
        pit,
        origin_m: [0.0, 0.0],
        epsg: None,
        ego_route: Route { points: Vec::new() },
        ego_legs: Vec::new(),
    };
    if let (Some(a), Some(_)) = (load, dump) {
        add_bays(&mut world, &full_road, &flat_at, a, road, ego_side, None).map_err(err)?;
    }
    add_work_zones(&mut world, scn);
    add_road_patches(&mut world, scn).map_err(err)?;
    world.set_ego_route(&scn.route).map_err(err)?;
    Ok(world)
}

/// The scenario's stretches of road in another condition
/// (`[[road_patch]]`): every road node whose nearest centreline point lies
/// in a stretch, within the carriageway and its shoulders there.
fn add_road_patches(world: &mut World, scn: &Scenario) -> Result<(), String> {
    if scn.road_patch.is_empty() {
        return Ok(());
    }
    let t = &mut world.terrain;
    let road = &world.road;
    // The route is shorter than the road where pads' stand-offs cut it.
    for (i, z) in scn.road_patch.iter().enumerate() {
        if z.s_m + 5.0 > road.length() {
            return Err(format!(
                "road_patch[{i}].s_m = {}: the route is {:.0} m long (the loading and dumping pads' stand-offs shorten the road), so the stretch would not lie on it",
                z.s_m,
                road.length()
            ));
        }
    }
    // Over a map's regions' own conditions.
    t.condition.resize(t.n * t.n, None);
    for z in &scn.road_patch {
        let (a, b) = (z.s_m, (z.s_m + z.length_m).min(road.length()));
        // The nodes round the stretch's centreline points.
        let reach = road.points.iter().map(|p| p.half_width).fold(0.0, f64::max) + SHOULDER_M;
        // Points `reach / 2` apart: a node of the stretch lies within 1.2
        // `reach` of one of them.
        let mut s = a;
        while s <= b + reach / 2.0 {
            let p = road.at(s.min(b));
            let at = (s.min(b) / ROUTE_SPACING_M) as usize;
            let r = (1.2 * reach / t.res).ceil() as i64;
            let (cx, cy) = (
                ((p.x - t.x0) / t.res).round() as i64,
                ((p.y - t.y0) / t.res).round() as i64,
            );
            for iy in (cy - r).max(0)..=(cy + r).min(t.n as i64 - 1) {
                for ix in (cx - r).max(0)..=(cx + r).min(t.n as i64 - 1) {
                    let k = iy as usize * t.n + ix as usize;
                    if t.surface[k] != Surface::Road || t.condition[k] == Some(z.condition) {
                        continue;
                    }
                    let (x, y) = (t.x0 + ix as f64 * t.res, t.y0 + iy as f64 * t.res);
                    // Within 1.2 `reach` of the stretch's point `p`.
                    let window = (1.2 * reach / ROUTE_SPACING_M).ceil() as usize + 2;
                    let pr = road.project_within(x, y, Some(at), window, window);
                    let edge = road.points[pr.index].half_width + SHOULDER_M;
                    if (a..=b).contains(&pr.s) && pr.lateral.abs() <= edge {
                        t.condition[k] = Some(z.condition);
                    }
                }
            }
            s += reach / 2.0;
        }
    }
    Ok(())
}

/// The loading and dumping bays of a road with both pads (`bay.rs`): the
/// machines' cycle turns there. The truck queued at the shovel becomes the
/// one being loaded at the loading spot (the traffic's); a pad too small
/// for a bay leaves the world without bays. A wheel loader asked for must
/// fit: without room for it the error names the pad.
fn add_bays(
    world: &mut World,
    full_road: &Route,
    flat_at: &[f64],
    load: &crate::scenario::AreaSpec,
    road: &crate::scenario::RoadSpec,
    ego_side: f64,
    shovel_at: Option<([f64; 2], f64)>,
) -> Result<(), String> {
    let truck = crate::traffic::MachineKind::HaulTruck.spec();
    let shovel = crate::traffic::MachineKind::Excavator.spec();
    let terrain = &world.terrain;
    let height = |x: f64, y: f64| terrain.height_at(x, y);
    let site = crate::bay::Site {
        road: full_road,
        flat: flat_at,
        lanes: &world.lanes,
        side: -ego_side,
        truck: (truck.length_m, truck.width_m),
        height: &height,
    };
    // Where the shovel stands: given (a map's), or where a generated
    // scene puts it.
    let (centre, shovel_lat) = shovel_at.unwrap_or_else(|| {
        let lat = shovel_lateral(load, road);
        (full_road.at(SHOVEL_S_M).beside(-ego_side * lat), lat)
    });
    let swing = (shovel.length_m / 2.0).hypot(shovel.width_m / 2.0);
    let dump = crate::bay::dumping(&site, full_road.length(), road.half_width_m / 2.0);
    let load = match load.loader {
        crate::scenario::LoadingTool::Shovel => {
            crate::bay::shovel_loading(&site, (centre, swing), shovel_lat).map(|b| (b, None))
        }
        crate::scenario::LoadingTool::WheelLoader => {
            let l = crate::traffic::MachineKind::WheelLoader.spec();
            match (
                crate::bay::loader::loading(&site, (l.length_m, l.width_m)),
                &dump,
            ) {
                (Ok((b, w)), Ok(_)) => Ok((b, Some(w))),
                (fit, dump) => {
                    let why = fit.err().or_else(|| dump.clone().err()).unwrap_or_default();
                    return Err(format!(
                        "loading_area.loader: the wheel loader's bay does not fit the pads \
                         ({why}); widen loading_area.half_width_m (a Cat 994K-class loader \
                         works its V beside the truck on about 36 m or more) or the dumping area"
                    ));
                }
            }
        }
    };
    match (load, dump) {
        (Ok((l, work)), Ok(d)) => {
            // A generated scene's truck queued at the shovel is the bay's
            // now (a map's trucks stand where it put them).
            if shovel_at.is_none() {
                world
                    .fixtures
                    .retain(|f| f.kind != crate::traffic::MachineKind::HaulTruck);
            }
            world.bays = vec![l, d];
            world.loader = work;
        }
        (l, d) => {
            let why = l.err().or(d.err()).unwrap_or_default();
            world.bay_error = Some(why);
        }
    }
    Ok(())
}

/// Flat half width (carriageway and shoulder) at each point of `road`: the
/// loading pad at its start and the dumping pad at its end, each with a
/// taper to the road's width.
fn pad_flat(
    road: &Route,
    load: Option<&crate::scenario::AreaSpec>,
    dump: Option<&crate::scenario::AreaSpec>,
) -> Vec<f64> {
    let total = road.length();
    let widen = |from_end: f64, a: &crate::scenario::AreaSpec, hw: f64| {
        let u = ((from_end - a.length_m) / AREA_TAPER_M).clamp(0.0, 1.0);
        a.half_width_m + (hw - a.half_width_m) * u
    };
    road.points
        .iter()
        .map(|p| {
            let mut hw = p.half_width;
            if let Some(a) = load {
                hw = hw.max(widen(p.s, a, p.half_width));
            }
            if let Some(a) = dump {
                hw = hw.max(widen(total - p.s, a, p.half_width));
            }
            hw + SHOULDER_M
        })
        .collect()
}

/// The load-haul-dump cycle's bays on a map's pads (`[loading_area]` and
/// `[dumping_area]` in a scenario on a map): the road centreline is the
/// route, which starts `LOAD_STANDOFF_M` short of the loading face and ends
/// `DUMP_STANDOFF_M` short of the dump edge, as a generated one does, so
/// the pads' road runs on straight from its ends by those lengths. The face
/// shovel is the map's excavator on the loading pad (unless a wheel loader
/// loads). Bays that do not fit the map's pads are an error naming the
/// area.
fn add_map_bays(
    world: &mut World,
    scn: &Scenario,
    side: crate::scenario::TrafficSide,
) -> Result<(), String> {
    let (Some(load), Some(dump)) = (&scn.loading_area, &scn.dumping_area) else {
        return Ok(());
    };
    let route = &world.road.points;
    let (first, last) = (route[0], route[route.len() - 1]);
    let straight = |from: RoutePoint, d: f64| RoutePoint {
        x: from.x + d * from.heading.cos(),
        y: from.y + d * from.heading.sin(),
        ..from
    };
    let before = (LOAD_STANDOFF_M / ROUTE_SPACING_M).round() as usize;
    let after = (DUMP_STANDOFF_M / ROUTE_SPACING_M).round() as usize;
    // One polyline, resampled: the route's own last spacing may be short.
    let joined: Vec<RoutePoint> = (1..=before)
        .rev()
        .map(|k| straight(first, -(k as f64) * ROUTE_SPACING_M))
        .chain(route.iter().copied())
        .chain((1..=after).map(|k| straight(last, k as f64 * ROUTE_SPACING_M)))
        .collect();
    let full_road = Route {
        points: resample(&joined),
    };
    // The cycle's trucks take no junction's turns yet (as on a generated
    // road with both pads).
    if world.junctions.iter().any(|j| j.turn_share > 0.0) {
        return Err(
            "loading_area and dumping_area: the load-haul-dump cycle's trucks take no \
             junction's turns yet, and the map's crossing road is a T-junction or has a \
             turn_share"
                .into(),
        );
    }
    let flat_at = pad_flat(&full_road, Some(load), Some(dump));
    let narrowest = route
        .iter()
        .map(|p| p.half_width)
        .fold(f64::INFINITY, f64::min);
    let road = crate::scenario::RoadSpec {
        half_width_m: narrowest,
        traffic_side: side,
        ..scn.road.clone()
    };
    let ego_side = side.forward_lateral();
    // The face shovel: the map's excavator nearest the face, on the pad.
    let shovel = if load.loader == crate::scenario::LoadingTool::Shovel {
        let face = full_road.points[0];
        let on_pad = world
            .fixtures
            .iter()
            .filter(|f| f.kind == crate::traffic::MachineKind::Excavator)
            .map(|f| (f, full_road.project(f.base[0], f.base[1], None)))
            .filter(|(_, pr)| pr.s <= load.length_m && pr.lateral.abs() <= load.half_width_m)
            .min_by(|a, b| {
                let d = |f: &Fixture| (f.base[0] - face.x).hypot(f.base[1] - face.y);
                d(a.0).total_cmp(&d(b.0))
            });
        let Some((f, pr)) = on_pad else {
            return Err(
                "loading_area: the map has no excavator on its loading pad to load the trucks \
                 (a machine feature with machine = \"excavator\" within loading_area.length_m \
                 of the face and loading_area.half_width_m of the centreline), or set \
                 loader = \"wheel-loader\""
                    .into(),
            );
        };
        if pr.lateral * ego_side > 0.0 {
            return Err(
                "loading_area: the map's excavator stands on the ego's side of the pad; the \
                 trucks are loaded across from the lane they arrive in, beside the lane that \
                 leaves"
                    .into(),
            );
        }
        Some(([f.base[0], f.base[1]], pr.lateral.abs()))
    } else {
        None
    };
    add_bays(world, &full_road, &flat_at, load, &road, ego_side, shovel)?;
    match world.bay_error.take() {
        Some(why) => Err(format!(
            "loading_area and dumping_area: the load-haul-dump cycle's bays do not fit the \
             map's pads ({why}); widen the pads in the DEM and the regions, or give the areas' \
             length_m and half_width_m as drawn"
        )),
        None => Ok(()),
    }
}

/// The face shovel stands this far from the face (m along the road), its
/// queued truck this far.
const SHOVEL_S_M: f64 = 8.0;
const QUEUED_TRUCK_S_M: f64 = 32.0;

/// How far the face shovel stands from the road's centreline (m), on the
/// side of the lane that comes back to the pad.
fn shovel_lateral(load: &crate::scenario::AreaSpec, road: &crate::scenario::RoadSpec) -> f64 {
    (load.half_width_m - 10.0).max(road.half_width_m + 6.0)
}

/// Straight road at each end of a road with both pads (m): the pad, its
/// taper and the bay's branch and merge points.
const PAD_STRAIGHT_M: f64 = 100.0;

/// Length over which a loading or dumping pad narrows to the road (m).
const AREA_TAPER_M: f64 = 20.0;
/// A dump-edge berm is at least half a haul truck's tyre high (m).
const DUMP_BERM_MIN_M: f64 = 1.8;
/// How far the ground drops past the dump edge (m), and how steeply: the
/// tipped material stands at its angle of repose, about 37 degrees
/// (slope 0.75; broken rock rests at 35 to 40).
const DUMP_DROP_M: f64 = 12.0;
const CREST_SLOPE: f64 = 0.75;
/// Width beside a pad over which the dump crest and the loading face give
/// way to the ground at the pad's sides (m): a 12 m step across it is
/// under 45 degrees at its steepest.
const END_SIDE_BLEND_M: f64 = 20.0;
/// Height and steepness of the loading face behind the loading area.
const FACE_HEIGHT_M: f64 = 12.0;
const FACE_SLOPE: f64 = 3.0;
/// The route starts this far from the loading face (m).
pub const LOAD_STANDOFF_M: f64 = 20.0;
/// The route's goal (the truck's rear axle) is this far short of the
/// dump-edge berm's toe (m): the front overhang (9.45 m) and a margin.
pub const DUMP_STANDOFF_M: f64 = 14.0;

/// The region of a loading or dumping pad: `a.length_m` of road from road
/// distance `from`, `a.half_width_m` to each side.
fn area_region(
    id: &str,
    kind: RegionKind,
    road: &Route,
    from: f64,
    a: &crate::scenario::AreaSpec,
) -> Region {
    let line: Vec<(f64, f64, f64)> = road
        .points
        .iter()
        .filter(|p| p.s >= from - 1e-9 && p.s <= from + a.length_m + 1e-9)
        .step_by(REGION_VERTEX_M)
        .map(|p| (p.x, p.y, p.heading))
        .collect();
    Region {
        id: id.into(),
        kind,
        rings: vec![strip(&line, a.half_width_m, -a.half_width_m)],
        speed_limit_kmh: Some(a.speed_limit_kmh),
    }
}

/// Length of the cone taper that closes the lane ahead of a work zone (m).
pub const WORK_ZONE_TAPER_M: f64 = 30.0;
/// Length of the taper that opens it again after the zone (m).
const WORK_ZONE_EXIT_M: f64 = 15.0;
/// How far into the closed lane the line of cones stands from the road's
/// centreline (m): clear of the open lane, so oncoming traffic never stops
/// for it.
const CONE_LINE_M: f64 = 0.6;
/// Cone spacing along tapers and along the line (m).
const TAPER_CONE_M: f64 = 3.0;
const LINE_CONE_M: f64 = 5.0;

/// Adds the scenario's work zones: each a `work_zone` region over the
/// ego's lane (from the chain of cones to the carriageway's edge) and the
/// cones that mark it.
fn add_work_zones(world: &mut World, scn: &Scenario) {
    if scn.work_zone.is_empty() {
        return;
    }
    let side = scn.road.traffic_side.forward_lateral();
    let at = |s: f64, lateral: f64| {
        let p = world.road.at(s);
        let [x, y] = p.beside(lateral);
        [x, y, p.z]
    };
    let mut regions = world.regions.all().to_vec();
    for (k, z) in scn.work_zone.iter().enumerate() {
        let (a, b) = (z.s_m, z.s_m + z.length_m);
        // The carriageway's edge, which widens on curves.
        let edge_at = |s: f64| side * (world.road.at(s).half_width - 1.0);
        let line = side * CONE_LINE_M;
        // Cones as (s, lateral): taper in, the line, taper out.
        let mut chain: Vec<(f64, f64)> = Vec::new();
        let taper = |from: f64, len: f64, l0: f64, l1: f64, chain: &mut Vec<(f64, f64)>| {
            let n = (len / TAPER_CONE_M).round().max(1.0) as usize;
            for i in 0..n {
                let t = i as f64 / n as f64;
                chain.push((from + t * len, l0 + t * (l1 - l0)));
            }
        };
        taper(
            a - WORK_ZONE_TAPER_M,
            WORK_ZONE_TAPER_M,
            edge_at(a - WORK_ZONE_TAPER_M),
            line,
            &mut chain,
        );
        let n = (z.length_m / LINE_CONE_M).round().max(1.0) as usize;
        for i in 0..n {
            chain.push((a + i as f64 * z.length_m / n as f64, line));
        }
        let exit_edge = edge_at(b + WORK_ZONE_EXIT_M);
        taper(b, WORK_ZONE_EXIT_M, line, exit_edge, &mut chain);
        chain.push((b + WORK_ZONE_EXIT_M, exit_edge));
        world.fixtures.extend(chain.iter().map(|&(s, l)| Fixture {
            kind: crate::traffic::MachineKind::Cone,
            base: at(s, l),
            heading: 0.0,
        }));
        // The region: along the cones, back along the carriageway's edge.
        let mut ring: Vec<[f64; 2]> = chain
            .iter()
            .map(|&(s, l)| world.road.at(s).beside(l))
            .collect();
        let (s0, s1) = (a - WORK_ZONE_TAPER_M, b + WORK_ZONE_EXIT_M);
        let steps = ((s1 - s0) / REGION_VERTEX_M as f64).ceil() as usize;
        for i in (0..=steps).rev() {
            let s = s0 + (s1 - s0) * i as f64 / steps as f64;
            let p = world.road.at(s);
            ring.push(p.beside(side * p.half_width));
        }
        regions.push(Region {
            id: format!("work-zone-{}", k + 1),
            kind: RegionKind::WorkZone,
            rings: vec![ring],
            speed_limit_kmh: None,
        });
    }
    world.regions = Regions::new(regions);
}

/// Spacing of region polygon vertices along the road (m): the chord of a
/// 60 m bend over 2 m strays 8 mm from the arc.
const REGION_VERTEX_M: usize = 2;

/// Vertices of the pit wall region's circles: one every 2 degrees, within
/// 4 cm of the circle on a 230 m rim.
const PIT_WALL_VERTICES: usize = 180;

/// The pit's benched walls (`pit-wall`): the ring from the toe of the
/// lowest face to the rim at the ramp's head, the floor its hole. The ramp,
/// its berms and the pads, of higher priority, cut through it.
fn pit_wall_region(pit: &crate::pit::Pit) -> Region {
    let circle = |r: f64| -> Vec<[f64; 2]> {
        (0..PIT_WALL_VERTICES)
            .map(|i| {
                let a = i as f64 * std::f64::consts::TAU / PIT_WALL_VERTICES as f64;
                [pit.centre[0] + r * a.cos(), pit.centre[1] + r * a.sin()]
            })
            .collect()
    };
    Region {
        id: "pit-wall".into(),
        kind: RegionKind::PitWall,
        rings: vec![circle(pit.rim_radius()), circle(pit.floor_toe_radius())],
        speed_limit_kmh: None,
    }
}

/// The regions of a generated road: its carriageway (`road-carriageway`),
/// each ramp (`ramp-<k>`, where `on_ramp` holds, capped half a route step
/// beyond its first and last points so the route's own points are never on
/// its boundary) and the berms along both edges (`berm-left`, `berm-right`).
fn road_regions(
    road: &Route,
    on_ramp: &[bool],
    flat_at: &[f64],
    berm_gaps: &[Vec<(f64, f64)>; 2],
    limit_kmh: f64,
    ramp_limit_kmh: Option<f64>,
) -> Vec<Region> {
    let pts = &road.points;
    let sparse = |range: std::ops::RangeInclusive<usize>| -> Vec<RoutePoint> {
        let (a, b) = (*range.start(), *range.end());
        let mut v: Vec<_> = (a..=b).step_by(REGION_VERTEX_M).map(|i| pts[i]).collect();
        if (b - a) % REGION_VERTEX_M != 0 {
            v.push(pts[b]);
        }
        v
    };
    // The carriageway's edges, which widen on curves.
    let carriageway = |line: &[RoutePoint]| -> Vec<[f64; 2]> {
        let mut ring: Vec<[f64; 2]> = line.iter().map(|p| p.beside(p.half_width)).collect();
        ring.extend(line.iter().rev().map(|p| p.beside(-p.half_width)));
        ring
    };
    let last = pts.len().saturating_sub(1);
    let mut out = vec![Region {
        id: "road-carriageway".into(),
        kind: RegionKind::HaulRoad,
        rings: vec![carriageway(&sparse(0..=last))],
        speed_limit_kmh: Some(limit_kmh),
    }];
    let mut i = 0;
    while i < on_ramp.len() {
        if !on_ramp[i] {
            i += 1;
            continue;
        }
        let start = i;
        while i + 1 < on_ramp.len() && on_ramp[i + 1] {
            i += 1;
        }
        let cap = |p: &RoutePoint, ds: f64| RoutePoint {
            x: p.x + ds * p.heading.cos(),
            y: p.y + ds * p.heading.sin(),
            ..*p
        };
        let mut line = vec![cap(&pts[start], -0.5 * ROUTE_SPACING_M)];
        line.extend(sparse(start..=i));
        line.push(cap(&pts[i], 0.5 * ROUTE_SPACING_M));
        out.push(Region {
            id: format!("ramp-{}", out.len()),
            kind: RegionKind::Ramp,
            rings: vec![carriageway(&line)],
            speed_limit_kmh: ramp_limit_kmh,
        });
        i += 1;
    }
    // Berms stand beyond the flat width, which widens on pads, and stop
    // where a crossing road passes (one ring per stretch between gaps).
    let idx: Vec<usize> = (0..=last).step_by(REGION_VERTEX_M).chain([last]).collect();
    for (side, (id, sign)) in [("berm-left", 1.0), ("berm-right", -1.0)]
        .into_iter()
        .enumerate()
    {
        let gap = |i: usize| {
            berm_gaps[side]
                .iter()
                .any(|&(a, b)| (a..=b).contains(&pts[i].s))
        };
        let mut runs: Vec<Vec<usize>> = vec![Vec::new()];
        for &i in &idx {
            if gap(i) {
                if runs.last().is_some_and(|r| !r.is_empty()) {
                    runs.push(Vec::new());
                }
            } else if let Some(r) = runs.last_mut() {
                r.push(i);
            }
        }
        runs.retain(|r| r.len() >= 2);
        let at = |i: usize, off: f64| pts[i].beside(sign * (flat_at[i] + off));
        let rings = runs
            .iter()
            .map(|run| {
                let mut ring: Vec<[f64; 2]> = run.iter().map(|&i| at(i, 0.0)).collect();
                ring.dedup();
                let mut back: Vec<[f64; 2]> = run
                    .iter()
                    .rev()
                    .map(|&i| at(i, 2.0 * BERM_HALF_BASE_M))
                    .collect();
                back.dedup();
                ring.extend(back);
                ring
            })
            .collect();
        out.push(Region {
            id: id.into(),
            kind: RegionKind::Berm,
            rings,
            speed_limit_kmh: None,
        });
    }
    out
}

/// The crossing road of a junction at road point `j`: straight and level,
/// as wide as the route's road, its arms stopped short of the terrain's
/// edge (`bounds`) and of the route's road.
fn crossing_of(
    road: &Route,
    spec: &crate::scenario::JunctionSpec,
    bounds: [f64; 4],
) -> Result<Route, String> {
    let at = road.at(spec.s_m);
    let probe = |s: f64| road.at(s).z;
    // Level over the box and a truck's length and more each side: the
    // crossing road is cut in flat at the junction's height.
    let box_reach = 2.0 * at.half_width + 30.0;
    let (lo, hi) = (-10..=10)
        .map(|k| probe(spec.s_m + box_reach * f64::from(k) / 10.0))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), z| {
            (lo.min(z), hi.max(z))
        });
    let rise = hi - lo;
    if rise > 0.05 {
        return Err(format!(
            "junction.s_m = {} is on the ramp (the road rises {rise:.1} m within {box_reach:.0} m of it): put it before 25 % or after 75 % of road.length_m, or set road.max_grade = 0",
            spec.s_m
        ));
    }
    let clearance = at.half_width + 2.0 * (SHOULDER_M + 2.0 * BERM_HALF_BASE_M) + 20.0;
    let arms = match spec.arms {
        crate::scenario::JunctionArms::Both => [true, true],
        crate::scenario::JunctionArms::Left => [false, true],
        crate::scenario::JunctionArms::Right => [true, false],
    };
    crate::junction::crossing_road(
        road,
        &at,
        spec.angle_deg.to_radians(),
        spec.arm_m,
        arms,
        bounds,
        clearance,
    )
}

/// Radii a junction's turns try, widest first (m); the last is the
/// tightest a haul truck turns with a margin (`bay::MIN_RADIUS_M`).
const TURN_RADII_M: [f64; 6] = [30.0, 26.0, 22.0, 19.0, 16.0, crate::bay::MIN_RADIUS_M];

/// Ids of a crossroads' turns, by the lane they leave and the lane they
/// join (`forward`, `reverse`, `crossing-a`, `crossing-b`).
const CROSSROADS_TURNS: [(&str, usize, usize); 8] = [
    ("turn-forward-crossing-a", 0, 2),
    ("turn-forward-crossing-b", 0, 3),
    ("turn-reverse-crossing-a", 1, 2),
    ("turn-reverse-crossing-b", 1, 3),
    ("turn-crossing-a-forward", 2, 0),
    ("turn-crossing-a-reverse", 2, 1),
    ("turn-crossing-b-forward", 3, 0),
    ("turn-crossing-b-reverse", 3, 1),
];

/// A T-junction's turns, the same way.
const TEE_TURNS: [(&str, usize, usize); 4] = [
    ("turn-stem-forward", 2, 0),
    ("turn-stem-reverse", 2, 1),
    ("turn-forward-stem", 0, 3),
    ("turn-reverse-stem", 1, 3),
];

/// Which of a junction's turns are built.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Turns {
    /// None: its traffic goes straight on.
    None,
    /// Only those off the forward lane that fit: the ego's route turns
    /// there, but no machine does.
    Ego,
    /// Every one.
    All,
}

/// The lanes of a junction's crossing road and its turns, to go after the
/// route road's `road_lanes` (`forward`, `reverse`). At a crossroads
/// (`tee` false) they are `crossing-a` and `crossing-b`, through the box,
/// then, with `turns`, the turns from each lane onto the other road's
/// lanes. At a T-junction they are `stem-in` (towards the road) and
/// `stem-out`, both stopped at the box (`ring`), then the turns from
/// `stem-in` onto each road lane and from each road lane into `stem-out`.
/// Each turn takes the widest radius in [`TURN_RADII_M`] at which a haul
/// truck on it keeps its wheels on flat ground: on the crossing road's
/// flat (around its centreline `crossing`) or the road's
/// (`on_road_flat`).
fn junction_lanes(
    ring: &[[f64; 2]],
    crossing_lanes: [Lane; 2],
    road_lanes: &[Lane],
    crossing: &Route,
    on_road_flat: &dyn Fn(f64, f64) -> bool,
    (tee, turns, truck_decel): (bool, Turns, f64),
    naming: &JunctionNaming,
) -> Result<Vec<Lane>, String> {
    let inside = |p: &RoutePoint| crate::regions::ring_contains(ring, p.x, p.y);
    let [a, b] = crossing_lanes;
    let (mut first, mut second) = (a, b);
    if tee {
        let centre = crossing
            .points
            .iter()
            .fold([0.0, 0.0], |c, p| if inside(p) { [p.x, p.y] } else { c });
        let towards = |l: &Lane| {
            let (a, b) = (l.path.points[0], l.path.points[l.path.points.len() - 1]);
            (b.x - centre[0]).hypot(b.y - centre[1]) < (a.x - centre[0]).hypot(a.y - centre[1])
        };
        if !towards(&first) {
            std::mem::swap(&mut first, &mut second);
        }
        // The arm's lanes stop where they enter the box, and start where
        // they leave it.
        let keep = |path: &Route, before_box: bool| -> Route {
            let pts: Vec<RoutePoint> = if before_box {
                path.points
                    .iter()
                    .take_while(|p| !inside(p))
                    .copied()
                    .collect()
            } else {
                let mut v: Vec<RoutePoint> = path
                    .points
                    .iter()
                    .rev()
                    .take_while(|p| !inside(p))
                    .copied()
                    .collect();
                v.reverse();
                v
            };
            Route {
                points: if pts.len() < 2 { pts } else { resample(&pts) },
            }
        };
        first.path = keep(&first.path, true);
        second.path = keep(&second.path, false);
        if first.path.points.len() < 2 || second.path.points.len() < 2 {
            return Err(format!(
                "{}: the crossing road's arm lies within the junction's box: {}",
                naming.arm_room, naming.room_hint
            ));
        }
        (first.id, second.id) = ("stem-in", "stem-out");
    }
    let mut lanes: Vec<Lane> = road_lanes[..2].to_vec();
    lanes.extend([first, second]);
    let mut out: Vec<Lane> = lanes[2..].to_vec();
    if turns == Turns::None {
        return Ok(out);
    }
    let (ax, ay) = (crossing.points[0].x, crossing.points[0].y);
    let end = crossing.points[crossing.points.len() - 1];
    let len = crossing.length().max(1e-9);
    let (ux, uy) = ((end.x - ax) / len, (end.y - ay) / len);
    let crossing_flat = crossing.points[0].half_width + SHOULDER_M;
    let on_flat = |x: f64, y: f64| {
        let t = ((x - ax) * ux + (y - ay) * uy).clamp(0.0, len);
        (x - ax - t * ux).hypot(y - ay - t * uy) <= crossing_flat || on_road_flat(x, y)
    };
    let truck = crate::traffic::MachineKind::HaulTruck.spec();
    // The truck's corners and the middles of its sides, 0.3 m out.
    let (length, width) = (truck.length_m, truck.width_m + 0.6);
    let fits = |path: &Route| {
        path.points.iter().all(|p| {
            let corners = crate::bay::footprint(p.x, p.y, p.heading, length, width);
            let sides = crate::bay::footprint(p.x, p.y, p.heading, 0.0, width);
            corners.iter().chain(&sides).all(|&[x, y]| on_flat(x, y))
        })
    };
    // Where each lane enters the box and leaves it (a T's arm: its end,
    // its start).
    let box_s = |l: &Lane| {
        let s: Vec<f64> = l
            .path
            .points
            .iter()
            .filter(|p| inside(p))
            .map(|p| p.s)
            .collect();
        match (s.first(), s.last()) {
            (Some(&a), Some(&b)) => (a, b),
            _ => (l.path.length(), 0.0),
        }
    };
    let spans: Vec<(f64, f64)> = lanes.iter().map(box_s).collect();
    let n = road_lanes.len();
    let table: &[(&'static str, usize, usize)] = if tee { &TEE_TURNS } else { &CROSSROADS_TURNS };
    for &(id, from_ix, to_ix) in table {
        if turns == Turns::Ego && from_ix != 0 {
            continue;
        }
        let (from, to) = (&lanes[from_ix], &lanes[to_ix]);
        let from_line = spans[from_ix].0;
        // The fastest a machine arrives at, over the 200 m before the box.
        let v_from = (0..=20)
            .map(|k| from.path.at(from_line - 10.0 * f64::from(k)).speed_limit)
            .fold(0.0, f64::max);
        let lead = crate::junction::claim_lead(v_from, truck_decel);
        let mut short = None;
        let built = TURN_RADII_M.iter().find_map(|&r| {
            match crate::junction::turn_path(
                &from.path,
                (from_line, lead, v_from),
                &to.path,
                spans[to_ix].1,
                r,
            ) {
                Ok((path, from_s, to_s)) => fits(&path).then_some((path, from_s, to_s, r)),
                Err(crate::junction::TurnMiss::NoRoom(need)) => {
                    short = Some(need);
                    None
                }
                Err(crate::junction::TurnMiss::NoArc) => None,
            }
        });
        let Some((path, from_s, to_s, radius)) = built else {
            // Only the ego would take it: [`ego_route`] names the turn it
            // misses.
            if turns == Turns::Ego {
                continue;
            }
            if let Some(lead) = short {
                let field = if from.road == 0 {
                    naming.road_room
                } else {
                    naming.arm_room
                };
                return Err(format!(
                    "{field}: the junction's {id} needs {lead:.0} m of {} before the box to choose its way and slow for the turn, and it has {from_line:.0} m: {}",
                    from.id, naming.room_hint
                ));
            }
            return Err(format!(
                "{}: the junction's {id} does not fit a haul truck turning on {} m or more on the roads' flat ground: {}",
                naming.fit,
                crate::bay::MIN_RADIUS_M,
                naming.fit_hint
            ));
        };
        // Lanes past the road's two are numbered from `n`.
        let index = |i: usize| if i < 2 { i } else { n + i - 2 };
        out.push(Lane {
            id,
            road: from.road,
            direction: from.direction,
            path,
            turn: Some(crate::junction::Turn {
                from: index(from_ix),
                from_s,
                to: index(to_ix),
                to_s,
                radius,
            }),
        });
    }
    Ok(out)
}

/// A junction to build on a route's road: generated from a scenario's
/// `[junction]` or read from a map's `crossing_centreline`.
pub(crate) struct JunctionPlan {
    /// Its id (its intersection region's; a map numbers those without one).
    pub id: String,
    /// The route's road point where the centrelines cross.
    pub at: RoutePoint,
    /// The crossing road's straight centreline (its speed limits set);
    /// a T-junction's ends at `at` or within half a metre of it.
    pub crossing: Route,
    /// A T-junction (one arm) rather than a crossroads.
    pub tee: bool,
    /// The share of a lane's machines that turn (see
    /// [`crate::junction::Junction::turn_share`]).
    pub turn_share: f64,
    /// The road with the right of way (0 the route's, 1 the crossing).
    pub priority_road: Option<usize>,
    /// The road's condition: how far short of the box turns start.
    pub condition: crate::scenario::RoadCondition,
    /// What a junction that does not fit names.
    pub naming: JunctionNaming,
    /// Whether the ego's route turns there: its turns are built even
    /// where no machine turns.
    pub ego_turns: bool,
    /// The site's rule that a machine climbing to the box has the right of
    /// way over one that is not.
    pub uphill_first: bool,
}

/// What an error about a junction's room names: the field (or map
/// feature) to change and how.
#[derive(Clone, Copy)]
pub(crate) struct JunctionNaming {
    /// Too little of the route's road before the box.
    pub road_room: &'static str,
    /// Too little of the crossing road before the box.
    pub arm_room: &'static str,
    /// How to make room.
    pub room_hint: &'static str,
    /// A turn that fits no radius.
    pub fit: &'static str,
    /// How to make it fit.
    pub fit_hint: &'static str,
}

const SCENARIO_ROOM_HINT: &str =
    "move the junction farther from the road's ends or lengthen the arm";
const SCENARIO_FIT_HINT: &str = "widen road.half_width_m or change junction.angle_deg";

/// A generated crossroads' naming.
pub(crate) const SCENARIO_CROSSROADS: JunctionNaming = JunctionNaming {
    road_room: "junction.s_m",
    arm_room: "junction.arm_m",
    room_hint: SCENARIO_ROOM_HINT,
    fit: "junction.turn_share",
    fit_hint: SCENARIO_FIT_HINT,
};

/// A generated T-junction's naming.
pub(crate) const SCENARIO_TEE: JunctionNaming = JunctionNaming {
    fit: "junction.arms",
    ..SCENARIO_CROSSROADS
};

impl JunctionNaming {
    /// The fields of the `k`-th of several junctions: `junction[k].s_m`
    /// for `junction.s_m`.
    pub(crate) fn of_junction(self, k: usize) -> JunctionNaming {
        let at = |field: &'static str| match field.strip_prefix("junction.") {
            Some(rest) => intern(format!("junction[{k}].{rest}")),
            None => field,
        };
        JunctionNaming {
            road_room: at(self.road_room),
            arm_room: at(self.arm_room),
            fit: at(self.fit),
            ..self
        }
    }
}

/// The box of a junction at the route's road point `at` with the crossing
/// road `x` (`junction::junction_box`).
fn box_of(at: &RoutePoint, x: &Route) -> (Vec<[f64; 2]>, f64) {
    crate::junction::junction_box(
        [at.x, at.y],
        at.heading,
        at.half_width,
        x.points[0].heading,
        x.points[0].half_width,
    )
}

/// A lane id without the junction's id in front: `crossing-a` for
/// `east-crossing/crossing-a` (see [`Lane::id`]).
pub fn lane_kind(id: &str) -> &str {
    id.rsplit('/').next().unwrap_or(id)
}

/// `base` with the junction's id `junction` in front, for the lanes of a
/// junction past the first.
fn junction_lane_id(junction: &str, base: &'static str) -> &'static str {
    intern(format!("{junction}/{base}"))
}

/// `name`, kept once per distinct name for the process's life: lane ids
/// and field names of junctions past the first (a map names its
/// junctions, a scenario numbers them, so the set stays small).
fn intern(name: String) -> &'static str {
    use std::collections::HashSet;
    use std::sync::{Mutex, OnceLock};
    static NAMES: OnceLock<Mutex<HashSet<&'static str>>> = OnceLock::new();
    let mut names = NAMES
        .get_or_init(Default::default)
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    if let Some(&known) = names.get(name.as_str()) {
        return known;
    }
    let kept: &'static str = Box::leak(name.into_boxed_str());
    names.insert(kept);
    kept
}

/// Builds the junction of `plan` on `road` (the route's road, whose lanes
/// `lanes` begins with): adds the crossing road's lanes and the turns to
/// `lanes`, and returns the junction with its box, its lanes' crossings and
/// their conflicts. The crossing road is the next road (1 for the first
/// junction); past the first, its lanes' ids carry the junction's.
pub(crate) fn add_junction(
    lanes: &mut Vec<Lane>,
    road: &Route,
    side: TrafficSide,
    plan: JunctionPlan,
) -> Result<crate::junction::Junction, String> {
    let JunctionPlan {
        at, crossing: x, ..
    } = plan;
    let (ring, half) = box_of(&at, &x);
    let [mut a, mut b] = lanes_of(&x, side);
    let road_ix = lanes.iter().map(|l| l.road).max().unwrap_or(0) + 1;
    (a.id, a.road, b.id, b.road) = ("crossing-a", road_ix, "crossing-b", road_ix);
    let flat = |px: f64, py: f64| {
        let r = road.project(px, py, None);
        r.lateral.abs() <= road.points[r.index].half_width + SHOULDER_M
    };
    let turns = if plan.tee || plan.turn_share > 0.0 {
        Turns::All
    } else if plan.ego_turns {
        Turns::Ego
    } else {
        Turns::None
    };
    // A haul truck's comfortable braking on this road (the traffic's
    // `adjusted`): how far short of the box turns must start.
    let ratio = plan.condition.grip_ratio().clamp(0.2, 1.0);
    let truck_decel = crate::traffic::MachineKind::HaulTruck.spec().decel * ratio;
    let mut more = junction_lanes(
        &ring,
        [a, b],
        lanes,
        &x,
        &flat,
        (plan.tee, turns, truck_decel),
        &plan.naming,
    )?;
    if road_ix > 1 {
        for l in &mut more {
            l.id = junction_lane_id(&plan.id, l.id);
        }
    }
    lanes.extend(more);
    // The junctions' conflicts are bit sets of lane indices.
    if lanes.len() > crate::junction::MAX_LANES {
        return Err(format!(
            "the road and its junctions have {} lanes and turns; at most {} are supported (fewer junctions, or no turning traffic at crossroads)",
            lanes.len(),
            crate::junction::MAX_LANES
        ));
    }
    let mut junction = crate::junction::Junction {
        id: plan.id,
        centre: [at.x, at.y, at.z],
        crossing_heading: x.points[0].heading,
        half_along_crossing: half,
        // The crossing road's priority is its own road's.
        priority_road: plan.priority_road.map(|r| if r == 0 { 0 } else { road_ix }),
        turn_share: plan.turn_share,
        crossing: x,
        ring,
        crossings: Vec::new(),
        uphill_first: plan.uphill_first,
    };
    junction.crossings = lanes
        .iter()
        .enumerate()
        .filter_map(|(i, l)| {
            let (entry_s, exit_s) = junction.crossing_of(&l.path)?;
            Some(crate::junction::LaneCrossing {
                lane: i,
                road: l.road,
                straight: l.turn.is_none(),
                entry_s,
                exit_s,
                conflicts: 0,
                uphill: plan.uphill_first && crate::junction::approaches_uphill(&l.path, entry_s),
            })
        })
        .collect();
    let paths: Vec<&Route> = lanes.iter().map(|l| &l.path).collect();
    let arrives_by: Vec<usize> = (0..lanes.len())
        .map(|i| lanes[i].turn.map_or(i, |t| t.from))
        .collect();
    crate::junction::set_conflicts(&mut junction, &paths, &arrives_by);
    Ok(junction)
}

/// Where a road's berm on side `sign` (+1 left, -1 right; it stands from
/// `flat` to `flat` plus a berm's base from the centreline) must open for
/// another road whose flat half width is `other_flat`, crossing it at
/// `theta` (rad, from this road's heading to the other's): the stretch
/// along this road, relative to the crossing point (m). At an angle the
/// other road meets the berm at lateral `l` shifted `l cot(theta)` along.
fn berm_gap(sign: f64, flat: f64, other_flat: f64, theta: f64) -> (f64, f64) {
    let (sin, cos) = (theta.sin(), theta.cos());
    let half = other_flat / sin.abs().max(0.2);
    let shifts = [flat, flat + 2.0 * BERM_HALF_BASE_M].map(|l| sign * l * cos / sin);
    let (lo, hi) = (shifts[0].min(shifts[1]), shifts[0].max(shifts[1]));
    (lo - half, hi + half)
}

/// The regions of a junction's crossing road: its carriageway
/// (`crossing-carriageway`) and its berms on both sides of the route's
/// road (`crossing-berm-left`, `crossing-berm-right`), which stop at the
/// route's road's berms.
fn crossing_regions(
    x: &Route,
    at: &RoutePoint,
    road_half: f64,
    limit_kmh: f64,
    berms: bool,
    prefix: &str,
) -> Vec<Region> {
    let pts: Vec<(f64, f64, f64)> = x.points.iter().map(|p| (p.x, p.y, p.heading)).collect();
    let hw = x.points[0].half_width;
    let mut out = vec![Region {
        id: format!("{prefix}crossing-carriageway"),
        kind: RegionKind::HaulRoad,
        rings: vec![strip(&[pts[0], pts[pts.len() - 1]], hw, -hw)],
        speed_limit_kmh: Some(limit_kmh),
    }];
    if !berms {
        return out;
    }
    // Where the crossing's centreline meets the route's road (its s).
    let centre = x.project(at.x, at.y, None).s;
    // Seen from the crossing, the route's road is turned the other way.
    let theta = at.heading - x.points[0].heading;
    let flat = hw + SHOULDER_M;
    for (id, sign) in [("crossing-berm-left", 1.0), ("crossing-berm-right", -1.0)] {
        let (lo, hi) = berm_gap(sign, flat, road_half + SHOULDER_M, theta);
        let arms = [(0.0, centre + lo), (centre + hi, x.length())];
        let rings = arms
            .iter()
            .filter(|(a, b)| b - a > 1.0)
            .map(|&(a, b)| {
                let line = [x.at(a), x.at(b)].map(|p| (p.x, p.y, p.heading));
                strip(&line, sign * flat, sign * (flat + 2.0 * BERM_HALF_BASE_M))
            })
            .collect();
        out.push(Region {
            id: format!("{prefix}{id}"),
            kind: RegionKind::Berm,
            rings,
            speed_limit_kmh: None,
        });
    }
    out
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    fn world() -> World {
        let scn = Scenario::load("haul-road-short").expect("builtin");
        generate(&scn, scn.seed).expect("fits")
    }

    /// The nearest node without `round` is the nearest node with it, at
    /// ties, off the grid either side, and for numbers that are not.
    #[test]
    fn the_nearest_node_is_the_rounded_and_clamped_position() {
        use rand::{Rng, SeedableRng};
        let t = Terrain::flat(50);
        let reference = |x: f64, y: f64| {
            let at =
                |v: f64, o: f64| ((v - o) / t.res).round().clamp(0.0, (t.n - 1) as f64) as usize;
            at(y, t.y0) * t.n + at(x, t.x0)
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut cases: Vec<f64> = (0..2000).map(|_| rng.random_range(-80.0..80.0)).collect();
        for k in -60..60 {
            let tie = k as f64 + 0.5;
            cases.extend([tie, tie.next_down(), tie.next_up(), k as f64]);
        }
        cases.extend([
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            1e300,
            -1e300,
            -0.0,
        ]);
        for (i, &x) in cases.iter().enumerate() {
            let y = cases[(i * 7 + 3) % cases.len()];
            let (a, b) = (t.nearest_node(x, y), reference(x, y));
            assert_eq!(a, b, "({x}, {y})");
        }
    }

    #[test]
    fn a_road_patch_sets_the_condition_across_its_stretch_of_road_only() {
        use crate::scenario::{RoadCondition, RoadPatchSpec};
        let mut scn = Scenario::load("haul-road-short").expect("builtin");
        let plain = generate(&scn, 4).expect("world");
        assert!(plain.terrain.condition.is_empty());
        scn.road_patch = vec![
            RoadPatchSpec {
                s_m: 100.0,
                length_m: 50.0,
                condition: RoadCondition::Muddy,
            },
            RoadPatchSpec {
                s_m: 300.0,
                length_m: 20.0,
                condition: RoadCondition::Wet,
            },
        ];
        let w = generate(&scn, 4).expect("world");
        assert_eq!(w.terrain.heights, plain.terrain.heights);
        let t = &w.terrain;
        for p in w.road.points.iter() {
            let want = |s: f64| match s {
                s if (101.0..=149.0).contains(&s) => Some(RoadCondition::Muddy),
                s if (301.0..=319.0).contains(&s) => Some(RoadCondition::Wet),
                s if (98.0..=152.0).contains(&s) || (298.0..=322.0).contains(&s) => None,
                _ => Some(RoadCondition::Dry),
            };
            let Some(want) = want(p.s) else { continue };
            // Across the carriageway, to a metre inside its edges.
            for lateral in [-(p.half_width - 1.0), 0.0, p.half_width - 1.0] {
                let [x, y] = p.beside(lateral);
                let got = t.condition_at(x, y).unwrap_or(RoadCondition::Dry);
                assert_eq!(got, want, "s = {}, lateral {lateral}", p.s);
            }
            // Never on the berms or the ground beyond them.
            let [x, y] = p.beside(p.half_width + SHOULDER_M + 2.0);
            assert_eq!(t.condition_at(x, y), None, "s = {}", p.s);
        }
        // Past the route's end where a pad's stand-off shortens it: refused.
        scn.loading_area = Some(crate::scenario::AreaSpec {
            length_m: 60.0,
            half_width_m: 30.0,
            speed_limit_kmh: 15.0,
            ..Default::default()
        });
        scn.road_patch[1].s_m = scn.road.length_m - 10.0;
        scn.road_patch[1].length_m = 5.0;
        let e = generate(&scn, 4).expect_err("past the route").to_string();
        assert!(
            e.contains("road_patch[1].s_m") && e.contains("stand-offs"),
            "{e}"
        );
    }

    #[test]
    fn same_seed_same_world_other_seed_other_world() {
        let scn = Scenario::load("haul-road-short").expect("builtin");
        let a = generate(&scn, 1).expect("fits");
        let b = generate(&scn, 1).expect("fits");
        let c = generate(&scn, 2).expect("fits");
        assert_eq!(a.terrain.heights, b.terrain.heights);
        assert_ne!(a.terrain.heights, c.terrain.heights);
    }

    #[test]
    fn road_is_flat_across_and_berms_stand_at_the_edges() {
        let w = world();
        for p in w.road.points.iter().step_by(25) {
            let (nx, ny) = (-p.heading.sin(), p.heading.cos());
            for off in [-10.0, 0.0, 10.0] {
                let h = w.terrain.height_at(p.x + nx * off, p.y + ny * off);
                assert!(
                    (h - p.z).abs() < 0.35,
                    "road at s={} off={off}: {h} vs {}",
                    p.s,
                    p.z
                );
            }
            let berm_off = p.half_width + SHOULDER_M + BERM_HALF_BASE_M;
            let hb = w
                .terrain
                .height_at(p.x + nx * berm_off, p.y + ny * berm_off);
            assert!(hb > p.z + 1.0, "berm at s={}: {hb} vs road {}", p.s, p.z);
        }
    }

    #[test]
    fn ramp_grade_stays_under_the_limit() {
        let w = world();
        let max = w
            .road
            .points
            .windows(2)
            .map(|p| (p[1].z - p[0].z).abs() / (p[1].s - p[0].s))
            .fold(0.0, f64::max);
        assert!(max <= 0.06 + 1e-3 && max > 0.05, "max grade {max}");
    }

    #[test]
    fn projection_recovers_offset_and_progress() {
        let w = world();
        let p = w.road.points[200];
        let (nx, ny) = (-p.heading.sin(), p.heading.cos());
        let pr = w.road.project(p.x + 3.0 * nx, p.y + 3.0 * ny, Some(190));
        assert!((pr.lateral - 3.0).abs() < 0.05, "{pr:?}");
        assert!((pr.s - p.s).abs() < 0.6, "{pr:?}");
    }

    #[test]
    fn lanes_sit_on_their_side_of_the_road_uniformly_sampled_for_both_traffic_sides() {
        for side in [TrafficSide::Right, TrafficSide::Left] {
            let mut scn = Scenario::load("haul-road-short").expect("builtin");
            scn.road.traffic_side = side;
            for seed in 0..8 {
                let w = generate(&scn, seed).expect("fits");
                let [fwd, rev] = &w.lanes[..] else {
                    panic!("{} lanes", w.lanes.len())
                };
                assert_eq!(
                    w.route().points,
                    fwd.path.points,
                    "the ego route is the forward lane"
                );
                let want = side.forward_lateral();
                for lane in [fwd, rev] {
                    let sign = if lane.direction == LaneDirection::Forward {
                        want
                    } else {
                        -want
                    };
                    let pts = &lane.path.points;
                    for w2 in pts.windows(2) {
                        let d = (w2[1].x - w2[0].x).hypot(w2[1].y - w2[0].y);
                        // Arc length between samples; the chord cuts corners by a hair.
                        let ds = w2[1].s - w2[0].s;
                        assert!(
                            ds <= ROUTE_SPACING_M + 1e-9 && (-1e-9..1e-3).contains(&(ds - d)),
                            "ds {ds} chord {d}"
                        );
                    }
                    let mut hint = None;
                    let pts_iter: Vec<_> = if lane.direction == LaneDirection::Forward {
                        pts.iter().collect()
                    } else {
                        pts.iter().rev().collect()
                    };
                    for p in pts_iter.into_iter().step_by(10) {
                        let pr = w.road.project(p.x, p.y, hint);
                        hint = Some(pr.index);
                        let quarter = w.road.points[pr.index].half_width / 2.0;
                        assert!(
                            (pr.lateral - sign * quarter).abs() < 0.05,
                            "{side:?} seed {seed} {} at s={}: lateral {}",
                            lane.id,
                            p.s,
                            pr.lateral
                        );
                    }
                    // Two lanes of at least 3.5 widths of the widest truck.
                    let truck = crate::vehicle::TruckSpec::default().width_m as f64;
                    assert!(4.0 * pts[0].half_width >= 3.5 * truck);
                }
                // Reverse runs the other way.
                let (a, b) = (
                    fwd.path.points[0],
                    rev.path.points[rev.path.points.len() - 1],
                );
                let turn = (a.heading - b.heading).rem_euclid(std::f64::consts::TAU);
                // Where the road widens into a curve at an end, each lane
                // turns out by up to 0.03 rad from the centreline.
                assert!((turn - std::f64::consts::PI).abs() < 0.08, "{turn}");
                assert!((fwd.s_of_road_s(0.0, w.road.length()) - 0.0).abs() < 1e-9);
                assert!((rev.s_of_road_s(0.0, w.road.length()) - rev.path.length()).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn descent_goes_down_and_the_ramp_limit_holds_only_on_the_ramp() {
        let mut scn = Scenario::load("haul-road-short").expect("builtin");
        scn.road.ramp = crate::scenario::RampDirection::Descent;
        scn.road.ramp_speed_limit_kmh = Some(20.0);
        let w = generate(&scn, 5).expect("world");
        let pts = &w.route().points;
        let (first, last) = (pts[0], pts[pts.len() - 1]);
        assert!(first.z - last.z > 0.5 * scn.road.max_grade * 0.5 * scn.road.length_m / 1.5);
        let ramp = 20.0 / 3.6;
        let road = scn.road.speed_limit_kmh / 3.6;
        let mut on_ramp = 0;
        for win in pts.windows(3) {
            let grade = (win[2].z - win[0].z).abs() / (win[2].s - win[0].s);
            let p = win[1];
            if grade > RAMP_GRADE + 0.005 {
                assert!(
                    (p.speed_limit - ramp).abs() < 1e-9,
                    "s {} grade {grade}",
                    p.s
                );
                on_ramp += 1;
            } else if grade < RAMP_GRADE - 0.005 {
                assert!(
                    (p.speed_limit - road).abs() < 1e-9,
                    "s {} grade {grade}",
                    p.s
                );
            }
        }
        assert!(on_ramp > 50, "{on_ramp} route points on the ramp");
    }

    #[test]
    fn a_work_zone_closes_the_ego_lane_between_its_cones_for_both_traffic_sides() {
        for side in [TrafficSide::Right, TrafficSide::Left] {
            let mut scn = Scenario::load("haul-road-short").expect("builtin");
            scn.road.traffic_side = side;
            scn.work_zone.push(crate::scenario::WorkZoneSpec {
                s_m: 200.0,
                length_m: 60.0,
            });
            let w = generate(&scn, 9).expect("world");
            let zone: Vec<_> = w
                .regions
                .all()
                .iter()
                .filter(|r| r.kind == RegionKind::WorkZone)
                .collect();
            assert_eq!(zone.len(), 1);
            assert_eq!(zone[0].id, "work-zone-1");
            let ego_side = scn.road.ego_lane_lateral().signum();
            let at = |s: f64, lateral: f64| {
                let p = w.road.at(s);
                (
                    p.x - lateral * p.heading.sin(),
                    p.y + lateral * p.heading.cos(),
                )
            };
            for s in [205.0, 230.0, 255.0] {
                let (x, y) = at(s, ego_side * 7.0);
                assert!(
                    !w.regions.traversable(x, y),
                    "{side:?}: ego lane closed at s={s}"
                );
                let (x, y) = at(s, -ego_side * 7.0);
                assert!(
                    w.regions.traversable(x, y),
                    "{side:?}: other lane open at s={s}"
                );
            }
            for s in [150.0, 300.0] {
                let (x, y) = at(s, ego_side * 7.0);
                assert!(w.regions.traversable(x, y), "{side:?}: open at s={s}");
            }
            // Cones: a taper in, a line along the centreline on the closed
            // side, a taper out; all on the carriageway, none in the open lane.
            assert!(w.fixtures.len() > 20, "{} cones", w.fixtures.len());
            for c in w.fixtures.iter().map(|f| f.base) {
                let pr = w.road.project(c[0], c[1], None);
                assert!(
                    pr.lateral * ego_side > 0.5,
                    "{side:?}: cone at lateral {}",
                    pr.lateral
                );
                assert!(pr.lateral.abs() < w.road.points[pr.index].half_width);
                assert!((200.0 - WORK_ZONE_TAPER_M - 1.0..=275.0 + 1.0).contains(&pr.s));
            }
        }
    }

    #[test]
    fn loading_and_dumping_pads_are_flat_wide_regions_with_a_face_and_a_dump_edge() {
        let mut scn = Scenario::load("haul-road-short").expect("builtin");
        scn.loading_area = Some(crate::scenario::AreaSpec::default());
        scn.dumping_area = Some(crate::scenario::AreaSpec::default());
        let plain =
            generate(&Scenario::load("haul-road-short").expect("builtin"), 4).expect("world");
        let w = generate(&scn, 4).expect("world");
        // The route is the road less the stand-offs at both ends.
        let want = plain.road.length() - LOAD_STANDOFF_M - DUMP_STANDOFF_M;
        assert!(
            (w.road.length() - want).abs() < 1.5,
            "{} vs {want}",
            w.road.length()
        );
        let route = &w.route().points;
        let (start, goal) = (route[0], route[route.len() - 1]);
        let kind = |x: f64, y: f64| w.regions.at(x, y).map(|r| r.kind);
        assert_eq!(kind(start.x, start.y), Some(RegionKind::Loading));
        assert_eq!(kind(goal.x, goal.y), Some(RegionKind::Dumping));
        assert!((start.speed_limit - 15.0 / 3.6).abs() < 1e-9);
        assert!((goal.speed_limit - 15.0 / 3.6).abs() < 1e-9);
        let mid = route[route.len() / 2];
        assert!(
            mid.speed_limit > 20.0 / 3.6,
            "the road's limit between the pads"
        );
        // The pads are flat 25 m out from the centreline, where the plain
        // road has its berm.
        let road_end = w.road.points[w.road.points.len() - 1];
        for p in [w.road.points[5], road_end] {
            let (nx, ny) = (-p.heading.sin(), p.heading.cos());
            for off in [-25.0, 25.0] {
                let h = w.terrain.height_at(p.x + off * nx, p.y + off * ny);
                assert!(
                    (h - p.z).abs() < 0.05,
                    "pad at s={} off={off}: {h} vs {}",
                    p.s,
                    p.z
                );
            }
        }
        // Past the goal: the dump-edge berm, then the crest falls away.
        let (tx, ty) = (road_end.heading.cos(), road_end.heading.sin());
        let ahead = |d: f64| {
            w.terrain
                .height_at(road_end.x + d * tx, road_end.y + d * ty)
        };
        let toe = DUMP_STANDOFF_M;
        let profile: Vec<String> = (0..40)
            .map(|d| format!("{d}:{:.1}", ahead(d as f64) - road_end.z))
            .collect();
        assert!(
            ahead(toe + BERM_HALF_BASE_M) > road_end.z + 1.75,
            "the dump-edge berm: {profile:?}"
        );
        assert_eq!(
            kind(
                road_end.x + (toe + BERM_HALF_BASE_M) * tx,
                road_end.y + (toe + BERM_HALF_BASE_M) * ty
            ),
            Some(RegionKind::Berm)
        );
        // The crest drops away at the angle of repose.
        let crest = toe + 2.0 * BERM_HALF_BASE_M;
        let foot = crest + DUMP_DROP_M / CREST_SLOPE;
        assert!(ahead(foot) < road_end.z - DUMP_DROP_M + 0.5, "{profile:?}");
        let face = (ahead(crest + 2.0) - ahead(foot - 2.0)) / (foot - crest - 4.0);
        assert!((face - CREST_SLOPE).abs() < 0.1, "tip face slope {face}");
        // Behind the start: the loading face rises.
        let s0 = w.road.points[0];
        let behind = w.terrain.height_at(
            s0.x - (LOAD_STANDOFF_M + 6.0) * s0.heading.cos(),
            s0.y - (LOAD_STANDOFF_M + 6.0) * s0.heading.sin(),
        );
        assert!(behind > s0.z + 10.0, "the face: {behind} vs {}", s0.z);
        // The excavator stands at the face, out of both lanes; with both
        // pads the truck queued for it is the loading bay's (bay.rs), with
        // only the loading pad it stands behind the excavator.
        let kinds: Vec<_> = w.fixtures.iter().map(|f| f.kind).collect();
        assert_eq!(kinds, [crate::traffic::MachineKind::Excavator]);
        assert_eq!(w.bays.len(), 2);
        let mut only_load = scn.clone();
        only_load.dumping_area = None;
        let w1 = generate(&only_load, 3).expect("world");
        assert!(w1.bays.is_empty() && w1.bay_error.is_none());
        let kinds: Vec<_> = w1.fixtures.iter().map(|f| f.kind).collect();
        assert_eq!(
            kinds,
            [
                crate::traffic::MachineKind::Excavator,
                crate::traffic::MachineKind::HaulTruck
            ]
        );
        for w in [&w, &w1] {
            for f in &w.fixtures {
                let here = w.regions.at(f.base[0], f.base[1]).map(|r| r.kind);
                assert_eq!(here, Some(RegionKind::Loading));
                let pr = w.road.project(f.base[0], f.base[1], None);
                let spec = f.kind.spec();
                assert!(pr.lateral.abs() - spec.width_m / 2.0 > w.road.points[0].half_width);
            }
        }
    }

    /// Past the pads' ends the loading face and the dump crest turn the
    /// corners into the ground beside the pads. Near the loading end no
    /// step between terrain nodes is steeper than the face; past the dump
    /// crest none is steeper than 1.25 (51 degrees, where the 37 degree tip
    /// face turns to the pad's side). Before, both ends stopped in a 12 m
    /// cliff at the pad's sides.
    #[test]
    fn the_face_and_the_dump_crest_meet_the_pads_sides_without_a_cliff_over_many_seeds() {
        for name in ["haul-cycle", "open-pit"] {
            let scn = Scenario::load(name).expect("builtin");
            for seed in 1..=6u64 {
                let w = generate(&scn, seed).expect("fits");
                let t = &w.terrain;
                let (start, end) = (w.road.points[0], *w.road.points.last().expect("points"));
                let (mut at_face, mut at_crest) = (0.0f64, 0.0f64);
                // The route ends short of the dump-edge berm.
                let crest = DUMP_STANDOFF_M + 2.0 * BERM_HALF_BASE_M + 1.0;
                // Across the dump pad and the band where its crest gives
                // way to the ground beside it (beyond it, in the pit, are
                // the benched walls).
                let pad = scn
                    .dumping_area
                    .as_ref()
                    .expect("a dumping pad")
                    .half_width_m;
                let beside = pad + SHOULDER_M + 2.0 * BERM_HALF_BASE_M + END_SIDE_BLEND_M + 5.0;
                for iy in 0..t.n - 1 {
                    for ix in 0..t.n - 1 {
                        let (x, y) = (t.x0 + ix as f64 * t.res, t.y0 + iy as f64 * t.res);
                        let h = t.node(ix, iy);
                        let step = (t.node(ix + 1, iy) - h)
                            .abs()
                            .max((t.node(ix, iy + 1) - h).abs())
                            / t.res;
                        if (x - start.x).hypot(y - start.y) < 90.0 {
                            at_face = at_face.max(step);
                        }
                        // Past the dump-edge berm and its crest: only the
                        // tip face and the ground.
                        let along =
                            (x - end.x) * end.heading.cos() + (y - end.y) * end.heading.sin();
                        let across =
                            -(x - end.x) * end.heading.sin() + (y - end.y) * end.heading.cos();
                        if (x - end.x).hypot(y - end.y) < 90.0
                            && along > crest
                            && across.abs() < beside
                        {
                            at_crest = at_crest.max(step);
                        }
                    }
                }
                assert!(
                    at_face <= FACE_SLOPE + 0.1,
                    "{name} seed {seed}: {at_face:.2} at the face"
                );
                assert!(
                    at_crest <= 1.25,
                    "{name} seed {seed}: {at_crest:.2} past the crest"
                );
            }
        }
    }

    #[test]
    fn the_carriageway_is_four_truck_widths_on_curves_and_as_given_on_straights_over_many_seeds() {
        let truck = crate::traffic::MachineKind::HaulTruck.spec().width_m;
        for name in ["haul-road-short", "haul-road-long", "open-pit"] {
            let scn = Scenario::load(name).expect("builtin");
            let base = scn.road.half_width_m;
            assert!(2.0 * base >= 3.5 * truck && 2.0 * base < 4.0 * truck);
            let (mut curved, mut straight) = (0, 0);
            for seed in 0..6 {
                let w = generate(&scn, seed).expect("world");
                let pts = &w.road.points;
                let n = pts.len();
                let radius = |i: usize| {
                    let (a, b) = (i.saturating_sub(5), (i + 5).min(n - 1));
                    let turned = crate::pit::wrap(pts[b].heading - pts[a].heading).abs();
                    (pts[b].s - pts[a].s) / turned.max(1e-12)
                };
                let curve: Vec<bool> = (0..n).map(|i| radius(i) < CURVE_RADIUS_M).collect();
                for (i, p) in pts.iter().enumerate() {
                    let near_curve = (i.saturating_sub(CURVE_TAPER_M as usize)
                        ..(i + CURVE_TAPER_M as usize + 1).min(n))
                        .any(|j| curve[j]);
                    if curve[i] {
                        curved += 1;
                        assert!(
                            2.0 * p.half_width >= CURVE_TRUCK_WIDTHS * truck - 1e-9,
                            "{name} seed {seed} s {}: {:.2} m wide on a {:.0} m bend",
                            p.s,
                            2.0 * p.half_width,
                            radius(i)
                        );
                    } else if !near_curve {
                        straight += 1;
                        assert_eq!(p.half_width, base, "{name} seed {seed} s {}", p.s);
                    }
                    assert!(p.half_width >= base && 2.0 * p.half_width <= 4.0 * truck + 1e-9);
                    // The running surface, the haul-road region and the
                    // lanes reach the widened edges.
                    if curve[i] && i % 10 == 5 && i + 1 < n {
                        for side in [1.0, -1.0] {
                            let [x, y] = p.beside(side * (p.half_width - 0.5));
                            assert!(
                                (w.terrain.height_at(x, y) - p.z).abs() < 0.3,
                                "{name} seed {seed} s {}: off the flat",
                                p.s
                            );
                            let r = w.regions.at(x, y);
                            assert!(
                                r.is_some_and(|r| r.kind.traversable()),
                                "{name} seed {seed} s {}: {:?} at {:.2} of {:.2}",
                                p.s,
                                r.map(|r| (&r.id, r.kind)),
                                side * (p.half_width - 0.5),
                                p.half_width
                            );
                        }
                    }
                }
                for lane in &w.lanes[..2] {
                    for q in lane.path.points.iter().step_by(20) {
                        let pr = w.road.project(q.x, q.y, None);
                        let hw = w.road.points[pr.index].half_width;
                        assert!(
                            (pr.lateral.abs() - hw / 2.0).abs() < 0.3,
                            "{name} seed {seed} {}: {:.2} m off the centreline on a {hw:.2} m half width",
                            lane.id,
                            pr.lateral
                        );
                    }
                }
            }
            assert!(
                curved > 500 && straight > 100,
                "{name}: {curved} curved, {straight} straight"
            );
        }
    }

    #[test]
    fn every_route_is_drivable_by_the_trucks_turning_radius_and_grade_over_many_seeds() {
        let truck = crate::vehicle::TruckSpec::default();
        let turning = f64::from(truck.wheelbase_m) / f64::from(truck.max_steer_rad).tan();
        for name in ["haul-road-short", "haul-road-long", "open-pit"] {
            let mut scn = Scenario::load(name).expect("builtin");
            scn.loading_area = Some(crate::scenario::AreaSpec::default());
            scn.dumping_area = Some(crate::scenario::AreaSpec::default());
            for seed in 0..20 {
                let w = generate(&scn, seed).expect("world");
                for lane in &w.lanes {
                    let pts = &lane.path.points;
                    let mut tightest = f64::INFINITY;
                    for win in pts.windows(11) {
                        let (a, b) = (win[0], win[10]);
                        let mut dh = (b.heading - a.heading).rem_euclid(std::f64::consts::TAU);
                        if dh > std::f64::consts::PI {
                            dh = std::f64::consts::TAU - dh;
                        }
                        if dh > 1e-9 {
                            tightest = tightest.min((b.s - a.s) / dh);
                        }
                    }
                    // The generator's bends are 60 m or wider at the road's
                    // centre, so a lane's inner edge stays far above the
                    // truck's 13 m turning radius.
                    assert!(
                        tightest > 45.0 && tightest > 3.0 * turning,
                        "{name} seed {seed} {}: tightest bend {tightest:.1} m (turning {turning:.1} m)",
                        lane.id
                    );
                    let steepest = pts
                        .windows(2)
                        .map(|p| (p[1].z - p[0].z).abs() / (p[1].s - p[0].s))
                        .fold(0.0, f64::max);
                    // The grade is the centreline's; the inside lane of a
                    // bend on the ramp is shorter for the same rise, so up
                    // to R / (R - 7 m) steeper: 13 % on a 60 m bend.
                    assert!(
                        steepest <= scn.road.max_grade * 1.15,
                        "{name} seed {seed}: grade {steepest}"
                    );
                }
                // The two lanes join end to end: a machine at the end of one
                // re-enters at the start of the other side of the road.
                let (f, r) = (&w.lanes[0].path.points, &w.lanes[1].path.points);
                let gap = |a: &RoutePoint, b: &RoutePoint| (a.x - b.x).hypot(a.y - b.y);
                assert!(gap(&f[f.len() - 1], &r[0]) < 2.0 * w.road.points[0].half_width);
                assert!(gap(&r[r.len() - 1], &f[0]) < 2.0 * w.road.points[0].half_width);
            }
        }
    }

    #[test]
    fn regions_cover_the_road_its_ramp_and_its_berms_over_many_seeds() {
        let mut scn = Scenario::load("haul-road-short").expect("builtin");
        scn.road.ramp_speed_limit_kmh = Some(25.0);
        for seed in 0..12 {
            let w = generate(&scn, seed).expect("world");
            let pts = &w.road.points;
            let mut ramp_points = 0;
            for (i, p) in pts.iter().enumerate() {
                // The ends of the road are the polygons' edges.
                if i < 3 || i + 3 >= pts.len() {
                    continue;
                }
                let r = w.regions.at(p.x, p.y).expect("the road is in a region");
                assert!(r.kind.traversable(), "seed {seed} s={}: {}", p.s, r.id);
                // The ramp region holds exactly the points with the ramp's limit.
                let on_ramp = r.kind == RegionKind::Ramp;
                ramp_points += usize::from(on_ramp);
                let limit = r.speed_limit_kmh.expect("both set a limit") / 3.6;
                assert!(
                    (limit - p.speed_limit).abs() < 1e-9,
                    "seed {seed} point {i}"
                );
                let (nx, ny) = (-p.heading.sin(), p.heading.cos());
                for side in [1.0, -1.0] {
                    let off = side * (p.half_width - 0.2);
                    assert!(w.regions.traversable(p.x + nx * off, p.y + ny * off));
                    let berm = side * (p.half_width + SHOULDER_M + BERM_HALF_BASE_M);
                    {
                        let b = w.regions.at(p.x + nx * berm, p.y + ny * berm);
                        assert_eq!(
                            b.map(|r| r.kind),
                            Some(RegionKind::Berm),
                            "seed {seed} s={}",
                            p.s
                        );
                    }
                }
            }
            assert!(
                ramp_points > 50,
                "seed {seed}: {ramp_points} points on the ramp"
            );
        }
    }

    #[test]
    fn a_junction_crosses_level_with_the_berms_open_and_every_lane_through_its_box() {
        let mut scn = Scenario::load("haul-road-junction").expect("builtin");
        for side in [TrafficSide::Right, TrafficSide::Left] {
            scn.road.traffic_side = side;
            for seed in 0..8 {
                let w = generate(&scn, seed).expect("world");
                let ctx = format!("{side:?} seed {seed}");
                assert_eq!(w.junctions.len(), 1, "{ctx}");
                let j = &w.junctions[0];
                let ids: Vec<&str> = w.lanes.iter().map(|l| l.id).collect();
                assert_eq!(ids, ["forward", "reverse", "crossing-a", "crossing-b"]);
                // Every lane passes through the box once, over about the
                // other road's width (28 m at right angles).
                assert_eq!(j.crossings.len(), 4, "{ctx}");
                for c in &j.crossings {
                    let len = c.exit_s - c.entry_s;
                    assert!((25.0..40.0).contains(&len), "{ctx} lane {}: {len}", c.lane);
                    assert_eq!(c.road, w.lanes[c.lane].road);
                }
                // Both arms long enough, and the crossing road never meets
                // the route's road away from the junction.
                let x = &j.crossing;
                let centre_s = x.project(j.centre[0], j.centre[1], None).s;
                assert!(centre_s >= 100.0 && x.length() - centre_s >= 100.0, "{ctx}");
                let reach = 2.0 * (SHOULDER_M + 2.0 * BERM_HALF_BASE_M) + 20.0;
                for p in &x.points {
                    let z = w.terrain.height_at(p.x, p.y);
                    // Level and paved on its whole length, the junction too.
                    assert_eq!(
                        w.terrain.surface_at(p.x, p.y),
                        Surface::Road,
                        "{ctx} s={}",
                        p.s
                    );
                    assert!((z - j.centre[2]).abs() < 0.01, "{ctx} s={}: {z}", p.s);
                    if (p.s - centre_s).abs() > 80.0 {
                        let pr = w.road.project(p.x, p.y, None);
                        assert!(pr.lateral.abs() > 2.0 * 14.0 + reach, "{ctx} s={}", p.s);
                    }
                }
                // Regions: the box, the crossing carriageway, its berms;
                // no berm of the route's road across the crossing.
                assert_eq!(
                    w.regions
                        .at(j.centre[0], j.centre[1])
                        .map(|r| r.id.as_str()),
                    Some("junction-1")
                );
                let (c, sn) = (j.crossing_heading.cos(), j.crossing_heading.sin());
                for d in [-60.0, 60.0] {
                    let (px, py) = (j.centre[0] + d * c, j.centre[1] + d * sn);
                    let r = w.regions.at(px, py).expect("on the crossing");
                    assert_eq!(r.id, "crossing-carriageway", "{ctx} d={d}");
                    let off = 14.0 + SHOULDER_M + BERM_HALF_BASE_M;
                    let b = w.regions.at(px - off * sn, py + off * c).expect("berm");
                    assert_eq!(b.kind, RegionKind::Berm, "{ctx} d={d}");
                }
                for d in [
                    -(14.0 + SHOULDER_M + BERM_HALF_BASE_M),
                    14.0 + SHOULDER_M + BERM_HALF_BASE_M,
                ] {
                    let (px, py) = (j.centre[0] + d * c, j.centre[1] + d * sn);
                    let kind = w.regions.at(px, py).map(|r| r.kind);
                    assert!(
                        kind.is_some_and(|k| k.traversable()),
                        "{ctx} d={d}: {kind:?}"
                    );
                }
                // The route slows to the junction's limit in the box only.
                let route = w.route();
                let at = |s: f64| route.at(s).speed_limit * 3.6;
                let rc = j.crossings.iter().find(|c| c.lane == 0).expect("route");
                assert!(
                    (at((rc.entry_s + rc.exit_s) / 2.0) - 30.0).abs() < 1e-9,
                    "{ctx}"
                );
                assert!((at(rc.entry_s - 20.0) - 35.0).abs() < 1e-9, "{ctx}");
            }
        }
        // On the ramp it is refused, naming the field.
        let mut ramp = Scenario::load("haul-road-junction").expect("builtin");
        ramp.road.max_grade = 0.08;
        let e = generate(&ramp, 1).expect_err("on the ramp");
        assert!(e.to_string().contains("junction.s_m"), "{e}");
    }

    /// `haul-road-junction` with its crossroads at 300 m and a second
    /// junction before it: a T-junction at 130 m whose 150 m arm is on the
    /// route's left.
    pub(crate) fn two_junctions() -> Scenario {
        use crate::scenario::{JunctionArms, JunctionPriority, JunctionSpec};
        let mut scn = Scenario::load("haul-road-junction").expect("builtin");
        scn.junction[0].s_m = 300.0;
        scn.junction.insert(
            0,
            JunctionSpec {
                arms: JunctionArms::Left,
                arm_m: 150.0,
                priority: JunctionPriority::None,
                ..JunctionSpec::new(130.0)
            },
        );
        scn
    }

    /// Two junctions on one generated road: each its own crossing road,
    /// cut in level and paved, its own regions and lanes, the road's lanes
    /// through both boxes; written as a map and read back, the same
    /// junctions. Junctions too close together are refused naming the
    /// field.
    #[test]
    fn several_junctions_each_have_their_own_road_regions_and_lanes() {
        use crate::scenario::TrafficSide;
        let mut scn = two_junctions();
        for side in [TrafficSide::Right, TrafficSide::Left] {
            scn.road.traffic_side = side;
            for seed in 0..4 {
                let w = generate(&scn, seed).expect("world");
                let ctx = format!("{side:?} seed {seed}");
                assert_eq!(w.junctions.len(), 2, "{ctx}");
                let ids: Vec<&str> = w.lanes.iter().map(|l| l.id).collect();
                for id in [
                    "stem-in",
                    "stem-out",
                    "junction-2/crossing-a",
                    "junction-2/crossing-b",
                ] {
                    assert!(ids.contains(&id), "{ctx}: {ids:?}");
                }
                for (k, j) in w.junctions.iter().enumerate() {
                    assert_eq!(j.id, format!("junction-{}", k + 1), "{ctx}");
                    let roads: std::collections::BTreeSet<usize> =
                        j.crossings.iter().map(|c| c.road).collect();
                    assert_eq!(roads, [0, k + 1].into(), "{ctx} junction {k}");
                    // The road's two lanes through its box.
                    for lane in [0, 1] {
                        assert!(j.crossings.iter().any(|c| c.lane == lane), "{ctx}");
                    }
                    for p in &j.crossing.points {
                        assert_eq!(w.terrain.surface_at(p.x, p.y), Surface::Road, "{ctx} {k}");
                        let z = w.terrain.height_at(p.x, p.y);
                        assert!((z - j.centre[2]).abs() < 0.01, "{ctx} junction {k}: {z}");
                    }
                    assert_eq!(
                        w.regions
                            .at(j.centre[0], j.centre[1])
                            .map(|r| r.id.as_str()),
                        Some(j.id.as_str()),
                        "{ctx}"
                    );
                    let x = &j.crossing;
                    let far = x.at(if k == 0 { 30.0 } else { x.length() - 30.0 });
                    let r = w.regions.at(far.x, far.y).expect("on the crossing");
                    let want = if k == 0 {
                        "crossing-carriageway".to_string()
                    } else {
                        "junction-2/crossing-carriageway".to_string()
                    };
                    assert_eq!(r.id, want, "{ctx}");
                }
            }
        }
        // Written as a map and read back: the same two junctions.
        let dir =
            std::env::temp_dir().join(format!("mineloop-two-generated-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        scn.road.traffic_side = TrafficSide::Right;
        let path = crate::mapfile::export(&scn, scn.seed, &dir, crate::mapfile::DemFormat::Png)
            .expect("export");
        let on_map = Scenario::from_file(&path).expect("the exported scenario");
        assert!(on_map.junction.is_empty());
        let (a, b) = (
            generate(&scn, scn.seed).expect("world"),
            generate(&on_map, scn.seed).expect("map"),
        );
        let _ = std::fs::remove_dir_all(&dir);
        assert_eq!(b.junctions.len(), 2);
        for (ja, jb) in a.junctions.iter().zip(&b.junctions) {
            assert_eq!(ja.id, jb.id);
            assert_eq!(ja.priority_road, jb.priority_road);
            assert!((ja.centre[0] - jb.centre[0]).hypot(ja.centre[1] - jb.centre[1]) < 0.05);
            assert_eq!(ja.crossings.len(), jb.crossings.len());
        }
        let (la, lb): (Vec<&str>, Vec<&str>) = (
            a.lanes.iter().map(|l| l.id).collect(),
            b.lanes.iter().map(|l| l.id).collect(),
        );
        assert_eq!(la, lb);
        // Closer than 150 m: refused, naming the later one.
        let mut close = two_junctions();
        close.junction[1].s_m = 250.0;
        let e = Scenario::parse(&close.to_toml(), "t.toml")
            .expect_err("too close")
            .to_string();
        assert!(
            e.contains("junction[1].s_m") && e.contains("150 m or more apart"),
            "{e}"
        );
        // Turning left at the second: straight through the first's box on
        // the forward lane, then that junction's turn onto its crossing
        // road.
        let mut turning = two_junctions();
        turning.route.turn = crate::scenario::RouteTurn::Left;
        turning.route.junction = Some("junction-2".into());
        let w = generate(&turning, turning.seed).expect("turning at the second");
        let legs: Vec<&str> = w.ego_legs.iter().map(|l| w.lanes[l.lane].id).collect();
        assert_eq!(legs[0], "forward");
        assert!(legs[1].starts_with("junction-2/turn-forward-"), "{legs:?}");
        assert!(legs[2].starts_with("junction-2/crossing-"), "{legs:?}");
        let (first, ..) = w.ego_crossing(0).expect("through the first box");
        let (second, ..) = w.ego_crossing(1).expect("turning in the second");
        assert!(first.straight && !second.straight);
        // A junction the road does not have, or one named without a turn:
        // refused naming route.junction.
        for (junction, turn) in [("junction-3", "left"), ("junction-2", "straight")] {
            let text = format!(
                "{}\n[route]\nturn = \"{turn}\"\njunction = \"{junction}\"\n",
                two_junctions().to_toml()
            );
            let e = Scenario::parse(&text, "t.toml")
                .expect_err("bad route.junction")
                .to_string();
            assert!(e.contains("route.junction"), "{e}");
        }
        // Leaning towards each other, their crossing roads meet: refused.
        let mut meeting = two_junctions();
        (meeting.junction[0].angle_deg, meeting.junction[0].arm_m) = (60.0, 400.0);
        meeting.junction[1].angle_deg = 120.0;
        let e = generate(&meeting, meeting.seed)
            .expect_err("roads meet")
            .to_string();
        assert!(
            e.contains("junction[1]: its crossing road meets junction[0]'s"),
            "{e}"
        );
    }

    /// A route that turns at the junction runs along the forward lane, the
    /// turn that way off it and the lane the turn joins, to that lane's end:
    /// evenly spaced, no tighter than the turn's radius, on a carriageway
    /// (the road's, the crossing road's or the box) all the way, and it
    /// crosses the box on the turn. At a crossroads both ways and at a
    /// T-junction into its arm, on both traffic sides.
    #[test]
    fn a_route_that_turns_takes_the_forward_lane_the_turn_and_the_lane_it_joins() {
        use crate::scenario::{RouteTurn, TrafficSide};
        let cases = [
            ("haul-road-left-turn", RouteTurn::Left),
            ("haul-road-left-turn", RouteTurn::Right),
            ("haul-road-t-junction", RouteTurn::Right),
        ];
        for side in [TrafficSide::Right, TrafficSide::Left] {
            for (name, turn) in cases {
                let ctx = format!("{name} {turn:?} {side:?}");
                let mut scn = Scenario::load(name).expect("builtin");
                scn.road.traffic_side = side;
                scn.route.turn = turn;
                let w = generate(&scn, scn.seed).expect(&ctx);
                let [a, b, c] = w.ego_legs[..] else {
                    panic!("{ctx}: legs {:?}", w.ego_legs);
                };
                let t = w.lanes[b.lane].turn.expect("the middle leg is a turn");
                assert_eq!((a.lane, t.from, c.lane), (0, 0, t.to), "{ctx}");
                assert_eq!(w.lanes[c.lane].road, 1, "{ctx}: ends on the crossing road");
                assert!(a.end_s < b.start_s && b.end_s < c.start_s, "{ctx}");
                let r = w.route();
                let end = *w.lanes[c.lane].path.points.last().expect("lane");
                let goal = *r.points.last().expect("route");
                assert!((goal.x - end.x).hypot(goal.y - end.y) < 1e-6, "{ctx}");
                assert!((r.length() - c.end_s).abs() < 1e-6, "{ctx}");
                let j = &w.junctions[0];
                for (k, p) in r.points.iter().enumerate() {
                    if k > 0 {
                        let q = r.points[k - 1];
                        let d = (p.x - q.x).hypot(p.y - q.y);
                        // Every metre; the last step is what is left.
                        let last = k + 1 == r.points.len();
                        assert!(
                            (d > ROUTE_SPACING_M - 1e-3 || last) && d <= ROUTE_SPACING_M + 1e-6,
                            "{ctx}: step {d} at {k}"
                        );
                        assert!((p.s - q.s - d).abs() < 1e-3, "{ctx}: s at {k}");
                    }
                    let on_road = {
                        let pr = w.road.project(p.x, p.y, None);
                        pr.lateral.abs() <= w.road.points[pr.index].half_width
                    };
                    assert!(
                        on_road || w.on_crossing_road(p.x, p.y) || j.contains(p.x, p.y),
                        "{ctx}: route point {k} off the carriageways"
                    );
                }
                // It turns the way asked, by the junction's angle.
                let at = w.road.project(j.centre[0], j.centre[1], None);
                let (h0, h1) = (w.road.points[at.index].heading, goal.heading);
                let want = if turn == RouteTurn::Left { 1.0 } else { -1.0 };
                assert!((h1 - h0).sin() * want > 0.99, "{ctx}: {h0} to {h1}");
                assert!((h1 - j.crossing_heading).sin().abs() < 1e-6, "{ctx}");
                // No tighter than the turn's radius: the circle through
                // points 3 m either side.
                for k in 3..r.points.len() - 3 {
                    let (p, q, o) = (r.points[k - 3], r.points[k], r.points[k + 3]);
                    let cross = (q.x - p.x) * (o.y - p.y) - (q.y - p.y) * (o.x - p.x);
                    let sides = (q.x - p.x).hypot(q.y - p.y)
                        * (o.x - q.x).hypot(o.y - q.y)
                        * (p.x - o.x).hypot(p.y - o.y);
                    let radius = sides / (2.0 * cross.abs()).max(1e-12);
                    assert!(radius > t.radius * 0.97, "{ctx}: radius {radius} at {k}");
                }
                // Through the box on the turn, entering and leaving where
                // the route does.
                let (cr, entry, exit) = w.ego_crossing(0).expect("crosses the box");
                assert_eq!(cr.lane, b.lane, "{ctx}");
                assert!(!cr.straight, "{ctx}");
                let inside = |s: f64| {
                    let p = r.at(s);
                    j.contains(p.x, p.y)
                };
                assert!(inside(entry + 0.5) && inside(exit - 0.5), "{ctx}");
                assert!(!inside(entry - 1.5) && !inside(exit + 1.5), "{ctx}");
            }
        }
        // Straight on, it is the forward lane, through the box on it.
        let scn = Scenario::load("haul-road-junction").expect("builtin");
        let w = generate(&scn, scn.seed).expect("world");
        assert_eq!(w.route().points, w.lanes[0].path.points);
        let (cr, entry, exit) = w.ego_crossing(0).expect("crosses the box");
        let own = w.junctions[0]
            .crossings
            .iter()
            .find(|c| c.lane == 0)
            .expect("lane 0");
        assert_eq!((cr, entry, exit), (*own, own.entry_s, own.exit_s));
        // A turn to the side without an arm is refused, naming the field.
        let mut scn = Scenario::load("haul-road-t-junction").expect("builtin");
        scn.route.turn = RouteTurn::Left;
        let e = generate(&scn, scn.seed)
            .expect_err("no arm on the left")
            .to_string();
        assert!(e.contains("route.turn") && e.contains("left"), "{e}");
        // Where only the ego turns, only the turns off its lane are built;
        // at 60 degrees the one round the acute corner (to the right) does
        // not fit, which refuses that turn alone.
        let mut scn = Scenario::load("haul-road-left-turn").expect("builtin");
        let w = generate(&scn, scn.seed).expect("world");
        assert_eq!(
            turn_ids(&w),
            ["turn-forward-crossing-a", "turn-forward-crossing-b"]
        );
        scn.junction.first_mut().expect("junction").angle_deg = 60.0;
        generate(&scn, scn.seed).expect("the left turn fits at 60 degrees");
        scn.route.turn = RouteTurn::Right;
        let e = generate(&scn, scn.seed).expect_err("too sharp").to_string();
        assert!(e.contains("route.turn") && e.contains("no room"), "{e}");
    }

    /// The ids of `w`'s turns, in lane order.
    fn turn_ids(w: &World) -> Vec<&'static str> {
        w.lanes
            .iter()
            .filter(|l| l.turn.is_some())
            .map(|l| l.id)
            .collect()
    }

    /// Every turn of `w`'s junction starts on the lane it leaves and ends
    /// on the one it joins, tangent to both; bends no tighter than its
    /// radius (at least a haul truck's, with a margin); lies level on the
    /// road's surface; passes through the box; and slows to its arc's limit
    /// braking at no more than 1 m/s^2.
    fn assert_turns_drivable(w: &World, ctx: &str) {
        let j = &w.junctions[0];
        for (i, l) in w.lanes.iter().enumerate().filter(|(_, l)| l.turn.is_some()) {
            let t = l.turn.expect("a turn");
            let ctx = format!("{ctx} {}", l.id);
            let pts = &l.path.points;
            let (a, b) = (pts[0], pts[pts.len() - 1]);
            let (from, to) = (
                w.lanes[t.from].path.at(t.from_s),
                w.lanes[t.to].path.at(t.to_s),
            );
            assert!(
                (a.x - from.x).hypot(a.y - from.y) < 0.2,
                "{ctx}: leaves its lane"
            );
            assert!(
                (b.x - to.x).hypot(b.y - to.y) < 0.2,
                "{ctx}: joins its lane"
            );
            assert!((a.heading - from.heading).sin().abs() < 0.02, "{ctx}");
            assert!((b.heading - to.heading).sin().abs() < 0.02, "{ctx}");
            assert!(t.radius >= crate::bay::MIN_RADIUS_M, "{ctx}");
            for k in 3..pts.len() - 3 {
                // No tighter than its radius: the circle through points 3 m
                // either side.
                let (p, q, r) = (pts[k - 3], pts[k], pts[k + 3]);
                let (ab, bc, ca) = (
                    (q.x - p.x).hypot(q.y - p.y),
                    (r.x - q.x).hypot(r.y - q.y),
                    (p.x - r.x).hypot(p.y - r.y),
                );
                let area2 = ((q.x - p.x) * (r.y - p.y) - (q.y - p.y) * (r.x - p.x)).abs();
                if area2 > 1e-6 {
                    let radius = ab * bc * ca / (2.0 * area2);
                    assert!(radius > t.radius - 0.5, "{ctx} s={}: {radius:.1} m", q.s);
                }
                assert_eq!(
                    w.terrain.surface_at(q.x, q.y),
                    Surface::Road,
                    "{ctx} s={}",
                    q.s
                );
                let z = w.terrain.height_at(q.x, q.y);
                assert!((z - j.centre[2]).abs() < 0.05, "{ctx} s={}: {z}", q.s);
            }
            let v: Vec<f64> = pts.iter().map(|p| p.speed_limit).collect();
            let slowest = v.iter().copied().fold(f64::INFINITY, f64::min);
            assert!(
                (slowest - (1.5 * t.radius).sqrt()).abs() < 1e-9,
                "{ctx}: {slowest}"
            );
            // No step down where it leaves its lane: it starts far enough
            // out to brake to its arc gently.
            let leaving = w.lanes[t.from].path.at(t.from_s).speed_limit;
            assert!(
                (v[0] - leaving).abs() < 1e-6,
                "{ctx}: {} after {leaving}",
                v[0]
            );
            let arc = v.iter().position(|&x| x == slowest).expect("slowest");
            for k in 0..arc {
                assert!(
                    v[k] * v[k] <= v[k + 1] * v[k + 1] + 2.0 + 1e-6,
                    "{ctx}: brakes harder at s={}",
                    pts[k].s
                );
            }
            let c = j
                .crossings
                .iter()
                .find(|c| c.lane == i)
                .expect("in the box");
            assert!(!c.straight, "{ctx}");
        }
    }

    #[test]
    fn a_t_junction_has_one_arm_and_turns_a_truck_can_take_on_the_flat() {
        use crate::scenario::JunctionArms;
        let mut scn = Scenario::load("haul-road-t-junction").expect("builtin");
        for side in [TrafficSide::Right, TrafficSide::Left] {
            for arms in [JunctionArms::Right, JunctionArms::Left] {
                scn.road.traffic_side = side;
                scn.junction.first_mut().expect("junction").arms = arms;
                for seed in 0..4 {
                    let w = generate(&scn, seed).expect("world");
                    let ctx = format!("{side:?} {arms:?} seed {seed}");
                    let ids: Vec<&str> = w.lanes.iter().map(|l| l.id).collect();
                    assert_eq!(
                        ids,
                        [
                            "forward",
                            "reverse",
                            "stem-in",
                            "stem-out",
                            "turn-stem-forward",
                            "turn-stem-reverse",
                            "turn-forward-stem",
                            "turn-reverse-stem"
                        ],
                        "{ctx}"
                    );
                    let j = &w.junctions[0];
                    let at = w.road.at(w.road.project(j.centre[0], j.centre[1], None).s);
                    let left = [-at.heading.sin(), at.heading.cos()];
                    let sign = if arms == JunctionArms::Left {
                        1.0
                    } else {
                        -1.0
                    };
                    // The arm runs off on its side only.
                    let end = j.crossing.points[j.crossing.points.len() - 1];
                    let far = if sign > 0.0 {
                        end
                    } else {
                        j.crossing.points[0]
                    };
                    let lateral = (far.x - at.x) * left[0] + (far.y - at.y) * left[1];
                    assert!(
                        lateral * sign > 100.0,
                        "{ctx}: the arm ends at {lateral:.0} m"
                    );
                    let point = |d: f64| [at.x + d * left[0], at.y + d * left[1]];
                    let berm = 14.0 + SHOULDER_M + BERM_HALF_BASE_M;
                    let [bx, by] = point(-sign * berm);
                    assert_eq!(
                        w.regions.at(bx, by).map(|r| r.kind),
                        Some(RegionKind::Berm),
                        "{ctx}: the road's berm stands across from the arm"
                    );
                    let crest = (0..=12)
                        .map(|k| {
                            let [x, y] = point(-sign * (15.0 + 0.5 * f64::from(k)));
                            w.terrain.height_at(x, y)
                        })
                        .fold(f64::MIN, f64::max);
                    assert!(crest > j.centre[2] + 1.2, "{ctx}: the berm's crest {crest}");
                    let [ox, oy] = point(sign * berm);
                    assert!(
                        w.regions.at(ox, oy).is_some_and(|r| r.kind.traversable()),
                        "{ctx}: open into the arm"
                    );
                    let [fx, fy] = point(-sign * 60.0);
                    assert_ne!(w.terrain.surface_at(fx, fy), Surface::Road, "{ctx}");
                    // The arm's lanes stop at the box; every turn passes
                    // through it, the road's lanes too.
                    let crossing_lanes: Vec<usize> = j.crossings.iter().map(|c| c.lane).collect();
                    assert_eq!(crossing_lanes, [0, 1, 4, 5, 6, 7], "{ctx}");
                    for l in &w.lanes[2..4] {
                        assert!(l.path.length() > 80.0, "{ctx} {}", l.id);
                    }
                    assert_turns_drivable(&w, &ctx);
                    // Conflicts: symmetric; the road's lanes never; a turn
                    // from the arm with the lane it joins; two turns from
                    // one lane never (they keep their queue's order).
                    let conflicts = |a: usize, b: usize| {
                        j.crossings
                            .iter()
                            .find(|c| c.lane == a)
                            .expect("crossing")
                            .conflicts
                            & (1 << b)
                            != 0
                    };
                    for &a in &crossing_lanes {
                        for &b in &crossing_lanes {
                            assert_eq!(conflicts(a, b), conflicts(b, a), "{ctx} {a} {b}");
                        }
                    }
                    assert!(
                        !conflicts(0, 1)
                            && !conflicts(4, 5)
                            && !conflicts(0, 6)
                            && !conflicts(1, 7),
                        "{ctx}"
                    );
                    assert!(
                        conflicts(4, 0) && conflicts(5, 1) && conflicts(6, 7),
                        "{ctx}"
                    );
                    // The turns across the road: from the arm onto the far
                    // lane, and from the far lane into the arm, meet the
                    // near lane's traffic.
                    let near_is_forward =
                        (side == TrafficSide::Right) == (arms == JunctionArms::Right);
                    let (near, across_from_arm, across_into_arm) = if near_is_forward {
                        (0, 5, 7)
                    } else {
                        (1, 4, 6)
                    };
                    assert!(
                        conflicts(across_from_arm, near) && conflicts(across_into_arm, near),
                        "{ctx}"
                    );
                    let other = 1 - near;
                    assert!(
                        !conflicts(if near_is_forward { 4 } else { 5 }, other),
                        "{ctx}: the near turn keeps to its side"
                    );
                }
            }
        }
        // At other angles, and at a crossroads whose traffic turns.
        for (arms, angle) in [(JunctionArms::Right, 70.0), (JunctionArms::Left, 100.0)] {
            let mut scn = Scenario::load("haul-road-t-junction").expect("builtin");
            let j = scn.junction.first_mut().expect("junction");
            (j.arms, j.angle_deg) = (arms, angle);
            let w = generate(&scn, 1).expect("world");
            assert_turns_drivable(&w, &format!("{arms:?} at {angle} degrees"));
            // Sharper, the tight turn at the acute corner runs off the
            // flat: refused, naming the field.
            let j = scn.junction.first_mut().expect("junction");
            j.angle_deg = if angle < 90.0 { 60.0 } else { 120.0 };
            let e = generate(&scn, 1).expect_err("too sharp").to_string();
            assert!(
                e.contains("junction.arms") && e.contains("does not fit"),
                "{e}"
            );
        }
        let mut cross = Scenario::load("haul-road-junction").expect("builtin");
        cross.junction.first_mut().expect("junction").turn_share = Some(0.2);
        for seed in 0..3 {
            let w = generate(&cross, seed).expect("world");
            let turns = turn_ids(&w);
            assert_eq!(turns.len(), 8, "{turns:?}");
            assert_turns_drivable(&w, &format!("crossroads seed {seed}"));
            assert_eq!(
                w.junctions[0].crossings.len(),
                12,
                "every lane and turn through the box"
            );
        }
        // On a faster road the turns start farther out; too near the
        // road's start for that, the junction is refused, naming the field.
        let mut fast = Scenario::load("haul-road-t-junction").expect("builtin");
        fast.road.speed_limit_kmh = 60.0;
        let w = generate(&fast, 1).expect("world");
        assert_turns_drivable(&w, "60 km/h");
        let lead = w.lanes.iter().filter_map(|l| l.turn).map(|t| {
            let l = &w.lanes[t.from].path;
            let entry = w.junctions[0]
                .crossings
                .iter()
                .find(|c| c.lane == t.from)
                .map_or(l.length(), |c| c.entry_s);
            entry - t.from_s
        });
        assert!(
            lead.clone().all(|d| d > 120.0),
            "{:?}",
            lead.collect::<Vec<_>>()
        );
        let mut near = Scenario::load("haul-road-t-junction").expect("builtin");
        near.junction.first_mut().expect("junction").s_m = 100.0;
        let e = generate(&near, 1).expect_err("no room").to_string();
        assert!(
            e.contains("junction.s_m") && e.contains("before the box"),
            "{e}"
        );
        // A T-junction keeps out of the load-haul-dump cycle, naming the field.
        let mut cycle = Scenario::load("haul-road-t-junction").expect("builtin");
        cycle.loading_area = Some(crate::scenario::AreaSpec::default());
        cycle.dumping_area = Some(crate::scenario::AreaSpec::default());
        let e = Scenario::parse(&cycle.to_toml(), "t.toml")
            .expect_err("refused")
            .to_string();
        assert!(e.contains("junction.arms"), "{e}");
        // So does a crossroads whose traffic turns.
        let mut cycle = Scenario::load("haul-road-junction").expect("builtin");
        cycle.loading_area = Some(crate::scenario::AreaSpec::default());
        cycle.dumping_area = Some(crate::scenario::AreaSpec::default());
        cycle.junction.first_mut().expect("junction").turn_share = Some(0.2);
        let e = Scenario::parse(&cycle.to_toml(), "t.toml")
            .expect_err("refused")
            .to_string();
        assert!(e.contains("junction.turn_share"), "{e}");
    }

    #[test]
    fn a_corner_stockpile_stands_in_the_junctions_corner_or_is_refused() {
        use crate::scenario::{StockpileCorner, StockpileSpec};
        // On a T whose arm is on the right: in the right corner, behind
        // the box, clear of both roads; the left corner has no arm.
        let mut scn = Scenario::load("haul-road-t-junction").expect("builtin");
        scn.stockpile
            .push(StockpileSpec::in_corner(StockpileCorner::Right));
        let j_s = scn.junction.first().expect("junction").s_m;
        for seed in [1, 2, 3] {
            let w = generate(&scn, seed).expect("world");
            let ring = &w
                .regions
                .all()
                .iter()
                .find(|g| g.id == "stockpile-1")
                .expect("stockpile")
                .rings[0];
            let n = ring.len() as f64;
            let (cx, cy) = (
                ring.iter().map(|p| p[0]).sum::<f64>() / n,
                ring.iter().map(|p| p[1]).sum::<f64>() / n,
            );
            let pr = w.road.project(cx, cy, None);
            assert!(pr.s < j_s && pr.lateral < 0.0, "seed {seed}: {pr:?}");
            let x = &w.junctions[0].crossing;
            for line in [&w.road, x] {
                let q = line.points[line.project(cx, cy, None).index];
                let gap = (q.x - cx).hypot(q.y - cy) - road_reach(q.half_width) - 16.0;
                assert!((0.9..6.0).contains(&gap), "seed {seed}: {gap} m clear");
            }
            assert_eq!(w.terrain.surface_at(cx, cy), Surface::Rock);
        }
        let mut left = scn.clone();
        left.stockpile[0].corner = Some(StockpileCorner::Left);
        let e = Scenario::parse(&left.to_toml(), "t.toml").expect_err("no arm");
        assert!(
            e.to_string().contains("stockpile[0].corner") && e.to_string().contains("no arm"),
            "{e}"
        );
        // A corner and a place: refused, naming the corner.
        let mut both = scn.clone();
        both.stockpile[0].s_m = Some(100.0);
        let e = Scenario::parse(&both.to_toml(), "t.toml").expect_err("both");
        assert!(e.to_string().contains("stockpile[0].corner"), "{e}");
        // Neither: the missing field is named.
        let mut neither = scn.clone();
        neither.stockpile[0].corner = None;
        let e = Scenario::parse(&neither.to_toml(), "t.toml").expect_err("neither");
        assert!(e.to_string().contains("stockpile[0].s_m"), "{e}");
        // The file's spelling round-trips.
        let back = Scenario::parse(&scn.to_toml(), "t.toml").expect("round trip");
        assert_eq!(back.stockpile, scn.stockpile);
        assert!(
            scn.to_toml().contains("corner = \"right\""),
            "{}",
            scn.to_toml()
        );
    }

    #[test]
    fn a_stockpile_stands_beside_the_road_hides_what_is_behind_it_and_is_no_go() {
        let mut scn = Scenario::load("haul-road-short").expect("builtin");
        let bare = generate(&scn, 3).expect("world");
        let reach = road_reach(scn.road.half_width_m);
        let lateral_m = -(reach + 16.0 + 4.0);
        let spec = crate::scenario::StockpileSpec::new(200.0, lateral_m);
        scn.stockpile.push(spec.clone());
        let w = generate(&scn, 3).expect("world");
        let [cx, cy] = w.road.at(200.0).beside(lateral_m);
        // Its top stands its height above the lowest ground under its foot.
        let foot = (0..64)
            .map(|i| {
                let a = std::f64::consts::TAU * f64::from(i) / 64.0;
                bare.terrain
                    .height_at(cx + 15.0 * a.cos(), cy + 15.0 * a.sin())
            })
            .fold(bare.terrain.height_at(cx, cy), f64::min);
        let top = w.terrain.height_at(cx, cy);
        assert!(
            top - foot > 8.0 && top - foot <= 9.0 + 0.05,
            "{top} over {foot}"
        );
        assert_eq!(w.terrain.surface_at(cx, cy), Surface::Rock);
        let r = w.regions.at(cx, cy).expect("region");
        assert_eq!((r.id.as_str(), r.kind), ("stockpile-1", RegionKind::NoGo));
        // The road itself is untouched.
        assert_eq!(w.route().points, bare.route().points);
        for p in w.road.points.iter().step_by(5) {
            assert_eq!(
                w.terrain.height_at(p.x, p.y),
                bare.terrain.height_at(p.x, p.y)
            );
        }
        // A sight line at a truck's LiDAR height from the road across it to
        // the ground behind it: open without the stockpile, blocked with it.
        let p = w.road.at(200.0);
        let [bx, by] = p.beside(lateral_m * 2.0);
        let from = [p.x, p.y, p.z + 6.9];
        let to = [bx, by, bare.terrain.height_at(bx, by) + 2.0];
        let d = [to[0] - from[0], to[1] - from[1], to[2] - from[2]];
        let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        let dir = d.map(|v| (v / len) as f32);
        let o = from.map(|v| v as f32);
        let open = crate::raymarch::TerrainRaycaster::new(&bare.terrain).cast(o, dir, len as f32);
        let hidden = crate::raymarch::TerrainRaycaster::new(&w.terrain).cast(o, dir, len as f32);
        assert!(open.is_none(), "{open:?}");
        assert!(hidden.is_some(), "the stockpile hides the ground behind it");
        // Placed on the berm, it is refused, naming the field.
        scn.stockpile[0].lateral_m = Some(-reach);
        let e = Scenario::parse(&scn.to_toml(), "t.toml").expect_err("on the berm");
        assert!(e.to_string().contains("stockpile[0].lateral_m"), "{e}");
    }
}
