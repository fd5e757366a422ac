//! One recorded episode read for the export: a first pass indexes the
//! small messages (ego states, navigation, bundles, agents, calibration,
//! the scenario) by tick; a second pass streams the large ones (LiDAR
//! sweeps, camera images, occupancy grids) one at a time, so a log never
//! has to fit in memory decoded.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use mineloop_protocol::foxglove as fg;
use mineloop_protocol::v1::{
    AgentState, AgentStates, EgoState, FrameBundle, NavigationCommand, ScenarioDescription,
};
use mineloop_protocol::{decode, timestamp_to_nanos};
use mineloop_sim::occupancy::OccupancyGrid;

use super::geom::Pose;
use super::{ExportError, SceneSource};

/// A sensor's mount on the ego.
#[derive(Clone, Debug)]
pub struct Mount {
    /// Sensor id in the log (`lidar_top`, `cam_front`).
    pub id: String,
    /// `ego_from_sensor`.
    pub pose: Pose,
}

/// A camera: its mount (the optical frame) and pinhole calibration.
#[derive(Clone, Debug)]
pub struct CameraInfo {
    /// Mount.
    pub mount: Mount,
    /// Image width (px).
    pub width: u32,
    /// Image height (px).
    pub height: u32,
    /// Intrinsics, row-major 3 x 3.
    pub k: [f64; 9],
}

/// What one tick of the log holds, apart from the large payloads.
#[derive(Clone, Debug)]
pub struct Tick {
    /// Simulation tick.
    pub tick: u64,
    /// Simulation time (ns).
    pub t_ns: u64,
    /// The ego's state.
    pub ego: EgoState,
    /// The ego's pose (`world_from_ego`).
    pub pose: Pose,
    /// The navigation command, when one was recorded.
    pub nav: Option<NavigationCommand>,
    /// A keyframe (2 Hz: cameras and occupancy).
    pub keyframe: bool,
    /// The agents on the road.
    pub agents: Vec<AgentState>,
    /// Index into [`SceneLog::lidars`] of each sweep recorded at this tick.
    pub lidar: Vec<usize>,
    /// Index into [`SceneLog::cameras`] of each image recorded at this tick.
    pub cameras: Vec<usize>,
    /// An occupancy grid was recorded at this tick.
    pub occupancy: bool,
}

/// A large message, decoded, handed to the export one at a time.
pub enum Payload {
    /// A LiDAR sweep: points in the sensor frame, `[x, y, z, intensity,
    /// ring]`.
    Lidar {
        /// Index into [`SceneLog::ticks`].
        tick: usize,
        /// Index into [`SceneLog::lidars`].
        sensor: usize,
        /// The points.
        points: Vec<[f32; 5]>,
    },
    /// A camera image as JPEG (raw images are encoded).
    Camera {
        /// Index into [`SceneLog::ticks`].
        tick: usize,
        /// Index into [`SceneLog::cameras`].
        camera: usize,
        /// JPEG bytes.
        jpeg: Vec<u8>,
    },
    /// An occupancy grid.
    Occupancy {
        /// Index into [`SceneLog::ticks`].
        tick: usize,
        /// The grid.
        grid: Box<OccupancyGrid>,
    },
}

/// An indexed log.
pub struct SceneLog {
    /// Where it came from and what it is.
    pub source: SceneSource,
    /// The scenario it was recorded with.
    pub scenario: mineloop_sim::Scenario,
    /// Its seed.
    pub seed: u64,
    /// Every tick with an ego state, in order.
    pub ticks: Vec<Tick>,
    /// The LiDARs.
    pub lidars: Vec<Mount>,
    /// The cameras.
    pub cameras: Vec<CameraInfo>,
    by_time: HashMap<u64, usize>,
}

enum Big {
    Lidar,
    Camera(bool),
    Occupancy,
}

