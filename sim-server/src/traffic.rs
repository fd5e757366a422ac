//! Other machines on the haul road and the behavior engine that drives them.
//!
//! Agents move along the lane graph's lanes (`world::Lane`) as kinematic
//! rapier bodies, so the ego truck collides with them and the LiDAR sees
//! them. Their longitudinal behavior is the Intelligent Driver Model (IDM,
//! Treiber et al. 2000) with mine-site parameters: a standstill gap and a
//! time headway that give the 50 m following distance common in site rules
//! at haul speed, and a desired speed that is the lowest of the lane's
//! limit, the machine's top speed, and what its power can hold on the local
//! grade (a loaded truck crawls up a ramp). The leader of an agent is the
//! nearest machine ahead in its lane: another agent, a static obstacle, or
//! the ego truck, so agents slow for, stop and queue behind the ego.
//! Where the site allows it, light vehicles pass slower haul trucks on a
//! road wide enough to do it without a gap in the oncoming traffic
//! (`pass.rs`).
//!
//! Like CARLA's hybrid physics mode, only agents within
//! [`PHYSICS_RADIUS_M`] of the ego have a body in the rapier world (moved
//! every physics step, seen by the LiDAR, able to collide with the ego);
//! the engine moves every agent, far ones included, and the ground truth
//! comes from the engine, not from rapier. Machines beyond
//! [`FINE_RADIUS_M`] move once a tick rather than on every physics step
//! (see `coarse`). An agent that reaches the end of its lane leaves
//! and re-enters at the start once the entry is clear.
//!
//! Everything is deterministic: placement draws from the episode seed, and
//! updates run in a fixed order.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;

mod cycle;
mod loader;
mod pass;
pub mod shape;
mod turn;

pub use cycle::{BayStage, InBay};
pub use pass::{LATERAL_SPEED, PASS_CLEARANCE_M, Pass, PassPhase};

use crate::junction::{Approach, EGO_CLAIM_DECEL, Rank, STOP_LINE_M, must_wait};
use crate::scenario::{ObstacleKind, Scenario};
use crate::world::{Lane, Route, World};

/// What kind of machine an agent is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum MachineKind {
    /// A 220-240 t class rigid-frame haul truck.
    HaulTruck,
    /// A light vehicle (pickup).
    LightVehicle,
    /// A boulder on the road.
    Boulder,
    /// A haul truck stopped on the road.
    BrokenDownTruck,
    /// A traffic cone marking a work zone.
    Cone,
    /// An excavator (face shovel) at the loading face.
    Excavator,
    /// A large wheel loader standing on the road (it does not drive).
    WheelLoader,
    /// Rock spilled from a truck's body: a low heap across part of a lane.
    FallenMaterial,
}

/// Dimensions and drive limits of a machine (see the table in
/// sim-server/README.md for sources).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MachineSpec {
    /// Overall length (m).
    pub length_m: f64,
    /// Overall width (m).
    pub width_m: f64,
    /// Overall height (m).
    pub height_m: f64,
    /// Empty mass (kg).
    pub empty_mass_kg: f64,
    /// Mass with a full payload (kg); the empty mass for machines that
    /// carry none.
    pub loaded_mass_kg: f64,
    /// Top speed (m/s).
    pub max_speed: f64,
    /// Power at the wheels (W); 0 for static machines.
    pub power_w: f64,
    /// IDM maximum acceleration (m/s^2).
    pub accel: f64,
    /// IDM comfortable deceleration (m/s^2).
    pub decel: f64,
    /// IDM standstill gap to the leader (m).
    pub min_gap_m: f64,
    /// IDM time headway (s).
    pub headway_s: f64,
}

impl MachineSpec {
    /// The spec of something that never drives: a box of a size and mass.
    fn fixed(length_m: f64, width_m: f64, height_m: f64, mass_kg: f64) -> MachineSpec {
        MachineSpec {
            length_m,
            width_m,
            height_m,
            empty_mass_kg: mass_kg,
            loaded_mass_kg: mass_kg,
            max_speed: 0.0,
            power_w: 0.0,
            accel: 0.0,
            decel: 0.0,
            min_gap_m: 0.0,
            headway_s: 0.0,
        }
    }
}

impl MachineKind {
    /// The machine's spec.
    pub fn spec(self) -> MachineSpec {
        match self {
            // Caterpillar 793F class; same figures as the ego (vehicle.rs).
            MachineKind::HaulTruck | MachineKind::BrokenDownTruck => MachineSpec {
                length_m: 13.0,
                width_m: 7.6,
                height_m: 6.5,
                empty_mass_kg: 159_000.0,
                loaded_mass_kg: 390_000.0,
                max_speed: 60.0 / 3.6,
                power_w: 1_790_000.0,
                accel: 0.5,
                decel: 1.5,
                min_gap_m: 12.0,
                headway_s: 3.5,
            },
            // Toyota Land Cruiser 79 double-cab pickup class.
            MachineKind::LightVehicle => MachineSpec {
                length_m: 5.2,
                width_m: 1.9,
                height_m: 2.0,
                empty_mass_kg: 2_300.0,
                loaded_mass_kg: 3_300.0,
                max_speed: 60.0 / 3.6,
                power_w: 130_000.0,
                accel: 1.5,
                decel: 2.5,
                min_gap_m: 8.0,
                headway_s: 3.0,
            },
            // Komatsu PC4000 / Cat 6040 class face shovel (about 400 t):
            // the tracks and house as one box, the boom not modelled.
            MachineKind::Excavator => MachineSpec::fixed(10.0, 8.2, 7.5, 392_000.0),
            // A 900 mm mine-site traffic cone (orange, reflective collar).
            MachineKind::Cone => MachineSpec::fixed(0.5, 0.5, 0.9, 7.0),
            // A 2 m boulder.
            MachineKind::Boulder => MachineSpec::fixed(2.0, 2.0, 1.6, 8_500.0),
            // Caterpillar 994K class wheel loader, bucket lowered: about
            // 247 t operating weight, 38 t in the bucket, 21 km/h top
            // speed; on a pad it drives at walking pace (`bay::loader`).
            MachineKind::WheelLoader => MachineSpec {
                loaded_mass_kg: 285_000.0,
                max_speed: 21.0 / 3.6,
                power_w: 1_000_000.0,
                accel: 0.6,
                decel: 1.2,
                min_gap_m: 5.0,
                headway_s: 2.0,
                ..MachineSpec::fixed(17.8, 6.6, 6.9, 247_000.0)
            },
            // A spill of broken rock from an overloaded body: 6 m along the
            // lane, 3.5 m across, 1.2 m high (about 30 t), above the
            // truck's ground clearance.
            MachineKind::FallenMaterial => MachineSpec::fixed(6.0, 3.5, 1.2, 30_000.0),
        }
    }

    /// Code stored in its collider's `user_data`, so ray casts know what
    /// they hit (the LiDAR's reflectivity).
    pub fn code(self) -> u128 {
        match self {
            MachineKind::HaulTruck => 1,
            MachineKind::LightVehicle => 2,
            MachineKind::Boulder => 3,
            MachineKind::BrokenDownTruck => 4,
            MachineKind::Cone => 5,
            MachineKind::Excavator => 6,
            MachineKind::WheelLoader => 7,
            MachineKind::FallenMaterial => 8,
        }
    }
}

/// Rolling resistance of a maintained haul road.
const ROLLING_RESISTANCE: f64 = 0.02;
/// Share of the wheel power that holds speed on a grade.
const GRADE_POWER_SHARE: f64 = 0.85;
/// Hardest deceleration any machine applies, in an emergency (m/s^2).
const EMERGENCY_DECEL: f64 = 6.0;
/// The longest machine on the road (m): a haul truck.
const LONGEST_M: f64 = 13.0;
/// How far ahead an agent looks for its leader (m).
const LOOKAHEAD_M: f64 = 250.0;
/// Agents closer than this to the ego (m) have an enabled rapier body:
/// beyond the LiDAR's 200 m range plus the distance two machines close in
/// a tick.
pub const PHYSICS_RADIUS_M: f64 = 260.0;
/// Machines on a lane farther than this from the ego (m), with no body,
/// no junction claim and no pass under way, move once a tick (the tick's
/// last physics step, over the whole tick) rather than on every physics
/// step: the physics radius plus well over what the ego and a machine
/// close in a tick, so none is near before it steps finely again.
pub const FINE_RADIUS_M: f64 = PHYSICS_RADIUS_M + 40.0;

/// What an agent is doing.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Activity {
    /// Driving at its desired speed (no leader close enough to matter).
    Driving,
    /// Adjusting to a leader ahead.
    Following,
    /// Standing, held by a leader or a static machine.
    Stopped,
    /// Off the road, waiting for its lane's entry to clear.
    Waiting,
    /// A static obstacle.
    Static,
    /// Standing at a loading bay's spot, being loaded.
    Loading,
    /// Standing at a dumping bay's spot, tipping its load.
    Dumping,
    /// Passing a slower machine.
    Overtaking,
    /// A wheel loader at work: filling its bucket, carrying it, tipping it.
    Working,
}

/// One machine on the road.
#[derive(Clone, Debug)]
pub struct Agent {
    /// Stable id, unique in the episode.
    pub id: u32,
    /// What it is.
    pub kind: MachineKind,
    /// Carrying a payload.
    pub loaded: bool,
    /// Index of its lane in `World::lanes`; `None` for static obstacles
    /// placed by road position.
    pub lane: Option<usize>,
    /// Distance along its lane (m), centre of the machine.
    pub s: f64,
    /// Speed along the lane (m/s).
    pub v: f64,
    /// Acceleration over the last step (m/s^2).
    pub a: f64,
    /// What it is doing.
    pub activity: Activity,
    /// world_from_agent, the centre of its box (kept by the engine).
    pub pose: Pose,
    /// Its kinematic (or fixed) rigid body, enabled only near the ego.
    pub body: RigidBodyHandle,
    /// Its box collider.
    pub collider: ColliderHandle,
    /// The junction (index in `World::junctions`) whose box it has
    /// claimed: it is committed to cross, and crossing traffic waits.
    pub claim: Option<usize>,
    /// The junction short of whose box it stands for room past it (see
    /// `junction::Approach::held`).
    pub held: Option<usize>,
    /// Where it is in a loading or dumping bay (`lane` is then `None` and
    /// `s` the distance along the bay's leg).
    pub bay: Option<InBay>,
    /// The pass it is making, if it is overtaking.
    pub pass: Option<Pass>,
}

impl Agent {
    /// The machine's spec.
    pub fn spec(&self) -> MachineSpec {
        self.kind.spec()
    }

    /// Mass (kg).
    pub fn mass_kg(&self) -> f64 {
        let s = self.spec();
        if self.loaded {
            s.loaded_mass_kg
        } else {
            s.empty_mass_kg
        }
    }
}

/// The ego truck as the traffic sees it.
#[derive(Clone, Copy, Debug)]
pub struct EgoOnRoad {
    /// World x, y (m).
    pub x: f64,
    /// World y (m).
    pub y: f64,
    /// Speed (m/s).
    pub speed: f64,
    /// Length (m).
    pub length_m: f64,
    /// Width (m).
    pub width_m: f64,
    /// Heading (rad).
    pub heading: f64,
    /// Route distance of its box's centre (m); only read at junctions (0
    /// where the world has none).
    pub route_s: f64,
    /// Carrying a payload (a junction's right of way).
    pub loaded: bool,
}

/// No machine starts closer to a junction box than this (m): it could not
/// stop for one that crosses first.
const SPAWN_CLEAR_M: f64 = 60.0;

/// Below this speed (m/s) the ego stands: at a junction's line it waits
/// and claims nothing.
const EGO_STANDING_MPS: f64 = 0.3;

/// A machine standing past a junction box (slower than this, m/s) with no
/// room behind it for the next to clear the box keeps the next out.
const EXIT_MOVING_MPS: f64 = 1.0;

/// How fast the ego is taken to pull away at a junction (m/s^2).
const EGO_JUNCTION_ACCEL: f64 = 0.5;

/// Where the ego is on a lane, for the agents in it.
#[derive(Clone, Copy, Debug)]
struct EgoInLane {
    s: f64,
    speed: f64,
}

/// A machine re-enters its lane only when the ego is farther than this from
/// the lane's start (m): beyond the LiDARs' 200 m range, with margin.
pub const ENTRY_SIGHT_M: f64 = 300.0;

