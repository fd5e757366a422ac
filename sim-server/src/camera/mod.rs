//! Surround cameras: pinhole models (with lens distortion where a camera
//! sets it) and a CPU renderer.
//!
//! The renderer is a column renderer over the terrain heightfield (the
//! "voxel space" technique): for each image column it marches the ground
//! along the column's horizontal direction, front to back, projects every
//! terrain sample exactly through the pinhole model and fills the column
//! from the sample's row up to the highest row drawn so far. It is exact
//! for level cameras (no pitch or roll) and approximate in proportion to
//! the pitch otherwise. Machines are boxes (a handful per machine, see
//! `traffic::shape`), rasterised with a depth buffer after the terrain. On
//! top come shading by slope and material with a sun, the shadows of the
//! terrain and of the machines ([`shadow`]), a sky that follows the sun
//! ([`sky`]), Koschmieder extinction and airlight for dust and fog, rain
//! streaks, night with the truck's headlights and sensor noise, and lens
//! distortion where the camera has it ([`lens`]).
//!
//! The image frame is the ROS optical frame (x right, y down, z forward);
//! pixel (i, j) has its centre at (u, v) = (i, j), and `K` uses that
//! convention.

mod jpeg;
pub mod lens;
mod shadow;
mod sky;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};

use crate::raymarch::TerrainRaycaster;
use crate::scenario::LightSpec;
use crate::weather::{Plume, WeatherKind, WeatherSpec};
use crate::world::{Surface, Terrain};

/// A camera of the scenario.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CameraSpec {
    /// Camera id (frame and key name).
    pub id: String,
    /// Mount position in the ego frame (m).
    pub mount_xyz: [f64; 3],
    /// Mount roll, pitch, yaw in the ego frame (degrees), of the camera
    /// body (x forward, y left, z up).
    pub mount_rpy_deg: [f64; 3],
    /// Image width (pixels).
    pub width: u32,
    /// Image height (pixels).
    pub height: u32,
    /// Horizontal field of view (degrees).
    pub hfov_deg: f64,
    /// Frames per second (a divisor of the tick rate).
    pub rate_hz: f64,
    /// `jpeg` (foxglove.CompressedImage) or `rgb8` (foxglove.RawImage).
    #[serde(default = "default_format")]
    pub format: String,
    /// Lens distortion `[k1, k2, p1, p2, k3]` (OpenCV's and ROS's
    /// `plumb_bob`, see [`lens`]); none by default.
    #[serde(default, skip_serializing_if = "is_pinhole")]
    pub distortion: [f64; 5],
}

fn is_pinhole(d: &[f64; 5]) -> bool {
    d.iter().all(|&v| v == 0.0)
}

fn default_format() -> String {
    "jpeg".into()
}

/// A box to draw: world_from_box, half extents, colour.
#[derive(Clone, Copy, Debug)]
pub struct DrawBox {
    /// world_from_box (centre).
    pub pose: Pose,
    /// Half extents (m).
    pub half: [f32; 3],
    /// Base colour, linear 0..1.
    pub color: [f32; 3],
}

/// What a frame shows besides the terrain.
pub struct Scene<'a> {
    /// The road's condition (its look).
    pub road: crate::scenario::RoadCondition,
    /// The terrain.
    pub terrain: &'a Terrain,
    /// Machines and obstacles.
    pub boxes: &'a [DrawBox],
    /// Boxes that cast shadows but are not drawn: the ego truck, which
    /// carries the cameras.
    pub unseen: &'a [DrawBox],
    /// Weather.
    pub weather: &'a WeatherSpec,
    /// world_from_ego (for the headlights).
    pub world_from_ego: Pose,
    /// Seed of this frame's noise (episode seed, camera, frame).
    pub noise_seed: u64,
    /// The sun and the light's variation.
    pub light: &'a LightSpec,
    /// Which terrain nodes the sun reaches ([`sunlit_nodes`]); all of them
    /// when `None`.
    pub sunlit: Option<&'a [u8]>,
    /// Seed of what stays the same over the episode (the clouds).
    pub episode_seed: u64,
    /// Simulated time (s): the clouds drift with it.
    pub time_s: f64,
    /// Dust plumes behind moving trucks (world frame), as the LiDAR sees
    /// them.
    pub plumes: &'a [Plume],
    /// The terrain's max-height pyramid, with which the ground's march
    /// skips runs of samples that cannot show; every sample is looked up
    /// without it (the same frame, slower).
    pub terrain_max: Option<&'a crate::raymarch::TerrainRaycaster>,
}

/// A rendered frame: RGB8 pixels, row-major, and the depth (optical z, m;
/// infinite for sky) of each pixel.
pub struct Frame {
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
    /// RGB8, row-major.
    pub rgb: Vec<u8>,
    /// Optical-frame depth per pixel (m), column-major as drawn.
    depth: Vec<f32>,
}

impl Frame {
    /// Optical-frame depth (m) of pixel column `i`, row `r`; infinite for
    /// the sky.
    pub fn depth(&self, i: u32, r: u32) -> f32 {
        self.depth[(i * self.height + r) as usize]
    }
}

/// A camera on the ego truck: pinhole, or with lens distortion.
#[derive(Clone, Debug)]
pub struct Camera {
    /// Its configuration.
    pub spec: CameraSpec,
    /// ego_from_optical: the optical frame (x right, y down, z forward).
    pub mount: Pose,
    /// Focal length (pixels), fx = fy.
    pub f: f32,
    /// Principal point (pixels).
    pub c: [f32; 2],
    /// With lens distortion: the pinhole camera the image is rendered with
    /// and where each pixel samples it.
    lens: Option<(Box<Camera>, lens::Remap)>,
}

/// A frame before the display pass: linear colour and depth, column-major,
/// and its exposure.
struct Linear {
    rgb: Vec<[f32; 3]>,
    depth: Vec<f32>,
    exposure: f32,
}

/// The direct sun's strength in a clear sky (linear, on a surface facing
/// it).
const DAY_SUN: f32 = 0.75;
/// How far above a surface its shadow ray starts (m), so that the surface
/// itself does not shade it.
const SHADOW_LIFT_M: f32 = 0.05;

/// Largest fraction of the direct sun a cloud's shadow takes (at
/// `light.variation` 1).
const CLOUD_SHADE: f32 = 0.7;
/// Speed at which cloud shadows drift over the ground (m/s).
const CLOUD_DRIFT_M_S: f32 = 6.0;
/// Log-normal sigma of a frame's exposure error at `light.variation` 1.
const EXPOSURE_SIGMA: f32 = 0.5;

impl Camera {
    /// The camera of `spec`, or what is wrong with its distortion.
    pub fn new(spec: CameraSpec) -> Result<Camera, String> {
        let [x, y, z] = spec.mount_xyz.map(|v| v as f32);
        let [r, p, yaw] = spec.mount_rpy_deg.map(|v| (v as f32).to_radians());
        let body = Rotation::from_euler(rapier3d::glamx::EulerRot::ZYX, yaw, p, r);
        // Optical axes in body axes: z = body x, x = -body y, y = -body z.
        let body_from_optical = Rotation::from_mat3(&rapier3d::glamx::Mat3::from_cols(
            Vector::new(0.0, -1.0, 0.0),
            Vector::new(0.0, 0.0, -1.0),
            Vector::new(1.0, 0.0, 0.0),
        ));
        let f = (spec.width as f32 / 2.0) / (spec.hfov_deg as f32 / 2.0).to_radians().tan();
        let c = [
            (spec.width as f32 - 1.0) / 2.0,
            (spec.height as f32 - 1.0) / 2.0,
        ];
        let mount = Pose::from_parts(Vector::new(x, y, z), body * body_from_optical);
        let lens = if is_pinhole(&spec.distortion) {
            None
        } else {
            let remap = lens::Remap::new(
                &spec.distortion,
                spec.width as usize,
                spec.height as usize,
                f as f64,
                c.map(|v| v as f64),
            )?;
            let pinhole = Camera {
                spec: CameraSpec {
                    width: remap.width as u32,
                    height: remap.height as u32,
                    distortion: [0.0; 5],
                    ..spec.clone()
                },
                mount,
                f,
                c: remap.c,
                lens: None,
            };
            Some((Box::new(pinhole), remap))
        };
        Ok(Camera {
            mount,
            f,
            c,
            spec,
            lens,
        })
    }

    /// Row-major 3x3 intrinsic matrix `K`.
    pub fn k(&self) -> [f64; 9] {
        let (f, [cx, cy]) = (self.f as f64, self.c.map(|v| v as f64));
        [f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0]
    }

    /// Pixel coordinates of a world point seen from `world_from_ego`, or
    /// `None` behind the camera.
    pub fn project(&self, world_from_ego: &Pose, p: Vector) -> Option<[f32; 2]> {
        let q = (*world_from_ego * self.mount).inverse() * p;
        (q.z > 1e-3).then(|| {
            let [x, y] = lens::distort(
                &self.spec.distortion,
                (q.x / q.z) as f64,
                (q.y / q.z) as f64,
            );
            [self.f * x as f32 + self.c[0], self.f * y as f32 + self.c[1]]
        })
    }

    /// Renders the scene from `world_from_ego`.
    pub fn render(&self, scene: &Scene<'_>) -> Frame {
        self.render_with(scene, &mut Vec::new(), None)
    }

    /// [`Camera::render`], drawing the linear image in `scratch` (kept
    /// for the next frame) and the frame in the buffers of `spare`, a
    /// frame done with (of any size): a 1920 x 1080 linear image is 25 MB
    /// and a frame 14 MB, whose fresh pages cost a fault each on every
    /// frame (measured: a sixth of a second of system time per simulated
    /// second with the full suite's six cameras).
    pub fn render_with(
        &self,
        scene: &Scene<'_>,
        scratch: &mut Vec<[f32; 3]>,
        spare: Option<Frame>,
    ) -> Frame {
        let (w, h) = (self.spec.width as usize, self.spec.height as usize);
        let buffer = std::mem::take(scratch);
        let (mut out, spare_depth) = spare.map_or_else(Default::default, |f| (f.rgb, f.depth));
        let Linear {
            rgb,
            depth,
            exposure,
        } = match &self.lens {
            None => self.render_linear(scene, buffer, spare_depth),
            Some((pinhole, remap)) => {
                let l = pinhole.render_linear(scene, buffer, Vec::new());
                let (rgb, depth) = remap.apply(&l.rgb, &l.depth, spare_depth);
                *scratch = l.rgb;
                Linear { rgb, depth, ..l }
            }
        };
        let night = scene.weather.kind == WeatherKind::Night;
        // Sensor noise, in display values: grows as the light fades (the
        // gain goes up at night).
        let sigma = if night { 5.0 } else { 1.5 } * 1.7;
        // Every byte is written: a spare frame's need not be cleared.
        if out.len() != w * h * 3 {
            out.clear();
            out.resize(w * h * 3, 0);
        }
        let noise_seed = splitmix64(scene.noise_seed) as u32;
        display(&rgb, [w, h], exposure, sigma, noise_seed, &mut out);
        if scratch.is_empty() {
            *scratch = rgb;
        }
        Frame {
            width: w as u32,
            height: h as u32,
            rgb: out,
            depth,
        }
    }

