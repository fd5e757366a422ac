//! The load-haul-dump cycle at the pads: haul trucks turn off their lane
//! into a bay (`crate::bay`), back into its spot, are loaded or dump, and
//! drive out into the lane that takes them to the other pad.
//!
//! A bay serves one truck at a time. A truck that reaches the branch point
//! while the bay is busy stops there, and the trucks behind it queue in
//! the lane (car-following does that). On a leg a truck follows the one
//! ahead on the same leg and stops for the ego in its path; it stops
//! exactly at each leg's end (a stop to change direction, the spot) with a
//! constant deceleration, and at the exit's end while the lane it joins is
//! not clear.

use rapier3d::prelude::*;

use super::{
    Activity, Agent, EgoInLane, EgoOnRoad, MachineKind, MachineSpec, Traffic, body_pose,
    desired_speed, idm_accel, sync_body,
};
use crate::bay::{Bay, BayKind};
use crate::world::World;

/// Where an agent is in a bay.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum BayStage {
    /// Driving leg 0 (approach), 1 (reverse) or 2 (exit); `Agent::s` is
    /// the distance along it.
    Leg(usize),
    /// Standing at the spot, loading or dumping, until this engine time.
    Spot {
        /// When it is done (s).
        until: f64,
    },
}

/// A machine in a loading or dumping bay.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InBay {
    /// Index in `World::bays`.
    pub bay: usize,
    /// What it is doing there.
    pub stage: BayStage,
}

/// Clearance kept to the ego on a bay's leg (m).
const EGO_MARGIN_M: f64 = 2.0;
/// The ego counts for a leg when it is this close to the bay's spot (m).
const EGO_NEAR_M: f64 = 200.0;

/// The deceleration that stops a machine at `v` exactly `d` ahead, once it
/// is at least half its comfortable `decel`; no limit before that.
pub(super) fn stop_accel(v: f64, d: f64, decel: f64) -> f64 {
    if d <= 0.01 {
        return -EMERGENCY_STOP;
    }
    let need = v * v / (2.0 * d);
    if need >= 0.5 * decel {
        -need
    } else {
        f64::INFINITY
    }
}

/// Hard enough to stop within a step.
const EMERGENCY_STOP: f64 = 50.0;

/// The ballistic update of `super::Traffic::step`: speed and distance after
/// `dt` at `acc`, stopping at zero rather than reversing.
pub(super) fn advance(v: f64, acc: f64, dt: f64) -> (f64, f64) {
    let v_new = (v + acc * dt).max(0.0);
    let ds = if v_new > 0.0 {
        (v + v_new) / 2.0 * dt
    } else {
        v * v / (2.0 * acc.abs().max(1e-9))
    }
    .min(v.max(v_new) * dt);
    (v_new, ds)
}

impl Traffic {
    /// Whether a truck may turn into bay `b`: nobody on its approach or
    /// reverse leg or at its spot, and anyone on its exit past
    /// [`Bay::clear_s`].
    pub(super) fn bay_free(&self, b: usize, bay: &Bay) -> bool {
        self.agents.iter().all(|a| match a.bay {
            Some(InBay { bay: x, stage }) if x == b => {
                matches!(stage, BayStage::Leg(2)) && a.s > bay.clear_s
            }
            _ => true,
        })
    }

    /// Whether a truck at the end of bay `bay`'s exit may join its lane:
    /// nothing in the lane within two standstill gaps of it (ahead), or
    /// within two gaps and its headway at speed (behind), the ego included.
    fn merge_clear(
        &self,
        bay: &Bay,
        spec: &MachineSpec,
        ego: Option<EgoInLane>,
        ego_len: f64,
    ) -> bool {
        let (lo, hi) = (
            bay.merge_s - spec.length_m / 2.0,
            bay.merge_s + spec.length_m / 2.0,
        );
        let margin = 2.0 * spec.min_gap_m;
        let clear = |s: f64, len: f64, v: f64| {
            let (rear, front) = (s - len / 2.0, s + len / 2.0);
            rear > hi + margin || front < lo - margin - v * spec.headway_s
        };
        let ego_clear = ego.is_none_or(|e| clear(e.s, ego_len, e.speed));
        ego_clear
            && self
                .agents
                .iter()
                .filter(|a| a.lane == Some(bay.to_lane) && a.activity != Activity::Waiting)
                .all(|a| clear(a.s, a.spec().length_m, a.v))
    }