/// Every agent of an episode and the behavior engine.
pub struct Traffic {
    /// The agents, in id order.
    pub agents: Vec<Agent>,
    /// Last ego projection index per lane (search hint).
    ego_hints: Vec<Option<usize>>,
    /// Static obstacles blocking each lane: (s on the lane, length).
    lane_obstacles: Vec<Vec<(f64, f64)>>,
    /// Per lane, the stretches (s from, s to) where the other lane is
    /// closed (a work zone): traffic detours through this lane there, so
    /// this lane's machines wait at the stretch's entry while the ego is
    /// in it.
    sections: Vec<Vec<(f64, f64)>>,
    /// Grade of each lane, per lane point (rise over run).
    grades: Vec<Vec<f64>>,
    /// Road friction over the dry value: drivers brake more gently and
    /// keep longer gaps on a slippery road.
    grip_ratio: f64,
    /// Each lane point's grip ratio where the road has stretches in
    /// another condition (empty where it has none): the slipperiest ground
    /// of the lane from [`GRIP_BEHIND_M`] behind the point to
    /// [`GRIP_AHEAD_M`] ahead, so a machine slows and keeps its gaps for a
    /// muddy stretch before it reaches it and until it is off it.
    grips: Vec<Vec<f64>>,
    /// Engine time (s).
    clock: f64,
    /// Per agent id, when a machine that left a crossing road's lane may
    /// come back (engine time): a seeded exponential wait, so that the
    /// crossing traffic's gaps are random rather than the same cycle
    /// repeated (its machines recirculate).
    hold_until: std::collections::HashMap<u32, f64>,
    /// Mean of that wait (s): the mean gap between machines at the lane's
    /// limit.
    crossing_gap_s: f64,
    /// Draws the waits.
    rng: ChaCha8Rng,
    /// Face shovels: index in `agents` and the heading they swing about.
    swings: Vec<(usize, f64)>,
    /// Per bay, per leg, per leg point: the lanes a truck there overlaps,
    /// with its distance along each and how much of its speed runs along
    /// it (`cycle::bay_lanes`).
    bay_lanes: Vec<cycle::BayLanes>,
    /// Whether light vehicles may pass slower trucks (the scenario's
    /// `traffic.overtaking`).
    overtaking: bool,
    /// Per lane, which side of it the road's centre line is (+1 left, -1
    /// right, 0 where nobody passes).
    sides: Vec<f64>,
    /// The junctions' turns.
    turns: turn::Turns,
    /// The wheel loader loading the trucks, where one does.
    loader: Option<loader::Loader>,
    /// Whether far machines move on every physics step too (the
    /// scenario's `traffic.far_full_rate`; otherwise at the tick rate).
    far_full_rate: bool,
    /// Per agent, the time it has not been moved by yet (s): a far machine
    /// waits for the tick's last physics step, then moves over all of it.
    lag: Vec<f64>,
}

/// A face shovel's load cycle (s): it swings from the face to a truck
/// beside it and back, 90 degrees in all.
pub const SWING_PERIOD_S: f64 = 30.0;
/// Half of that swing (rad), either side of facing the face.
pub const SWING_HALF_RAD: f64 = std::f64::consts::FRAC_PI_4;

/// Whether an agent on `lane` may wait for the tick's last physics step
/// to move (see [`FINE_RADIUS_M`]): far from the ego, without a body, not
/// on a junction's turn, not claiming a box or held short of one, not
/// passing.
fn coarse(agent: &Agent, lane: &Lane, physics: &PhysicsWorld, ego: &EgoOnRoad) -> bool {
    let p = agent.pose.translation;
    let (dx, dy) = (p.x as f64 - ego.x, p.y as f64 - ego.y);
    dx * dx + dy * dy > FINE_RADIUS_M * FINE_RADIUS_M
        && lane.turn.is_none()
        && agent.claim.is_none()
        && agent.held.is_none()
        && agent.pass.is_none()
        && !physics.bodies[agent.body].is_enabled()
}

/// The lane pose at distance `s`: position, heading, grade.
fn lane_pose(lane: &Route, s: f64) -> (f64, f64, f64, f64, f64) {
    let p = lane.at(s);
    let q = lane.at(s + 2.0);
    let r = lane.at(s - 2.0);
    let run = (q.s - r.s).max(1e-6);
    let grade = (q.z - r.z) / run;
    (p.x, p.y, p.z, p.heading, grade)
}

/// Desired speed on a grade: the lowest of the limit, the machine's top
/// speed and the speed its power holds against grade and rolling
/// resistance, `P / (m g (grade + rr))`.
pub fn desired_speed(spec: &MachineSpec, mass_kg: f64, limit: f64, grade: f64) -> f64 {
    let resist = (grade + ROLLING_RESISTANCE).max(0.005);
    let power_limited = GRADE_POWER_SHARE * spec.power_w / (mass_kg * 9.81 * resist);
    limit.min(spec.max_speed).min(power_limited)
}

/// IDM acceleration for speed `v`, desired speed `v0`, and a leader at
/// bumper-to-bumper `gap` closing at `dv` (own speed minus leader's).
pub fn idm_accel(spec: &MachineSpec, v: f64, v0: f64, leader: Option<(f64, f64)>) -> f64 {
    let free = if v0 > 0.0 {
        1.0 - (v / v0).powi(4)
    } else {
        -1.0
    };
    let interaction = match leader {
        Some((gap, dv)) => {
            let s_star = spec.min_gap_m
                + (v * spec.headway_s + v * dv / (2.0 * (spec.accel * spec.decel).sqrt())).max(0.0);
            (s_star / gap.max(0.1)).powi(2)
        }
        None => 0.0,
    };
    (spec.accel * (free - interaction)).max(-EMERGENCY_DECEL)
}

/// The `user_data` of an agent's collider: its kind's code in the low 32
/// bits, its id above them (so a contact names the agent it touched).
pub fn collider_user_data(kind: MachineKind, id: u32) -> u128 {
    kind.code() | (u128::from(id) << 32)
}

/// The kind and id of the agent a collider's `user_data` names, or `None`
/// for terrain (whose `user_data` is 0).
pub fn agent_of_user_data(user_data: u128) -> Option<(MachineKind, u32)> {
    let kind = match user_data & 0xffff_ffff {
        1 => MachineKind::HaulTruck,
        2 => MachineKind::LightVehicle,
        3 => MachineKind::Boulder,
        4 => MachineKind::BrokenDownTruck,
        5 => MachineKind::Cone,
        6 => MachineKind::Excavator,
        7 => MachineKind::WheelLoader,
        8 => MachineKind::FallenMaterial,
        _ => return None,
    };
    Some((kind, (user_data >> 32) as u32))
}

/// The parts of a machine's shape ([`shape::parts`]) at its kind's size.
pub fn machine_parts(kind: MachineKind, loaded: bool) -> Vec<shape::Part> {
    let s = kind.spec();
    shape::parts(
        kind,
        loaded,
        s.length_m as f32,
        s.width_m as f32,
        s.height_m as f32,
    )
}

/// A machine's collider: the compound of its parts.
fn machine_collider(kind: MachineKind, id: u32, loaded: bool) -> ColliderBuilder {
    ColliderBuilder::new(shape::compound(&machine_parts(kind, loaded)))
        .friction(0.6)
        .user_data(collider_user_data(kind, id))
}

fn lane_body_pose(lane: &Route, s: f64, spec: &MachineSpec) -> Pose {
    let (.., grade) = lane_pose(lane, s);
    body_pose(&lane.at(s), grade, spec)
}

/// The box pose of a machine at lane point `p` on `grade`.
fn body_pose(p: &crate::world::RoutePoint, grade: f64, spec: &MachineSpec) -> Pose {
    Pose::from_parts(
        Vector::new(
            p.x as f32,
            p.y as f32,
            (p.z + spec.height_m / 2.0 + 0.05) as f32,
        ),
        Rotation::from_rotation_z(p.heading as f32)
            * Rotation::from_rotation_y(-grade.atan() as f32),
    )
}

/// The nearest of `candidates` (rear s, speed) ahead of a machine whose
/// front is at `front_s` (the first of equally near ones).
fn nearest_ahead(
    front_s: f64,
    candidates: impl IntoIterator<Item = (f64, f64)>,
) -> Option<(f64, f64)> {
    candidates
        .into_iter()
        .filter(|&(rear, _)| rear > front_s - 0.5)
        .min_by(|a, b| a.0.total_cmp(&b.0))
}

/// Grade at `s` from a lane's per-point table.
fn grade_at(grades: &[f64], s: f64) -> f64 {
    let i = (s.max(0.0) / crate::world::ROUTE_SPACING_M) as usize;
    grades[i.min(grades.len().saturating_sub(1))]
}

