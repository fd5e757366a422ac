//! Benchmark programs (not tests): the lockstep control round trip against
//! a raw Zenoh ping-pong of the same payload sizes measured in the same run,
//! and headless simulation speed with and without LiDAR.

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use mineloop_policy::{Observation, Policy, RouteFollower};
use mineloop_protocol::v1::FrameBundle;
use mineloop_protocol::{Keys, ZenohArgs, encode, zenoh_config};
use mineloop_sim::server::{ego_state, navigation, route_msg};
use mineloop_sim::vehicle::Actuation;
use mineloop_sim::{Scenario, Simulation};
use zenoh::Wait;
use zenoh::qos::CongestionControl;

/// Median and 99th percentile of a sample (sorted copy).
pub fn median_p99(v: &[f64]) -> (f64, f64) {
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let at = |q: f64| s[((s.len() - 1) as f64 * q).round() as usize];
    (at(0.5), at(0.99))
}

/// Sizes of the lockstep messages: an encoded frame bundle without sensors
/// and an encoded control, taken from a real simulation.
pub fn lockstep_payload_sizes() -> anyhow::Result<(usize, usize)> {
    let mut scn = Scenario::load(mineloop_sim::DEFAULT_SCENARIO)?;
    scn.lidar.clear();
    let sim = Simulation::new(scn, 7)?;
    let bundle = FrameBundle {
        stamp: Some(mineloop_protocol::stamp(100, 10_000_000_000)),
        ego: Some(ego_state(&sim)),
        navigation: Some(navigation(&sim)),
        captures: vec![],
        keyframe: false,
    };
    let control = mineloop_protocol::v1::Control {
        tick: 100,
        steer: -0.123,
        throttle: 0.456,
        brake: 0.0,
        reverse: false,
        source: "route-follower".into(),
    };
    Ok((encode(&bundle).len(), encode(&control).len()))
}

