//! The MineLoop wire protocol: protobuf messages (`mineloop.v1` plus the
//! Foxglove well-known schemas), the key-expression scheme, the per-message
//! attachment, encode/decode entry points and the Zenoh defaults every
//! process shares.
//!
//! Everything that crosses a process boundary is defined here, once.

mod attachment;
mod codec;
pub mod keys;
mod net;
pub mod schema;
mod time;

pub use attachment::{Attachment, AttachmentError};
pub use codec::{DecodeError, decode, encode};
pub use keys::{KeyError, Keys, Topic};
pub use net::{ConfigError, Publishers, WaitError, ZenohArgs, wait_for_roles, zenoh_config};
pub use time::{duration_to_timestamp, stamp, timestamp_to_nanos};

/// Heading (rotation about z, rad) of a Foxglove quaternion: the yaw of
/// its ZYX Euler angles.
pub fn yaw_of(q: &foxglove::Quaternion) -> f64 {
    (2.0 * (q.w * q.z + q.x * q.y)).atan2(1.0 - 2.0 * (q.y * q.y + q.z * q.z))
}

/// Sets up `tracing` output on stderr from `RUST_LOG`, or from `default`
/// (an `EnvFilter` directive such as `info,zenoh=warn`) when it is unset.
/// For binaries only: libraries never install a subscriber.
pub fn init_logging(default: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    // A second initialisation is ignored.
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
}

/// Version of the wire protocol. It is the `v1` of the `mineloop.v1`
/// protobuf package; a breaking change bumps both.
pub const WIRE_VERSION: u32 = 1;

#[allow(missing_docs, clippy::all)]
mod generated {
    pub mod mineloop {
        pub mod v1 {
            include!(concat!(env!("OUT_DIR"), "/mineloop.v1.rs"));
        }
    }
    pub mod foxglove {
        include!(concat!(env!("OUT_DIR"), "/foxglove.rs"));
    }
}

/// Generated protobuf types of package `mineloop.v1`.
pub use generated::mineloop::v1;

/// Generated protobuf types of Foxglove's well-known schemas (package `foxglove`).
pub use generated::foxglove;
