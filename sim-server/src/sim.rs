//! One episode's simulation, without any networking: the rapier world with
//! its terrain, the truck, the LiDARs, the route, and the termination rules.
//! Fixed timestep, single-threaded, explicit RNG: the same scenario, seed and
//! controls give bit-identical states.

use rapier3d::prelude::*;

use crate::lidar::{Lidar, sweep_rng};
use crate::raymarch::TerrainRaycaster;
use crate::regions::RegionKind;
use crate::scenario::Scenario;
use crate::traffic::{EgoOnRoad, Traffic};
use crate::vehicle::{Actuation, Truck, TruckSpec};
use crate::world::{self, Projection, World, WorldError};

/// Why an episode ends.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Ending {
    /// The truck reached the end of its route.
    RouteCompleted,
    /// The chassis touched terrain, a berm or a machine.
    Collision,
    /// The truck stayed off the road for too long.
    OffRoad,
    /// The scenario's time limit passed.
    Timeout,
}

/// A finished LiDAR sweep.
pub struct Sweep {
    /// Index of the LiDAR in the scenario.
    pub sensor: usize,
    /// Its rays in the world frame, for the occupancy's visibility: only
    /// for sweeps published on a keyframe of a scenario with occupancy.
    pub rays: Vec<crate::occupancy::WorldRay>,
    /// Packed points (see `lidar::POINT_STRIDE`).
    pub data: Vec<u8>,
    /// Number of points.
    pub count: usize,
    /// Sweep sequence number.
    pub seq: u64,
}

/// What happened during one tick.
#[derive(Default)]
pub struct TickReport {
    /// The episode ended during this tick.
    pub ending: Option<Ending>,
    /// The truck left the road during this tick.
    pub left_road: bool,
    /// When it left the road into a region closed to it: that region's
    /// kind and id.
    pub entered_closed: Option<(RegionKind, String)>,
    /// The truck came back onto the road during this tick.
    pub back_on_road: bool,
    /// The chassis started touching something during this tick.
    pub collided: bool,
    /// What it touched first, when `collided`.
    pub collided_with: Option<Contact>,
    /// It entered a junction's box ahead of a machine with the right of
    /// way: the junction's id and that machine's kind and id.
    pub failed_to_yield: Option<(String, crate::traffic::MachineKind, u32)>,
}

/// What the ego's chassis touched.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Contact {
    /// An agent: its kind and id.
    Agent(crate::traffic::MachineKind, u32),
    /// The terrain, with the surface under the chassis where it touched
    /// (a berm, the road, or rock: a highwall or natural ground).
    Terrain(world::Surface),
}

impl Contact {
    /// The event's `subject`: the agent kind or the surface, kebab case.
    pub fn subject(self) -> &'static str {
        use crate::traffic::MachineKind as K;
        match self {
            Contact::Agent(K::HaulTruck, _) => "haul-truck",
            Contact::Agent(K::LightVehicle, _) => "light-vehicle",
            Contact::Agent(K::Boulder, _) => "boulder",
            Contact::Agent(K::BrokenDownTruck, _) => "broken-down-truck",
            Contact::Agent(K::Cone, _) => "cone",
            Contact::Agent(K::Excavator, _) => "excavator",
            Contact::Agent(K::WheelLoader, _) => "wheel-loader",
            Contact::Agent(K::FallenMaterial, _) => "fallen-material",
            Contact::Terrain(world::Surface::Berm) => "berm",
            Contact::Terrain(world::Surface::Road) => "road",
            Contact::Terrain(world::Surface::Rock) => "rock",
        }
    }
}

/// A rendered camera frame.
pub struct RenderedFrame {
    /// Index of the camera in `Simulation::cameras`.
    pub camera: usize,
    /// The pixels.
    pub frame: crate::camera::Frame,
    /// The JPEG, when asked for and the camera's format is `jpeg` (or the
    /// encoder's error).
    pub jpeg: Option<Result<Vec<u8>, String>>,
}

/// Most threads the cameras render on (each keeps its linear image).
const MAX_RENDER_THREADS: usize = 16;

/// The simulation of one episode.
pub struct Simulation {
    /// The scenario.
    pub scenario: Scenario,
    /// The episode seed.
    pub seed: u64,
    /// Terrain and route.
    pub world: World,
    /// The rapier world.
    pub physics: PhysicsWorld,
    /// The ego truck.
    pub truck: Truck,
    /// The LiDARs.
    pub lidars: Vec<Lidar>,
    /// Other machines and obstacles on the road.
    pub traffic: Traffic,
    /// Threads the LiDARs cast with (results do not depend on it).
    pub lidar_threads: usize,
    /// The cameras.
    pub cameras: Vec<crate::camera::Camera>,
    /// Which terrain nodes the sun reaches, for the cameras
    /// ([`crate::camera::sunlit_nodes`]): cast on the first render, with
    /// that render's weather and thread count; `None` at night.
    sunlit: std::sync::OnceLock<Option<Vec<u8>>>,
    /// One linear image per rendering thread, kept between frames
    /// ([`crate::camera::Camera::render_with`]).
    camera_scratch: Vec<std::sync::Mutex<Vec<[f32; 3]>>>,
    /// Frames handed back ([`Simulation::recycle`]), whose buffers the
    /// next renders draw in.
    spare_frames: std::sync::Mutex<Vec<crate::camera::Frame>>,
    /// How long each camera's last render took (ns), to hand the costliest
    /// out first.
    camera_cost_ns: Vec<std::sync::atomic::AtomicU64>,
    /// The terrain's ray caster (LiDAR).
    pub terrain_caster: TerrainRaycaster,
    /// The terrain heightfield collider.
    pub terrain_collider: ColliderHandle,
    /// Current tick (0 at episode start).
    pub tick: u64,
    /// Progress along the route.
    pub projection: Projection,
    /// Largest progress reached (m).
    pub max_progress: f64,
    /// Where the ego is relative to the road centreline (off-road checks).
    pub road_projection: Projection,
    off_road_s: f64,
    in_collision: bool,
    /// Per junction, whether the ego's front has entered its box.
    entered_junctions: Vec<bool>,
}

