//! A ray-cast spinning LiDAR with a rolling scan: each column is cast at its
//! own time within the sweep, from where the truck is at that time, as a real
//! spinning sensor sees the world. Points are reported in the sensor frame at
//! their own capture time (no motion compensation, like the raw Ouster
//! output). Rays are cast against the terrain with the dedicated pyramid
//! caster (`raymarch`), and against every other collider but the ego
//! truck's with rapier's query pipeline; the nearer hit wins.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;

use crate::raymarch::TerrainRaycaster;
use crate::scenario::LidarSpec;

/// Bytes per point: x, y, z, intensity, t as f32, ring as u16, 2 pad bytes.
pub const POINT_STRIDE: usize = 24;
/// Reflectivity of bare rock and haul-road gravel.
const TERRAIN_REFLECTIVITY: f32 = 0.25;
/// Reflectivity of painted machine bodies.
const MACHINE_REFLECTIVITY: f32 = 0.6;

/// A LiDAR being swept over one tick.
pub struct Lidar {
    /// Its configuration.
    pub spec: LidarSpec,
    /// ego_from_sensor.
    pub mount: Pose,
    /// Sweeps completed so far.
    pub seq: u64,
    elevations: Vec<f32>,
    next_column: u32,
    points: Vec<u8>,
    count: usize,
}

fn mount_pose(spec: &LidarSpec) -> Pose {
    let [x, y, z] = spec.mount_xyz.map(|v| v as f32);
    let [r, p, yaw] = spec.mount_rpy_deg.map(|v| (v as f32).to_radians());
    let rot = Rotation::from_euler(rapier3d::glamx::EulerRot::ZYX, yaw, p, r);
    Pose::from_parts(Vector::new(x, y, z), rot)
}

impl Lidar {
    /// A LiDAR with its beams spread uniformly over the vertical field.
    pub fn new(spec: LidarSpec) -> Lidar {
        let half = (spec.vertical_fov_deg as f32 / 2.0).to_radians();
        let elevations = (0..spec.beams)
            .map(|b| {
                if spec.beams == 1 {
                    0.0
                } else {
                    half - 2.0 * half * b as f32 / (spec.beams - 1) as f32
                }
            })
            .collect();
        Lidar {
            mount: mount_pose(&spec),
            spec,
            seq: 0,
            elevations,
            next_column: 0,
            points: Vec::new(),
            count: 0,
        }
    }

    /// Rays per full sweep.
    pub fn rays_per_sweep(&self) -> usize {
        (self.spec.beams * self.spec.columns) as usize
    }

    /// Casts the columns due by `fraction` (0..=1) of the sweep, from the ego
    /// pose `world_from_ego`, stamping them with `t` seconds since the sweep
    /// start. `rng` drives the range noise.
    #[allow(clippy::too_many_arguments)]
    pub fn cast_until(
        &mut self,
        world: &PhysicsWorld,
        terrain: &TerrainRaycaster,
        terrain_collider: ColliderHandle,
        ego: RigidBodyHandle,
        world_from_ego: &Pose,
        fraction: f32,
        t: f32,
        rng: &mut ChaCha8Rng,
    ) {
        let target = ((fraction.clamp(0.0, 1.0) * self.spec.columns as f32).round() as u32)
            .min(self.spec.columns);
        if target <= self.next_column {
            return;
        }
        let world_from_sensor = *world_from_ego * self.mount;
        let origin = world_from_sensor.translation;
        let filter = QueryFilter::default()
            .exclude_rigid_body(ego)
            .exclude_collider(terrain_collider);
        let query = world.query_pipeline_with_filter(filter);
        // Terrain and the ego chassis are the only colliders until the world
        // has machines: then skip the generic pipeline altogether.
        let others = world.colliders.len() > 2;
        let (rmin, rmax) = (self.spec.range_min_m as f32, self.spec.range_max_m as f32);
        for col in self.next_column..target {
            let az = std::f32::consts::TAU * col as f32 / self.spec.columns as f32;
            let (saz, caz) = az.sin_cos();
            for (ring, &el) in self.elevations.iter().enumerate() {
                let (sel, cel) = el.sin_cos();
                let dir_sensor = Vector::new(cel * caz, cel * saz, sel);
                let dir = world_from_sensor.rotation * dir_sensor;
                let ground = terrain.cast(origin.to_array(), dir.to_array(), rmax);
                let machine = if others {
                    query.cast_ray_and_get_normal(
                        &Ray::new(origin, dir),
                        ground.map_or(rmax, |g| g.t),
                        true,
                    )
                } else {
                    None
                };
                let (toi, normal, reflectivity) = match (ground, machine) {
                    (_, Some((_, hit))) => (hit.time_of_impact, hit.normal, MACHINE_REFLECTIVITY),
                    (Some(g), None) => (g.t, Vector::from_array(g.normal), TERRAIN_REFLECTIVITY),
                    (None, None) => continue,
                };
                let sigma = 0.01 + 0.0003 * toi;
                let range = toi + sigma * gaussian(rng);
                if range < rmin || range > rmax {
                    continue;
                }
                let intensity = reflectivity * normal.dot(-dir).abs();
                let p = dir_sensor * range;
                for v in [p.x, p.y, p.z, intensity, t] {
                    self.points.extend_from_slice(&v.to_le_bytes());
                }
                self.points.extend_from_slice(&(ring as u16).to_le_bytes());
                self.points.extend_from_slice(&[0, 0]);
                self.count += 1;
            }
        }
        self.next_column = target;
    }

    /// Ends the sweep: returns its packed points and their count, and starts
    /// the next sweep.
    pub fn finish_sweep(&mut self) -> (Vec<u8>, usize) {
        self.next_column = 0;
        self.seq += 1;
        let count = std::mem::take(&mut self.count);
        (std::mem::take(&mut self.points), count)
    }
}

/// One standard normal sample (Box-Muller) from the episode's RNG.
fn gaussian(rng: &mut ChaCha8Rng) -> f32 {
    let u1: f32 = rng.random_range(f32::EPSILON..1.0);
    let u2: f32 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

/// The RNG of one sensor's sweep: derived from the episode seed, the sensor
/// index and the sweep number, so noise does not depend on casting order.
pub fn sweep_rng(seed: u64, sensor: usize, seq: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x11DA_5EED);
    rng.set_stream((sensor as u64) << 40 | seq);
    rng
}
