//! MineLoop's simulator: the world (terrain, haul road, route), the ego haul
//! truck on rapier, ray-cast LiDARs, termination rules, and the process that
//! serves an episode over Zenoh.

pub mod bay;
pub mod camera;
mod geotiff;
pub mod gt;
pub mod junction;
pub mod lidar;
pub mod mapfile;
pub mod occupancy;
pub mod pit;
pub mod raymarch;
pub mod regions;
pub mod scenario;
pub mod server;
pub mod sim;
pub mod traffic;
pub mod vehicle;
pub mod weather;
pub mod world;

pub use scenario::{DEFAULT_SCENARIO, Scenario};
pub use server::{Outcome, ServerOptions, StepMode, serve};
pub use sim::Simulation;
