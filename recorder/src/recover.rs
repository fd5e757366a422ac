//! Recovering a damaged recording: `mineloop recover IN.mcap -o OUT.mcap`
//! copies everything readable (schemas, channels, messages, metadata and
//! attachments, with their times and sequence numbers) up to the first
//! damage into a new, complete MCAP with a summary section, like
//! `mcap recover`. A recorder killed mid-chunk leaves such a file.

use std::collections::HashMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use mcap::records::{MessageHeader, Record};
use mcap::{McapError, WriteOptions};

use crate::info::{InfoError, check_magic, read_file};
use crate::records::Records;
use crate::sink::{CHUNK_SIZE, render_mcap};

/// A recovery that could not be done.
#[derive(Debug, thiserror::Error)]
pub enum RecoverError {
    /// The input cannot be read or is not an MCAP file at all.
    #[error("{0}")]
    Input(InfoError),
    /// Input and output are the same file (recovering in place would lose
    /// the original if anything went wrong).
    #[error("the output {0} is the input; write the recovered log to another file")]
    SameFile(PathBuf),
    /// The output could not be written.
    #[error("writing {path}: {detail}")]
    Output {
        /// The output file.
        path: PathBuf,
        /// What failed.
        detail: String,
    },
}

/// What a recovery copied.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RecoverSummary {
    /// Messages copied.
    pub messages: u64,
    /// Channels copied.
    pub channels: usize,
    /// Schemas copied.
    pub schemas: usize,
    /// Metadata and attachment records copied.
    pub other_records: usize,
    /// What stopped the copy before the end of the data section, if
    /// anything: the input's damage. `None` for an intact input.
    pub damage: Option<String>,
    /// The recovered file.
    pub output: PathBuf,
}

impl std::fmt::Display for RecoverSummary {
    /// The report `mineloop recover` prints.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "recovered {} messages on {} channels ({} schemas) to {}",
            self.messages,
            self.channels,
            self.schemas,
            self.output.display()
        )?;
        match &self.damage {
            Some(d) => writeln!(f, "the input was damaged; copied everything before: {d}"),
            None => writeln!(f, "the input was intact"),
        }
    }
}

/// Copies the readable part of `input` into a new MCAP at `output`. The
/// output is written beside its final name and renamed into place only when
/// complete, so an interrupted recovery never leaves a torn file.
pub fn recover(input: &Path, output: &Path) -> Result<RecoverSummary, RecoverError> {
    let bytes = read_file(input).map_err(RecoverError::Input)?;
    check_magic(input, &bytes).map_err(RecoverError::Input)?;
    if let (Ok(a), Ok(b)) = (input.canonicalize(), output.canonicalize())
        && a == b
    {
        return Err(RecoverError::SameFile(output.to_path_buf()));
    }
    let out_err = |detail: String| RecoverError::Output {
        path: output.to_path_buf(),
        detail,
    };
    let mcap_err = |what: &str, e: McapError| out_err(format!("{what}: {}", render_mcap(&e)));
    let tmp = output.with_extension("mcap.partial");
    let file =
        File::create(&tmp).map_err(|e| out_err(format!("creating {}: {e}", tmp.display())))?;
    let mut writer = WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .chunk_size(Some(CHUNK_SIZE))
        .library(format!("mineloop recover {}", env!("CARGO_PKG_VERSION")))
        .create(BufWriter::new(file))
        .map_err(|e| mcap_err("header", e))?;

    let mut schema_ids: HashMap<u16, u16> = HashMap::new();
    let mut channel_ids: HashMap<u16, u16> = HashMap::new();
    let mut summary = RecoverSummary {
        messages: 0,
        channels: 0,
        schemas: 0,
        other_records: 0,
        damage: None,
        output: output.to_path_buf(),
    };
    let mut reached_end = false;
    for record in Records::new(&bytes) {
        let record = match record {
            Ok(r) => r,
            Err(e) => {
                summary.damage = Some(render_mcap(&e));
                break;
            }
        };
        match record {
            Record::Schema { header, data } => {
                if schema_ids.contains_key(&header.id) {
                    continue;
                }
                let id = writer
                    .add_schema(&header.name, &header.encoding, &data)
                    .map_err(|e| mcap_err("schema", e))?;
                schema_ids.insert(header.id, id);
                summary.schemas += 1;
            }
            Record::Channel(c) => {
                if channel_ids.contains_key(&c.id) {
                    continue;
                }
                let schema_id = match c.schema_id {
                    0 => 0,
                    old => match schema_ids.get(&old) {
                        Some(&id) => id,
                        None => {
                            summary.damage = Some(format!(
                                "channel {} ({}) names schema {old}, which the file never defines",
                                c.id, c.topic
                            ));
                            break;
                        }
                    },
                };
                let id = writer
                    .add_channel(schema_id, &c.topic, &c.message_encoding, &c.metadata)
                    .map_err(|e| mcap_err("channel", e))?;
                channel_ids.insert(c.id, id);
                summary.channels += 1;
            }
            Record::Message { header, data } => {
                let Some(&channel_id) = channel_ids.get(&header.channel_id) else {
                    summary.damage = Some(format!(
                        "a message names channel {}, which the file never defines",
                        header.channel_id
                    ));
                    break;
                };
                writer
                    .write_to_known_channel(
                        &MessageHeader {
                            channel_id,
                            ..header
                        },
                        &data,
                    )
                    .map_err(|e| mcap_err("message", e))?;
                summary.messages += 1;
            }
            Record::Metadata(m) => {
                writer
                    .write_metadata(&m)
                    .map_err(|e| mcap_err("metadata", e))?;
                summary.other_records += 1;
            }
            Record::Attachment { header, data, .. } => {
                writer
                    .attach(&mcap::Attachment {
                        log_time: header.log_time,
                        create_time: header.create_time,
                        name: header.name,
                        media_type: header.media_type,
                        data,
                    })
                    .map_err(|e| mcap_err("attachment", e))?;
                summary.other_records += 1;
            }
            Record::DataEnd(_) => {
                reached_end = true;
                break;
            }
            _ => {}
        }
    }
    if !reached_end && summary.damage.is_none() {
        summary.damage = Some(crate::info::NO_DATA_END.to_string());
    }
    writer.finish().map_err(|e| mcap_err("summary", e))?;
    let mut w = writer.into_inner();
    w.flush()
        .and_then(|()| w.get_ref().sync_all())
        .map_err(|e| out_err(format!("flushing {}: {e}", tmp.display())))?;
    drop(w);
    std::fs::rename(&tmp, output)
        .map_err(|e| out_err(format!("renaming {} into place: {e}", tmp.display())))?;
    Ok(summary)
}
