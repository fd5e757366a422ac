//! The nuScenes tables and data files. Layout, as the devkit expects it:
//!
//! ```text
//! OUT/v1.0-<name>/{attribute,calibrated_sensor,category,ego_pose,instance,
//!                  log,map,sample,sample_annotation,sample_data,scene,
//!                  sensor,visibility}.json
//! OUT/samples/<CHANNEL>/<scene>__<CHANNEL>__<timestamp>.{pcd.bin,jpg}
//! OUT/sweeps/<CHANNEL>/...                  (LiDAR between keyframes)
//! OUT/maps/<token>.png                      (drivable area, 0.1 m a pixel)
//! ```
//!
//! Channels are the simulator's sensor ids in capitals (`LIDAR_TOP`,
//! `CAM_FRONT`). Keyframes are the simulator's (2 Hz); the LiDAR sweeps
//! between them are sweeps. Points are `x, y, z, intensity, ring` float32
//! in the sensor frame, as nuScenes' `.pcd.bin`. Sizes are width, length,
//! height; quaternions w, x, y, z; timestamps microseconds.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use mineloop_protocol::v1::{AgentActivity, AgentKind, AgentState};
use serde::Serialize;

use super::geom::{Pose, rotate};
use super::log::{Payload, SceneLog};
use super::stats::Stats;
use super::{ExportError, global_offset, io, timestamp_us, token, world_of};

/// Agents farther than this from the ego (horizontally) are not annotated.
pub const ANNOTATION_RANGE_M: f64 = 150.0;

/// The categories: every machine class of the simulator's occupancy
/// classes, with the agent kinds that map to them.
const CATEGORIES: [(&str, &str); 7] = [
    (
        "vehicle.haul_truck",
        "Rigid-frame haul truck, 100 to 240 t class.",
    ),
    ("vehicle.excavator", "Excavator or face shovel."),
    ("vehicle.wheel_loader", "Wheel loader."),
    ("vehicle.light", "Light vehicle (pickup)."),
    (
        "static_object.boulder",
        "Boulder or fallen material on the road.",
    ),
    (
        "static_object.broken_down_truck",
        "A haul truck stopped on the road for good.",
    ),
    (
        "movable_object.trafficcone",
        "A traffic cone marking a work zone (nuScenes' own category).",
    ),
];

const ATTRIBUTES: [(&str, &str); 4] = [
    ("vehicle.moving", "The vehicle is moving."),
    (
        "vehicle.stopped",
        "The vehicle is stopped for now (queuing, yielding), driver present.",
    ),
    (
        "vehicle.parked",
        "The vehicle is stopped and will not move.",
    ),
    ("vehicle.loaded", "The haul truck carries a payload."),
];

/// Visibility levels: the fraction of a box's faces turned towards the
/// ego's first sensor that are in its line of sight (see
/// [`visible_fraction`]).
const VISIBILITY: [(&str, &str, &str); 4] = [
    (
        "1",
        "v0-40",
        "0 to 40 % of the box is in the sensor's line of sight",
    ),
    (
        "2",
        "v40-60",
        "40 to 60 % of the box is in the sensor's line of sight",
    ),
    (
        "3",
        "v60-80",
        "60 to 80 % of the box is in the sensor's line of sight",
    ),
    (
        "4",
        "v80-100",
        "80 to 100 % of the box is in the sensor's line of sight",
    ),
];

#[derive(Serialize)]
struct Category {
    token: String,
    name: String,
    description: String,
    index: usize,
}

#[derive(Serialize)]
struct Attribute {
    token: String,
    name: String,
    description: String,
}

#[derive(Serialize)]
struct Visibility {
    token: String,
    level: String,
    description: String,
}

#[derive(Serialize)]
struct Sensor {
    token: String,
    channel: String,
    modality: String,
}

#[derive(Serialize)]
struct CalibratedSensor {
    token: String,
    sensor_token: String,
    translation: [f64; 3],
    rotation: [f64; 4],
    camera_intrinsic: Vec<[f64; 3]>,
}

#[derive(Serialize)]
struct EgoPose {
    token: String,
    timestamp: i64,
    rotation: [f64; 4],
    translation: [f64; 3],
}

