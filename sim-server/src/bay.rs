//! Loading and dumping bays: where a haul truck leaves its lane on a pad,
//! turns, reverses to its spot beside the face shovel or against the
//! dump-edge berm, is loaded or tips its load, and drives out into the lane
//! that takes it back: the pads' part of the load-haul-dump cycle.
//!
//! A bay is three legs, each a dense path like a lane's:
//!
//! 1. **approach** (forwards): from a branch point on the lane that arrives
//!    at the pad, a 90 degree turn across the pad, away from the shovel (or
//!    the dump edge);
//! 2. **reverse**: backing round a 15 m arc (the truck turns on 13 m) into
//!    the spot, where the truck stands for its load (four passes of the
//!    shovel) or its dump;
//! 3. **exit** (forwards): out of the spot and into the lane that leaves
//!    the pad, merging at a point on it.
//!
//! One truck uses a bay at a time: the next waits at the branch point,
//! and a queue forms behind it in its lane. The bay frees once the truck
//! on the exit leg is past [`Bay::clear_s`], beyond which its box no longer
//! meets any box of the approach or the reverse leg. The legs are checked
//! when the bay is built: every box along them stays on the pad's flat
//! ground, clear of the shovel's swing, and turns no tighter than
//! [`MIN_RADIUS_M`]; a pad too small for that gets no bay (the world's
//! machines then recirculate as on a road without pads).
//!
//! Lateral positions are measured from the road's centreline, positive on
//! the side of the lane that comes back to the loading pad (the shovel's
//! side).

use std::f64::consts::{FRAC_PI_2, PI, TAU};

use crate::world::{Lane, Route, RoutePoint};

pub(crate) mod loader;
pub use loader::LoaderWork;

/// Tightest radius of a bay's path (m): the truck's 13 m turning radius
/// and a margin.
pub const MIN_RADIUS_M: f64 = 14.0;
/// Radius of the reversing arc into the spot (m).
const REVERSE_RADIUS_M: f64 = 15.0;
/// Speed limits on the pad: forwards, and backing into the spot (km/h).
const FORWARD_KMH: f64 = 15.0;
const REVERSE_KMH: f64 = 8.0;
/// Loading takes this many passes of the shovel (its 30 s swing cycle):
/// four 60 t buckets fill a 227 t body.
pub const LOAD_PASSES: f64 = 4.0;
/// Time at the dump spot (s): raising the body, tipping and lowering it.
pub const DUMP_TIME_S: f64 = 45.0;
/// Distance the branch and merge points lie from the pad's end (m, along
/// the road): far enough that a truck queued at the branch is clear of the
/// exit leg crossing its lane.
const LOAD_BRANCH_M: f64 = 80.0;
const LOAD_MERGE_M: f64 = 70.0;
const DUMP_BRANCH_M: f64 = 80.0;
const DUMP_MERGE_M: f64 = 60.0;
/// The loading spot's centre from the face (m along the road) and from the
/// shovel's centre (m across).
const LOAD_SPOT_S_M: f64 = 10.0;
const LOAD_SPOT_FROM_SHOVEL_M: f64 = 13.0;
/// The dump spot's centre from the dump-edge berm's toe (m along the road).
const DUMP_SPOT_FROM_EDGE_M: f64 = 9.0;
/// Clearance kept to the pad's edge and the shovel's swing (m).
const CLEARANCE_M: f64 = 0.5;

/// What a bay is for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BayKind {
    /// Beside the face shovel: an empty truck is loaded.
    Loading,
    /// Against the dump-edge berm: a loaded truck tips its load.
    Dumping,
}

/// One of a bay's three paths.
#[derive(Clone, Debug)]
pub struct Leg {
    /// `loading-approach`, `loading-reverse`, `loading-exit`, and the same
    /// for `dumping`.
    pub id: &'static str,
    /// The path in the direction of travel; `half_width` is half the
    /// truck's width, `speed_limit` the pad's.
    pub path: Route,
    /// The truck backs along it (it faces against the path).
    pub reverse: bool,
}

