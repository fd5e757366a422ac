//! The simulator process: runs a `Simulation` and talks to the rest of the
//! system over Zenoh. Per tick it publishes clock, ego state, navigation,
//! transforms, LiDAR sweeps, the frame bundle and the episode status, then
//! takes the control for that tick (lockstep) or the latest one (real-time).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use mineloop_protocol::foxglove as fg;
use mineloop_protocol::v1;
use mineloop_protocol::{Attachment, Keys, Topic, ZenohArgs, encode, stamp};
use prost::Message;
use zenoh::Wait;
use zenoh::sample::Sample;

use crate::gt::{agent_states, agents_scene, scene};
use crate::lidar::POINT_STRIDE;
use crate::sim::{Ending, Simulation, TickReport};
use crate::vehicle::{Actuation, WHEEL_NAMES};

/// How time advances.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum StepMode {
    /// Tick k waits for the control stamped k (or a timeout).
    Lockstep,
    /// Ticks follow the wall clock; the latest control is applied.
    Realtime,
}

/// What the simulator process needs to run an episode.
#[derive(Clone, Debug)]
pub struct ServerOptions {
    /// Session id (key namespace).
    pub session: String,
    /// Stepping mode.
    pub mode: StepMode,
    /// Zenoh options.
    pub zenoh: ZenohArgs,
    /// Roles (`policy`, `recorder`) whose liveliness tokens must be seen
    /// before tick 0.
    pub wait_for: Vec<String>,
    /// How long to wait for them.
    pub startup_timeout: Duration,
    /// Episode id written into clock and status messages.
    pub episode_id: String,
}

/// The result of an episode.
#[derive(Clone, Debug, PartialEq)]
pub struct Outcome {
    /// Why it ended.
    pub termination: v1::Termination,
    /// Fraction of the route completed.
    pub route_completion: f64,
    /// Ticks simulated.
    pub ticks: u64,
    /// Simulated seconds.
    pub sim_time_s: f64,
    /// Wall-clock seconds from tick 0 to the end.
    pub wall_time_s: f64,
    /// Controls rejected as malformed.
    pub controls_rejected: u64,
    /// Controls clamped into range.
    pub controls_clamped: u64,
    /// Ticks whose control did not arrive in time.
    pub control_timeouts: u64,
    /// Lockstep round trip of each answered tick: from publishing the frame
    /// bundle to receiving its control (microseconds).
    pub round_trips_us: Vec<f64>,
}

/// A simulator process that cannot run.
#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    /// The Zenoh configuration is invalid.
    #[error(transparent)]
    Config(#[from] mineloop_protocol::ConfigError),
    /// Zenoh refused an operation.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// A process the episode needs never appeared.
    #[error(transparent)]
    Startup(#[from] mineloop_protocol::WaitError),
    /// The session id is invalid.
    #[error(transparent)]
    Key(#[from] mineloop_protocol::KeyError),
    /// A camera frame could not be encoded.
    #[error("camera {camera}: {message}")]
    Camera {
        /// The camera id.
        camera: String,
        /// The encoder's message.
        message: String,
    },
}

fn zerr(e: impl std::fmt::Display) -> ServerError {
    ServerError::Zenoh(e.to_string())
}

/// The default endpoint the simulator listens on when started by hand.
pub const DEFAULT_LISTEN: &str = "tcp/127.0.0.1:7447";

/// The session's publishers, keyed by topic, encoding messages.
struct Publishers<'a> {
    keys: &'a Keys,
    inner: mineloop_protocol::Publishers<'a>,
}

impl Publishers<'_> {
    fn put(
        &mut self,
        topic: &Topic,
        msg: &impl Message,
        att: Attachment,
    ) -> Result<(), ServerError> {
        self.inner
            .put(&self.keys.key(topic), encode(msg), att)
            .map_err(zerr)
    }
}

/// Counters and rate limiting of control problems.
#[derive(Default)]
struct ControlStats {
    rejected: u64,
    clamped: u64,
    timeouts: u64,
    wrong_tick: u64,
    consecutive_timeouts: u32,
}

/// A received control sample, checked.
enum Checked {
    Valid(v1::Control, bool),
    Malformed(String),
}