#[derive(Serialize)]
struct Log {
    token: String,
    logfile: String,
    vehicle: String,
    date_captured: String,
    location: String,
}

#[derive(Serialize)]
struct Map {
    token: String,
    log_tokens: Vec<String>,
    category: String,
    filename: String,
}

#[derive(Serialize)]
struct Scene {
    token: String,
    log_token: String,
    nbr_samples: usize,
    first_sample_token: String,
    last_sample_token: String,
    name: String,
    description: String,
}

#[derive(Serialize)]
struct Sample {
    token: String,
    timestamp: i64,
    prev: String,
    next: String,
    scene_token: String,
}

#[derive(Serialize)]
struct SampleData {
    token: String,
    sample_token: String,
    ego_pose_token: String,
    calibrated_sensor_token: String,
    timestamp: i64,
    fileformat: String,
    is_key_frame: bool,
    height: u32,
    width: u32,
    filename: String,
    prev: String,
    next: String,
}

#[derive(Serialize)]
struct Instance {
    token: String,
    category_token: String,
    nbr_annotations: usize,
    first_annotation_token: String,
    last_annotation_token: String,
}

#[derive(Serialize)]
struct SampleAnnotation {
    token: String,
    sample_token: String,
    instance_token: String,
    visibility_token: String,
    attribute_tokens: Vec<String>,
    translation: [f64; 3],
    size: [f64; 3],
    rotation: [f64; 4],
    prev: String,
    next: String,
    num_lidar_pts: u32,
    num_radar_pts: u32,
}

/// The records of the tables: of one scene, or of the whole export.
#[derive(Default)]
pub struct Tables {
    sensor: Vec<Sensor>,
    calibrated_sensor: Vec<CalibratedSensor>,
    ego_pose: Vec<EgoPose>,
    log: Vec<Log>,
    map: Vec<Map>,
    scene: Vec<Scene>,
    sample: Vec<Sample>,
    sample_data: Vec<SampleData>,
    instance: Vec<Instance>,
    sample_annotation: Vec<SampleAnnotation>,
}

/// The tables of an export in progress.
pub struct Writer {
    version: PathBuf,
    t: Tables,
}

/// `lidar_top` -> `LIDAR_TOP`.
pub fn channel(id: &str) -> String {
    id.to_ascii_uppercase()
}

fn category_of(kind: AgentKind) -> usize {
    match kind {
        AgentKind::LightVehicle => 3,
        AgentKind::WheelLoader => 2,
        AgentKind::Boulder | AgentKind::FallenMaterial => 4,
        AgentKind::BrokenDownTruck => 5,
        AgentKind::Cone => 6,
        AgentKind::Excavator => 1,
        AgentKind::HaulTruck | AgentKind::Unspecified => 0,
    }
}

fn attributes_of(a: &AgentState) -> Vec<String> {
    let mut out = Vec::new();
    let vehicle = !matches!(
        a.kind(),
        AgentKind::Boulder | AgentKind::Cone | AgentKind::FallenMaterial
    );
    if vehicle {
        let name = match a.activity() {
            AgentActivity::Driving
            | AgentActivity::Following
            | AgentActivity::Overtaking
            | AgentActivity::Working
                if a.speed > 0.2 =>
            {
                "vehicle.moving"
            }
            AgentActivity::Static => "vehicle.parked",
            _ => "vehicle.stopped",
        };
        out.push(token(&["attribute", name]));
    }
    if a.loaded {
        out.push(token(&["attribute", "vehicle.loaded"]));
    }
    out
}

/// An agent's box in the world frame.
struct WorldBox {
    id: u32,
    pose: Pose,
    half: [f64; 3],
}

fn box_of(a: &AgentState) -> Option<WorldBox> {
    let p = a.pose?;
    let s = a.size?;
    Some(WorldBox {
        id: a.id,
        pose: Pose::from_parts(p.position, p.orientation)?,
        half: [s.x / 2.0, s.y / 2.0, s.z / 2.0],
    })
}

impl WorldBox {
    fn contains(&self, inv: &Pose, p: [f64; 3]) -> bool {
        let l = inv.apply(p);
        (0..3).all(|k| l[k].abs() <= self.half[k])
    }
}

/// Spacing of the sample points on a box's faces (m).
const FACE_SAMPLE_M: f64 = 0.5;