/// A loading or dumping bay on a pad.
#[derive(Clone, Debug)]
pub struct Bay {
    /// What it is for.
    pub kind: BayKind,
    /// Index in `World::lanes` of the lane that leads to it.
    pub from_lane: usize,
    /// Where on that lane a truck turns off into the approach (m).
    pub branch_s: f64,
    /// Approach, reverse, exit.
    pub legs: [Leg; 3],
    /// Index of the lane the exit joins.
    pub to_lane: usize,
    /// Where on that lane it joins (m).
    pub merge_s: f64,
    /// Along the exit (m): a truck past it no longer meets the approach or
    /// the reverse leg, so the next may enter.
    pub clear_s: f64,
    /// How long a truck stands at the spot (s).
    pub service_s: f64,
}

impl Bay {
    /// The spot: where the reverse leg ends, as `(x, y, heading the truck
    /// faces)`.
    pub fn spot(&self) -> (f64, f64, f64) {
        let p = *self.legs[1].path.points.last().expect("a leg has points");
        (p.x, p.y, p.heading + PI)
    }
}

/// What a bay is built from: the road before the route was cut to the
/// pads, the pad's flat half width at each of its points, the lanes, and
/// the machine the bay serves.
pub(crate) struct Site<'a> {
    /// The full road centreline (from the face to the dump edge).
    pub road: &'a Route,
    /// Flat half width (carriageway and shoulder, wider on pads) at each
    /// point of `road`.
    pub flat: &'a [f64],
    /// The world's lanes (s from their own starts).
    pub lanes: &'a [Lane],
    /// +1 where lateral positive is the shovel's side, -1 otherwise.
    pub side: f64,
    /// Truck length and width (m).
    pub truck: (f64, f64),
    /// Terrain height at a point.
    pub height: &'a dyn Fn(f64, f64) -> f64,
}