fn check(sample: &Sample) -> Checked {
    let bytes = sample.payload().to_bytes();
    let c: v1::Control = match mineloop_protocol::decode(&bytes) {
        Ok(c) => c,
        Err(e) => return Checked::Malformed(e.to_string()),
    };
    for (name, v) in [
        ("steer", c.steer),
        ("throttle", c.throttle),
        ("brake", c.brake),
    ] {
        if !v.is_finite() {
            return Checked::Malformed(format!("control for tick {}: {name} is {v}", c.tick));
        }
    }
    let clamped = !(-1.0..=1.0).contains(&c.steer)
        || !(0.0..=1.0).contains(&c.throttle)
        || !(0.0..=1.0).contains(&c.brake);
    Checked::Valid(c, clamped)
}

fn actuation(c: &v1::Control) -> Actuation {
    Actuation {
        steer: c.steer.clamp(-1.0, 1.0) as f32,
        throttle: c.throttle.clamp(0.0, 1.0) as f32,
        brake: c.brake.clamp(0.0, 1.0) as f32,
        reverse: c.reverse,
    }
}

const BRAKE: Actuation = Actuation {
    steer: 0.0,
    throttle: 0.0,
    brake: 1.0,
    reverse: false,
};

pub(crate) fn vec3(v: rapier3d::prelude::Vector) -> fg::Vector3 {
    fg::Vector3 {
        x: v.x as f64,
        y: v.y as f64,
        z: v.z as f64,
    }
}

pub(crate) fn pose_msg(p: &rapier3d::prelude::Pose) -> fg::Pose {
    let q = p.rotation;
    fg::Pose {
        position: Some(vec3(p.translation)),
        orientation: Some(fg::Quaternion {
            x: q.x as f64,
            y: q.y as f64,
            z: q.z as f64,
            w: q.w as f64,
        }),
    }
}

pub(crate) fn point(x: f64, y: f64, z: f64) -> fg::Point3 {
    fg::Point3 { x, y, z }
}

/// Builds the ego state message of the current tick.
pub fn ego_state(sim: &Simulation) -> v1::EgoState {
    let rb = &sim.physics.bodies[sim.truck.body];
    let pose = *rb.position();
    let (yaw, pitch, roll) = pose.rotation.to_euler(rapier3d::glamx::EulerRot::ZYX);
    let rates = sim.truck.spin_rates();
    let wheels = sim
        .truck
        .wheels()
        .iter()
        .zip(WHEEL_NAMES)
        .zip(rates)
        .map(|((w, name), rate)| v1::WheelState {
            name: name.to_string(),
            suspension_length: w.raycast_info().suspension_length as f64,
            spin_angle: w.rotation as f64,
            spin_rate: rate as f64,
            steering_angle: w.steering as f64,
            in_contact: w.raycast_info().is_in_contact,
            load: w.wheel_suspension_force as f64,
        })
        .collect();
    v1::EgoState {
        stamp: Some(stamp(sim.tick, sim.sim_time_ns())),
        pose: Some(pose_msg(&pose)),
        velocity_world: Some(vec3(rb.linvel())),
        angular_velocity_world: Some(vec3(rb.angvel())),
        speed: sim.truck.speed(&sim.physics) as f64,
        yaw: yaw as f64,
        pitch: pitch as f64,
        roll: roll as f64,
        acceleration: sim.truck.acceleration() as f64,
        steering_angle: sim.truck.steer_angle() as f64,
        wheels,
        mass_kg: sim.truck.mass(&sim.physics) as f64,
        payload_kg: sim.truck.payload_kg as f64,
    }
}

/// Builds the navigation command of the current tick: the next checkpoint
/// as target point and a command from the turn ahead of the truck.
pub fn navigation(sim: &Simulation) -> v1::NavigationCommand {
    let route = &sim.world.route();
    let s = sim.projection.s;
    let target = route
        .checkpoints()
        .into_iter()
        .find(|c| c.s > s + 5.0)
        .unwrap_or_else(|| route.at(route.length()));
    let pose = sim.ego_pose();
    let t_ego = pose.inverse_transform_point(rapier3d::prelude::Vector::new(
        target.x as f32,
        target.y as f32,
        target.z as f32,
    ));
    // Heading change over the next 40 m decides the command.
    let here = route.at(s);
    let ahead = route.at(s + 40.0);
    let mut turn = ahead.heading - here.heading;
    while turn > std::f64::consts::PI {
        turn -= std::f64::consts::TAU;
    }
    while turn < -std::f64::consts::PI {
        turn += std::f64::consts::TAU;
    }
    let command = if route.length() - s < 2.0 {
        v1::Command::Stop
    } else if turn > 0.35 {
        v1::Command::TurnLeft
    } else if turn < -0.35 {
        v1::Command::TurnRight
    } else {
        v1::Command::FollowLane
    };
    v1::NavigationCommand {
        stamp: Some(stamp(sim.tick, sim.sim_time_ns())),
        command: command as i32,
        target_point_world: Some(point(target.x, target.y, target.z)),
        target_point_ego: Some(point(t_ego.x as f64, t_ego.y as f64, t_ego.z as f64)),
        progress_m: s,
        route_length_m: route.length(),
        speed_limit: here.speed_limit,
        lateral_offset: sim.projection.lateral,
    }
}

