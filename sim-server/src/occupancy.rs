//! Occupancy ground truth with unknown space: a semantic voxel grid around
//! the ego (SurroundOcc-like defaults: 0.5 m voxels, 100 m x 100 m, 20 m
//! of height), labelled from the simulator's exact geometry (terrain and
//! its surface map, every agent's box, the ego), with a visibility mask
//! from the LiDAR rays of the frame: a voxel no ray crossed or ended in was
//! not seen, so an unknown-aware label says "unknown" there, as Occ3D's
//! LiDAR mask does. The mask is traced with each point's own sensor pose
//! (the rolling sweep), from the sensor to the return.
//!
//! The grid is gravity-aligned and turned with the ego's heading (yaw
//! only), centred on the ego horizontally, from `z_below_m` under the ego's
//! pose origin to `z_above_m` over it: a pitched ego on a ramp does not
//! tilt the grid.

use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};

use crate::traffic::{MachineKind, Traffic};
use crate::world::Surface;

/// A voxel's semantic class (the `label` byte).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Class {
    /// Nothing there.
    Free = 0,
    /// Natural ground.
    Terrain = 1,
    /// The haul road's running surface and shoulders.
    Road = 2,
    /// A berm (windrow).
    Berm = 3,
    /// A stockpile or a highwall: rock steeper than 35 degrees.
    Highwall = 4,
    /// A haul truck.
    HaulTruck = 5,
    /// An excavator or face shovel.
    Excavator = 6,
    /// A wheel loader.
    Loader = 7,
    /// A light vehicle.
    LightVehicle = 8,
    /// A static obstacle: a boulder, a broken-down truck, fallen material.
    StaticObstacle = 9,
    /// The ego truck itself.
    Ego = 10,
}

impl Class {
    /// Every class, in label order.
    pub const ALL: [Class; 11] = [
        Class::Free,
        Class::Terrain,
        Class::Road,
        Class::Berm,
        Class::Highwall,
        Class::HaulTruck,
        Class::Excavator,
        Class::Loader,
        Class::LightVehicle,
        Class::StaticObstacle,
        Class::Ego,
    ];

    /// The class's name in files and reports.
    pub fn name(self) -> &'static str {
        match self {
            Class::Free => "free",
            Class::Terrain => "terrain",
            Class::Road => "haul-road",
            Class::Berm => "berm",
            Class::Highwall => "stockpile-highwall",
            Class::HaulTruck => "haul-truck",
            Class::Excavator => "excavator",
            Class::Loader => "loader",
            Class::LightVehicle => "light-vehicle",
            Class::StaticObstacle => "static-obstacle",
            Class::Ego => "ego",
        }
    }
}

/// The label an unknown-aware consumer gives an unseen voxel.
pub const UNKNOWN: u8 = 255;
/// `visibility` bit: a LiDAR ray crossed or ended in the voxel.
pub const SEEN_BY_LIDAR: u8 = 1;
/// `visibility` bit: a camera sees the voxel (it lies on a pixel's ray up
/// to the first occupied voxel).
pub const SEEN_BY_CAMERA: u8 = 2;

/// The `[occupancy]` table of a scenario.
#[derive(Clone, Copy, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct OccupancySpec {
    /// Compute and publish the grid (on keyframes).
    pub enabled: bool,
    /// Voxel edge (m).
    pub voxel_m: f64,
    /// Side of the square footprint, centred on the ego (m).
    pub extent_m: f64,
    /// Depth below the ego's pose origin (m).
    pub z_below_m: f64,
    /// Height above it (m).
    pub z_above_m: f64,
}

impl Default for OccupancySpec {
    fn default() -> Self {
        OccupancySpec {
            enabled: false,
            voxel_m: 0.5,
            extent_m: 100.0,
            z_below_m: 6.0,
            z_above_m: 14.0,
        }
    }
}

impl OccupancySpec {
    /// Voxels along x (forward), y (left) and z (up).
    pub fn dims(&self) -> (usize, usize, usize) {
        let n = (self.extent_m / self.voxel_m).round() as usize;
        let nz = ((self.z_below_m + self.z_above_m) / self.voxel_m).round() as usize;
        (n, n, nz)
    }