impl Traffic {
    /// Places the scenario's traffic and obstacles in `physics`: agents at
    /// seeded random gaps along both lanes (same-direction ones only ahead
    /// of the ego's start), obstacles where the scenario puts them.
    pub fn spawn(
        scn: &Scenario,
        world: &World,
        physics: &mut PhysicsWorld,
        seed: u64,
        ego: &EgoOnRoad,
    ) -> Traffic {
        // A stream of its own, so traffic never shifts the world's draws.
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x7472_6166_6669_6300);
        let mut agents = Vec::new();
        let t = &scn.traffic;
        let ego_len = crate::vehicle::TruckSpec::default().length_m as f64;
        let turns = turn::Turns::new(world);
        for (lane_ix, lane) in world.lanes.iter().enumerate() {
            let per_km = match (lane.road, lane_ix) {
                _ if lane.turn.is_some() => 0.0,
                (0, 0) => t.same_direction_per_km,
                (0, _) => t.oncoming_per_km,
                _ => t.crossing_per_km,
            };
            if per_km <= 0.0 {
                continue;
            }
            let len = lane.path.length();
            let mean_gap = 1000.0 / per_km;
            // Where bays turn off and join, machines start between them;
            // on a T-junction's arm, clear of its turns.
            let (lo, hi) = turns.spawn_span(world, lane_ix, cycle::lane_span(world, lane_ix, len));
            // Same-direction traffic starts ahead of the ego. At a
            // junction, the first machine of one lane (a crossing road's,
            // or the oncoming lane the ego turns across) is timed to reach
            // the box when the ego would at its limit: the ego meets the
            // right of way whatever the draw.
            let mut s = (if lane_ix == 0 {
                ego_len / 2.0 + t.ego_clearance_m
            } else if let Some(s) = timed_start(world, lane_ix, ego, t.oncoming_per_km > 0.0) {
                s
            } else {
                rng.random_range(0.0..mean_gap.min(len))
            })
            .max(lo);
            loop {
                let kind = if rng.random::<f64>() < t.light_vehicle_share {
                    MachineKind::LightVehicle
                } else {
                    MachineKind::HaulTruck
                };
                let spec = kind.spec();
                s += spec.length_m / 2.0;
                // Nobody starts in a junction box or about to enter one.
                for c in world
                    .junctions
                    .iter()
                    .flat_map(|j| &j.crossings)
                    .filter(|c| c.lane == lane_ix)
                {
                    let (lo, hi) = (c.entry_s - SPAWN_CLEAR_M, c.exit_s + 5.0);
                    if s + spec.length_m / 2.0 > lo && s - spec.length_m / 2.0 < hi {
                        s = hi + spec.length_m / 2.0;
                    }
                }
                if s + spec.length_m / 2.0 > hi {
                    break;
                }
                let id = agents.len() as u32 + 1;
                let loaded = lane_loaded(lane, !world.bays.is_empty());
                let mut agent = add_agent(physics, id, kind, loaded, lane_ix, s);
                // Start at the desired speed of the spot.
                let (.., grade) = lane_pose(&lane.path, s);
                agent.v = desired_speed(&spec, agent.mass_kg(), lane.path.at(s).speed_limit, grade);
                agent.pose = lane_body_pose(&lane.path, s, &spec);
                agents.push(agent);
                // Exponential gaps, never closer than a safe following gap.
                let safe = spec.min_gap_m + agent_speed_headway(&spec, &agents);
                let draw: f64 = rng.random_range(1e-6..1.0);
                s += spec.length_m / 2.0 + safe.max(-draw.ln() * mean_gap);
            }
        }
        let obstacles = scn.obstacle.iter().map(|o| {
            let kind = match o.kind {
                ObstacleKind::Boulder => MachineKind::Boulder,
                ObstacleKind::BrokenDownTruck => MachineKind::BrokenDownTruck,
                ObstacleKind::WheelLoader => MachineKind::WheelLoader,
                ObstacleKind::FallenMaterial => MachineKind::FallenMaterial,
            };
            let p = world.road.at(o.s_m);
            let [x, y] = p.beside(o.lateral_m);
            let base = [x, y, p.z];
            (kind, base, p.heading, o.s_m)
        });
        let fixtures = world.fixtures.iter().map(|f| {
            let pr = world.road.project(f.base[0], f.base[1], None);
            (f.kind, f.base, f.heading, pr.s)
        });
        let mut swings = Vec::new();
        for (kind, base, heading, road_s) in obstacles.chain(fixtures).collect::<Vec<_>>() {
            let spec = kind.spec();
            let pose = Pose::from_parts(
                Vector::new(
                    base[0] as f32,
                    base[1] as f32,
                    (base[2] + spec.height_m / 2.0) as f32,
                ),
                Rotation::from_rotation_z(heading as f32),
            );
            // A face shovel swings (a kinematic body); the rest stand.
            let builder = if kind == MachineKind::Excavator {
                swings.push((agents.len(), heading));
                RigidBodyBuilder::kinematic_position_based()
            } else {
                RigidBodyBuilder::fixed()
            };
            let body = physics.bodies.insert(builder.pose(pose));
            let id = agents.len() as u32 + 1;
            let collider = physics.colliders.insert_with_parent(
                machine_collider(kind, id, false),
                body,
                &mut physics.bodies,
            );
            agents.push(Agent {
                id,
                kind,
                loaded: false,
                lane: None,
                s: road_s,
                v: 0.0,
                a: 0.0,
                // A truck standing in a queue is a vehicle stopped for now.
                activity: if kind == MachineKind::HaulTruck {
                    Activity::Stopped
                } else {
                    Activity::Static
                },
                pose,
                body,
                collider,
                claim: None,
                held: None,
                bay: None,
                pass: None,
            });
        }
        let grades = world
            .lanes
            .iter()
            .map(|l| {
                l.path
                    .points
                    .iter()
                    .map(|p| lane_pose(&l.path, p.s).4)
                    .collect()
            })
            .collect();
        let mut traffic = Traffic {
            sections: single_lane_sections(world),
            ego_hints: vec![None; world.lanes.len()],
            lane_obstacles: Vec::new(),
            grades,
            grip_ratio: scn.road.condition.grip_ratio(),
            grips: lane_grips(world, scn.road.condition),
            agents,
            clock: 0.0,
            hold_until: Default::default(),
            crossing_gap_s: if t.crossing_per_km > 0.0 {
                1000.0 / t.crossing_per_km / (scn.road.speed_limit_kmh / 3.6)
            } else {
                0.0
            },
            // A stream of its own: the spawn's draws are unchanged.
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x6372_6f73_7369_6e67),
            swings: Vec::new(),
            bay_lanes: Vec::new(),
            overtaking: t.overtaking,
            sides: Traffic::pass_sides(world),
            turns,
            loader: None,
            far_full_rate: t.far_full_rate,
            lag: Vec::new(),
        };
        traffic.swings = swings;
        traffic.lane_obstacles = traffic.obstacles_in_lanes(world);
        traffic.bay_lanes = cycle::bay_lanes(world);
        cycle::spawn_at_spot(&mut traffic, world, physics);
        loader::spawn(&mut traffic, world, physics);
        traffic.lag = vec![0.0; traffic.agents.len()];
        for a in &traffic.agents {
            if a.lane.is_some() || a.bay.is_some() {
                sync_body(physics, a, ego, true);
            }
        }
        traffic
    }

    /// The ego's place on each lane it overlaps: distance along the lane
    /// and speed, or `None` where it is not in the lane.
    fn ego_in_lanes(&mut self, world: &World, ego: &EgoOnRoad) -> Vec<Option<EgoInLane>> {
        world
            .lanes
            .iter()
            .zip(self.ego_hints.iter_mut())
            .map(|(lane, hint)| {
                // The ego moves well under a metre per physics step.
                let pr = lane.path.project_within(ego.x, ego.y, *hint, 4, 8);
                *hint = Some(pr.index);
                // What its box spans across the lane there: its width
                // along a lane, its length across one (a crossing road's
                // lane as it goes straight on, the road's as it turns off).
                let d = ego.heading - lane.path.points[pr.index].heading;
                let across = ego.width_m * d.cos().abs() + ego.length_m * d.sin().abs();
                overlaps(lane, &pr, across).then_some(EgoInLane {
                    s: pr.s,
                    speed: ego.speed,
                })
            })
            .collect()
    }

    /// Static obstacles on each lane they overlap: (s on the lane, length).
    fn obstacles_in_lanes(&self, world: &World) -> Vec<Vec<(f64, f64)>> {
        world
            .lanes
            .iter()
            .map(|lane| {
                self.agents
                    .iter()
                    .filter(|a| a.lane.is_none() && a.bay.is_none())
                    .filter_map(|a| {
                        let spec = a.spec();
                        let p = a.pose.translation;
                        let pr = lane.path.project(p.x as f64, p.y as f64, None);
                        // Any overlap with the lane blocks it.
                        overlaps(lane, &pr, spec.width_m).then_some((pr.s, spec.length_m))
                    })
                    .collect()
            })
            .collect()
    }

    /// Advances every moving agent by `dt` and sets its body's next
    /// kinematic pose (call before the physics step). Poses of agents far
    /// from the ego are only brought up to date when `all_poses` is set
    /// (the last physics step of a tick, before anything reads them).
    pub fn step(
        &mut self,
        world: &World,
        physics: &mut PhysicsWorld,
        ego: &EgoOnRoad,
        dt: f64,
        all_poses: bool,
    ) {
        let ego_lanes = self.ego_in_lanes(world, ego);
        let obstacles = std::mem::take(&mut self.lane_obstacles);
        let approaches = self.approaches(world, ego);
        let turn_blockers = self.turns.blockers(world, &self.agents);
        // Machines being passed (they keep to their lane), and those that
        // took a turn this step (they have moved).
        let passed: Vec<u32> = self
            .agents
            .iter()
            .filter_map(|a| a.pass.map(|p| p.passing))
            .collect();
        let mut turned = vec![false; self.agents.len()];
        let mut bay_free: Vec<bool> = world
            .bays
            .iter()
            .enumerate()
            .map(|(b, bay)| self.bay_free(b, bay) && self.loader_clear(world, b))
            .collect();
        for (lane_ix, lane) in world.lanes.iter().enumerate() {
            // Agents of this lane, front first.
            let mut order: Vec<usize> = (0..self.agents.len())
                .filter(|&i| self.agents[i].lane == Some(lane_ix) && !turned[i])
                .collect();
            order.sort_by(|&a, &b| {
                let (x, y) = (&self.agents[a], &self.agents[b]);
                (y.activity != Activity::Waiting)
                    .cmp(&(x.activity != Activity::Waiting))
                    .then(y.s.total_cmp(&x.s))
                    .then(x.id.cmp(&y.id))
            });
            let len = lane.path.length();
            // Leader candidates ahead of a point: (rear s, speed).
            let mut blockers: Vec<(f64, f64)> = obstacles[lane_ix]
                .iter()
                .map(|&(s, l)| (s - l / 2.0, 0.0))
                .collect();
            // Trucks turning off into a bay or joining from one, and
            // machines on lanes that lie on this one (a junction's turns).
            blockers.extend(self.bay_blockers(lane_ix));
            blockers.extend_from_slice(&turn_blockers[lane_ix]);
            if let Some(e) = ego_lanes[lane_ix] {
                blockers.push((e.s - ego.length_m / 2.0, e.speed));
                // Yield at a single-lane stretch the ego is driving through:
                // a stop line at its entry for whoever has not entered yet.
                for &(lo, hi) in &self.sections[lane_ix] {
                    let entry = lo - SECTION_MARGIN_M;
                    if (entry..=hi + SECTION_MARGIN_M).contains(&e.s) {
                        blockers.push((entry, 0.0));
                    }
                }
            }
            let mut front: Option<(f64, f64)> = None; // rear s and speed of the agent ahead
            // Who set `front`, and every machine of the lane ahead that is
            // not beside it (passing), nearest last (kept only where
            // machines may pass: nothing else reads it).
            let mut front_ix: Option<usize> = None;
            let mut ahead: Vec<usize> = Vec::new();
            for &i in &order {
                let agent = &self.agents[i];
                if !all_poses && !self.far_full_rate && coarse(agent, lane, physics, ego) {
                    // Far from the ego: it stands until the tick's last
                    // physics step, and is a leader where it stands.
                    self.lag[i] += dt;
                    if agent.activity != Activity::Waiting {
                        front = Some((agent.s - agent.spec().length_m / 2.0, agent.v));
                        front_ix = Some(i);
                        if self.overtaking {
                            ahead.push(i);
                        }
                    }
                    continue;
                }
                let dt = dt + std::mem::take(&mut self.lag[i]);
                let grip = self.grip_of(world, agent);
                let spec = adjusted(agent.spec(), grip);
                if agent.activity == Activity::Waiting {
                    // Enter once the lane's entry is clear of everything: the
                    // entering machine spans [entry, entry + length],
                    // everything else must be at least two standstill gaps
                    // ahead of it or behind it. The entry is the lane's
                    // start, or where a bay's exit joins it (the pad before
                    // that point is the bay's).
                    let entry_s = cycle::entry_s(world, lane_ix);
                    let start = entry_s + spec.length_m / 2.0;
                    let margin = spec.min_gap_m * 2.0;
                    let clear = |rear: f64| {
                        rear > entry_s + spec.length_m + margin
                            || rear < entry_s - margin - LONGEST_M
                    };
                    let ego_clear = ego_lanes[lane_ix].is_none_or(|e| {
                        clear(e.s - ego.length_m / 2.0)
                            || e.s + ego.length_m / 2.0 < entry_s - margin
                    });
                    // Machines come from beyond sight: one never appears on
                    // the road near the ego (in its sensors, in its path).
                    let entry = lane.path.at(entry_s);
                    let out_of_sight = (entry.x - ego.x).hypot(entry.y - ego.y) > ENTRY_SIGHT_M;
                    let held = self
                        .hold_until
                        .get(&agent.id)
                        .is_some_and(|&t| self.clock < t);
                    if !held
                        && front.is_none_or(|(rear, _)| clear(rear))
                        && blockers.iter().all(|&(rear, _)| clear(rear))
                        && ego_clear
                        && out_of_sight
                    {
                        let (.., grade) = lane_pose(&lane.path, start);
                        let v0 = desired_speed(
                            &spec,
                            agent.mass_kg(),
                            lane.path.at(start).speed_limit,
                            grade,
                        );
                        let a = &mut self.agents[i];
                        a.s = start;
                        a.v = v0 * 0.5;
                        a.activity = Activity::Driving;
                        a.pose = lane_body_pose(&lane.path, a.s, &spec);
                        sync_body(physics, a, ego, true);
                        front = Some((a.s - spec.length_m / 2.0, a.v));
                        front_ix = Some(i);
                        if self.overtaking {
                            ahead.push(i);
                        }
                    }
                    continue;
                }
                // What it would follow: a machine standing close past a
                // junction box keeps it out of the box.
                let front_s = self.agents[i].s + spec.length_m / 2.0;
                let nearest_blocker = nearest_ahead(front_s, blockers.iter().copied());
                let ahead_of_it = nearest_ahead(front_s, nearest_blocker.into_iter().chain(front));
                let stop_line =
                    self.junction_stop(world, &approaches, i, lane_ix, &spec, ahead_of_it);
                let agent = &self.agents[i];
                // Beside the lane's traffic, a passer sees only the machine
                // ahead of the truck it passes.
                let beside = agent.pass.filter(Pass::beside);
                let lane_front = match beside {
                    Some(p) => ahead
                        .iter()
                        .rev()
                        .map(|&k| &self.agents[k])
                        .find(|b| b.id != p.passing)
                        .map(|b| (b.s - b.spec().length_m / 2.0, b.v)),
                    None => front,
                };
                // A light vehicle held up by a truck passes it where it may.
                let plan = match front_ix {
                    Some(j) if agent.pass.is_none() && self.overtaking => self.plan_pass(
                        world,
                        lane_ix,
                        (i, j),
                        &ahead,
                        &pass::PassContext {
                            ego_lanes: &ego_lanes,
                            ego_speed: ego.speed,
                            obstacles: &obstacles,
                        },
                    ),
                    _ => None,
                };
                // The truck being passed, by the pass under way or the one
                // just planned.
                let truck = agent
                    .pass
                    .or(plan)
                    .and_then(|p| pass::passed(&self.agents, &p, lane_ix));
                let leader = nearest_ahead(
                    front_s,
                    nearest_blocker
                        .into_iter()
                        .chain(stop_line)
                        .chain(lane_front),
                )
                .filter(|&(rear, _)| rear - front_s < LOOKAHEAD_M)
                .map(|(rear, v)| (rear - front_s, agent.v - v));
                let here = lane.path.at(agent.s);
                let grade = grade_at(&self.grades[lane_ix], agent.s);
                let v0 = desired_speed(&spec, agent.mass_kg(), here.speed_limit, grade);
                let mut acc = idm_accel(&spec, agent.v, v0, leader);
                if let Some(p) = &agent.pass {
                    acc = acc.min(pass::pass_accel(p, agent.v, truck, spec.decel));
                }
                // A haul truck turns off into its bay at the branch point,
                // or waits there while the bay is busy.
                let branch = cycle::branch_of(world, lane_ix, agent);
                if let Some(b) = branch
                    && !bay_free[b]
                {
                    let d = world.bays[b].branch_s - agent.s;
                    acc = acc.min(cycle::stop_accel(agent.v, d, spec.decel));
                }
                let being_passed = passed.contains(&self.agents[i].id);
                let a = &mut self.agents[i];
                let (v_new, ds) = cycle::advance(a.v, acc, dt);
                a.s += ds;
                a.a = (v_new - a.v) / dt;
                a.v = v_new;
                a.activity = match leader {
                    _ if a.v < 0.05 => Activity::Stopped,
                    Some((gap, _)) if gap < spec.min_gap_m + a.v * spec.headway_s * 1.5 + 20.0 => {
                        Activity::Following
                    }
                    _ => Activity::Driving,
                };
                if plan.is_some() {
                    a.pass = plan;
                }
                if let Some(mut p) = a.pass {
                    let on = pass::advance_pass(
                        &mut p,
                        a.s,
                        spec.length_m,
                        MachineKind::HaulTruck.spec().min_gap_m,
                        truck,
                        adjusted(MachineKind::HaulTruck.spec(), grip).headway_s,
                        dt,
                    );
                    a.pass = on.then_some(p);
                    if on {
                        a.activity = Activity::Overtaking;
                    }
                }
                if let Some(b) = branch
                    && bay_free[b]
                    && a.s >= world.bays[b].branch_s - 0.01
                {
                    let bay = &world.bays[b];
                    a.s = (a.s - bay.branch_s).max(0.0);
                    a.lane = None;
                    a.claim = None;
                    a.bay = Some(InBay {
                        bay: b,
                        stage: BayStage::Leg(0),
                    });
                    bay_free[b] = false;
                    a.pose = cycle::leg_pose(bay, a, &spec);
                    sync_body(physics, a, ego, false);
                    front = Some((bay.branch_s + a.s - spec.length_m / 2.0, a.v));
                    front_ix = None;
                    continue;
                }
                // At a turn's end a machine joins the lane it leads to;
                // where turns leave its lane, it may take one.
                let s_here = a.s;
                let mut on = lane_ix;
                if let Some((next, s)) = self.turns.next(
                    world,
                    lane_ix,
                    (s_here - ds, s_here),
                    spec.length_m,
                    being_passed,
                    &mut self.rng,
                ) {
                    if lane.turn.is_none() {
                        // It claims the box again for the turn.
                        a.claim = None;
                    }
                    a.lane = Some(next);
                    a.s = s;
                    turned[i] = true;
                    on = next;
                }
                if on == lane_ix && a.s + spec.length_m / 2.0 >= len {
                    // Leave the road; re-enter at the start when clear (a
                    // T-junction's arm: leave by one lane, come back by the
                    // other).
                    a.activity = Activity::Waiting;
                    a.claim = None;
                    a.pass = None;
                    a.lane = Some(self.turns.reenter[lane_ix]);
                    if lane.road != 0 {
                        let draw: f64 = self.rng.random_range(1e-6..1.0);
                        self.hold_until
                            .insert(a.id, self.clock - draw.ln() * self.crossing_gap_s);
                    }
                    a.v = 0.0;
                    a.a = 0.0;
                    sync_body(physics, a, ego, false);
                    continue;
                }
                let mut p = world.lanes[on].path.at(a.s);
                if let Some(pass) = a.pass {
                    [p.x, p.y] = p.beside(self.sides[lane_ix] * pass.lateral);
                }
                let (dx, dy) = (p.x - ego.x, p.y - ego.y);
                let near = dx * dx + dy * dy < PHYSICS_RADIUS_M * PHYSICS_RADIUS_M;
                if near || all_poses || physics.bodies[a.body].is_enabled() {
                    a.pose = body_pose(&p, grade_at(&self.grades[on], a.s), &spec);
                    sync_body(physics, a, ego, false);
                }
                if !a.pass.is_some_and(|p| p.beside()) {
                    front = Some((s_here - spec.length_m / 2.0, a.v));
                    front_ix = Some(i);
                    if self.overtaking {
                        ahead.push(i);
                    }
                }
            }
        }
        self.lane_obstacles = obstacles;
        self.step_bays(world, physics, ego, &ego_lanes, dt);
        self.step_loader(world, physics, ego, dt);
        self.clock += dt;
        let phase = std::f64::consts::TAU * self.clock / SWING_PERIOD_S;
        for &(i, base) in &self.swings {
            let a = &mut self.agents[i];
            let yaw = base + SWING_HALF_RAD * phase.sin();
            a.pose = Pose::from_parts(a.pose.translation, Rotation::from_rotation_z(yaw as f32));
            physics.bodies[a.body].set_next_kinematic_position(a.pose);
        }
    }

    /// Every machine at each junction, as its right-of-way rules see them:
    /// per junction, the agents on lanes through it that have not left
    /// its box, and the ego where the route crosses it.
    pub fn approaches(&self, world: &World, ego: &EgoOnRoad) -> Vec<Vec<Approach>> {
        world
            .junctions
            .iter()
            .enumerate()
            .map(|(j, junction)| {
                let mut out: Vec<Approach> = self
                    .agents
                    .iter()
                    .filter(|a| a.activity != Activity::Waiting)
                    .filter_map(|a| {
                        let l = a.lane?;
                        let c = junction.crossings.iter().find(|c| c.lane == l)?;
                        let spec = a.spec();
                        let ap = Approach {
                            id: a.id,
                            lane: l,
                            conflicts: c.conflicts,
                            rank: Rank {
                                priority_road: junction.priority_road == Some(c.road),
                                straight: c.straight,
                                heavy: a.kind == MachineKind::HaulTruck,
                                loaded: a.loaded,
                                uphill: c.uphill,
                            },
                            dist: c.entry_s - (a.s + spec.length_m / 2.0),
                            box_len: c.exit_s - c.entry_s,
                            length: spec.length_m,
                            v: a.v,
                            v_max: world.lanes[l]
                                .path
                                .at(c.entry_s)
                                .speed_limit
                                .min(spec.max_speed),
                            accel: spec.accel,
                            claimed: a.claim == Some(j),
                            held: a.held == Some(j),
                        };
                        (!ap.past()).then_some(ap)
                    })
                    .collect();
                // The ego on the lane it takes through the box (its road's
                // own, or a turn), in route distances.
                if let Some((c, entry_s, exit_s)) = world.ego_crossing(j) {
                    let mut ap = Approach {
                        id: 0,
                        lane: c.lane,
                        conflicts: c.conflicts,
                        rank: Rank {
                            priority_road: junction.priority_road == Some(c.road),
                            straight: c.straight,
                            heavy: true,
                            loaded: ego.loaded,
                            uphill: c.uphill,
                        },
                        dist: entry_s - (ego.route_s + ego.length_m / 2.0),
                        box_len: exit_s - entry_s,
                        length: ego.length_m,
                        v: ego.speed,
                        v_max: world.route().at(entry_s).speed_limit,
                        accel: EGO_JUNCTION_ACCEL,
                        claimed: false,
                        held: false,
                    };
                    // Standing at its line, it waits: it claims the box only
                    // once it moves off (or could no longer stop).
                    ap.claimed = ap.in_box()
                        || (ap.v > EGO_STANDING_MPS
                            && ap.dist <= ap.v * ap.v / (2.0 * EGO_CLAIM_DECEL) + 1.0);
                    if !ap.past() {
                        out.push(ap);
                    }
                }
                out
            })
            .collect()
    }

    /// The stop line (rear s, speed 0) agent `i` on lane `lane_ix` must
    /// keep short of a junction box, if any; claims the box for it once it
    /// is committed to cross, and releases the claim once it is through.
    /// It keeps out of the box, too, while what it follows (`leader`: rear
    /// s, speed) stands in the box or too close past it for the machine to
    /// clear the box behind it.
    fn junction_stop(
        &mut self,
        world: &World,
        approaches: &[Vec<Approach>],
        i: usize,
        lane_ix: usize,
        spec: &MachineSpec,
        leader: Option<(f64, f64)>,
    ) -> Option<(f64, f64)> {
        self.agents[i].held = None;
        let agent = &self.agents[i];
        let front_s = agent.s + spec.length_m / 2.0;
        // The next junction on its lane (a road's lanes run through
        // every junction, in their own direction).
        let ahead = world
            .junctions
            .iter()
            .enumerate()
            .filter_map(|(j, junction)| {
                let c = junction
                    .crossings
                    .iter()
                    .find(|c| c.lane == lane_ix && c.exit_s + spec.length_m > front_s)?;
                Some((j, *c))
            })
            .min_by(|a, b| a.1.entry_s.total_cmp(&b.1.entry_s));
        let Some((j, c)) = ahead else {
            // Through every junction of its lane: nothing claimed.
            self.agents[i].claim = None;
            return None;
        };
        if agent.claim.is_some_and(|k| k != j) {
            // Through the junction it claimed, on to the next.
            self.agents[i].claim = None;
        }
        let agent = &self.agents[i];
        let me = approaches[j].iter().find(|a| a.id == agent.id)?;
        if agent.claim == Some(j) {
            return None;
        }
        if me.dist <= 0.0 {
            // Already in the box (it entered before it saw the conflict):
            // clear it.
            self.agents[i].claim = Some(j);
            return None;
        }
        let no_room = leader.is_some_and(|(rear, v)| {
            v < EXIT_MOVING_MPS && rear < c.exit_s + spec.length_m + spec.min_gap_m
        });
        let wait = no_room || must_wait(me, &approaches[j]).is_some();
        let braking = agent.v * agent.v / (2.0 * spec.decel.max(0.1));
        self.agents[i].held = no_room.then_some(j);
        if wait {
            // A standing leader whose rear is the standstill gap beyond the
            // line: IDM stops the machine's front at the line.
            return Some((c.entry_s - STOP_LINE_M + spec.min_gap_m, 0.0));
        }
        // Committed once it could no longer stop comfortably at the line.
        if me.dist <= braking + STOP_LINE_M + 2.0 {
            self.agents[i].claim = Some(j);
        }
        None
    }

    /// The lane, bay leg or spot id the agent is on (empty for static
    /// obstacles).
    pub fn place(&self, world: &World, agent: &Agent) -> &'static str {
        if let Some(p) = self.loader_place(world, agent.id) {
            return p;
        }
        match (agent.bay, agent.lane) {
            (Some(b), _) => cycle::bay_place(&world.bays[b.bay], b.stage),
            (None, Some(l)) => world.lanes[l].id,
            (None, None) => "",
        }
    }

    /// Whether the agent is on the road (not waiting off it).
    pub fn is_on_road(agent: &Agent) -> bool {
        agent.activity != Activity::Waiting
    }

    /// Velocity of the agent along its lane, in the world frame.
    pub fn velocity(&self, world: &World, agent: &Agent) -> [f64; 3] {
        if let Some(v) = self.loader_velocity(world, agent.id) {
            return v;
        }
        if let Some(b) = agent.bay {
            return cycle::bay_velocity(&world.bays[b.bay], agent);
        }
        match agent.lane {
            Some(l) if agent.activity != Activity::Waiting => {
                let (.., heading, grade) = lane_pose(&world.lanes[l].path, agent.s);
                let c = 1.0 / (1.0 + grade * grade).sqrt();
                [
                    agent.v * c * heading.cos(),
                    agent.v * c * heading.sin(),
                    agent.v * c * grade,
                ]
            }
            _ => [0.0; 3],
        }
    }
}