impl Site<'_> {
    fn at(&self, s: f64, lat: f64) -> [f64; 2] {
        self.road.at(s).beside(self.side * lat)
    }

    /// A lane's point at road distance `s` and its s on the lane.
    fn lane_point(&self, lane: usize, s: f64) -> (RoutePoint, f64) {
        let [x, y] = self.road.at(s).beside(0.0);
        let l = &self.lanes[lane].path;
        // The lane runs beside the road: its nearest point to the road's
        // point is square across from it.
        let lane_s = l.project(x, y, None).s;
        (l.at(lane_s), lane_s)
    }

    /// A leg from `(p0, h0)` to `(p1, h1)` (heading of travel): a cubic
    /// Hermite curve with tangents `k` times the chord, resampled.
    fn leg(
        &self,
        id: &'static str,
        (p0, h0): ([f64; 2], f64),
        (p1, h1): ([f64; 2], f64),
        k: f64,
        reverse: bool,
    ) -> Leg {
        let chord = (p1[0] - p0[0]).hypot(p1[1] - p0[1]);
        let (m0, m1) = (
            [k * chord * h0.cos(), k * chord * h0.sin()],
            [k * chord * h1.cos(), k * chord * h1.sin()],
        );
        let pts = hermite(p0, m0, p1, m1);
        self.path_of(id, &pts, (h0, h1), reverse)
    }

    /// A leg through dense points `pts`, resampled, its ends keeping the
    /// exact headings `(h0, h1)` they join with.
    fn path_of(
        &self,
        id: &'static str,
        pts: &[[f64; 2]],
        (h0, h1): (f64, f64),
        reverse: bool,
    ) -> Leg {
        let kmh = if reverse { REVERSE_KMH } else { FORWARD_KMH };
        let points: Vec<RoutePoint> = pts
            .iter()
            .map(|&[x, y]| RoutePoint {
                x,
                y,
                z: (self.height)(x, y),
                s: 0.0,
                heading: 0.0,
                speed_limit: kmh / 3.6,
                half_width: self.truck.1 / 2.0,
            })
            .collect();
        let mut points = crate::world::resample(&points);
        if let Some(p) = points.first_mut() {
            p.heading = h0;
        }
        if let Some(p) = points.last_mut() {
            p.heading = h1;
        }
        Leg {
            id,
            path: Route { points },
            reverse,
        }
    }

    /// The approach: along `lane` from `branch_s`, then a turn (a cubic
    /// Hermite curve) into `turn`, facing `turn_h`. Where the turn leaves
    /// the lane, and how full the curve is, are chosen for the widest
    /// radius: the road may bend on the pad.
    fn approach(
        &self,
        id: &'static str,
        lane: usize,
        branch_s: f64,
        (turn, turn_h): ([f64; 2], f64),
    ) -> Result<Leg, String> {
        let path = &self.lanes[lane].path;
        // Candidates: where the turn leaves the lane (every metre from the
        // branch to the lane's point nearest the turn) and the tangents'
        // share of the chord.
        let nearest = path.project(turn[0], turn[1], None).s;
        let mut best: Option<(f64, Leg)> = None;
        let mut s0 = branch_s;
        let b = path.at(branch_s);
        while s0 < nearest {
            let start = path.at(s0);
            let chord = (turn[0] - start.x).hypot(turn[1] - start.y);
            // The stretch along the lane, the same for every curve from s0.
            let prefix: Vec<[f64; 2]> = std::iter::once([b.x, b.y])
                .chain(
                    path.points
                        .iter()
                        .filter(|p| p.s > branch_s && p.s < s0)
                        .map(|p| [p.x, p.y]),
                )
                .collect();
            for k in [0.8, 1.0, QUARTER_K, 1.4, 1.7] {
                let m = k * chord;
                let (m0, m1) = (
                    [m * start.heading.cos(), m * start.heading.sin()],
                    [m * turn_h.cos(), m * turn_h.sin()],
                );
                let mut pts = prefix.clone();
                pts.extend(hermite([start.x, start.y], m0, turn, m1));
                let leg = self.path_of(id, &pts, (b.heading, turn_h), false);
                let r = tightest_radius(&leg.path);
                if best.as_ref().is_none_or(|(rb, _)| r > *rb) {
                    best = Some((r, leg));
                }
            }
            s0 += 1.0;
        }
        best.map(|(_, l)| l)
            .ok_or_else(|| format!("{id}: the branch lies past the turn"))
    }

    /// The truck's footprint corners centred on a leg's point.
    fn corners(&self, p: &RoutePoint) -> [[f64; 2]; 4] {
        footprint(p.x, p.y, p.heading, self.truck.0, self.truck.1)
    }

    /// Checks that a box (`corners`) at `at_s` along path `id` is on the
    /// pad: not past the face or the dump edge, nor beside its flat ground.
    /// The error names the path, the place and the corner that is off.
    fn on_pad(&self, id: &str, at_s: f64, corners: &[[f64; 2]; 4]) -> Result<(), String> {
        for &[x, y] in corners {
            let pr = self.road.project(x, y, None);
            let flat = self.flat[pr.index];
            if pr.s <= CLEARANCE_M
                || pr.s >= self.road.length() - CLEARANCE_M
                || pr.lateral.abs() > flat - CLEARANCE_M
            {
                return Err(format!(
                    "{id} at {at_s:.0} m leaves the pad's flat ground (road s {:.1} m, {:.1} m across, flat to {flat:.1} m)",
                    pr.s, pr.lateral
                ));
            }
        }
        Ok(())
    }

    /// Checks that every footprint along `legs` stays on the flat pad,
    /// clear of the machines in `keep_clear` (centre, radius), and that
    /// every leg turns no tighter than [`MIN_RADIUS_M`]; the error names
    /// the leg and what is wrong.
    fn fits(&self, legs: &[Leg; 3], keep_clear: &[([f64; 2], f64)]) -> Result<(), String> {
        for leg in legs {
            let r = tightest_radius(&leg.path);
            if r < MIN_RADIUS_M {
                return Err(format!(
                    "{} turns on {r:.1} m (length {:.1} m)",
                    leg.id,
                    leg.path.length()
                ));
            }
            for p in leg.path.points.iter().step_by(2) {
                let c = self.corners(p);
                self.on_pad(leg.id, p.s, &c)?;
                if let Some(&(m, r)) = keep_clear
                    .iter()
                    .find(|&&(m, r)| polygon_distance(&c, m) <= r + CLEARANCE_M)
                {
                    return Err(format!(
                        "{} at {:.0} m comes within {:.1} m of the shovel's centre (swing {r:.1} m)",
                        leg.id,
                        p.s,
                        polygon_distance(&c, m)
                    ));
                }
            }
        }
        Ok(())
    }
}