/// Where a ray `o + t d` (unit `d`) enters the box `(inv, half)`.
fn ray_box(inv: &Pose, half: [f64; 3], o: [f64; 3], d: [f64; 3]) -> Option<f64> {
    let lo = inv.apply(o);
    let ld = rotate(inv.q, d);
    let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
    for k in 0..3 {
        if ld[k].abs() < 1e-12 {
            if lo[k].abs() > half[k] {
                return None;
            }
        } else {
            let (a, b) = ((-half[k] - lo[k]) / ld[k], (half[k] - lo[k]) / ld[k]);
            t0 = t0.max(a.min(b));
            t1 = t1.min(a.max(b));
        }
    }
    (t0 <= t1).then_some(t0)
}

/// The visible fraction of a box from the sensor at `o`: points every
/// `FACE_SAMPLE_M` on the faces turned towards `o`, and the share of them
/// whose line of sight no other box and no terrain (`terrain(o, d, t)`:
/// the first terrain hit along the unit ray within `t`) cuts. What could be
/// seen, as nuScenes' visibility levels say, whatever the weather and the
/// sensors' sampling.
fn visible_fraction(
    o: [f64; 3],
    b: &WorldBox,
    others: &[&WorldBox],
    terrain: &dyn Fn([f64; 3], [f64; 3], f64) -> Option<f64>,
) -> f64 {
    let inv_others: Vec<(Pose, [f64; 3])> =
        others.iter().map(|x| (x.pose.inverse(), x.half)).collect();
    let (mut facing, mut visible) = (0u32, 0u32);
    let h = b.half;
    let ol = b.pose.inverse().apply(o);
    for axis in 0..3 {
        for sign in [-1.0f64, 1.0] {
            // The face at sign * h[axis] along `axis`, turned towards `o`?
            if sign * (ol[axis] - sign * h[axis]) <= 0.0 {
                continue;
            }
            let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
            let nu = ((2.0 * h[u] / FACE_SAMPLE_M).ceil() as usize).max(1);
            let nv = ((2.0 * h[v] / FACE_SAMPLE_M).ceil() as usize).max(1);
            for i in 0..nu {
                for j in 0..nv {
                    let mut p = [0.0; 3];
                    // Just off the face, so the box itself does not count.
                    p[axis] = sign * (h[axis] + 0.02);
                    p[u] = -h[u] + (i as f64 + 0.5) * 2.0 * h[u] / nu as f64;
                    p[v] = -h[v] + (j as f64 + 0.5) * 2.0 * h[v] / nv as f64;
                    let w = b.pose.apply(p);
                    let d = [w[0] - o[0], w[1] - o[1], w[2] - o[2]];
                    let dist = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                    if dist < 1e-6 {
                        continue;
                    }
                    let d = [d[0] / dist, d[1] / dist, d[2] / dist];
                    facing += 1;
                    let blocked = inv_others
                        .iter()
                        .any(|(inv, half)| ray_box(inv, *half, o, d).is_some_and(|t| t < dist))
                        || terrain(o, d, dist - 0.05).is_some();
                    visible += (!blocked) as u32;
                }
            }
        }
    }
    if facing == 0 {
        1.0
    } else {
        visible as f64 / facing as f64
    }
}

fn visibility_token(f: f64) -> &'static str {
    match f {
        f if f < 0.4 => "1",
        f if f < 0.6 => "2",
        f if f < 0.8 => "3",
        _ => "4",
    }
}

impl Writer {
    /// A writer into `out` for `v1.0-<name>`.
    pub fn new(out: &Path, name: &str) -> Result<Writer, ExportError> {
        let version = out.join(format!("v1.0-{name}"));
        for d in [
            &version,
            &out.join("samples"),
            &out.join("sweeps"),
            &out.join("maps"),
        ] {
            std::fs::create_dir_all(d).map_err(io(d))?;
        }
        Ok(Writer {
            version,
            t: Tables::default(),
        })
    }