    /// Checks the sizes; `Err` names the field.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        if !(self.voxel_m.is_finite() && (0.05..=5.0).contains(&self.voxel_m)) {
            return Err(("occupancy.voxel_m", "must be between 0.05 and 5".into()));
        }
        if !(self.extent_m.is_finite() && self.extent_m >= self.voxel_m && self.extent_m <= 400.0) {
            return Err((
                "occupancy.extent_m",
                "must be between voxel_m and 400".into(),
            ));
        }
        for (f, v) in [
            ("occupancy.z_below_m", self.z_below_m),
            ("occupancy.z_above_m", self.z_above_m),
        ] {
            if !(v.is_finite() && (0.0..=100.0).contains(&v)) {
                return Err((f, "must be between 0 and 100".into()));
            }
        }
        let (nx, ny, nz) = self.dims();
        if nz == 0 || nx * ny * nz > 64_000_000 {
            return Err((
                "occupancy",
                format!("{nx} x {ny} x {nz} voxels: at most 64 million, at least one layer"),
            ));
        }
        Ok(())
    }
}

/// A ray of a LiDAR return in the world frame: from the sensor at the
/// column's time to the return.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WorldRay {
    /// Sensor origin (m).
    pub from: [f64; 3],
    /// The return (m).
    pub to: [f64; 3],
}

/// A labelled grid with its visibility mask.
#[derive(Clone, Debug, PartialEq)]
pub struct OccupancyGrid {
    /// Voxel edge (m).
    pub voxel_m: f64,
    /// Voxels along x, y, z.
    pub dims: (usize, usize, usize),
    /// World position of the grid's lower corner (m).
    pub origin: [f64; 3],
    /// Grid heading in the world (rad).
    pub yaw: f64,
    /// `Class` per voxel, x fastest, then y, then z.
    pub label: Vec<u8>,
    /// `SEEN_BY_*` bits per voxel.
    pub visibility: Vec<u8>,
}

/// A box in the world: centre, rotation, half extents.
#[derive(Clone, Copy, Debug)]
pub struct WorldBox {
    /// Centre and rotation.
    pub pose: Pose,
    /// Half extents (m).
    pub half: [f64; 3],
    /// What it is.
    pub class: Class,
}

/// Slope above which rock counts as a highwall or stockpile face.
const HIGHWALL_SLOPE: f64 = 0.7; // tan 35 degrees

impl OccupancyGrid {
    /// An empty (all free, unseen) grid around `ego` (pose origin, heading).
    pub fn around(spec: &OccupancySpec, ego: [f64; 3], yaw: f64) -> OccupancyGrid {
        let dims = spec.dims();
        let half = spec.extent_m / 2.0;
        let (c, s) = (yaw.cos(), yaw.sin());
        // The corner at (-half, -half) in the heading-aligned frame.
        let origin = [
            ego[0] + c * -half - s * -half,
            ego[1] + s * -half + c * -half,
            ego[2] - spec.z_below_m,
        ];
        let n = dims.0 * dims.1 * dims.2;
        OccupancyGrid {
            voxel_m: spec.voxel_m,
            dims,
            origin,
            yaw,
            label: vec![Class::Free as u8; n],
            visibility: vec![0; n],
        }
    }

    /// Index of voxel `(ix, iy, iz)`.
    pub fn index(&self, ix: usize, iy: usize, iz: usize) -> usize {
        (iz * self.dims.1 + iy) * self.dims.0 + ix
    }

    /// Grid coordinates (in voxels, continuous) of a world point.
    pub fn to_grid(&self, p: [f64; 3]) -> [f64; 3] {
        let (dx, dy) = (p[0] - self.origin[0], p[1] - self.origin[1]);
        let (c, s) = (self.yaw.cos(), self.yaw.sin());
        [
            (c * dx + s * dy) / self.voxel_m,
            (-s * dx + c * dy) / self.voxel_m,
            (p[2] - self.origin[2]) / self.voxel_m,
        ]
    }

