//! Overtaking: a light vehicle passes a slower haul truck in its lane where
//! the site allows it (`[traffic] overtaking = true`) and the road is wide
//! enough.
//!
//! Wide enough means the pass needs no gap in the oncoming traffic: beside
//! the truck, with [`PASS_CLEARANCE_M`] between them, the light vehicle
//! still keeps that clearance to the widest machine at the centre of the
//! oncoming lane. On MineLoop's default road (28 m, 3.7 times the haul
//! truck's width) it does; on a road of 3.5 widths it does not, and nobody
//! passes. Haul trucks never overtake (as most mines' traffic rules have
//! it), and nobody passes the ego.
//!
//! A pass starts only where nothing else is going on along the stretch it
//! needs (its zone, the distance the light vehicle covers in the time the
//! pass takes, with margin): no junction or the start of a turn, no
//! single-lane stretch of a work zone, no static obstacle, no bay's branch
//! or merge, not near a lane's end, no other pass in either lane, the ego
//! neither in the zone of the same lane nor coming the other way within
//! reach of it, and a gap ahead of the truck to merge into. The light
//! vehicle then moves out (at [`LATERAL_SPEED`]), drives past, moves back
//! in once it is a following gap ahead of the truck, and gives the pass
//! up, dropping back behind the truck, where it would not be ahead before
//! its zone ends.

use super::{Activity, Agent, EgoInLane, MachineKind, Traffic, adjusted};
use crate::world::World;

/// Sideways clearance kept between a passing machine and the machine it
/// passes, and to the oncoming lane's traffic (m).
pub const PASS_CLEARANCE_M: f64 = 2.0;
/// How fast the passer moves out and back in (m/s).
pub const LATERAL_SPEED: f64 = 1.5;
/// A pass starts only at least this much faster than the truck (m/s).
const MIN_PASS_DV: f64 = 2.0;
/// Nor if it would take longer than this (s).
const MAX_PASS_S: f64 = 60.0;
/// Nor unless the light vehicle is this close behind the truck (m): it is
/// being held up.
const HELD_UP_GAP_M: f64 = 60.0;
/// The zone's length over the distance the estimate gives.
const ZONE_FACTOR: f64 = 1.3;
/// Where a pass's zone must end short of its lane's end (m).
const LANE_END_MARGIN_M: f64 = 30.0;
/// Clear road kept round a zone, before and after it (m).
const ZONE_MARGIN_M: f64 = 60.0;

/// Where a pass is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PassPhase {
    /// Moving out, still behind the truck.
    Out,
    /// Beside the lane's traffic, driving past.
    Alongside,
    /// Beside it, dropping back behind the truck (the pass was given up).
    GiveUp,
    /// Moving back in.
    Back,
}

/// A pass under way.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pass {
    /// Id of the truck being passed.
    pub passing: u32,
    /// Sideways offset towards the road's centre line (m).
    pub lateral: f64,
    /// The offset beside the truck (m).
    pub offset: f64,
    /// Where it is.
    pub phase: PassPhase,
    /// Lane distance where the zone ends (m).
    pub zone_end: f64,
    /// The zone on the road: road distances (low, high).
    pub road_zone: (f64, f64),
}

impl Pass {
    /// Beside the lane's traffic: the lane's machines do not see it, and
    /// it does not see them but for the one it merges behind.
    pub fn beside(&self) -> bool {
        matches!(self.phase, PassPhase::Alongside | PassPhase::GiveUp)
    }
}

/// The other lane of the route's road.
fn other_lane(world: &World, lane_ix: usize) -> Option<usize> {
    (0..world.lanes.len()).find(|&l| l != lane_ix && world.lanes[l].road == 0)
}

/// Road distance of lane distance `s` on lane `lane_ix`.
fn road_s(world: &World, lane_ix: usize, s: f64) -> f64 {
    let lane = &world.lanes[lane_ix];
    let f = (s / lane.path.length().max(1e-9)).clamp(0.0, 1.0);
    let f = match lane.direction {
        crate::world::LaneDirection::Forward => f,
        crate::world::LaneDirection::Reverse => 1.0 - f,
    };
    f * world.road.length()
}

