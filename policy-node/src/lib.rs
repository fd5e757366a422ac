//! MineLoop policies: the `Policy` trait (observation in, control out), the
//! reusable trajectory-to-control `controller`, the `RouteFollower`, and the
//! `node` that hosts any policy as a Zenoh process.

pub mod controller;
pub mod node;
pub mod route_follower;
pub mod scripted;

pub use controller::{TrajectoryController, TrajectoryPoint};
pub use node::{NodeOptions, run_node};
pub use route_follower::RouteFollower;
pub use scripted::Scripted;

use mineloop_protocol::foxglove::PointCloud;
use mineloop_protocol::v1::{Control, FrameBundle, Route};

/// Everything a policy sees at one tick.
#[derive(Clone, Debug, Default)]
pub struct Observation {
    /// The tick's frame bundle: ego state, navigation, captures.
    pub bundle: FrameBundle,
    /// The LiDAR sweeps the bundle lists, by sensor id (only when the policy
    /// asks for them with `Policy::wants_lidar`).
    pub lidar: Vec<(String, PointCloud)>,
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
}

/// Names of the policies this crate can build.
pub const POLICIES: &[&str] = &["route-follower"];

/// Builds a policy by name.
pub fn make_policy(name: &str) -> Option<Box<dyn Policy>> {
    match name {
        "route-follower" => Some(Box::new(RouteFollower::default())),
        _ => None,
    }
}