    /// Moves every machine in a bay by `dt` (after the lanes' machines):
    /// along its leg, through the spot, and out into the lane it joins.
    pub(super) fn step_bays(
        &mut self,
        world: &World,
        physics: &mut PhysicsWorld,
        ego: &EgoOnRoad,
        ego_lanes: &[Option<EgoInLane>],
        dt: f64,
    ) {
        for (b, bay) in world.bays.iter().enumerate() {
            let mut order: Vec<usize> = (0..self.agents.len())
                .filter(|&i| self.agents[i].bay.is_some_and(|x| x.bay == b))
                .collect();
            if order.is_empty() {
                continue;
            }
            // Front first: the exit, the spot, the reverse, the approach.
            let rank = |a: &Agent| match a.bay.map(|x| x.stage) {
                Some(BayStage::Leg(2)) => 3,
                Some(BayStage::Spot { .. }) => 2,
                Some(BayStage::Leg(l)) => l,
                None => 0,
            };
            order.sort_by(|&x, &y| {
                let (p, q) = (&self.agents[x], &self.agents[y]);
                rank(q).cmp(&rank(p)).then(q.s.total_cmp(&p.s))
            });
            let (sx, sy, _) = bay.spot();
            let ego_near = (sx - ego.x).hypot(sy - ego.y) < EGO_NEAR_M;
            let mut front: Option<(usize, f64, f64)> = None; // leg, rear s, speed
            for i in order {
                let agent = &self.agents[i];
                let spec = super::adjusted(agent.spec(), self.grip_of(world, agent));
                let Some(InBay { stage, .. }) = agent.bay else {
                    continue;
                };
                let leg_ix = match stage {
                    BayStage::Spot { until } => {
                        if self.clock >= until {
                            // Done: out along the exit, loaded or empty.
                            let a = &mut self.agents[i];
                            a.loaded = bay.kind == BayKind::Loading;
                            // The load shows in the body (and to the LiDAR).
                            let parts = super::machine_parts(a.kind, a.loaded);
                            if let Some(c) = physics.colliders.get_mut(a.collider) {
                                c.set_shape(super::shape::compound(&parts));
                            }
                            a.bay = Some(InBay {
                                bay: b,
                                stage: BayStage::Leg(2),
                            });
                            a.s = 0.0;
                            a.activity = Activity::Stopped;
                        }
                        continue;
                    }
                    BayStage::Leg(l) => l,
                };
                let leg = &bay.legs[leg_ix];
                let len = leg.path.length();
                let front_s = agent.s + spec.length_m / 2.0;
                // Leaders: the machine ahead on this leg, the ego where it
                // stands in the leg's path.
                let mut leader = front
                    .filter(|&(l, ..)| l == leg_ix)
                    .map(|(_, rear, v)| (rear, v));
                if ego_near {
                    let pr = leg.path.project(ego.x, ego.y, None);
                    let reach =
                        leg.path.points[pr.index].half_width + ego.width_m / 2.0 + EGO_MARGIN_M;
                    let rear = pr.s - ego.length_m / 2.0 - EGO_MARGIN_M;
                    if pr.lateral.abs() < reach
                        && rear > front_s - 0.5
                        && leader.is_none_or(|(r, _)| rear < r)
                    {
                        leader = Some((rear, 0.0));
                    }
                }
                let gap = leader.map(|(rear, v)| (rear - front_s, agent.v - v));
                let p = leg.path.at(agent.s);
                let v0 = desired_speed(&spec, agent.mass_kg(), p.speed_limit, 0.0);
                let mut acc = idm_accel(&spec, agent.v, v0, gap);
                // Every leg ends in a stop but the exit, which stops only
                // while its lane is busy.
                let stop_at_end = leg_ix < 2
                    || !self.merge_clear(bay, &spec, ego_lanes[bay.to_lane], ego.length_m);
                if stop_at_end {
                    acc = acc.min(stop_accel(agent.v, len - agent.s, spec.decel));
                }
                let (v_new, ds) = advance(agent.v, acc, dt);
                let a = &mut self.agents[i];
                a.s = (a.s + ds).min(len);
                a.a = (v_new - a.v) / dt;
                a.v = v_new;
                a.activity = if a.v < 0.05 {
                    Activity::Stopped
                } else if gap.is_some_and(|(g, _)| g < spec.min_gap_m + 20.0) {
                    Activity::Following
                } else {
                    Activity::Driving
                };
                let at_end = len - a.s < 0.02;
                if at_end && a.v < 1e-6 && leg_ix < 2 {
                    // The end of the approach: back along the reverse. The
                    // end of the reverse: the spot.
                    a.v = 0.0;
                    if leg_ix == 0 {
                        a.bay = Some(InBay {
                            bay: b,
                            stage: BayStage::Leg(1),
                        });
                        a.s = 0.0;
                    } else {
                        a.bay = Some(InBay {
                            bay: b,
                            stage: BayStage::Spot {
                                until: self.clock + bay.service_s,
                            },
                        });
                        a.activity = match bay.kind {
                            BayKind::Loading => Activity::Loading,
                            BayKind::Dumping => Activity::Dumping,
                        };
                    }
                } else if leg_ix == 2 && a.s >= len - 0.02 && !stop_at_end {
                    // Into the lane, at speed.
                    a.bay = None;
                    a.lane = Some(bay.to_lane);
                    a.s = bay.merge_s;
                    front = None;
                    let lane = &world.lanes[bay.to_lane].path;
                    let grade = super::grade_at(&self.grades[bay.to_lane], a.s);
                    a.pose = body_pose(&lane.at(a.s), grade, &spec);
                    sync_body(physics, a, ego, false);
                    continue;
                }
                a.pose = leg_pose(bay, a, &spec);
                sync_body(physics, a, ego, false);
                let rear = a.s - spec.length_m / 2.0;
                front = Some((leg_ix, rear, a.v));
            }
        }
    }
}

