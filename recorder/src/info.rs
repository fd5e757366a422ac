//! Inspecting a recording: channels, schemas, counts and time range, like
//! `mcap info` or `ros2 bag info`.

use std::collections::{BTreeMap, HashMap};
use std::fmt;
use std::path::{Path, PathBuf};

use mcap::records::Record;
use mcap::{McapError, Summary};

use crate::records::Records;
use crate::sink::{METADATA_NAME, render_mcap};

/// A recording that cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum InfoError {
    /// The file could not be read.
    #[error("cannot read {path}: {error}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        error: std::io::Error,
    },
    /// The file does not start with the MCAP magic bytes.
    #[error("{path} is not an MCAP file (it does not start with the MCAP magic bytes)")]
    NotMcap {
        /// The file.
        path: PathBuf,
    },
    /// The file is an MCAP but its records cannot be parsed.
    #[error("{path} is a malformed MCAP file: {}", render_mcap(.error))]
    Malformed {
        /// The file.
        path: PathBuf,
        /// The reader's error.
        error: McapError,
    },
    /// The file ends before its data section does (e.g. its recorder was
    /// killed before finishing it).
    #[error("{path} is truncated: {detail}")]
    Truncated {
        /// The file.
        path: PathBuf,
        /// Where it ends.
        detail: String,
    },
    /// A message does not decode as the type its topic carries.
    #[error("{path}: message on {topic} is not a valid {message}: {detail}")]
    Decode {
        /// The file.
        path: PathBuf,
        /// The MCAP topic.
        topic: String,
        /// Full protobuf name of the expected message.
        message: String,
        /// The decoder's message.
        detail: String,
    },
}

/// One channel of a recording.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ChannelInfo {
    /// MCAP channel id.
    pub id: u16,
    /// MCAP topic, e.g. `/sim/ego`.
    pub topic: String,
    /// Schema name (e.g. `mineloop.v1.EgoState`); `None` for raw channels.
    pub schema: Option<String>,
    /// Message encoding (`protobuf`, `application/octet-stream`).
    pub message_encoding: String,
    /// The full Zenoh key, from the channel's `key` metadata.
    pub key: Option<String>,
    /// Messages on the channel.
    pub messages: u64,
    /// Log time of the earliest message (ns); `None` without messages.
    pub first_log_time: Option<u64>,
    /// Log time of the latest message (ns); `None` without messages.
    pub last_log_time: Option<u64>,
}

/// What a recording holds.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LogInfo {
    /// The file.
    pub path: PathBuf,
    /// File size in bytes.
    pub file_size: u64,
    /// Total messages.
    pub messages: u64,
    /// Earliest log time (ns); 0 without messages.
    pub start_time: u64,
    /// Latest log time (ns); 0 without messages.
    pub end_time: u64,
    /// Channels, sorted by topic.
    pub channels: Vec<ChannelInfo>,
    /// Number of distinct schemas.
    pub schemas: usize,
    /// The `mineloop` metadata record (session, recorder version), if any.
    pub metadata: Option<BTreeMap<String, String>>,
    /// Whether the figures come from the file's summary section (`false`:
    /// the summary was missing or unusable and the file was scanned).
    pub from_summary: bool,
    /// Set when the file ends early (e.g. the recorder was killed): what
    /// stopped the scan. The figures cover what came before it.
    pub incomplete: Option<String>,
}

impl LogInfo {
    /// Duration from the first to the last message, in seconds.
    pub fn duration_s(&self) -> f64 {
        self.end_time.saturating_sub(self.start_time) as f64 * 1e-9
    }

    /// The channel with `topic`, if any.
    pub fn channel(&self, topic: &str) -> Option<&ChannelInfo> {
        self.channels.iter().find(|c| c.topic == topic)
    }
}

fn secs(ns: u64) -> String {
    format!("{:.3}", ns as f64 * 1e-9)
}