/// Every this many ticks is a keyframe (2 Hz at the default 10 Hz): the
/// bundle says so, the cameras' default rate matches, and the occupancy
/// ground truth is computed.
pub const KEYFRAME_EVERY: u64 = 5;

/// Seconds of physics run before tick 0 so the suspension settles.
const SETTLE_S: f32 = 1.5;

impl Simulation {
    /// Builds the world of `scenario` with `seed` and places the truck at the
    /// start of its route.
    pub fn new(scenario: Scenario, seed: u64) -> Result<Simulation, WorldError> {
        let world = world::generate(&scenario, seed)?;
        let mut physics = PhysicsWorld::new();
        physics.gravity = Vector::new(0.0, 0.0, -9.81);
        physics.integration_parameters.dt =
            scenario.episode.dt_s as f32 / scenario.episode.physics_substeps as f32;

        // rapier's heightfield is Y-up with rows along its local z. Rotating
        // it +90 degrees about x maps local (x, h, z) to world (x, -z, h), so
        // row i holds world y = -z_i: fill rows from the top of our grid.
        let t = &world.terrain;
        let n = t.n;
        let heights = Array2::from_fn(n, n, |i, j| t.heights[(n - 1 - i) * n + j]);
        let size = t.size() as f32;
        let center = Vector::new(
            (t.x0 + t.size() / 2.0) as f32,
            (t.y0 + t.size() / 2.0) as f32,
            0.0,
        );
        let terrain_collider = physics.colliders.insert(
            ColliderBuilder::heightfield(heights, Vector::new(size, 1.0, size))
                .translation(center)
                .rotation(Vector::X * std::f32::consts::FRAC_PI_2)
                .friction(0.8),
        );

        let start = world.route().points[0];
        let spawn = Pose::from_parts(
            Vector::new(start.x as f32, start.y as f32, start.z as f32 + 0.05),
            Rotation::from_rotation_z(start.heading as f32),
        );
        let spec = TruckSpec::default();
        let spec_wheelbase_half = spec.wheelbase_m / 2.0;
        let truck = Truck::spawn(
            &mut physics,
            spec,
            scenario.vehicle.payload_kg as f32,
            spawn,
        );
        let lidars = scenario.lidar.iter().cloned().map(Lidar::new).collect();
        let cameras = scenario
            .camera
            .iter()
            .map(|c| {
                crate::camera::Camera::new(c.clone()).map_err(|e| {
                    WorldError::new(&scenario.name, format!("camera {}'s distortion: {e}", c.id))
                })
            })
            .collect::<Result<_, _>>()?;
        let ego_centre = spawn * Vector::new(spec_wheelbase_half, 0.0, 0.0);
        let traffic = Traffic::spawn(
            &scenario,
            &world,
            &mut physics,
            seed,
            &EgoOnRoad {
                x: ego_centre.x as f64,
                y: ego_centre.y as f64,
                speed: 0.0,
                length_m: truck.spec.length_m as f64,
                width_m: truck.spec.width_m as f64,
                heading: yaw_of(&spawn),
                route_s: world
                    .route()
                    .project(ego_centre.x as f64, ego_centre.y as f64, None)
                    .s,
                loaded: scenario.vehicle.payload_kg > 0.0,
            },
        );
        let projection = world.route().project(start.x, start.y, None);
        let road_projection = world.road.project(start.x, start.y, None);
        let terrain_caster = TerrainRaycaster::new(&world.terrain);
        let entered_junctions = vec![false; world.junctions.len()];
        let camera_cost_ns = (0..scenario.camera.len())
            .map(|_| std::sync::atomic::AtomicU64::new(0))
            .collect();
        let mut sim = Simulation {
            entered_junctions,
            terrain_caster,
            terrain_collider,
            scenario,
            seed,
            world,
            physics,
            truck,
            lidars,
            traffic,
            lidar_threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
            cameras,
            sunlit: std::sync::OnceLock::new(),
            camera_scratch: (0..MAX_RENDER_THREADS)
                .map(|_| std::sync::Mutex::new(Vec::new()))
                .collect(),
            spare_frames: std::sync::Mutex::new(Vec::new()),
            camera_cost_ns,
            tick: 0,
            projection,
            road_projection,
            max_progress: 0.0,
            off_road_s: 0.0,
            in_collision: false,
        };
        let dt = sim.physics.integration_parameters.dt;
        let hold = Actuation {
            brake: 1.0,
            ..Default::default()
        };
        for _ in 0..(SETTLE_S / dt).round() as usize {
            sim.truck.step(&mut sim.physics, hold, dt);
        }
        Ok(sim)
    }