/// The pose of a machine in a bay: on its leg (facing against a reverse
/// leg), or at the spot.
pub(super) fn leg_pose(bay: &Bay, a: &Agent, spec: &MachineSpec) -> Pose {
    let (leg, s) = match a.bay.map(|x| x.stage) {
        Some(BayStage::Leg(l)) => (&bay.legs[l], a.s),
        _ => (&bay.legs[1], bay.legs[1].path.length()),
    };
    let mut p = leg.path.at(s);
    if leg.reverse {
        p.heading += std::f64::consts::PI;
    }
    body_pose(&p, 0.0, spec)
}

/// World velocity of a machine in a bay.
pub(super) fn bay_velocity(bay: &Bay, a: &Agent) -> [f64; 3] {
    match a.bay.map(|x| x.stage) {
        Some(BayStage::Leg(l)) => {
            let h = bay.legs[l].path.at(a.s).heading;
            [a.v * h.cos(), a.v * h.sin(), 0.0]
        }
        _ => [0.0; 3],
    }
}

/// The leg (or spot) id a machine in a bay is on, for the ground truth.
pub(super) fn bay_place(bay: &Bay, stage: BayStage) -> &'static str {
    match (stage, bay.kind) {
        (BayStage::Leg(l), _) => bay.legs[l].id,
        (BayStage::Spot { .. }, BayKind::Loading) => "loading-spot",
        (BayStage::Spot { .. }, BayKind::Dumping) => "dumping-spot",
    }
}

/// Whether a haul truck takes part in the cycle (light vehicles and
/// everything static do not).
pub(super) fn cycles(kind: MachineKind) -> bool {
    kind == MachineKind::HaulTruck
}

/// Per leg, per leg point: the lanes a truck there overlaps, as (lane, its
/// distance along the lane, half its extent along the lane, the share of
/// its speed along the lane).
pub(super) type BayLanes = [Vec<Vec<(usize, f64, f64, f64)>>; 3];

/// [`BayLanes`] of every bay of the world, worked out once.
pub(super) fn bay_lanes(world: &World) -> Vec<BayLanes> {
    let spec = MachineKind::HaulTruck.spec();
    world
        .bays
        .iter()
        .map(|bay| {
            bay.legs.clone().map(|leg| {
                leg.path
                    .points
                    .iter()
                    .map(|p| {
                        let heading = if leg.reverse {
                            p.heading + std::f64::consts::PI
                        } else {
                            p.heading
                        };
                        world
                            .lanes
                            .iter()
                            .enumerate()
                            .filter(|(_, l)| l.road == 0)
                            .filter_map(|(i, l)| {
                                let pr = l.path.project(p.x, p.y, None);
                                let d = heading - l.path.points[pr.index].heading;
                                let (c, s) = (d.cos(), d.sin());
                                let across = (spec.width_m / 2.0 * c).abs()
                                    + (spec.length_m / 2.0 * s).abs();
                                let along = (spec.length_m / 2.0 * c).abs()
                                    + (spec.width_m / 2.0 * s).abs();
                                let inside =
                                    pr.lateral.abs() < l.path.points[pr.index].half_width + across;
                                let on = pr.s > 0.0 && pr.s < l.path.length();
                                // Travel along a reverse leg is against the
                                // truck's heading.
                                let dir = if leg.reverse { -c } else { c };
                                (inside && on).then_some((i, pr.s, along, dir))
                            })
                            .collect()
                    })
                    .collect()
            })
        })
        .collect()
}