    /// World position of a voxel's centre.
    pub fn centre(&self, ix: usize, iy: usize, iz: usize) -> [f64; 3] {
        let (u, v) = (
            (ix as f64 + 0.5) * self.voxel_m,
            (iy as f64 + 0.5) * self.voxel_m,
        );
        let (c, s) = (self.yaw.cos(), self.yaw.sin());
        [
            self.origin[0] + c * u - s * v,
            self.origin[1] + s * u + c * v,
            self.origin[2] + (iz as f64 + 0.5) * self.voxel_m,
        ]
    }

    /// Labels every voxel whose centre is under the terrain with the
    /// terrain's surface class there.
    pub fn fill_terrain(&mut self, terrain: &crate::world::Terrain) {
        let (nx, ny, nz) = self.dims;
        for iy in 0..ny {
            for ix in 0..nx {
                let [x, y, _] = self.centre(ix, iy, 0);
                let h = terrain.height_at(x, y);
                let class = match terrain.surface_at(x, y) {
                    Surface::Road => Class::Road,
                    Surface::Berm => Class::Berm,
                    Surface::Rock => {
                        let e = terrain.res;
                        let gx =
                            (terrain.height_at(x + e, y) - terrain.height_at(x - e, y)) / (2.0 * e);
                        let gy =
                            (terrain.height_at(x, y + e) - terrain.height_at(x, y - e)) / (2.0 * e);
                        if gx.hypot(gy) > HIGHWALL_SLOPE {
                            Class::Highwall
                        } else {
                            Class::Terrain
                        }
                    }
                } as u8;
                // Layers whose centre is below the ground.
                let top = ((h - self.origin[2]) / self.voxel_m - 0.5).ceil();
                let top = top.clamp(0.0, nz as f64) as usize;
                for iz in 0..top {
                    let i = self.index(ix, iy, iz);
                    self.label[i] = class;
                }
            }
        }
    }

    /// Labels every voxel whose centre is inside `b`.
    pub fn fill_box(&mut self, b: &WorldBox) {
        let (nx, ny, nz) = self.dims;
        let t = b.pose.translation;
        let centre = [t.x as f64, t.y as f64, t.z as f64];
        let axes = [Vector::X, Vector::Y, Vector::Z].map(|a| {
            let w = b.pose.rotation * a;
            [w.x as f64, w.y as f64, w.z as f64]
        });
        // The box's bounding box in grid coordinates.
        let mut lo = [f64::MAX; 3];
        let mut hi = [f64::MIN; 3];
        for sx in [-1.0, 1.0] {
            for sy in [-1.0, 1.0] {
                for sz in [-1.0, 1.0] {
                    let p: [f64; 3] = std::array::from_fn(|k| {
                        centre[k]
                            + sx * b.half[0] * axes[0][k]
                            + sy * b.half[1] * axes[1][k]
                            + sz * b.half[2] * axes[2][k]
                    });
                    let g = self.to_grid(p);
                    for k in 0..3 {
                        lo[k] = lo[k].min(g[k]);
                        hi[k] = hi[k].max(g[k]);
                    }
                }
            }
        }
        let range = |k: usize, n: usize| {
            let a = (lo[k] - 0.5).ceil().max(0.0) as usize;
            let z = ((hi[k] - 0.5).floor() + 1.0).clamp(0.0, n as f64) as usize;
            a..z.max(a)
        };
        for iz in range(2, nz) {
            for iy in range(1, ny) {
                for ix in range(0, nx) {
                    let p = self.centre(ix, iy, iz);
                    let d = [p[0] - centre[0], p[1] - centre[1], p[2] - centre[2]];
                    let inside = (0..3).all(|a| {
                        let along = d[0] * axes[a][0] + d[1] * axes[a][1] + d[2] * axes[a][2];
                        along.abs() <= b.half[a]
                    });
                    if inside {
                        let i = self.index(ix, iy, iz);
                        self.label[i] = b.class as u8;
                    }
                }
            }
        }
    }