    /// Control period (s).
    pub fn dt(&self) -> f64 {
        self.scenario.episode.dt_s
    }

    /// Simulation time of the current tick (ns).
    pub fn sim_time_ns(&self) -> u64 {
        (self.tick as f64 * self.dt() * 1e9).round() as u64
    }

    /// world_from_ego.
    pub fn ego_pose(&self) -> Pose {
        *self.physics.bodies[self.truck.body].position()
    }

    /// The ego as the traffic sees it.
    fn ego_on_road(&self) -> EgoOnRoad {
        // The chassis box is centred half a wheelbase ahead of the rear axle.
        let p = self.ego_pose() * Vector::new(self.truck.spec.wheelbase_m / 2.0, 0.0, 0.0);
        EgoOnRoad {
            x: p.x as f64,
            y: p.y as f64,
            speed: self.truck.speed(&self.physics) as f64,
            length_m: self.truck.spec.length_m as f64,
            width_m: self.truck.spec.width_m as f64,
            heading: yaw_of(&self.ego_pose()),
            // Only junctions need it: no projection on roads without one.
            route_s: if self.world.junctions.is_empty() {
                0.0
            } else {
                self.world
                    .route()
                    .project_within(p.x as f64, p.y as f64, Some(self.projection.index), 4, 8)
                    .s
            },
            loaded: self.scenario.vehicle.payload_kg > 0.0,
        }
    }

    /// When the ego's front enters a junction box, whether it failed to
    /// yield there (`junction::failed_to_yield`).
    fn check_right_of_way(&mut self) -> Option<(String, crate::traffic::MachineKind, u32)> {
        if self.world.junctions.is_empty() {
            return None;
        }
        let ego = self.ego_on_road();
        let approaches = self.traffic.approaches(&self.world, &ego);
        let mut out = None;
        for (j, aps) in approaches.iter().enumerate() {
            let Some(me) = aps.iter().find(|a| a.id == 0) else {
                continue;
            };
            if me.dist > 0.0 || self.entered_junctions[j] {
                continue;
            }
            self.entered_junctions[j] = true;
            if let Some(id) = crate::junction::failed_to_yield(me, aps)
                && let Some(a) = self.traffic.agents.iter().find(|a| a.id == id)
            {
                out = Some((self.world.junctions[j].id.clone(), a.kind, id));
            }
        }
        out
    }

    /// Route completion in [0, 1].
    pub fn route_completion(&self) -> f64 {
        let len = self.world.route().length();
        if len > 0.0 {
            (self.max_progress / len).clamp(0.0, 1.0)
        } else {
            1.0
        }
    }

    /// One RNG per LiDAR for its current sweep.
    fn sweep_rngs(&self) -> Vec<rand_chacha::ChaCha8Rng> {
        self.lidars
            .iter()
            .enumerate()
            .map(|(i, l)| sweep_rng(self.seed, i, l.seq))
            .collect()
    }

    /// The cameras due at the current tick (index into `cameras`).
    pub fn cameras_due(&self) -> Vec<usize> {
        self.cameras
            .iter()
            .enumerate()
            .filter(|(_, c)| {
                let every = (1.0 / (c.spec.rate_hz * self.dt())).round().max(1.0) as u64;
                self.tick.is_multiple_of(every)
            })
            .map(|(i, _)| i)
            .collect()
    }

    /// Hands a frame done with back: the next renders draw in its buffers
    /// rather than in fresh memory. At most one frame per camera is kept.
    pub fn recycle(&self, frame: crate::camera::Frame) {
        let mut spare = self
            .spare_frames
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        if spare.len() < self.cameras.len() {
            spare.push(frame);
        }
    }

