//! A ray-cast spinning LiDAR with a rolling scan: each column is cast at its
//! own time within the sweep, from where the truck is at that time, as a real
//! spinning sensor sees the world. Points are reported in the sensor frame at
//! their own capture time (no motion compensation, like the raw Ouster
//! output). Rays are cast against the terrain with the dedicated pyramid
//! caster (`raymarch`), and against every other collider but the ego
//! truck's (culled per column by their bounding spheres, then each shape's
//! exact ray cast); the nearer hit wins.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;

use crate::raymarch::TerrainRaycaster;
use crate::scenario::LidarSpec;
use crate::weather::{Plume, WeatherSpec};
use crate::world::{Surface, Terrain};

/// Columns a casting thread takes at a time.
const COLUMN_BLOCK: u32 = 8;
/// Bytes per point: x, y, z, intensity, t as f32, ring as u16, 2 pad bytes.
pub const POINT_STRIDE: usize = 24;
/// Reflectivity of the compacted, dusty haul-road surface.
const ROAD_REFLECTIVITY: f32 = 0.18;
/// Reflectivity of loose berm rock.
const BERM_REFLECTIVITY: f32 = 0.25;
/// Reflectivity of natural ground and rock faces.
const ROCK_REFLECTIVITY: f32 = 0.30;
/// Reflectivity of a machine or obstacle by its collider's `user_data`
/// (see `traffic::collider_user_data`): yellow paint, white paint, rock,
/// a cone's retro-reflective collar, broken rock.
fn machine_reflectivity(user_data: u128) -> f32 {
    match user_data & 0xffff_ffff {
        1 | 4 | 6 | 7 => 0.55,
        2 => 0.7,
        3 | 8 => 0.3,
        5 => 0.9,
        _ => 0.5,
    }
}
/// The OS2-128's rated range: 200 m on a 10 % Lambertian target at normal
/// incidence. Returned power is `reflectivity * cos(incidence) *
/// exp(-2 * optical depth) / range^2`; a return is detected when it reaches
/// what that target gives.
const DETECTION_THRESHOLD: f32 = 0.1 / (200.0 * 200.0);
/// Scale of the scattering medium's return (calibrated so that 40 m fog
/// fills the first metres with returns and 1 km fog almost never does).
const BACKSCATTER_GAIN: f32 = 0.005;
/// Range over which the transmitter and receiver fields of view come to
/// overlap (m): the medium right at the window is not seen.
const OVERLAP_RANGE_M: f32 = 1.5;
/// Random words reserved per column in the sweep's RNG stream.
const WORDS_PER_COLUMN: u128 = 1 << 16;

/// What the rays of a sweep see besides geometry: the weather, dust
/// plumes, the terrain's surface materials and ground height.
pub struct SweepMedium<'a> {
    /// The scenario's weather.
    pub weather: &'a WeatherSpec,
    /// Dust plumes behind moving trucks (world frame).
    pub plumes: &'a [Plume],
    /// The terrain, for surface materials and the height above ground.
    pub terrain: &'a Terrain,
    /// Threads to cast with (1: in the calling thread).
    pub threads: usize,
}

/// A LiDAR being swept over one tick.
pub struct Lidar {
    /// Its configuration.
    pub spec: LidarSpec,
    /// ego_from_sensor.
    pub mount: Pose,
    /// Sweeps completed so far.
    pub seq: u64,
    elevations: Vec<f32>,
    /// `(sin, cos)` of each beam's elevation.
    elevation_sin_cos: Vec<(f32, f32)>,
    next_column: u32,
    points: Vec<u8>,
    count: usize,
    /// The sensor's world pose for each run of points cast together, with
    /// the point count at the run's end.
    segments: Vec<(Pose, usize)>,
}

fn mount_pose(spec: &LidarSpec) -> Pose {
    let [x, y, z] = spec.mount_xyz.map(|v| v as f32);
    let [r, p, yaw] = spec.mount_rpy_deg.map(|v| (v as f32).to_radians());
    let rot = Rotation::from_euler(rapier3d::glamx::EulerRot::ZYX, yaw, p, r);
    Pose::from_parts(Vector::new(x, y, z), rot)
}

impl Lidar {
    /// A LiDAR with its beams at the elevations of its beam table, or
    /// spread uniformly over the vertical field (top beam first) without one.
    pub fn new(spec: LidarSpec) -> Lidar {
        let half = (spec.vertical_fov_deg as f32 / 2.0).to_radians();
        let elevations: Vec<f32> = if spec.beam_altitudes_deg.is_empty() {
            (0..spec.beams)
                .map(|b| {
                    if spec.beams == 1 {
                        0.0
                    } else {
                        half - 2.0 * half * b as f32 / (spec.beams - 1) as f32
                    }
                })
                .collect()
        } else {
            spec.beam_altitudes_deg
                .iter()
                .map(|&a| (a as f32).to_radians())
                .collect()
        };
        Lidar {
            mount: mount_pose(&spec),
            spec,
            seq: 0,
            elevation_sin_cos: elevations.iter().map(|e| e.sin_cos()).collect(),
            elevations,
            next_column: 0,
            points: Vec::new(),
            count: 0,
            segments: Vec::new(),
        }
    }