impl fmt::Display for LogInfo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "file:       {}", self.path.display())?;
        writeln!(f, "size:       {} bytes", self.file_size)?;
        if let Some(meta) = &self.metadata {
            let get = |k: &str| meta.get(k).map(String::as_str).unwrap_or("?");
            writeln!(f, "session:    {}", get("session"))?;
            writeln!(f, "recorder:   {}", get("recorder_version"))?;
        }
        writeln!(f, "messages:   {}", self.messages)?;
        writeln!(
            f,
            "duration:   {} s",
            secs(self.end_time.saturating_sub(self.start_time))
        )?;
        writeln!(f, "start:      {} s (sim time)", secs(self.start_time))?;
        writeln!(f, "end:        {} s (sim time)", secs(self.end_time))?;
        writeln!(f, "schemas:    {}", self.schemas)?;
        writeln!(f, "channels:   {}", self.channels.len())?;
        if let Some(why) = &self.incomplete {
            writeln!(
                f,
                "WARNING:    file is incomplete ({why}); figures cover what precedes it"
            )?;
        } else if !self.from_summary {
            writeln!(
                f,
                "note:       no usable summary section; the file was scanned"
            )?;
        }
        if self.channels.is_empty() {
            return Ok(());
        }
        let headers = ["topic", "messages", "first (s)", "last (s)", "schema"];
        let rows: Vec<[String; 5]> = self
            .channels
            .iter()
            .map(|c| {
                [
                    c.topic.clone(),
                    c.messages.to_string(),
                    c.first_log_time.map(secs).unwrap_or_else(|| "-".into()),
                    c.last_log_time.map(secs).unwrap_or_else(|| "-".into()),
                    c.schema
                        .clone()
                        .unwrap_or_else(|| format!("(none, {})", c.message_encoding)),
                ]
            })
            .collect();
        let mut width = headers.map(str::len);
        for row in &rows {
            for (w, cell) in width.iter_mut().zip(row) {
                *w = (*w).max(cell.len());
            }
        }
        let line = |f: &mut fmt::Formatter<'_>, cells: [&str; 5]| {
            writeln!(
                f,
                "  {:<w0$}  {:>w1$}  {:>w2$}  {:>w3$}  {}",
                cells[0],
                cells[1],
                cells[2],
                cells[3],
                cells[4],
                w0 = width[0],
                w1 = width[1],
                w2 = width[2],
                w3 = width[3],
            )
        };
        line(f, headers)?;
        for row in &rows {
            line(f, [&row[0], &row[1], &row[2], &row[3], &row[4]])?;
        }
        Ok(())
    }
}

pub(crate) const NO_DATA_END: &str = "the data section ends without its end record";

/// Reads a whole file, naming it on failure.
pub(crate) fn read_file(path: &Path) -> Result<Vec<u8>, InfoError> {
    std::fs::read(path).map_err(|error| InfoError::Read {
        path: path.to_path_buf(),
        error,
    })
}

/// Checks the start magic so that a non-MCAP file gets a clear error.
pub(crate) fn check_magic(path: &Path, bytes: &[u8]) -> Result<(), InfoError> {
    if bytes.starts_with(mcap::MAGIC) {
        Ok(())
    } else {
        Err(InfoError::NotMcap {
            path: path.to_path_buf(),
        })
    }
}

/// Summarises the recording at `path`: per-channel topic, schema, message
/// count and first/last log time, overall time range and message count, and
/// the `mineloop` metadata.
///
/// Uses the summary section when there is a usable one; otherwise scans the
/// file, and a file cut short (e.g. its recorder was killed) is reported up
/// to where it ends, with [`LogInfo::incomplete`] set.
pub fn info(path: &Path) -> Result<LogInfo, InfoError> {
    let bytes = read_file(path)?;
    check_magic(path, &bytes)?;
    let from_summary = match Summary::read(&bytes) {
        Ok(Some(summary)) => match from_summary(path, &bytes, &summary) {
            Ok(info) => Some(info),
            Err(e) => {
                tracing::debug!(error = %e, "summary unusable, scanning");
                None
            }
        },
        Ok(None) => None,
        Err(e) => {
            tracing::debug!(error = %e, "no summary, scanning");
            None
        }
    };
    match from_summary {
        Some(info) => Ok(info),
        None => scan(path, &bytes),
    }
}

