//! MineLoop policies: the `Policy` trait (observation in, control out), the
//! reusable trajectory-to-control `controller`, the `RouteFollower`, and the
//! `node` that hosts any policy as a Zenoh process.

pub mod controller;
pub mod expert;
pub mod node;
pub mod route_follower;
pub mod scripted;

pub use controller::{TrajectoryController, TrajectoryPoint};
pub use expert::Expert;
pub use node::{NodeOptions, run_node};
pub use route_follower::RouteFollower;
pub use scripted::Scripted;

use mineloop_protocol::foxglove::PointCloud;
use mineloop_protocol::v1::{AgentStates, Control, FrameBundle, Route};

/// Everything a policy sees at one tick.
#[derive(Clone, Debug, Default)]
pub struct Observation {
    /// The tick's frame bundle: ego state, navigation, captures.
    pub bundle: FrameBundle,
    /// The LiDAR sweeps the bundle lists, by sensor id (only when the policy
    /// asks for them with `Policy::wants_lidar`).
    pub lidar: Vec<(String, PointCloud)>,
    /// The tick's privileged ground truth (`gt/agents`): only for a policy
    /// that says it is `Policy::privileged`.
    pub agents: Option<AgentStates>,
}

/// Control period assumed before two bundles have been seen (s).
const DEFAULT_DT: f64 = 0.1;

/// The control period: the simulation time between this bundle and the
/// last one answered (`last_sim_ns`, updated), or 0.1 s at the first.
pub fn control_period(obs: &Observation, last_sim_ns: &mut Option<u64>) -> f64 {
    let now = obs
        .bundle
        .stamp
        .as_ref()
        .and_then(|s| s.sim_time.as_ref())
        .map(mineloop_protocol::timestamp_to_nanos);
    let dt = match (now, *last_sim_ns) {
        (Some(n), Some(l)) if n > l => (n - l) as f64 * 1e-9,
        _ => DEFAULT_DT,
    };
    *last_sim_ns = now;
    dt
}

/// A driving policy.
pub trait Policy: Send {
    /// Name written into every control it sends.
    fn name(&self) -> &str;
    /// Called once with the episode's route before the first tick.
    fn reset(&mut self, route: &Route);
    /// Steering, throttle and brake for one tick; the node stamps the tick.
    fn act(&mut self, obs: &Observation) -> Control;
    /// Whether the node should gather LiDAR sweeps into observations.
    fn wants_lidar(&self) -> bool {
        false
    }
    /// Whether the policy reads the simulator's privileged ground truth
    /// (the node then subscribes to `gt/agents`). Only the expert does: a
    /// policy under evaluation must not.
    fn privileged(&self) -> bool {
        false
    }
}

/// Names of the policies this crate can build.
pub const POLICIES: &[&str] = &["route-follower", "expert"];

/// Builds a policy by name.
pub fn make_policy(name: &str) -> Option<Box<dyn Policy>> {
    match name {
        "route-follower" => Some(Box::new(RouteFollower::default())),
        "expert" => Some(Box::new(Expert::default())),
        _ => None,
    }
}