/// The route message.
pub fn route_msg(sim: &Simulation) -> v1::Route {
    let r = &sim.world.route();
    // The route is the forward lane, a quarter of the carriageway to the
    // traffic side of the road's centreline; the oncoming lane is beyond it.
    let (left, right) = match sim.scenario.road.traffic_side {
        crate::scenario::TrafficSide::Right => (3.0, 1.0),
        crate::scenario::TrafficSide::Left => (1.0, 3.0),
    };
    v1::Route {
        name: sim.scenario.name.clone(),
        points: r
            .points
            .iter()
            .map(|p| v1::RoutePoint {
                position: Some(point(p.x, p.y, p.z)),
                speed_limit: p.speed_limit,
                half_width: p.half_width,
                s: p.s,
                left_width: left * p.half_width,
                right_width: right * p.half_width,
            })
            .collect(),
        length_m: r.length(),
        checkpoints: r
            .checkpoints()
            .iter()
            .map(|c| point(c.x, c.y, c.z))
            .collect(),
        junctions: sim
            .world
            .junctions
            .iter()
            .enumerate()
            .filter_map(|(i, j)| {
                let (c, s_entry, s_exit) = sim.world.ego_crossing(i)?;
                let lanes = &sim.world.lanes;
                Some(v1::RouteJunction {
                    id: j.id.clone(),
                    s_entry,
                    s_exit,
                    lane: lanes[c.lane].id.to_string(),
                    turns: !c.straight,
                    conflicting_lanes: (0..lanes.len().min(crate::junction::MAX_LANES))
                        .filter(|&l| c.conflicts & (1 << l) != 0)
                        .map(|l| lanes[l].id.to_string())
                        .collect(),
                    uphill_lanes: j
                        .crossings
                        .iter()
                        .filter(|c| c.uphill)
                        .map(|c| lanes[c.lane].id.to_string())
                        .collect(),
                    // The right of way is another road's.
                    give_way: j.priority_road.is_some_and(|r| r != c.road),
                    centre: Some(point(j.centre[0], j.centre[1], j.centre[2])),
                    crossing_heading: j.crossing_heading,
                    crossing_half_length: j.half_along_crossing,
                    corners: j
                        .ring
                        .iter()
                        .map(|c| point(c[0], c[1], j.centre[2]))
                        .collect(),
                    uncontrolled: j.priority_road.is_none(),
                })
            })
            .collect(),
    }
}

fn point_cloud(sim: &Simulation, sensor: usize, data: Vec<u8>) -> fg::PointCloud {
    use fg::packed_element_field::NumericType;
    let field = |name: &str, offset: u32, ty: NumericType| fg::PackedElementField {
        name: name.to_string(),
        offset,
        r#type: ty as i32,
    };
    fg::PointCloud {
        timestamp: Some(mineloop_protocol::duration_to_timestamp(
            Duration::from_nanos(sim.sim_time_ns()),
        )),
        frame_id: sim.lidars[sensor].spec.id.clone(),
        pose: Some(pose_msg(&rapier3d::prelude::Pose::identity())),
        point_stride: POINT_STRIDE as u32,
        fields: vec![
            field("x", 0, NumericType::Float32),
            field("y", 4, NumericType::Float32),
            field("z", 8, NumericType::Float32),
            field("intensity", 12, NumericType::Float32),
            field("t", 16, NumericType::Float32),
            field("ring", 20, NumericType::Uint16),
        ],
        data,
    }
}