    /// The frame in linear light, before noise and display values (the
    /// pinhole image, at this camera's size), drawn in `rgb` and `depth`
    /// (resized to the frame; every pixel is drawn, so what they held does
    /// not matter).
    fn render_linear(
        &self,
        scene: &Scene<'_>,
        mut rgb: Vec<[f32; 3]>,
        mut depth: Vec<f32>,
    ) -> Linear {
        let (w, h) = (self.spec.width as usize, self.spec.height as usize);
        let world_from_cam = scene.world_from_ego * self.mount;
        // Column-major while drawing (pixel (i, r) at `i * h + r`): the
        // terrain is drawn a column at a time, and a row-major buffer
        // took a cache miss per pixel.
        rgb.resize(w * h, [0.0; 3]);
        // The sky's rows are set infinite a column at a time, the ground's
        // to its depth.
        depth.resize(w * h, f32::INFINITY);
        let eye = world_from_cam.translation;
        let right = world_from_cam.rotation * Vector::X;
        let down = world_from_cam.rotation * Vector::Y;
        let fwd = world_from_cam.rotation * Vector::Z;
        let weather = scene.weather;
        let night = weather.kind == WeatherKind::Night;
        let light = Light::new(scene);
        let haze = Haze::new(weather, night);
        let t = scene.terrain;
        let ground = t.height_at(eye.x as f64, eye.y as f64);
        let eye_h = eye.z as f64 - ground;
        // Horizontal forward and right (level cameras: exact).
        let fh = Vector::new(fwd.x, fwd.y, 0.0).normalize_or_zero();
        let rh = Vector::new(right.x, right.y, 0.0).normalize_or_zero();
        let far = 800.0f32
            .min(weather.visibility_m().min(1e9) as f32 * 2.0)
            .max(60.0);
        let ground_grid = Ground::new(t);
        let sky = sky::Sky::new(weather, scene.light, light.sun / DAY_SUN, haze.air, night);
        let shadows = shadow::Shadows::new(
            scene.boxes.iter().chain(scene.unseen),
            (light.sun > 0.0).then_some(light.dir),
            t,
        );
        // Each row's offset along `down` of its pixels' rays.
        let sky_rows: Vec<f32> = (0..h).map(|r| (r as f32 - self.c[1]) / self.f).collect();
        // The samples' distances along every column's ray, the same for
        // each: worked out once, a column's samples do not wait on a
        // chain of additions.
        let mut steps = Vec::with_capacity(1024);
        let mut d = 1.0f32;
        while d < far {
            steps.push(d);
            d += (0.004 * d).max(0.25);
        }
        let mut spans = Vec::new();
        for i in 0..w {
            let a = (i as f32 - self.c[0]) / self.f;
            let dir = (fh + rh * a).normalize_or_zero();
            // The machines whose shadows this column may show, and where.
            shadows.along([eye.x, eye.y], [dir.x, dir.y], 1.0, far, &mut spans);
            let mut top = h as i64; // rows [top, h) are drawn
            // A sample can draw only if its row is at most `top - 1`, its
            // `v - c` at most `limit` (with a thousandth of a pixel to
            // spare for rounding; the row test below stays exact), that is
            // `f * rd <= limit * zc` for its optical depth `zc` and offset
            // `rd` along `down`. With the sample `d` along `dir` and `dz`
            // above the eye, `zc = d a + dz fwd.z` and `rd = d b + dz down.z`,
            // so the test is `dz k1 <= d k2`: two products a sample, without
            // the division (or the dot products) most samples would not need.
            let (a_fwd, b_down) = (
                dir.x * fwd.x + dir.y * fwd.y,
                dir.x * down.x + dir.y * down.y,
            );
            let bounds = |top: i64| {
                let limit = (top - 1) as f32 - self.c[1] + 1e-3;
                (
                    self.f * down.z - limit * fwd.z,
                    limit * a_fwd - self.f * b_down,
                )
            };
            let (mut k1, mut k2) = bounds(top);
            let mut k = 0;
            // Samples left to look up one by one before the next try at
            // skipping a run.
            let mut plain = 0;
            while k < steps.len() && top > 0 {
                let d = steps[k];
                // A run of samples none of which can draw is skipped
                // without looking them up: with `k1` negative (a camera
                // not pitched far from level) a sample is culled below,
                // whatever its distance, when its height is under the line
                // `eye.z + d k2 / k1`, and the highest node under the run
                // (raised a little against rounding) is under that line
                // at both of its ends. Measured with the full suite's six
                // cameras at the route start (one thread, alternated): runs
                // of 8, 16, 32 and 64 samples took 44, 43, 44 and 44 ms a
                // frame, against 49 ms looking every sample up.
                if plain == 0 {
                    if let Some(p) = scene.terrain_max
                        && k1 < 0.0
                    {
                        let end = (k + SKIP_RUN).min(steps.len());
                        let last = steps[end - 1];
                        let h = ground_grid.max_between(
                            p,
                            [eye.x + dir.x * d, eye.y + dir.y * d],
                            [eye.x + dir.x * last, eye.y + dir.y * last],
                        );
                        let (under, line) =
                            ((h + SKIP_MARGIN_M - eye.z) * k1, (d * k2).max(last * k2));
                        // With room for the rounding of each sample's two
                        // products.
                        if under - line > 1e-6 * (under.abs() + line.abs()) {
                            k = end;
                            continue;
                        }
                    }
                    plain = SKIP_RUN;
                }
                plain -= 1;
                let px = eye.x + dir.x * d;
                let py = eye.y + dir.y * d;
                let g = ground_grid.at(px, py);
                let z = g.height;
                if (z - eye.z) * k1 > d * k2 {
                    k += 1;
                    continue;
                }
                let rel = Vector::new(px - eye.x, py - eye.y, z - eye.z);
                let zc = rel.dot(fwd);
                if zc > 0.1 {
                    let v = self.f * rel.dot(down) / zc + self.c[1];
                    // Positive: truncation is floor, and one more is ceil
                    // unless `v` is whole.
                    let row = if v <= 0.0 {
                        0
                    } else {
                        let f = v as i64;
                        f + i64::from(v > f as f32)
                    };
                    if row < top {
                        let n = ground_grid.normal(&g);
                        let (surface, condition) = ground_grid.surface(&g, scene.road);
                        let base = surface_color(surface, z, condition);
                        let mut lit = ground_grid.sunlit(&g, scene.sunlit);
                        let p = Vector::new(px, py, z);
                        if !spans.is_empty()
                            && lit > 0.0
                            && shadows.shades(&spans, d, p + Vector::Z * SHADOW_LIFT_M)
                        {
                            lit = 0.0;
                        }
                        let c = light.shade(base, n, p, lit);
                        let c = if haze.any() {
                            haze.fog(c, rel.length(), eye_h, z as f64 - ground)
                        } else {
                            c
                        };
                        let span = i * h + row.max(0) as usize..i * h + top.min(h as i64) as usize;
                        rgb[span.clone()].fill(c);
                        depth[span].fill(zc);
                        top = row;
                        (k1, k2) = bounds(top);
                    }
                }
                k += 1;
            }
            // The sky above the horizon line reached, along each pixel's
            // ray.
            let top = top.clamp(0, h as i64) as usize;
            depth[i * h..i * h + top].fill(f32::INFINITY);
            sky.fill(
                fwd + right * a,
                down,
                &sky_rows[..top],
                &mut rgb[i * h..i * h + top],
            );
        }
        for (k, b) in scene.boxes.iter().enumerate() {
            let unshaded = |p: Vector| !shadows.shades_except(k, p);
            self.draw_box(
                b,
                &world_from_cam,
                &mut rgb,
                &mut depth,
                &light,
                &haze,
                scene,
                unshaded,
            );
        }
        for p in scene.plumes {
            self.draw_plume(p, &world_from_cam, &mut rgb, &depth, haze.air);
        }
        if weather.kind == WeatherKind::Rain && weather.intensity > 0.0 {
            rain_streaks(&mut rgb, w, h, weather.intensity, scene.noise_seed);
        }
        Linear {
            rgb,
            depth,
            exposure: light.exposure,
        }
    }

    /// Veils the pixels whose ray crosses the plume in front of what they
    /// show: Koschmieder over the chord inside it (up to the pixel's
    /// depth), towards the weather's airlight. Only the pixels of the
    /// plume's bounding rectangle on screen are visited.
    fn draw_plume(
        &self,
        p: &Plume,
        world_from_cam: &Pose,
        rgb: &mut [[f32; 3]],
        depth: &[f32],
        air: [f32; 3],
    ) {
        let (w, h) = (self.spec.width as usize, self.spec.height as usize);
        let q = world_from_cam.inverse()
            * Vector::new(p.centre[0] as f32, p.centre[1] as f32, p.centre[2] as f32);
        let r = p.radius as f32;
        if q.z + r <= 0.0 {
            return; // behind the camera
        }
        // The sphere's box in the optical frame projects inside the
        // extremes of its corners where it is wholly in front; otherwise
        // take the whole image.
        let (cols, rows) = if q.z - r > 0.1 {
            let span = |c: f32, centre: f32, limit: usize| {
                let e = [
                    (c - r) / (q.z - r),
                    (c - r) / (q.z + r),
                    (c + r) / (q.z - r),
                    (c + r) / (q.z + r),
                ];
                let lo = e.iter().cloned().fold(f32::MAX, f32::min) * self.f + centre;
                let hi = e.iter().cloned().fold(f32::MIN, f32::max) * self.f + centre;
                let lo = lo.floor().clamp(0.0, limit as f32) as usize;
                let hi = (hi.ceil() + 1.0).clamp(0.0, limit as f32) as usize;
                lo..hi
            };
            (span(q.x, self.c[0], w), span(q.y, self.c[1], h))
        } else {
            (0..w, 0..h)
        };
        let o = world_from_cam.translation;
        let o = [o.x as f64, o.y as f64, o.z as f64];
        for i in cols {
            for row in rows.clone() {
                // The pixel's ray, unit, and the distance along it to what
                // it shows (the depth is the optical z).
                let d = world_from_cam.rotation
                    * Vector::new(
                        (i as f32 - self.c[0]) / self.f,
                        (row as f32 - self.c[1]) / self.f,
                        1.0,
                    );
                let len = d.length();
                let k = i * h + row;
                let t_max = (depth[k] * len).min(1e5) as f64;
                let d = d / len;
                if let Some((chord, _)) = p.chord(o, [d.x as f64, d.y as f64, d.z as f64], t_max) {
                    let t = (-p.extinction * chord).exp() as f32;
                    rgb[k] = veil(rgb[k], air, t);
                }
            }
        }
    }

