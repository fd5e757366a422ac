//! Hosts a `Policy` as a Zenoh process: fetches the route, answers every
//! frame bundle with a control stamped with the bundle's tick, and exits when
//! the episode's final status arrives.

use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use mineloop_protocol::foxglove::PointCloud;
use mineloop_protocol::v1;
use mineloop_protocol::{Attachment, Keys, Topic, ZenohArgs, decode, encode};
use zenoh::Wait;
use zenoh::qos::CongestionControl;

use crate::{Observation, Policy};

/// Where the policy node connects by default: the simulator's default.
pub const DEFAULT_CONNECT: &str = "tcp/127.0.0.1:7447";

/// Options of a policy node.
#[derive(Clone, Debug)]
pub struct NodeOptions {
    /// Session id.
    pub session: String,
    /// Zenoh options; with no `--connect`, connects to `DEFAULT_CONNECT`.
    pub zenoh: ZenohArgs,
    /// How long to wait for the simulator's route before giving up.
    pub startup_timeout: Duration,
}

/// A policy node that cannot run.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    /// Bad Zenoh configuration.
    #[error(transparent)]
    Config(#[from] mineloop_protocol::ConfigError),
    /// Bad session id.
    #[error(transparent)]
    Key(#[from] mineloop_protocol::KeyError),
    /// Zenoh refused an operation.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// The simulator never answered.
    #[error(
        "no route on {key} after {secs:.0} s: is mineloop-sim running with --session {session}?"
    )]
    NoRoute {
        /// Queried key.
        key: String,
        /// Seconds waited.
        secs: f64,
        /// Session id.
        session: String,
    },
}

fn zerr(e: impl std::fmt::Display) -> NodeError {
    NodeError::Zenoh(e.to_string())
}

/// What a node did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct NodeSummary {
    /// Controls sent.
    pub controls: u64,
    /// Bundles that could not be decoded.
    pub bad_bundles: u64,
    /// Termination reported by the simulator's final status, if seen.
    pub termination: Option<v1::Termination>,
}