    /// Appends a scene's records (scenes in export order): a sensor or a
    /// map that another scene has is listed once.
    pub fn add(&mut self, s: Tables) {
        let t = &mut self.t;
        for x in s.sensor {
            if !t.sensor.iter().any(|y| y.token == x.token) {
                t.sensor.push(x);
            }
        }
        for m in s.map {
            match t.map.iter_mut().find(|y| y.token == m.token) {
                Some(y) => y.log_tokens.extend(m.log_tokens),
                None => t.map.push(m),
            }
        }
        t.calibrated_sensor.extend(s.calibrated_sensor);
        t.ego_pose.extend(s.ego_pose);
        t.log.extend(s.log);
        t.scene.extend(s.scene);
        t.sample.extend(s.sample);
        t.sample_data.extend(s.sample_data);
        t.instance.extend(s.instance);
        t.sample_annotation.extend(s.sample_annotation);
    }
}

fn sensor(t: &mut Tables, channel: &str, modality: &str) -> String {
    let tok = token(&["sensor", channel]);
    if !t.sensor.iter().any(|s| s.token == tok) {
        t.sensor.push(Sensor {
            token: tok.clone(),
            channel: channel.to_string(),
            modality: modality.to_string(),
        });
    }
    tok
}

/// The map record of `seed`, its mask written under `root` (through a
/// temporary file, so scenes of one map on two threads do not clash).
fn map_of(
    root: &Path,
    world: &mineloop_sim::world::World,
    seed: u64,
    log_token: &str,
) -> Result<Map, ExportError> {
    let t = token(&["map", &seed.to_string()]);
    let filename = format!("maps/{t}.png");
    let path = root.join(&filename);
    if !path.is_file() {
        let tmp = root.join(format!("maps/.{t}.{:?}.png", std::thread::current().id()));
        drivable_png(world, &tmp)?;
        std::fs::rename(&tmp, &path).map_err(io(&path))?;
    }
    Ok(Map {
        token: t,
        log_tokens: vec![log_token.to_string()],
        category: "semantic_prior".into(),
        filename,
    })
}

