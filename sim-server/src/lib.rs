//! MineLoop's simulator: the world (terrain, haul road, route), the ego haul
//! truck on rapier, ray-cast LiDARs, termination rules, and the process that
//! serves an episode over Zenoh.

pub mod lidar;
pub mod scenario;
pub mod server;
pub mod sim;
pub mod vehicle;
pub mod world;

pub use scenario::{DEFAULT_SCENARIO, Scenario};
pub use server::{Outcome, ServerOptions, StepMode, serve};
pub use sim::Simulation;

/// Sets up `tracing` output from `RUST_LOG` (default `info`) on stderr, for
/// the binaries; libraries never install a subscriber.
pub fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
}