fn fetch_route(
    session: &zenoh::Session,
    keys: &Keys,
    opts: &NodeOptions,
    stop: &AtomicBool,
) -> Result<v1::Route, NodeError> {
    let key = keys.key(&Topic::Route);
    let start = Instant::now();
    while start.elapsed() < opts.startup_timeout && !stop.load(Ordering::Relaxed) {
        let replies = session
            .get(key.clone())
            .timeout(Duration::from_millis(500))
            .wait()
            .map_err(zerr)?;
        while let Ok(reply) = replies.recv() {
            if let Ok(sample) = reply.result() {
                match decode::<v1::Route>(&sample.payload().to_bytes()) {
                    Ok(route) => return Ok(route),
                    Err(e) => tracing::warn!("route reply rejected: {e}"),
                }
            }
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    Err(NodeError::NoRoute {
        key,
        secs: opts.startup_timeout.as_secs_f64(),
        session: opts.session.clone(),
    })
}

/// Runs `policy` until the episode finishes or `stop` is set.
pub fn run_node(
    policy: &mut dyn Policy,
    opts: &NodeOptions,
    stop: Arc<AtomicBool>,
) -> Result<NodeSummary, NodeError> {
    let keys = Keys::new(&opts.session)?;
    let mut zargs = opts.zenoh.clone();
    if zargs.connect.is_empty() && zargs.zenoh_config.is_none() {
        zargs.connect.push(DEFAULT_CONNECT.to_string());
    }
    let config = mineloop_protocol::zenoh_config(&zargs, &["tcp/127.0.0.1:0"])?;
    let session = zenoh::open(config).wait().map_err(zerr)?;
    let bundles = session
        .declare_subscriber(keys.key(&Topic::Bundle))
        .wait()
        .map_err(zerr)?;
    let status = session
        .declare_subscriber(keys.key(&Topic::Status))
        .wait()
        .map_err(zerr)?;
    let sensors = if policy.wants_lidar() {
        Some(
            session
                .declare_subscriber(keys.all_sensors())
                .wait()
                .map_err(zerr)?,
        )
    } else {
        None
    };
    let gt_agents = if policy.privileged() {
        Some(
            session
                .declare_subscriber(keys.key(&Topic::GtAgents))
                .wait()
                .map_err(zerr)?,
        )
    } else {
        None
    };
    let publisher = session
        .declare_publisher(keys.key(&Topic::Control))
        .congestion_control(CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(zerr)?;
    let route = fetch_route(&session, &keys, opts, &stop)?;
    policy.reset(&route);
    tracing::info!(
        policy = policy.name(),
        route_m = route.length_m,
        "policy ready"
    );
    let _token = session
        .liveliness()
        .declare_token(keys.alive("policy"))
        .wait()
        .map_err(zerr)?;

    let mut summary = NodeSummary::default();
    let mut pending_clouds: HashMap<String, (u64, PointCloud)> = HashMap::new();
    while !stop.load(Ordering::Relaxed) {
        while let Some(s) = status.try_recv().map_err(zerr)? {
            if let Ok(st) = decode::<v1::EpisodeStatus>(&s.payload().to_bytes())
                && st.state == v1::EpisodeState::Finished as i32
            {
                summary.termination = v1::Termination::try_from(st.termination).ok();
                return finish(session, summary);
            }
        }
        let Some(sample) = bundles
            .recv_timeout(Duration::from_millis(100))
            .map_err(zerr)?
        else {
            continue;
        };
        let bundle = match decode::<v1::FrameBundle>(&sample.payload().to_bytes()) {
            Ok(b) => b,
            Err(e) => {
                summary.bad_bundles += 1;
                tracing::warn!("{e}");
                continue;
            }
        };
        let tick = bundle.stamp.as_ref().map_or(0, |s| s.tick);
        let mut obs = Observation {
            bundle,
            lidar: Vec::new(),
            agents: None,
        };
        if let Some(sub) = &gt_agents {
            // Published before the bundle of the same tick, on the same link.
            while let Some(s) = sub.try_recv().map_err(zerr)? {
                match decode::<v1::AgentStates>(&s.payload().to_bytes()) {
                    Ok(a) if a.stamp.as_ref().map_or(0, |s| s.tick) == tick => obs.agents = Some(a),
                    Ok(_) => {}
                    Err(e) => tracing::warn!("gt/agents: {e}"),
                }
            }
        }
        if let Some(sub) = &sensors {
            // Sensor payloads are published before their bundle on the same
            // link, so they are already queued; keep the ones of this tick.
            while let Some(s) = sub.try_recv().map_err(zerr)? {
                let att = s
                    .attachment()
                    .and_then(|a| Attachment::from_bytes(&a.to_bytes()).ok());
                if let (Some(att), Ok(pc)) = (att, decode::<PointCloud>(&s.payload().to_bytes())) {
                    pending_clouds.insert(s.key_expr().to_string(), (att.tick, pc));
                }
            }
            for cap in &obs.bundle.captures {
                let key = format!("{}/{}", keys.prefix(), cap.key);
                if let Some((t, pc)) = pending_clouds.remove(&key)
                    && t == tick
                {
                    obs.lidar.push((cap.sensor_id.clone(), pc));
                }
            }
        }
        let mut control = policy.act(&obs);
        control.tick = tick;
        if control.source.is_empty() {
            control.source = policy.name().to_string();
        }
        let sim_ns = obs
            .bundle
            .stamp
            .as_ref()
            .and_then(|s| s.sim_time.as_ref())
            .map_or(0, mineloop_protocol::timestamp_to_nanos);
        publisher
            .put(encode(&control))
            .attachment(
                Attachment {
                    tick,
                    sim_time_ns: sim_ns,
                }
                .to_bytes()
                .to_vec(),
            )
            .wait()
            .map_err(zerr)?;
        summary.controls += 1;
    }
    finish(session, summary)
}

fn finish(session: zenoh::Session, summary: NodeSummary) -> Result<NodeSummary, NodeError> {
    session.close().wait().map_err(zerr)?;
    Ok(summary)
}