    /// Draws box `b`; `unshaded(p)` says whether the other machines leave
    /// the point `p` of its faces in the sun.
    #[allow(clippy::too_many_arguments)]
    fn draw_box(
        &self,
        b: &DrawBox,
        world_from_cam: &Pose,
        rgb: &mut [[f32; 3]],
        depth: &mut [f32],
        light: &Light,
        haze: &Haze,
        scene: &Scene<'_>,
        unshaded: impl Fn(Vector) -> bool,
    ) {
        let (w, h) = (self.spec.width as i64, self.spec.height as i64);
        let cam_from_world = world_from_cam.inverse();
        let [hx, hy, hz] = b.half;
        let corner = |sx: f32, sy: f32, sz: f32| b.pose * Vector::new(sx * hx, sy * hy, sz * hz);
        // Faces as (outward normal in box axes, 4 corners in order).
        let faces: [([f32; 3], [[f32; 3]; 4]); 6] = [
            (
                [1.0, 0.0, 0.0],
                [
                    [1.0, -1.0, -1.0],
                    [1.0, 1.0, -1.0],
                    [1.0, 1.0, 1.0],
                    [1.0, -1.0, 1.0],
                ],
            ),
            (
                [-1.0, 0.0, 0.0],
                [
                    [-1.0, 1.0, -1.0],
                    [-1.0, -1.0, -1.0],
                    [-1.0, -1.0, 1.0],
                    [-1.0, 1.0, 1.0],
                ],
            ),
            (
                [0.0, 1.0, 0.0],
                [
                    [1.0, 1.0, -1.0],
                    [-1.0, 1.0, -1.0],
                    [-1.0, 1.0, 1.0],
                    [1.0, 1.0, 1.0],
                ],
            ),
            (
                [0.0, -1.0, 0.0],
                [
                    [-1.0, -1.0, -1.0],
                    [1.0, -1.0, -1.0],
                    [1.0, -1.0, 1.0],
                    [-1.0, -1.0, 1.0],
                ],
            ),
            (
                [0.0, 0.0, 1.0],
                [
                    [1.0, -1.0, 1.0],
                    [1.0, 1.0, 1.0],
                    [-1.0, 1.0, 1.0],
                    [-1.0, -1.0, 1.0],
                ],
            ),
            (
                [0.0, 0.0, -1.0],
                [
                    [1.0, 1.0, -1.0],
                    [1.0, -1.0, -1.0],
                    [-1.0, -1.0, -1.0],
                    [-1.0, 1.0, -1.0],
                ],
            ),
        ];
        let eye = world_from_cam.translation;
        let night = scene.weather.kind == WeatherKind::Night;
        let ground = scene.terrain.height_at(eye.x as f64, eye.y as f64);
        // A machine is in the terrain's shadow where the ground under its
        // centre is; a face is in another machine's where its centre is.
        let grid = Ground::new(scene.terrain);
        let lit = grid.sunlit(
            &grid.at(b.pose.translation.x, b.pose.translation.y),
            scene.sunlit,
        );
        for (n_box, quad) in faces {
            let n = b.pose.rotation * Vector::from_array(n_box);
            let world: Vec<Vector> = quad.iter().map(|c| corner(c[0], c[1], c[2])).collect();
            if n.dot(eye - world[0]) <= 0.0 {
                continue; // back face
            }
            let cam: Vec<Vector> = world.iter().map(|p| cam_from_world * *p).collect();
            if cam.iter().any(|p| p.z < 0.2) {
                continue; // crossing the image plane: skip rather than clip
            }
            let px: Vec<[f32; 3]> = cam
                .iter()
                .map(|p| {
                    [
                        self.f * p.x / p.z + self.c[0],
                        self.f * p.y / p.z + self.c[1],
                        1.0 / p.z,
                    ]
                })
                .collect();
            let centre = b.pose.translation;
            let dist = (centre - eye).length();
            let face = (world[0] + world[2]) * 0.5 + n * SHADOW_LIFT_M;
            let lit = if unshaded(face) { lit } else { 0.0 };
            let shaded = light.shade(b.color, n, centre, lit);
            // Work lights and beacons keep a machine faintly visible at night.
            let emissive = if night { 0.006 } else { 0.0 };
            let shaded = shaded.map(|v| v + emissive);
            let c = haze.fog(
                shaded,
                dist,
                eye.z as f64 - ground,
                centre.z as f64 - ground,
            );
            // The face as one convex quad: inside where all four edge
            // functions are, 1 / z from the face's plane (affine on
            // screen), both stepped down each pixel column.
            let area = (px[1][0] - px[0][0]) * (px[2][1] - px[0][1])
                - (px[1][1] - px[0][1]) * (px[2][0] - px[0][0]);
            if area.abs() < 1e-9 {
                continue;
            }
            let (d1, d2) = (
                [0, 1, 2].map(|k| px[1][k] - px[0][k]),
                [0, 1, 2].map(|k| px[2][k] - px[0][k]),
            );
            let dzx = (d1[2] * d2[1] - d2[2] * d1[1]) / area;
            let dzy = (d1[0] * d2[2] - d2[0] * d1[2]) / area;
            let z0 = px[0][2] - dzx * px[0][0] - dzy * px[0][1];
            // Edge k from corner k to k + 1, signed so inside is positive:
            // e = ex x + ey y + e0.
            let sign = area.signum();
            let edges: [[f32; 3]; 4] = std::array::from_fn(|k| {
                let (a, b) = (px[k], px[(k + 1) % 4]);
                let (ex, ey) = (-(b[1] - a[1]) * sign, (b[0] - a[0]) * sign);
                [ex, ey, -(ex * a[0] + ey * a[1])]
            });
            let tol = -1e-6 * area.abs();
            let (x0, x1) = px.iter().fold((f32::MAX, f32::MIN), |(lo, hi), p| {
                (lo.min(p[0]), hi.max(p[0]))
            });
            let (y0, y1) = px.iter().fold((f32::MAX, f32::MIN), |(lo, hi), p| {
                (lo.min(p[1]), hi.max(p[1]))
            });
            let (ya, yb) = (y0.ceil().max(0.0) as i64, (y1.floor() as i64).min(h - 1));
            for x in (x0.ceil().max(0.0) as i64)..=(x1.floor() as i64).min(w - 1) {
                let (fx, fy) = (x as f32, ya as f32);
                let mut e = edges.map(|[ex, ey, e0]| ex * fx + ey * fy + e0);
                let mut inv_z = z0 + dzx * fx + dzy * fy;
                // Column-major, as in `render`.
                let col = x as usize * h as usize;
                for y in ya..=yb {
                    if e.iter().all(|&v| v >= tol) {
                        let z = 1.0 / inv_z;
                        let k = col + y as usize;
                        if z < depth[k] {
                            depth[k] = z;
                            rgb[k] = c;
                        }
                    }
                    for (v, edge) in e.iter_mut().zip(&edges) {
                        *v += edge[1];
                    }
                    inv_z += dzy;
                }
            }
        }
    }
}

/// Sun and, at night, the headlights; the clouds and the frame's exposure.
struct Light {
    sun: f32,
    /// The sun's colour: white, reddening as it sinks.
    tint: [f32; 3],
    ambient: f32,
    /// Towards the sun (world).
    dir: Vector,
    /// Headlight origin and axis (world), at night.
    head: Option<(Vector, Vector)>,
    /// Cloud shadows, where the light varies.
    clouds: Option<Clouds>,
    /// The frame's exposure error (a gain on linear light).
    exposure: f32,
}

/// Cloud shadows drifting over the ground: three long waves summed, shade
/// where they add up high.
struct Clouds {
    /// Wave vectors (rad/m) and phases, with the drift already in them.
    waves: [([f32; 2], f32); 3],
    /// Largest fraction of the sun they take.
    depth: f32,
}

impl Clouds {
    fn new(seed: u64, time_s: f64, variation: f32) -> Clouds {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xC10D_5EED);
        let wind = rng.random_range(0.0..std::f32::consts::TAU);
        let drift = [wind.cos(), wind.sin()].map(|v| v * CLOUD_DRIFT_M_S * time_s as f32);
        let waves = std::array::from_fn(|_| {
            let len: f32 = rng.random_range(180.0..420.0);
            let a = rng.random_range(0.0..std::f32::consts::TAU);
            let k = [a.cos(), a.sin()].map(|v| v * std::f32::consts::TAU / len);
            let phase =
                rng.random_range(0.0..std::f32::consts::TAU) - (k[0] * drift[0] + k[1] * drift[1]);
            (k, phase)
        });
        Clouds {
            waves,
            depth: CLOUD_SHADE * variation,
        }
    }

    /// Fraction of the direct sun that reaches `(x, y)`.
    fn sun_at(&self, x: f32, y: f32) -> f32 {
        let s: f32 = self
            .waves
            .iter()
            .map(|(k, ph)| (k[0] * x + k[1] * y + ph).sin())
            .sum::<f32>()
            / 3.0;
        let t = ((s - 0.1) / 0.4).clamp(0.0, 1.0);
        1.0 - self.depth * t * t * (3.0 - 2.0 * t)
    }
}

impl Light {
    fn new(scene: &Scene<'_>) -> Light {
        let world_from_ego = &scene.world_from_ego;
        let spec = scene.light;
        let (sun, ambient, head) = match scene.weather.kind {
            WeatherKind::Night => (
                0.0,
                0.004,
                Some((
                    *world_from_ego * Vector::new(9.0, 0.0, 2.5),
                    (world_from_ego.rotation * Vector::new(1.0, 0.0, -0.08)).normalize(),
                )),
            ),
            WeatherKind::Fog | WeatherKind::Rain => (0.35, 0.45, None),
            _ => (DAY_SUN, 0.3, None),
        };
        let variation = spec.variation as f32;
        let (clouds, exposure) = if variation > 0.0 {
            // A standard normal from four uniforms (Irwin-Hall), for the
            // frame's exposure error.
            let seed = splitmix64(scene.noise_seed ^ 0xE4F0_5E7E) as u32;
            let z = (0..4).map(|k| pixel_noise(seed, k)).sum::<f32>() * (3.0f32).sqrt() / 2.0;
            (
                Some(Clouds::new(scene.episode_seed, scene.time_s, variation)),
                (EXPOSURE_SIGMA * variation * z).exp(),
            )
        } else {
            (None, 1.0)
        };
        let warm = sky::warmth(spec);
        Light {
            sun,
            tint: [1.0, 1.0 - 0.2 * warm, 1.0 - 0.45 * warm],
            ambient,
            dir: Vector::from_array(spec.sun_direction().map(|v| v as f32)),
            head,
            clouds,
            exposure,
        }
    }