    /// Rays per full sweep.
    pub fn rays_per_sweep(&self) -> usize {
        (self.spec.beams * self.spec.columns) as usize
    }

    /// Casts the columns due by `fraction` (0..=1) of the sweep, from the ego
    /// pose `world_from_ego`, stamping them with `t` seconds since the sweep
    /// start. `rng` is the sweep's stream: each column draws from its own
    /// block of it, so the points do not depend on how columns are split
    /// over threads. One LiDAR of [`cast_all_until`].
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
        rng: &ChaCha8Rng,
        medium: &SweepMedium<'_>,
    ) {
        cast_all_until(
            std::slice::from_mut(self),
            world,
            terrain,
            terrain_collider,
            ego,
            world_from_ego,
            fraction,
            t,
            std::slice::from_ref(rng),
            medium,
        );
    }

    /// Ends the sweep: returns its packed points and their count, and starts
    /// the next sweep.
    pub fn finish_sweep(&mut self) -> (Vec<u8>, usize) {
        self.next_column = 0;
        self.seq += 1;
        self.segments.clear();
        let count = std::mem::take(&mut self.count);
        (std::mem::take(&mut self.points), count)
    }

    /// The world-frame rays of the sweep in progress (call before
    /// `finish_sweep`): each from the sensor's pose when its column was
    /// cast to its return.
    pub fn world_rays(&self) -> Vec<crate::occupancy::WorldRay> {
        let mut out = Vec::with_capacity(self.count);
        let mut start = 0;
        let mut points = unpack(&self.points);
        for &(pose, end) in &self.segments {
            let o = pose.translation;
            for (p, _) in points.by_ref().take(end - start) {
                let w = pose * Vector::new(p[0], p[1], p[2]);
                out.push(crate::occupancy::WorldRay {
                    from: [o.x as f64, o.y as f64, o.z as f64],
                    to: [w.x as f64, w.y as f64, w.z as f64],
                });
            }
            start = end;
        }
        out
    }
}

/// [`Lidar::cast_until`] for every LiDAR at once (`rngs[k]` is LiDAR k's
/// sweep stream): the due columns of all of them, in blocks of
/// `COLUMN_BLOCK`, are shared out over `medium.threads` threads from one
/// counter. One set of threads a physics step for all the sensors (not one
/// for each), and more, smaller blocks to share: each thread ends its step
/// nearer the other's end.
#[allow(clippy::too_many_arguments)]
pub fn cast_all_until(
    lidars: &mut [Lidar],
    world: &PhysicsWorld,
    terrain: &TerrainRaycaster,
    terrain_collider: ColliderHandle,
    ego: RigidBodyHandle,
    world_from_ego: &Pose,
    fraction: f32,
    t: f32,
    rngs: &[ChaCha8Rng],
    medium: &SweepMedium<'_>,
) {
    assert_eq!(lidars.len(), rngs.len(), "one sweep stream per LiDAR");
    // Each LiDAR's columns due now.
    let due: Vec<std::ops::Range<u32>> = lidars
        .iter()
        .map(|l| {
            let target = ((fraction.clamp(0.0, 1.0) * l.spec.columns as f32).round() as u32)
                .min(l.spec.columns);
            l.next_column..target.max(l.next_column)
        })
        .collect();
    // (LiDAR, its columns) of each block, LiDAR by LiDAR in column order.
    let blocks: Vec<(usize, std::ops::Range<u32>)> = due
        .iter()
        .enumerate()
        .flat_map(|(k, r)| {
            let end = r.end;
            r.clone()
                .step_by(COLUMN_BLOCK as usize)
                .map(move |lo| (k, lo..(lo + COLUMN_BLOCK).min(end)))
        })
        .collect();
    if blocks.is_empty() {
        return;
    }
    let poses: Vec<Pose> = lidars.iter().map(|l| *world_from_ego * l.mount).collect();
    let done: Vec<(Vec<u8>, usize)> = {
        // The machines in range of each sensor due, once for all its blocks.
        let targets: Vec<Vec<Target<'_>>> = lidars
            .iter()
            .zip(&due)
            .zip(&poses)
            .map(|((l, r), pose)| {
                if r.is_empty() {
                    Vec::new()
                } else {
                    targets(
                        world,
                        terrain_collider,
                        ego,
                        pose.translation,
                        l.spec.range_max_m as f32,
                    )
                }
            })
            .collect();
        let casters: Vec<ColumnCaster<'_>> = lidars
            .iter()
            .zip(rngs)
            .zip(&targets)
            .zip(&poses)
            .map(
                |(((lidar, rng), targets), &world_from_sensor)| ColumnCaster {
                    lidar,
                    terrain,
                    targets,
                    world_from_sensor,
                    t,
                    rng,
                    medium,
                },
            )
            .collect();
        let threads = medium.threads.clamp(1, 16).min(blocks.len());
        if threads <= 1 {
            blocks
                .iter()
                .map(|(k, r)| casters[*k].cast(r.clone()))
                .collect()
        } else {
            // Threads take blocks from a shared counter until none are
            // left: columns cost very different amounts (sky, road, a
            // machine), and fixed shares left one thread idle while the
            // other finished.
            // The calling thread takes blocks too: a cast runs at every
            // physics substep, and one spawn fewer is one fewer each time.
            let next = std::sync::atomic::AtomicUsize::new(0);
            let (casters, blocks, next) = (&casters, &blocks, &next);
            let work = move || {
                let mut mine = Vec::new();
                loop {
                    let b = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let Some((k, r)) = blocks.get(b) else {
                        return mine;
                    };
                    mine.push((b, casters[*k].cast(r.clone())));
                }
            };
            let mut done: Vec<(usize, (Vec<u8>, usize))> = std::thread::scope(|scope| {
                let handles: Vec<_> = (1..threads).map(|_| scope.spawn(work)).collect();
                let mut all = work();
                for h in handles {
                    all.extend(h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)));
                }
                all
            });
            done.sort_unstable_by_key(|(b, _)| *b);
            done.into_iter().map(|(_, c)| c).collect()
        }
    };
    // Column order, whatever the split.
    for ((k, _), (points, count)) in blocks.iter().zip(done) {
        let l = &mut lidars[*k];
        l.points.extend_from_slice(&points);
        l.count += count;
    }
    for ((l, r), pose) in lidars.iter_mut().zip(due).zip(poses) {
        if !r.is_empty() {
            l.segments.push((pose, l.count));
            l.next_column = r.end;
        }
    }
}