/// What [`Traffic::plan_pass`] needs of the moment.
pub(super) struct PassContext<'a> {
    pub ego_lanes: &'a [Option<EgoInLane>],
    /// The ego's speed (m/s).
    pub ego_speed: f64,
    /// Static obstacles per lane: (s, length).
    pub obstacles: &'a [Vec<(f64, f64)>],
}

impl Traffic {
    /// Which side of its lane the road's centre line is, per lane: +1 to
    /// the lane's left, -1 to its right, 0 on a lane nobody passes on.
    pub(super) fn pass_sides(world: &World) -> Vec<f64> {
        world
            .lanes
            .iter()
            .map(|lane| {
                if lane.road != 0 || lane.turn.is_some() {
                    return 0.0;
                }
                let p = lane.path.at(lane.path.length() / 2.0);
                let r = world.road.project(p.x, p.y, None);
                let c = world.road.points[r.index];
                let left = [-p.heading.sin(), p.heading.cos()];
                if (c.x - p.x) * left[0] + (c.y - p.y) * left[1] > 0.0 {
                    1.0
                } else {
                    -1.0
                }
            })
            .collect()
    }

    /// A pass for agent `i`, held up behind haul truck `j` in lane
    /// `lane_ix`, where every rule allows one now; `ahead` are the lane's
    /// machines ahead of `i`, nearest last.
    pub(super) fn plan_pass(
        &self,
        world: &World,
        lane_ix: usize,
        (i, j): (usize, usize),
        ahead: &[usize],
        ctx: &PassContext,
    ) -> Option<Pass> {
        let (a, t) = (&self.agents[i], &self.agents[j]);
        if !self.overtaking
            || a.kind != MachineKind::LightVehicle
            || t.kind != MachineKind::HaulTruck
            || a.pass.is_some()
            || t.v < 1.0
            || self.sides[lane_ix] == 0.0
        {
            return None;
        }
        let lane = &world.lanes[lane_ix];
        // Both on the slipperier ground of the two.
        let grip = self.grip_of(world, a).min(self.grip_of(world, t));
        let (sa, st) = (adjusted(a.spec(), grip), adjusted(t.spec(), grip));
        let gap = (t.s - st.length_m / 2.0) - (a.s + sa.length_m / 2.0);
        if !(0.0..HELD_UP_GAP_M).contains(&gap) {
            return None;
        }
        let here = lane.path.at(a.s);
        let grade = super::grade_at(&self.grades[lane_ix], a.s);
        let v0 = super::desired_speed(&sa, a.mass_kg(), here.speed_limit, grade);
        let dv = v0 - t.v;
        if dv < MIN_PASS_DV {
            return None;
        }
        let offset = st.width_m / 2.0 + PASS_CLEARANCE_M + sa.width_m / 2.0;
        let merge = st.min_gap_m + t.v * st.headway_s;
        let past = gap + st.length_m + sa.length_m + merge;
        let lateral_s = offset / LATERAL_SPEED;
        let secs = 2.0 * lateral_s + past / dv;
        if secs > MAX_PASS_S {
            return None;
        }
        let (s0, s1) = (
            a.s - sa.length_m / 2.0,
            a.s + v0 * secs * ZONE_FACTOR + 30.0,
        );
        let len = lane.path.length();
        let (lo, hi) = super::cycle::lane_span(world, lane_ix, len);
        if s0 < lo + ZONE_MARGIN_M || s1 > hi.min(len - LANE_END_MARGIN_M) {
            return None;
        }
        let other = other_lane(world, lane_ix)?;
        let widest = MachineKind::HaulTruck.spec().width_m;
        // Wide enough along the whole zone: the passer beside the truck
        // keeps the clearance to the widest machine in the oncoming lane.
        // (The lanes split the carriageway: their centres lie a road half
        // width apart.)
        // The road's width where the lane is at `s`: projected, since the
        // lane is longer or shorter than the road on bends.
        let room = |s: f64| {
            let q = lane.path.at(s);
            let hint = (road_s(world, lane_ix, s) / crate::world::ROUTE_SPACING_M) as usize;
            let pr = world.road.project(q.x, q.y, Some(hint));
            let r = world.road.points[pr.index].half_width;
            offset + sa.width_m / 2.0 + PASS_CLEARANCE_M <= r - widest / 2.0
        };
        let mut s = s0;
        while s < s1 {
            if !room(s) {
                return None;
            }
            s += 10.0;
        }
        if !room(s1) {
            return None;
        }
        let (ra, rb) = (road_s(world, lane_ix, s0), road_s(world, lane_ix, s1));
        let road_zone = (ra.min(rb), ra.max(rb));
        let (zlo, zhi) = (road_zone.0 - ZONE_MARGIN_M, road_zone.1 + ZONE_MARGIN_M);
        let in_zone = |lane: usize, s: f64| (zlo..=zhi).contains(&road_s(world, lane, s));
        // Nothing else going on along it, in either lane.
        for l in [lane_ix, other] {
            let shared = self.sections[l].iter().any(|&(x, y)| {
                let (p, q) = (road_s(world, l, x), road_s(world, l, y));
                p.max(q) >= zlo && p.min(q) <= zhi
            });
            let blocked = ctx.obstacles[l].iter().any(|&(s, _)| in_zone(l, s));
            let junction = world
                .junctions
                .iter()
                .flat_map(|j| &j.crossings)
                .filter(|c| c.lane == l)
                .any(|c| in_zone(l, c.entry_s) || in_zone(l, c.exit_s))
                || world
                    .lanes
                    .iter()
                    .filter_map(|t| t.turn)
                    .any(|t| t.from == l && in_zone(l, t.from_s));
            if shared || blocked || junction {
                return None;
            }
        }
        // One pass at a time along a stretch, in both lanes (bays' branch
        // and merge points are outside `lane_span`).
        let busy = self.agents.iter().any(|b| {
            b.pass
                .is_some_and(|p| p.road_zone.1 >= zlo && p.road_zone.0 <= zhi)
        });
        if busy {
            return None;
        }
        // The ego: not in the zone of this lane; not coming the other way
        // within what it could cover while the pass lasts.
        if let Some(e) = ctx.ego_lanes[lane_ix]
            && in_zone(lane_ix, e.s)
        {
            return None;
        }
        if let Some(e) = ctx.ego_lanes[other] {
            let limit = world.lanes[other].path.at(e.s).speed_limit;
            let reach = ctx.ego_speed.max(limit) * 1.2 * secs * ZONE_FACTOR;
            let r = road_s(world, other, e.s);
            if r + reach >= zlo && r - reach <= zhi {
                return None;
            }
        }
        // Room ahead of the truck to merge into.
        let after = ahead
            .iter()
            .rev()
            .map(|&k| &self.agents[k])
            .find(|b| b.id != t.id);
        if let Some(b) = after {
            let room = (b.s - b.spec().length_m / 2.0) - (t.s + st.length_m / 2.0);
            if b.s < s1 && room < merge + sa.length_m + sa.min_gap_m + 10.0 {
                return None;
            }
        }
        Some(Pass {
            passing: t.id,
            lateral: 0.0,
            offset,
            phase: PassPhase::Out,
            zone_end: s1,
            road_zone,
        })
    }
}

