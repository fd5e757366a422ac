//! Reading recorded messages back: for tests, the launcher and quick checks.

use std::path::Path;

use mineloop_protocol::Topic;
use mineloop_protocol::v1::EpisodeStatus;
use prost::{Message, Name};

use crate::info::{InfoError, check_magic, read_file};

/// One recorded message.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LoggedMessage {
    /// MCAP topic, e.g. `/sim/ego`.
    pub topic: String,
    /// Schema name of the channel; `None` for raw channels.
    pub schema: Option<String>,
    /// Log time: simulation time in nanoseconds.
    pub log_time: u64,
    /// Per-channel sequence number (0 for the first message of a channel).
    pub sequence: u32,
    /// The payload as received.
    pub data: Vec<u8>,
}

/// The MCAP topic of `topic` as the recorder writes it (`/` + key suffix).
pub fn mcap_topic(topic: &Topic) -> String {
    format!("/{}", topic.suffix())
}

fn for_each_message(
    path: &Path,
    mut f: impl FnMut(mcap::Message<'static>),
) -> Result<(), InfoError> {
    let bytes = read_file(path)?;
    check_magic(path, &bytes)?;
    let malformed = |error| InfoError::Malformed {
        path: path.to_path_buf(),
        error,
    };
    for message in mcap::MessageStream::new(&bytes).map_err(malformed)? {
        f(message.map_err(malformed)?);
    }
    Ok(())
}

/// Every message of the recording at `path`, in file order.
pub fn read_messages(path: &Path) -> Result<Vec<LoggedMessage>, InfoError> {
    let mut out = Vec::new();
    for_each_message(path, |m| {
        out.push(LoggedMessage {
            topic: m.channel.topic.clone(),
            schema: m.channel.schema.as_ref().map(|s| s.name.clone()),
            log_time: m.log_time,
            sequence: m.sequence,
            data: m.data.into_owned(),
        })
    })?;
    Ok(out)
}

/// The last `EpisodeStatus` recorded on `/sim/status`, decoded; `None` when
/// the recording has no status message.
pub fn last_status(path: &Path) -> Result<Option<EpisodeStatus>, InfoError> {
    let topic = mcap_topic(&Topic::Status);
    let mut last: Option<Vec<u8>> = None;
    for_each_message(path, |m| {
        if m.channel.topic == topic {
            last = Some(m.data.into_owned());
        }
    })?;
    last.map(|data| {
        EpisodeStatus::decode(data.as_slice()).map_err(|e| InfoError::Decode {
            path: path.to_path_buf(),
            topic: topic.clone(),
            message: EpisodeStatus::full_name(),
            detail: e.to_string(),
        })
    })
    .transpose()
}