/// Everything the columns of one cast share; `cast` is called from several
/// threads at once, each on its own columns.
struct ColumnCaster<'a> {
    lidar: &'a Lidar,
    terrain: &'a TerrainRaycaster,
    /// Machines within range of the sensor ([`targets`]).
    targets: &'a [Target<'a>],
    world_from_sensor: Pose,
    t: f32,
    rng: &'a ChaCha8Rng,
    medium: &'a SweepMedium<'a>,
}

/// A collider other than the terrain and the ego that a sweep chunk may
/// hit, with its bounding sphere.
struct Target<'a> {
    collider: &'a Collider,
    centre: Vector,
    radius: f32,
}

/// The nearest hit within `max` of the ray from `origin` along `dir` (unit)
/// on `targets`: a bounding-sphere test first, then the collider's shape.
fn nearest_machine<'a>(
    targets: &[&'a Target<'a>],
    origin: Vector,
    dir: Vector,
    max: f32,
) -> Option<(&'a Target<'a>, RayIntersection)> {
    let ray = Ray::new(origin, dir);
    let mut best: Option<(&Target, RayIntersection)> = None;
    for &m in targets {
        let oc = m.centre - origin;
        let along = oc.dot(dir);
        let reach = best.as_ref().map_or(max, |b| b.1.time_of_impact);
        if along < -m.radius
            || along - m.radius > reach
            || oc.length_squared() - along * along > m.radius * m.radius
        {
            continue;
        }
        if let Some(hit) =
            m.collider
                .shape()
                .cast_ray_and_get_normal(m.collider.position(), &ray, reach, true)
        {
            best = Some((m, hit));
        }
    }
    best
}

/// Every enabled collider of `world` but `terrain` and the ego's that could
/// be within `range` of `origin`. Culling them per column
/// ([`column_targets`]) and testing the few left directly
/// ([`nearest_machine`]) replaced rapier's query pipeline, a tree walk for
/// every ray that took a fifth of the suite's time.
fn targets(
    world: &PhysicsWorld,
    terrain: ColliderHandle,
    ego: RigidBodyHandle,
    origin: Vector,
    range: f32,
) -> Vec<Target<'_>> {
    world
        .colliders
        .iter()
        .filter(|(h, c)| *h != terrain && c.is_enabled() && c.parent() != Some(ego))
        .filter_map(|(_, c)| {
            let aabb = c.compute_aabb();
            let (centre, radius) = (aabb.center(), aabb.half_extents().length());
            ((centre - origin).length() - radius <= range).then_some(Target {
                collider: c,
                centre,
                radius,
            })
        })
        .collect()
}

/// The targets a column can hit, into `out`: its rays lie in the plane
/// through `origin` with unit `normal`, on the side of `ahead`.
fn column_targets<'a>(
    targets: &'a [Target<'a>],
    origin: Vector,
    ahead: Vector,
    normal: Vector,
    out: &mut Vec<&'a Target<'a>>,
) {
    out.clear();
    out.extend(targets.iter().filter(|m| {
        let oc = m.centre - origin;
        oc.dot(normal).abs() <= m.radius && oc.dot(ahead) >= -m.radius
    }));
}