    /// Marks every voxel `ray` crosses as seen (3-D DDA, Amanatides and
    /// Woo), the part of it inside the grid.
    pub fn trace(&mut self, ray: &WorldRay, bit: u8) {
        let (a, b) = (self.to_grid(ray.from), self.to_grid(ray.to));
        let vis = &mut self.visibility;
        dda(a, b, self.dims, |i| {
            vis[i] |= bit;
            true
        });
    }

    /// Marks the voxels a camera ray sees: from `ray.from` towards
    /// `ray.to`, up to and including the first occupied voxel (the ego's
    /// own box does not block its cameras).
    pub fn trace_to_first_hit(&mut self, ray: &WorldRay, bit: u8) {
        let (a, b) = (self.to_grid(ray.from), self.to_grid(ray.to));
        let (labels, vis) = (&self.label, &mut self.visibility);
        dda(a, b, self.dims, |i| {
            vis[i] |= bit;
            labels[i] == Class::Free as u8 || labels[i] == Class::Ego as u8
        });
    }

    /// Traces `rays` on up to `threads` threads, each into its own mask,
    /// OR-ed together (the result does not depend on the split).
    pub fn trace_all(&mut self, rays: &[WorldRay], bit: u8, threads: usize) {
        self.trace_parallel(rays, bit, threads, false);
    }