/// The truck a pass is passing: (s, length, speed), while it is still in
/// lane `lane_ix`.
pub(super) fn passed(agents: &[Agent], p: &Pass, lane_ix: usize) -> Option<(f64, f64, f64)> {
    agents
        .iter()
        .find(|b| b.id == p.passing && b.lane == Some(lane_ix) && b.activity != Activity::Waiting)
        .map(|b| (b.s, b.spec().length_m, b.v))
}

/// The acceleration a passer in `p` may use at most, given the truck it
/// passes (`truck`: s, length, speed) and its own spec (longitudinal
/// bounds: it gives up by slowing below the truck).
pub(super) fn pass_accel(p: &Pass, v: f64, truck: Option<(f64, f64, f64)>, decel: f64) -> f64 {
    match (p.phase, truck) {
        (PassPhase::GiveUp, Some((_, _, vt))) => ((vt - 2.0).max(0.0) - v).clamp(-decel, 0.0),
        _ => f64::INFINITY,
    }
}

/// Moves a pass on after the passer moved to lane distance `s` (its
/// length `len`): sideways, and from phase to phase. It merges back in
/// once the truck would keep its following gap (`gap` plus
/// `merge_headway_s` at its speed) behind it, and drops back to the
/// truck's standstill gap behind it when it gives up. Returns `false` once
/// the passer is back in its lane.
pub(super) fn advance_pass(
    p: &mut Pass,
    s: f64,
    len: f64,
    gap: f64,
    truck: Option<(f64, f64, f64)>,
    merge_headway_s: f64,
    dt: f64,
) -> bool {
    let (front, rear) = (s + len / 2.0, s - len / 2.0);
    match (p.phase, truck) {
        (PassPhase::Out, None) => p.phase = PassPhase::Back,
        (PassPhase::Out, Some(_)) => {
            p.lateral = (p.lateral + LATERAL_SPEED * dt).min(p.offset);
            if p.lateral >= p.offset {
                p.phase = PassPhase::Alongside;
            }
        }
        (PassPhase::Alongside | PassPhase::GiveUp, None) => p.phase = PassPhase::Back,
        (PassPhase::Alongside, Some((ts, tl, tv))) => {
            let merge = gap + tv * merge_headway_s;
            let back_len = p.offset / LATERAL_SPEED * (tv + 2.0);
            if rear >= ts + tl / 2.0 + merge {
                p.phase = PassPhase::Back;
            } else if front + back_len > p.zone_end {
                p.phase = PassPhase::GiveUp;
            }
        }
        (PassPhase::GiveUp, Some((ts, tl, _))) => {
            if front <= ts - tl / 2.0 - gap {
                p.phase = PassPhase::Back;
            }
        }
        (PassPhase::Back, _) => {
            p.lateral = (p.lateral - LATERAL_SPEED * dt).max(0.0);
            if p.lateral <= 0.0 {
                return false;
            }
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::super::tests::{assert_none_touch, far_ego};
    use super::*;
    use crate::scenario::Scenario;
    use crate::sim::Simulation;

    fn scenario(overtaking: bool, half_width_m: f64) -> Scenario {
        let mut scn = Scenario::load("haul-road-long").expect("builtin");
        scn.traffic.same_direction_per_km = 10.0;
        scn.traffic.oncoming_per_km = 6.0;
        scn.traffic.light_vehicle_share = 0.4;
        scn.traffic.overtaking = overtaking;
        scn.road.half_width_m = half_width_m;
        scn
    }

    /// Runs 20 simulated minutes; returns the passes completed (the light
    /// vehicle back in its lane ahead of the truck it passed), the ones
    /// given up, and the narrowest road half width a passer was on,
    /// checking every second that no two machines touch and that every
    /// passer stays on the carriageway.
    fn run(scn: Scenario) -> (usize, usize, f64) {
        let mut sim = Simulation::new(scn, 4).expect("world");
        let ego = far_ego();
        let dt = 0.05;
        let (mut done, mut given_up, mut narrowest) = (0, 0, f64::INFINITY);
        let mut was: Vec<Option<Pass>> = vec![None; sim.traffic.agents.len()];
        for step in 0..(1200.0 / dt) as usize {
            sim.traffic
                .step(&sim.world, &mut sim.physics, &ego, dt, true);
            for (k, a) in sim.traffic.agents.iter().enumerate() {
                if let (Some(p), None) = (was[k], a.pass) {
                    let t = sim.traffic.agents.iter().find(|b| b.id == p.passing);
                    match t {
                        Some(t) if t.lane == a.lane && a.s > t.s => done += 1,
                        Some(t) if t.lane == a.lane => given_up += 1,
                        _ => {}
                    }
                }
                if a.pass.is_some() {
                    assert_eq!(a.activity, Activity::Overtaking, "agent {}", a.id);
                    let t = a.pose.translation;
                    let pr = sim.world.road.project(t.x as f64, t.y as f64, None);
                    let half = sim.world.road.points[pr.index].half_width;
                    narrowest = narrowest.min(half);
                    assert!(
                        pr.lateral.abs() + a.spec().width_m / 2.0 <= half,
                        "passer {} off the carriageway: {pr:?}",
                        a.id
                    );
                }
                was[k] = a.pass;
            }
            if step % 20 == 0 {
                let describe = |a: &Agent| format!("{} ({:?})", a.id, a.pass);
                assert_none_touch(&sim.traffic.agents, step as f64 * dt, describe);
            }
        }
        (done, given_up, narrowest)
    }

    #[test]
    fn light_vehicles_pass_crawling_trucks_where_allowed_and_nobody_touches() {
        let (done, given_up, _) = run(scenario(true, 14.0));
        eprintln!("{done} passes completed, {given_up} given up");
        assert!(done >= 3, "{done} passes completed, {given_up} given up");
    }

    #[test]
    fn a_pass_that_cannot_finish_in_its_zone_drops_back_behind_the_truck_and_moves_in() {
        // Beside a 13 m truck at s = 100 doing 4 m/s; the zone ends at 125.
        let truck = Some((100.0, 13.0, 4.0));
        let mut p = Pass {
            passing: 7,
            lateral: 6.75,
            offset: 6.75,
            phase: PassPhase::Alongside,
            zone_end: 125.0,
            road_zone: (0.0, 125.0),
        };
        // Half past the truck with 22 m of zone left, where moving in takes
        // 27 m (4.5 s at 6 m/s): it gives up and slows below the truck.
        assert!(advance_pass(&mut p, 100.0, 5.2, 5.0, truck, 2.0, 0.05));
        assert_eq!(p.phase, PassPhase::GiveUp);
        assert!(pass_accel(&p, 4.0, truck, 3.0) < 0.0);
        assert_eq!(
            pass_accel(&p, 1.0, truck, 3.0),
            0.0,
            "never slower than 2 m/s under it"
        );
        // Still beside it until its front is a standstill gap behind the
        // truck's rear (93.5 - 5 = 88.5).
        assert!(advance_pass(&mut p, 88.0, 5.2, 5.0, truck, 2.0, 0.05));
        assert_eq!(p.phase, PassPhase::GiveUp);
        assert!(advance_pass(&mut p, 85.0, 5.2, 5.0, truck, 2.0, 0.05));
        assert_eq!(p.phase, PassPhase::Back);
        // Then in at the lateral speed: 6.75 m at 1.5 m/s is 4.5 s.
        let mut steps = 0;
        while advance_pass(&mut p, 85.0, 5.2, 5.0, truck, 2.0, 0.05) {
            steps += 1;
        }
        assert!((88..=90).contains(&steps), "{steps} steps");
        // With room it merges a following gap (5 + 2 s at 4 m/s) ahead.
        let mut q = Pass {
            phase: PassPhase::Alongside,
            lateral: 6.75,
            zone_end: 400.0,
            ..p
        };
        assert!(advance_pass(&mut q, 121.0, 5.2, 5.0, truck, 2.0, 0.05));
        assert_eq!(
            q.phase,
            PassPhase::Alongside,
            "rear at 118.4, short of 119.5"
        );
        assert!(advance_pass(&mut q, 122.2, 5.2, 5.0, truck, 2.0, 0.05));
        assert_eq!(q.phase, PassPhase::Back);
    }

    #[test]
    fn nobody_passes_where_the_site_forbids_it_or_the_road_is_too_narrow() {
        let (done, given_up, _) = run(scenario(false, 14.0));
        assert_eq!((done, given_up), (0, 0));
        // 3.5 truck widths: beside the truck a light vehicle would come
        // within 2 m of an oncoming truck. Only the curves, widened to four
        // truck widths, are wide enough.
        let (done, _, narrowest) = run(scenario(true, 13.3));
        assert!(
            done > 0 && narrowest > 13.3 + 0.1,
            "a pass on the 13.3 m half width: {narrowest} ({done} passes)"
        );
    }
}