impl ColumnCaster<'_> {
    fn cast(&self, cols: std::ops::Range<u32>) -> (Vec<u8>, usize) {
        let spec = &self.lidar.spec;
        let mut out = Vec::with_capacity(cols.len() * spec.beams as usize * POINT_STRIDE);
        let mut count = 0;
        let origin = self.world_from_sensor.translation;
        let (rmin, rmax) = (spec.range_min_m as f32, spec.range_max_m as f32);
        let targets = self.targets;
        let mut near: Vec<&Target> = Vec::with_capacity(targets.len());
        let mut dirs = Vec::with_capacity(self.lidar.elevations.len());
        let mut world_dirs = Vec::with_capacity(self.lidar.elevations.len());
        let mut ground_hits = Vec::with_capacity(self.lidar.elevations.len());
        let rot = self.world_from_sensor.rotation;
        let up = rot * Vector::Z;
        let weather = self.medium.weather;
        let extinction = weather.extinction_profile();
        let murky = extinction.any() || !self.medium.plumes.is_empty();
        let o64 = [origin.x as f64, origin.y as f64, origin.z as f64];
        let ground = self.medium.terrain.height_at(o64[0], o64[1]);
        let sensor_height = o64[2] - ground;
        for col in cols {
            let mut rng = self.rng.clone();
            rng.set_word_pos(col as u128 * WORDS_PER_COLUMN);
            let mut noise = Gaussian::default();
            let az = std::f32::consts::TAU * col as f32 / spec.columns as f32;
            let (saz, caz) = az.sin_cos();
            // The column's rays lie in one plane through the sensor, on the
            // side of `ahead`: only machines whose bounding sphere reaches
            // that half plane can be hit.
            let (ahead, normal) = (
                rot * Vector::new(caz, saz, 0.0),
                rot * Vector::new(-saz, caz, 0.0),
            );
            column_targets(targets, origin, ahead, normal, &mut near);
            // The column's beams are one fan, in elevation order.
            dirs.clear();
            dirs.extend(
                self.lidar
                    .elevation_sin_cos
                    .iter()
                    .map(|&(sel, cel)| Vector::new(cel * caz, cel * saz, sel)),
            );
            // In the world: `cos(el) ahead + sin(el) up`, two products a
            // beam where turning each took a quaternion product.
            world_dirs.clear();
            world_dirs.extend(
                self.lidar
                    .elevation_sin_cos
                    .iter()
                    .map(|&(sel, cel)| (ahead * cel + up * sel).to_array()),
            );
            self.terrain
                .cast_fan(origin.to_array(), &world_dirs, rmax, &mut ground_hits);
            for (ring, ((&dir_sensor, &dir), &hit_ground)) in
                dirs.iter().zip(&world_dirs).zip(&ground_hits).enumerate()
            {
                let dir = Vector::from_array(dir);
                let machine = nearest_machine(&near, origin, dir, hit_ground.map_or(rmax, |g| g.t));
                let hard = match (hit_ground, machine) {
                    (_, Some((m, hit))) => Some((
                        hit.time_of_impact,
                        hit.normal,
                        machine_reflectivity(m.collider.user_data),
                    )),
                    (Some(g), None) => {
                        let r = match self.medium.terrain.surface[g.node] {
                            Surface::Road => ROAD_REFLECTIVITY,
                            Surface::Berm => BERM_REFLECTIVITY,
                            Surface::Rock => ROCK_REFLECTIVITY,
                        };
                        Some((g.t, Vector::from_array(g.normal), r))
                    }
                    (None, None) => None,
                };
                // Optical depth to a range along this ray: ambient weather
                // (dust thinning with height) plus the plumes it crosses.
                let depth = |r: f32| -> f32 {
                    if !murky {
                        return 0.0;
                    }
                    let z1 = sensor_height + dir.z as f64 * r as f64;
                    let mut tau = extinction.mean(sensor_height, z1) * r as f64;
                    let d64 = [dir.x as f64, dir.y as f64, dir.z as f64];
                    for p in self.medium.plumes {
                        if let Some((len, _)) = p.chord(o64, d64, r as f64) {
                            tau += p.extinction * len;
                        }
                    }
                    tau as f32
                };
                // The hard target's echo, if strong enough.
                let hard = hard.and_then(|(toi, normal, refl)| {
                    let cos = normal.dot(-dir).abs();
                    let atten = if murky {
                        (-2.0 * depth(toi)).exp()
                    } else {
                        1.0
                    };
                    let power = refl * cos * atten / (toi * toi);
                    (power >= DETECTION_THRESHOLD).then_some((toi, refl * cos * atten, power))
                });
                // The scattering medium's echo: a range drawn from where the
                // light is scattered (density alpha * exp(-2 alpha r)), a
                // speckle amplitude, and the overlap ramp near the window.
                let mut soft = None;
                if murky {
                    let reach = hard.map_or(rmax, |h| h.0).min(rmax);
                    let alpha = (depth(reach) / reach.max(1e-3)).max(1e-9);
                    let u: f32 = rng.random_range(f32::EPSILON..1.0);
                    let span = 1.0 - (-2.0 * alpha * reach).exp();
                    let r = -(1.0 - u * span).ln() / (2.0 * alpha);
                    let speckle = -rng.random_range(f32::EPSILON..1.0f32).ln();
                    if r >= rmin && r < reach {
                        let overlap = 1.0 - (-(r / OVERLAP_RANGE_M).powi(2)).exp();
                        let power =
                            BACKSCATTER_GAIN * alpha * speckle * overlap * (-2.0 * depth(r)).exp()
                                / (r * r);
                        if power >= DETECTION_THRESHOLD && hard.is_none_or(|h| power > h.2) {
                            soft = Some((r, (power * r * r).min(1.0)));
                        }
                    }
                }
                let (toi, intensity) = match (soft, hard) {
                    (Some(s), _) => s,
                    (None, Some((toi, i, _))) => (toi, i),
                    (None, None) => continue,
                };
                let sigma = 0.01 + 0.0003 * toi;
                let range = toi + sigma * noise.sample(&mut rng);
                if range < rmin || range > rmax {
                    continue;
                }
                let p = dir_sensor * range;
                let mut point = [0u8; POINT_STRIDE];
                for (k, v) in [p.x, p.y, p.z, intensity, self.t].into_iter().enumerate() {
                    point[4 * k..4 * k + 4].copy_from_slice(&v.to_le_bytes());
                }
                point[20..22].copy_from_slice(&(ring as u16).to_le_bytes());
                out.extend_from_slice(&point);
                count += 1;
            }
        }
        (out, count)
    }
}