fn transforms(sim: &Simulation) -> fg::FrameTransforms {
    let ts = mineloop_protocol::duration_to_timestamp(Duration::from_nanos(sim.sim_time_ns()));
    let tf = |parent: &str, child: &str, p: &rapier3d::prelude::Pose| {
        let m = pose_msg(p);
        fg::FrameTransform {
            timestamp: Some(ts),
            parent_frame_id: parent.to_string(),
            child_frame_id: child.to_string(),
            translation: m.position,
            rotation: m.orientation,
        }
    };
    let mut list = Vec::new();
    // A map in a named CRS, or simulated about a local origin, places
    // `world` in the map's own coordinates (in f64: a UTM northing needs
    // more than f32 keeps).
    if let Some(frame) = crs_frame(&sim.world) {
        let [x, y] = sim.world.origin_m;
        list.push(fg::FrameTransform {
            timestamp: Some(ts),
            parent_frame_id: frame,
            child_frame_id: "world".into(),
            translation: Some(fg::Vector3 { x, y, z: 0.0 }),
            rotation: pose_msg(&rapier3d::prelude::Pose::IDENTITY).orientation,
        });
    }
    list.push(tf("world", "ego", &sim.ego_pose()));
    for l in &sim.lidars {
        list.push(tf("ego", &l.spec.id, &l.mount));
    }
    // Camera frames are optical frames (x right, y down, z forward).
    for c in &sim.cameras {
        list.push(tf("ego", &c.spec.id, &c.mount));
    }
    fg::FrameTransforms { transforms: list }
}

/// The frame of a map's own coordinates, parent of `world`: `epsg_<code>`
/// for a map in a named CRS, `map` for one without a code that is
/// simulated about a local origin; `None` when `world` is the map's frame.
fn crs_frame(world: &crate::world::World) -> Option<String> {
    match world.epsg {
        Some(code) => Some(format!("epsg_{code}")),
        None => (world.origin_m != [0.0, 0.0]).then(|| "map".to_string()),
    }
}

/// A camera's calibration: `plumb_bob` with the camera's distortion (none
/// by default), `P = [K | 0]`.
fn calibration(cam: &crate::camera::Camera, sim_time_ns: u64) -> fg::CameraCalibration {
    let timestamp = Some(mineloop_protocol::duration_to_timestamp(
        Duration::from_nanos(sim_time_ns),
    ));
    let k = cam.k();
    fg::CameraCalibration {
        timestamp,
        frame_id: cam.spec.id.clone(),
        width: cam.spec.width,
        height: cam.spec.height,
        distortion_model: "plumb_bob".into(),
        d: cam.spec.distortion.to_vec(),
        k: k.to_vec(),
        r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: vec![
            k[0], 0.0, k[2], 0.0, 0.0, k[4], k[5], 0.0, 0.0, 0.0, 1.0, 0.0,
        ],
    }
}

/// Publishes the tick's finished LiDAR sweeps and the camera frames due
/// (rendered and encoded on every core), with each camera's calibration;
/// returns what the frame bundle lists.
fn publish_sensors(
    pubs: &mut Publishers,
    sim: &Simulation,
    sweeps: Vec<crate::sim::Sweep>,
    att: Attachment,
) -> Result<Vec<v1::SensorCapture>, ServerError> {
    let tick = att.tick;
    let dt = sim.dt();
    let mut captures = Vec::new();
    for sw in sweeps {
        let id = sim.lidars[sw.sensor].spec.id.clone();
        let topic = Topic::Lidar(id.clone());
        pubs.put(&topic, &point_cloud(sim, sw.sensor, sw.data), att)?;
        captures.push(v1::SensorCapture {
            sensor_id: id,
            kind: "lidar".into(),
            key: topic.suffix(),
            stamp: Some(stamp(tick, att.sim_time_ns)),
            seq: sw.seq,
        });
    }
    for crate::sim::RenderedFrame {
        camera: i,
        frame,
        jpeg,
    } in sim.render_cameras(&sim.cameras_due(), true)
    {
        let cam = &sim.cameras[i];
        let id = cam.spec.id.clone();
        let ts = Some(mineloop_protocol::duration_to_timestamp(
            Duration::from_nanos(att.sim_time_ns),
        ));
        let topic = if cam.spec.format == "rgb8" {
            let t = Topic::CameraImage(id.clone());
            pubs.put(
                &t,
                &fg::RawImage {
                    timestamp: ts,
                    frame_id: id.clone(),
                    width: frame.width,
                    height: frame.height,
                    encoding: "rgb8".into(),
                    step: frame.width * 3,
                    data: frame.rgb,
                },
                att,
            )?;
            t
        } else {
            let data = jpeg
                .unwrap_or_else(|| crate::camera::jpeg(&frame))
                .map_err(|message| ServerError::Camera {
                    camera: id.clone(),
                    message,
                })?;
            let t = Topic::CameraCompressed(id.clone());
            pubs.put(
                &t,
                &fg::CompressedImage {
                    timestamp: ts,
                    frame_id: id.clone(),
                    data,
                    format: "jpeg".into(),
                },
                att,
            )?;
            sim.recycle(frame);
            t
        };
        pubs.put(
            &Topic::CameraCalibration(id.clone()),
            &calibration(cam, att.sim_time_ns),
            att,
        )?;
        let every = (1.0 / (cam.spec.rate_hz * dt)).round().max(1.0) as u64;
        captures.push(v1::SensorCapture {
            sensor_id: id,
            kind: "camera".into(),
            key: topic.suffix(),
            stamp: Some(stamp(tick, att.sim_time_ns)),
            seq: tick / every,
        });
    }
    Ok(captures)
}