fn classify(topic: &str) -> Option<(Big, &str)> {
    let parts: Vec<&str> = topic.trim_start_matches('/').split('/').collect();
    match parts.as_slice() {
        ["sensor", "lidar", id] => Some((Big::Lidar, id)),
        ["sensor", "camera", id, "compressed"] => Some((Big::Camera(true), id)),
        ["sensor", "camera", id, "image"] => Some((Big::Camera(false), id)),
        ["gt", "occupancy"] => Some((Big::Occupancy, "")),
        _ => None,
    }
}

impl SceneLog {
    /// Indexes the log of `source`: every error names the file and what is
    /// missing or malformed.
    pub fn read(source: SceneSource) -> Result<SceneLog, ExportError> {
        let path = source.log.clone();
        let bad = |message: String| ExportError::Log {
            path: path.clone(),
            message,
        };
        let mut scenario: Option<ScenarioDescription> = None;
        let mut egos: BTreeMap<u64, EgoState> = BTreeMap::new();
        let mut navs: HashMap<u64, NavigationCommand> = HashMap::new();
        let mut keyframe: HashMap<u64, bool> = HashMap::new();
        let mut agents: HashMap<u64, Vec<AgentState>> = HashMap::new();
        let mut mounts: BTreeMap<String, Pose> = BTreeMap::new();
        let mut calib: BTreeMap<String, fg::CameraCalibration> = BTreeMap::new();
        // (topic kind, sensor id, log time) of every large message.
        let mut big: Vec<(String, u64)> = Vec::new();
        let mut first_error: Option<String> = None;
        let mut note = |what: &str, e: String| {
            if first_error.is_none() {
                first_error = Some(format!("{what}: {e}"));
            }
        };
        mineloop_recorder::for_each_message(&path, |m| {
            let t = m.topic.as_str();
            if classify(t).is_some() {
                big.push((m.topic, m.log_time));
                return;
            }
            match t {
                "/sim/scenario" => match decode::<ScenarioDescription>(&m.data) {
                    Ok(d) => scenario = Some(d),
                    Err(e) => note(t, e.to_string()),
                },
                "/sim/ego" => match decode::<EgoState>(&m.data) {
                    Ok(e) => {
                        let tick = e.stamp.map_or(0, |s| s.tick);
                        egos.insert(tick, e);
                    }
                    Err(e) => note(t, e.to_string()),
                },
                "/sim/navigation" => match decode::<NavigationCommand>(&m.data) {
                    Ok(n) => {
                        navs.insert(n.stamp.map_or(0, |s| s.tick), n);
                    }
                    Err(e) => note(t, e.to_string()),
                },
                "/sim/bundle" => match decode::<FrameBundle>(&m.data) {
                    Ok(b) => {
                        keyframe.insert(b.stamp.map_or(0, |s| s.tick), b.keyframe);
                    }
                    Err(e) => note(t, e.to_string()),
                },
                "/gt/agents" => match decode::<AgentStates>(&m.data) {
                    Ok(a) => {
                        agents.insert(a.stamp.map_or(0, |s| s.tick), a.agents);
                    }
                    Err(e) => note(t, e.to_string()),
                },
                "/sim/tf" => match decode::<fg::FrameTransforms>(&m.data) {
                    Ok(tf) => {
                        for f in tf.transforms.iter().filter(|f| f.parent_frame_id == "ego") {
                            if let Some(p) = Pose::from_parts(f.translation, f.rotation) {
                                mounts.entry(f.child_frame_id.clone()).or_insert(p);
                            }
                        }
                    }
                    Err(e) => note(t, e.to_string()),
                },
                _ if t.starts_with("/sensor/camera/") && t.ends_with("/calibration") => {
                    match decode::<fg::CameraCalibration>(&m.data) {
                        Ok(c) => {
                            calib.entry(c.frame_id.clone()).or_insert(c);
                        }
                        Err(e) => note(t, e.to_string()),
                    }
                }
                _ => {}
            }
        })
        .map_err(|e| bad(e.to_string()))?;
        if let Some(e) = first_error {
            return Err(bad(format!("a message does not decode ({e})")));
        }
        let desc = scenario.ok_or_else(|| {
            bad("no /sim/scenario message: not a log of a MineLoop simulator".into())
        })?;
        let scn =
            mineloop_sim::Scenario::parse(&desc.toml, &format!("{} /sim/scenario", path.display()))
                .map_err(|e| bad(e.to_string()))?;
        if egos.is_empty() {
            return Err(bad("no /sim/ego message".into()));
        }

        let mut lidars: Vec<Mount> = Vec::new();
        let mut cameras: Vec<CameraInfo> = Vec::new();
        let mut by_time = HashMap::new();
        let mut ticks = Vec::with_capacity(egos.len());
        for (tick, ego) in egos {
            let t_ns = ego
                .stamp
                .and_then(|s| s.sim_time)
                .map_or(0, |t| timestamp_to_nanos(&t));
            let pose = ego
                .pose
                .and_then(|p| Pose::from_parts(p.position, p.orientation))
                .ok_or_else(|| bad(format!("/sim/ego at tick {tick} has no pose")))?;
            by_time.insert(t_ns, ticks.len());
            ticks.push(Tick {
                tick,
                t_ns,
                pose,
                nav: navs.remove(&tick),
                keyframe: keyframe.get(&tick).copied().unwrap_or(false),
                agents: agents.remove(&tick).unwrap_or_default(),
                lidar: Vec::new(),
                cameras: Vec::new(),
                occupancy: false,
                ego,
            });
        }
        for (topic, time) in big {
            let Some(&i) = by_time.get(&time) else {
                return Err(bad(format!(
                    "{topic} at {time} ns has no ego state at the same time"
                )));
            };
            let Some((kind, id)) = classify(&topic) else {
                continue;
            };
            match kind {
                Big::Lidar => {
                    let k = match lidars.iter().position(|l| l.id == id) {
                        Some(k) => k,
                        None => {
                            let pose = *mounts.get(id).ok_or_else(|| {
                                bad(format!("{topic}: no ego -> {id} transform on /sim/tf"))
                            })?;
                            lidars.push(Mount {
                                id: id.to_string(),
                                pose,
                            });
                            lidars.len() - 1
                        }
                    };
                    ticks[i].lidar.push(k);
                }
                Big::Camera(_) => {
                    let k = match cameras.iter().position(|c| c.mount.id == id) {
                        Some(k) => k,
                        None => {
                            let pose = *mounts.get(id).ok_or_else(|| {
                                bad(format!("{topic}: no ego -> {id} transform on /sim/tf"))
                            })?;
                            let c = calib.get(id).ok_or_else(|| {
                                bad(format!("{topic}: no calibration for camera {id}"))
                            })?;
                            let k: [f64; 9] = c.k.as_slice().try_into().map_err(|_| {
                                bad(format!("camera {id}: K has {} values, not 9", c.k.len()))
                            })?;
                            cameras.push(CameraInfo {
                                mount: Mount {
                                    id: id.to_string(),
                                    pose,
                                },
                                width: c.width,
                                height: c.height,
                                k,
                            });
                            cameras.len() - 1
                        }
                    };
                    ticks[i].cameras.push(k);
                }
                Big::Occupancy => ticks[i].occupancy = true,
            }
        }
        Ok(SceneLog {
            source,
            scenario: scn,
            seed: desc.seed,
            ticks,
            lidars,
            cameras,
            by_time,
        })
    }