/// The points of packed sweep data (see [`POINT_STRIDE`]):
/// `[x, y, z, intensity, t]` in the sensor frame, and the ring.
pub fn unpack(data: &[u8]) -> impl Iterator<Item = ([f32; 5], u16)> + '_ {
    data.chunks_exact(POINT_STRIDE).map(|c| {
        let f = |o: usize| f32::from_le_bytes([c[o], c[o + 1], c[o + 2], c[o + 3]]);
        (
            [f(0), f(4), f(8), f(12), f(16)],
            u16::from_le_bytes([c[20], c[21]]),
        )
    })
}

/// Standard normal samples from the episode's RNG, by Box-Muller: each
/// pair of uniform draws gives two independent samples, and both are
/// used (half the draws, logarithms and square roots of using one).
#[derive(Default)]
struct Gaussian {
    /// The second sample of the last pair, not yet used.
    spare: Option<f32>,
}

impl Gaussian {
    fn sample(&mut self, rng: &mut ChaCha8Rng) -> f32 {
        if let Some(z) = self.spare.take() {
            return z;
        }
        let u1: f32 = rng.random_range(f32::EPSILON..1.0);
        let u2: f32 = rng.random();
        let r = (-2.0 * u1.ln()).sqrt();
        let (sin, cos) = (std::f32::consts::TAU * u2).sin_cos();
        self.spare = Some(r * sin);
        r * cos
    }
}