/// Hermite tangents for a quarter circle, as a share of the chord:
/// 4 tan(22.5 degrees) R over R sqrt 2.
const QUARTER_K: f64 = 1.1716;

/// A cubic Hermite curve from `p0` to `p1` with end tangents `m0`, `m1`,
/// densely sampled.
fn hermite(p0: [f64; 2], m0: [f64; 2], p1: [f64; 2], m1: [f64; 2]) -> Vec<[f64; 2]> {
    let n = 400;
    (0..=n)
        .map(|i| {
            let t = i as f64 / n as f64;
            let (t2, t3) = (t * t, t * t * t);
            let (a, b, c, d) = (
                2.0 * t3 - 3.0 * t2 + 1.0,
                t3 - 2.0 * t2 + t,
                -2.0 * t3 + 3.0 * t2,
                t3 - t2,
            );
            [
                a * p0[0] + b * m0[0] + c * p1[0] + d * m1[0],
                a * p0[1] + b * m0[1] + c * p1[1] + d * m1[1],
            ]
        })
        .collect()
}

/// The four corners of a `length` by `width` box centred at `(x, y)`
/// facing `heading`.
pub fn footprint(x: f64, y: f64, heading: f64, length: f64, width: f64) -> [[f64; 2]; 4] {
    let (c, s) = (heading.cos(), heading.sin());
    let (hl, hw) = (length / 2.0, width / 2.0);
    [(hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw)]
        .map(|(a, b)| [x + a * c - b * s, y + a * s + b * c])
}

/// Distance from point `p` to a convex polygon (0 inside).
fn polygon_distance(poly: &[[f64; 2]; 4], p: [f64; 2]) -> f64 {
    let mut inside = true;
    let mut best = f64::INFINITY;
    for i in 0..4 {
        let (a, b) = (poly[i], poly[(i + 1) % 4]);
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let (px, py) = (p[0] - a[0], p[1] - a[1]);
        if dx * py - dy * px < 0.0 {
            inside = false;
        }
        let t = ((px * dx + py * dy) / (dx * dx + dy * dy)).clamp(0.0, 1.0);
        best = best.min((px - t * dx).hypot(py - t * dy));
    }
    if inside { 0.0 } else { best }
}

/// Whether two convex quadrilaterals overlap (separating axes).
pub fn boxes_overlap(a: &[[f64; 2]; 4], b: &[[f64; 2]; 4]) -> bool {
    let separated = |p: &[[f64; 2]; 4], q: &[[f64; 2]; 4]| {
        (0..4).any(|i| {
            let (u, v) = (p[i], p[(i + 1) % 4]);
            let n = [v[1] - u[1], u[0] - v[0]];
            let proj = |w: &[f64; 2]| n[0] * w[0] + n[1] * w[1];
            let (pmin, pmax) = p
                .iter()
                .map(proj)
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), x| {
                    (l.min(x), h.max(x))
                });
            let (qmin, qmax) = q
                .iter()
                .map(proj)
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), x| {
                    (l.min(x), h.max(x))
                });
            pmax < qmin || qmax < pmin
        })
    };
    !separated(a, b) && !separated(b, a)
}

