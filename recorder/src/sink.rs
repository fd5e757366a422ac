//! The MCAP-writing half of the recorder, independent of Zenoh: feed it
//! `(key, payload, attachment)` triples and it keeps one channel per key,
//! one schema per message type, per-channel sequence numbers and the
//! simulation-time clock.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};

use mcap::records::{MessageHeader, Metadata};
use mcap::{McapError, WriteOptions, Writer};
use mineloop_protocol::schema::descriptor_set_for;
use mineloop_protocol::{Attachment, Keys};

/// Name of the MCAP metadata record the recorder writes.
pub const METADATA_NAME: &str = "mineloop";

/// Target uncompressed size of an MCAP chunk (4 MiB).
pub const CHUNK_SIZE: u64 = 4 * 1024 * 1024;

/// Message encoding of channels whose topic the key scheme defines.
pub const PROTOBUF_ENCODING: &str = "protobuf";

/// Message encoding of channels whose key the scheme does not know: the
/// payload is stored as it came, without a schema.
pub const RAW_ENCODING: &str = "application/octet-stream";

/// An MCAP write that failed.
#[derive(Debug, thiserror::Error)]
pub enum SinkError {
    /// The MCAP writer refused an operation.
    #[error("MCAP {what} failed: {}", render_mcap(.error))]
    Mcap {
        /// What was being written (`header`, `schema`, `channel`, `message`, ...).
        what: &'static str,
        /// The writer's error.
        error: McapError,
    },
    /// Flushing the finished file failed.
    #[error("flushing the finished MCAP failed: {error}")]
    Flush {
        /// The I/O error.
        error: std::io::Error,
    },
}

/// A file the sink could not create.
#[derive(Debug, thiserror::Error)]
pub enum CreateError {
    /// The parent directory could not be created.
    #[error("cannot create directory {path}: {error}")]
    Dir {
        /// The directory.
        path: PathBuf,
        /// The I/O error.
        error: std::io::Error,
    },
    /// The file could not be created.
    #[error("cannot create {path}: {error}")]
    File {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        error: std::io::Error,
    },
    /// The MCAP header or metadata could not be written.
    #[error("cannot start MCAP {path}: {error}")]
    Start {
        /// The file.
        path: PathBuf,
        /// The write error.
        error: SinkError,
    },
}

/// Renders an MCAP error with its whole source chain (its own `Display`
/// often hides the I/O error underneath).
pub(crate) fn render_mcap(error: &McapError) -> String {
    let mut out = error.to_string();
    let mut source = std::error::Error::source(error);
    while let Some(s) = source {
        let text = s.to_string();
        if !out.contains(&text) {
            out.push_str(": ");
            out.push_str(&text);
        }
        source = s.source();
    }
    out
}

fn mcap_err(what: &'static str) -> impl FnOnce(McapError) -> SinkError {
    move |error| SinkError::Mcap { what, error }
}

#[derive(Debug)]
struct ChannelState {
    id: u16,
    next_sequence: u32,
}

/// Writes MineLoop samples to an MCAP file: one channel per distinct key,
/// topic `/` + the key suffix below `mineloop/<session>/`, protobuf schemas
/// from the protocol crate (one schema record per message type), zstd
/// chunks (level 1) of [`CHUNK_SIZE`], and a `mineloop` metadata record.
///
/// Keys the scheme does not define are recorded raw on a schema-less
/// [`RAW_ENCODING`] channel. Log and publish time are the attachment's
/// simulation time; a sample without a valid attachment gets the latest
/// simulation time seen so far.
///
/// Call [`McapSink::finish`] to write the summary; a sink dropped without it
/// still tries to finish the file, but cannot report failure.
pub struct McapSink<W: Write + Seek> {
    writer: Writer<W>,
    keys: Keys,
    channels: HashMap<String, ChannelState>,
    schemas: HashMap<&'static str, u16>,
    last_sim_time_ns: u64,
    messages: u64,
}

impl<W: Write + Seek> std::fmt::Debug for McapSink<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("McapSink")
            .field("session", &self.keys.session())
            .field("channels", &self.channels.len())
            .field("messages", &self.messages)
            .field("last_sim_time_ns", &self.last_sim_time_ns)
            .finish_non_exhaustive()
    }
}

/// The MCAP (and live-view) topic of a Zenoh key of session `keys`: `/` +
/// the suffix below `mineloop/<session>/`, or `/` + the whole key for a key
/// outside the session.
pub fn topic_of_key(keys: &Keys, key: &str) -> String {
    match keys.suffix_of(key) {
        Some(suffix) => format!("/{suffix}"),
        None => format!("/{}", key.trim_start_matches('/')),
    }
}

impl McapSink<BufWriter<File>> {
    /// Creates `path` (and its missing parent directories) and starts an
    /// MCAP recording of session `keys` in it.
    pub fn create(path: &Path, keys: Keys) -> Result<Self, CreateError> {
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(|error| CreateError::Dir {
                path: parent.to_path_buf(),
                error,
            })?;
        }
        let file = File::create(path).map_err(|error| CreateError::File {
            path: path.to_path_buf(),
            error,
        })?;
        McapSink::new(BufWriter::new(file), keys).map_err(|error| CreateError::Start {
            path: path.to_path_buf(),
            error,
        })
    }
}