/// The RNG of one sensor's sweep: derived from the episode seed, the sensor
/// index and the sweep number, so noise does not depend on casting order.
pub fn sweep_rng(seed: u64, sensor: usize, seq: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x11DA_5EED);
    rng.set_stream((sensor as u64) << 40 | seq);
    rng
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::weather::WeatherKind;

    /// A flat 400 m x 400 m world at z = 0.
    fn flat() -> Terrain {
        Terrain::flat(200)
    }

    fn spec(beams: u32, columns: u32, z: f64) -> LidarSpec {
        LidarSpec {
            id: "test".into(),
            mount_xyz: [0.0, 0.0, z],
            mount_rpy_deg: [0.0, 0.0, 0.0],
            beams,
            columns,
            vertical_fov_deg: 22.5,
            range_min_m: 0.8,
            range_max_m: 200.0,
            beam_altitudes_deg: Vec::new(),
        }
    }

    /// The per-column cull and the direct casts find the same first hit as
    /// rapier's query pipeline, on tilted sensors among turned boxes,
    /// balls and cylinders.
    #[test]
    fn machine_hits_agree_with_the_query_pipeline() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut world = PhysicsWorld::new();
        for k in 0..40 {
            let p = Vector::new(
                rng.random_range(-80.0..80.0),
                rng.random_range(-80.0..80.0),
                rng.random_range(-3.0..6.0),
            );
            let rot = Rotation::from_euler(
                rapier3d::glamx::EulerRot::ZYX,
                rng.random_range(-3.0..3.0),
                rng.random_range(-0.3..0.3),
                rng.random_range(-0.3..0.3),
            );
            let b = world.insert_body(RigidBodyBuilder::fixed().pose(Pose::from_parts(p, rot)));
            let shape = match k % 3 {
                0 => ColliderBuilder::cuboid(6.0, 3.5, 3.0),
                1 => ColliderBuilder::ball(1.5),
                _ => ColliderBuilder::cylinder(2.0, 0.6),
            };
            world.insert_collider(shape, Some(b));
        }
        world.step();
        let query = world.query_pipeline();
        let mut hits = 0;
        for _ in 0..200 {
            let origin = Vector::new(
                rng.random_range(-60.0..60.0),
                rng.random_range(-60.0..60.0),
                rng.random_range(0.0..4.0),
            );
            let rot = Rotation::from_euler(
                rapier3d::glamx::EulerRot::ZYX,
                rng.random_range(-3.2..3.2),
                rng.random_range(-0.2..0.2),
                rng.random_range(-0.2..0.2),
            );
            let all = targets(
                &world,
                ColliderHandle::invalid(),
                RigidBodyHandle::invalid(),
                origin,
                200.0,
            );
            let mut near = Vec::new();
            for _ in 0..100 {
                let (saz, caz) = rng.random_range(0.0..std::f32::consts::TAU).sin_cos();
                let (sel, cel) = rng.random_range(-0.3..0.3f32).sin_cos();
                let dir = rot * Vector::new(cel * caz, cel * saz, sel);
                let (ahead, normal) = (
                    rot * Vector::new(caz, saz, 0.0),
                    rot * Vector::new(-saz, caz, 0.0),
                );
                column_targets(&all, origin, ahead, normal, &mut near);
                let ours = nearest_machine(&near, origin, dir, 200.0);
                let theirs = query.cast_ray_and_get_normal(&Ray::new(origin, dir), 200.0, true);
                match (ours, theirs) {
                    (None, None) => {}
                    (Some((_, a)), Some((_, b))) => {
                        hits += 1;
                        assert!(
                            (a.time_of_impact - b.time_of_impact).abs() < 1e-3,
                            "{} vs {}",
                            a.time_of_impact,
                            b.time_of_impact
                        );
                        assert!(a.normal.dot(b.normal) > 0.999 || a.time_of_impact == 0.0);
                    }
                    (a, b) => panic!("hit disagreement: {:?} vs {:?}", a.map(|x| x.1), b),
                }
            }
        }
        assert!(hits > 1000, "only {hits} of 20000 rays hit a machine");
    }

    fn points(data: &[u8]) -> Vec<([f32; 5], u16)> {
        unpack(data).collect()
    }

    /// Two tiny colliders far away, so the casts take the generic pipeline
    /// for machines (a scene has it once it holds more than the terrain and
    /// the ego), then a step to build the query structures.
    fn with_machines(world: &mut PhysicsWorld) {
        for x in [150.0, -150.0] {
            let b = world
                .insert_body(RigidBodyBuilder::fixed().translation(Vector::new(x, 150.0, -50.0)));
            world.insert_collider(ColliderBuilder::ball(0.1), Some(b));
        }
        world.step();
    }

    /// One full sweep from `world_from_ego`, in `chunks` rolling steps with
    /// the ego moved by `step` metres along x between them.
    #[allow(clippy::too_many_arguments)]
    fn sweep(
        world: &PhysicsWorld,
        terrain: &Terrain,
        lidar: &mut Lidar,
        weather: &WeatherSpec,
        threads: usize,
        chunks: u32,
        step: f32,
        seed: u64,
    ) -> Vec<([f32; 5], u16)> {
        let caster = TerrainRaycaster::new(terrain);
        let rng = sweep_rng(seed, 0, lidar.seq);
        let medium = SweepMedium {
            weather,
            plumes: &[],
            terrain,
            threads,
        };
        for k in 0..chunks {
            let pose = Pose::from_translation(Vector::new(step * k as f32, 0.0, 0.0));
            let f = (k + 1) as f32 / chunks as f32;
            lidar.cast_until(
                world,
                &caster,
                ColliderHandle::invalid(),
                RigidBodyHandle::invalid(),
                &pose,
                f,
                f * 0.1,
                &rng,
                &medium,
            );
        }
        points(&lidar.finish_sweep().0)
    }

    #[test]
    fn over_a_flat_plane_each_beam_returns_the_range_of_its_elevation() {
        flat_plane_ranges(spec(32, 128, 10.0));
    }

    /// The same with a beam table (denser towards the horizon, as many
    /// sensors' are): each ring keeps its own elevation, in either order.
    #[test]
    fn a_beam_table_places_each_ring_at_its_elevation() {
        let table: Vec<f64> = (0..32)
            .map(|b| {
                let x = 1.0 - 2.0 * b as f64 / 31.0;
                15.0 * x * x * x + 1.5 * x
            })
            .collect();
        for table in [table.clone(), table.into_iter().rev().collect()] {
            let s = LidarSpec {
                beam_altitudes_deg: table.clone(),
                ..spec(32, 128, 10.0)
            };
            let lidar = Lidar::new(s.clone());
            for (e, a) in lidar.elevations.iter().zip(&table) {
                assert!((e.to_degrees() as f64 - a).abs() < 1e-4);
            }
            flat_plane_ranges(s);
        }
    }

    /// Over a flat plane 10 m below, every point's range is that of its
    /// ring's elevation, and a ring is seen all round or not at all.
    fn flat_plane_ranges(spec: LidarSpec) {
        let terrain = flat();
        let world = PhysicsWorld::new();
        let mut lidar = Lidar::new(spec);
        let elevations = lidar.elevations.clone();
        let pts = sweep(
            &world,
            &terrain,
            &mut lidar,
            &WeatherSpec::default(),
            1,
            1,
            0.0,
            1,
        );
        let mut per_ring = vec![0usize; 32];
        for (p, ring) in &pts {
            let el = elevations[*ring as usize];
            assert!(el < 0.0, "ring {ring} looks up and hit nothing");
            let expected = 10.0 / (-el).sin();
            let range = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
            let sigma = 0.01 + 0.0003 * expected;
            assert!(
                (range - expected).abs() < 6.0 * sigma,
                "ring {ring}: {range} vs {expected}"
            );
            per_ring[*ring as usize] += 1;
        }
        // Every column of a ring that is seen is seen: full circles.
        assert!(per_ring.iter().all(|&n| n == 0 || n == 128), "{per_ring:?}");
        // Grazing rings fade out: a Lambertian return from rock (0.3) at
        // range r hits the ground at sin(e) = h / r, so it needs
        // 0.3 h / r^3 >= 0.1 / 200^2: r <= 106.3 m from 10 m up.
        let limit = (0.3f32 * 10.0 * 200.0 * 200.0 / 0.1).cbrt();
        let farthest = pts
            .iter()
            .map(|(p, _)| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt())
            .fold(0.0f32, f32::max);
        assert!(
            farthest > 80.0 && farthest < limit + 0.2,
            "{farthest} vs {limit}"
        );
    }

    #[test]
    fn lidars_cast_together_return_what_each_returns_alone() {
        let terrain = flat();
        let caster = TerrainRaycaster::new(&terrain);
        let world = PhysicsWorld::new();
        let dust = WeatherSpec {
            kind: WeatherKind::Dust,
            intensity: 0.6,
        };
        let medium = |threads| SweepMedium {
            weather: &dust,
            plumes: &[],
            terrain: &terrain,
            threads,
        };
        // Different heights, beams and columns, so that their blocks differ.
        let specs = [spec(16, 200, 6.0), spec(8, 90, 3.0), spec(32, 45, 9.0)];
        let rngs: Vec<_> = (0..3).map(|k| sweep_rng(9, k, 0)).collect();
        let steps = |cast: &mut dyn FnMut(&Pose, f32)| {
            for k in 0..7u32 {
                let pose = Pose::from_translation(Vector::new(0.3 * k as f32, 0.0, 0.0));
                let f = (k + 1) as f32 / 7.0;
                cast(&pose, f);
            }
        };
        let mut together: Vec<Lidar> = specs.iter().cloned().map(Lidar::new).collect();
        steps(&mut |pose, f| {
            cast_all_until(
                &mut together,
                &world,
                &caster,
                ColliderHandle::invalid(),
                RigidBodyHandle::invalid(),
                pose,
                f,
                f * 0.1,
                &rngs,
                &medium(2),
            )
        });
        for (k, spec) in specs.iter().enumerate() {
            let mut alone = Lidar::new(spec.clone());
            steps(&mut |pose, f| {
                alone.cast_until(
                    &world,
                    &caster,
                    ColliderHandle::invalid(),
                    RigidBodyHandle::invalid(),
                    pose,
                    f,
                    f * 0.1,
                    &rngs[k],
                    &medium(1),
                )
            });
            let mine = points(&together[k].finish_sweep().0);
            assert!(!mine.is_empty(), "LiDAR {k}");
            assert_eq!(mine, points(&alone.finish_sweep().0), "LiDAR {k}");
        }
    }

    /// The range noise is standard normal: mean 0, variance 1, a normal
    /// tail, and the two samples of a pair uncorrelated.
    #[test]
    fn the_range_noise_is_standard_normal_and_its_pairs_uncorrelated() {
        let mut rng = sweep_rng(3, 0, 0);
        let mut g = Gaussian::default();
        let n = 200_000;
        let z: Vec<f64> = (0..n).map(|_| g.sample(&mut rng) as f64).collect();
        let mean = z.iter().sum::<f64>() / n as f64;
        let var = z.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64;
        let pairs = z.chunks_exact(2).map(|p| p[0] * p[1]).sum::<f64>() / (n / 2) as f64;
        // P(|z| > 2) = 0.0455 for a normal.
        let tail = z.iter().filter(|v| v.abs() > 2.0).count() as f64 / n as f64;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.02, "variance {var}");
        assert!(pairs.abs() < 0.01, "pair correlation {pairs}");
        assert!((tail - 0.0455).abs() < 0.003, "tail {tail}");
    }

    #[test]
    fn the_points_do_not_depend_on_the_thread_count() {
        let terrain = flat();
        let world = PhysicsWorld::new();
        let dust = WeatherSpec {
            kind: WeatherKind::Dust,
            intensity: 0.6,
        };
        let run = |threads| {
            let mut lidar = Lidar::new(spec(16, 200, 6.0));
            sweep(&world, &terrain, &mut lidar, &dust, threads, 7, 0.3, 9)
        };
        let one = run(1);
        assert!(!one.is_empty());
        assert_eq!(one, run(2));
        assert_eq!(one, run(3));
    }

    #[test]
    fn more_dust_gives_fewer_far_returns_and_more_near_ones() {
        let terrain = flat();
        let world = PhysicsWorld::new();
        let mut far = Vec::new();
        let mut near = Vec::new();
        for (kind, intensity) in [
            (WeatherKind::Clear, 0.0),
            (WeatherKind::Dust, 0.3),
            (WeatherKind::Dust, 0.6),
            (WeatherKind::Dust, 1.0),
        ] {
            let w = WeatherSpec { kind, intensity };
            let mut lidar = Lidar::new(spec(64, 512, 6.0));
            let pts = sweep(&world, &terrain, &mut lidar, &w, 2, 1, 0.0, 3);
            let range = |p: &[f32; 5]| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
            far.push(pts.iter().filter(|(p, _)| range(p) > 40.0).count());
            near.push(pts.iter().filter(|(p, _)| range(p) < 10.0).count());
        }
        assert!(far.windows(2).all(|w| w[1] < w[0]), "far returns {far:?}");
        assert!(
            near.windows(2).all(|w| w[1] > w[0]),
            "near returns {near:?}"
        );
        assert_eq!(near[0], 0, "clear air has no near returns from a 6 m mount");
        // The same seed gives the same cloud.
        let w = WeatherSpec {
            kind: WeatherKind::Dust,
            intensity: 0.6,
        };
        let again = |seed| {
            let mut lidar = Lidar::new(spec(64, 512, 6.0));
            sweep(&world, &terrain, &mut lidar, &w, 2, 1, 0.0, seed)
        };
        assert_eq!(again(3), again(3));
        assert_ne!(again(3), again(4));
    }

    #[test]
    fn a_box_returns_points_on_its_faces_only() {
        let terrain = flat();
        let mut world = PhysicsWorld::new();
        // A 4 m cube, centre 20 m ahead at 2 m up, turned 30 degrees.
        let pose = Pose::from_parts(
            Vector::new(20.0, 3.0, 2.0),
            Rotation::from_rotation_z(30f32.to_radians()),
        );
        let body = world.insert_body(RigidBodyBuilder::fixed().pose(pose));
        world.insert_collider(
            ColliderBuilder::cuboid(2.0, 2.0, 2.0).user_data(3),
            Some(body),
        );
        with_machines(&mut world);
        let mut lidar = Lidar::new(spec(64, 1024, 4.0));
        let pts = sweep(
            &world,
            &terrain,
            &mut lidar,
            &WeatherSpec::default(),
            2,
            1,
            0.0,
            5,
        );
        let sensor = Pose::from_translation(Vector::new(0.0, 0.0, 4.0));
        let mut on_box = 0;
        for (p, _) in &pts {
            let w = sensor * Vector::new(p[0], p[1], p[2]);
            let local = pose.inverse() * w;
            let m = local.x.abs().max(local.y.abs()).max(local.z.abs());
            if w.z.abs() < 0.06 && m > 1.94 {
                // The ground, around the box.
            } else if m < 2.2 {
                // Inside the box's neighbourhood: on a face, within noise.
                assert!((m - 2.0).abs() < 0.06, "point inside the box: {local:?}");
                on_box += 1;
            } else {
                panic!("stray point {w:?}: neither ground nor box");
            }
        }
        assert!(on_box > 100, "{on_box} points on the box");
    }

    #[test]
    fn the_rolling_sweep_of_a_moving_truck_shows_the_analytic_skew() {
        // A wall 60 m ahead across the road; the truck drives at 20 m/s, so
        // by the end of the 0.1 s sweep it is 2 m closer. Each column is cast
        // from where the truck is at its chunk's time.
        let terrain = flat();
        let mut world = PhysicsWorld::new();
        let body =
            world.insert_body(RigidBodyBuilder::fixed().translation(Vector::new(60.5, 0.0, 10.0)));
        world.insert_collider(ColliderBuilder::cuboid(0.5, 80.0, 10.0), Some(body));
        with_machines(&mut world);
        let chunks = 10;
        let v = 20.0f32;
        let step = v * 0.1 / chunks as f32;
        let mut lidar = Lidar::new(spec(16, 360, 3.0));
        let pts = sweep(
            &world,
            &terrain,
            &mut lidar,
            &WeatherSpec::default(),
            2,
            chunks,
            step,
            2,
        );
        let mut wall = 0;
        let mut times = std::collections::BTreeSet::new();
        for (p, _) in &pts {
            if p[0] > 50.0 {
                // Sensor-frame x of the wall's face = 60 - distance driven
                // by the chunk's time t (stamped on the point).
                let t = p[4];
                let k = (t / 0.01).round() - 1.0;
                let expected = 60.0 - step * k;
                let sigma = 0.01 + 0.0003 * 60.0;
                assert!((p[0] - expected).abs() < 6.0 * sigma, "x {} at t {t}", p[0]);
                times.insert((t * 1000.0).round() as i64);
                wall += 1;
            }
        }
        assert!(
            wall > 50 && times.len() >= 2,
            "{wall} wall points over {times:?} ms"
        );
    }
}