/// The tightest radius of a path (m), over 6 m of it at a time.
pub fn tightest_radius(path: &Route) -> f64 {
    let pts = &path.points;
    let w = 6usize.min(pts.len().saturating_sub(1)).max(1);
    pts.windows(w + 1)
        .filter_map(|win| {
            let (a, b) = (win[0], win[w]);
            let dh = angle_diff(b.heading, a.heading);
            (dh.abs() > 1e-9).then(|| (b.s - a.s) / dh.abs())
        })
        .fold(f64::INFINITY, f64::min)
}

/// The distance along `exit` past which the truck's footprint meets no
/// footprint of `others`.
fn clear_along(site: &Site, exit: &Leg, others: &[&Leg]) -> f64 {
    let boxes: Vec<[[f64; 2]; 4]> = others
        .iter()
        .flat_map(|l| l.path.points.iter().step_by(2))
        .map(|p| site.corners(p))
        .collect();
    // Inflate a little: a clearance between two trucks, not a touch.
    let (l, w) = (site.truck.0 + 2.0, site.truck.1 + 2.0);
    exit.path
        .points
        .iter()
        .rev()
        .find(|p| {
            let f = footprint(p.x, p.y, p.heading, l, w);
            boxes.iter().any(|b| boxes_overlap(&f, b))
        })
        .map_or(0.0, |p| p.s + 1.0)
}

/// The loading bay beside the face shovel: `shovel` is its centre and
/// swing radius, `shovel_lat` its lateral offset.
pub(crate) fn shovel_loading(
    site: &Site,
    shovel: ([f64; 2], f64),
    shovel_lat: f64,
) -> Result<Bay, String> {
    loading(site, &[shovel], shovel_lat - LOAD_SPOT_FROM_SHOVEL_M)
}

/// The loading bay at the road's start, its spot `spot_lat` off the
/// centreline: the reverse lane (index 1) leads to it, the forward lane (0)
/// leaves it. Its legs keep clear of the machines in `keep_clear` (centre,
/// radius).
fn loading(site: &Site, keep_clear: &[([f64; 2], f64)], spot_lat: f64) -> Result<Bay, String> {
    let (_, branch_s) = site.lane_point(1, LOAD_BRANCH_M);
    let (merge, merge_s) = site.lane_point(0, LOAD_MERGE_M);
    let m = Manoeuvre::new(site, LOAD_SPOT_S_M, spot_lat, 1.0);
    let approach = site.approach("loading-approach", 1, branch_s, (m.turn, m.out))?;
    // Backing: travel from the turn (facing out, so moving in) round to
    // the spot (facing along the road, so moving towards the face).
    let reverse = site.leg(
        "loading-reverse",
        (m.turn, m.out + PI),
        (m.spot, m.along + PI),
        QUARTER_K,
        true,
    );
    let exit = site.leg(
        "loading-exit",
        (m.spot, m.along),
        ([merge.x, merge.y], merge.heading),
        1.0,
        false,
    );
    finish(
        site,
        BayKind::Loading,
        [approach, reverse, exit],
        keep_clear,
        (1, branch_s),
        (0, merge_s),
    )
}

/// The dumping bay at the road's end (road length `total`): the forward
/// lane (`lane_lat` off the centreline) leads to it, the reverse lane
/// leaves it. The spot is on the reverse lane's side, clear of the ego's
/// dump point in the forward lane.
pub(crate) fn dumping(site: &Site, total: f64, lane_lat: f64) -> Result<Bay, String> {
    // At least 3 m between the spot's box and a truck at the end of the
    // forward lane.
    let spot_lat = (3.0 + site.truck.1 - lane_lat).max(4.0);
    let (_, branch_s) = site.lane_point(0, total - DUMP_BRANCH_M);
    let (merge, merge_s) = site.lane_point(1, total - DUMP_MERGE_M);
    let m = Manoeuvre::new(site, total - DUMP_SPOT_FROM_EDGE_M, spot_lat, -1.0);
    let approach = site.approach("dumping-approach", 0, branch_s, (m.turn, m.out))?;
    let reverse = site.leg(
        "dumping-reverse",
        (m.turn, m.out + PI),
        (m.spot, m.along),
        QUARTER_K,
        true,
    );
    let exit = site.leg(
        "dumping-exit",
        (m.spot, m.along + PI),
        ([merge.x, merge.y], merge.heading),
        1.0,
        false,
    );
    finish(
        site,
        BayKind::Dumping,
        [approach, reverse, exit],
        &[],
        (0, branch_s),
        (1, merge_s),
    )
}