    /// The log's file.
    pub fn path(&self) -> &Path {
        &self.source.log
    }

    /// Indices of the keyframe ticks.
    pub fn keyframes(&self) -> Vec<usize> {
        (0..self.ticks.len())
            .filter(|&i| self.ticks[i].keyframe)
            .collect()
    }

    /// Streams the large messages, decoded, in file order.
    pub fn stream(
        &self,
        mut f: impl FnMut(Payload) -> Result<(), ExportError>,
    ) -> Result<(), ExportError> {
        let path = self.path().to_path_buf();
        let bad = |message: String| ExportError::Log {
            path: path.clone(),
            message,
        };
        let mut result: Result<(), ExportError> = Ok(());
        mineloop_recorder::for_each_message(&path, |m| {
            if result.is_err() {
                return;
            }
            let Some((kind, id)) = classify(&m.topic) else {
                return;
            };
            let Some(&tick) = self.by_time.get(&m.log_time) else {
                return;
            };
            let payload = match kind {
                Big::Lidar => {
                    let Some(sensor) = self.lidars.iter().position(|l| l.id == id) else {
                        return;
                    };
                    decode::<fg::PointCloud>(&m.data)
                        .map_err(|e| e.to_string())
                        .and_then(|pc| points_of(&pc))
                        .map(|points| Payload::Lidar {
                            tick,
                            sensor,
                            points,
                        })
                }
                Big::Camera(compressed) => {
                    let Some(camera) = self.cameras.iter().position(|c| c.mount.id == id) else {
                        return;
                    };
                    let jpeg = if compressed {
                        decode::<fg::CompressedImage>(&m.data)
                            .map_err(|e| e.to_string())
                            .and_then(|c| {
                                if c.format == "jpeg" {
                                    Ok(c.data)
                                } else {
                                    Err(format!("image format {:?} is not jpeg", c.format))
                                }
                            })
                    } else {
                        decode::<fg::RawImage>(&m.data)
                            .map_err(|e| e.to_string())
                            .and_then(|r| jpeg_of_raw(&r))
                    };
                    jpeg.map(|jpeg| Payload::Camera { tick, camera, jpeg })
                }
                Big::Occupancy => decode::<fg::VoxelGrid>(&m.data)
                    .map_err(|e| e.to_string())
                    .and_then(|g| mineloop_sim::gt::grid_of_voxel_grid(&g))
                    .map(|grid| Payload::Occupancy {
                        tick,
                        grid: Box::new(grid),
                    }),
            };
            result = match payload {
                Ok(p) => f(p),
                Err(e) => Err(bad(format!(
                    "{} at tick {}: {e}",
                    m.topic, self.ticks[tick].tick
                ))),
            };
        })
        .map_err(|e| bad(e.to_string()))?;
        result
    }
}