    /// Renders cameras `which` at the current tick, on `lidar_threads`
    /// threads (the images do not depend on it). With `encode`, cameras in
    /// `jpeg` format are also JPEG-encoded, in the same threads. Frames
    /// handed back with [`Simulation::recycle`] lend their buffers.
    pub fn render_cameras(&self, which: &[usize], encode: bool) -> Vec<RenderedFrame> {
        use crate::camera::{DrawBox, Scene};
        // Most ticks have no camera due: skip collecting the boxes.
        if which.is_empty() {
            return Vec::new();
        }
        let ego = self.ego_on_road();
        let boxes: Vec<DrawBox> = self
            .traffic
            .agents
            .iter()
            .filter(|a| Traffic::is_on_road(a))
            .filter(|a| {
                let p = a.pose.translation;
                (p.x as f64 - ego.x).hypot(p.y as f64 - ego.y) < 600.0
            })
            .flat_map(|a| {
                let paint = crate::traffic::display_color(a.kind, a.loaded);
                crate::traffic::machine_parts(a.kind, a.loaded)
                    .into_iter()
                    .map(move |p| DrawBox {
                        pose: p.pose_on(a.pose),
                        half: p.half,
                        // The renderer shades in linear light.
                        color: p.look.color(paint).map(|v| v.powf(2.2)),
                    })
            })
            .collect();
        let pose = self.ego_pose();
        // The ego truck casts its shadow, ground to roof, but is not drawn:
        // the cameras ride on it.
        let spec = &self.truck.spec;
        let ego_box = [crate::camera::DrawBox {
            pose: pose
                * Pose::from_translation(Vector::new(
                    spec.wheelbase_m / 2.0,
                    0.0,
                    spec.height_m / 2.0,
                )),
            half: [spec.length_m, spec.width_m, spec.height_m].map(|v| v / 2.0),
            color: [0.0; 3],
        }];
        let plumes = self.plumes();
        let sunlit = self
            .sunlit
            .get_or_init(|| {
                crate::camera::sunlit_nodes(
                    &self.world.terrain,
                    &self.terrain_caster,
                    &self.scenario.weather,
                    &self.scenario.light,
                    self.lidar_threads.max(1),
                )
            })
            .as_deref();
        let render = |i: usize, scratch: &mut Vec<[f32; 3]>| {
            let started = std::time::Instant::now();
            let scene = Scene {
                road: self.scenario.road.condition,
                terrain: &self.world.terrain,
                boxes: &boxes,
                unseen: &ego_box,
                weather: &self.scenario.weather,
                world_from_ego: pose,
                noise_seed: crate::camera::splitmix64(
                    self.seed ^ crate::camera::splitmix64(((i as u64) << 48) ^ self.tick),
                ),
                light: &self.scenario.light,
                sunlit,
                episode_seed: self.seed,
                time_s: self.sim_time_ns() as f64 * 1e-9,
                plumes: &plumes,
                terrain_max: Some(&self.terrain_caster),
            };
            let spare = self
                .spare_frames
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner)
                .pop();
            let frame = self.cameras[i].render_with(&scene, scratch, spare);
            let jpeg = (encode && self.cameras[i].spec.format == "jpeg")
                .then(|| crate::camera::jpeg(&frame));
            if let Some(c) = self.camera_cost_ns.get(i) {
                let ns = started.elapsed().as_nanos().min(u64::MAX as u128) as u64;
                c.store(ns, std::sync::atomic::Ordering::Relaxed);
            }
            RenderedFrame {
                camera: i,
                frame,
                jpeg,
            }
        };
        let threads = self
            .lidar_threads
            .clamp(1, MAX_RENDER_THREADS)
            .min(which.len().max(1));
        // A poisoned scratch (a render panicked) is only pixels that are
        // all drawn again.
        let scratch = |t: usize| {
            self.camera_scratch[t]
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner)
        };
        if threads <= 1 {
            let mut scratch = scratch(0);
            return which.iter().map(|&i| render(i, &mut scratch)).collect();
        }
        // Each thread takes the next camera due until none is left, the
        // costliest (at their last render) first: the cameras differ in
        // cost by up to twice, and a costly one last left a thread idle.
        let mut which = which.to_vec();
        which.sort_by_key(|&i| {
            std::cmp::Reverse(
                self.camera_cost_ns
                    .get(i)
                    .map_or(0, |c| c.load(std::sync::atomic::Ordering::Relaxed)),
            )
        });
        let which = &which;
        let next = std::sync::atomic::AtomicUsize::new(0);
        let (render, next, scratch) = (&render, &next, &scratch);
        let work = move |t: usize| {
            let mut mine = Vec::new();
            let mut scratch = scratch(t);
            while let Some(&i) = which.get(next.fetch_add(1, std::sync::atomic::Ordering::Relaxed))
            {
                mine.push(render(i, &mut scratch));
            }
            mine
        };
        // The calling thread renders too.
        std::thread::scope(|s| {
            let handles: Vec<_> = (1..threads).map(|t| s.spawn(move || work(t))).collect();
            let mut out = work(0);
            for h in handles {
                out.extend(h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)));
            }
            out.sort_by_key(|r| r.camera);
            out
        })
    }

    /// Dust plumes behind the moving trucks near the ego (and the ego's
    /// own), for the LiDAR's medium and the cameras.
    fn plumes(&self) -> Vec<crate::weather::Plume> {
        let w = &self.scenario.weather;
        if w.kind != crate::weather::WeatherKind::Dust {
            return Vec::new();
        }
        let ego = self.ego_on_road();
        let pose = self.ego_pose();
        let mut out: Vec<_> = w
            .plume_behind(
                [ego.x, ego.y, pose.translation.z as f64 + 2.0],
                ego.heading,
                ego.speed.abs(),
            )
            .into_iter()
            .collect();
        for a in &self.traffic.agents {
            let p = a.pose.translation;
            // Within the physics radius poses are current every physics step.
            let near =
                (p.x as f64 - ego.x).hypot(p.y as f64 - ego.y) < crate::traffic::PHYSICS_RADIUS_M;
            if near && a.kind == crate::traffic::MachineKind::HaulTruck {
                out.extend(w.plume_behind(
                    [p.x as f64, p.y as f64, p.z as f64],
                    yaw_of(&a.pose),
                    a.v,
                ));
            }
        }
        out
    }

    /// Casts every LiDAR's columns due by `fraction` of its sweep from the
    /// current pose, stamped `t` seconds into the sweep.
    fn cast_lidars(&mut self, fraction: f32, t: f32, rngs: &[rand_chacha::ChaCha8Rng]) {
        let pose = self.ego_pose();
        let plumes = self.plumes();
        let medium = crate::lidar::SweepMedium {
            weather: &self.scenario.weather,
            plumes: &plumes,
            terrain: &self.world.terrain,
            threads: self.lidar_threads,
        };
        crate::lidar::cast_all_until(
            &mut self.lidars,
            &self.physics,
            &self.terrain_caster,
            self.terrain_collider,
            self.truck.body,
            &pose,
            fraction,
            t,
            rngs,
            &medium,
        );
    }

    /// Whether `tick` is a keyframe.
    pub fn is_keyframe(tick: u64) -> bool {
        tick.is_multiple_of(KEYFRAME_EVERY)
    }

    /// Ends every LiDAR's sweep; the sweeps are published at tick `next`,
    /// so they carry their world rays when that is a keyframe with
    /// occupancy (the only use of the rays).
    fn finish_sweeps(&mut self, next: u64) -> Vec<Sweep> {
        let occupancy = self.scenario.occupancy.enabled && Simulation::is_keyframe(next);
        self.lidars
            .iter_mut()
            .enumerate()
            .map(|(i, l)| {
                let seq = l.seq;
                let rays = if occupancy {
                    l.world_rays()
                } else {
                    Vec::new()
                };
                let (data, count) = l.finish_sweep();
                Sweep {
                    sensor: i,
                    rays,
                    data,
                    count,
                    seq,
                }
            })
            .collect()
    }

    /// What the chassis touches now, agents first (a truck pushed into a
    /// berm by a collision hit the truck).
    fn contact(&self) -> Option<Contact> {
        let touching = self.truck.touching(&self.physics);
        if let Some((kind, id)) = touching
            .iter()
            .find_map(|&u| crate::traffic::agent_of_user_data(u))
        {
            return Some(Contact::Agent(kind, id));
        }
        if touching.is_empty() {
            return None;
        }
        let surfaces = self
            .truck
            .wheel_positions(&self.physics)
            .map(|p| self.world.terrain.surface_at(p.x as f64, p.y as f64));
        let worst = [world::Surface::Berm, world::Surface::Rock]
            .into_iter()
            .find(|s| surfaces.contains(s))
            .unwrap_or(world::Surface::Road);
        Some(Contact::Terrain(worst))
    }

    /// The occupancy ground truth now, its visibility from `sweeps` (the
    /// sweeps just finished): `None` when the scenario does not compute it.
    pub fn occupancy(&self, sweeps: &[Sweep]) -> Option<crate::occupancy::OccupancyGrid> {
        let spec = &self.scenario.occupancy;
        if !spec.enabled {
            return None;
        }
        let rays: Vec<crate::occupancy::WorldRay> =
            sweeps.iter().flat_map(|s| s.rays.iter().copied()).collect();
        Some(crate::occupancy::compute(self, spec, &rays))
    }

    /// Casts full sweeps of every LiDAR from the current pose (tick 0 has
    /// no sweep behind it).
    pub fn initial_sweeps(&mut self) -> Vec<Sweep> {
        let rngs = self.sweep_rngs();
        self.cast_lidars(1.0, 0.0, &rngs);
        self.finish_sweeps(self.tick)
    }

    /// Advances one tick with `act`, sweeping the LiDARs column by column over
    /// the physics substeps. Returns the sweeps completed in this tick.
    pub fn step(&mut self, act: Actuation) -> (TickReport, Vec<Sweep>) {
        let substeps = self.scenario.episode.physics_substeps;
        let dt = self.physics.integration_parameters.dt;
        let rngs = self.sweep_rngs();
        let mut contact = None;
        for k in 0..substeps {
            let ego = self.ego_on_road();
            self.traffic.step(
                &self.world,
                &mut self.physics,
                &ego,
                dt as f64,
                k + 1 == substeps,
            );
            let wheels = self.truck.wheel_positions(&self.physics);
            let condition = self.scenario.road.condition;
            let terrain = &self.world.terrain;
            self.truck.set_grip(wheels.map(|p| {
                let (x, y) = (p.x as f64, p.y as f64);
                let here = terrain.condition_at(x, y).unwrap_or(condition);
                here.grip(terrain.surface_at(x, y))
            }));
            self.truck.step(&mut self.physics, act, dt);
            if contact.is_none() {
                contact = self.contact();
            }
            let fraction = (k + 1) as f32 / substeps as f32;
            self.cast_lidars(fraction, fraction * self.dt() as f32, &rngs);
        }
        let sweeps = self.finish_sweeps(self.tick + 1);
        self.tick += 1;

        let mut report = TickReport::default();
        let p = self.ego_pose().translation;
        self.projection =
            self.world
                .route()
                .project(p.x as f64, p.y as f64, Some(self.projection.index));
        self.max_progress = self.max_progress.max(self.projection.s);
        self.road_projection =
            self.world
                .road
                .project(p.x as f64, p.y as f64, Some(self.road_projection.index));
        let half_width = self.world.road.points[self.road_projection.index].half_width;
        // Off the carriageways (other than on a loading or dumping pad, or
        // in an intersection), or inside a region closed to trucks (a berm, a
        // work zone, a no-go area) even where that is on the road.
        let region = self.world.regions.at(p.x as f64, p.y as f64);
        let closed = region.filter(|r| !r.kind.traversable());
        let on_pad = region.is_some_and(|r| {
            matches!(
                r.kind,
                RegionKind::Loading | RegionKind::Dumping | RegionKind::Intersection
            )
        });
        // A route that turns at a junction drives on its crossing road.
        let on_crossing = || {
            self.world.route_takes_crossing_road()
                && self.world.on_crossing_road(p.x as f64, p.y as f64)
        };
        let off_road =
            (self.road_projection.lateral.abs() > half_width && !on_pad && !on_crossing())
                || closed.is_some();
        if off_road {
            if self.off_road_s == 0.0 {
                report.left_road = true;
                report.entered_closed = closed.map(|r| (r.kind, r.id.clone()));
            }
            self.off_road_s += self.dt();
        } else {
            if self.off_road_s > 0.0 {
                report.back_on_road = true;
            }
            self.off_road_s = 0.0;
        }
        report.failed_to_yield = self.check_right_of_way();
        let collided_now = contact.is_some();
        report.collided = collided_now && !self.in_collision;
        if report.collided {
            report.collided_with = contact;
        }
        self.in_collision = collided_now;

        let goal_gap = self.world.route().length() - self.projection.s;
        report.ending = if collided_now {
            Some(Ending::Collision)
        } else if goal_gap < 2.0 && !off_road {
            Some(Ending::RouteCompleted)
        } else if self.off_road_s >= self.scenario.episode.off_road_limit_s {
            Some(Ending::OffRoad)
        } else if self.tick as f64 * self.dt() >= self.scenario.episode.time_limit_s {
            Some(Ending::Timeout)
        } else {
            None
        };
        if report.ending == Some(Ending::RouteCompleted) {
            self.max_progress = self.world.route().length();
        }
        (report, sweeps)
    }
}