    /// Linear colour of a surface of colour `base` and unit normal `n` at
    /// `p`, of which `lit` (0 to 1) is in the sun.
    fn shade(&self, base: [f32; 3], n: Vector, p: Vector, lit: f32) -> [f32; 3] {
        let mut direct = self.sun * lit * n.dot(self.dir).max(0.0);
        if let Some(c) = &self.clouds
            && direct > 0.0
        {
            direct *= c.sun_at(p.x, p.y);
        }
        let mut l = self.ambient;
        if let Some((o, axis)) = self.head {
            let to = p - o;
            let d = to.length().max(1.0);
            let cos = (to / d).dot(axis);
            // A 40 degree beam, inverse-square, reaching about 120 m.
            if cos > 0.94 {
                let spot = ((cos - 0.94) / 0.06).min(1.0);
                l += spot * 900.0 / (d * d) * n.dot(-to / d).max(0.0);
            }
        }
        [
            base[0] * (l + direct * self.tint[0]),
            base[1] * (l + direct * self.tint[1]),
            base[2] * (l + direct * self.tint[2]),
        ]
    }
}

/// Which terrain nodes the sun reaches, row-major like the heights: 255
/// where a ray from just above the node towards the sun is free, 0 where
/// the terrain blocks it (a highwall, a berm, a stockpile, a hill). `None`
/// at night. Cast on `threads` threads, a band of rows each.
pub fn sunlit_nodes(
    terrain: &Terrain,
    caster: &TerrainRaycaster,
    weather: &WeatherSpec,
    light: &LightSpec,
    threads: usize,
) -> Option<Vec<u8>> {
    if weather.kind == WeatherKind::Night {
        return None;
    }
    let dir = light.sun_direction().map(|v| v as f32);
    let n = terrain.n;
    let mut lit = vec![0u8; n * n];
    let rows = n.div_ceil(threads.max(1));
    std::thread::scope(|s| {
        for (band, out) in lit.chunks_mut(rows * n).enumerate() {
            s.spawn(move || {
                for (k, o) in out.iter_mut().enumerate() {
                    let i = band * rows * n + k;
                    let (ix, iy) = (i % n, i / n);
                    let origin = [
                        (terrain.x0 + ix as f64 * terrain.res) as f32,
                        (terrain.y0 + iy as f64 * terrain.res) as f32,
                        terrain.heights[i] + SUN_RAY_LIFT_M,
                    ];
                    *o = if caster.cast(origin, dir, SUN_RAY_MAX_M).is_some() {
                        0
                    } else {
                        255
                    };
                }
            });
        }
    });
    Some(lit)
}

/// How far above a node its sun ray starts (m), so that the ground it
/// stands on does not shadow it.
const SUN_RAY_LIFT_M: f32 = 0.1;
/// How far a sun ray looks for terrain in its way (m).
const SUN_RAY_MAX_M: f32 = 5000.0;

/// Display value (0 to 255) of a linear intensity `x` in 0..=1, gamma 2.2:
/// `255 x^(1 / 2.2)` as a quintic in `sqrt(x)`, within 0.3 of a display
/// level everywhere (the sensor noise is several). It vectorises where a
/// table look-up or three `powf` a pixel would not; one square root, as
/// their throughput bounds the pass (a quartic in `x^(1/4)`, within 0.09,
/// took two and ran slower).
fn display_level(x: f32) -> f32 {
    const C: [f32; 6] = [
        0.001_136_879_7,
        1.339_853_6,
        -1.350_774_8,
        2.625_700_5,
        -2.529_411_3,
        0.914_635_5,
    ];
    let s = x.sqrt();
    255.0 * (C[0] + s * (C[1] + s * (C[2] + s * (C[3] + s * (C[4] + s * C[5])))))
}

/// `x` (0 to 2^22) rounded to the nearest whole number, ties to even: adding
/// 1.5 * 2^23 leaves exactly that in the low bits of the sum's mantissa. It
/// takes two instructions where `as` takes a saturating conversion with
/// branches for NaN and range, and it vectorises.
fn round_small(x: f32) -> u32 {
    (x + 12_582_912.0).to_bits() & 0x003F_FFFF
}

/// The display values of the linear image `rgb` (column-major, `[w, h]`)
/// into `out` (row-major RGB8): exposure, gamma, the sensor's noise of
/// `sigma` levels and rounding. Compiled twice, for the baseline x86-64
/// target and with AVX2 (chosen at run time where the processor has it):
/// the passes vectorise, and AVX2 takes twice the lanes and multiplies
/// 32-bit integers (the noise hash) in one instruction. The bytes are the
/// same: no operation is fused or reordered.
fn display(
    rgb: &[[f32; 3]],
    wh: [usize; 2],
    exposure: f32,
    sigma: f32,
    noise_seed: u32,
    out: &mut [u8],
) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the processor has AVX2, which is all the function
        // enables.
        unsafe { display_avx2(rgb, wh, exposure, sigma, noise_seed, out) };
        return;
    }
    display_any(rgb, wh, exposure, sigma, noise_seed, out);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn display_avx2(
    rgb: &[[f32; 3]],
    wh: [usize; 2],
    exposure: f32,
    sigma: f32,
    noise_seed: u32,
    out: &mut [u8],
) {
    display_any(rgb, wh, exposure, sigma, noise_seed, out);
}

/// [`display`]'s body, inlined into each of its compilations.
#[inline(always)]
fn display_any(
    rgb: &[[f32; 3]],
    [w, h]: [usize; 2],
    exposure: f32,
    sigma: f32,
    noise_seed: u32,
    out: &mut [u8],
) {
    // Display values, written row-major 8 columns at a time: each
    // column's floats are read from top to bottom (streams the
    // prefetcher follows through the 25 MB image; 32 x 32 tiles read it
    // in 384-byte runs, and waited on memory), and the lines of bytes
    // the rows write stay in cache for the next columns, which write
    // beside them. 32 rows of a column at a time go through passes
    // that vectorise (no look-ups, branches or saturating casts): the
    // noise (a 32-bit hash), then exposure, gamma ([`display_level`]),
    // noise and rounding ([`round_small`]) over its channels; then each
    // row takes its 8 columns' bytes, 24 side by side (a column at a
    // time wrote 3 bytes to each of 32 lines: measured 7 % of a frame
    // slower; 4 columns at a time were as fast as 8, 16 slower).
    const TILE: usize = 32;
    const COLS: usize = 8;
    let mut noise = [0f32; 3 * TILE];
    let mut bytes = [[0u8; 3 * TILE]; COLS];
    for i0 in (0..w).step_by(COLS) {
        let i1 = (i0 + COLS).min(w);
        for r0 in (0..h).step_by(TILE) {
            let r1 = (r0 + TILE).min(h);
            let n = 3 * (r1 - r0);
            for (i, bytes) in (i0..i1).zip(bytes.iter_mut()) {
                let column = rgb[i * h + r0..i * h + r1].as_flattened();
                for (r, z) in (r0..r1).zip(noise.chunks_exact_mut(3)) {
                    z.fill(pixel_noise(noise_seed, r * w + i) * sigma);
                }
                for ((b, &v), &z) in bytes[..n].iter_mut().zip(column).zip(&noise[..n]) {
                    let d = display_level((v * exposure).clamp(0.0, 1.0));
                    *b = round_small((d + z).clamp(0.0, 255.0)) as u8;
                }
            }
            for r in r0..r1 {
                let k = 3 * (r * w + i0);
                let q = 3 * (r - r0);
                for (p, bytes) in out[k..k + 3 * (i1 - i0)].chunks_exact_mut(3).zip(&bytes) {
                    p.copy_from_slice(&bytes[q..q + 3]);
                }
            }
        }
    }
}

/// Uniform noise in [-1, 1) for pixel `k` of a frame: a 32-bit integer
/// hash (Wellons' "lowbias32") of the pixel and the frame's seed (already
/// mixed, [`splitmix64`]), so it needs no generator state and any pixel's
/// value can be computed alone.
fn pixel_noise(seed: u32, k: usize) -> f32 {
    let mut x = (k as u32).wrapping_mul(0x9E37_79B9) ^ seed;
    x ^= x >> 16;
    x = x.wrapping_mul(0x7FEB_352D);
    x ^= x >> 15;
    x = x.wrapping_mul(0x846C_A68B);
    x ^= x >> 16;
    (x >> 8) as i32 as f32 / (1u32 << 23) as f32 - 1.0
}

/// SplitMix64's output mix: every bit of `z` reaches every bit out.
pub fn splitmix64(z: u64) -> u64 {
    let mut z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The terrain's bilinear surface as the column renderer samples it, in
/// `f32` and without divisions or rounding calls in the inner loop (the
/// same heights as [`Terrain::height_at`]).
struct Ground<'a> {
    t: &'a Terrain,
    x0: f32,
    y0: f32,
    inv_res: f32,
    last: f32,
}

/// A terrain sample: its height, cell and place in the cell.
struct GroundSample {
    height: f32,
    cell: usize,
    tx: f32,
    ty: f32,
}

