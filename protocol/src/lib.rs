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
pub use net::{
    ConfigError, Publishers, WaitError, ZenohArgs, free_loopback_port, wait_for_roles, zenoh_config,
};
pub use time::{duration_to_timestamp, stamp, timestamp_to_nanos};

/// Heading (rotation about z, rad) of a Foxglove quaternion: the yaw of
/// its ZYX Euler angles.
pub fn yaw_of(q: &foxglove::Quaternion) -> f64 {
    (2.0 * (q.w * q.z + q.x * q.y)).atan2(1.0 - 2.0 * (q.y * q.y + q.z * q.z))
}

/// Heading (rad) of a route at each of its points, from its neighbours
/// (central differences; one-sided at the ends).
pub fn route_headings(route: &v1::Route) -> Vec<f64> {
    let p: Vec<(f64, f64)> = route
        .points
        .iter()
        .map(|p| p.position.map_or((0.0, 0.0), |q| (q.x, q.y)))
        .collect();
    (0..p.len())
        .map(|i| {
            let (a, b) = (i.saturating_sub(1), (i + 1).min(p.len() - 1));
            (p[b].1 - p[a].1).atan2(p[b].0 - p[a].0)
        })
        .collect()
}

/// Whether an agent of the ground truth stands where it is for good: a
/// static obstacle (a boulder, a broken-down truck, a cone, fallen
/// material), a face shovel, or a wheel loader put down as an obstacle. A
/// wheel loader at work at a loading bay (activity `WORKING`, or standing
/// between passes) drives, so it is not.
pub fn is_static_agent(a: &v1::AgentState) -> bool {
    use v1::AgentKind as K;
    match a.kind() {
        K::Boulder | K::BrokenDownTruck | K::Cone | K::Excavator | K::FallenMaterial => true,
        K::WheelLoader => a.activity() == v1::AgentActivity::Static,
        _ => false,
    }
}

/// Half extents along and across a direction of a `length` x `width` box
/// turned `rel_yaw` from it: its footprint's projection on the two axes.
pub fn footprint_half_extents(length: f64, width: f64, rel_yaw: f64) -> (f64, f64) {
    let (hl, hw) = (length / 2.0, width / 2.0);
    let (c, s) = (rel_yaw.cos().abs(), rel_yaw.sin().abs());
    (hl * c + hw * s, hl * s + hw * c)
}

/// Time to cover `d` (m) from speed `v`, accelerating at `accel` up to
/// `v_max`, then cruising (s): how long a machine needs to reach or clear
/// a junction box (the simulator's right of way and the expert use it).
pub fn time_to_cover(d: f64, v: f64, v_max: f64, accel: f64) -> f64 {
    if d <= 0.0 {
        return 0.0;
    }
    let v_max = v_max.max(v).max(0.1);
    let accel = accel.max(1e-3);
    let d_acc = (v_max * v_max - v * v) / (2.0 * accel);
    if d <= d_acc {
        ((v * v + 2.0 * accel * d).sqrt() - v) / accel
    } else {
        (v_max - v) / accel + (d - d_acc) / v_max
    }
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

#[cfg(test)]
mod geometry_tests {
    use super::*;

    #[test]
    fn a_working_wheel_loader_is_not_static_and_a_standing_one_is() {
        use v1::{AgentActivity as A, AgentKind as K};
        let agent = |kind: K, activity: A| {
            let mut a = v1::AgentState::default();
            a.set_kind(kind);
            a.set_activity(activity);
            a
        };
        assert!(is_static_agent(&agent(K::WheelLoader, A::Static)));
        assert!(!is_static_agent(&agent(K::WheelLoader, A::Working)));
        assert!(!is_static_agent(&agent(K::WheelLoader, A::Stopped)));
        assert!(is_static_agent(&agent(K::Boulder, A::Static)));
        assert!(is_static_agent(&agent(K::Excavator, A::Static)));
        assert!(!is_static_agent(&agent(K::HaulTruck, A::Stopped)));
    }

    #[test]
    fn yaw_headings_and_footprints() {
        let half = 0.3f64;
        let q = foxglove::Quaternion {
            x: 0.0,
            y: 0.0,
            z: half.sin(),
            w: half.cos(),
        };
        assert!((yaw_of(&q) - 0.6).abs() < 1e-12);
        // An L-shaped route: east, then north.
        let pt = |x: f64, y: f64| v1::RoutePoint {
            position: Some(foxglove::Point3 { x, y, z: 0.0 }),
            ..Default::default()
        };
        let route = v1::Route {
            points: vec![
                pt(0.0, 0.0),
                pt(1.0, 0.0),
                pt(2.0, 0.0),
                pt(2.0, 1.0),
                pt(2.0, 2.0),
            ],
            ..Default::default()
        };
        let h = route_headings(&route);
        let q = std::f64::consts::FRAC_PI_4;
        for (got, want) in h.iter().zip([0.0, 0.0, q, 2.0 * q, 2.0 * q]) {
            assert!((got - want).abs() < 1e-12, "{h:?}");
        }
        let (l, w) = footprint_half_extents(13.0, 7.6, 0.0);
        assert!((l - 6.5).abs() < 1e-12 && (w - 3.8).abs() < 1e-12);
        let (l, w) = footprint_half_extents(13.0, 7.6, -std::f64::consts::FRAC_PI_2);
        assert!((l - 3.8).abs() < 1e-12 && (w - 6.5).abs() < 1e-12);
    }
}
