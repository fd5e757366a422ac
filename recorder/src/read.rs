//! Reading recorded messages back: for tests, the launcher and quick checks.

use std::collections::HashMap;
use std::path::Path;

use mcap::McapError;
use mcap::records::Record;
use mineloop_protocol::Topic;
use mineloop_protocol::v1::EpisodeStatus;
use prost::{Message, Name};

use crate::info::{InfoError, NO_DATA_END, check_magic, read_file};
use crate::records::Records;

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

/// Calls `f` with every message of the file in order, resolving channels
/// and schemas as they are defined. Strict: a damaged or cut file is an
/// error (after the messages before the damage were passed to `f`). The
/// streaming form of [`read_messages`]: nothing is kept once `f` returns.
pub fn for_each_message(path: &Path, mut f: impl FnMut(LoggedMessage)) -> Result<(), InfoError> {
    let bytes = read_file(path)?;
    check_magic(path, &bytes)?;
    let malformed = |error| InfoError::Malformed {
        path: path.to_path_buf(),
        error,
    };
    let mut schemas: HashMap<u16, String> = HashMap::new();
    let mut channels: HashMap<u16, (String, Option<String>)> = HashMap::new();
    for record in Records::new(&bytes) {
        match record.map_err(malformed)? {
            Record::Schema { header, .. } => {
                schemas.insert(header.id, header.name);
            }
            Record::Channel(c) => {
                let schema =
                    match c.schema_id {
                        0 => None,
                        id => Some(schemas.get(&id).cloned().ok_or_else(|| {
                            malformed(McapError::UnknownSchema(c.topic.clone(), id))
                        })?),
                    };
                channels.entry(c.id).or_insert((c.topic, schema));
            }
            Record::Message { header, data } => {
                let (topic, schema) = channels.get(&header.channel_id).ok_or_else(|| {
                    malformed(McapError::UnknownChannel(
                        header.sequence,
                        header.channel_id,
                    ))
                })?;
                f(LoggedMessage {
                    topic: topic.clone(),
                    schema: schema.clone(),
                    log_time: header.log_time,
                    sequence: header.sequence,
                    data: data.into_owned(),
                });
            }
            Record::DataEnd(_) => return Ok(()),
            _ => {}
        }
    }
    Err(InfoError::Truncated {
        path: path.to_path_buf(),
        detail: NO_DATA_END.to_string(),
    })
}

/// Every message of the recording at `path`, in file order.
pub fn read_messages(path: &Path) -> Result<Vec<LoggedMessage>, InfoError> {
    let mut out = Vec::new();
    for_each_message(path, |m| out.push(m))?;
    Ok(out)
}

/// Every message before the end or the first damage of the recording, and
/// what stopped the read when it did not reach the end (a log cut short by a
/// crash gives the messages of its complete chunks).
pub fn read_messages_lenient(
    path: &Path,
) -> Result<(Vec<LoggedMessage>, Option<String>), InfoError> {
    let mut out = Vec::new();
    match for_each_message(path, |m| out.push(m)) {
        Ok(()) => Ok((out, None)),
        Err(e @ (InfoError::Truncated { .. } | InfoError::Malformed { .. })) => {
            Ok((out, Some(e.to_string())))
        }
        Err(e) => Err(e),
    }
}

/// The last `EpisodeStatus` recorded on `/sim/status`, decoded; `None` when
/// the recording has no status message.
pub fn last_status(path: &Path) -> Result<Option<EpisodeStatus>, InfoError> {
    let topic = mcap_topic(&Topic::Status);
    let mut last: Option<Vec<u8>> = None;
    for_each_message(path, |m| {
        if m.topic == topic {
            last = Some(m.data);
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