/// Scene `k` of the export: its records, and its data files written under
/// `root`. Scenes are independent: threads make them side by side.
pub fn scene_tables(
    root: &Path,
    l: &SceneLog,
    k: usize,
    st: &mut Stats,
) -> Result<Tables, ExportError> {
    let mut tabs = Tables::default();
    {
        let name = l.scenario.name.clone();
        let world = world_of(l)?;
        let off = global_offset(&world);
        let global = |p: [f64; 3]| [p[0] + off[0], p[1] + off[1], p[2] + off[2]];
        let ts = |i: usize| timestamp_us(k, l.ticks[i].t_ns);

        let log_token = token(&["log", &name]);
        tabs.log.push(Log {
            token: log_token.clone(),
            logfile: l
                .path()
                .file_name()
                .map(|f| f.to_string_lossy().into_owned())
                .unwrap_or_default(),
            vehicle: "mineloop-ego-240t".into(),
            date_captured: date_of_scene(k),
            location: format!("mineloop-seed-{}", l.seed),
        });
        tabs.map.push(map_of(root, &world, l.seed, &log_token)?);

        // Sensors and their calibration in this scene.
        let mut cs_tokens: Vec<String> = Vec::new();
        let mut channels: Vec<String> = Vec::new();
        for m in &l.lidars {
            let ch = channel(&m.id);
            let sensor_token = sensor(&mut tabs, &ch, "lidar");
            let t = token(&["calibrated_sensor", &name, &ch]);
            tabs.calibrated_sensor.push(CalibratedSensor {
                token: t.clone(),
                sensor_token,
                translation: m.pose.t,
                rotation: m.pose.q,
                camera_intrinsic: Vec::new(),
            });
            cs_tokens.push(t);
            channels.push(ch);
        }
        for c in &l.cameras {
            let ch = channel(&c.mount.id);
            let sensor_token = sensor(&mut tabs, &ch, "camera");
            let t = token(&["calibrated_sensor", &name, &ch]);
            let kk = c.k;
            tabs.calibrated_sensor.push(CalibratedSensor {
                token: t.clone(),
                sensor_token,
                translation: c.mount.pose.t,
                rotation: c.mount.pose.q,
                camera_intrinsic: vec![
                    [kk[0], kk[1], kk[2]],
                    [kk[3], kk[4], kk[5]],
                    [kk[6], kk[7], kk[8]],
                ],
            });
            cs_tokens.push(t);
            channels.push(ch);
        }
        let n_lidar = l.lidars.len();
        for d in ["samples", "sweeps"] {
            for ch in &channels {
                let p = root.join(d).join(ch);
                std::fs::create_dir_all(&p).map_err(io(&p))?;
            }
        }

        // Samples: one per keyframe.
        let keys = l.keyframes();
        let sample_token = |i: usize| token(&["sample", &name, &l.ticks[i].tick.to_string()]);
        for (j, &i) in keys.iter().enumerate() {
            tabs.sample.push(Sample {
                token: sample_token(i),
                timestamp: ts(i),
                prev: if j > 0 {
                    sample_token(keys[j - 1])
                } else {
                    String::new()
                },
                next: keys
                    .get(j + 1)
                    .map(|&n| sample_token(n))
                    .unwrap_or_default(),
                scene_token: token(&["scene", &name]),
            });
        }
        // The sample a tick's data belong to: the keyframe at or after it
        // (the last one for data after the last keyframe).
        let mut owner = vec![0usize; l.ticks.len()];
        let mut next = keys[keys.len() - 1];
        for i in (0..l.ticks.len()).rev() {
            if l.ticks[i].keyframe {
                next = i;
            }
            owner[i] = next;
        }

        // Sample data, per channel in time order, with prev / next.
        let file_of = |i: usize, ch: usize| {
            let key = l.ticks[i].keyframe;
            let ext = if ch < n_lidar { "pcd.bin" } else { "jpg" };
            format!(
                "{}/{}/{name}__{}__{}.{ext}",
                if key { "samples" } else { "sweeps" },
                channels[ch],
                channels[ch],
                ts(i)
            )
        };
        let sd_token = |i: usize, ch: usize| {
            token(&[
                "sample_data",
                &name,
                &channels[ch],
                &l.ticks[i].tick.to_string(),
            ])
        };
        let ego_token = |i: usize| token(&["ego_pose", &name, &l.ticks[i].tick.to_string()]);
        let mut posed = vec![false; l.ticks.len()];
        for (ch, cs_token) in cs_tokens.iter().enumerate() {
            let ticks: Vec<usize> = (0..l.ticks.len())
                .filter(|&i| {
                    if ch < n_lidar {
                        l.ticks[i].lidar.contains(&ch)
                    } else {
                        l.ticks[i].cameras.contains(&(ch - n_lidar))
                    }
                })
                .collect();
            for (j, &i) in ticks.iter().enumerate() {
                posed[i] = true;
                let (w, h) = if ch < n_lidar {
                    (0, 0)
                } else {
                    let c = &l.cameras[ch - n_lidar];
                    (c.width, c.height)
                };
                tabs.sample_data.push(SampleData {
                    token: sd_token(i, ch),
                    sample_token: sample_token(owner[i]),
                    ego_pose_token: ego_token(i),
                    calibrated_sensor_token: cs_token.clone(),
                    timestamp: ts(i),
                    fileformat: if ch < n_lidar {
                        "pcd".into()
                    } else {
                        "jpg".into()
                    },
                    is_key_frame: l.ticks[i].keyframe,
                    height: h,
                    width: w,
                    filename: file_of(i, ch),
                    prev: if j > 0 {
                        sd_token(ticks[j - 1], ch)
                    } else {
                        String::new()
                    },
                    next: ticks
                        .get(j + 1)
                        .map(|&n| sd_token(n, ch))
                        .unwrap_or_default(),
                });
            }
        }
        for (i, t) in l.ticks.iter().enumerate().filter(|(i, _)| posed[*i]) {
            tabs.ego_pose.push(EgoPose {
                token: ego_token(i),
                timestamp: ts(i),
                rotation: t.pose.q,
                translation: global(t.pose.t),
            });
        }

        // The boxes to annotate on each keyframe.
        let boxes: HashMap<usize, Vec<WorldBox>> = keys
            .iter()
            .map(|&i| {
                let e = l.ticks[i].pose.t;
                let bs = l.ticks[i]
                    .agents
                    .iter()
                    .filter_map(box_of)
                    .filter(|b| {
                        (b.pose.t[0] - e[0]).hypot(b.pose.t[1] - e[1]) <= ANNOTATION_RANGE_M
                    })
                    .collect();
                (i, bs)
            })
            .collect();
        let mut lidar_pts: HashMap<(usize, u32), u32> = HashMap::new();
        // Line of sight from the first sensor (the first LiDAR, else the
        // first camera; the ego's origin without either).
        let caster = mineloop_sim::raymarch::TerrainRaycaster::new(&world.terrain);
        let terrain = |o: [f64; 3], d: [f64; 3], t: f64| {
            caster
                .cast(o.map(|x| x as f32), d.map(|x| x as f32), t as f32)
                .map(|h| h.t as f64)
        };
        let sensor = l
            .lidars
            .first()
            .map(|m| m.pose)
            .or_else(|| l.cameras.first().map(|c| c.mount.pose));
        let mut seen: HashMap<(usize, u32), f64> = HashMap::new();
        for (&i, bs) in &boxes {
            let ego = l.ticks[i].pose;
            let o = sensor.map_or(ego.t, |m| ego.compose(&m).t);
            // Every agent, annotated or not, can hide another.
            let all: Vec<WorldBox> = l.ticks[i].agents.iter().filter_map(box_of).collect();
            for b in bs {
                let others: Vec<&WorldBox> = all.iter().filter(|x| x.id != b.id).collect();
                seen.insert((i, b.id), visible_fraction(o, b, &others, &terrain));
            }
        }

        // The data files, streamed.
        l.stream(|p| {
            match p {
                Payload::Lidar {
                    tick,
                    sensor,
                    points,
                } => {
                    let path = root.join(file_of(tick, sensor));
                    let mut bytes = Vec::with_capacity(points.len() * 20);
                    for v in points.iter().flatten() {
                        bytes.extend_from_slice(&v.to_le_bytes());
                    }
                    std::fs::write(&path, bytes).map_err(io(&path))?;
                    if let Some(bs) = boxes.get(&tick) {
                        let to_world = l.ticks[tick].pose.compose(&l.lidars[sensor].pose);
                        let invs: Vec<Pose> = bs.iter().map(|b| b.pose.inverse()).collect();
                        for p in &points {
                            let w = to_world.apply([p[0] as f64, p[1] as f64, p[2] as f64]);
                            for (b, inv) in bs.iter().zip(&invs) {
                                if b.contains(inv, w) {
                                    *lidar_pts.entry((tick, b.id)).or_default() += 1;
                                }
                            }
                        }
                    }
                }
                Payload::Camera { tick, camera, jpeg } => {
                    let path = root.join(file_of(tick, n_lidar + camera));
                    std::fs::write(&path, jpeg).map_err(io(&path))?;
                }
                Payload::Occupancy { grid, .. } => st.add_grid(&grid),
            }
            Ok(())
        })?;

        // Annotations and instances.
        let mut by_agent: BTreeMap<u32, Vec<(usize, &AgentState)>> = BTreeMap::new();
        for &i in &keys {
            let ids: Vec<u32> = boxes[&i].iter().map(|b| b.id).collect();
            for a in l.ticks[i].agents.iter().filter(|a| ids.contains(&a.id)) {
                by_agent.entry(a.id).or_default().push((i, a));
            }
        }
        for (id, anns) in &by_agent {
            let ann_token = |i: usize| {
                token(&[
                    "sample_annotation",
                    &name,
                    &id.to_string(),
                    &l.ticks[i].tick.to_string(),
                ])
            };
            let inst = token(&["instance", &name, &id.to_string()]);
            for (j, &(i, a)) in anns.iter().enumerate() {
                let Some(b) = box_of(a) else { continue };
                tabs.sample_annotation.push(SampleAnnotation {
                    token: ann_token(i),
                    sample_token: sample_token(i),
                    instance_token: inst.clone(),
                    visibility_token: visibility_token(seen.get(&(i, *id)).copied().unwrap_or(1.0))
                        .into(),
                    attribute_tokens: attributes_of(a),
                    translation: global(b.pose.t),
                    size: [2.0 * b.half[1], 2.0 * b.half[0], 2.0 * b.half[2]],
                    rotation: b.pose.q,
                    prev: if j > 0 {
                        ann_token(anns[j - 1].0)
                    } else {
                        String::new()
                    },
                    next: anns
                        .get(j + 1)
                        .map(|&(n, _)| ann_token(n))
                        .unwrap_or_default(),
                    num_lidar_pts: lidar_pts.get(&(i, *id)).copied().unwrap_or(0),
                    num_radar_pts: 0,
                });
            }
            tabs.instance.push(Instance {
                token: inst,
                category_token: token(&["category", CATEGORIES[category_of(anns[0].1.kind())].0]),
                nbr_annotations: anns.len(),
                first_annotation_token: ann_token(anns[0].0),
                last_annotation_token: ann_token(anns[anns.len() - 1].0),
            });
        }

        let first = keys[0];
        let last = keys[keys.len() - 1];
        tabs.scene.push(Scene {
            token: token(&["scene", &name]),
            log_token,
            nbr_samples: keys.len(),
            first_sample_token: sample_token(first),
            last_sample_token: sample_token(last),
            description: format!(
                "task {}, weather {}, split {}, seed {}",
                l.source.task, l.source.weather, l.source.split, l.seed
            ),
            name,
        });
    }
    Ok(tabs)
}