/// Runs one episode of `sim` over Zenoh until it ends or `stop` is set.
pub fn serve(
    mut sim: Simulation,
    opts: &ServerOptions,
    stop: Arc<AtomicBool>,
) -> Result<Outcome, ServerError> {
    let keys = Keys::new(&opts.session)?;
    let mut config = mineloop_protocol::zenoh_config(&opts.zenoh, &[DEFAULT_LISTEN])?;
    // The simulator is the hub of a session: in router mode it forwards
    // between the policy and the recorder, which only connect to it.
    if opts.zenoh.zenoh_config.is_none() {
        config.insert_json5("mode", "\"router\"").map_err(zerr)?;
    }
    let session = zenoh::open(config).wait().map_err(zerr)?;
    let controls = session
        .declare_subscriber(keys.key(&Topic::Control))
        .wait()
        .map_err(zerr)?;
    let route_bytes = encode(&route_msg(&sim));
    let route_key = keys.key(&Topic::Route);
    let _route_queryable = session
        .declare_queryable(route_key.clone())
        .callback(move |q| {
            if let Err(e) = q.reply(route_key.clone(), route_bytes.clone()).wait() {
                tracing::warn!("route query reply failed: {e}");
            }
        })
        .wait()
        .map_err(zerr)?;
    let _token = session
        .liveliness()
        .declare_token(keys.alive("sim"))
        .wait()
        .map_err(zerr)?;
    let mut pubs = Publishers {
        keys: &keys,
        inner: mineloop_protocol::Publishers::new(&session),
    };

    let status = |sim: &Simulation,
                  state: v1::EpisodeState,
                  term: v1::Termination,
                  st: &ControlStats,
                  wall: f64| {
        v1::EpisodeStatus {
            stamp: Some(stamp(sim.tick, sim.sim_time_ns())),
            episode_id: opts.episode_id.clone(),
            state: state as i32,
            termination: term as i32,
            route_completion: sim.route_completion(),
            ticks: sim.tick,
            sim_time_s: sim.tick as f64 * sim.dt(),
            wall_time_s: wall,
            scenario: sim.scenario.name.clone(),
            seed: sim.seed,
            controls_rejected: st.rejected,
            controls_clamped: st.clamped,
            control_timeouts: st.timeouts,
            controls_wrong_tick: st.wrong_tick,
            message: String::new(),
        }
    };
    let mut stats = ControlStats::default();
    let att0 = Attachment::default();
    pubs.put(
        &Topic::Status,
        &status(
            &sim,
            v1::EpisodeState::Waiting,
            v1::Termination::Unspecified,
            &stats,
            0.0,
        ),
        att0,
    )?;
    mineloop_protocol::wait_for_roles(
        &session,
        &keys,
        &opts.wait_for,
        opts.startup_timeout,
        &stop,
    )?;
    tracing::info!(session = %opts.session, mode = ?opts.mode, "episode starts");
    if sim.world.origin_m != [0.0, 0.0] {
        let [x, y] = sim.world.origin_m;
        tracing::info!(
            "the map is simulated about a local origin: world (0, 0) is ({x:.0}, {y:.0}) in its own coordinates (frame {} in sim/tf)",
            crs_frame(&sim.world).unwrap_or_default()
        );
    }

    pubs.put(
        &Topic::Scenario,
        &v1::ScenarioDescription {
            name: sim.scenario.name.clone(),
            seed: sim.seed,
            toml: sim.scenario.to_toml(),
        },
        att0,
    )?;
    pubs.put(&Topic::Route, &route_msg(&sim), att0)?;
    pubs.put(&Topic::GtScene, &scene(&sim), att0)?;
    let start = Instant::now();
    let mut sweeps = sim.initial_sweeps();
    let mut latest: Option<v1::Control> = None;
    let mut last_control_wall = Instant::now();
    let mut event_tick = std::collections::HashMap::<i32, u64>::new();
    let mut event_counts = std::collections::HashMap::<i32, u64>::new();
    let dt = sim.dt();
    let mut round_trips_us = Vec::new();

    let termination = loop {
        let tick = sim.tick;
        let att = Attachment {
            tick,
            sim_time_ns: sim.sim_time_ns(),
        };
        let mut event = |pubs: &mut Publishers,
                         sim: &Simulation,
                         kind: v1::EventKind,
                         detail: String,
                         contact: Option<crate::sim::Contact>| {
            let count = event_counts.entry(kind as i32).or_insert(0);
            *count += 1;
            // At most one event of a kind per tick; `count` carries the total.
            if event_tick.insert(kind as i32, tick) == Some(tick) {
                return Ok(());
            }
            match kind {
                v1::EventKind::EpisodeStart
                | v1::EventKind::EpisodeEnd
                | v1::EventKind::BackOnRoad => {
                    tracing::info!(tick, ?kind, "{detail}")
                }
                _ => tracing::warn!(tick, ?kind, "{detail}"),
            }
            let p = sim.ego_pose().translation;
            pubs.put(
                &Topic::Events,
                &v1::EpisodeEvent {
                    stamp: Some(stamp(tick, sim.sim_time_ns())),
                    kind: kind as i32,
                    detail,
                    position: Some(point(p.x as f64, p.y as f64, p.z as f64)),
                    count: *count,
                    subject: contact.map_or(String::new(), |c| c.subject().to_string()),
                    agent_id: match contact {
                        Some(crate::sim::Contact::Agent(_, id)) => id,
                        _ => 0,
                    },
                },
                att,
            )
        };
        if tick == 0 {
            event(
                &mut pubs,
                &sim,
                v1::EventKind::EpisodeStart,
                format!("scenario {} seed {}", sim.scenario.name, sim.seed),
                None,
            )?;
        }
        let clock = v1::Clock {
            stamp: Some(stamp(tick, att.sim_time_ns)),
            dt,
            mode: match opts.mode {
                StepMode::Lockstep => v1::StepMode::Lockstep,
                StepMode::Realtime => v1::StepMode::Realtime,
            } as i32,
            episode_id: opts.episode_id.clone(),
        };
        pubs.put(&Topic::Clock, &clock, att)?;
        let ego = ego_state(&sim);
        let nav = navigation(&sim);
        pubs.put(&Topic::Ego, &ego, att)?;
        pubs.put(&Topic::Navigation, &nav, att)?;
        pubs.put(&Topic::Transforms, &transforms(&sim), att)?;
        if !sim.traffic.agents.is_empty() {
            pubs.put(&Topic::GtAgents, &agent_states(&sim), att)?;
            pubs.put(&Topic::GtAgentsScene, &agents_scene(&sim), att)?;
        }
        if Simulation::is_keyframe(tick)
            && let Some(grid) = sim.occupancy(&sweeps)
        {
            pubs.put(
                &Topic::GtOccupancy,
                &crate::gt::voxel_grid(&grid, att.sim_time_ns),
                att,
            )?;
        }
        let captures = publish_sensors(&mut pubs, &sim, std::mem::take(&mut sweeps), att)?;
        let bundle = v1::FrameBundle {
            stamp: Some(stamp(tick, att.sim_time_ns)),
            ego: Some(ego),
            navigation: Some(nav),
            captures,
            keyframe: Simulation::is_keyframe(tick),
        };
        let bundle_sent = Instant::now();
        pubs.put(&Topic::Bundle, &bundle, att)?;
        let wall = start.elapsed().as_secs_f64();
        pubs.put(
            &Topic::Status,
            &status(
                &sim,
                v1::EpisodeState::Running,
                v1::Termination::Unspecified,
                &stats,
                wall,
            ),
            att,
        )?;

        // Take the control of this tick.
        let (chosen, applied_status) = match opts.mode {
            StepMode::Lockstep => {
                let deadline =
                    Instant::now() + Duration::from_millis(sim.scenario.episode.control_timeout_ms);
                let mut found = None;
                while found.is_none() && !stop.load(Ordering::Relaxed) {
                    let left = deadline.saturating_duration_since(Instant::now());
                    if left.is_zero() {
                        break;
                    }
                    let Some(sample) = controls
                        .recv_timeout(left.min(Duration::from_millis(100)))
                        .map_err(zerr)?
                    else {
                        continue;
                    };
                    match check(&sample) {
                        Checked::Malformed(why) => {
                            stats.rejected += 1;
                            event(&mut pubs, &sim, v1::EventKind::ControlMalformed, why, None)?;
                        }
                        Checked::Valid(c, _) if c.tick != tick => {
                            stats.wrong_tick += 1;
                            event(
                                &mut pubs,
                                &sim,
                                v1::EventKind::ControlWrongTick,
                                format!(
                                    "control stamped tick {} while waiting for tick {tick}; ignored",
                                    c.tick
                                ),
                                None,
                            )?;
                        }
                        Checked::Valid(c, clamped) => {
                            round_trips_us.push(bundle_sent.elapsed().as_secs_f64() * 1e6);
                            found = Some((c, clamped));
                        }
                    }
                }
                match found {
                    Some((c, clamped)) => {
                        stats.consecutive_timeouts = 0;
                        if clamped {
                            stats.clamped += 1;
                            event(
                                &mut pubs,
                                &sim,
                                v1::EventKind::ControlClamped,
                                format!(
                                    "control for tick {tick} out of range (steer {}, throttle {}, brake {}); clamped",
                                    c.steer, c.throttle, c.brake
                                ),
                                None,
                            )?;
                        }
                        (Some(c), if clamped { "clamped" } else { "ok" })
                    }
                    None => {
                        if stop.load(Ordering::Relaxed) {
                            break v1::Termination::Interrupted;
                        }
                        stats.timeouts += 1;
                        stats.consecutive_timeouts += 1;
                        event(
                            &mut pubs,
                            &sim,
                            v1::EventKind::ControlTimeout,
                            format!(
                                "no control for tick {tick} within {} ms; braking",
                                sim.scenario.episode.control_timeout_ms
                            ),
                            None,
                        )?;
                        (None, "timeout_brake")
                    }
                }
            }
            StepMode::Realtime => {
                while let Some(sample) = controls.try_recv().map_err(zerr)? {
                    match check(&sample) {
                        Checked::Malformed(why) => {
                            stats.rejected += 1;
                            event(&mut pubs, &sim, v1::EventKind::ControlMalformed, why, None)?;
                        }
                        Checked::Valid(c, clamped) => {
                            if clamped {
                                stats.clamped += 1;
                                event(
                                    &mut pubs,
                                    &sim,
                                    v1::EventKind::ControlClamped,
                                    format!("control for tick {} out of range; clamped", c.tick),
                                    None,
                                )?;
                            }
                            latest = Some(c);
                            last_control_wall = Instant::now();
                        }
                    }
                }
                let fresh = last_control_wall.elapsed()
                    < Duration::from_millis(sim.scenario.episode.control_timeout_ms);
                if latest.is_some() && fresh {
                    stats.consecutive_timeouts = 0;
                    (latest.clone(), "latest")
                } else {
                    stats.timeouts += 1;
                    stats.consecutive_timeouts += 1;
                    event(
                        &mut pubs,
                        &sim,
                        v1::EventKind::ControlTimeout,
                        format!("no fresh control at tick {tick}; braking"),
                        None,
                    )?;
                    (None, "timeout_brake")
                }
            }
        };
        let act = chosen.as_ref().map(actuation).unwrap_or(BRAKE);
        pubs.put(
            &Topic::AppliedControl,
            &v1::AppliedControl {
                stamp: Some(stamp(tick, att.sim_time_ns)),
                steer: act.steer as f64,
                throttle: act.throttle as f64,
                brake: act.brake as f64,
                reverse: act.reverse,
                received: chosen,
                status: applied_status.into(),
            },
            att,
        )?;
        if stop.load(Ordering::Relaxed) {
            break v1::Termination::Interrupted;
        }
        if stats.consecutive_timeouts >= sim.scenario.episode.max_consecutive_timeouts {
            break v1::Termination::PolicyUnresponsive;
        }

        let (report, new_sweeps): (TickReport, _) = sim.step(act);
        sweeps = new_sweeps;
        if report.left_road {
            let (kind, detail) = match &report.entered_closed {
                Some((region, id)) => (
                    v1::EventKind::ClosedZone,
                    format!(
                        "entered {} {id} (closed) at s = {:.1} m, lateral {:.1} m",
                        region.name(),
                        sim.projection.s,
                        sim.projection.lateral
                    ),
                ),
                None => (
                    v1::EventKind::OffRoad,
                    format!(
                        "left the road at s = {:.1} m, lateral {:.1} m",
                        sim.projection.s, sim.projection.lateral
                    ),
                ),
            };
            event(&mut pubs, &sim, kind, detail, None)?;
        }
        if let Some((junction, kind, id)) = &report.failed_to_yield {
            let machine = crate::sim::Contact::Agent(*kind, *id);
            event(
                &mut pubs,
                &sim,
                v1::EventKind::FailedToYield,
                format!(
                    "entered {junction} at s = {:.1} m ahead of {} {id}, which had the right of way",
                    sim.projection.s,
                    machine.subject()
                ),
                Some(machine),
            )?;
        }
        if report.back_on_road {
            event(
                &mut pubs,
                &sim,
                v1::EventKind::BackOnRoad,
                format!("back on the road at s = {:.1} m", sim.projection.s),
                None,
            )?;
        }
        if report.collided {
            event(
                &mut pubs,
                &sim,
                v1::EventKind::Collision,
                match report.collided_with {
                    Some(c @ crate::sim::Contact::Agent(_, id)) => {
                        format!("chassis contact with {} {id}", c.subject())
                    }
                    Some(c) => format!("chassis contact with the terrain ({})", c.subject()),
                    None => "chassis contact".into(),
                },
                report.collided_with,
            )?;
        }
        if let Some(end) = report.ending {
            break match end {
                Ending::RouteCompleted => v1::Termination::RouteCompleted,
                Ending::Collision => v1::Termination::Collision,
                Ending::OffRoad => v1::Termination::OffRoad,
                Ending::Timeout => v1::Termination::Timeout,
            };
        }
        if opts.mode == StepMode::Realtime {
            let next = start + Duration::from_secs_f64(sim.tick as f64 * dt);
            if let Some(wait) = next.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
        }
    };

    let wall = start.elapsed().as_secs_f64();
    let att = Attachment {
        tick: sim.tick,
        sim_time_ns: sim.sim_time_ns(),
    };
    let end_event = v1::EpisodeEvent {
        stamp: Some(stamp(sim.tick, att.sim_time_ns)),
        kind: v1::EventKind::EpisodeEnd as i32,
        detail: format!("{:?}", termination),
        position: None,
        count: 1,
        ..Default::default()
    };
    pubs.put(&Topic::Events, &end_event, att)?;
    pubs.put(
        &Topic::Status,
        &status(&sim, v1::EpisodeState::Finished, termination, &stats, wall),
        att,
    )?;
    drop(pubs);
    // Closing flushes what is queued before the process exits.
    session.close().wait().map_err(zerr)?;
    Ok(Outcome {
        termination,
        route_completion: sim.route_completion(),
        ticks: sim.tick,
        sim_time_s: sim.tick as f64 * dt,
        wall_time_s: wall,
        controls_rejected: stats.rejected,
        controls_clamped: stats.clamped,
        control_timeouts: stats.timeouts,
        round_trips_us,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::Scenario;

    /// `sim/tf` roots `world` in the map's CRS when it has one (exactly,
    /// in f64), and a camera's calibration carries its distortion.
    #[test]
    fn world_is_placed_in_the_maps_crs_and_calibration_carries_the_lens() {
        let mut scn = Scenario::load("haul-road-short").expect("builtin");
        let mut camera = Scenario::load("haul-road-full-suite")
            .expect("builtin")
            .camera[0]
            .clone();
        camera.distortion = [-0.2, 0.05, 0.001, -0.001, 0.0];
        scn.camera = vec![camera.clone()];
        let mut sim = Simulation::new(scn, 1).expect("world");
        let parent_of_world = |sim: &Simulation| {
            transforms(sim)
                .transforms
                .into_iter()
                .find(|t| t.child_frame_id == "world")
        };
        assert!(
            parent_of_world(&sim).is_none(),
            "a generated world is the root"
        );
        sim.world.origin_m = [499_000.0, 7_000_000.0];
        sim.world.epsg = Some(32750);
        let crs = parent_of_world(&sim).expect("the CRS frame");
        assert_eq!(crs.parent_frame_id, "epsg_32750");
        let v = crs.translation.expect("translation");
        assert_eq!((v.x, v.y, v.z), (499_000.0, 7_000_000.0, 0.0));
        sim.world.epsg = None;
        assert_eq!(
            parent_of_world(&sim)
                .expect("the map frame")
                .parent_frame_id,
            "map"
        );
        let cal = calibration(&sim.cameras[0], 0);
        assert_eq!(cal.distortion_model, "plumb_bob");
        assert_eq!(cal.d, camera.distortion.to_vec());
        assert_eq!((cal.width, cal.height), (camera.width, camera.height));
    }
}