fn from_summary(path: &Path, bytes: &[u8], summary: &Summary) -> Result<LogInfo, McapError> {
    let stats = summary.stats.as_ref().ok_or(McapError::BadIndex)?;
    // Per-channel time range from the message indexes (no decompression).
    let mut ranges: HashMap<u16, (u64, u64, u64)> = HashMap::new();
    let mut indexed = 0u64;
    for chunk in &summary.chunk_indexes {
        if chunk
            .message_index_offsets
            .values()
            .any(|&o| o >= bytes.len() as u64)
        {
            return Err(McapError::BadIndex);
        }
        for (channel, entries) in summary.read_message_indexes(bytes, chunk)? {
            for e in entries {
                let r = ranges.entry(channel.id).or_insert((u64::MAX, u64::MIN, 0));
                r.0 = r.0.min(e.log_time);
                r.1 = r.1.max(e.log_time);
                r.2 += 1;
                indexed += 1;
            }
        }
    }
    if indexed != stats.message_count {
        // Messages outside chunks, or chunks without indexes: scan instead.
        return Err(McapError::BadIndex);
    }
    let channels = summary
        .channels
        .values()
        .map(|c| {
            let range = ranges.get(&c.id);
            ChannelInfo {
                id: c.id,
                topic: c.topic.clone(),
                schema: c.schema.as_ref().map(|s| s.name.clone()),
                message_encoding: c.message_encoding.clone(),
                key: c.metadata.get("key").cloned(),
                messages: stats
                    .channel_message_counts
                    .get(&c.id)
                    .copied()
                    .unwrap_or_else(|| range.map_or(0, |r| r.2)),
                first_log_time: range.map(|r| r.0),
                last_log_time: range.map(|r| r.1),
            }
        })
        .collect();
    let mut metadata = None;
    for index in &summary.metadata_indexes {
        if index.name == METADATA_NAME {
            // `mcap::read::metadata` adds these unchecked.
            if index
                .offset
                .checked_add(index.length)
                .is_none_or(|end| end > bytes.len() as u64)
            {
                return Err(McapError::BadIndex);
            }
            metadata = Some(mcap::read::metadata(bytes, index)?.metadata);
            break;
        }
    }
    Ok(finish_info(LogInfo {
        path: path.to_path_buf(),
        file_size: bytes.len() as u64,
        messages: stats.message_count,
        start_time: stats.message_start_time,
        end_time: stats.message_end_time,
        channels,
        schemas: summary.schemas.len(),
        metadata,
        from_summary: true,
        incomplete: None,
    }))
}

fn finish_info(mut info: LogInfo) -> LogInfo {
    info.channels
        .sort_by(|a, b| a.topic.cmp(&b.topic).then(a.id.cmp(&b.id)));
    info
}

/// Scans every record: for files without a (usable) summary section.
fn scan(path: &Path, bytes: &[u8]) -> Result<LogInfo, InfoError> {
    let records = Records::new(bytes);
    let mut schemas: HashMap<u16, String> = HashMap::new();
    let mut channels: BTreeMap<u16, ChannelInfo> = BTreeMap::new();
    let mut metadata = None;
    let mut messages = 0u64;
    let mut range: Option<(u64, u64)> = None;
    let mut incomplete = None;
    let mut data_end = false;
    for record in records {
        let record = match record {
            Ok(r) => r,
            Err(error) => {
                if messages == 0 && channels.is_empty() {
                    return Err(InfoError::Malformed {
                        path: path.to_path_buf(),
                        error,
                    });
                }
                incomplete = Some(render_mcap(&error));
                break;
            }
        };
        match record {
            Record::Schema { header, .. } => {
                schemas.insert(header.id, header.name);
            }
            Record::Channel(c) => {
                channels.entry(c.id).or_insert_with(|| ChannelInfo {
                    id: c.id,
                    topic: c.topic.clone(),
                    schema: schemas.get(&c.schema_id).cloned(),
                    message_encoding: c.message_encoding.clone(),
                    key: c.metadata.get("key").cloned(),
                    messages: 0,
                    first_log_time: None,
                    last_log_time: None,
                });
            }
            Record::Message { header, .. } => {
                let t = header.log_time;
                messages += 1;
                range = Some(range.map_or((t, t), |(a, b)| (a.min(t), b.max(t))));
                if let Some(c) = channels.get_mut(&header.channel_id) {
                    c.messages += 1;
                    c.first_log_time = Some(c.first_log_time.map_or(t, |v| v.min(t)));
                    c.last_log_time = Some(c.last_log_time.map_or(t, |v| v.max(t)));
                }
            }
            Record::Metadata(m) if m.name == METADATA_NAME && metadata.is_none() => {
                metadata = Some(m.metadata);
            }
            Record::DataEnd(_) => {
                data_end = true;
                break;
            }
            _ => {}
        }
    }
    let (start_time, end_time) = range.unwrap_or((0, 0));
    if incomplete.is_none() && !data_end {
        incomplete = Some(NO_DATA_END.to_string());
    }
    Ok(finish_info(LogInfo {
        path: path.to_path_buf(),
        file_size: bytes.len() as u64,
        messages,
        start_time,
        end_time,
        channels: channels.into_values().collect(),
        schemas: schemas.len(),
        metadata,
        from_summary: false,
        incomplete,
    }))
}