/// Display colour (sRGB, 0 to 1) of a machine, shared by the Foxglove
/// scene, the bird's-eye picture and the cameras: haul trucks yellow
/// (loaded a deeper amber), light vehicles white, boulders grey, a
/// broken-down truck red.
pub fn display_color(kind: MachineKind, loaded: bool) -> [f32; 3] {
    match (kind, loaded) {
        (MachineKind::HaulTruck, false) => [1.0, 0.78, 0.05],
        (MachineKind::HaulTruck, true) => [0.85, 0.55, 0.0],
        (MachineKind::LightVehicle, _) => [0.95, 0.95, 0.95],
        (MachineKind::Boulder, _) => [0.45, 0.4, 0.35],
        (MachineKind::BrokenDownTruck, _) => [0.9, 0.15, 0.1],
        (MachineKind::Cone, _) => [1.0, 0.35, 0.0],
        (MachineKind::Excavator, _) => [0.95, 0.65, 0.05],
        (MachineKind::WheelLoader, _) => [0.9, 0.7, 0.1],
        (MachineKind::FallenMaterial, _) => [0.5, 0.42, 0.34],
    }
}

/// How far before a single-lane stretch its traffic waits, and how far
/// around it the ego counts as using it (m): a detour leaves its lane a
/// shift and a margin before the closure and rejoins as far after it.
const SECTION_MARGIN_M: f64 = 70.0;

/// For each lane, the stretches (s from, s to on that lane) beside a work
/// zone that closes another lane but not this one.
fn single_lane_sections(world: &World) -> Vec<Vec<(f64, f64)>> {
    let closes = |r: &crate::regions::Region, lane: &Lane| {
        lane.path
            .points
            .iter()
            .step_by(2)
            .any(|p| r.contains(p.x, p.y))
    };
    world
        .lanes
        .iter()
        .enumerate()
        .map(|(i, lane)| {
            world
                .regions
                .all()
                .iter()
                .filter(|r| r.kind == crate::regions::RegionKind::WorkZone)
                .filter(|r| {
                    !closes(r, lane)
                        && world
                            .lanes
                            .iter()
                            .enumerate()
                            .any(|(j, l)| j != i && closes(r, l))
                })
                .map(|r| {
                    r.rings.iter().flatten().fold(
                        (f64::INFINITY, f64::NEG_INFINITY),
                        |(lo, hi), v| {
                            let s = lane.path.project(v[0], v[1], None).s;
                            (lo.min(s), hi.max(s))
                        },
                    )
                })
                .collect()
        })
        .collect()
}

/// The lane whose first machine is timed to meet the ego at a junction,
/// and that junction: the first crossroads' `crossing-a`, or, where the
/// ego turns across its road's oncoming lane (`reverse`) and that lane has
/// traffic (`oncoming`), that lane at the junction where it turns, whose
/// straight-on traffic it gives way to.
fn timed_lane(world: &World, oncoming: bool) -> Option<(usize, usize)> {
    let turning = (0..world.junctions.len()).find_map(|j| {
        let (c, ..) = world.ego_crossing(j)?;
        (!c.straight).then_some((j, c))
    });
    if let Some((j, c)) = turning
        && oncoming
        && c.conflicts & (1 << 1) != 0
    {
        return Some((1, j));
    }
    // The first crossroads' (a T's arm has none).
    let lane = world
        .lanes
        .iter()
        .position(|l| crate::world::lane_kind(l.id) == "crossing-a")?;
    let j = world
        .junctions
        .iter()
        .position(|x| x.crossings.iter().any(|c| c.lane == lane))?;
    Some((lane, j))
}