/// Where a truck turns and backs into a spot, in one frame: the road's
/// mean heading over the manoeuvre, so the reverse is a quarter circle
/// and the whole turn half a circle whatever the road's bend there.
struct Manoeuvre {
    /// The spot's centre.
    spot: [f64; 2],
    /// The turn's point: a reversing radius along (towards `toward`) and
    /// out from the spot.
    turn: [f64; 2],
    /// The frame's heading along the road, and out across it.
    along: f64,
    out: f64,
}

impl Manoeuvre {
    /// `toward`: +1 where the turn lies further along the road than the
    /// spot (the loading face is behind it), -1 where it lies before (the
    /// dump edge is ahead).
    fn new(site: &Site, spot_s: f64, spot_lat: f64, toward: f64) -> Manoeuvre {
        let (h0, h1) = (
            site.road.at(spot_s).heading,
            site.road
                .at(spot_s + toward * 2.0 * REVERSE_RADIUS_M)
                .heading,
        );
        let along = h0.sin().atan2(h0.cos()) + 0.5 * angle_diff(h1, h0);
        let out = along + site.side * FRAC_PI_2;
        let spot = site.at(spot_s, spot_lat);
        let (r, d) = (REVERSE_RADIUS_M, toward * REVERSE_RADIUS_M);
        let turn = [
            spot[0] + d * along.cos() + r * out.cos(),
            spot[1] + d * along.sin() + r * out.sin(),
        ];
        Manoeuvre {
            spot,
            turn,
            along,
            out,
        }
    }
}

/// `a - b`, wrapped to (-pi, pi].
fn angle_diff(a: f64, b: f64) -> f64 {
    (a - b + PI).rem_euclid(TAU) - PI
}