/// Where machines may start on lane `lane_ix` (of length `len`): past the
/// point where a bay's exit joins it, short of where a bay's approach
/// leaves it.
pub(super) fn lane_span(world: &World, lane_ix: usize, len: f64) -> (f64, f64) {
    let truck = MachineKind::HaulTruck.spec().length_m;
    let lo = world
        .bays
        .iter()
        .filter(|b| b.to_lane == lane_ix)
        .map(|b| b.merge_s + truck)
        .fold(0.0, f64::max);
    let hi = world
        .bays
        .iter()
        .filter(|b| b.from_lane == lane_ix)
        .map(|b| b.branch_s - 1.0)
        .fold(len, f64::min);
    (lo, hi)
}

/// Where a machine that left lane `lane_ix` comes back onto it (m): the
/// lane's start, or where a bay's exit joins it.
pub(super) fn entry_s(world: &World, lane_ix: usize) -> f64 {
    world
        .bays
        .iter()
        .filter(|b| b.to_lane == lane_ix)
        .map(|b| b.merge_s)
        .fold(0.0, f64::max)
}

/// The bay a machine on lane `lane_ix` turns off into, if it is a haul
/// truck that has not passed the bay's branch point.
pub(super) fn branch_of(world: &World, lane_ix: usize, agent: &Agent) -> Option<usize> {
    if !cycles(agent.kind) {
        return None;
    }
    world
        .bays
        .iter()
        .position(|b| b.from_lane == lane_ix && agent.s < b.branch_s + 1.0)
}

/// The truck being loaded at the loading bay's spot when the episode
/// starts (the one the world queued at the shovel).
pub(super) fn spawn_at_spot(traffic: &mut Traffic, world: &World, physics: &mut PhysicsWorld) {
    let Some(b) = world.bays.iter().position(|b| b.kind == BayKind::Loading) else {
        return;
    };
    let bay = &world.bays[b];
    let id = traffic.agents.len() as u32 + 1;
    let mut a = super::add_agent(physics, id, MachineKind::HaulTruck, false, 0, 0.0);
    a.lane = None;
    a.bay = Some(InBay {
        bay: b,
        stage: BayStage::Spot {
            until: bay.service_s,
        },
    });
    a.s = bay.legs[1].path.length();
    a.activity = Activity::Loading;
    a.pose = leg_pose(bay, &a, &a.spec());
    traffic.agents.push(a);
}

