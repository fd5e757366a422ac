//! The wheel loader at a loading bay (`crate::bay::loader`): it fills its
//! bucket at the face, carries it to the truck standing at the spot, tips
//! it, and goes back, until the truck has its [`LOADER_PASSES`]; then the
//! truck leaves, once the loader has backed off its way out, and the
//! loader fills its bucket for the next.
//!
//! It waits at the face with a full bucket while no truck stands at the
//! spot, stops for the ego in its way, and lets the next truck into the
//! bay only once it is back on its way to the face, clear of the trucks'
//! way in ([`crate::bay::LoaderWork::clear_s`]).

use rapier3d::prelude::*;

use super::cycle::{BayStage, InBay, advance, stop_accel};
use super::{Activity, EgoOnRoad, MachineKind, Traffic, body_pose, sync_body};
use crate::bay::{LoaderWork, footprint};
use crate::world::World;

/// A truck is full after this many passes: six of about 38 t fill a 227 t
/// class body (a Cat 994K with a rock bucket carries 36 to 40 t).
pub const LOADER_PASSES: u32 = 6;
/// Filling the bucket at the face (s).
pub const DIG_S: f64 = 9.0;
/// Tipping the bucket over the body (s).
pub const TIP_S: f64 = 6.0;
/// Clearance the loader keeps to the ego's box (m).
const EGO_MARGIN_M: f64 = 2.0;

/// What the loader is doing.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Phase {
    /// At the face, filling the bucket until this engine time.
    Digging { until: f64 },
    /// At the face with a full bucket, waiting for a truck at the spot.
    Waiting,
    /// Backing out of the face to the V's vertex.
    BackingFromFace,
    /// Driving from the vertex to the truck's side.
    ToTruck,
    /// At the truck, tipping the bucket until this engine time.
    Tipping { until: f64 },
    /// Backing from the truck to the vertex.
    BackingFromTruck,
    /// Driving from the vertex into the face.
    ToFace,
}

impl Phase {
    /// The path it is on (0 `loader-to-face`, 1 `loader-to-truck`) and
    /// which way it travels along it (+1 forwards, -1 backing, 0 standing).
    fn path(self) -> (usize, f64) {
        match self {
            Phase::Digging { .. } | Phase::Waiting => (0, 0.0),
            Phase::BackingFromFace => (0, -1.0),
            Phase::ToTruck => (1, 1.0),
            Phase::Tipping { .. } => (1, 0.0),
            Phase::BackingFromTruck => (1, -1.0),
            Phase::ToFace => (0, 1.0),
        }
    }
}

/// The loader of a loading bay.
#[derive(Clone, Debug)]
pub struct Loader {
    /// Index in `Traffic::agents`.
    pub agent: usize,
    /// Index in `World::bays` of the bay it serves.
    pub bay: usize,
    /// What it is doing.
    pub phase: Phase,
    /// Passes tipped into the truck at the spot.
    pub passes: u32,
}

/// Adds the world's loader (if it has one) to the traffic, at the face,
/// filling its first bucket.
pub(super) fn spawn(traffic: &mut Traffic, world: &World, physics: &mut PhysicsWorld) {
    let (Some(work), Some(bay)) = (
        &world.loader,
        world
            .bays
            .iter()
            .position(|b| b.kind == crate::bay::BayKind::Loading),
    ) else {
        return;
    };
    let id = traffic.agents.len() as u32 + 1;
    let mut a = super::add_agent(physics, id, MachineKind::WheelLoader, false, 0, 0.0);
    a.lane = None;
    a.s = work.paths[0].path.length();
    a.activity = Activity::Working;
    a.pose = pose(work, 0, a.s);
    traffic.loader = Some(Loader {
        agent: traffic.agents.len(),
        bay,
        phase: Phase::Digging { until: DIG_S },
        passes: 0,
    });
    traffic.agents.push(a);
}

/// The loader's pose at `s` along path `path` (it faces along its paths).
fn pose(work: &LoaderWork, path: usize, s: f64) -> Pose {
    body_pose(
        &work.paths[path].path.at(s),
        0.0,
        &MachineKind::WheelLoader.spec(),
    )
}