/// Where the first machine of lane `lane_ix` starts (its rear, m along the
/// lane) so that it reaches the junction box just before the ego would,
/// driving at its limit from where it stands; `None` for lanes that are
/// not timed (all but [`timed_lane`]'s) and where the lane is too short.
fn timed_start(world: &World, lane_ix: usize, ego: &EgoOnRoad, oncoming: bool) -> Option<f64> {
    let lane = &world.lanes[lane_ix];
    let (timed, j) = timed_lane(world, oncoming)?;
    if timed != lane_ix {
        return None;
    }
    let mine = world.junctions[j]
        .crossings
        .iter()
        .find(|c| c.lane == lane_ix)?;
    let (_, entry_s, _) = world.ego_crossing(j)?;
    let ego_dist = entry_s - (ego.route_s + ego.length_m / 2.0);
    // The limit on the approach, not the junction's own.
    let limit = world.route().at(entry_s - 60.0).speed_limit;
    // The ego pulls away from rest: about two seconds more than at its
    // limit; the machine arrives a second before. Through the boxes of
    // junctions before this one it keeps their limits.
    let ego_front = ego.route_s + ego.length_m / 2.0;
    let slower: f64 = (0..world.junctions.len())
        .filter(|&k| k != j)
        .filter_map(|k| world.ego_crossing(k))
        .filter(|&(_, e, x)| e >= ego_front && x <= entry_s)
        .map(|(_, e, x)| {
            let v_box = world.route().at((e + x) / 2.0).speed_limit;
            (x - e) * (1.0 / v_box - 1.0 / limit).max(0.0)
        })
        .sum();
    let t = ego_dist.max(0.0) / limit + 1.0 + slower;
    let v = lane.path.at(mine.entry_s - 60.0).speed_limit;
    let front = mine.entry_s - v * t;
    (front > 13.0).then_some(front - 13.0)
}

/// Traffic up the ramp (the forward lane climbs) is loaded; down, empty.
/// On a level crossing road, one direction hauls (loaded), the other
/// returns.
/// With bays at both pads, the forward lane hauls from the shovel to the
/// dump (loaded) and the reverse lane returns.
fn lane_loaded(lane: &Lane, cycle: bool) -> bool {
    if lane.road != 0 {
        let own = crate::world::lane_kind(lane.id);
        return own == "crossing-a" || own == "stem-in";
    }
    if cycle {
        return lane.id == "forward";
    }
    let pts = &lane.path.points;
    match (pts.first(), pts.last()) {
        (Some(a), Some(b)) => b.z > a.z,
        _ => false,
    }
}

/// Headway gap at the speed of the last placed agent.
fn agent_speed_headway(spec: &MachineSpec, agents: &[Agent]) -> f64 {
    agents.last().map_or(0.0, |a| a.v * spec.headway_s)
}

/// Whether a machine `width` wide, projected onto `lane` at `pr`, overlaps
/// the lane.
fn overlaps(lane: &Lane, pr: &crate::world::Projection, width: f64) -> bool {
    pr.lateral.abs() < lane.path.points[pr.index].half_width + width / 2.0
}

/// How far ahead of a machine on its lane the ground's grip decides its
/// braking and gaps (m): its braking distance from the road's limit on mud
/// and a margin.
pub const GRIP_AHEAD_M: f64 = 100.0;
/// How far behind it (m): more than its length.
pub const GRIP_BEHIND_M: f64 = 20.0;

/// [`Traffic::grips`] for `world`, whose road is otherwise in `base`.
fn lane_grips(world: &World, base: crate::scenario::RoadCondition) -> Vec<Vec<f64>> {
    let t = &world.terrain;
    if t.condition.is_empty() {
        return Vec::new();
    }
    world
        .lanes
        .iter()
        .map(|l| {
            let here: Vec<f64> = l
                .path
                .points
                .iter()
                .map(|p| t.condition_at(p.x, p.y).unwrap_or(base).grip_ratio())
                .collect();
            let (behind, ahead) = (
                (GRIP_BEHIND_M / crate::world::ROUTE_SPACING_M) as usize,
                (GRIP_AHEAD_M / crate::world::ROUTE_SPACING_M) as usize,
            );
            (0..here.len())
                .map(|k| {
                    let window = &here[k.saturating_sub(behind)..(k + ahead + 1).min(here.len())];
                    window.iter().copied().fold(1.0, f64::min)
                })
                .collect()
        })
        .collect()
}

impl Traffic {
    /// The grip ratio that sets `agent`'s braking and gaps: its lane's
    /// around it, or the ground's under it off a lane (in a bay).
    fn grip_of(&self, world: &World, agent: &Agent) -> f64 {
        if self.grips.is_empty() {
            return self.grip_ratio;
        }
        match agent.lane {
            Some(l) => {
                let g = &self.grips[l];
                let k = (agent.s.max(0.0) / crate::world::ROUTE_SPACING_M) as usize;
                g[k.min(g.len() - 1)]
            }
            None => {
                let p = agent.pose.translation;
                let here = world.terrain.condition_at(p.x as f64, p.y as f64);
                here.map_or(self.grip_ratio, |c| c.grip_ratio())
            }
        }
    }
}

/// A machine's IDM parameters on a road with `grip_ratio` of the dry
/// friction: comfortable deceleration scaled down, headway stretched.
fn adjusted(mut spec: MachineSpec, grip_ratio: f64) -> MachineSpec {
    let r = grip_ratio.clamp(0.2, 1.0);
    spec.decel *= r;
    spec.headway_s /= r.sqrt();
    spec
}

/// Gives the agent's body its pose when the agent is on the road within
/// [`PHYSICS_RADIUS_M`] of the ego, and disables it otherwise. A body that
/// is (re)enabled, or `teleport`ed, jumps to the pose; an active one is
/// moved there over the next physics step.
fn sync_body(physics: &mut PhysicsWorld, agent: &Agent, ego: &EgoOnRoad, teleport: bool) {
    let p = agent.pose.translation;
    let near = (p.x as f64 - ego.x).hypot(p.y as f64 - ego.y) < PHYSICS_RADIUS_M;
    let want = near && agent.activity != Activity::Waiting;
    let body = &mut physics.bodies[agent.body];
    match (body.is_enabled(), want) {
        (false, true) => {
            body.set_enabled(true);
            body.set_position(agent.pose, true);
        }
        (true, true) if teleport => body.set_position(agent.pose, true),
        (true, true) => body.set_next_kinematic_position(agent.pose),
        (true, false) => body.set_enabled(false),
        (false, false) => {}
    }
}

