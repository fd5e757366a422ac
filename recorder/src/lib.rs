//! The MineLoop recorder: subscribes to every key of a session over Zenoh
//! and writes each sample to an MCAP file (one channel per key, protobuf
//! schemas from `mineloop_protocol`, stamped with simulation time), plus
//! reading and summarising such recordings.
//!
//! - [`record`]: the recording loop ([`record::record`]).
//! - [`sink`]: the MCAP writer behind it ([`McapSink`]), usable without Zenoh.
//! - [`info`]: a summary of a recording ([`info::info`], [`LogInfo`]).
//! - [`replay`]: a recording re-published onto Zenoh with its timing.
//! - [`recover`]: the readable part of a damaged recording, as a new file.
//! - [`live`]: a session bridged to a Foxglove WebSocket server.
//! - [`read`]: recorded messages back ([`read::read_messages`],
//!   [`read::last_status`]).

pub mod info;
pub mod live;
pub mod read;
pub mod record;
mod records;
pub mod recover;
pub mod replay;
pub mod sink;

pub use info::{ChannelInfo, InfoError, LogInfo, info};
pub use live::{LiveError, LiveOptions, LiveSummary, LiveView, live_view};
pub use read::{
    LoggedMessage, for_each_message, last_status, read_messages, read_messages_lenient,
};
pub use record::{RecordError, RecordOptions, RecordSummary, StopReason, record};
pub use recover::{RecoverError, RecoverSummary, recover};
pub use replay::{ReplayError, ReplayOptions, ReplaySummary, replay};
pub use sink::McapSink;

#[cfg(test)]
mod tests;