impl Writer {
    fn table<T: Serialize>(&self, name: &str, rows: &T) -> Result<(), ExportError> {
        let path = self.version.join(format!("{name}.json"));
        let f = std::fs::File::create(&path).map_err(io(&path))?;
        let mut w = std::io::BufWriter::new(f);
        serde_json::to_writer(&mut w, rows).map_err(|e| ExportError::Write {
            path: path.clone(),
            source: std::io::Error::other(e),
        })?;
        use std::io::Write;
        w.flush().map_err(io(&path))
    }

    /// Writes the tables: (sample data records, annotations).
    pub fn finish(self) -> Result<(usize, usize), ExportError> {
        let category: Vec<Category> = CATEGORIES
            .iter()
            .enumerate()
            .map(|(index, (n, d))| Category {
                token: token(&["category", n]),
                name: n.to_string(),
                description: d.to_string(),
                index,
            })
            .collect();
        let attribute: Vec<Attribute> = ATTRIBUTES
            .iter()
            .map(|(n, d)| Attribute {
                token: token(&["attribute", n]),
                name: n.to_string(),
                description: d.to_string(),
            })
            .collect();
        let visibility: Vec<Visibility> = VISIBILITY
            .iter()
            .map(|(t, l, d)| Visibility {
                token: t.to_string(),
                level: l.to_string(),
                description: d.to_string(),
            })
            .collect();
        self.table("category", &category)?;
        self.table("attribute", &attribute)?;
        self.table("visibility", &visibility)?;
        let t = &self.t;
        self.table("sensor", &t.sensor)?;
        self.table("calibrated_sensor", &t.calibrated_sensor)?;
        self.table("ego_pose", &t.ego_pose)?;
        self.table("log", &t.log)?;
        self.table("map", &t.map)?;
        self.table("scene", &t.scene)?;
        self.table("sample", &t.sample)?;
        self.table("sample_data", &t.sample_data)?;
        self.table("instance", &t.instance)?;
        self.table("sample_annotation", &t.sample_annotation)?;
        Ok((t.sample_data.len(), t.sample_annotation.len()))
    }
}