fn add_agent(
    physics: &mut PhysicsWorld,
    id: u32,
    kind: MachineKind,
    loaded: bool,
    lane: usize,
    s: f64,
) -> Agent {
    let body = physics
        .bodies
        .insert(RigidBodyBuilder::kinematic_position_based().enabled(false));
    let collider = physics.colliders.insert_with_parent(
        machine_collider(kind, id, loaded),
        body,
        &mut physics.bodies,
    );
    Agent {
        id,
        kind,
        loaded,
        lane: Some(lane),
        s,
        v: 0.0,
        a: 0.0,
        activity: Activity::Driving,
        pose: Pose::identity(),
        body,
        collider,
        claim: None,
        held: None,
        bay: None,
        pass: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Each lane point's grip is the slipperiest of its lane from 20 m
    /// behind to 100 m ahead: a machine brakes and keeps its gaps for mud
    /// before it reaches it and until it is past it.
    #[test]
    fn machines_take_the_grip_of_a_muddy_stretch_ahead_of_it_and_on_it() {
        use crate::scenario::{RoadCondition, RoadPatchSpec};
        let mut scn = Scenario::load("haul-road-short").expect("builtin");
        scn.road.condition = RoadCondition::Wet;
        assert!(
            lane_grips(
                &crate::world::generate(&scn, 2).expect("world"),
                scn.road.condition
            )
            .is_empty()
        );
        scn.road_patch = vec![RoadPatchSpec {
            s_m: 200.0,
            length_m: 60.0,
            condition: RoadCondition::Muddy,
        }];
        let world = crate::world::generate(&scn, 2).expect("world");
        let grips = lane_grips(&world, scn.road.condition);
        let (wet, mud) = (
            RoadCondition::Wet.grip_ratio(),
            RoadCondition::Muddy.grip_ratio(),
        );
        assert!(mud < wet && wet < 1.0);
        // The forward lane runs with the road: the stretch lies at lane s
        // 200 to 260 (lane s within a few metres of the road s on curves).
        let forward = &grips[0];
        for (s, want) in [
            (50, wet),
            (88, wet),
            (112, mud),
            (230, mud),
            (270, mud),
            (292, wet),
            (400, wet),
        ] {
            assert!(
                (forward[s] - want).abs() < 1e-9,
                "forward lane at s = {s}: {}",
                forward[s]
            );
        }
        // The reverse lane meets it from the other end.
        let reverse = &grips[1];
        let len = reverse.len() as f64;
        let at = |road_s: f64| reverse[(len - 1.0 - road_s) as usize];
        assert!((at(380.0) - wet).abs() < 1e-9 && (at(350.0) - mud).abs() < 1e-9);
        assert!((at(230.0) - mud).abs() < 1e-9 && (at(150.0) - wet).abs() < 1e-9);
        // Slower to brake and longer gaps there.
        let truck = MachineKind::HaulTruck.spec();
        let (a, b) = (adjusted(truck, wet), adjusted(truck, mud));
        assert!(b.decel < a.decel && b.headway_s > a.headway_s);
    }
    use crate::scenario::{ObstacleSpec, TrafficSpec};
    use crate::sim::{Ending, Simulation};
    use crate::vehicle::Actuation;

    fn scenario(traffic: TrafficSpec, obstacles: Vec<ObstacleSpec>) -> Scenario {
        let mut s = Scenario::load("haul-road-long").expect("builtin");
        s.lidar.clear();
        s.traffic = traffic;
        s.obstacle = obstacles;
        s
    }

    fn dense(per_km: f64) -> TrafficSpec {
        TrafficSpec {
            same_direction_per_km: per_km,
            oncoming_per_km: per_km,
            ..TrafficSpec::default()
        }
    }

    /// The ego (a haul truck's size) standing at `(x, y)`, off any junction.
    pub(super) fn ego_at(x: f64, y: f64) -> EgoOnRoad {
        EgoOnRoad {
            x,
            y,
            speed: 0.0,
            length_m: 13.0,
            width_m: 7.6,
            heading: 0.0,
            route_s: -1e6,
            loaded: false,
        }
    }

    /// The ego (a haul truck's size) standing on `world`'s route with its
    /// box's centre at route distance `s`, heading along it.
    pub(super) fn ego_on_route(world: &World, s: f64) -> EgoOnRoad {
        let p = world.route().at(s);
        EgoOnRoad {
            heading: p.heading,
            route_s: s,
            ..ego_at(p.x, p.y)
        }
    }

    /// The ego parked far off the lanes: agents only see each other.
    pub(super) fn far_ego() -> EgoOnRoad {
        ego_at(1e6, 1e6)
    }

    /// An agent's box on the ground, from its pose.
    pub(super) fn footprint_of(a: &Agent) -> [[f64; 2]; 4] {
        let spec = a.spec();
        let t = a.pose.translation;
        let x = a.pose.rotation * Vector::X;
        crate::bay::footprint(
            t.x as f64,
            t.y as f64,
            (x.y as f64).atan2(x.x as f64),
            spec.length_m,
            spec.width_m,
        )
    }

    /// Panics, naming them with `describe` and the time `at_s`, if the
    /// boxes of two agents on the road overlap.
    pub(super) fn assert_none_touch(
        agents: &[Agent],
        at_s: f64,
        describe: impl Fn(&Agent) -> String,
    ) {
        let on: Vec<&Agent> = agents.iter().filter(|a| Traffic::is_on_road(a)).collect();
        for (j, a) in on.iter().enumerate() {
            for b in &on[j + 1..] {
                assert!(
                    !crate::bay::boxes_overlap(&footprint_of(a), &footprint_of(b)),
                    "agents {} and {} touch at {at_s:.1} s",
                    describe(a),
                    describe(b),
                );
            }
        }
    }

    /// Bumper-to-bumper gaps between consecutive agents of each lane.
    fn lane_gaps(t: &Traffic) -> Vec<f64> {
        let mut gaps = Vec::new();
        for lane in 0..t.grades.len() {
            let mut on: Vec<&Agent> = t
                .agents
                .iter()
                .filter(|a| a.lane == Some(lane) && a.activity != Activity::Waiting)
                .collect();
            on.sort_by(|a, b| a.s.total_cmp(&b.s));
            for w in on.windows(2) {
                gaps.push(
                    (w[1].s - w[1].spec().length_m / 2.0) - (w[0].s + w[0].spec().length_m / 2.0),
                );
            }
        }
        gaps
    }

    #[test]
    fn idm_follower_settles_at_the_mine_following_distance_behind_a_slow_leader() {
        let spec = MachineKind::HaulTruck.spec();
        let (mut s_lead, v_lead) = (200.0, 10.0);
        let (mut s, mut v) = (0.0, 15.0);
        let dt = 0.01;
        let mut min_gap = f64::MAX;
        for _ in 0..(300.0 / dt) as usize {
            let gap = s_lead - s - spec.length_m;
            min_gap = min_gap.min(gap);
            let a = idm_accel(&spec, v, 16.0, Some((gap, v - v_lead)));
            v = (v + a * dt).max(0.0);
            s += v * dt;
            s_lead += v_lead * dt;
        }
        let gap = s_lead - s - spec.length_m;
        // Equilibrium of IDM: s* / sqrt(1 - (v/v0)^4).
        let s_star = spec.min_gap_m + v_lead * spec.headway_s;
        let eq = s_star / (1.0 - (v_lead / 16.0f64).powi(4)).sqrt();
        assert!(
            (gap - eq).abs() < 1.0,
            "gap {gap:.1} vs equilibrium {eq:.1}"
        );
        assert!(gap >= 45.0, "about the 50 m site rule at 36 km/h: {gap:.1}");
        assert!(
            min_gap >= spec.min_gap_m,
            "never closer than the standstill gap: {min_gap}"
        );
        assert!((v - v_lead).abs() < 0.05, "matches the leader's speed: {v}");
    }

    #[test]
    fn on_a_wet_road_agents_brake_gentler_and_keep_longer_gaps() {
        let dry = MachineKind::HaulTruck.spec();
        let wet = adjusted(dry, 0.45 / 0.65);
        assert!(wet.decel < dry.decel && wet.headway_s > dry.headway_s);
        let gap = |s: &MachineSpec| s.min_gap_m + 10.0 * s.headway_s;
        assert!(
            gap(&wet) > gap(&dry) + 5.0,
            "{} vs {}",
            gap(&wet),
            gap(&dry)
        );
        assert_eq!(adjusted(dry, 1.0), dry);
    }

    #[test]
    fn a_loaded_truck_crawls_up_a_ramp_and_an_empty_one_runs_at_the_limit() {
        let spec = MachineKind::HaulTruck.spec();
        let up = desired_speed(&spec, spec.loaded_mass_kg, 50.0 / 3.6, 0.08);
        // 0.85 * 1790 kW / (390 t * g * (8 % + 2 %)) = 3.98 m/s: about
        // 14 km/h, what a loaded 793F does on an 8 % ramp.
        assert!((up - 3.98).abs() < 0.05, "{up}");
        let flat_empty = desired_speed(&spec, spec.empty_mass_kg, 35.0 / 3.6, 0.0);
        assert!((flat_empty - 35.0 / 3.6).abs() < 1e-9);
        let light = MachineKind::LightVehicle.spec();
        assert!(desired_speed(&light, light.loaded_mass_kg, 60.0, 0.1) <= light.max_speed);
    }

    #[test]
    fn agents_stop_and_queue_behind_a_stopped_ego_in_their_lane() {
        let scn = scenario(
            TrafficSpec {
                same_direction_per_km: 8.0,
                light_vehicle_share: 0.0,
                ego_clearance_m: 0.0,
                ..TrafficSpec::default()
            },
            vec![],
        );
        let mut sim = Simulation::new(scn, 11).expect("world");
        // A stationary "ego" 600 m along the forward lane, given to the
        // engine directly.
        let ego = ego_on_route(&sim.world, 600.0);
        let behind: Vec<u32> = sim
            .traffic
            .agents
            .iter()
            .filter(|a| a.s < 560.0)
            .map(|a| a.id)
            .collect();
        assert!(behind.len() >= 3, "agents start behind the ego: {behind:?}");
        for _ in 0..(400.0 / 0.01) as usize {
            sim.traffic
                .step(&sim.world, &mut sim.physics, &ego, 0.01, true);
        }
        let mut queue: Vec<&Agent> = sim
            .traffic
            .agents
            .iter()
            .filter(|a| behind.contains(&a.id))
            .collect();
        queue.sort_by(|a, b| b.s.total_cmp(&a.s));
        // The first stops behind the ego's rear at about the standstill gap:
        // IDM undershoots it a little when it must brake harder than its
        // comfortable deceleration (a machine close behind a sudden stop).
        let first = queue[0];
        let s0 = first.spec().min_gap_m;
        let gap = (600.0 - 6.5) - (first.s + first.spec().length_m / 2.0);
        assert!(
            gap >= 0.75 * s0 && gap < s0 + 3.0,
            "gap to the ego {gap:.1}"
        );
        assert_eq!(first.activity, Activity::Stopped);
        for w in queue.windows(2) {
            assert_eq!(w[1].activity, Activity::Stopped, "agent {} queues", w[1].id);
            let g = (w[0].s - w[0].spec().length_m / 2.0) - (w[1].s + w[1].spec().length_m / 2.0);
            assert!(g >= 0.75 * s0 && g < s0 + 3.0, "queue gap {g:.1}");
        }
    }

    #[test]
    fn dense_traffic_never_collides_and_keeps_circulating() {
        let scn = scenario(dense(10.0), vec![]);
        let mut sim = Simulation::new(scn, 5).expect("world");
        let n = sim.traffic.agents.len();
        assert!(n >= 15, "{n} agents");
        let ego = far_ego();
        let mut reentries = 0;
        let mut was_waiting = vec![false; n];
        for step in 0..(900.0 / 0.02) as usize {
            sim.traffic
                .step(&sim.world, &mut sim.physics, &ego, 0.02, true);
            if step % 25 == 0 {
                for g in lane_gaps(&sim.traffic) {
                    assert!(g > 1.0, "agents too close: {g:.2} m at step {step}");
                }
            }
            for (i, a) in sim.traffic.agents.iter().enumerate() {
                let w = a.activity == Activity::Waiting;
                if was_waiting[i] && !w {
                    reentries += 1;
                }
                was_waiting[i] = w;
            }
        }
        assert!(reentries >= n / 2, "{reentries} re-entries of {n} agents");
    }

    /// Machines far from the ego stand through a tick's physics steps and
    /// move over the whole tick on its last one, near ones move on every
    /// step; over a long dense run the far machines keep their gaps and the
    /// same flow as when every machine moves on every step.
    #[test]
    fn far_machines_move_once_a_tick_and_keep_the_flow_of_moving_every_step() {
        let run = |full_rate: bool, check_substeps: bool| {
            let mut traffic = dense(10.0);
            traffic.far_full_rate = full_rate;
            let mut sim = Simulation::new(scenario(traffic, vec![]), 5).expect("world");
            let ego = ego_on_route(&sim.world, 100.0);
            let n = sim.traffic.agents.len();
            let (mut moved_far, mut moved_near, mut stood_far) = (0, 0, 0);
            let (mut speed_sum, mut samples) = (0.0, 0usize);
            for tick in 0..6000 {
                let before: Vec<(f64, bool)> = sim
                    .traffic
                    .agents
                    .iter()
                    .map(|a| {
                        let t = a.pose.translation;
                        let d = (t.x as f64 - ego.x).hypot(t.y as f64 - ego.y);
                        (a.s, d > FINE_RADIUS_M + 5.0)
                    })
                    .collect();
                for k in 0..10 {
                    sim.traffic
                        .step(&sim.world, &mut sim.physics, &ego, 0.01, k == 9);
                    if check_substeps && k < 9 {
                        for (a, &(s0, far)) in sim.traffic.agents.iter().zip(&before) {
                            let driving = a.lane.is_some() && a.v > 0.5 && a.claim.is_none();
                            match (far, a.s != s0) {
                                (true, true) if driving => moved_far += 1,
                                (true, false) if driving => stood_far += 1,
                                (false, true) => moved_near += 1,
                                _ => {}
                            }
                        }
                    }
                }
                for g in lane_gaps(&sim.traffic) {
                    assert!(g > 1.0, "agents too close: {g:.2} m at tick {tick}");
                }
                for a in sim.traffic.agents.iter().filter(|a| Traffic::is_on_road(a)) {
                    speed_sum += a.v;
                    samples += 1;
                }
            }
            if check_substeps {
                assert_eq!(moved_far, 0, "far machines moved between a tick's steps");
                assert!(
                    stood_far > 10_000 && moved_near > 10_000,
                    "far machines stood {stood_far} times, near ones moved {moved_near}"
                );
            }
            assert!(n >= 15, "{n} agents");
            (speed_sum / samples as f64, samples as f64 / 6000.0)
        };
        let (coarse_speed, coarse_on) = run(false, true);
        let (fine_speed, fine_on) = run(true, false);
        // Mean speed and machines on the road (those that left wait to
        // come back): the same flow within 2 %.
        assert!(
            (coarse_speed / fine_speed - 1.0).abs() < 0.02,
            "mean speed {coarse_speed:.3} against {fine_speed:.3} m/s"
        );
        assert!(
            (coarse_on / fine_on - 1.0).abs() < 0.02,
            "mean on the road {coarse_on:.2} against {fine_on:.2}"
        );
    }

    fn junction_scenario(priority: crate::scenario::JunctionPriority) -> Scenario {
        dense_junction("haul-road-junction", priority, [2.0, 2.0, 3.0])
    }

    /// Built-in scenario `base` without LiDARs, with junction `priority`
    /// and machines per km `[same direction, oncoming, crossing]`.
    fn dense_junction(
        base: &str,
        priority: crate::scenario::JunctionPriority,
        per_km: [f64; 3],
    ) -> Scenario {
        let mut scn = Scenario::load(base).expect("builtin");
        scn.lidar.clear();
        scn.traffic = TrafficSpec {
            same_direction_per_km: per_km[0],
            oncoming_per_km: per_km[1],
            crossing_per_km: per_km[2],
            light_vehicle_share: 0.3,
            ..TrafficSpec::default()
        };
        if let Some(j) = scn.junction.first_mut() {
            j.priority = priority;
        }
        scn
    }

    /// Per road, the agents in the junction box now (the ego left out).
    fn in_box(sim: &Simulation, ego: &EgoOnRoad) -> [Vec<u32>; 2] {
        let mut out = [Vec::new(), Vec::new()];
        for a in &sim.traffic.approaches(&sim.world, ego)[0] {
            if a.id != 0 && a.in_box() {
                out[sim.world.lanes[a.lane].road].push(a.id);
            }
        }
        out
    }

    /// Runs `sim`'s traffic alone (the ego far off) for `seconds`, checking
    /// that no two machines on conflicting lanes are in one box at once,
    /// no two machines touch, and every junction's box has at least
    /// `least` entries from the route's road and from its crossing road.
    /// Steps of 0.02 s, each the last of its tick, or (`ticks`) ticks of
    /// ten 0.01 s physics steps, as the simulator runs them: every machine
    /// is then far from the ego and moves once a tick.
    fn traffic_through_every_box(
        sim: &mut Simulation,
        seconds: f64,
        ticks: bool,
        least: [usize; 2],
    ) {
        let ego = far_ego();
        let n = sim.world.junctions.len();
        let mut inside: Vec<[std::collections::HashSet<u32>; 2]> = vec![Default::default(); n];
        let mut entries = vec![[0usize; 2]; n];
        for step in 0..(seconds / 0.02) as usize {
            if ticks {
                if step % 5 != 0 {
                    continue;
                }
                for k in 0..10 {
                    sim.traffic
                        .step(&sim.world, &mut sim.physics, &ego, 0.01, k == 9);
                }
            } else {
                sim.traffic
                    .step(&sim.world, &mut sim.physics, &ego, 0.02, true);
                if step % 5 != 0 {
                    continue;
                }
            }
            for (j, aps) in sim.traffic.approaches(&sim.world, &ego).iter().enumerate() {
                let mut now: [std::collections::HashSet<u32>; 2] = Default::default();
                for a in aps.iter().filter(|ap| ap.in_box()) {
                    let road = sim.world.lanes[a.lane].road;
                    now[usize::from(road != 0)].insert(a.id);
                    for b in aps.iter().filter(|b| b.in_box() && b.id != a.id) {
                        assert!(
                            !a.conflicts_with(b),
                            "junction {j} at {:.1} s: {} on {} and {} on {} in the box at once",
                            step as f64 * 0.02,
                            a.id,
                            sim.world.lanes[a.lane].id,
                            b.id,
                            sim.world.lanes[b.lane].id
                        );
                    }
                }
                for r in 0..2 {
                    entries[j][r] += now[r].difference(&inside[j][r]).count();
                }
                inside[j] = now;
            }
            assert_none_touch(&sim.traffic.agents, step as f64 * 0.02, |a| {
                format!("{} on {:?}", a.id, a.lane.map(|l| sim.world.lanes[l].id))
            });
        }
        for (j, e) in entries.iter().enumerate() {
            assert!(
                e[0] >= least[0] && e[1] >= least[1],
                "ticks {ticks}, junction {j}: {} entries into the box from the road, {} from its crossing road",
                e[0],
                e[1]
            );
        }
    }

    /// Two junctions on a generated road (a T-junction, then the
    /// crossroads): over 600 s the traffic crosses both boxes from every
    /// road, never two conflicting lanes' machines in one box at once,
    /// never touching, also when every machine is far from the ego and
    /// moves once a tick.
    #[test]
    fn a_generated_road_with_two_junctions_runs_its_traffic_through_both_boxes() {
        let mut scn = crate::world::tests::two_junctions();
        scn.lidar.clear();
        scn.traffic.crossing_per_km = 4.0;
        scn.traffic.oncoming_per_km = 3.0;
        scn.traffic.same_direction_per_km = 3.0;
        // Moving on every step, and once a tick (far from the ego).
        for ticks in [false, true] {
            let mut sim = Simulation::new(scn.clone(), 5).expect("world");
            // The T's arm is 150 m: a machine or two each way.
            traffic_through_every_box(&mut sim, 600.0, ticks, [8, 4]);
        }
    }

    /// A map with two junctions on its road: the exported crossroads
    /// (s = 250 m, its crossing road's priority) and a second crossing road
    /// drawn across the road at s = 90 m (the road's priority). Each
    /// junction has its own road and lanes; the traffic crosses both boxes
    /// on every road, never two roads in one box at once, never touching.
    #[test]
    fn a_map_with_two_junctions_runs_its_traffic_through_both_boxes() {
        use crate::scenario::JunctionPriority;
        use serde_json::{Value, json};
        let scn = dense_junction(
            "haul-road-junction",
            JunctionPriority::Crossing,
            [3.0, 3.0, 4.0],
        );
        let dir = std::env::temp_dir().join(format!(
            "mineloop-test-two-junctions-{}",
            std::process::id()
        ));
        let _ = std::fs::remove_dir_all(&dir);
        let path = crate::mapfile::export(&scn, scn.seed, &dir, crate::mapfile::DemFormat::Png)
            .expect("export");
        let geo_path = dir.join("regions.geojson");
        let mut v: Value =
            serde_json::from_str(&std::fs::read_to_string(&geo_path).expect("geojson"))
                .expect("json");
        let features = v["features"].as_array_mut().expect("features");
        // The road centreline's point 90 m along it, in the file's
        // coordinates, and its heading.
        let road: Vec<[f64; 3]> = features
            .iter()
            .find(|f| f["properties"]["kind"] == "road_centreline")
            .and_then(|f| f["geometry"]["coordinates"].as_array())
            .expect("road")
            .iter()
            .map(|p| {
                let c = |i: usize| p[i].as_f64().expect("number");
                [c(0), c(1), c(2)]
            })
            .collect();
        let (mut left, mut at) = (90.0, None);
        for w in road.windows(2) {
            let l = (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]);
            if left <= l {
                let t = left / l;
                let h = (w[1][1] - w[0][1]).atan2(w[1][0] - w[0][0]);
                at = Some(([0, 1, 2].map(|i| w[0][i] + t * (w[1][i] - w[0][i])), h));
                break;
            }
            left -= l;
        }
        let (p, heading) = at.expect("the road is longer than 90 m");
        let across = heading + std::f64::consts::FRAC_PI_2;
        let end = |d: f64| json!([p[0] + d * across.cos(), p[1] + d * across.sin(), p[2]]);
        features.push(json!({
            "type": "Feature",
            "properties": {
                "kind": "crossing_centreline",
                "half_width_m": 10.0,
                "speed_limit_kmh": 30.0,
            },
            "geometry": {"type": "LineString", "coordinates": [end(-150.0), end(150.0)]},
        }));
        std::fs::write(&geo_path, v.to_string()).expect("edit");
        let mut on_map = Scenario::from_file(&path).expect("scenario");
        on_map.lidar.clear();
        let mut sim = Simulation::new(on_map, 3).expect("world");
        let _ = std::fs::remove_dir_all(&dir);
        let w = &sim.world;
        assert_eq!(w.junctions.len(), 2);
        // Along the road: the new one first, on road 1; the exported one
        // on road 2, its lanes named by its junction.
        let (a, b) = (&w.junctions[0], &w.junctions[1]);
        assert!(a.centre != b.centre);
        assert_eq!(a.priority_road, Some(0));
        assert_eq!(b.priority_road, Some(2));
        for (j, junction) in w.junctions.iter().enumerate() {
            let roads: std::collections::BTreeSet<usize> =
                junction.crossings.iter().map(|c| c.road).collect();
            assert_eq!(roads, [0, j + 1].into(), "junction {j}");
        }
        let ids: Vec<&str> = w.lanes.iter().map(|l| l.id).collect();
        assert!(ids.contains(&"crossing-a"), "{ids:?}");
        let second = format!("{}/crossing-a", b.id);
        assert!(ids.contains(&second.as_str()), "{ids:?}");
        traffic_through_every_box(&mut sim, 400.0, false, [8, 8]);
    }

    #[test]
    fn turning_traffic_takes_every_turn_gives_way_and_never_touches() {
        use crate::scenario::{JunctionArms, JunctionPriority, TrafficSide};
        for (side, arms, priority) in [
            (
                TrafficSide::Right,
                JunctionArms::Right,
                JunctionPriority::HaulRoad,
            ),
            (
                TrafficSide::Left,
                JunctionArms::Right,
                JunctionPriority::None,
            ),
            (
                TrafficSide::Right,
                JunctionArms::Both,
                JunctionPriority::Crossing,
            ),
        ] {
            let ctx = format!("{side:?} {arms:?} {priority:?}");
            let mut scn = dense_junction("haul-road-t-junction", priority, [3.0, 3.0, 4.0]);
            scn.road.traffic_side = side;
            // At a crossroads every lane's share splits over two turns.
            let share = if arms == JunctionArms::Both { 0.6 } else { 0.4 };
            if let Some(j) = scn.junction.first_mut() {
                (j.arms, j.turn_share) = (arms, Some(share));
            }
            let mut sim = Simulation::new(scn, 2).expect("world");
            let ego = far_ego();
            let lanes: Vec<&str> = sim.world.lanes.iter().map(|l| l.id).collect();
            let mut taken = vec![0usize; lanes.len()];
            let mut was: Vec<Option<usize>> = sim.traffic.agents.iter().map(|a| a.lane).collect();
            for step in 0..(500.0 / 0.02) as usize {
                sim.traffic
                    .step(&sim.world, &mut sim.physics, &ego, 0.02, true);
                for (a, w) in sim.traffic.agents.iter().zip(was.iter_mut()) {
                    if a.lane != *w {
                        if let Some(l) = a.lane
                            && sim.world.lanes[l].turn.is_some()
                        {
                            taken[l] += 1;
                        }
                        *w = a.lane;
                    }
                }
                if step % 5 == 0 {
                    // Never two machines in the box on paths that conflict.
                    let aps = &sim.traffic.approaches(&sim.world, &ego)[0];
                    for a in aps.iter().filter(|a| a.in_box()) {
                        for b in aps.iter().filter(|b| b.in_box() && b.id != a.id) {
                            assert!(
                                !a.conflicts_with(b),
                                "{ctx} step {step}: {} on {} and {} on {} in the box",
                                a.id,
                                lanes[a.lane],
                                b.id,
                                lanes[b.lane]
                            );
                        }
                    }
                }
                if step % 25 == 0 {
                    assert_none_touch(&sim.traffic.agents, step as f64 * 0.02, |a| {
                        format!("{ctx}: {} on {}", a.id, sim.traffic.place(&sim.world, a))
                    });
                }
            }
            // Every turn is taken, and turns go on being taken (three
            // times as many as there are turns): nothing deadlocks.
            let turns: Vec<usize> = (0..lanes.len())
                .filter(|&l| sim.world.lanes[l].turn.is_some())
                .collect();
            for &l in &turns {
                assert!(taken[l] >= 1, "{ctx}: {} never taken ({taken:?})", lanes[l]);
            }
            let total: usize = turns.iter().map(|&l| taken[l]).sum();
            assert!(total >= 3 * turns.len(), "{ctx}: {total} turns ({taken:?})");
        }
    }

    /// A broken-down truck stands in the oncoming lane just past a
    /// T-junction's box: the lane's machines and the arm's turning into it
    /// queue at their lines rather than drive into the box and stand there
    /// (which would hold the box against the arm's other turn).
    #[test]
    fn machines_keep_out_of_the_box_while_a_queue_stands_close_past_it() {
        use crate::scenario::{JunctionPriority, ObstacleKind, ObstacleSpec};
        // The forward lane's machines pass the arm, and the arm's turn
        // onto it, while the reverse lane stands blocked.
        let mut scn = dense_junction(
            "haul-road-t-junction",
            JunctionPriority::None,
            [3.0, 4.0, 6.0],
        );
        let probe = Simulation::new(scn.clone(), 4).expect("world");
        let w = &probe.world;
        let reverse = w
            .lanes
            .iter()
            .position(|l| l.id == "reverse")
            .expect("reverse");
        let c = w.junctions[0]
            .crossings
            .iter()
            .find(|c| c.lane == reverse)
            .expect("through the box");
        let out = w.lanes[reverse].path.at(c.exit_s);
        let pr = w.road.project(out.x, out.y, None);
        // Its near end 2 m past the box, in the middle of the lane.
        scn.obstacle.push(ObstacleSpec {
            kind: ObstacleKind::BrokenDownTruck,
            s_m: pr.s - 2.0 - 6.5,
            lateral_m: pr.lateral,
        });
        let mut sim = Simulation::new(scn, 4).expect("world");
        let ego = far_ego();
        let lanes: Vec<&str> = sim.world.lanes.iter().map(|l| l.id).collect();
        let (mut waited, mut stood_in_box) = (0usize, Vec::new());
        // Entries into the box on a lane not bound for the blocked one, and
        // the step of the last: the rest of the junction's traffic keeps
        // flowing to the end.
        let (mut inside, mut flowed, mut last) = (std::collections::HashSet::new(), 0usize, 0);
        for step in 0..(300.0 / 0.02) as usize {
            sim.traffic
                .step(&sim.world, &mut sim.physics, &ego, 0.02, true);
            if step % 5 != 0 {
                continue;
            }
            let approaches = sim.traffic.approaches(&sim.world, &ego);
            let now: std::collections::HashSet<u32> = approaches[0]
                .iter()
                .filter(|ap| ap.in_box() && !lanes[ap.lane].ends_with("reverse"))
                .map(|ap| ap.id)
                .collect();
            if now.difference(&inside).next().is_some() {
                flowed += now.difference(&inside).count();
                last = step;
            }
            inside = now;
            for ap in &approaches[0] {
                if ap.v > 0.05 {
                    continue;
                }
                if ap.in_box() {
                    stood_in_box.push((step, ap.id, lanes[ap.lane]));
                } else if ap.dist < 15.0
                    && (ap.lane == reverse || lanes[ap.lane] == "turn-stem-reverse")
                {
                    waited += 1;
                }
            }
        }
        assert!(
            stood_in_box.is_empty(),
            "standing in the box: {:?}",
            &stood_in_box[..stood_in_box.len().min(5)]
        );
        assert!(waited > 0, "nobody came to the box");
        let last_s = last as f64 * 0.02;
        assert!(
            flowed >= 6 && last_s > 240.0,
            "only {flowed} entries into the box on the other lanes, the last at {last_s} s"
        );
        eprintln!("{flowed} entries on the other lanes, the last at {last_s} s");
    }

    #[test]
    fn dense_junction_traffic_takes_turns_and_never_meets_in_the_box() {
        use crate::scenario::JunctionPriority;
        for priority in [
            JunctionPriority::HaulRoad,
            JunctionPriority::Crossing,
            JunctionPriority::None,
        ] {
            let mut sim = Simulation::new(junction_scenario(priority), 3).expect("world");
            let n = sim.traffic.agents.len();
            assert!(n >= 8, "{n} agents");
            let ego = far_ego();
            // Box entries per road.
            let mut entries = [0usize; 2];
            let mut inside: std::collections::HashSet<u32> = Default::default();
            for step in 0..(600.0 / 0.02) as usize {
                sim.traffic
                    .step(&sim.world, &mut sim.physics, &ego, 0.02, true);
                if step % 5 == 0 {
                    let now = in_box(&sim, &ego);
                    assert!(
                        now[0].is_empty() || now[1].is_empty(),
                        "{priority:?} step {step}: both roads in the box: {now:?}"
                    );
                    for (road, ids) in now.iter().enumerate() {
                        for id in ids {
                            if !inside.contains(id) {
                                entries[road] += 1;
                            }
                        }
                    }
                    inside = now.into_iter().flatten().collect();
                }
                if step % 25 == 0 {
                    for g in lane_gaps(&sim.traffic) {
                        assert!(
                            g > 1.0,
                            "{priority:?}: agents too close: {g:.2} m at step {step}"
                        );
                    }
                }
            }
            // Both roads keep moving: no deadlock, and the road without
            // priority still gets its turns.
            assert!(
                entries[0] >= 5 && entries[1] >= 5,
                "{priority:?}: box entries per road {entries:?}"
            );
        }
    }

    #[test]
    fn crossing_traffic_stops_at_its_line_for_the_ego_in_the_box() {
        let scn = junction_scenario(crate::scenario::JunctionPriority::Crossing);
        let mut sim = Simulation::new(scn, 4).expect("world");
        let j = sim.world.junctions[0].clone();
        let rc = j
            .crossings
            .iter()
            .find(|c| c.lane == 0)
            .copied()
            .expect("route");
        // The ego's front in the box (even though it should have given
        // way), clear of the crossing lanes: crossing machines wait at
        // their lines rather than enter.
        let ego = ego_on_route(&sim.world, rc.entry_s + 2.0 - 6.5);
        for step in 0..(240.0 / 0.02) as usize {
            sim.traffic
                .step(&sim.world, &mut sim.physics, &ego, 0.02, true);
            if step % 10 == 0 {
                let now = in_box(&sim, &ego);
                assert!(
                    now[1].is_empty(),
                    "step {step}: crossing agents {:?} in the box",
                    now[1]
                );
            }
        }
        // Queued at their stop lines: each crossing lane's first machine
        // stands with its front a few metres short of the box.
        for c in j.crossings.iter().filter(|c| c.road == 1) {
            let first = sim
                .traffic
                .agents
                .iter()
                .filter(|a| a.lane == Some(c.lane) && a.activity != Activity::Waiting)
                .map(|a| a.s + a.spec().length_m / 2.0)
                .filter(|&front| front < c.entry_s)
                .fold(f64::NEG_INFINITY, f64::max);
            let short = c.entry_s - first;
            // (IDM brakes a little past its target when it must brake
            // hard, as the first one here did when the ego appeared.)
            assert!(
                (0.5..STOP_LINE_M + 5.0).contains(&short),
                "lane {}: the first machine's front is {short:.1} m short of the box",
                c.lane
            );
        }
    }

    /// The ego standing at its line to turn left across the oncoming lane
    /// waits: it claims nothing, and the oncoming machines with the right
    /// of way go through the box. Moving off there, it claims the box.
    #[test]
    fn oncoming_traffic_goes_while_the_ego_stands_at_its_line_to_turn_across_it() {
        let mut scn = Scenario::load("haul-road-left-turn").expect("builtin");
        scn.lidar.clear();
        let mut sim = Simulation::new(scn, 3).expect("world");
        let (c, entry_s, _) = sim.world.ego_crossing(0).expect("turns through the box");
        assert!(!c.straight && c.conflicts & (1 << 1) != 0, "{c:?}");
        // Its front half a metre short of the box, on its turn.
        let mut ego = ego_on_route(&sim.world, entry_s - 0.5 - 6.5);
        let me = |sim: &Simulation, ego: &EgoOnRoad| {
            sim.traffic.approaches(&sim.world, ego)[0]
                .iter()
                .find(|a| a.id == 0)
                .copied()
                .expect("the ego approaches")
        };
        let standing = me(&sim, &ego);
        assert!(!standing.claimed && standing.lane == c.lane, "{standing:?}");
        assert!(!standing.rank.straight, "{standing:?}");
        let mut through = false;
        for step in 0..(90.0 / 0.02) as usize {
            sim.traffic
                .step(&sim.world, &mut sim.physics, &ego, 0.02, true);
            if step % 10 == 0 {
                through |= sim.traffic.approaches(&sim.world, &ego)[0]
                    .iter()
                    .any(|a| a.id != 0 && a.lane == 1 && a.in_box());
            }
        }
        assert!(through, "no oncoming machine went through the box");
        ego.speed = 1.0;
        assert!(me(&sim, &ego).claimed, "moving off, it claims the box");
    }

    #[test]
    fn the_face_shovel_swings_between_the_face_and_the_truck_side() {
        let mut scn = Scenario::load("haul-road-short").expect("builtin");
        scn.lidar.clear();
        scn.loading_area = Some(crate::scenario::AreaSpec::default());
        let mut sim = Simulation::new(scn, 7).expect("world");
        let i = sim
            .traffic
            .agents
            .iter()
            .position(|a| a.kind == MachineKind::Excavator)
            .expect("a shovel at the face");
        let base = sim.world.fixtures[0].heading;
        let yaw_of = |sim: &Simulation| {
            let a = &sim.traffic.agents[i];
            let body = sim.physics.bodies[a.body].position().rotation;
            let d = |q: Rotation| {
                let v = q * Vector::X;
                let mut d = f64::from(v.y.atan2(v.x)) - base;
                while d > std::f64::consts::PI {
                    d -= std::f64::consts::TAU;
                }
                while d < -std::f64::consts::PI {
                    d += std::f64::consts::TAU;
                }
                d
            };
            (d(a.pose.rotation), d(body))
        };
        let hold = Actuation {
            brake: 1.0,
            ..Default::default()
        };
        // The engine's clock started with the settling steps: read where
        // the cycle is, then check a quarter and a half period on.
        let t0 = sim.traffic.clock;
        let expect = |t: f64| SWING_HALF_RAD * (std::f64::consts::TAU * t / SWING_PERIOD_S).sin();
        for ticks in [75, 75, 75] {
            for _ in 0..ticks {
                sim.step(hold);
            }
            let (pose, body) = yaw_of(&sim);
            let want = expect(sim.traffic.clock);
            assert!((pose - want).abs() < 1e-3, "pose {pose} want {want}");
            // The collider follows (one physics step behind at most).
            assert!((body - want).abs() < 0.02, "body {body} want {want}");
        }
        assert!(sim.traffic.clock > t0 + 22.0);
        // Within its swing, never more.
        let (pose, _) = yaw_of(&sim);
        assert!(pose.abs() <= SWING_HALF_RAD + 1e-5);
    }

    #[test]
    fn agents_halt_behind_a_broken_down_truck_in_their_lane() {
        let scn = scenario(
            TrafficSpec {
                same_direction_per_km: 6.0,
                ego_clearance_m: 0.0,
                ..TrafficSpec::default()
            },
            vec![ObstacleSpec {
                kind: ObstacleKind::BrokenDownTruck,
                s_m: 900.0,
                lateral_m: -7.0,
            }],
        );
        let mut sim = Simulation::new(scn, 2).expect("world");
        let ego = far_ego();
        for _ in 0..(600.0 / 0.02) as usize {
            sim.traffic
                .step(&sim.world, &mut sim.physics, &ego, 0.02, true);
        }
        let lane_len = sim.world.lanes[0].path.length();
        let obstacle_s = sim.world.lanes[0].s_of_road_s(900.0, sim.world.road.length());
        assert!(obstacle_s < lane_len);
        let past = sim
            .traffic
            .agents
            .iter()
            .filter(|a| a.lane == Some(0) && a.activity != Activity::Waiting)
            .filter(|a| a.s > obstacle_s)
            .count();
        assert_eq!(past, 0, "nobody drives through the obstacle");
        let stopped = sim
            .traffic
            .agents
            .iter()
            .filter(|a| a.lane == Some(0) && a.activity == Activity::Stopped)
            .count();
        assert!(stopped >= 2, "a queue forms behind it: {stopped}");
    }

    #[test]
    fn a_work_zone_closes_one_lane_and_oncoming_traffic_waits_while_the_ego_detours() {
        let mut scn = scenario(
            TrafficSpec {
                oncoming_per_km: 6.0,
                light_vehicle_share: 0.0,
                ..TrafficSpec::default()
            },
            vec![],
        );
        scn.work_zone.push(crate::scenario::WorkZoneSpec {
            s_m: 600.0,
            length_m: 80.0,
        });
        let mut sim = Simulation::new(scn, 4).expect("world");
        let cones = sim
            .traffic
            .agents
            .iter()
            .filter(|a| a.kind == MachineKind::Cone)
            .count();
        assert_eq!(cones, sim.world.fixtures.len());
        assert!(cones > 20, "{cones} cones");
        // The cones block the closed lane and leave the open one free.
        assert!(sim.traffic.lane_obstacles[0].len() > 20);
        assert!(
            sim.traffic.lane_obstacles[1].is_empty(),
            "{:?}",
            sim.traffic.lane_obstacles[1]
        );
        // The open (reverse) lane has one single-lane stretch beside it.
        let sections = sim.traffic.sections.clone();
        assert!(sections[0].is_empty());
        assert_eq!(sections[1].len(), 1);
        let (lo, hi) = sections[1][0];
        let (len, road) = (sim.world.lanes[1].path.length(), sim.world.road.length());
        let want_hi = sim.world.lanes[1].s_of_road_s(600.0 - crate::world::WORK_ZONE_TAPER_M, road);
        assert!(
            (hi - want_hi).abs() < 3.0 && lo < hi && lo > 0.0 && hi < len,
            "{lo} {hi}"
        );
        // The ego detouring in the open lane, in the middle of the zone:
        // oncoming machines that have not entered wait at the entry; none
        // is inside the stretch with it.
        let mid = sim.world.road.at(640.0);
        let (nx, ny) = (-mid.heading.sin(), mid.heading.cos());
        let ego = EgoOnRoad {
            x: mid.x + 5.0 * nx,
            y: mid.y + 5.0 * ny,
            speed: 0.0,
            length_m: 13.0,
            width_m: 7.6,
            heading: mid.heading,
            route_s: 640.0,
            loaded: false,
        };
        let entry = lo - SECTION_MARGIN_M;
        // Start with the stretch empty of traffic, as the expert commits.
        for a in sim.traffic.agents.iter_mut().filter(|a| a.lane == Some(1)) {
            if a.s + 10.0 > entry {
                a.activity = Activity::Waiting;
            }
        }
        for _ in 0..(300.0 / 0.02) as usize {
            sim.traffic
                .step(&sim.world, &mut sim.physics, &ego, 0.02, true);
        }
        let lane1: Vec<&Agent> = sim
            .traffic
            .agents
            .iter()
            .filter(|a| a.lane == Some(1) && a.activity != Activity::Waiting)
            .collect();
        assert!(
            lane1.iter().all(|a| a.s + a.spec().length_m / 2.0 < entry),
            "one entered"
        );
        let first = lane1
            .iter()
            .max_by(|a, b| a.s.total_cmp(&b.s))
            .expect("oncoming traffic");
        let gap = entry - (first.s + first.spec().length_m / 2.0);
        assert_eq!(first.activity, Activity::Stopped);
        assert!(
            (0.0..20.0).contains(&gap),
            "waits {gap:.1} m before the entry"
        );
    }

    /// Regression: an obstacle was placed on lanes from its road-centreline
    /// point, not its own position, so an obstacle in one lane blocked
    /// both (the centreline overlaps both lanes).
    #[test]
    fn an_obstacle_in_one_lane_does_not_block_the_other() {
        let scn = scenario(
            TrafficSpec::default(),
            vec![ObstacleSpec {
                kind: ObstacleKind::BrokenDownTruck,
                s_m: 500.0,
                lateral_m: -7.0,
            }],
        );
        let sim = Simulation::new(scn, 2).expect("world");
        let blocked = &sim.traffic.lane_obstacles;
        assert_eq!(blocked[0].len(), 1, "the forward (right) lane is blocked");
        assert!(
            blocked[1].is_empty(),
            "the reverse lane is free: {blocked:?}"
        );
        // Where it is along the lane: where it stands, 500 m along the road
        // and 7 m right, projected onto the lane.
        let [x, y] = sim.world.road.at(500.0).beside(-7.0);
        let lane_s = sim.world.lanes[0].path.project(x, y, None).s;
        assert!(
            (blocked[0][0].0 - lane_s).abs() < 0.5,
            "{blocked:?} vs {lane_s}"
        );
    }

    #[test]
    fn the_ego_collides_with_a_boulder_on_its_lane() {
        let scn = scenario(
            TrafficSpec::default(),
            vec![ObstacleSpec {
                kind: ObstacleKind::Boulder,
                s_m: 60.0,
                lateral_m: -7.0,
            }],
        );
        let mut scn = scn;
        scn.road.traffic_side = crate::scenario::TrafficSide::Right;
        let mut sim = Simulation::new(scn, 1).expect("world");
        let full = Actuation {
            throttle: 1.0,
            ..Default::default()
        };
        let mut ending = None;
        for _ in 0..400 {
            let (r, _) = sim.step(full);
            if r.ending.is_some() {
                ending = r.ending;
                break;
            }
        }
        assert_eq!(ending, Some(Ending::Collision));
        assert!(
            sim.projection.s > 40.0 && sim.projection.s < 60.0,
            "{}",
            sim.projection.s
        );
    }

    #[test]
    fn the_lidar_sees_a_truck_ahead() {
        let mut scn = Scenario::load("haul-road-short").expect("builtin");
        for l in &mut scn.lidar {
            l.beams = 32;
            l.columns = 256;
        }
        scn.obstacle = vec![ObstacleSpec {
            kind: ObstacleKind::BrokenDownTruck,
            s_m: 45.0,
            lateral_m: -7.0,
        }];
        let mut sim = Simulation::new(scn, 3).expect("world");
        let sweeps = sim.initial_sweeps();
        let truck = sim
            .traffic
            .agents
            .iter()
            .find(|a| a.kind == MachineKind::BrokenDownTruck)
            .expect("the obstacle")
            .clone();
        let world_from_truck = truck.pose;
        let world_from_lidar = sim.ego_pose() * sim.lidars[0].mount;
        let spec = truck.spec();
        let on_truck = crate::lidar::unpack(&sweeps[0].data)
            .filter(|(q, _)| {
                let p =
                    world_from_truck.inverse() * (world_from_lidar * Vector::new(q[0], q[1], q[2]));
                p.x.abs() < spec.length_m as f32 / 2.0 + 0.05
                    && p.y.abs() < spec.width_m as f32 / 2.0 + 0.05
                    && p.z.abs() < spec.height_m as f32 / 2.0 + 0.05
            })
            .count();
        assert!(on_truck > 50, "{on_truck} points on the truck");
    }
}
