//! Simulation-time helpers: MineLoop time starts at 0 at episode start.

use std::time::Duration;

use crate::v1::Stamp;

/// Converts a simulation time to a protobuf timestamp.
pub fn duration_to_timestamp(t: Duration) -> prost_types::Timestamp {
    prost_types::Timestamp {
        seconds: t.as_secs() as i64,
        nanos: t.subsec_nanos() as i32,
    }
}

/// Nanoseconds of a protobuf timestamp (negative times clamp to 0).
pub fn timestamp_to_nanos(t: &prost_types::Timestamp) -> u64 {
    let ns = (t.seconds as i128) * 1_000_000_000 + t.nanos as i128;
    ns.clamp(0, u64::MAX as i128) as u64
}

/// Builds the stamp of a message captured at `sim_time_ns` during `tick`.
pub fn stamp(tick: u64, sim_time_ns: u64) -> Stamp {
    Stamp {
        tick,
        sim_time: Some(duration_to_timestamp(Duration::from_nanos(sim_time_ns))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nanos_round_trip() {
        let ns = 12_345_678_901u64;
        let ts = duration_to_timestamp(Duration::from_nanos(ns));
        assert_eq!(timestamp_to_nanos(&ts), ns);
    }
}