/// The heading of a pose's x axis in the ground plane (rad).
fn yaw_of(pose: &Pose) -> f64 {
    let x = pose.rotation * Vector::X;
    f64::from(x.y).atan2(f64::from(x.x))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::occupancy::Class;

    fn short() -> Scenario {
        let mut s = Scenario::load("haul-road-short").expect("builtin");
        for l in &mut s.lidar {
            l.beams = 16;
            l.columns = 64;
        }
        s
    }

    #[test]
    fn heightfield_orientation_matches_the_terrain_grid() {
        let sim = Simulation::new(short(), 3).expect("world");
        let t = &sim.world.terrain;
        // Off the grid nodes: parry 0.31's heightfield misses a ray that runs
        // exactly vertically through a vertex (found while writing this test).
        for (x, y) in [
            (-199.63, 150.21),
            (120.4, -80.3),
            (10.5, 5.5),
            (-300.2, -310.7),
        ] {
            let expected = t.height_at(x, y) as f32;
            let ray = Ray::new(Vector::new(x as f32, y as f32, 500.0), -Vector::Z);
            let (_, toi) = sim
                .physics
                .cast_ray(
                    &ray,
                    1000.0,
                    true,
                    QueryFilter::default().exclude_rigid_body(sim.truck.body),
                )
                .expect("terrain below");
            let hit_z = 500.0 - toi;
            assert!(
                (hit_z - expected).abs() < 0.3,
                "({x},{y}): ray {hit_z} grid {expected}"
            );
        }
    }

    #[test]
    fn truck_settles_on_its_wheels_at_the_route_start() {
        let sim = Simulation::new(short(), 3).expect("world");
        let start = sim.world.route().points[0];
        let p = sim.ego_pose().translation;
        assert!(
            (p.z as f64 - start.z).abs() < 0.15,
            "ego z {} road {}",
            p.z,
            start.z
        );
        assert!(
            sim.truck
                .wheels()
                .iter()
                .all(|w| w.raycast_info().is_in_contact)
        );
        assert!(sim.truck.speed(&sim.physics).abs() < 0.05);
        assert!(!sim.truck.in_collision(&sim.physics));
    }

    /// Puts a static obstacle in the ego's lane `s_m` along the road.
    fn obstacle_in_ego_lane(scn: &mut Scenario, kind: crate::scenario::ObstacleKind, s_m: f64) {
        let lateral_m = scn.road.ego_lane_lateral();
        scn.obstacle.push(crate::scenario::ObstacleSpec {
            kind,
            s_m,
            lateral_m,
        });
    }

    #[test]
    fn occupancy_agrees_with_the_lidar_returns_of_a_moving_truck() {
        let mut scn = Scenario::load("haul-road-short").expect("builtin");
        for l in &mut scn.lidar {
            l.beams = 32;
            l.columns = 256;
        }
        scn.occupancy.enabled = true;
        scn.occupancy.extent_m = 80.0;
        obstacle_in_ego_lane(
            &mut scn,
            crate::scenario::ObstacleKind::BrokenDownTruck,
            40.0,
        );
        let mut sim = Simulation::new(scn, 3).expect("world");
        let go = Actuation {
            throttle: 0.5,
            ..Default::default()
        };
        let mut sweeps = Vec::new();
        for _ in 0..20 {
            sweeps = sim.step(go).1;
        }
        assert!(
            sim.truck.speed(&sim.physics) > 2.0,
            "moving: rolling sweeps"
        );
        let g = sim.occupancy(&sweeps).expect("enabled");
        let rays: Vec<_> = sweeps.iter().flat_map(|s| s.rays.iter().copied()).collect();
        assert!(!rays.is_empty());
        // Every return lies on something: its voxel, or the one under it
        // (a ground hit sits at the top of the ground's voxels), is
        // occupied. A frame or timing error in the rays breaks this.
        let (mut inside, mut on_something) = (0, 0);
        for r in &rays {
            let c = g.to_grid(r.to);
            if c.iter()
                .zip([g.dims.0, g.dims.1, g.dims.2])
                .any(|(&v, n)| v < 0.0 || v >= n as f64)
            {
                continue;
            }
            inside += 1;
            let (ix, iy, iz) = (c[0] as i64, c[1] as i64, c[2] as i64);
            // Within one voxel: the range noise and a surface at a voxel
            // boundary put a return in the next voxel up.
            let occupied = (-1..=1).any(|dz| {
                (-1..=1).any(|dy| {
                    (-1..=1).any(|dx| {
                        let (x, y, z) = (ix + dx, iy + dy, iz + dz);
                        x >= 0
                            && y >= 0
                            && z >= 0
                            && (x as usize) < g.dims.0
                            && (y as usize) < g.dims.1
                            && (z as usize) < g.dims.2
                            && g.label[g.index(x as usize, y as usize, z as usize)]
                                != Class::Free as u8
                    })
                })
            });
            on_something += usize::from(occupied);
        }
        assert!(inside > 1000, "{inside} returns in the grid");
        let share = on_something as f64 / inside as f64;
        assert!(
            share > 0.995,
            "{share:.4} of the returns lie on occupied voxels"
        );
        // The broken-down truck is seen, and part of it (its far side) is
        // not: unknown to an unknown-aware label.
        let truck = Class::StaticObstacle as u8;
        let seen = (0..g.label.len())
            .filter(|&i| g.known_label(i) == truck)
            .count();
        let hidden = (0..g.label.len())
            .filter(|&i| g.label[i] == truck && g.known_label(i) == crate::occupancy::UNKNOWN)
            .count();
        assert!(seen > 10 && hidden > seen, "seen {seen}, hidden {hidden}");
    }

    #[test]
    fn a_collision_names_the_agent_it_hit() {
        // Regression: the collision event said "terrain, berm or machine",
        // so the benchmark could not tell a rear-end collision from a
        // scraped berm (CARLA penalises them differently).
        use crate::scenario::ObstacleKind as O;
        use crate::traffic::MachineKind as M;
        for (obstacle, kind, subject) in [
            (O::Boulder, M::Boulder, "boulder"),
            (O::FallenMaterial, M::FallenMaterial, "fallen-material"),
            (O::WheelLoader, M::WheelLoader, "wheel-loader"),
        ] {
            let mut scn = short();
            scn.traffic.oncoming_per_km = 0.0;
            scn.traffic.same_direction_per_km = 0.0;
            obstacle_in_ego_lane(&mut scn, obstacle, 22.0 + kind.spec().length_m / 2.0);
            let mut sim = Simulation::new(scn, 3).expect("world");
            let id = sim.traffic.agents[0].id;
            let go = Actuation {
                throttle: 0.6,
                ..Default::default()
            };
            let mut hit = None;
            for _ in 0..150 {
                let (report, _) = sim.step(go);
                if report.collided {
                    hit = report.collided_with;
                    break;
                }
            }
            assert_eq!(hit, Some(Contact::Agent(kind, id)), "{subject}");
            assert_eq!(hit.map(Contact::subject), Some(subject));
        }
    }

    #[test]
    fn throttle_accelerates_and_brake_stops() {
        let mut sim = Simulation::new(short(), 3).expect("world");
        let go = Actuation {
            throttle: 1.0,
            ..Default::default()
        };
        for _ in 0..50 {
            sim.step(go);
        }
        let v = sim.truck.speed(&sim.physics);
        // 5 s at full throttle, empty: a real 793F reaches about 25-35 km/h.
        assert!(v > 5.0 && v < 14.0, "speed after 5 s: {v}");
        let stop = Actuation {
            brake: 1.0,
            ..Default::default()
        };
        for _ in 0..60 {
            sim.step(stop);
        }
        assert!(sim.truck.speed(&sim.physics).abs() < 0.2);
        assert!(sim.max_progress > 10.0);
    }

    #[test]
    fn same_seed_same_controls_bit_identical_states() {
        let run = || {
            let mut sim = Simulation::new(short(), 9).expect("world");
            let mut poses = Vec::new();
            for k in 0..40 {
                let act = Actuation {
                    throttle: 0.6,
                    steer: if k > 20 { 0.3 } else { 0.0 },
                    ..Default::default()
                };
                let (_, sweeps) = sim.step(act);
                let p = sim.ego_pose();
                poses.push((
                    p.translation.to_array(),
                    p.rotation.to_array(),
                    sweeps[0].data.clone(),
                ));
            }
            poses
        };
        assert!(run() == run());
    }

    #[test]
    fn a_50_ms_tick_sweeps_at_20_hz_with_2048_columns() {
        // The OS2's 20 Hz mode: a scenario with a 50 ms tick (a sweep a
        // tick) and 2048 columns, through the file's checks.
        let mut scn = short();
        scn.episode.dt_s = 0.05;
        scn.camera.clear();
        for l in &mut scn.lidar {
            l.columns = 2048;
        }
        let scn = Scenario::parse(&scn.to_toml(), "20hz.toml").expect("a valid scenario");
        let mut sim = Simulation::new(scn, 3).expect("world");
        for tick in 1..=3u64 {
            let (_, sweeps) = sim.step(Actuation::default());
            assert_eq!(sweeps.len(), sim.lidars.len());
            for s in &sweeps {
                assert_eq!(s.seq, tick - 1, "one sweep a tick");
                let points: Vec<_> = crate::lidar::unpack(&s.data).collect();
                // Every one of the 2048 columns returns (the rings below the
                // horizon reach the ground all round).
                let column = |p: &[f32; 5]| {
                    let az = p[1].atan2(p[0]).rem_euclid(std::f32::consts::TAU);
                    (az / std::f32::consts::TAU * 2048.0).round() as usize % 2048
                };
                let mut seen = vec![false; 2048];
                for (p, _) in &points {
                    seen[column(p)] = true;
                }
                assert!(seen.iter().all(|&c| c), "sweep {tick}: a column is missing");
                // Stamped over the 50 ms of the sweep (each physics
                // substep's columns at its end: 10 substeps of 5 ms).
                let (first, last) = points.iter().fold((f32::MAX, 0f32), |(a, b), (p, _)| {
                    (a.min(p[4]), b.max(p[4]))
                });
                assert!(first > 0.0 && first <= 0.005 + 1e-6, "first stamp {first}");
                assert!(last > 0.045 && last <= 0.05 + 1e-6, "last stamp {last}");
            }
        }
    }

    #[test]
    fn lidar_sweep_hits_the_ground_around_the_truck() {
        let mut sim = Simulation::new(short(), 3).expect("world");
        let sweeps = sim.initial_sweeps();
        let s = &sweeps[0];
        // Beams below the horizon hit the terrain within range, except the
        // one grazing the horizon (it reaches the ground past 200 m).
        assert!(s.count >= 7 * 64 && s.count < 16 * 64, "points {}", s.count);
        assert_eq!(s.data.len(), s.count * crate::lidar::POINT_STRIDE);
        // Ground points below the sensor lie about the mount height down.
        let z_min = crate::lidar::unpack(&s.data)
            .map(|(p, _)| p[2])
            .fold(f32::MAX, f32::min);
        assert!(z_min < -5.0 && z_min > -12.0, "lowest point z {z_min}");
    }

    /// The short road without LiDAR or traffic in `condition`, with
    /// `patches`: the truck accelerates to 9 m/s at full throttle, then
    /// brakes fully to a stop. Returns where its front wheels were when it
    /// began to brake (road s), the distance it took, and the tick it began
    /// at.
    fn braking(
        condition: crate::scenario::RoadCondition,
        patches: Vec<crate::scenario::RoadPatchSpec>,
    ) -> (f64, f32, u64) {
        let mut scn = short();
        scn.lidar.clear();
        scn.traffic = Default::default();
        scn.road.condition = condition;
        scn.road_patch = patches;
        let mut sim = Simulation::new(scn, 3).expect("world");
        let go = Actuation {
            throttle: 1.0,
            ..Default::default()
        };
        while sim.truck.speed(&sim.physics) < 9.0 {
            sim.step(go);
            assert!(sim.tick < 400, "{condition:?}: never reached 9 m/s");
        }
        let (start, tick) = (sim.ego_pose().translation, sim.tick);
        let s = sim
            .truck
            .wheel_positions(&sim.physics)
            .iter()
            .map(|p| sim.world.road.project(p.x as f64, p.y as f64, None).s)
            .fold(0.0, f64::max);
        let stop = Actuation {
            brake: 1.0,
            ..Default::default()
        };
        while sim.truck.speed(&sim.physics) > 0.2 {
            sim.step(stop);
            assert!(sim.tick < 800, "{condition:?}: never stopped");
        }
        (s, (sim.ego_pose().translation - start).length(), tick)
    }

    #[test]
    fn a_slippery_road_lengthens_the_braking_distance() {
        use crate::scenario::RoadCondition;
        let distances: Vec<f32> = [RoadCondition::Dry, RoadCondition::Wet, RoadCondition::Muddy]
            .into_iter()
            .map(|c| braking(c, Vec::new()).1)
            .collect();
        assert!(
            distances[0] < distances[1] && distances[1] < distances[2],
            "dry, wet, muddy: {distances:?}"
        );
    }

    /// A dry road with a muddy stretch where the truck brakes: the braking
    /// distance is the muddy road's; braking short of the stretch, it is the
    /// dry road's.
    #[test]
    fn a_muddy_stretch_of_a_dry_road_lengthens_the_braking_distance_on_it() {
        use crate::scenario::{RoadCondition, RoadPatchSpec};
        let mud_from = |s: f64| {
            vec![RoadPatchSpec {
                s_m: s,
                length_m: 150.0,
                condition: RoadCondition::Muddy,
            }]
        };
        let (s, dry, tick) = braking(RoadCondition::Dry, Vec::new());
        let (_, muddy, _) = braking(RoadCondition::Muddy, Vec::new());
        // The stretch begins 20 m before the front wheels where the truck
        // brakes, so that it brakes on the stretch; and 20 m after them, so
        // that it brakes before it.
        let (_, on, _) = braking(RoadCondition::Dry, mud_from(s - 20.0));
        let (_, before, tick2) = braking(RoadCondition::Dry, mud_from(s + 20.0));
        assert_eq!(tick2, tick, "the dry road before the stretch is dry");
        assert!(
            (on - muddy).abs() < 0.02 * muddy && (before - dry).abs() < 0.02 * dry,
            "dry {dry}, all muddy {muddy}; on the muddy stretch {on}, before it {before}"
        );
        assert!(muddy > dry * 1.05, "dry {dry}, muddy {muddy}");
    }
}