impl<'a> Ground<'a> {
    fn new(t: &'a Terrain) -> Ground<'a> {
        Ground {
            t,
            x0: t.x0 as f32,
            y0: t.y0 as f32,
            inv_res: 1.0 / t.res as f32,
            last: (t.n - 1) as f32,
        }
    }

    fn corners(&self, cell: usize) -> [f32; 4] {
        let (h, n) = (&self.t.heights, self.t.n);
        [h[cell], h[cell + 1], h[cell + n], h[cell + n + 1]]
    }

    /// Bilinear height at a world position (clamped to the grid).
    fn at(&self, x: f32, y: f32) -> GroundSample {
        let fx = ((x - self.x0) * self.inv_res).clamp(0.0, self.last);
        let fy = ((y - self.y0) * self.inv_res).clamp(0.0, self.last);
        let n = self.t.n;
        let (ix, iy) = (self.cell_of(fx), self.cell_of(fy));
        let (tx, ty) = (fx - ix as f32, fy - iy as f32);
        let cell = iy * n + ix;
        let [h00, h10, h01, h11] = self.corners(cell);
        GroundSample {
            height: (h00 * (1.0 - tx) + h10 * tx) * (1.0 - ty) + (h01 * (1.0 - tx) + h11 * tx) * ty,
            cell,
            tx,
            ty,
        }
    }

    /// The column (or row) of the cell holding a grid coordinate clamped
    /// to `[0, last]`: non-negative, so truncation is floor, and the last
    /// node is the far corner of the last cell. (Through `u32`: from `f32`
    /// to `usize` takes a longer saturating conversion.)
    #[inline(always)]
    fn cell_of(&self, f: f32) -> usize {
        (f as u32 as usize).min(self.t.n - 2)
    }

    /// The highest terrain node, or higher, under every sample between
    /// `a` and `b` (world x, y; clamped to the grid as [`Self::at`] does).
    #[inline]
    fn max_between(&self, p: &crate::raymarch::TerrainRaycaster, a: [f32; 2], b: [f32; 2]) -> f32 {
        let cell = |u: f32, o: f32, pad: f32| {
            self.cell_of(((u - o) * self.inv_res + pad).clamp(0.0, self.last))
        };
        let (x0, x1) = (a[0].min(b[0]), a[0].max(b[0]));
        let (y0, y1) = (a[1].min(b[1]), a[1].max(b[1]));
        p.max_height_in([
            cell(x0, self.x0, -0.01),
            cell(y0, self.y0, -0.01),
            cell(x1, self.x0, 0.01),
            cell(y1, self.y0, 0.01),
        ])
    }

    /// Unit normal of the bilinear surface at a sample.
    fn normal(&self, g: &GroundSample) -> Vector {
        let [h00, h10, h01, h11] = self.corners(g.cell);
        let dzdx = ((h10 - h00) * (1.0 - g.ty) + (h11 - h01) * g.ty) * self.inv_res;
        let dzdy = ((h01 - h00) * (1.0 - g.tx) + (h11 - h10) * g.tx) * self.inv_res;
        Vector::new(-dzdx, -dzdy, 1.0).normalize()
    }

    /// Fraction of the sample in the sun: the bilinear blend of its
    /// cell's corners in `sunlit` ([`sunlit_nodes`]), 1 without a map.
    fn sunlit(&self, g: &GroundSample, sunlit: Option<&[u8]>) -> f32 {
        let Some(m) = sunlit else {
            return 1.0;
        };
        let n = self.t.n;
        let c = |k: usize| m[k] as f32;
        let (a, b) = (c(g.cell), c(g.cell + 1));
        let (d, e) = (c(g.cell + n), c(g.cell + n + 1));
        ((a * (1.0 - g.tx) + b * g.tx) * (1.0 - g.ty) + (d * (1.0 - g.tx) + e * g.tx) * g.ty)
            / 255.0
    }

    /// The surface at the grid node nearest a sample, and the road's
    /// condition there (`road` where no stretch in another lies).
    fn surface(
        &self,
        g: &GroundSample,
        road: crate::scenario::RoadCondition,
    ) -> (Surface, crate::scenario::RoadCondition) {
        let k = crate::world::nearest_corner(self.t.n, g.cell, g.tx, g.ty);
        let condition = self.t.condition.get(k).copied().flatten().unwrap_or(road);
        (self.t.surface[k], condition)
    }
}

/// Base colour (linear) of a surface: the road grey-brown (darker and
/// bluer when wet, browner when muddy, paler under loose gravel), berms
/// darker loose rock, natural ground ochre getting paler with height.
fn surface_color(s: Surface, z: f32, road: crate::scenario::RoadCondition) -> [f32; 3] {
    use crate::scenario::RoadCondition;
    match s {
        Surface::Road => match road {
            RoadCondition::Dry => [0.30, 0.27, 0.23],
            RoadCondition::Wet => [0.14, 0.14, 0.15],
            RoadCondition::Muddy => [0.20, 0.14, 0.08],
            RoadCondition::LooseGravel => [0.38, 0.34, 0.29],
        },
        Surface::Berm => [0.22, 0.18, 0.14],
        Surface::Rock => {
            let k = (z / 40.0).clamp(-0.5, 0.5);
            [0.42 + 0.1 * k, 0.30 + 0.08 * k, 0.18 + 0.08 * k]
        }
    }
}

/// The weather's airlight: the colour of the light the air scatters
/// towards the camera.
fn airlight(w: &WeatherSpec, night: bool) -> [f32; 3] {
    let c = match w.kind {
        WeatherKind::Dust => [0.55, 0.45, 0.32],
        WeatherKind::Rain => [0.5, 0.52, 0.55],
        _ => [0.72, 0.73, 0.75],
    };
    if night { c.map(|v| v * 0.005) } else { c }
}

/// The weather between the camera and what it sees, for a frame: its
/// extinction over height and its airlight.
struct Haze {
    extinction: crate::weather::Extinction,
    air: [f32; 3],
}

impl Haze {
    fn new(w: &WeatherSpec, night: bool) -> Haze {
        Haze {
            extinction: w.extinction_profile(),
            air: airlight(w, night),
        }
    }

    /// Whether the air veils anything (not in clear air or at night).
    fn any(&self) -> bool {
        self.extinction.any()
    }

    /// Koschmieder: colour `c` at `dist` attenuated by `exp(-alpha d)`,
    /// plus airlight for the rest (`h0`, `h1`: the eye's and the point's
    /// heights above the ground under the eye).
    fn fog(&self, c: [f32; 3], dist: f32, h0: f64, h1: f64) -> [f32; 3] {
        let alpha = self.extinction.mean(h0, h1);
        if alpha <= 0.0 {
            return c;
        }
        let t = (-alpha * dist as f64).exp() as f32;
        veil(c, self.air, t)
    }
}

/// `c` seen through a medium that lets `t` of it through and scatters
/// `air` in place of the rest.
fn veil(c: [f32; 3], air: [f32; 3], t: f32) -> [f32; 3] {
    [0, 1, 2].map(|i| c[i] * t + air[i] * (1.0 - t))
}

/// Bright, slanted streaks scattered over the image.
fn rain_streaks(rgb: &mut [[f32; 3]], w: usize, h: usize, intensity: f64, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5241_494e);
    let n = (intensity * (w * h) as f64 / 400.0) as usize;
    let len = (h / 40).max(3);
    for _ in 0..n {
        let (x, y) = (rng.random_range(0..w), rng.random_range(0..h));
        for k in 0..len {
            let (px, py) = (x + k / 4, y + k);
            if px < w && py < h {
                // Column-major, as in `render`.
                let c = &mut rgb[px * h + py];
                *c = c.map(|v| v * 0.6 + 0.35);
            }
        }
    }
}

/// Samples the ground's march tries to skip at a time.
const SKIP_RUN: usize = 16;
/// Height added to a run's highest node against rounding (m): the
/// bilinear height of a sample may round a few ulps above its cell's
/// corners.
const SKIP_MARGIN_M: f32 = 0.01;

/// Encodes a frame as JPEG (quality 85).
pub fn jpeg(frame: &Frame) -> Result<Vec<u8>, String> {
    jpeg_rgb(&frame.rgb, frame.width, frame.height)
}

/// Encodes packed row-major RGB8 pixels as JPEG (quality 85, 4:2:0, the
/// camera module's own baseline encoder).
pub fn jpeg_rgb(rgb: &[u8], width: u32, height: u32) -> Result<Vec<u8>, String> {
    jpeg::encode(rgb, width, height, JPEG_QUALITY)
}