impl<W: Write + Seek> McapSink<W> {
    /// Starts an MCAP recording of session `keys` on `w`: writes the header
    /// and the `mineloop` metadata record (session id, recorder version).
    pub fn new(w: W, keys: Keys) -> Result<Self, SinkError> {
        let options = WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            // zstd's fastest level, not its default (3): with the full
            // sensor suite the recorder compresses about 45 MB a simulated
            // second, and at level 3 that took a sixth of both cores.
            // Measured, 10 simulated seconds of `mineloop run --scenario
            // haul-road-full-suite`, three alternated runs: 9.9 s to 8.5 s
            // of episode wall time, logs 13 % larger (427 to 483 MB).
            .compression_level(1)
            .chunk_size(Some(CHUNK_SIZE))
            .library(format!("mineloop-recorder {}", env!("CARGO_PKG_VERSION")));
        let mut writer = options.create(w).map_err(mcap_err("header"))?;
        let metadata = Metadata {
            name: METADATA_NAME.to_string(),
            metadata: BTreeMap::from([
                ("session".to_string(), keys.session().to_string()),
                (
                    "recorder_version".to_string(),
                    env!("CARGO_PKG_VERSION").to_string(),
                ),
            ]),
        };
        writer
            .write_metadata(&metadata)
            .map_err(mcap_err("metadata"))?;
        Ok(Self {
            writer,
            keys,
            channels: HashMap::new(),
            schemas: HashMap::new(),
            last_sim_time_ns: 0,
            messages: 0,
        })
    }

    /// The MCAP topic of a key: `/` + the suffix below `mineloop/<session>/`,
    /// or `/` + the whole key for a key outside the session.
    pub fn topic_for(&self, key: &str) -> String {
        topic_of_key(&self.keys, key)
    }

    /// Channel id and sequence number for the next message on `key`,
    /// adding the channel (and its schema) on first use.
    fn next_on_channel(&mut self, key: &str) -> Result<(u16, u32), SinkError> {
        if let Some(c) = self.channels.get_mut(key) {
            let sequence = c.next_sequence;
            c.next_sequence = c.next_sequence.wrapping_add(1);
            return Ok((c.id, sequence));
        }
        let topic = self.topic_for(key);
        let schema = match self.keys.topic_of(key) {
            Some(t) => self.schema_id(t.schema_name())?,
            None => None,
        };
        let metadata = BTreeMap::from([("key".to_string(), key.to_string())]);
        let (schema_id, encoding) = match schema {
            Some(id) => (id, PROTOBUF_ENCODING),
            None => (0, RAW_ENCODING),
        };
        let id = self
            .writer
            .add_channel(schema_id, &topic, encoding, &metadata)
            .map_err(mcap_err("channel"))?;
        tracing::debug!(%topic, key, schema_id, "new channel");
        self.channels.insert(
            key.to_string(),
            ChannelState {
                id,
                next_sequence: 1,
            },
        );
        Ok((id, 0))
    }

    /// The schema id of message `name`, adding its schema record on first
    /// use; `None` when the protocol has no descriptor for it.
    fn schema_id(&mut self, name: &'static str) -> Result<Option<u16>, SinkError> {
        if let Some(&id) = self.schemas.get(name) {
            return Ok(Some(id));
        }
        let Some(data) = descriptor_set_for(name) else {
            tracing::warn!(schema = name, "no descriptor for schema; recording raw");
            return Ok(None);
        };
        let id = self
            .writer
            .add_schema(name, PROTOBUF_ENCODING, &data)
            .map_err(mcap_err("schema"))?;
        self.schemas.insert(name, id);
        Ok(Some(id))
    }

    /// Records one sample. `attachment` is the raw Zenoh attachment, if any;
    /// a valid 16-byte [`Attachment`] stamps the message with its simulation
    /// time, anything else gets the latest simulation time seen.
    pub fn write(
        &mut self,
        key: &str,
        payload: &[u8],
        attachment: Option<&[u8]>,
    ) -> Result<(), SinkError> {
        let time = match attachment.and_then(|a| Attachment::from_bytes(a).ok()) {
            Some(a) => {
                self.last_sim_time_ns = self.last_sim_time_ns.max(a.sim_time_ns);
                a.sim_time_ns
            }
            None => self.last_sim_time_ns,
        };
        let (channel_id, sequence) = self.next_on_channel(key)?;
        let header = MessageHeader {
            channel_id,
            sequence,
            log_time: time,
            publish_time: time,
        };
        self.writer
            .write_to_known_channel(&header, payload)
            .map_err(mcap_err("message"))?;
        self.messages += 1;
        Ok(())
    }

    /// Messages written so far.
    pub fn messages(&self) -> u64 {
        self.messages
    }

    /// Channels (distinct keys) seen so far.
    pub fn channels(&self) -> usize {
        self.channels.len()
    }

    /// The latest simulation time seen in an attachment, in nanoseconds.
    pub fn last_sim_time_ns(&self) -> u64 {
        self.last_sim_time_ns
    }

    /// Writes the summary section and footer, flushes, and hands back the
    /// underlying writer. The file is a complete MCAP only after this.
    pub fn finish(mut self) -> Result<W, SinkError> {
        self.writer.finish().map_err(mcap_err("summary"))?;
        let mut w = self.writer.into_inner();
        w.flush().map_err(|error| SinkError::Flush { error })?;
        Ok(w)
    }
}