/// `2026-01-01` plus `k` days.
fn date_of_scene(k: usize) -> String {
    // Civil date from days since 1970-01-01 (Howard Hinnant's algorithm).
    let z = (EPOCH_DAYS + k as i64) + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + (m <= 2) as i64;
    format!("{y:04}-{m:02}-{d:02}")
}

const EPOCH_DAYS: i64 = super::EPOCH_US / 86_400_000_000;

/// The drivable area (the road's running surface) as nuScenes' map mask:
/// 8-bit grey, 255 drivable, 0.1 m a pixel, the image's lower-left corner
/// at the global origin (the terrain's lower-left corner).
fn drivable_mask(world: &mineloop_sim::world::World) -> (usize, Vec<u8>) {
    use mineloop_sim::world::Surface;
    let t = &world.terrain;
    let res = 0.1;
    let side = (t.size() / res).round() as usize;
    let mut px = vec![0u8; side * side];
    // Each pixel takes the surface of its nearest terrain node, as
    // `Terrain::surface_at` does; node indices per column and row once.
    let node = |v: f64| ((v / t.res).round().clamp(0.0, (t.n - 1) as f64)) as usize;
    let cols: Vec<usize> = (0..side)
        .map(|c| node(c as f64 * res + res / 2.0))
        .collect();
    for row in 0..side {
        let iy = node((side - 1 - row) as f64 * res + res / 2.0);
        let line = &t.surface[iy * t.n..(iy + 1) * t.n];
        for (p, &ix) in px[row * side..(row + 1) * side].iter_mut().zip(&cols) {
            if line[ix] == Surface::Road {
                *p = 255;
            }
        }
    }
    (side, px)
}