impl Traffic {
    /// Whether the loader of bay `b` (if it has one) lets the next truck
    /// in: at the face, or on its way there past the trucks' way in.
    pub(super) fn loader_clear(&self, world: &World, b: usize) -> bool {
        let (Some(l), Some(work)) = (&self.loader, &world.loader) else {
            return true;
        };
        if l.bay != b {
            return true;
        }
        let s = self.agents[l.agent].s;
        match l.phase {
            Phase::Digging { .. } | Phase::Waiting => true,
            Phase::ToFace => s >= work.clear_s,
            _ => false,
        }
    }

    /// Moves the loader by `dt`: through its pass, standing for the truck
    /// and for the ego in its way.
    pub(super) fn step_loader(
        &mut self,
        world: &World,
        physics: &mut PhysicsWorld,
        ego: &EgoOnRoad,
        dt: f64,
    ) {
        let (Some(mut l), Some(work)) = (self.loader.clone(), &world.loader) else {
            return;
        };
        let spec = MachineKind::WheelLoader.spec();
        // The truck being loaded: standing at the bay's spot.
        let truck = self.agents.iter().position(|a| {
            matches!(
                a.bay,
                Some(InBay {
                    bay,
                    stage: BayStage::Spot { .. }
                }) if bay == l.bay
            )
        });
        let clock = self.clock + dt;
        let (path, dir) = l.phase.path();
        if dir == 0.0 {
            let a = &mut self.agents[l.agent];
            a.v = 0.0;
            a.a = 0.0;
            a.activity = Activity::Working;
            match l.phase {
                Phase::Digging { until } if clock >= until => {
                    a.loaded = true;
                    l.phase = Phase::Waiting;
                }
                Phase::Waiting if truck.is_some() => l.phase = Phase::BackingFromFace,
                Phase::Waiting => a.activity = Activity::Stopped,
                Phase::Tipping { until } if clock >= until => {
                    a.loaded = false;
                    l.passes += 1;
                    l.phase = Phase::BackingFromTruck;
                }
                _ => {}
            }
            sync_body(physics, a, ego, false);
            self.loader = Some(l);
            return;
        }
        let a = &mut self.agents[l.agent];
        let leg = &work.paths[path].path;
        let len = leg.length();
        // The distance to the path's end in the direction of travel.
        let left = if dir > 0.0 { len - a.s } else { a.s };
        let limit = if dir > 0.0 {
            crate::bay::loader::FORWARD_KMH
        } else {
            crate::bay::loader::REVERSE_KMH
        } / 3.6;
        let mut acc = ((limit - a.v) / dt).clamp(-spec.decel, spec.accel);
        acc = acc.min(stop_accel(a.v, left, spec.decel));
        // The ego in its way: stop short of where its box would meet it (an
        // ego beside or behind it, not in the way, holds nothing).
        let reach = (a.v * a.v / (2.0 * spec.decel) + 3.0).min(left);
        let ego_box = footprint(
            ego.x,
            ego.y,
            ego.heading,
            ego.length_m + 2.0 * EGO_MARGIN_M,
            ego.width_m + 2.0 * EGO_MARGIN_M,
        );
        let blocked = (1..=4).any(|k| {
            let p = leg.at(a.s + dir * reach * k as f64 / 4.0);
            let b = footprint(p.x, p.y, p.heading, spec.length_m, spec.width_m);
            crate::bay::boxes_overlap(&b, &ego_box)
        });
        if blocked {
            acc = acc.min(-spec.decel);
        }
        let (v_new, ds) = advance(a.v, acc, dt);
        a.s = (a.s + dir * ds).clamp(0.0, len);
        a.a = (v_new - a.v) / dt;
        a.v = v_new;
        a.activity = if a.v < 0.05 {
            Activity::Stopped
        } else {
            Activity::Working
        };
        a.pose = pose(work, path, a.s);
        if a.v < 1e-6 && left - ds < 0.02 {
            // At the path's end: the next part of the pass.
            l.phase = match l.phase {
                Phase::BackingFromFace => {
                    a.s = 0.0;
                    Phase::ToTruck
                }
                Phase::ToTruck => Phase::Tipping {
                    until: clock + TIP_S,
                },
                Phase::BackingFromTruck => {
                    a.s = 0.0;
                    Phase::ToFace
                }
                _ => Phase::Digging {
                    until: clock + DIG_S,
                },
            };
            a.activity = Activity::Working;
        }
        sync_body(physics, a, ego, false);
        // The truck is full and the loader off its way out: it leaves on
        // the bay's next step.
        if l.phase == Phase::BackingFromTruck
            && l.passes >= LOADER_PASSES
            && self.agents[l.agent].s <= work.release_s
        {
            l.passes = 0;
            if let Some(t) = truck {
                self.agents[t].bay = Some(InBay {
                    bay: l.bay,
                    stage: BayStage::Spot { until: clock },
                });
            }
        }
        self.loader = Some(l);
    }