    /// Traces `rays` (to their ends, or with `to_first_hit` up to the first
    /// occupied voxel) on up to `threads` threads, each into its own mask,
    /// then ORs the masks into the grid's.
    fn trace_parallel(&mut self, rays: &[WorldRay], bit: u8, threads: usize, to_first_hit: bool) {
        let threads = threads.clamp(1, 16).min(rays.len() / 20_000 + 1);
        if threads <= 1 {
            for r in rays {
                if to_first_hit {
                    self.trace_to_first_hit(r, bit);
                } else {
                    self.trace(r, bit);
                }
            }
            return;
        }
        let per = rays.len().div_ceil(threads);
        let grid = &*self;
        let masks: Vec<Vec<u8>> = std::thread::scope(|scope| {
            let handles: Vec<_> = rays
                .chunks(per)
                .map(|chunk| {
                    scope.spawn(move || {
                        let mut vis = vec![0u8; grid.visibility.len()];
                        for r in chunk {
                            let (a, b) = (grid.to_grid(r.from), grid.to_grid(r.to));
                            dda(a, b, grid.dims, |i| {
                                vis[i] |= bit;
                                let l = grid.label[i];
                                !to_first_hit || l == Class::Free as u8 || l == Class::Ego as u8
                            });
                        }
                        vis
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)))
                .collect()
        });
        for m in masks {
            for (v, w) in self.visibility.iter_mut().zip(m) {
                *v |= w;
            }
        }
    }

    /// The unknown-aware label of voxel `i`: its class where it was seen,
    /// `UNKNOWN` where no sensor reached it.
    pub fn known_label(&self, i: usize) -> u8 {
        if self.visibility[i] == 0 {
            UNKNOWN
        } else {
            self.label[i]
        }
    }

    /// Voxels of each class (index = class), and unseen ones last.
    pub fn class_counts(&self) -> [u64; 12] {
        let mut c = [0u64; 12];
        for i in 0..self.label.len() {
            match self.known_label(i) {
                UNKNOWN => c[11] += 1,
                l => c[(l as usize).min(10)] += 1,
            }
        }
        c
    }
}

/// Walks the voxels of a grid of `dims` that the segment from `a` to `b`
/// (grid coordinates, in voxels) crosses, in order, calling `visit` with
/// each index until it returns `false` (3-D DDA, Amanatides and Woo).
#[inline(always)]
fn dda(
    a: [f64; 3],
    b: [f64; 3],
    dims: (usize, usize, usize),
    mut visit: impl FnMut(usize) -> bool,
) {
    let d = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
    let n = [dims.0 as f64, dims.1 as f64, dims.2 as f64];
    // Clip the segment to the grid box (slabs).
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for k in 0..3 {
        if d[k].abs() < 1e-12 {
            if a[k] < 0.0 || a[k] >= n[k] {
                return;
            }
        } else {
            let (mut ta, mut tb) = ((0.0 - a[k]) / d[k], (n[k] - a[k]) / d[k]);
            if ta > tb {
                std::mem::swap(&mut ta, &mut tb);
            }
            t0 = t0.max(ta);
            t1 = t1.min(tb);
        }
    }
    if t0 > t1 {
        return;
    }
    let start: [f64; 3] = std::array::from_fn(|k| a[k] + d[k] * t0);
    let mut cell: [i64; 3] =
        std::array::from_fn(|k| (start[k].floor() as i64).clamp(0, n[k] as i64 - 1));
    let step: [i64; 3] = std::array::from_fn(|k| if d[k] > 0.0 { 1 } else { -1 });
    let len = t1 - t0;
    // Parameter (in units of the segment) to the next boundary along each
    // axis, and between boundaries.
    let mut next = [f64::INFINITY; 3];
    let mut delta = [f64::INFINITY; 3];
    for k in 0..3 {
        if d[k].abs() > 1e-12 {
            let boundary = if d[k] > 0.0 {
                cell[k] as f64 + 1.0
            } else {
                cell[k] as f64
            };
            next[k] = (boundary - start[k]) / d[k];
            delta[k] = 1.0 / d[k].abs();
        }
    }
    loop {
        let i = (cell[2] as usize * dims.1 + cell[1] as usize) * dims.0 + cell[0] as usize;
        if !visit(i) {
            break;
        }
        let k = if next[0] < next[1] {
            if next[0] < next[2] { 0 } else { 2 }
        } else if next[1] < next[2] {
            1
        } else {
            2
        };
        if next[k] > len {
            break;
        }
        cell[k] += step[k];
        if cell[k] < 0 || cell[k] >= n[k] as i64 {
            break;
        }
        next[k] += delta[k];
    }
}

/// Pixel stride of the camera visibility rays: at 1920 x 1080 and 90
/// degrees, one ray every 8 pixels is 0.0065 rad, 0.3 m at 50 m, finer
/// than a voxel at the grid's edge.
pub const CAMERA_RAY_STRIDE_PX: u32 = 8;

/// The class of an agent kind.
pub fn class_of(kind: MachineKind) -> Class {
    match kind {
        MachineKind::HaulTruck => Class::HaulTruck,
        MachineKind::LightVehicle => Class::LightVehicle,
        MachineKind::Excavator => Class::Excavator,
        MachineKind::WheelLoader => Class::Loader,
        MachineKind::Boulder
        | MachineKind::BrokenDownTruck
        | MachineKind::Cone
        | MachineKind::FallenMaterial => Class::StaticObstacle,
    }
}

/// The ground-truth grid of the simulation now, with the visibility of
/// the LiDAR `rays` and of the cameras.
pub fn compute(sim: &crate::Simulation, spec: &OccupancySpec, rays: &[WorldRay]) -> OccupancyGrid {
    let mut g = labels(sim, spec);
    g.trace_all(rays, SEEN_BY_LIDAR, sim.lidar_threads);
    trace_cameras(&mut g, sim, spec);
    g
}

/// The grid labelled from geometry, nothing seen yet.
pub fn labels(sim: &crate::Simulation, spec: &OccupancySpec) -> OccupancyGrid {
    let ego = sim.ego_pose();
    let fwd = ego.rotation * Vector::X;
    let yaw = (fwd.y as f64).atan2(fwd.x as f64);
    let t = ego.translation;
    let mut g = OccupancyGrid::around(spec, [t.x as f64, t.y as f64, t.z as f64], yaw);
    g.fill_terrain(&sim.world.terrain);
    // The machines' parts, as the LiDAR sees them (the space under a
    // truck's body is free).
    for a in sim.traffic.agents.iter().filter(|a| Traffic::is_on_road(a)) {
        for p in crate::traffic::machine_parts(a.kind, a.loaded) {
            g.fill_box(&WorldBox {
                pose: p.pose_on(a.pose),
                half: p.half.map(|v| v as f64),
                class: class_of(a.kind),
            });
        }
    }
    if let Some(c) = sim.physics.colliders.get(sim.truck.collider)
        && let Some(cuboid) = c.shape().as_cuboid()
    {
        let h = cuboid.half_extents;
        g.fill_box(&WorldBox {
            pose: *c.position(),
            half: [h.x as f64, h.y as f64, h.z as f64],
            class: Class::Ego,
        });
    }
    g
}

/// Marks what the simulation's cameras see: one ray every
/// `CAMERA_RAY_STRIDE_PX` pixels, up to the first occupied voxel, on the
/// LiDAR threads (each with its own mask, OR-ed: the result does not depend
/// on the split).
pub fn trace_cameras(g: &mut OccupancyGrid, sim: &crate::Simulation, spec: &OccupancySpec) {
    let ego = sim.ego_pose();
    let reach = spec.extent_m * 1.5 + spec.z_below_m + spec.z_above_m;
    let stride = CAMERA_RAY_STRIDE_PX as usize;
    let mut rays = Vec::new();
    for cam in &sim.cameras {
        let w = ego * cam.mount;
        let o = w.translation;
        let from = [o.x as f64, o.y as f64, o.z as f64];
        for v in (stride / 2..cam.spec.height as usize).step_by(stride) {
            for u in (stride / 2..cam.spec.width as usize).step_by(stride) {
                let d = w.rotation
                    * Vector::new(
                        (u as f32 - cam.c[0]) / cam.f,
                        (v as f32 - cam.c[1]) / cam.f,
                        1.0,
                    )
                    .normalize();
                let to = [
                    from[0] + d.x as f64 * reach,
                    from[1] + d.y as f64 * reach,
                    from[2] + d.z as f64 * reach,
                ];
                rays.push(WorldRay { from, to });
            }
        }
    }
    g.trace_parallel(&rays, SEEN_BY_CAMERA, sim.lidar_threads, true);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flat_spec() -> OccupancySpec {
        OccupancySpec {
            enabled: true,
            voxel_m: 0.5,
            extent_m: 20.0,
            z_below_m: 2.0,
            z_above_m: 8.0,
        }
    }

    /// A grid with a 1 m static obstacle from x = 4.5 to 5.5 m.
    fn grid_with_a_box_ahead() -> OccupancyGrid {
        let mut g = OccupancyGrid::around(&flat_spec(), [0.0, 0.0, 0.0], 0.0);
        g.fill_box(&WorldBox {
            pose: Pose::from_translation(Vector::new(5.0, 0.25, 0.75)),
            half: [0.5, 0.5, 0.5],
            class: Class::StaticObstacle,
        });
        g
    }

    /// A ray along x at y = 0.25, z = 0.75, from x = -3 to `to_x`.
    fn along_x(to_x: f64) -> WorldRay {
        WorldRay {
            from: [-3.0, 0.25, 0.75],
            to: [to_x, 0.25, 0.75],
        }
    }

    #[test]
    fn tracing_on_threads_gives_the_masks_of_one_thread() {
        // 50 000 rays fanning out from a point, some stopped by the box.
        let rays: Vec<WorldRay> = (0..50_000)
            .map(|k| {
                let a = k as f64 * 0.000_125 * std::f64::consts::TAU;
                let e = ((k % 97) as f64 / 97.0 - 0.5) * 0.6;
                WorldRay {
                    from: [0.3, 0.1, 1.2],
                    to: [0.3 + 30.0 * a.cos(), 0.1 + 30.0 * a.sin(), 1.2 + 30.0 * e],
                }
            })
            .collect();
        let mut seen = Vec::new();
        for first_hit in [false, true] {
            let mut one = grid_with_a_box_ahead();
            let mut two = one.clone();
            one.trace_parallel(&rays, SEEN_BY_CAMERA, 1, first_hit);
            two.trace_parallel(&rays, SEEN_BY_CAMERA, 2, first_hit);
            assert_eq!(one.visibility, two.visibility, "to_first_hit {first_hit}");
            seen.push(one.visibility.iter().filter(|&&v| v != 0).count());
        }
        // The box hides voxels from rays that stop at it.
        assert!(seen[0] > 10_000 && seen[1] < seen[0], "{seen:?}");
    }

    #[test]
    fn a_box_at_a_known_place_occupies_exactly_its_voxels() {
        let spec = flat_spec();
        // Grid corner at (-10, -10, -2), axes aligned with the world.
        let mut g = OccupancyGrid::around(&spec, [0.0, 0.0, 0.0], 0.0);
        assert_eq!(g.origin, [-10.0, -10.0, -2.0]);
        // A 2 x 1 x 1 m box from (1, 1, 0) to (3, 2, 1): voxel centres at
        // x 1.25..2.75 (4), y 1.25, 1.75 (2), z 0.25, 0.75 (2).
        g.fill_box(&WorldBox {
            pose: Pose::from_translation(Vector::new(2.0, 1.5, 0.5)),
            half: [1.0, 0.5, 0.5],
            class: Class::StaticObstacle,
        });
        let mut inside = Vec::new();
        for iz in 0..g.dims.2 {
            for iy in 0..g.dims.1 {
                for ix in 0..g.dims.0 {
                    if g.label[g.index(ix, iy, iz)] == Class::StaticObstacle as u8 {
                        inside.push((ix, iy, iz));
                    }
                }
            }
        }
        let expected: Vec<(usize, usize, usize)> = (4..6)
            .flat_map(|iz| (22..24).flat_map(move |iy| (22..26).map(move |ix| (ix, iy, iz))))
            .collect();
        assert_eq!(inside, expected);
        // Turned by 90 degrees it covers 2 in x and 4 in y.
        let mut g = OccupancyGrid::around(&spec, [0.0, 0.0, 0.0], 0.0);
        g.fill_box(&WorldBox {
            pose: Pose::from_parts(
                Vector::new(2.0, 1.5, 0.5),
                Rotation::from_rotation_z(std::f32::consts::FRAC_PI_2),
            ),
            half: [1.0, 0.5, 0.5],
            class: Class::HaulTruck,
        });
        let n = g
            .label
            .iter()
            .filter(|&&l| l == Class::HaulTruck as u8)
            .count();
        assert_eq!(n, 16);
        assert_eq!(g.label[g.index(23, 21, 4)], Class::HaulTruck as u8);
        assert_eq!(g.label[g.index(25, 22, 4)], Class::Free as u8);
    }

    #[test]
    fn a_ray_sees_up_to_its_return_and_the_voxels_behind_a_box_stay_unknown() {
        let mut g = grid_with_a_box_ahead();
        // A horizontal ray at z = 0.75 along y = 0.25 from x = -3 to the
        // box's near face at x = 4.5.
        g.trace(&along_x(4.5), SEEN_BY_LIDAR);
        let (iy, iz) = (20, 5);
        for ix in 0..g.dims.0 {
            let i = g.index(ix, iy, iz);
            let x = -10.0 + (ix as f64 + 0.5) * 0.5;
            if (-3.0..4.5).contains(&x) || ix == 29 {
                assert_eq!(g.visibility[i], SEEN_BY_LIDAR, "x {x}");
            } else {
                assert_eq!(g.known_label(i), UNKNOWN, "x {x}");
            }
        }
        // The return lands in the box's first voxel: it is seen, and
        // labelled; the box's far voxel, behind it, is unknown.
        assert_eq!(
            g.known_label(g.index(29, iy, iz)),
            Class::StaticObstacle as u8
        );
        assert_eq!(g.known_label(g.index(30, iy, iz)), UNKNOWN);
        assert_eq!(g.label[g.index(30, iy, iz)], Class::StaticObstacle as u8);
        // Voxels off the ray are unseen.
        assert_eq!(g.known_label(g.index(10, 21, 5)), UNKNOWN);
    }

    #[test]
    fn a_camera_ray_stops_at_the_first_occupied_voxel() {
        let mut g = grid_with_a_box_ahead();
        // The ego's own box around the camera does not block it.
        g.fill_box(&WorldBox {
            pose: Pose::from_translation(Vector::new(-3.0, 0.25, 0.75)),
            half: [1.0, 1.0, 1.0],
            class: Class::Ego,
        });
        g.trace_to_first_hit(&along_x(30.0), SEEN_BY_CAMERA);
        let (iy, iz) = (20, 5);
        let seen: Vec<usize> = (0..g.dims.0)
            .filter(|&ix| g.visibility[g.index(ix, iy, iz)] == SEEN_BY_CAMERA)
            .collect();
        // From the camera's voxel (14) through the ego box to the box's
        // near voxel (29); nothing behind it.
        assert_eq!(seen, (14..=29).collect::<Vec<_>>());
    }

    #[test]
    fn diagonal_rays_visit_connected_voxels_and_stop_at_the_grid() {
        let spec = flat_spec();
        let mut g = OccupancyGrid::around(&spec, [0.0, 0.0, 0.0], 0.3);
        // From far outside the grid to far outside on the other side.
        g.trace(
            &WorldRay {
                from: [-40.0, -31.0, 3.1],
                to: [35.0, 29.0, -1.3],
            },
            SEEN_BY_LIDAR,
        );
        let seen: Vec<usize> = (0..g.visibility.len())
            .filter(|&i| g.visibility[i] != 0)
            .collect();
        assert!(seen.len() > 40, "{}", seen.len());
        // Each seen voxel shares a face with another (a connected path).
        let coord = |i: usize| {
            let (nx, ny) = (g.dims.0, g.dims.1);
            (
                (i % nx) as i64,
                ((i / nx) % ny) as i64,
                (i / (nx * ny)) as i64,
            )
        };
        for &i in &seen {
            let (x, y, z) = coord(i);
            let neighbours = seen
                .iter()
                .filter(|&&j| {
                    let (a, b, c) = coord(j);
                    (a - x).abs() + (b - y).abs() + (c - z).abs() == 1
                })
                .count();
            assert!(neighbours >= 1, "voxel {i} is isolated");
        }
        // A ray wholly outside sees nothing.
        let mut h = OccupancyGrid::around(&spec, [0.0, 0.0, 0.0], 0.0);
        h.trace(
            &WorldRay {
                from: [-40.0, 30.0, 1.0],
                to: [40.0, 30.0, 1.0],
            },
            SEEN_BY_LIDAR,
        );
        assert!(h.visibility.iter().all(|&v| v == 0));
    }

    #[test]
    fn terrain_fills_the_voxels_under_the_ground() {
        let scn = crate::scenario::Scenario::load("haul-road-short").expect("builtin");
        let sim = crate::Simulation::new(scn, 3).expect("world");
        let mut spec = flat_spec();
        spec.extent_m = 40.0;
        let g = compute(&sim, &spec, &[]);
        let (nx, ny, nz) = g.dims;
        let mut road = 0;
        for iy in 0..ny {
            for ix in 0..nx {
                // Columns with a machine in them: its box may dip under the
                // ground on a grade, and the box wins.
                if (0..nz).any(|iz| g.label[g.index(ix, iy, iz)] >= 5) {
                    continue;
                }
                let [x, y, _] = g.centre(ix, iy, 0);
                let h = sim.world.terrain.height_at(x, y);
                for iz in 0..nz {
                    let z = g.centre(ix, iy, iz)[2];
                    let l = g.label[g.index(ix, iy, iz)];
                    if z < h - 1e-9 {
                        assert!(
                            (1..=4).contains(&l),
                            "under the ground at ({x:.1}, {y:.1}, {z:.2}) < {h:.2}: {l}"
                        );
                        road += usize::from(l == Class::Road as u8);
                    } else {
                        assert_eq!(
                            l,
                            Class::Free as u8,
                            "above ground at ({x:.1}, {y:.1}, {z:.2})"
                        );
                    }
                }
            }
        }
        assert!(road > 0, "the ego stands on the road");
        // The ego's own box is labelled.
        assert!(g.label.contains(&(Class::Ego as u8)));
        // Nothing was traced, so everything is unknown.
        assert_eq!(g.class_counts()[11] as usize, g.label.len());
    }
}