fn drivable_png(world: &mineloop_sim::world::World, path: &Path) -> Result<(), ExportError> {
    let (side, px) = drivable_mask(world);
    let f = std::fs::File::create(path).map_err(io(path))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(f), side as u32, side as u32);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(png::BitDepth::Eight);
    enc.set_compression(png::Compression::Fast);
    let err = |e: png::EncodingError| ExportError::Write {
        path: path.to_path_buf(),
        source: std::io::Error::other(e),
    };
    let mut w = enc.write_header().map_err(err)?;
    w.write_image_data(&px).map_err(err)?;
    w.finish().map_err(err)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_map_mask_is_the_road_surface_at_a_tenth_of_a_metre() {
        use mineloop_sim::world::Surface;
        let scn = mineloop_sim::Scenario::load(mineloop_sim::DEFAULT_SCENARIO).expect("scenario");
        let world = mineloop_sim::world::generate(&scn, scn.seed).expect("world");
        let (side, px) = drivable_mask(&world);
        let t = &world.terrain;
        assert_eq!(side, (t.size() / 0.1).round() as usize);
        let mut road = 0;
        for row in (0..side).step_by(37) {
            for col in (0..side).step_by(11) {
                // Row 0 is the top (north) edge; the global origin is the
                // lower-left corner.
                let x = t.x0 + col as f64 * 0.1 + 0.05;
                let y = t.y0 + (side - 1 - row) as f64 * 0.1 + 0.05;
                let want = t.surface_at(x, y) == Surface::Road;
                assert_eq!(px[row * side + col] == 255, want, "pixel ({col}, {row})");
                road += want as usize;
            }
        }
        assert!(road > 100, "the road is in the mask");
    }

    #[test]
    fn dates_count_days_from_2026() {
        assert_eq!(date_of_scene(0), "2026-01-01");
        assert_eq!(date_of_scene(31), "2026-02-01");
        assert_eq!(date_of_scene(365), "2027-01-01");
    }

    fn truck(id: u32, x: f64, y: f64, yaw: f64) -> WorldBox {
        WorldBox {
            id,
            pose: Pose {
                t: [x, y, 3.25],
                q: super::super::geom::q_yaw(yaw),
            },
            half: [6.5, 3.8, 3.25],
        }
    }

    /// A truck 40 m ahead of a sensor 7 m up is fully visible alone, partly
    /// behind a truck half across its line of sight, hidden behind a wall,
    /// and hidden under terrain that cuts every ray.
    #[test]
    fn visibility_is_the_share_of_the_box_in_the_line_of_sight() {
        let o = [0.0, 0.0, 7.0];
        let none = |_: [f64; 3], _: [f64; 3], _: f64| None;
        let b = truck(1, 40.0, 0.0, 0.3);
        assert_eq!(visible_fraction(o, &b, &[], &none), 1.0);
        let half_in_front = truck(2, 20.0, 4.0, 0.0);
        let f = visible_fraction(o, &b, &[&half_in_front], &none);
        assert!(f > 0.2 && f < 0.8, "{f}");
        let wall = WorldBox {
            id: 3,
            pose: Pose {
                t: [20.0, 0.0, 10.0],
                q: [1.0, 0.0, 0.0, 0.0],
            },
            half: [0.5, 30.0, 10.0],
        };
        assert_eq!(visible_fraction(o, &b, &[&wall], &none), 0.0);
        let hill = |_: [f64; 3], _: [f64; 3], t: f64| (t > 10.0).then_some(10.0);
        assert_eq!(visible_fraction(o, &b, &[], &hill), 0.0);
        assert_eq!(visibility_token(0.39), "1");
        assert_eq!(visibility_token(1.0), "4");
    }
}