    /// The loader's world velocity, if agent `id` is the loader.
    pub(super) fn loader_velocity(&self, world: &World, id: u32) -> Option<[f64; 3]> {
        let (l, work) = (self.loader.as_ref()?, world.loader.as_ref()?);
        let a = &self.agents[l.agent];
        if a.id != id {
            return None;
        }
        let (path, dir) = l.phase.path();
        let h = work.paths[path].path.at(a.s).heading;
        Some([dir * a.v * h.cos(), dir * a.v * h.sin(), 0.0])
    }

    /// The loader's path id, if agent `id` is the loader.
    pub(super) fn loader_place(&self, world: &World, id: u32) -> Option<&'static str> {
        let (l, work) = (self.loader.as_ref()?, world.loader.as_ref()?);
        (self.agents[l.agent].id == id).then(|| work.paths[l.phase.path().0].id)
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::{assert_none_touch, ego_at};
    use super::*;
    use crate::scenario::{Scenario, TrafficSide};
    use crate::sim::Simulation;

    /// A truck on the bay's way in (its approach or reverse leg) only while
    /// the loader is at the face or on its way there past the shared
    /// ground; whether one is.
    fn assert_turns_taken(t: &Traffic, work: &LoaderWork) -> bool {
        let l = t.loader.as_ref().expect("a loader");
        let entering = t.agents.iter().any(|a| {
            a.bay.is_some_and(|b| {
                b.bay == l.bay && matches!(b.stage, BayStage::Leg(0) | BayStage::Leg(1))
            })
        });
        if entering {
            let s = t.agents[l.agent].s;
            assert!(
                matches!(l.phase, Phase::Digging { .. } | Phase::Waiting)
                    || (l.phase == Phase::ToFace && s >= work.clear_s),
                "a truck turns in while the loader is {:?} at {s:.1} m",
                l.phase
            );
        }
        entering
    }

    fn loader_sim(seed: u64, side: TrafficSide) -> Simulation {
        let mut s = Scenario::load("haul-cycle-wheel-loader").expect("builtin");
        s.road.traffic_side = side;
        s.lidar.clear();
        s.camera.clear();
        Simulation::new(s, seed).expect("world")
    }

    /// Over 20 minutes of the cycle, far from the ego: every truck that
    /// leaves the loading spot got six passes, loaded; the loader drives
    /// both ways along both its paths; the next truck turns in only once
    /// the loader is on its way back to the face; nobody touches. On both
    /// traffic sides.
    #[test]
    fn the_wheel_loader_fills_each_truck_in_six_passes_and_takes_turns_with_the_next() {
        for (seed, side) in [(3, TrafficSide::Right), (8, TrafficSide::Left)] {
            cycle_with_a_loader(seed, side);
        }
    }