/// The points of a `foxglove.PointCloud` with float32 x, y, z, intensity
/// and a uint16 ring field (the simulator's layout), by field name.
fn points_of(pc: &fg::PointCloud) -> Result<Vec<[f32; 5]>, String> {
    use fg::packed_element_field::NumericType;
    let field = |name: &str, ty: NumericType| {
        pc.fields
            .iter()
            .find(|f| f.name == name && f.r#type == ty as i32)
            .map(|f| f.offset as usize)
            .ok_or_else(|| format!("no {name} field of type {ty:?}"))
    };
    let offs = [
        field("x", NumericType::Float32)?,
        field("y", NumericType::Float32)?,
        field("z", NumericType::Float32)?,
        field("intensity", NumericType::Float32)?,
    ];
    let ring = field("ring", NumericType::Uint16)?;
    let stride = pc.point_stride as usize;
    if stride == 0
        || !pc.data.len().is_multiple_of(stride)
        || offs.iter().any(|&o| o + 4 > stride)
        || ring + 2 > stride
    {
        return Err(format!(
            "{} bytes with a point stride of {stride} do not fit its fields",
            pc.data.len()
        ));
    }
    let f32_at = |p: &[u8], o: usize| f32::from_le_bytes([p[o], p[o + 1], p[o + 2], p[o + 3]]);
    Ok(pc
        .data
        .chunks_exact(stride)
        .map(|p| {
            [
                f32_at(p, offs[0]),
                f32_at(p, offs[1]),
                f32_at(p, offs[2]),
                f32_at(p, offs[3]),
                u16::from_le_bytes([p[ring], p[ring + 1]]) as f32,
            ]
        })
        .collect())
}

/// A `rgb8` raw image as JPEG.
fn jpeg_of_raw(r: &fg::RawImage) -> Result<Vec<u8>, String> {
    if r.encoding != "rgb8" || r.step != 3 * r.width || r.data.len() != (r.step * r.height) as usize
    {
        return Err(format!(
            "raw image {} x {} with encoding {:?} and step {}: expected packed rgb8",
            r.width, r.height, r.encoding, r.step
        ));
    }
    mineloop_sim::camera::jpeg_rgb(&r.data, r.width, r.height)
}