fn finish(
    site: &Site,
    kind: BayKind,
    legs: [Leg; 3],
    keep_clear: &[([f64; 2], f64)],
    (from_lane, branch_s): (usize, f64),
    (to_lane, merge_s): (usize, f64),
) -> Result<Bay, String> {
    site.fits(&legs, keep_clear)?;
    let clear_s = clear_along(site, &legs[2], &[&legs[0], &legs[1]]);
    Ok(Bay {
        kind,
        from_lane,
        branch_s,
        to_lane,
        merge_s,
        clear_s,
        service_s: match kind {
            BayKind::Loading => LOAD_PASSES * crate::traffic::SWING_PERIOD_S,
            BayKind::Dumping => DUMP_TIME_S,
        },
        legs,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::{AreaSpec, Scenario, TrafficSide};
    use crate::world::generate;

    fn gap(a: &RoutePoint, b: &RoutePoint) -> f64 {
        (a.x - b.x).hypot(a.y - b.y)
    }

    fn boxes(leg: &Leg, inflate: f64) -> Vec<[[f64; 2]; 4]> {
        let t = crate::traffic::MachineKind::HaulTruck.spec();
        leg.path
            .points
            .iter()
            .map(|p| {
                footprint(
                    p.x,
                    p.y,
                    p.heading,
                    t.length_m + inflate,
                    t.width_m + inflate,
                )
            })
            .collect()
    }

    fn meets(a: &[[[f64; 2]; 4]], b: &[[[f64; 2]; 4]]) -> bool {
        a.iter().any(|x| b.iter().any(|y| boxes_overlap(x, y)))
    }

    #[test]
    fn both_pads_get_bays_that_join_their_lanes_turn_wide_and_keep_clear_over_many_seeds() {
        let truck = crate::traffic::MachineKind::HaulTruck.spec();
        for name in ["haul-road-short", "haul-road-long"] {
            for side in [TrafficSide::Right, TrafficSide::Left] {
                let mut scn = Scenario::load(name).expect("builtin");
                scn.loading_area = Some(AreaSpec::default());
                scn.dumping_area = Some(AreaSpec::default());
                scn.road.traffic_side = side;
                for seed in 0..8 {
                    let ctx = format!("{name} {side:?} seed {seed}");
                    let w = generate(&scn, seed).expect("world");
                    let [load, dump] = &w.bays[..] else {
                        panic!("{ctx}: {} bays: {:?}", w.bays.len(), w.bay_error)
                    };
                    assert_eq!((load.kind, dump.kind), (BayKind::Loading, BayKind::Dumping));
                    assert!(
                        !w.fixtures
                            .iter()
                            .any(|f| f.kind == crate::traffic::MachineKind::HaulTruck),
                        "{ctx}: the queued truck is the bay's"
                    );
                    for bay in [load, dump] {
                        let [a, r, e] = &bay.legs;
                        let first = |l: &Leg| l.path.points[0];
                        let last = |l: &Leg| *l.path.points.last().expect("a leg has points");
                        // The legs join end to end and join their lanes.
                        let from = w.lanes[bay.from_lane].path.at(bay.branch_s);
                        let to = w.lanes[bay.to_lane].path.at(bay.merge_s);
                        assert!(gap(&first(a), &from) < 0.3, "{ctx}: branch");
                        assert!(gap(&last(a), &first(r)) < 1e-6, "{ctx}");
                        assert!(gap(&last(r), &first(e)) < 1e-6, "{ctx}");
                        assert!(gap(&last(e), &to) < 0.3, "{ctx}: merge");
                        for leg in &bay.legs {
                            let radius = tightest_radius(&leg.path);
                            assert!(radius >= MIN_RADIUS_M, "{ctx} {}: {radius:.1} m", leg.id);
                        }
                        assert!(bay.clear_s > 0.0 && bay.clear_s < e.path.length(), "{ctx}");
                        // A truck waiting at the branch, and one behind it,
                        // are clear of the exit leg crossing their lane.
                        let lane = &w.lanes[bay.from_lane].path;
                        let queued: Vec<_> = [0.0, truck.length_m + truck.min_gap_m]
                            .iter()
                            .map(|d| {
                                let p = lane.at(bay.branch_s - d);
                                footprint(
                                    p.x,
                                    p.y,
                                    p.heading,
                                    truck.length_m + 1.0,
                                    truck.width_m + 1.0,
                                )
                            })
                            .collect();
                        assert!(
                            !meets(&queued, &boxes(e, 0.0)),
                            "{ctx}: {} meets the queue",
                            e.id
                        );
                    }
                    // The ego at its start and at its goal is clear of every
                    // leg by a metre.
                    let route = w.route();
                    let ego = |s: f64| {
                        let p = route.at(s);
                        vec![footprint(
                            p.x,
                            p.y,
                            p.heading,
                            truck.length_m + 2.0,
                            truck.width_m + 2.0,
                        )]
                    };
                    for leg in load.legs.iter().chain(&dump.legs) {
                        assert!(
                            !meets(&ego(4.0), &boxes(leg, 0.0)),
                            "{ctx}: {} meets the start",
                            leg.id
                        );
                        let end = route.length() - 2.0;
                        assert!(
                            !meets(&ego(end), &boxes(leg, 0.0)),
                            "{ctx}: {} meets the goal",
                            leg.id
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn a_pad_too_narrow_for_the_turn_gets_no_bays() {
        let mut scn = Scenario::load("haul-road-short").expect("builtin");
        scn.loading_area = Some(AreaSpec {
            half_width_m: 18.0,
            ..AreaSpec::default()
        });
        scn.dumping_area = Some(AreaSpec::default());
        let w = generate(&scn, 1).expect("world");
        assert!(w.bays.is_empty());
        let why = w.bay_error.expect("a reason");
        assert!(why.contains("loading-"), "{why}");
        // The truck queued at the shovel stays where it was.
        assert!(
            w.fixtures
                .iter()
                .any(|f| f.kind == crate::traffic::MachineKind::HaulTruck)
        );
    }
}