    fn cycle_with_a_loader(seed: u64, side: TrafficSide) {
        let mut sim = loader_sim(seed, side);
        let work = sim.world.loader.clone().expect("the loader's paths");
        assert!(
            !sim.world
                .fixtures
                .iter()
                .any(|f| f.kind == MachineKind::Excavator),
            "no shovel"
        );
        let l = sim.traffic.loader.clone().expect("a loader");
        let li = l.agent;
        assert_eq!(sim.traffic.agents[li].kind, MachineKind::WheelLoader);
        let ego = ego_at(1e6, 1e6);
        let dt = 0.05;
        let (mut tips, mut departures, mut arrivals) = (0u32, Vec::new(), 0);
        let mut last_phase = l.phase;
        let mut at_spot: Option<u32> = sim
            .traffic
            .agents
            .iter()
            .find(|a| {
                matches!(a.bay.map(|b| b.stage), Some(BayStage::Spot { .. }))
                    && a.bay.is_some_and(|b| b.bay == l.bay)
            })
            .map(|a| a.id);
        // Per path, backing and forwards.
        let mut fastest = [[0.0f64; 2]; 2];
        for step in 0..(1200.0 / dt) as usize {
            sim.traffic
                .step(&sim.world, &mut sim.physics, &ego, dt, true);
            let t = &sim.traffic;
            let l = t.loader.as_ref().expect("a loader");
            let (path, dir) = l.phase.path();
            if dir != 0.0 {
                let f = &mut fastest[path][usize::from(dir > 0.0)];
                *f = f.max(t.agents[li].v);
            }
            if l.phase != last_phase {
                if let Phase::Tipping { .. } = l.phase {
                    tips += 1;
                    assert!(at_spot.is_some(), "tipping with no truck at the spot");
                }
                last_phase = l.phase;
            }
            let now = t
                .agents
                .iter()
                .find(|a| {
                    a.bay.is_some_and(|b| b.bay == l.bay)
                        && matches!(a.bay.map(|b| b.stage), Some(BayStage::Spot { .. }))
                })
                .map(|a| a.id);
            if now != at_spot {
                if let Some(id) = at_spot {
                    let a = t.agents.iter().find(|a| a.id == id).expect("agent");
                    assert!(a.loaded, "truck {id} left the spot empty");
                    departures.push(tips);
                    tips = 0;
                }
                if now.is_some() {
                    arrivals += 1;
                }
                at_spot = now;
            }
            assert_turns_taken(t, &work);
            {
                let describe = |a: &super::super::Agent| {
                    format!("{} {:?} ({})", a.id, a.kind, t.place(&sim.world, a))
                };
                assert_none_touch(&t.agents, step as f64 * dt, describe);
            }
        }
        // The truck there at the start and the ones after it, six passes
        // each (the first was empty when the episode began).
        assert!(
            departures.len() >= 3,
            "{departures:?} passes per truck, {arrivals} arrivals"
        );
        assert!(
            departures.iter().all(|&n| n == LOADER_PASSES),
            "{departures:?}"
        );
        assert!(arrivals >= 3, "{arrivals} trucks came to the spot");
        for (p, v) in fastest.iter().enumerate() {
            assert!(
                v[0] > 1.5 && v[1] > 1.5,
                "{side:?}: {} at {v:.2?} m/s at most (backing, forwards)",
                work.paths[p].id
            );
        }
    }

    /// The loader stands for the ego in its way and goes on once it has
    /// gone.
    #[test]
    fn the_wheel_loader_stops_for_the_ego_in_its_way() {
        let mut sim = loader_sim(3, TrafficSide::Right);
        let work = sim.world.loader.clone().expect("paths");
        let li = sim.traffic.loader.as_ref().expect("loader").agent;
        // Across the loader's way a metre past where its bucket comes to
        // tip (where the truck would stand).
        let to_truck = &work.paths[1].path;
        let p = to_truck.at(to_truck.length());
        let ahead = 17.8 / 2.0 + 7.6 / 2.0 + 1.0;
        let ego = EgoOnRoad {
            heading: p.heading + std::f64::consts::FRAC_PI_2,
            ..ego_at(p.x + ahead * p.heading.cos(), p.y + ahead * p.heading.sin())
        };
        let dt = 0.05;
        for _ in 0..(300.0 / dt) as usize {
            sim.traffic
                .step(&sim.world, &mut sim.physics, &ego, dt, true);
            let l = sim.traffic.loader.as_ref().expect("loader");
            let a = &sim.traffic.agents[li];
            let (path, _) = l.phase.path();
            let q = work.paths[path].path.at(a.s);
            let mine = footprint(q.x, q.y, q.heading, 17.8, 6.6);
            let theirs = footprint(ego.x, ego.y, ego.heading, ego.length_m, ego.width_m);
            assert!(
                !crate::bay::boxes_overlap(&mine, &theirs),
                "{:?} at {:.1}",
                l.phase,
                a.s
            );
        }
        let l = sim.traffic.loader.clone().expect("loader");
        assert!(
            l.passes == 0 && l.phase == Phase::ToTruck,
            "held short of the truck: {l:?}"
        );
        assert!(sim.traffic.agents[li].v < 0.05);
        // The ego goes: the loader tips its bucket.
        let away = ego_at(1e6, 1e6);
        for _ in 0..(60.0 / dt) as usize {
            sim.traffic
                .step(&sim.world, &mut sim.physics, &away, dt, true);
        }
        let l = sim.traffic.loader.as_ref().expect("loader");
        assert!(
            l.passes >= 1 || matches!(l.phase, Phase::Tipping { .. }),
            "{l:?}"
        );
    }