/// The answering side of the raw ping-pong: a peer that echoes every ping
/// with `size` bytes, as a policy answers bundles with controls.
pub fn pong(session: &str, endpoint: &str, size: usize) -> anyhow::Result<()> {
    let keys = Keys::new(session)?;
    let args = ZenohArgs {
        connect: vec![endpoint.to_string()],
        ..Default::default()
    };
    let z = zenoh::open(zenoh_config(&args, &["tcp/127.0.0.1:0"])?)
        .wait()
        .map_err(anyhow::Error::msg)?;
    let sub = z
        .declare_subscriber(format!("{}/perf/ping", keys.prefix()))
        .wait()
        .map_err(anyhow::Error::msg)?;
    let publisher = z
        .declare_publisher(format!("{}/perf/pong", keys.prefix()))
        .congestion_control(CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(anyhow::Error::msg)?;
    let _token = z
        .liveliness()
        .declare_token(keys.alive("pong"))
        .wait()
        .map_err(anyhow::Error::msg)?;
    let reply = vec![0x5au8; size];
    while let Ok(s) = sub.recv() {
        if s.payload().is_empty() {
            break;
        }
        publisher
            .put(reply.clone())
            .wait()
            .map_err(anyhow::Error::msg)?;
    }
    Ok(())
}

struct Kill(Child);
impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Raw Zenoh ping-pong between this process (router on `endpoint`, like the
/// simulator) and a `pong` child (peer, like a policy): round trips in us.
/// `gap` idles between pings, as a simulator busy stepping leaves its
/// policy idle between ticks (an idle process wakes up more slowly).
pub fn raw_ping_pong(
    bin_dir: &Path,
    req: usize,
    resp: usize,
    n: usize,
    gap: Duration,
) -> anyhow::Result<Vec<f64>> {
    let session = format!("perf-pp-{}", std::process::id());
    let keys = Keys::new(&session)?;
    let port = crate::free_port()?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let args = ZenohArgs {
        listen: vec![endpoint.clone()],
        ..Default::default()
    };
    let mut cfg = zenoh_config(&args, &[])?;
    cfg.insert_json5("mode", "\"router\"")
        .map_err(anyhow::Error::msg)?;
    let z = zenoh::open(cfg).wait().map_err(anyhow::Error::msg)?;
    let sub = z
        .declare_subscriber(format!("{}/perf/pong", keys.prefix()))
        .wait()
        .map_err(anyhow::Error::msg)?;
    let publisher = z
        .declare_publisher(format!("{}/perf/ping", keys.prefix()))
        .congestion_control(CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(anyhow::Error::msg)?;
    let _child = Kill(
        Command::new(bin_dir.join("mineloop-perf"))
            .args([
                "pong",
                "--session",
                &session,
                "--connect",
                &endpoint,
                "--size",
                &resp.to_string(),
            ])
            .stdin(Stdio::null())
            .spawn()?,
    );
    let start = Instant::now();
    loop {
        let replies = z
            .liveliness()
            .get(keys.alive("pong"))
            .timeout(Duration::from_millis(200))
            .wait()
            .map_err(anyhow::Error::msg)?;
        if std::iter::from_fn(|| replies.recv().ok()).any(|r| r.result().is_ok()) {
            break;
        }
        anyhow::ensure!(
            start.elapsed() < Duration::from_secs(20),
            "pong process never came up"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let ping = vec![0xa5u8; req.max(1)];
    let mut out = Vec::with_capacity(n);
    for i in 0..n + n / 10 {
        if !gap.is_zero() {
            std::thread::sleep(gap);
        }
        let t = Instant::now();
        publisher
            .put(ping.clone())
            .wait()
            .map_err(anyhow::Error::msg)?;
        sub.recv_timeout(Duration::from_secs(5))
            .map_err(anyhow::Error::msg)?
            .ok_or_else(|| anyhow::anyhow!("pong timed out"))?;
        if i >= n / 10 {
            out.push(t.elapsed().as_secs_f64() * 1e6);
        }
    }
    publisher
        .put(Vec::<u8>::new())
        .wait()
        .map_err(anyhow::Error::msg)?;
    Ok(out)
}

/// Runs a real lockstep episode (mineloop-sim and mineloop-policy
/// processes) and returns the simulator's per-tick round trips in us, with
/// the episode's sim and wall seconds.
pub fn lockstep_round_trips(
    bin_dir: &Path,
    sim_extra: &[&str],
) -> anyhow::Result<(Vec<f64>, f64, f64)> {
    let session = format!("perf-ls-{}-{}", std::process::id(), crate::free_port()?);
    let endpoint = format!("tcp/127.0.0.1:{}", crate::free_port()?);
    let stats = std::env::temp_dir().join(format!("{session}.json"));
    let stats_s = stats.display().to_string();
    let mut sim_args = vec![
        "--session",
        &session,
        "--listen",
        &endpoint,
        "--wait-for",
        "policy",
        "--stats-out",
        &stats_s,
    ];
    sim_args.extend_from_slice(sim_extra);
    let mut sim = Kill(
        Command::new(bin_dir.join("mineloop-sim"))
            .args(&sim_args)
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .spawn()?,
    );
    let _policy = Kill(
        Command::new(bin_dir.join("mineloop-policy"))
            .args(["--session", &session, "--connect", &endpoint])
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()?,
    );
    let status = sim.0.wait()?;
    anyhow::ensure!(status.success(), "mineloop-sim failed: {status}");
    let text = std::fs::read_to_string(&stats)?;
    let _ = std::fs::remove_file(&stats);
    let v: serde_json::Value = serde_json::from_str(&text)?;
    let rtts = v["round_trips_us"]
        .as_array()
        .map(|a| a.iter().filter_map(|x| x.as_f64()).collect())
        .unwrap_or_default();
    Ok((
        rtts,
        v["sim_time_s"].as_f64().unwrap_or(0.0),
        v["wall_time_s"].as_f64().unwrap_or(0.0),
    ))
}

/// Headless speed: the simulation and the route follower in one process,
/// no networking. Returns (simulated s per wall s, rays per second).
pub fn headless_speed(lidar: Option<(u32, u32)>, seconds: f64) -> anyhow::Result<(f64, f64)> {
    let mut scn = Scenario::load(mineloop_sim::DEFAULT_SCENARIO)?;
    match lidar {
        None => scn.lidar.clear(),
        Some((beams, cols)) => {
            for l in &mut scn.lidar {
                l.beams = beams;
                l.columns = cols;
            }
        }
    }
    drive_headless(scn, None, seconds)
}

/// Headless closed loop (route follower in-process) on `scenario` with
/// its LiDARs cast (and, with `cameras`, its cameras rendered) on
/// `threads` threads. Returns (simulated s per wall s,
/// rays cast per wall s).
pub fn suite_speed(
    scenario: &str,
    threads: usize,
    seconds: f64,
    cameras: bool,
) -> anyhow::Result<(f64, f64)> {
    let mut scn = Scenario::load(scenario)?;
    if !cameras {
        scn.camera.clear();
    }
    drive_headless(scn, Some(threads), seconds)
}

/// Drives `scn` (seed 7) with the route follower in-process for `seconds`
/// of simulated time or until the episode ends, rendering and encoding the
/// cameras due on each tick as the simulator process does, with the LiDARs
/// and cameras on `threads` threads (every core when `None`). Returns
/// (simulated s per wall s, rays cast per wall s).
fn drive_headless(
    scn: Scenario,
    threads: Option<usize>,
    seconds: f64,
) -> anyhow::Result<(f64, f64)> {
    let rays_per_tick: usize = scn
        .lidar
        .iter()
        .map(|l| (l.beams * l.columns) as usize)
        .sum();
    let mut sim = Simulation::new(scn, 7)?;
    if let Some(t) = threads {
        sim.lidar_threads = t;
    }
    let mut policy = RouteFollower::default();
    policy.reset(&route_msg(&sim));
    let ticks = (seconds / sim.dt()).round() as usize;
    let start = Instant::now();
    for _ in 0..ticks {
        // As the simulator process does: the frames' buffers go back.
        for r in sim.render_cameras(&sim.cameras_due(), true) {
            sim.recycle(r.frame);
        }
        let (report, _) = follow_one_tick(&mut sim, &mut policy);
        if report.ending.is_some() {
            break;
        }
    }
    let wall = start.elapsed().as_secs_f64();
    Ok((
        sim.tick as f64 * sim.dt() / wall,
        rays_per_tick as f64 * sim.tick as f64 / wall,
    ))
}

/// One tick of the in-process route follower: it sees the ego state and
/// navigation, and its control steps the simulation.
fn follow_one_tick(
    sim: &mut Simulation,
    policy: &mut RouteFollower,
) -> (mineloop_sim::sim::TickReport, Vec<mineloop_sim::sim::Sweep>) {
    let obs = Observation {
        bundle: FrameBundle {
            ego: Some(ego_state(sim)),
            navigation: Some(navigation(sim)),
            ..Default::default()
        },
        lidar: vec![],
        agents: None,
    };
    let c = policy.act(&obs);
    sim.step(Actuation {
        steer: c.steer as f32,
        throttle: c.throttle as f32,
        brake: c.brake as f32,
        reverse: false,
    })
}

/// Renders the six cameras of `scenario` at its route start `frames`
/// times on `threads` threads. Returns (pixels rendered per s, time to
/// render and JPEG-encode a frame set in ms, JPEG bytes per frame set).
pub fn camera_speed(
    scenario: &str,
    threads: usize,
    frames: usize,
) -> anyhow::Result<(f64, f64, usize)> {
    let scn = Scenario::load(scenario)?;
    let mut sim = Simulation::new(scn, 7)?;
    sim.lidar_threads = threads;
    let all: Vec<usize> = (0..sim.cameras.len()).collect();
    anyhow::ensure!(!all.is_empty(), "scenario {scenario} has no cameras");
    let pixels: usize = sim
        .cameras
        .iter()
        .map(|c| (c.spec.width * c.spec.height) as usize)
        .sum();
    let start = Instant::now();
    for _ in 0..frames {
        for r in sim.render_cameras(&all, false) {
            sim.recycle(r.frame);
        }
    }
    let rate = (pixels * frames) as f64 / start.elapsed().as_secs_f64();
    // Rendering and encoding together, as the simulator does.
    let start = Instant::now();
    let mut bytes = 0;
    for _ in 0..frames {
        bytes = 0;
        for r in sim.render_cameras(&all, true) {
            bytes += r
                .jpeg
                .unwrap_or(Ok(Vec::new()))
                .map_err(anyhow::Error::msg)?
                .len();
            sim.recycle(r.frame);
        }
    }
    let both = start.elapsed().as_secs_f64() / frames as f64 * 1e3;
    Ok((rate, both, bytes))
}

/// What the full LiDAR suite returns at the start of `scenario` under
/// `weather`: (points, points nearer than 10 m, points farther than 50 m).
pub fn weather_returns(
    scenario: &str,
    weather: mineloop_sim::weather::WeatherSpec,
) -> anyhow::Result<(usize, usize, usize)> {
    let mut scn = Scenario::load(scenario)?;
    scn.weather = weather;
    scn.camera.clear();
    let mut sim = Simulation::new(scn, 7)?;
    let (mut all, mut near, mut far) = (0, 0, 0);
    for sw in sim.initial_sweeps() {
        for (p, _) in mineloop_sim::lidar::unpack(&sw.data) {
            let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
            all += 1;
            near += usize::from(r < 10.0);
            far += usize::from(r > 50.0);
        }
    }
    Ok((all, near, far))
}

/// Speed of the world alone: `agents` machines (about half per lane) on a
/// 3 km two-lane haul road, the ego parked at the start with its brakes on,
/// sensors off, one core; with `bays`, a loading and a dumping pad at the
/// road's ends, so the trucks run the load-haul-dump cycle through their
/// bays. Returns (simulated s per wall s, agents placed, mean agents on
/// the road while measuring).
pub fn world_speed(
    agents: usize,
    seconds: f64,
    bays: bool,
    far_full_rate: bool,
) -> anyhow::Result<(f64, usize, f64)> {
    let mut scn = Scenario::load("haul-road-long")?;
    scn.traffic.far_full_rate = far_full_rate;
    if bays {
        scn.loading_area = Some(Default::default());
        scn.dumping_area = Some(Default::default());
    }
    scn.lidar.clear();
    scn.terrain.size_m = 3200.0;
    scn.terrain.resolution_m = 2.0;
    scn.road.length_m = 3000.0;
    scn.episode.time_limit_s = 1e6;
    let per_km = agents as f64 / (2.0 * scn.road.length_m / 1000.0);
    scn.traffic.same_direction_per_km = per_km;
    scn.traffic.oncoming_per_km = per_km;
    scn.traffic.ego_clearance_m = 20.0;
    let mut sim = Simulation::new(scn, 7)?;
    let placed = sim.traffic.agents.len();
    let ticks = (seconds / sim.dt()).round() as usize;
    let hold = Actuation {
        brake: 1.0,
        ..Default::default()
    };
    let mut on_road = 0usize;
    let start = Instant::now();
    for _ in 0..ticks {
        let (report, _) = sim.step(hold);
        on_road += sim
            .traffic
            .agents
            .iter()
            .filter(|a| mineloop_sim::traffic::Traffic::is_on_road(a))
            .count();
        anyhow::ensure!(
            report.ending.is_none(),
            "the parked ego's episode ended: {:?}",
            report.ending
        );
    }
    let wall = start.elapsed().as_secs_f64();
    Ok((
        sim.tick as f64 * sim.dt() / wall,
        placed,
        on_road as f64 / ticks.max(1) as f64,
    ))
}

/// Terrain ray casting on the OS2-128 pattern (128 beams over 22.5 degrees,
/// 1024 columns) from the default LiDAR mount at the route start: parry's
/// generic heightfield cast against MineLoop's pyramid caster, same rays.
/// Returns (parry rays/s, pyramid rays/s, hits, largest distance difference
/// in metres, rays whose hit/miss differs).
pub fn raycast_comparison(sweeps: usize) -> anyhow::Result<(f64, f64, usize, f32, usize)> {
    use rapier3d::prelude::{QueryFilter, Ray, Vector};
    let mut scn = Scenario::load(mineloop_sim::DEFAULT_SCENARIO)?;
    let mount = scn
        .lidar
        .first()
        .cloned()
        .ok_or_else(|| anyhow::anyhow!("default scenario has no LiDAR"))?;
    scn.lidar.clear();
    // Terrain only: parry would also hit the machines.
    scn.traffic = Default::default();
    scn.obstacle.clear();
    let sim = Simulation::new(scn, 7)?;
    let lidar = mineloop_sim::lidar::Lidar::new(mineloop_sim::scenario::LidarSpec {
        columns: 1024,
        beams: 128,
        ..mount
    });
    let sensor = sim.ego_pose() * lidar.mount;
    let half = (22.5f32 / 2.0).to_radians();
    let mut dirs = Vec::with_capacity(128 * 1024);
    for c in 0..1024 {
        let az = std::f32::consts::TAU * c as f32 / 1024.0;
        for b in 0..128 {
            let el = half - 2.0 * half * b as f32 / 127.0;
            dirs.push(
                sensor.rotation * Vector::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin()),
            );
        }
    }
    let o = sensor.translation;
    let filter = QueryFilter::default().exclude_rigid_body(sim.truck.body);
    let query = sim.physics.query_pipeline_with_filter(filter);
    let t = Instant::now();
    let mut parry = Vec::with_capacity(dirs.len());
    for _ in 0..sweeps {
        parry.clear();
        parry.extend(
            dirs.iter()
                .map(|d| query.cast_ray(&Ray::new(o, *d), 200.0, true).map(|h| h.1)),
        );
    }
    let parry_rate = (sweeps * dirs.len()) as f64 / t.elapsed().as_secs_f64();
    let t = Instant::now();
    let mut ours = Vec::with_capacity(dirs.len());
    for _ in 0..sweeps {
        ours.clear();
        ours.extend(dirs.iter().map(|d| {
            sim.terrain_caster
                .cast(o.to_array(), d.to_array(), 200.0)
                .map(|h| h.t)
        }));
    }
    let our_rate = (sweeps * dirs.len()) as f64 / t.elapsed().as_secs_f64();
    let mut max_diff = 0f32;
    let mut mismatched = 0;
    let mut hits = 0;
    for (a, b) in parry.iter().zip(&ours) {
        match (a, b) {
            (Some(a), Some(b)) => {
                hits += 1;
                max_diff = max_diff.max((a - b).abs());
            }
            (None, None) => {}
            _ => mismatched += 1,
        }
    }
    Ok((parry_rate, our_rate, hits, max_diff, mismatched))
}

/// What one occupancy keyframe costs, median over the keyframes of a drive.
#[derive(Clone, Copy, Debug)]
pub struct OccupancyCost {
    /// Labelling from geometry (terrain and boxes), ms.
    pub geometry_ms: f64,
    /// Tracing the frame's LiDAR rays, ms.
    pub trace_ms: f64,
    /// Tracing the cameras' rays (the camera mask), ms.
    pub camera_ms: f64,
    /// Camera rays per keyframe.
    pub camera_rays: usize,
    /// Building and encoding the `foxglove.VoxelGrid`, ms.
    pub encode_ms: f64,
    /// The naive labelling baseline (terrain height and every box tested
    /// per voxel), ms.
    pub naive_ms: f64,
    /// Voxels per grid.
    pub voxels: usize,
    /// Rays traced per keyframe.
    pub rays: usize,
    /// Encoded message size (bytes).
    pub bytes: usize,
}

/// Drives `scenario` with the route follower for `keyframes` keyframes
/// (every 5th tick) and times the occupancy ground truth on each, against a
/// naive per-voxel labelling measured on the same grids.
pub fn occupancy_cost(
    scenario: &str,
    keyframes: usize,
    threads: usize,
) -> anyhow::Result<OccupancyCost> {
    use mineloop_sim::occupancy::{self, Class, OccupancyGrid, SEEN_BY_LIDAR, WorldBox};
    let mut scn = Scenario::load(scenario)?;
    scn.occupancy.enabled = true;
    let stride = occupancy::CAMERA_RAY_STRIDE_PX;
    let camera_rays: usize = scn
        .camera
        .iter()
        .map(|c| (c.width.div_ceil(stride) * c.height.div_ceil(stride)) as usize)
        .sum();
    let spec = scn.occupancy;
    let mut sim = Simulation::new(scn, 7)?;
    sim.lidar_threads = threads;
    let mut policy = RouteFollower::default();
    policy.reset(&route_msg(&sim));
    let (mut geo, mut tr, mut enc, mut naive) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut cam = Vec::new();
    let (mut voxels, mut rays_n, mut bytes) = (0, 0, 0);
    while geo.len() < keyframes {
        let (report, sweeps) = follow_one_tick(&mut sim, &mut policy);
        if report.ending.is_some() {
            break;
        }
        if !Simulation::is_keyframe(sim.tick) {
            continue;
        }
        let rays: Vec<_> = sweeps.iter().flat_map(|s| s.rays.iter().copied()).collect();
        let t0 = Instant::now();
        let mut g = occupancy::labels(&sim, &spec);
        let t1 = Instant::now();
        g.trace_all(&rays, SEEN_BY_LIDAR, threads);
        let t2 = Instant::now();
        occupancy::trace_cameras(&mut g, &sim, &spec);
        let t2c = Instant::now();
        cam.push((t2c - t2).as_secs_f64() * 1e3);
        let msg = mineloop_sim::gt::voxel_grid(&g, sim.sim_time_ns());
        bytes = encode(&msg).len();
        let t3 = Instant::now();
        // Naive: every voxel asks the terrain and tests every box.
        let ego = sim.ego_pose();
        let fwd = ego.rotation * rapier3d::prelude::Vector::X;
        let t = ego.translation;
        let mut n = OccupancyGrid::around(
            &spec,
            [t.x as f64, t.y as f64, t.z as f64],
            (fwd.y as f64).atan2(fwd.x as f64),
        );
        let boxes: Vec<WorldBox> = sim
            .traffic
            .agents
            .iter()
            .map(|a| {
                let s = a.spec();
                WorldBox {
                    pose: a.pose,
                    half: [s.length_m / 2.0, s.width_m / 2.0, s.height_m / 2.0],
                    class: occupancy::class_of(a.kind),
                }
            })
            .collect();
        let (nx, ny, nz) = n.dims;
        for iz in 0..nz {
            for iy in 0..ny {
                for ix in 0..nx {
                    let p = n.centre(ix, iy, iz);
                    let mut l = if p[2] < sim.world.terrain.height_at(p[0], p[1]) {
                        Class::Terrain as u8
                    } else {
                        Class::Free as u8
                    };
                    for b in &boxes {
                        let q = b.pose.inverse()
                            * rapier3d::prelude::Vector::new(p[0] as f32, p[1] as f32, p[2] as f32);
                        if (q.x.abs() as f64) <= b.half[0]
                            && (q.y.abs() as f64) <= b.half[1]
                            && (q.z.abs() as f64) <= b.half[2]
                        {
                            l = b.class as u8;
                        }
                    }
                    let i = n.index(ix, iy, iz);
                    n.label[i] = l;
                }
            }
        }
        let t4 = Instant::now();
        std::hint::black_box(&n.label);
        geo.push((t1 - t0).as_secs_f64() * 1e3);
        tr.push((t2 - t1).as_secs_f64() * 1e3);
        enc.push((t3 - t2c).as_secs_f64() * 1e3);
        naive.push((t4 - t3).as_secs_f64() * 1e3);
        voxels = g.label.len();
        rays_n = rays.len();
    }
    anyhow::ensure!(!geo.is_empty(), "the episode ended before a keyframe");
    Ok(OccupancyCost {
        geometry_ms: median_p99(&geo).0,
        trace_ms: median_p99(&tr).0,
        camera_ms: median_p99(&cam).0,
        camera_rays,
        encode_ms: median_p99(&enc).0,
        naive_ms: median_p99(&naive).0,
        voxels,
        rays: rays_n,
        bytes,
    })
}