/// The cameras' JPEG quality.
const JPEG_QUALITY: u8 = 85;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::{ObstacleKind, ObstacleSpec, Scenario, TrafficSpec};
    use crate::sim::Simulation;

    fn cam(id: &str, yaw: f64, w: u32, h: u32, hfov: f64) -> CameraSpec {
        CameraSpec {
            id: id.into(),
            mount_xyz: [9.0, 0.0, 4.0],
            mount_rpy_deg: [0.0, 0.0, yaw],
            width: w,
            height: h,
            hfov_deg: hfov,
            rate_hz: 2.0,
            format: "jpeg".into(),
            distortion: [0.0; 5],
        }
    }

    #[test]
    fn points_on_the_axis_and_at_the_field_edge_project_where_k_says() {
        let ego = Pose::from_parts(
            Vector::new(10.0, -5.0, 100.0),
            Rotation::from_rotation_z(0.7),
        );
        for (k, yaw) in [0.0, 60.0, 120.0, 180.0, -120.0, -60.0]
            .into_iter()
            .enumerate()
        {
            let c = Camera::new(cam(&format!("c{k}"), yaw, 1920, 1080, 70.0)).expect("pinhole");
            let world_from_cam = ego * c.mount;
            let axis = world_from_cam * Vector::new(0.0, 0.0, 50.0);
            let [u, v] = c.project(&ego, axis).expect("in front");
            assert!(
                (u - 959.5).abs() < 1e-2 && (v - 539.5).abs() < 1e-2,
                "{u} {v}"
            );
            // Half the field of view to the right: the far edge of the last column.
            let half = (35.0f32).to_radians();
            let edge = world_from_cam * Vector::new(50.0 * half.tan(), 0.0, 50.0);
            let [u, _] = c.project(&ego, edge).expect("in front");
            assert!((u - 1919.5).abs() < 1e-2, "{u}");
            // The body's x axis is the optical z: yaw turns the view.
            let body_fwd =
                ego.rotation * Rotation::from_rotation_z((yaw as f32).to_radians()) * Vector::X;
            let ahead = world_from_cam.translation + body_fwd * 30.0;
            let [u, v] = c.project(&ego, ahead).expect("in front");
            assert!(
                (u - 959.5).abs() < 1e-2 && (v - 539.5).abs() < 1e-2,
                "yaw {yaw}: {u} {v}"
            );
            assert!(
                c.project(&ego, world_from_cam.translation - body_fwd * 30.0)
                    .is_none()
            );
        }
    }

    fn truck_ahead(distortion: [f64; 5]) -> Simulation {
        let mut scn = Scenario::load("haul-road-short").expect("builtin");
        scn.traffic = TrafficSpec::default();
        for l in &mut scn.lidar {
            l.columns = 512;
        }
        scn.obstacle = vec![ObstacleSpec {
            kind: ObstacleKind::BrokenDownTruck,
            s_m: 45.0,
            lateral_m: -7.0,
        }];
        scn.camera = vec![CameraSpec {
            distortion,
            ..cam("front", 0.0, 640, 360, 90.0)
        }];
        Simulation::new(scn, 3).expect("world")
    }

    /// The ground's march skipping runs of samples that cannot show (with
    /// the terrain's max-height pyramid) draws the frame it draws looking
    /// every sample up: on the full suite's terrain (a bench road in a
    /// pit, hidden ground behind berms and crests) all around, from level
    /// cameras and cameras pitched up and down.
    #[test]
    fn skipping_the_hidden_ground_draws_the_same_frame() {
        let sim = Simulation::new(Scenario::load("haul-road-full-suite").expect("builtin"), 7)
            .expect("world");
        let (light, weather) = (LightSpec::default(), WeatherSpec::default());
        for (yaw, pitch) in [
            (0.0, 0.0),
            (60.0, 0.0),
            (120.0, 0.0),
            (180.0, 0.0),
            (240.0, 10.0),
            (300.0, -10.0),
        ] {
            let camera = Camera::new(CameraSpec {
                mount_rpy_deg: [0.0, pitch, yaw],
                ..cam("c", 0.0, 480, 270, 70.0)
            })
            .expect("pinhole");
            let frame = |terrain_max| {
                camera.render(&Scene {
                    road: crate::scenario::RoadCondition::default(),
                    terrain: &sim.world.terrain,
                    boxes: &[],
                    unseen: &[],
                    weather: &weather,
                    world_from_ego: sim.ego_pose(),
                    noise_seed: 1,
                    light: &light,
                    sunlit: None,
                    episode_seed: 1,
                    time_s: 0.0,
                    plumes: &[],
                    terrain_max,
                })
            };
            let (every, skipping) = (frame(None), frame(Some(&sim.terrain_caster)));
            assert!(
                every.rgb == skipping.rgb,
                "yaw {yaw}, pitch {pitch}: the pixels differ"
            );
            let bits = |f: &Frame| f.depth.iter().map(|d| d.to_bits()).collect::<Vec<_>>();
            assert!(
                bits(&every) == bits(&skipping),
                "yaw {yaw}, pitch {pitch}: the depths differ"
            );
        }
    }

    /// A frame drawn in the buffers of another camera's frame handed back
    /// ([`Simulation::recycle`]: another size, another view) is the frame
    /// drawn fresh, through a pinhole and a barrel lens.
    #[test]
    fn a_frame_drawn_in_a_recycled_frame_is_the_fresh_frame() {
        for d in [[0.0; 5], [-0.25, 0.06, 0.0, 0.0, 0.0]] {
            let mut sim = truck_ahead(d);
            sim.scenario.camera.push(cam("back", 180.0, 480, 270, 70.0));
            sim.cameras = sim
                .scenario
                .camera
                .iter()
                .map(|s| Camera::new(s.clone()).expect("camera"))
                .collect();
            let fresh = sim.render_cameras(&[0], false).pop().expect("frame").frame;
            let back = sim.render_cameras(&[1], false).pop().expect("frame").frame;
            assert_ne!(back.rgb.len(), fresh.rgb.len());
            sim.recycle(back);
            let again = sim.render_cameras(&[0], false).pop().expect("frame").frame;
            assert!(
                again.rgb == fresh.rgb,
                "{d:?}: pixels of the back view left"
            );
            assert!(
                again.depth == fresh.depth,
                "{d:?}: depths of the back view left"
            );
        }
    }

    /// LiDAR points on a broken-down truck's parts that the camera sees
    /// land on the truck's pixels (its red paint or its dark tyres, frame
    /// and glass) at their depth: through a pinhole lens, a barrel lens
    /// and a pincushion lens.
    #[test]
    fn lidar_points_on_a_truck_project_onto_its_pixels() {
        for d in [
            [0.0; 5],
            [-0.25, 0.07, 0.001, -0.001, 0.0],
            [0.12, 0.0, 0.0, 0.0, 0.0],
        ] {
            lidar_points_on_a_truck_project_onto_its_pixels_with(d);
        }
    }

    fn lidar_points_on_a_truck_project_onto_its_pixels_with(distortion: [f64; 5]) {
        let mut sim = truck_ahead(distortion);
        let frame = sim.render_cameras(&[0], false).pop().expect("frame").frame;
        let sweeps = sim.initial_sweeps();
        let truck = sim.traffic.agents[0].clone();
        let parts = crate::traffic::machine_parts(truck.kind, truck.loaded);
        let shape = crate::traffic::shape::compound(&parts);
        let ego = sim.ego_pose();
        // The camera in the truck's frame.
        let eye = truck.pose.inverse() * (ego * sim.cameras[0].mount).translation;
        let world_from_lidar = ego * sim.lidars[0].mount;
        let (mut on, mut red, mut deep) = (0, 0, 0);
        for (p, _) in crate::lidar::unpack(&sweeps[0].data) {
            let w = world_from_lidar * Vector::new(p[0], p[1], p[2]);
            let l = truck.pose.inverse() * w;
            // Points on the truck's parts (not on the ground under it).
            let on_part = parts
                .iter()
                .any(|q| (0..3).all(|k| (l[k] - q.centre[k]).abs() <= q.half[k] + 0.05));
            if !on_part {
                continue;
            }
            // And that the camera sees: the LiDARs ride higher and see the
            // tops of the dump body and canopy, which the cameras do not.
            let to = l - eye;
            let dist = to.length();
            if shape
                .cast_ray(&Pose::IDENTITY, &Ray::new(eye, to / dist), dist, true)
                .is_some_and(|t| t < dist - 0.1)
            {
                continue;
            }
            let Some([u, v]) = sim.cameras[0].project(&ego, w) else {
                continue;
            };
            let (i, j) = (u.round() as i64, v.round() as i64);
            if i < 0 || j < 0 || i >= 640 || j >= 360 {
                continue;
            }
            on += 1;
            // The frame's depth there is the point's optical depth.
            let q = (ego * sim.cameras[0].mount).inverse() * w;
            if (frame.depth(i as u32, j as u32) - q.z).abs() < 0.5 {
                deep += 1;
            }
            let k = (j as usize * 640 + i as usize) * 3;
            let (r, g, b) = (
                frame.rgb[k] as f32,
                frame.rgb[k + 1] as f32,
                frame.rgb[k + 2] as f32,
            );
            // The truck's red paint, or its dark tyres, frame and glass.
            if (r > 1.5 * g && r > 1.5 * b) || r.max(g).max(b) < 70.0 {
                red += 1;
            }
        }
        assert!(on > 100, "{distortion:?}: {on} truck points in view");
        assert!(
            red as f32 >= 0.95 * on as f32,
            "{distortion:?}: {red} of {on} on the truck's pixels"
        );
        assert!(
            deep as f32 >= 0.95 * on as f32,
            "{distortion:?}: {deep} of {on} at their depth"
        );
    }

    /// The display pass compiled for AVX2 gives the bytes the baseline
    /// compilation gives, over linear values below black, above white and
    /// in between, at both noise levels.
    #[test]
    fn the_avx2_display_pass_gives_the_baseline_bytes() {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            use rand::{Rng, SeedableRng};
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
            let (w, h) = (67, 45);
            let rgb: Vec<[f32; 3]> = (0..w * h)
                .map(|_| {
                    [(); 3].map(|_| rng.random_range(-0.2..1.3f32).max(0.0) * rng.random::<f32>())
                })
                .collect();
            for sigma in [1.5 * 1.7, 5.0 * 1.7] {
                let (mut a, mut b) = (vec![0u8; w * h * 3], vec![0u8; w * h * 3]);
                display_any(&rgb, [w, h], 1.3, sigma, 77, &mut a);
                // SAFETY: the processor has AVX2.
                unsafe { display_avx2(&rgb, [w, h], 1.3, sigma, 77, &mut b) };
                assert!(a == b, "sigma {sigma}");
                assert!(a.contains(&255) && a.contains(&0));
            }
        }
    }

    /// The tiled display pass gives, pixel by pixel, the display value of
    /// the linear pixel at the same place: on a frame whose sides are not
    /// whole tiles.
    #[test]
    fn the_display_pass_puts_each_pixel_where_it_belongs() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let (w, h) = (29, 71);
        let rgb: Vec<[f32; 3]> = (0..w * h)
            .map(|_| [(); 3].map(|_| rng.random::<f32>()))
            .collect();
        let (exposure, sigma, seed) = (1.1, 2.5, 5);
        let mut out = vec![0u8; w * h * 3];
        display_any(&rgb, [w, h], exposure, sigma, seed, &mut out);
        for r in 0..h {
            for i in 0..w {
                let z = pixel_noise(seed, r * w + i) * sigma;
                for c in 0..3 {
                    let v = rgb[i * h + r][c];
                    let d = display_level((v * exposure).clamp(0.0, 1.0));
                    let want = round_small((d + z).clamp(0.0, 255.0)) as u8;
                    assert_eq!(
                        out[3 * (r * w + i) + c],
                        want,
                        "pixel ({i}, {r}) channel {c}"
                    );
                }
            }
        }
    }

    #[test]
    fn display_levels_are_within_a_third_of_a_level_of_powf() {
        let mut worst = 0.0f32;
        for k in 0..=1_000_000 {
            let v = k as f32 / 1_000_000.0;
            let exact = v.powf(1.0 / 2.2) * 255.0;
            let err = (display_level(v) - exact).abs();
            assert!(err <= 0.3, "{v}: {} vs {exact}", display_level(v));
            worst = worst.max(err);
        }
        // The fit's error, not a looser bound than it needs.
        assert!(worst > 0.2, "{worst}");
    }

    #[test]
    fn round_small_rounds_to_the_nearest_ties_to_even() {
        let mut x = 0.0f32;
        while x < 4_200_000.0 {
            for v in [x, x + 0.25, x + 0.5, x + 0.75, x + 0.999] {
                assert_eq!(round_small(v), v.round_ties_even() as u32, "{v}");
            }
            x = (x * 1.01).max(x + 1.0);
        }
        assert_eq!(round_small(255.0), 255);
        assert_eq!(round_small(0.0), 0);
    }

    #[test]
    fn pixel_noise_is_uniform_on_minus_one_to_one_and_follows_the_seed() {
        let n = 200_000;
        let xs: Vec<f32> = (0..n).map(|k| pixel_noise(42, k)).collect();
        assert!(xs.iter().all(|x| (-1.0..1.0).contains(x)));
        let mean = xs.iter().sum::<f32>() / n as f32;
        assert!(mean.abs() < 0.01, "mean {mean}");
        // Ten equal bins get 10 % each within 0.5 %.
        let mut bins = [0usize; 10];
        for x in &xs {
            bins[((x + 1.0) * 5.0) as usize] += 1;
        }
        for b in bins {
            assert!((b as f32 / n as f32 - 0.1).abs() < 0.005, "{bins:?}");
        }
        assert_eq!(pixel_noise(42, 7), pixel_noise(42, 7));
        assert_ne!(pixel_noise(42, 7), pixel_noise(43, 7));
        assert_ne!(pixel_noise(42, 7), pixel_noise(42, 8));
    }

    fn stats(f: &Frame) -> (f32, f32) {
        let lum: Vec<f32> = f
            .rgb
            .chunks(3)
            .map(|c| 0.3 * c[0] as f32 + 0.59 * c[1] as f32 + 0.11 * c[2] as f32)
            .collect();
        let mean = lum.iter().sum::<f32>() / lum.len() as f32;
        let var = lum.iter().map(|l| (l - mean).powi(2)).sum::<f32>() / lum.len() as f32;
        (mean, var.sqrt())
    }

    #[test]
    fn fog_lowers_contrast_night_darkens_and_headlights_light_the_road() {
        let mut sim = truck_ahead([0.0; 5]);
        let clear = sim.render_cameras(&[0], false).pop().expect("frame").frame;
        sim.scenario.weather = WeatherSpec {
            kind: WeatherKind::Fog,
            intensity: 0.8,
        };
        let fogged = sim.render_cameras(&[0], false).pop().expect("frame").frame;
        sim.scenario.weather = WeatherSpec {
            kind: WeatherKind::Night,
            intensity: 1.0,
        };
        let night = sim.render_cameras(&[0], false).pop().expect("frame").frame;
        if let Ok(dir) = std::env::var("MINELOOP_DUMP") {
            for (name, f) in [("clear", &clear), ("fog", &fogged), ("night", &night)] {
                let path = std::path::Path::new(&dir).join(format!("{name}.jpg"));
                std::fs::write(path, jpeg(f).expect("jpeg")).expect("write");
            }
        }
        let (mc, sc) = stats(&clear);
        let (_, sf) = stats(&fogged);
        let (mn, _) = stats(&night);
        assert!(sf < 0.6 * sc, "contrast clear {sc} fog {sf}");
        assert!(mn < 0.25 * mc, "brightness clear {mc} night {mn}");
        // Road just ahead, centre bottom, against the dark sides.
        let patch = |f: &Frame, x0: usize, y0: usize| {
            let mut s = 0.0;
            for y in y0..y0 + 20 {
                for x in x0..x0 + 40 {
                    s += f.rgb[(y * 640 + x) * 3] as f32;
                }
            }
            s / 800.0
        };
        let centre = patch(&night, 300, 330);
        let corner = patch(&night, 0, 330);
        assert!(
            centre > 2.0 * corner + 5.0,
            "headlights {centre} vs {corner}"
        );
        // Same seed, same frame.
        let again = sim.render_cameras(&[0], false).pop().expect("frame").frame;
        assert_eq!(night.rgb, again.rgb);
    }

    /// A flat plain with a 10 m ridge along the y axis (|x| <= 1 m).
    fn ridge() -> Terrain {
        let n = 201;
        let heights = (0..n * n)
            .map(|i| {
                if ((i % n) as i64 - 100).abs() <= 1 {
                    10.0
                } else {
                    0.0
                }
            })
            .collect();
        Terrain {
            n,
            res: 1.0,
            x0: -100.0,
            y0: -100.0,
            heights,
            surface: vec![Surface::Rock; n * n],
            condition: Vec::new(),
        }
    }

    /// A sun 20 degrees up in the west.
    fn low_western_sun() -> LightSpec {
        LightSpec {
            sun_elevation_deg: 20.0,
            sun_azimuth_deg: 270.0,
            variation: 0.0,
        }
    }

    #[test]
    fn the_default_sun_stands_north_west_forty_degrees_up() {
        let d = LightSpec::default().sun_direction();
        for (a, b) in d.iter().zip([-0.542, 0.542, 0.643]) {
            assert!((a - b).abs() < 1e-3, "{d:?}");
        }
        let east = LightSpec {
            sun_azimuth_deg: 90.0,
            sun_elevation_deg: 0.0,
            ..LightSpec::default()
        };
        let d = east.sun_direction();
        assert!((d[0] - 1.0).abs() < 1e-9 && d[1].abs() < 1e-9 && d[2].abs() < 1e-9);
    }

    /// A low sun from the west leaves the ground east of a 10 m ridge in
    /// shadow for 10 / tan(20 degrees) = 27.5 m, and lights the rest.
    #[test]
    fn a_ridge_shadows_the_ground_behind_it_as_far_as_the_sun_says() {
        let t = ridge();
        let caster = TerrainRaycaster::new(&t);
        let light = low_western_sun();
        let clear = WeatherSpec::default();
        let lit = sunlit_nodes(&t, &caster, &clear, &light, 2).expect("day");
        for iy in [20, 100, 180] {
            for ix in 0..t.n {
                let x = ix as f64 - 100.0;
                let v = lit[iy * t.n + ix];
                if (2.0..=26.0).contains(&x) {
                    assert_eq!(v, 0, "x {x}: lit behind the ridge");
                } else if !(-1.5..=29.5).contains(&x) {
                    assert_eq!(v, 255, "x {x}: in shadow");
                }
            }
        }
        // The same on one thread; none at night.
        assert_eq!(
            sunlit_nodes(&t, &caster, &clear, &light, 1).expect("day"),
            lit
        );
        let night = WeatherSpec {
            kind: WeatherKind::Night,
            intensity: 1.0,
        };
        assert!(sunlit_nodes(&t, &caster, &night, &light, 2).is_none());
    }

    /// A frame drawn over a reused linear image, into the buffers of a
    /// spare frame, is the frame drawn fresh: every pixel and its depth
    /// are drawn again (the sky rows of one view are ground in the other).
    #[test]
    fn rendering_into_a_used_scratch_image_and_frame_gives_the_fresh_frame() {
        let t = ridge();
        let light = low_western_sun();
        let weather = WeatherSpec::default();
        let scene = |world_from_ego: Pose| Scene {
            road: crate::scenario::RoadCondition::default(),
            terrain: &t,
            boxes: &[],
            unseen: &[],
            weather: &weather,
            world_from_ego,
            noise_seed: 3,
            light: &light,
            sunlit: None,
            episode_seed: 5,
            time_s: 0.0,
            plumes: &[],
            terrain_max: None,
        };
        let cam = ridge_camera();
        let at = Pose::from_translation(Vector::from_array(RIDGE_EGO));
        // Nose down towards the ground, then level.
        let down = at * Pose::from_parts(Vector::ZERO, Rotation::from_rotation_y(0.5));
        let mut scratch = Vec::new();
        let first = cam.render_with(&scene(down), &mut scratch, None);
        assert_eq!(scratch.len(), (cam.spec.width * cam.spec.height) as usize);
        let fresh = cam.render(&scene(at));
        assert_ne!(first.rgb, fresh.rgb);
        let sky = |f: &Frame| f.depth.iter().filter(|d| d.is_infinite()).count();
        assert!(sky(&fresh) > sky(&first), "the level view sees more sky");
        let again = cam.render_with(&scene(at), &mut scratch, Some(first));
        assert!(
            again.rgb == fresh.rgb,
            "the reused image left pixels of the first view"
        );
        assert!(
            again.depth == fresh.depth,
            "the reused depth left depths of the first view"
        );
    }

    fn ridge_frame(
        light: &LightSpec,
        sunlit: Option<&[u8]>,
        noise_seed: u64,
        time_s: f64,
    ) -> Frame {
        ridge_scene(
            light,
            sunlit,
            noise_seed,
            time_s,
            &WeatherSpec::default(),
            &[],
            &[],
            &[],
        )
    }

    /// The ridge scenes' camera: 320 x 180, 90 degrees, 3 m up on an ego
    /// at x = 3 ([`RIDGE_EGO`]), looking east.
    fn ridge_camera() -> Camera {
        Camera::new(CameraSpec {
            mount_xyz: [0.0, 0.0, 3.0],
            ..cam("east", 0.0, 320, 180, 90.0)
        })
        .expect("pinhole")
    }

    const RIDGE_EGO: [f32; 3] = [3.0, 0.0, 0.0];

    /// A 320 x 180 camera 3 m up at x = 3, looking east over the ridge's
    /// plain.
    #[allow(clippy::too_many_arguments)]
    fn ridge_scene(
        light: &LightSpec,
        sunlit: Option<&[u8]>,
        noise_seed: u64,
        time_s: f64,
        weather: &WeatherSpec,
        boxes: &[DrawBox],
        unseen: &[DrawBox],
        plumes: &[Plume],
    ) -> Frame {
        let t = ridge();
        ridge_camera().render(&Scene {
            road: crate::scenario::RoadCondition::default(),
            terrain: &t,
            boxes,
            unseen,
            weather,
            world_from_ego: Pose::from_translation(Vector::from_array(RIDGE_EGO)),
            noise_seed,
            light,
            sunlit,
            episode_seed: 5,
            time_s,
            plumes,
            terrain_max: None,
        })
    }

    /// A dust plume 30 m ahead veils what lies behind it towards the
    /// dust's airlight, leaves a machine in front of it and the image
    /// away from it untouched.
    #[test]
    fn a_dust_plume_veils_what_is_behind_it_only() {
        let dust = WeatherSpec {
            kind: WeatherKind::Dust,
            intensity: 0.0,
        };
        let machine = [DrawBox {
            pose: Pose::from_translation(Vector::new(13.0, 0.0, 2.0)),
            half: [1.0, 1.0, 1.0],
            color: [0.6, 0.4, 0.05],
        }];
        let plume = [Plume {
            centre: [33.0, 0.0, 3.0],
            radius: 8.0,
            extinction: 0.25,
        }];
        let light = LightSpec::default();
        let open = ridge_scene(&light, None, 1, 0.0, &dust, &machine, &[], &[]);
        let veiled = ridge_scene(&light, None, 1, 0.0, &dust, &machine, &[], &plume);
        // Just above the horizon, through the plume's middle (a 16 m
        // chord: 2 % of the sky gets through).
        let air = airlight(&dust, false).map(|v| v.powf(1.0 / 2.2) * 255.0);
        let (a, b) = (pixel(&open, 160, 80), pixel(&veiled, 160, 80));
        for c in 0..3 {
            assert!(
                (b[c] - air[c]).abs() < 10.0,
                "veiled {b:?} vs airlight {air:?}"
            );
        }
        assert!(
            (a[2] - air[2]).abs() > 30.0,
            "the open sky {a:?} is not airlight {air:?}"
        );
        // The machine 10 m ahead, in front of the plume, and the left edge
        // of the image, far from it, are the same.
        assert_eq!(pixel(&open, 160, 100), pixel(&veiled, 160, 100));
        for r in 0..180 {
            for i in 0..90 {
                assert_eq!(pixel(&open, i, r), pixel(&veiled, i, r), "pixel {i}, {r}");
            }
        }
    }

    /// A stretch of muddy road (`Terrain::condition`) renders browner than
    /// the same road dry, and the dry road before it is untouched.
    #[test]
    fn a_muddy_stretch_of_road_renders_browner_than_the_dry_road() {
        use crate::scenario::RoadCondition;
        let mut t = ridge();
        t.surface = vec![Surface::Road; t.n * t.n];
        let light = LightSpec::default();
        let weather = WeatherSpec::default();
        let render = |t: &Terrain| {
            ridge_camera().render(&Scene {
                road: RoadCondition::Dry,
                terrain: t,
                boxes: &[],
                unseen: &[],
                weather: &weather,
                world_from_ego: Pose::from_translation(Vector::from_array(RIDGE_EGO)),
                noise_seed: 1,
                light: &light,
                sunlit: None,
                episode_seed: 5,
                time_s: 0.0,
                plumes: &[],
                terrain_max: None,
            })
        };
        let dry = render(&t);
        // Mud from 25 m ahead of the camera on.
        t.condition = (0..t.n * t.n)
            .map(|k| (t.x0 + (k % t.n) as f64 * t.res >= 28.0).then_some(RoadCondition::Muddy))
            .collect();
        let mud = render(&t);
        // Red over blue in rows 95..100 (30 to 60 m ahead), on the mud.
        let ratio = |f: &Frame, rows: std::ops::Range<usize>| {
            let (mut r, mut b) = (0.0, 0.0);
            for row in rows {
                for i in 0..320 {
                    let p = pixel(f, i, row);
                    (r, b) = (r + p[0], b + p[2]);
                }
            }
            r / b
        };
        let (far_dry, far_mud) = (ratio(&dry, 95..100), ratio(&mud, 95..100));
        assert!(far_mud > 1.3 * far_dry, "mud {far_mud} vs dry {far_dry}");
        for r in 170..180 {
            for i in 0..320 {
                assert_eq!(pixel(&dry, i, r), pixel(&mud, i, r), "pixel {i}, {r}");
            }
        }
    }

    /// Looking east from just past the ridge, the ground in its shadow is
    /// darker than the same ground with the shadows left out, and the
    /// ground far off is not.
    #[test]
    fn the_ground_in_the_shadow_renders_darker() {
        let t = ridge();
        let caster = TerrainRaycaster::new(&t);
        let light = low_western_sun();
        let lit = sunlit_nodes(&t, &caster, &WeatherSpec::default(), &light, 2).expect("day");
        let shadowed = ridge_frame(&light, Some(&lit), 1, 0.0);
        let open = ridge_frame(&light, None, 1, 0.0);
        let mean_rows = |f: &Frame, rows: std::ops::Range<usize>| {
            let px: Vec<f32> = rows
                .flat_map(|r| (0..320).map(move |i| (r, i)))
                .map(|(r, i)| f.rgb[(r * 320 + i) * 3 + 1] as f32)
                .collect();
            px.iter().sum::<f32>() / px.len() as f32
        };
        // Rows 170..180 look at the ground 3.6 to 5 m ahead (x 6.6 to 8),
        // in the shadow; rows 95..100 at about 30 to 60 m ahead, past it.
        let (near_s, near_o) = (mean_rows(&shadowed, 170..180), mean_rows(&open, 170..180));
        let (far_s, far_o) = (mean_rows(&shadowed, 95..100), mean_rows(&open, 95..100));
        assert!(near_s < 0.8 * near_o, "shadow {near_s} vs open {near_o}");
        assert!((far_s - far_o).abs() < 2.0, "far {far_s} vs {far_o}");
    }

    /// With `light.variation`, frames differ in exposure and the clouds'
    /// shadows move; without it, frames differ only by their noise.
    #[test]
    fn illumination_variation_changes_exposure_and_moves_cloud_shadows() {
        let mean = |f: &Frame| f.rgb.iter().map(|&v| v as f32).sum::<f32>() / f.rgb.len() as f32;
        let spread = |light: &LightSpec| {
            let means: Vec<f32> = (1..9)
                .map(|k| mean(&ridge_frame(light, None, k, 0.0)))
                .collect();
            let max = means.iter().cloned().fold(f32::MIN, f32::max);
            let min = means.iter().cloned().fold(f32::MAX, f32::min);
            max - min
        };
        let steady = LightSpec::default();
        let varied = LightSpec {
            variation: 1.0,
            ..LightSpec::default()
        };
        assert!(spread(&steady) < 0.5, "steady light: {}", spread(&steady));
        assert!(spread(&varied) > 15.0, "varied light: {}", spread(&varied));
        // The clouds: deep shade somewhere and open sun elsewhere over two
        // kilometres, and a minute later they have moved.
        let (now, later) = (Clouds::new(5, 0.0, 1.0), Clouds::new(5, 60.0, 1.0));
        let grid: Vec<(f32, f32)> = (0..40)
            .flat_map(|i| {
                (0..40).map(move |j| (i as f32 * 50.0 - 1000.0, j as f32 * 50.0 - 1000.0))
            })
            .collect();
        let suns: Vec<f32> = grid.iter().map(|&(x, y)| now.sun_at(x, y)).collect();
        assert!(suns.iter().any(|&v| v < 0.4) && suns.iter().any(|&v| v > 0.99));
        assert!(suns.iter().all(|&v| (0.3 - 1e-6..=1.0).contains(&v)));
        let moved = grid
            .iter()
            .zip(&suns)
            .filter(|&(&(x, y), &v)| (later.sun_at(x, y) - v).abs() > 0.2)
            .count();
        assert!(moved > 100, "{moved} of 1600 points changed");
    }

    fn pixel(f: &Frame, i: usize, r: usize) -> [f32; 3] {
        let k = (r * f.width as usize + i) * 3;
        [f.rgb[k], f.rgb[k + 1], f.rgb[k + 2]].map(|v| v as f32)
    }

    /// The pixel of the ridge scenes' camera ([`ridge_camera`]) nearest
    /// where a world point projects.
    fn ridge_pixel(p: Vector) -> (usize, usize) {
        let ego = Pose::from_translation(Vector::from_array(RIDGE_EGO));
        let [u, v] = ridge_camera().project(&ego, p).expect("ahead");
        (u.round() as usize, v.round() as usize)
    }

    /// A sun 30 degrees up in the north.
    fn northern_sun() -> LightSpec {
        LightSpec {
            sun_elevation_deg: 30.0,
            sun_azimuth_deg: 0.0,
            variation: 0.0,
        }
    }

    /// A machine 17 m ahead and 4 m to the left, the sun 30 degrees up in
    /// the north: its shadow falls on the ground south of it, across the
    /// line of sight, and darkens it; the ground beside the shadow is
    /// untouched. The ego's box, not drawn, casts its shadow all the same.
    #[test]
    fn machines_cast_shadows_on_the_ground() {
        let light = northern_sun();
        let clear = WeatherSpec::default();
        let machine = [DrawBox {
            pose: Pose::from_translation(Vector::new(20.0, 4.0, 1.5)),
            half: [1.5, 1.0, 1.5],
            color: [0.6, 0.4, 0.05],
        }];
        let open = ridge_scene(&light, None, 1, 0.0, &clear, &[], &[], &[]);
        let drawn = ridge_scene(&light, None, 1, 0.0, &clear, &machine, &[], &[]);
        let unseen = ridge_scene(&light, None, 1, 0.0, &clear, &[], &machine, &[]);
        let at = |x: f32, y: f32, z: f32| ridge_pixel(Vector::new(x, y, z));
        // The shadow reaches 3 / tan(30) = 5.2 m south of the machine's
        // south face (y 3): y 3 to -2.2 under its 3 m length.
        let (si, sr) = at(20.0, 1.0, 0.0);
        let (bi, br) = at(20.0, -4.0, 0.0);
        let (mi, mr) = at(20.0, 4.0, 1.5);
        for f in [&drawn, &unseen] {
            let (s, o) = (pixel(f, si, sr), pixel(&open, si, sr));
            assert!(s[1] < 0.8 * o[1], "the shadow {s:?} vs open ground {o:?}");
            assert_eq!(pixel(f, bi, br), pixel(&open, bi, br), "beside the shadow");
        }
        // Drawn, the machine is there; unseen, it is not.
        assert_ne!(pixel(&drawn, mi, mr), pixel(&open, mi, mr));
        assert_eq!(pixel(&unseen, mi, mr), pixel(&open, mi, mr));
        // With the sun behind the camera (in the west) the shadow falls
        // east, behind the machine, off that ground.
        let west = LightSpec {
            sun_azimuth_deg: 270.0,
            ..light
        };
        let open_w = ridge_scene(&west, None, 1, 0.0, &clear, &[], &[], &[]);
        let drawn_w = ridge_scene(&west, None, 1, 0.0, &clear, &machine, &[], &[]);
        assert_eq!(pixel(&drawn_w, si, sr), pixel(&open_w, si, sr));
    }

    /// One machine in the shadow of a taller one beside it: the faces the
    /// sun would light are dark.
    #[test]
    fn a_machine_in_anothers_shadow_is_darker() {
        let light = northern_sun();
        let clear = WeatherSpec::default();
        let small = DrawBox {
            pose: Pose::from_translation(Vector::new(25.0, 0.0, 1.0)),
            half: [1.0, 1.0, 1.0],
            color: [0.6, 0.6, 0.6],
        };
        let tall = DrawBox {
            pose: Pose::from_translation(Vector::new(25.0, 3.5, 5.0)),
            half: [3.0, 1.0, 5.0],
            color: [0.2, 0.2, 0.2],
        };
        let alone = ridge_scene(&light, None, 1, 0.0, &clear, &[small], &[], &[]);
        let shaded = ridge_scene(&light, None, 1, 0.0, &clear, &[small, tall], &[], &[]);
        // The small box's top face, seen from 3 m up.
        let (i, r) = ridge_pixel(Vector::new(24.5, -0.3, 2.0));
        let (a, b) = (pixel(&alone, i, r), pixel(&shaded, i, r));
        assert!(b[1] < 0.8 * a[1], "in the shadow {b:?} vs in the sun {a:?}");
    }

    /// Looking east at a sun 10 degrees up in the east: its disc is white
    /// where it projects and the sky around it brighter than where the sun
    /// stands 90 degrees away; a sun on the horizon reddens the horizon
    /// on its side; in fog the disc is gone but the haze glows towards it.
    #[test]
    fn the_sky_follows_the_sun() {
        let sun = |elevation: f64, azimuth: f64| LightSpec {
            sun_elevation_deg: elevation,
            sun_azimuth_deg: azimuth,
            variation: 0.0,
        };
        let clear = WeatherSpec::default();
        let frame = |l: &LightSpec, w: &WeatherSpec| ridge_scene(l, None, 1, 0.0, w, &[], &[], &[]);
        let east = frame(&sun(10.0, 90.0), &clear);
        let north = frame(&sun(10.0, 0.0), &clear);
        let eye = Vector::from_array(RIDGE_EGO) + ridge_camera().mount.translation;
        let towards = Vector::from_array(sun(10.0, 90.0).sun_direction().map(|v| v as f32));
        let (i, r) = ridge_pixel(eye + towards * 1000.0);
        assert!(
            pixel(&east, i, r).iter().all(|&c| c > 245.0),
            "{:?}",
            pixel(&east, i, r)
        );
        assert!(
            pixel(&north, i, r)[2] < 245.0,
            "no sun there: {:?}",
            pixel(&north, i, r)
        );
        // 8 degrees from the sun, and the same pixel with it 90 degrees off.
        let (near, far) = (pixel(&east, i, r - 23), pixel(&north, i, r - 23));
        assert!(
            near[1] > far[1] + 20.0,
            "beside the sun {near:?} vs away {far:?}"
        );
        // A low sun reddens the horizon on its side: red over blue just
        // above the horizon, 30 degrees from the sun, against a high sun.
        let low = frame(&sun(1.0, 90.0), &clear);
        let high = frame(&sun(60.0, 90.0), &clear);
        let ratio = |f: &Frame| {
            let p = pixel(f, 60, 86);
            p[0] / p[2]
        };
        assert!(
            ratio(&low) > ratio(&high) + 0.1,
            "{} vs {}",
            ratio(&low),
            ratio(&high)
        );
        // In fog: no disc, a brighter haze towards the sun than away.
        let fog = WeatherSpec {
            kind: WeatherKind::Fog,
            intensity: 0.6,
        };
        let (f_east, f_north) = (frame(&sun(10.0, 90.0), &fog), frame(&sun(10.0, 0.0), &fog));
        let (at_sun, beside) = (pixel(&f_east, i, r), pixel(&f_east, i, r - 5));
        assert!(
            (at_sun[1] - beside[1]).abs() < 6.0,
            "a disc through the fog: {at_sun:?} against {beside:?} 2 degrees off"
        );
        let (near, far) = (pixel(&f_east, i, r - 23), pixel(&f_north, i, r - 23));
        assert!(
            near[1] > far[1] + 5.0,
            "the haze beside the sun {near:?} vs away {far:?}"
        );
    }
}