    /// Held by the ego after the truck it filled has left, short of the
    /// ground it shares with the trucks' way in, the loader keeps the next
    /// truck waiting at the branch; once the ego has gone, it turns in.
    #[test]
    fn the_next_truck_waits_while_the_loader_is_held_on_the_shared_ground() {
        let mut sim = loader_sim(3, TrafficSide::Right);
        let work = sim.world.loader.clone().expect("paths");
        let far = ego_at(1e6, 1e6);
        let dt = 0.05;
        let released = |t: &Traffic| {
            let l = t.loader.as_ref().expect("loader");
            l.phase == Phase::BackingFromTruck && l.passes == 0
        };
        let mut steps = 0;
        while !released(&sim.traffic) {
            sim.traffic
                .step(&sim.world, &mut sim.physics, &far, dt, true);
            steps += 1;
            assert!(
                steps < (900.0 / dt) as usize,
                "the first truck never filled"
            );
        }
        // A metre behind the loader's rear at the vertex, across it (within
        // the loader's 2 m margin).
        let v = work.paths[0].path.points[0];
        let back = 17.8 / 2.0 + 1.0 + 7.6 / 2.0;
        let ego = EgoOnRoad {
            heading: v.heading + std::f64::consts::FRAC_PI_2,
            ..ego_at(v.x - back * v.heading.cos(), v.y - back * v.heading.sin())
        };
        let bay = &sim.world.bays[0];
        let mut queued = false;
        for _ in 0..(300.0 / dt) as usize {
            sim.traffic
                .step(&sim.world, &mut sim.physics, &ego, dt, true);
            let t = &sim.traffic;
            assert!(!assert_turns_taken(t, &work), "a truck turned in");
            queued |= t.agents.iter().any(|a| {
                a.lane == Some(bay.from_lane) && a.v < 0.05 && (a.s - bay.branch_s).abs() < 2.0
            });
        }
        let l = sim.traffic.loader.clone().expect("loader");
        assert!(l.phase == Phase::BackingFromTruck, "held: {l:?}");
        assert!(queued, "the next truck waits at the branch");
        let mut turned_in = false;
        for _ in 0..(200.0 / dt) as usize {
            sim.traffic
                .step(&sim.world, &mut sim.physics, &far, dt, true);
            turned_in |= assert_turns_taken(&sim.traffic, &work);
        }
        assert!(turned_in, "the next truck turns in once the loader is back");
    }

    /// An ego close behind the loader as it drives away from it does not
    /// hold it: it goes on into the face.
    #[test]
    fn an_ego_behind_the_loader_does_not_hold_it() {
        let mut sim = loader_sim(3, TrafficSide::Right);
        let work = sim.world.loader.clone().expect("paths");
        let li = sim.traffic.loader.as_ref().expect("loader").agent;
        let far = ego_at(1e6, 1e6);
        let dt = 0.05;
        let phase = |t: &Traffic| t.loader.as_ref().expect("loader").phase;
        let mut steps = 0;
        while phase(&sim.traffic) != Phase::ToFace || sim.traffic.agents[li].s < 1.0 {
            sim.traffic
                .step(&sim.world, &mut sim.physics, &far, dt, true);
            steps += 1;
            assert!(steps < (300.0 / dt) as usize, "never back at the vertex");
        }
        // A metre behind its rear, across its path.
        let p = work.paths[0].path.at(sim.traffic.agents[li].s);
        let back = 17.8 / 2.0 + 1.0 + 7.6 / 2.0;
        let ego = EgoOnRoad {
            heading: p.heading + std::f64::consts::FRAC_PI_2,
            ..ego_at(p.x - back * p.heading.cos(), p.y - back * p.heading.sin())
        };
        let mut dug = false;
        for _ in 0..(30.0 / dt) as usize {
            sim.traffic
                .step(&sim.world, &mut sim.physics, &ego, dt, true);
            dug |= matches!(phase(&sim.traffic), Phase::Digging { .. });
        }
        assert!(dug, "held by the ego behind it");
        // Backing out of the face, towards the ego, it stands short of it.
        assert_eq!(phase(&sim.traffic), Phase::BackingFromFace);
        assert!(sim.traffic.agents[li].v < 0.05);
    }
}