impl Traffic {
    /// Machines in bays that stand in lane `lane_ix` (turning off, joining,
    /// or at a spot beside its end), as leaders for its traffic: (rear s
    /// on the lane, speed along it).
    pub(super) fn bay_blockers(&self, lane_ix: usize) -> Vec<(f64, f64)> {
        let mut out = Vec::new();
        for a in &self.agents {
            let Some(InBay { bay, stage }) = a.bay else {
                continue;
            };
            let table = &self.bay_lanes[bay];
            let (leg, s) = match stage {
                BayStage::Leg(l) => (l, a.s),
                BayStage::Spot { .. } => (1, f64::INFINITY),
            };
            let points = &table[leg];
            let i = ((s / crate::world::ROUTE_SPACING_M).round() as usize).min(points.len() - 1);
            for &(lane, lane_s, along, dir) in &points[i] {
                if lane == lane_ix {
                    out.push((lane_s - along, a.v * dir));
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::{assert_none_touch, ego_at};
    use super::*;
    use crate::scenario::{AreaSpec, Scenario, TrafficSpec};
    use crate::sim::Simulation;

    fn cycle_scenario(per_km: f64) -> Scenario {
        let mut s = Scenario::load("haul-road-short").expect("builtin");
        s.lidar.clear();
        s.camera.clear();
        s.loading_area = Some(AreaSpec::default());
        s.dumping_area = Some(AreaSpec::default());
        s.traffic = TrafficSpec {
            same_direction_per_km: per_km,
            oncoming_per_km: per_km,
            light_vehicle_share: 0.2,
            ..TrafficSpec::default()
        };
        s
    }

    #[test]
    fn trucks_cycle_through_both_bays_queue_for_the_shovel_and_never_touch() {
        let mut sim = Simulation::new(cycle_scenario(14.0), 3).expect("world");
        assert_eq!(sim.world.bays.len(), 2);
        let ego = ego_at(1e6, 1e6);
        let n = sim.traffic.agents.len();
        let trucks = sim
            .traffic
            .agents
            .iter()
            .filter(|a| cycles(a.kind) && a.lane.is_some())
            .count();
        assert!(trucks >= 4, "{trucks} trucks of {n}");
        // Per agent: the services it went through, in order.
        let mut history: Vec<Vec<Activity>> = vec![Vec::new(); n];
        let mut longest_queue = 0;
        let dt = 0.02;
        for step in 0..(2400.0 / dt) as usize {
            sim.traffic
                .step(&sim.world, &mut sim.physics, &ego, dt, true);
            for (i, a) in sim.traffic.agents.iter().enumerate() {
                if matches!(a.activity, Activity::Loading | Activity::Dumping)
                    && history[i].last() != Some(&a.activity)
                {
                    history[i].push(a.activity);
                    // Loaded only after the shovel, empty after the dump.
                    assert_eq!(a.loaded, a.activity == Activity::Dumping, "agent {}", a.id);
                }
                if a.lane == Some(0) && cycles(a.kind) && !a.loaded {
                    panic!("empty truck {} hauling at step {step}", a.id);
                }
            }
            if step % 25 == 0 {
                let describe = |a: &Agent| {
                    format!(
                        "{} ({:?} {})",
                        a.id,
                        a.bay,
                        sim.traffic.place(&sim.world, a)
                    )
                };
                assert_none_touch(&sim.traffic.agents, step as f64 * dt, describe);
                let on: Vec<&Agent> = sim
                    .traffic
                    .agents
                    .iter()
                    .filter(|a| Traffic::is_on_road(a))
                    .collect();
                // Trucks standing in the reverse lane within 80 m of the
                // loading bay's branch: the queue for the shovel.
                let bay = &sim.world.bays[0];
                let queue = on
                    .iter()
                    .filter(|a| {
                        a.lane == Some(bay.from_lane) && a.v < 0.1 && a.s > bay.branch_s - 80.0
                    })
                    .count();
                longest_queue = longest_queue.max(queue);
            }
        }
        assert!(longest_queue >= 2, "queue of {longest_queue} at the shovel");
        // Full cycles: loaded, hauled and dumped, came back and loaded
        // again.
        let full = history
            .iter()
            .filter(|h| {
                h.windows(3)
                    .any(|w| w == [Activity::Loading, Activity::Dumping, Activity::Loading])
            })
            .count();
        assert!(full >= 2, "{full} full cycles: {history:?}");
    }

    #[test]
    fn a_truck_leaving_the_shovel_waits_for_the_ego_in_its_path() {
        let mut sim = Simulation::new(cycle_scenario(0.0), 3).expect("world");
        let bay = sim.world.bays[0].clone();
        let exit = &bay.legs[2].path;
        let stand = exit.at(exit.length() * 0.6);
        let ego = ego_at(stand.x, stand.y);
        let i = sim
            .traffic
            .agents
            .iter()
            .position(|a| a.bay.is_some())
            .expect("the truck at the spot");
        let dt = 0.02;
        let mut left_spot = false;
        for _ in 0..(bay.service_s + 120.0) as usize * 50 {
            sim.traffic
                .step(&sim.world, &mut sim.physics, &ego, dt, true);
            let a = &sim.traffic.agents[i];
            if a.bay.map(|b| b.stage) == Some(BayStage::Leg(2)) {
                left_spot = true;
                let front = a.s + a.spec().length_m / 2.0;
                assert!(
                    front < stand.s - 6.5 - 1.0,
                    "front {front:.1} m, ego from {:.1} m",
                    stand.s - 6.5
                );
            }
        }
        assert!(left_spot, "loaded and pulling out");
        let a = &sim.traffic.agents[i];
        assert!(
            a.loaded && a.v < 0.05,
            "stopped short of the ego: {:?} v {}",
            a.bay,
            a.v
        );
    }
}
